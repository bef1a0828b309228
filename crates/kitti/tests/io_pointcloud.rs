//! Depth map → point cloud export: exact reprojection onto the source pixels, PLY and `.bin` files.

use fd_geom::{DepthMap, ImageSize};
use fd_kitti::calib::CalibFile;
use fd_kitti::pointcloud_io::{
    backproject, ply_header, write_kitti_bin, write_ply, ColoredCloud, PlyFormat, PointFrame,
    Reflectance,
};
use fd_kitti::velodyne::read_bin;
use fd_kitti::{Calibration, Camera, RgbImage};
use nalgebra::Vector4;
use std::path::Path;

/// The 2011_09_26 calibration as in `shared/fixtures/reference/calib_*.txt` (P_rect_02/03 with
/// their non-zero P[1,3] and P[2,3], so the exact inverse matters).
const C2C: &str = "calib_time: 09-Jan-2012 13:57:47
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
";
const V2C: &str = "calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
";

fn calibration() -> Calibration {
    let c2c = CalibFile::parse(Path::new("calib_cam_to_cam.txt"), C2C).unwrap();
    let v2c = CalibFile::parse(Path::new("calib_velo_to_cam.txt"), V2C).unwrap();
    Calibration::from_parsed(&c2c, &v2c, None).unwrap()
}

/// A sparse native-size depth map: every 7th pixel in both directions, depths 2..80 m.
fn sparse_depth(size: ImageSize) -> DepthMap {
    let mut d = DepthMap::zeros(size);
    for r in (0..size.height).step_by(7) {
        for c in (0..size.width).step_by(7) {
            let t = ((r * 31 + c * 17) % 1000) as f32 / 1000.0;
            d.set(r, c, 2.0 + 78.0 * t);
        }
    }
    d
}

#[test]
fn exported_velodyne_points_project_back_onto_their_pixels() {
    let calib = calibration();
    let dir = tempfile::tempdir().unwrap();
    for cam in [Camera::Left, Camera::Right] {
        let size = calib.camera(cam).unwrap().size;
        let depth = sparse_depth(size);
        let cloud = backproject(&depth, &calib, cam, PointFrame::Velodyne, None).unwrap();
        assert_eq!(cloud.len(), depth.count_valid());
        let path = dir.path().join(format!("cam{}.bin", cam.index()));
        write_kitti_bin(&path, &cloud, Reflectance::Zero).unwrap();
        let scan = read_bin(&path).unwrap();
        assert_eq!(scan.cloud.len(), cloud.len());

        let image_from_velo = calib.image_from_velo(cam).unwrap();
        for (p, &[r, c]) in scan.cloud.points.iter().zip(&cloud.pixels) {
            let x = image_from_velo
                * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
            let (u, v) = (x[0] / x[2], x[1] / x[2]);
            assert_eq!(
                (v.round() as u32, u.round() as u32),
                (r, c),
                "camera {cam:?}: point {p:?} lands at ({u}, {v})"
            );
            // Sub-pixel agreement, and the stored depth is the projection's w.
            assert!((u - f64::from(c)).abs() < 1e-3 && (v - f64::from(r)).abs() < 1e-3);
            let want = f64::from(depth.get(r as usize, c as usize));
            assert!((x[2] - want).abs() < 1e-5 * want, "w {} vs {want}", x[2]);
            assert_eq!(p[3], 0.0);
        }
    }
}

#[test]
fn camera_frame_is_rect_shifted_by_the_baseline() {
    let calib = calibration();
    let size = calib.camera(Camera::Right).unwrap().size;
    let depth = sparse_depth(size);
    let rect = backproject(&depth, &calib, Camera::Right, PointFrame::Rect, None).unwrap();
    let camf = backproject(&depth, &calib, Camera::Right, PointFrame::Camera, None).unwrap();
    let p = calib.camera(Camera::Right).unwrap().p_rect;
    let k = p.fixed_view::<3, 3>(0, 0).into_owned();
    let bx = -p[(0, 3)] / p[(0, 0)];
    for ((a, b), &[r, c]) in rect.points_m.iter().zip(&camf.points_m).zip(&camf.pixels) {
        // image_03 sits about b_x ≈ 0.47 m to the right of camera 0 (KITTI's readme; the exact
        // shift also carries the small P[2,3] term).
        assert!(((b[0] - a[0]) as f64 + bx).abs() < 5e-3, "{a:?} {b:?}");
        // In its own frame the plain pinhole K projects the point onto its pixel, at depth z.
        let x = k * nalgebra::Vector3::new(f64::from(b[0]), f64::from(b[1]), f64::from(b[2]));
        assert!((x[0] / x[2] - f64::from(c)).abs() < 1e-3);
        assert!((x[1] / x[2] - f64::from(r)).abs() < 1e-3);
        let want = f64::from(depth.get(r as usize, c as usize));
        assert!((f64::from(b[2]) - want).abs() < 1e-5 * want);
    }
}

#[test]
fn size_mismatch_and_colour_export() {
    let calib = calibration();
    let small = DepthMap::zeros(ImageSize::new(640, 192));
    let e = backproject(&small, &calib, Camera::Left, PointFrame::Rect, None).unwrap_err();
    assert!(
        e.to_string().contains("640x192") && e.to_string().contains("S_rect_02"),
        "{e}"
    );

    let size = ImageSize::new(1242, 375);
    let mut depth = DepthMap::zeros(size);
    depth.set(10, 20, 5.0);
    depth.set(100, 600, 30.0);
    depth.set(374, 1241, f32::NAN); // invalid pixels are skipped
    let img = RgbImage::from_fn(1242, 375, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, 7])
    });
    let cloud = backproject(
        &depth,
        &calib,
        Camera::Left,
        PointFrame::Velodyne,
        Some(&img),
    )
    .unwrap();
    assert_eq!(cloud.pixels, vec![[10, 20], [100, 600]]);
    assert_eq!(
        cloud.colors.as_deref(),
        Some(&[[20, 10, 7], [(600 % 256) as u8, 100, 7]][..])
    );

    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("grey.bin");
    write_kitti_bin(&p, &cloud, Reflectance::Grey).unwrap();
    let scan = read_bin(&p).unwrap();
    let want = (0.299 * 20.0 + 0.587 * 10.0 + 0.114 * 7.0) / 255.0;
    assert!((scan.cloud.points[0][3] - want).abs() < 1e-6);
    let uncoloured = ColoredCloud {
        colors: None,
        ..cloud.clone()
    };
    let e = write_kitti_bin(&p, &uncoloured, Reflectance::Grey).unwrap_err();
    assert!(e.to_string().contains("grey.bin"), "{e}");
}

#[test]
fn ply_binary_and_ascii_files() {
    let cloud = ColoredCloud {
        points_m: vec![[1.5, -2.25, 10.0], [0.1, 0.2, 0.3], [-7.0, 3.0, 1e-3]],
        pixels: vec![[0, 0], [0, 1], [1, 0]],
        colors: Some(vec![[255, 0, 1], [2, 3, 4], [9, 8, 7]]),
        frame: PointFrame::Velodyne,
    };
    let dir = tempfile::tempdir().unwrap();

    let bin = dir.path().join("c.ply");
    write_ply(&bin, &cloud, PlyFormat::BinaryLittleEndian).unwrap();
    let bytes = std::fs::read(&bin).unwrap();
    let end = b"end_header\n";
    let split = bytes.windows(end.len()).position(|w| w == end).unwrap() + end.len();
    let header = std::str::from_utf8(&bytes[..split]).unwrap();
    let lines: Vec<&str> = header.lines().collect();
    assert_eq!(lines[0], "ply");
    assert_eq!(lines[1], "format binary_little_endian 1.0");
    assert!(lines[2].starts_with("comment "));
    assert_eq!(
        &lines[3..],
        &[
            "element vertex 3",
            "property float x",
            "property float y",
            "property float z",
            "property uchar red",
            "property uchar green",
            "property uchar blue",
            "end_header"
        ]
    );
    assert_eq!(
        header,
        ply_header(3, true, PlyFormat::BinaryLittleEndian, PointFrame::Velodyne)
    );
    let body = &bytes[split..];
    assert_eq!(body.len(), 3 * (3 * 4 + 3));
    for (i, (p, rgb)) in cloud
        .points_m
        .iter()
        .zip(cloud.colors.as_ref().unwrap())
        .enumerate()
    {
        let rec = &body[i * 15..(i + 1) * 15];
        for k in 0..3 {
            let v = f32::from_le_bytes(rec[4 * k..4 * k + 4].try_into().unwrap());
            assert_eq!(v, p[k]);
        }
        assert_eq!(&rec[12..15], rgb);
    }

    let asc = dir.path().join("c_ascii.ply");
    let plain = ColoredCloud {
        colors: None,
        ..cloud.clone()
    };
    write_ply(&asc, &plain, PlyFormat::Ascii).unwrap();
    let text = std::fs::read_to_string(&asc).unwrap();
    let (head, body) = text.split_once("end_header\n").unwrap();
    assert!(head.starts_with("ply\nformat ascii 1.0\n"));
    assert!(head.contains("element vertex 3\n") && !head.contains("red"));
    let rows: Vec<Vec<f32>> = body
        .lines()
        .map(|l| l.split(' ').map(|t| t.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3);
    for (row, p) in rows.iter().zip(&plain.points_m) {
        assert_eq!(row.as_slice(), p.as_slice());
    }
}

/// With the fixture's scan: project the velodyne points to a depth map, export it, and check
/// every exported point lies within half a pixel's footprint of a scan point of that pixel.
#[test]
fn fixture_scan_round_trip() {
    let Some(dir) = fd_testutil::fixture_dir("reference") else {
        return;
    };
    let calib = Calibration::load_files(
        &dir.join("calib_cam_to_cam.txt"),
        &dir.join("calib_velo_to_cam.txt"),
        None,
    )
    .unwrap();
    let scan = read_bin(&dir.join("velo64_0000000000.bin")).unwrap();
    let cam = calib.camera(Camera::Left).unwrap().clone();
    let m = calib.image_from_velo(Camera::Left).unwrap();
    let mut depth = DepthMap::zeros(cam.size);
    let mut source = vec![None; cam.size.area()];
    for p in &scan.cloud.points {
        if p[0] <= 2.0 {
            continue;
        }
        let x = m * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
        let (u, v) = ((x[0] / x[2]).round(), (x[1] / x[2]).round());
        if u < 0.0 || v < 0.0 || u >= cam.size.width as f64 || v >= cam.size.height as f64 {
            continue;
        }
        let (r, c) = (v as usize, u as usize);
        depth.set(r, c, x[2] as f32);
        source[r * cam.size.width + c] = Some(*p);
    }
    assert!(depth.count_valid() > 1000);
    let cloud = backproject(&depth, &calib, Camera::Left, PointFrame::Velodyne, None).unwrap();
    let fx = cam.intrinsics_px()[0];
    for (q, &[r, c]) in cloud.points_m.iter().zip(&cloud.pixels) {
        let p = source[r as usize * cam.size.width + c as usize].unwrap();
        let z = f64::from(depth.get(r as usize, c as usize));
        let dist = ((0..3).map(|k| f64::from(q[k] - p[k]).powi(2)).sum::<f64>()).sqrt();
        // Moving to the pixel centre shifts by at most √2/2 px at depth z.
        assert!(dist <= 0.7072 * z / fx + 1e-4, "{dist} m at {z} m");
    }
}

/// The reference fixture's `calib_cam_to_cam.txt` has `P_rect_00` but no `S_rect_00`: the file
/// must still load, and only asking for camera 0 fails, naming both keys.
#[test]
fn trimmed_calibration_without_s_rect_00_loads() {
    let text = format!(
        "{C2C}P_rect_00: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0\n"
    );
    let c2c = CalibFile::parse(Path::new("calib_cam_to_cam.txt"), &text).unwrap();
    let v2c = CalibFile::parse(Path::new("calib_velo_to_cam.txt"), V2C).unwrap();
    let calib = Calibration::from_parsed(&c2c, &v2c, None).unwrap();
    assert!(calib.camera(Camera::Left).is_ok());
    let e = calib.camera(Camera::Gray0).unwrap_err().to_string();
    assert!(
        e.contains("calib_cam_to_cam.txt") && e.contains("S_rect_00"),
        "{e}"
    );
}
