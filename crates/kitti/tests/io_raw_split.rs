//! The raw layout, split files and drive-level OXTS/timestamps on a small synthetic dataset.

use fd_geom::PointCloud;
use fd_kitti::calib::CalibFile;
use fd_kitti::image_io::write_png;
use fd_kitti::oxts::{self, GeoOrigin};
use fd_kitti::split::{parse_split, problems, read_split, validate, write_split};
use fd_kitti::timestamps::{write_timestamps, Timestamp};
use fd_kitti::{
    Calibration, Camera, DriveId, FrameNeeds, FrameRef, ImageExt, ImagePolicy, KittiError,
    KittiRaw, RgbImage, Sensor,
};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::path::Path;
use std::sync::Arc;

const DATE: &str = "2011_09_26";

/// A small rectified camera pair (42×12 px) with the 2011_09_26 extrinsics.
const C2C: &str = "calib_time: 09-Jan-2012 13:57:47
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
S_rect_02: 4.200000e+01 1.200000e+01
P_rect_02: 2.400000e+01 0.000000e+00 2.100000e+01 1.500000e+00 0.000000e+00 2.400000e+01 6.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_03: 4.200000e+01 1.200000e+01
P_rect_03: 2.400000e+01 0.000000e+00 2.100000e+01 -1.130000e+01 0.000000e+00 2.400000e+01 6.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
";
const V2C: &str = "calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
";

fn calibration() -> Calibration {
    let c2c = CalibFile::parse(Path::new("calib_cam_to_cam.txt"), C2C).unwrap();
    let v2c = CalibFile::parse(Path::new("calib_velo_to_cam.txt"), V2C).unwrap();
    let mut c = Calibration::from_parsed(&c2c, &v2c, None).unwrap();
    // IMU 0.8 m behind and 0.9 m below the velodyne, axes aligned (close to KITTI's rig).
    c.velo_from_imu = Some(fd_kitti::calib::rigid_from(
        &Matrix3::identity(),
        &Vector3::new(-0.81, 0.32, -0.80),
    ));
    c
}

fn image(w: u32, h: u32, seed: u8) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| image::Rgb([seed, x as u8, y as u8]))
}

/// A drive with `image_02` frames `frames` (PNG), `image_03` frames as JPEG-named PNGs for 0..=2,
/// and velodyne scans for `velo_frames`.
fn dataset(frames: &[u32], velo_frames: &[u32]) -> (tempfile::TempDir, KittiRaw, DriveId) {
    let dir = tempfile::tempdir().unwrap();
    let raw = KittiRaw::new(dir.path());
    calibration().write_dir(&raw.date_dir(DATE)).unwrap();
    let drive = DriveId::new(DATE, 1);
    for &f in frames {
        let fr = FrameRef::new(drive.clone(), f, Camera::Left);
        write_png(
            &raw.image_path_with_ext(&fr, ImageExt::Png),
            &image(42, 12, f as u8),
        )
        .unwrap();
    }
    for f in 0..=2 {
        let fr = FrameRef::new(drive.clone(), f, Camera::Right);
        let img = image(42, 12, 100 + f as u8);
        fd_kitti::image_io::write_jpeg(&raw.image_path_with_ext(&fr, ImageExt::Jpg), &img, 95)
            .unwrap();
    }
    for &f in velo_frames {
        let cloud = PointCloud::new(vec![[10.0, 0.0, 0.0, 0.5], [5.0, 1.0, -1.0, 0.1]]);
        fd_kitti::velodyne::write_bin(&raw.velodyne_path(&drive, f), &cloud).unwrap();
    }
    // Junk that listings must ignore.
    std::fs::write(raw.image_dir(&drive, Camera::Left).join("notes.txt"), "x").unwrap();
    std::fs::write(raw.image_dir(&drive, Camera::Left).join("abc.png"), "x").unwrap();
    (dir, raw, drive)
}

#[test]
fn listing_paths_and_extension_policy() {
    let (_dir, raw, drive) = dataset(&[0, 1, 2, 3, 5], &[0, 1, 2, 3]);
    assert_eq!(raw.drives().unwrap(), vec![drive.clone()]);
    assert_eq!(
        raw.frames_in_drive(&drive, Camera::Left).unwrap(),
        vec![0, 1, 2, 3, 5]
    );
    assert_eq!(
        raw.frames_in_drive(&drive, Camera::Right).unwrap(),
        vec![0, 1, 2]
    );
    assert_eq!(raw.velodyne_frames(&drive).unwrap(), vec![0, 1, 2, 3]);

    // Default: .jpg first, .png as fallback.
    let left = FrameRef::new(drive.clone(), 2, Camera::Left);
    let right = FrameRef::new(drive.clone(), 2, Camera::Right);
    assert!(raw
        .image_path(&left)
        .unwrap()
        .ends_with("image_02/data/0000000002.png"));
    assert!(raw
        .image_path(&right)
        .unwrap()
        .ends_with("image_03/data/0000000002.jpg"));
    assert_eq!(raw.read_image(&left).unwrap().get_pixel(5, 3).0, [2, 5, 3]);

    // PNG only: the JPEG-only right camera is missing, naming the .png path.
    let png_only = raw.clone().with_image_policy(ImagePolicy {
        prefer: ImageExt::Png,
        fallback: false,
    });
    let e = png_only.image_path(&right).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("image_03/data/0000000002.png") && msg.contains("image_03 image of frame 2"),
        "{msg}"
    );
    assert!(matches!(e, KittiError::Missing { .. }));
    assert_eq!(
        png_only.frames_in_drive(&drive, Camera::Right).unwrap(),
        Vec::<u32>::new()
    );

    // Nothing at all: the error says that the other extension was tried too.
    let e = raw
        .image_path(&FrameRef::new(drive.clone(), 4, Camera::Left))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("0000000004.jpg") && e.contains("no .png file either"),
        "{e}"
    );

    let e = raw
        .frames_in_drive(&DriveId::new(DATE, 9), Camera::Left)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("2011_09_26_drive_0009_sync/image_02/data"),
        "{e}"
    );
}

#[test]
fn missing_frames_and_neighbours_name_the_exact_file() {
    let (_dir, raw, drive) = dataset(&[0, 1, 2, 3, 5], &[0, 1, 2, 3, 5]);
    let ok = FrameRef::new(drive.clone(), 2, Camera::Left);
    raw.check_frame(&ok, FrameNeeds::TRAIN).unwrap();

    // Frame 5's −1 neighbour (frame 4) has no image.
    let f5 = FrameRef::new(drive.clone(), 5, Camera::Left);
    raw.check_frame(&f5, FrameNeeds::EVAL).unwrap();
    let e = raw
        .check_frame(&f5, FrameNeeds::TRAIN)
        .unwrap_err()
        .to_string();
    let want = raw.image_path_with_ext(
        &FrameRef::new(drive.clone(), 4, Camera::Left),
        ImageExt::Jpg,
    );
    assert!(e.contains(&want.display().to_string()), "{e}");
    assert!(e.contains("image of frame 4 (neighbour of frame 5)"), "{e}");

    // Frame 3's +1 neighbour lacks both image and scan; frame 0 has no −1 neighbour at all.
    let e = raw
        .check_frame(
            &FrameRef::new(drive.clone(), 3, Camera::Left),
            FrameNeeds::TRAIN,
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("0000000004") && e.contains("neighbour of frame 3"),
        "{e}"
    );
    let e = raw
        .check_frame(
            &FrameRef::new(drive.clone(), 0, Camera::Left),
            FrameNeeds::TRAIN,
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame -1 of frame 0"), "{e}");

    // A stereo partner that is absent.
    let needs = FrameNeeds {
        stereo: true,
        ..FrameNeeds::IMAGE
    };
    let e = raw.check_frame(&f5, needs).unwrap_err().to_string();
    assert!(
        e.contains("image_03/data/0000000005.jpg") && e.contains("stereo pair of frame 5"),
        "{e}"
    );

    // Missing scan, and a truncated one.
    let (_d2, raw2, drive2) = dataset(&[0, 1, 2], &[0, 2]);
    let e = raw2
        .check_frame(
            &FrameRef::new(drive2.clone(), 1, Camera::Left),
            FrameNeeds::EVAL,
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("velodyne_points/data/0000000001.bin") && e.contains("velodyne scan of frame 1"),
        "{e}"
    );
    let bin = raw2.velodyne_path(&drive2, 2);
    let mut bytes = std::fs::read(&bin).unwrap();
    bytes.truncate(bytes.len() - 5);
    std::fs::write(&bin, bytes).unwrap();
    let e = raw2.read_velodyne(&drive2, 2).unwrap_err().to_string();
    assert!(
        e.contains("0000000002.bin") && e.contains("not a multiple of 16"),
        "{e}"
    );
}

#[test]
fn calibration_is_cached_and_sizes_checked() {
    let (_dir, raw, drive) = dataset(&[0, 1], &[]);
    let a = raw.calibration(DATE).unwrap();
    let b = raw.clone().calibration(DATE).unwrap();
    assert!(Arc::ptr_eq(&a, &b));
    assert_eq!(
        a.camera(Camera::Left).unwrap().size,
        fd_geom::ImageSize::new(42, 12)
    );
    let e = raw.calibration("2011_09_28").unwrap_err().to_string();
    assert!(
        e.contains("2011_09_28") && e.contains("calib_cam_to_cam.txt"),
        "{e}"
    );

    let f = FrameRef::new(drive.clone(), 1, Camera::Left);
    raw.read_image_checked(&f).unwrap();
    write_png(&raw.image_path(&f).unwrap(), &image(40, 12, 0)).unwrap();
    let e = raw.read_image_checked(&f).unwrap_err().to_string();
    assert!(
        e.contains("0000000001.png: image is 40x12 but calibration S_rect_02 says 42x12"),
        "{e}"
    );
}

const SPLIT_CRLF: &str = "2011_09_26/2011_09_26_drive_0001_sync 1 l\r\n\
    \r\n\
    2011_09_26/2011_09_26_drive_0001_sync 0000000002 r\r\n\
    2011_09_26/2011_09_26_drive_0001_sync 3 2\r\n";

#[test]
fn split_files_read_write_and_validate() {
    let (dir, raw, drive) = dataset(&[0, 1, 2, 3, 5], &[0, 1, 2, 3, 5]);
    let path = dir.path().join("train_files.txt");
    std::fs::write(&path, SPLIT_CRLF).unwrap();
    let split = read_split(&path).unwrap();
    let got: Vec<(u32, Camera, usize)> = split
        .entries
        .iter()
        .map(|e| (e.frame.frame, e.frame.camera, e.line))
        .collect();
    assert_eq!(
        got,
        vec![
            (1, Camera::Left, 1),
            (2, Camera::Right, 3),
            (3, Camera::Left, 4)
        ]
    );
    assert!(split.frames().all(|f| f.drive == drive));

    // Round trip through the writer (LF endings, unpadded frames).
    let out = dir.path().join("out/split.txt");
    let frames: Vec<FrameRef> = split.frames().cloned().collect();
    write_split(&out, &frames).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(!text.contains('\r'));
    assert_eq!(
        text.lines().nth(1),
        Some("2011_09_26/2011_09_26_drive_0001_sync 2 r")
    );
    assert_eq!(
        read_split(&out)
            .unwrap()
            .frames()
            .cloned()
            .collect::<Vec<_>>(),
        frames
    );
    let grey = [FrameRef::new(drive.clone(), 0, Camera::Gray0)];
    assert!(write_split(&out, &grey).is_err());

    // Images only: all three exist.
    validate(&split, &raw, FrameNeeds::IMAGE).unwrap();
    // Training: line 4 (frame 3, left) needs frame 4, which is missing; line 3 (right camera)
    // has only JPEGs for frames 0..=2, so its +1 neighbour (frame 3) is missing too.
    let e = validate(&split, &raw, FrameNeeds::TRAIN).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with(&format!("{}:3:", path.display())), "{msg}");
    assert!(
        msg.contains("image_03/data/0000000003.jpg") && msg.contains("neighbour of frame 2"),
        "{msg}"
    );
    let all = problems(&split, &raw, FrameNeeds::TRAIN);
    assert_eq!(all.len(), 2);
    let last = all[1].to_string();
    assert!(
        last.contains("train_files.txt:4:") && last.contains("image_02/data/0000000004.jpg"),
        "{last}"
    );

    // A line naming a frame that does not exist.
    let text = format!("{SPLIT_CRLF}2011_09_26/2011_09_26_drive_0001_sync 17 l\r\n");
    let split = parse_split(&path, &text).unwrap();
    let e = validate(&split, &raw, FrameNeeds::IMAGE)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("train_files.txt:5:") && e.contains("0000000017.jpg"),
        "{e}"
    );
    assert!(
        e.contains("`2011_09_26/2011_09_26_drive_0001_sync 17 l`"),
        "{e}"
    );
}

#[test]
fn malformed_split_lines_name_file_and_line() {
    let p = Path::new("splits/eigen/test_files.txt");
    let cases = [
        (
            "2011_09_26/2011_09_26_drive_0001_sync 1\n",
            "expected 3 fields",
        ),
        ("2011_09_26_drive_0001_sync 1 l\n", "not a drive folder"),
        (
            "2011_09_26/2011_09_26_drive_0001_sync x1 l\n",
            "`x1` is not a non-negative integer",
        ),
        ("2011_09_26/2011_09_26_drive_0001_sync 1 s\n", "side `s`"),
        (
            "2011_09_26/2011_09_26_drive_0001_sync 1 l extra\n",
            "found 4",
        ),
    ];
    for (line, what) in cases {
        let text = format!("2011_09_26/2011_09_26_drive_0001_sync 0 l\r\n\r\n{line}");
        let e = parse_split(p, &text).unwrap_err().to_string();
        assert!(
            e.starts_with("splits/eigen/test_files.txt:3:") && e.contains(what),
            "{e}"
        );
    }
    let e = read_split(Path::new("/nonexistent/val_files.txt"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("val_files.txt") && e.contains("missing split file"),
        "{e}"
    );
    // A BOM and surrounding spaces are tolerated.
    let s = parse_split(p, "\u{feff}  2011_09_26/x_sync 7 r  \n").unwrap();
    assert_eq!(s.entries[0].frame.frame, 7);
}

#[test]
fn drive_oxts_and_timestamps() {
    let (_dir, raw, drive) = dataset(&[0], &[]);
    // 30 frames driving straight ahead at 10 m/s with a slow left turn.
    let poses: Vec<Matrix4<f64>> = (0..30)
        .map(|i| {
            let t = f64::from(i) * 0.1;
            let yaw = 0.05 * t;
            fd_kitti::calib::rigid_from(
                &oxts::rotation_from_rpy(0.0, 0.0, yaw),
                &Vector3::new(10.0 * t, 0.25 * t * t, 0.0),
            )
        })
        .collect();
    let packets = oxts::packets_from_poses(&poses, &GeoOrigin::KARLSRUHE, 0.1);
    for (i, p) in packets.iter().enumerate() {
        oxts::write_oxts(&raw.oxts_path(&drive, i as u32), p).unwrap();
    }
    let start = Timestamp::parse("2011-09-26 13:02:25.964389445").unwrap();
    let secs: Vec<f64> = (0..30).map(|i| f64::from(i) * 0.103_72).collect();
    write_timestamps(&raw.timestamps_path(&drive, Sensor::Oxts), &secs, &start).unwrap();

    let read = raw.read_oxts_drive(&drive).unwrap();
    assert_eq!(read.len(), 30);
    assert_eq!(read[7].0, 7);
    let back = oxts::poses_from_packets(&read.iter().map(|(_, p)| *p).collect::<Vec<_>>());
    for (a, b) in poses.iter().zip(&back) {
        assert!((a - b).abs().max() < 1e-6);
    }
    let ts = raw.read_timestamps(&drive, Sensor::Oxts).unwrap();
    assert_eq!(ts.raw[0], "2011-09-26 13:02:25.964389445");
    assert!((ts.seconds_since_first[29] - secs[29]).abs() < 1e-9);

    // Camera poses: the camera looks along the IMU's x, so driving forward moves it along +z.
    let calib = raw.calibration(DATE).unwrap();
    assert!(calib.velo_from_imu.is_some());
    let cam = oxts::camera_poses(&calib, &back, Camera::Left).unwrap();
    assert!((cam[0] - Matrix4::identity()).abs().max() < 1e-9);
    let t10 = Vector3::new(cam[10][(0, 3)], cam[10][(1, 3)], cam[10][(2, 3)]);
    let imu10 = Vector3::new(back[10][(0, 3)], back[10][(1, 3)], back[10][(2, 3)]);
    // A rigid change of frame keeps the distance travelled only for a pure translation; with
    // a small turn the lever arm adds a few cm.
    assert!((t10.norm() - imu10.norm()).abs() < 0.05, "{t10} vs {imu10}");
    assert!(t10.z > 9.5, "{t10}");

    // A gap in the packets is named.
    std::fs::remove_file(raw.oxts_path(&drive, 12)).unwrap();
    let e = raw.read_oxts_drive(&drive).unwrap_err().to_string();
    assert!(e.contains("oxts/data/0000000012.txt"), "{e}");

    // Without calib_imu_to_velo.txt there are no camera poses.
    let mut no_imu = (*calib).clone();
    no_imu.velo_from_imu = None;
    let e = oxts::camera_poses(&no_imu, &back, Camera::Left)
        .unwrap_err()
        .to_string();
    assert!(e.contains("calib_imu_to_velo.txt"), "{e}");
}
