//! The depth-completion layout on a small hand-built dataset: listing, reading, the bottom crop
//! and its K adjustment, intrinsics files, submissions, and errors on bad inputs.

use fd_geom::{DepthMap, ImageSize};
use fd_kitti::calib::CalibFile;
use fd_kitti::completion::{
    parse_intrinsics, read_intrinsics, selection_stem, submission_file_name, write_intrinsics,
    CompletionDataset, CompletionFrame, CompletionSet, CropWindow, SelectionKind, SubmissionWriter,
    KITTI_CROP,
};
use fd_kitti::depth_io::{read_depth_png, write_depth_png};
use fd_kitti::image_io::write_png;
use fd_kitti::{Calibration, Camera, DriveId, FrameRef, RgbImage};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

const DATE: &str = "2011_09_26";
/// Native size of the toy camera: 45×27, cropped to 32×20 (left = round_half_even(6.5) = 6,
/// top = 7), the same rule as 1242×375 → 1216×352.
const NATIVE: ImageSize = ImageSize::new(45, 27);
const CROP: ImageSize = ImageSize::new(32, 20);

const C2C: &str = "calib_time: 09-Jan-2012 13:57:47
R_rect_00: 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00
S_rect_02: 4.500000e+01 2.700000e+01
P_rect_02: 3.100000e+01 0.000000e+00 2.230000e+01 1.500000e+00 0.000000e+00 3.200000e+01 1.310000e+01 2.000000e-03 0.000000e+00 0.000000e+00 1.000000e+00 2.700000e-03
S_rect_03: 4.500000e+01 2.700000e+01
P_rect_03: 3.100000e+01 0.000000e+00 2.230000e+01 -1.130000e+01 0.000000e+00 3.200000e+01 1.310000e+01 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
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

fn random_depth(rng: &mut ChaCha8Rng, size: ImageSize, density: f64) -> DepthMap {
    let data = (0..size.area())
        .map(|_| {
            if rng.gen_bool(density) {
                rng.gen_range(0.5f32..90.0)
            } else {
                0.0
            }
        })
        .collect();
    DepthMap::from_vec(size, data).unwrap()
}

fn random_rgb(rng: &mut ChaCha8Rng, size: ImageSize) -> RgbImage {
    RgbImage::from_fn(size.width as u32, size.height as u32, |_, _| {
        image::Rgb([rng.gen(), rng.gen(), rng.gen()])
    })
}

struct Layout {
    _dir: tempfile::TempDir,
    completion: PathBuf,
    raw: PathBuf,
    ds: CompletionDataset,
    /// Every depth map written, by its path, as written (metres, before quantisation).
    written: Vec<(PathBuf, DepthMap)>,
    train: Vec<FrameRef>,
    val: Vec<FrameRef>,
    selection: Vec<FrameRef>,
    test: Vec<u32>,
}

fn drive(n: u32) -> DriveId {
    DriveId::new(DATE, n)
}

/// Train: drive 1, frames 5..8 both cameras (plus a stray file); val: drive 2, frames 5 and 6 of
/// camera 2 only; the val selection: 3 frames of drive 2 cropped; test: 2 anonymous frames.
fn layout() -> Layout {
    let dir = tempfile::tempdir().unwrap();
    let completion = dir.path().join("kitti_depth");
    let raw = dir.path().join("kitti_raw");
    calibration().write_dir(&raw.join(DATE)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut written = Vec::new();
    let train: Vec<FrameRef> = (5..8)
        .flat_map(|f| [Camera::Left, Camera::Right].map(|c| FrameRef::new(drive(1), f, c)))
        .collect();
    let val: Vec<FrameRef> = [5, 6]
        .map(|f| FrameRef::new(drive(2), f, Camera::Left))
        .to_vec();
    let ds = CompletionDataset::new(&completion, &raw);
    for (set, refs) in [(CompletionSet::Train, &train), (CompletionSet::Val, &val)] {
        for r in refs.iter() {
            let frame = match set {
                CompletionSet::Train => CompletionFrame::Train(r.clone()),
                _ => CompletionFrame::Val(r.clone()),
            };
            let sparse = random_depth(&mut rng, NATIVE, 0.05);
            let gt = random_depth(&mut rng, NATIVE, 0.3);
            write_depth_png(&ds.sparse_path(&frame), &sparse).unwrap();
            let gt_path = ds.gt_path(&frame).unwrap();
            write_depth_png(&gt_path, &gt).unwrap();
            written.push((ds.sparse_path(&frame), sparse));
            written.push((gt_path, gt));
            let img = ds
                .raw()
                .unwrap()
                .image_path_with_ext(r, fd_kitti::ImageExt::Png);
            write_png(&img, &random_rgb(&mut rng, NATIVE)).unwrap();
        }
    }
    // Files the listing must skip.
    let stray = ds.sparse_path(&CompletionFrame::Train(train[0].clone()));
    std::fs::write(stray.with_file_name("notes.txt"), "x").unwrap();
    std::fs::write(stray.with_file_name("12.png"), "x").unwrap();
    std::fs::create_dir_all(ds.drives_dir(CompletionSet::Train).join("README_folder")).unwrap();

    let selection: Vec<FrameRef> = vec![
        FrameRef::new(drive(2), 5, Camera::Left),
        FrameRef::new(drive(2), 5, Camera::Right),
        FrameRef::new(drive(2), 17, Camera::Right),
    ];
    let k = Matrix3::new(31.0, 0.0, 16.3, 0.0, 32.0, 6.1, 0.0, 0.0, 1.0);
    for r in &selection {
        let frame = CompletionFrame::ValSelection(r.clone());
        for path in [ds.sparse_path(&frame), ds.gt_path(&frame).unwrap()] {
            let d = random_depth(&mut rng, CROP, 0.2);
            write_depth_png(&path, &d).unwrap();
            written.push((path, d));
        }
        let img = ds
            .cropped_dir(CompletionSet::ValSelection, "image")
            .join(format!("{}.png", selection_stem(r, SelectionKind::Image)));
        write_png(&img, &random_rgb(&mut rng, CROP)).unwrap();
        write_intrinsics(&ds.intrinsics_path(&frame).unwrap(), &k).unwrap();
    }
    let sel_dir = ds.cropped_dir(CompletionSet::ValSelection, "velodyne_raw");
    std::fs::write(sel_dir.join("odd_name.png"), "x").unwrap();

    let test = vec![0u32, 1];
    for &i in &test {
        let frame = CompletionFrame::Test(i);
        let d = random_depth(&mut rng, CROP, 0.05);
        write_depth_png(&ds.sparse_path(&frame), &d).unwrap();
        written.push((ds.sparse_path(&frame), d));
        let img = ds
            .cropped_dir(CompletionSet::Test, "image")
            .join(format!("{i:010}.png"));
        write_png(&img, &random_rgb(&mut rng, CROP)).unwrap();
        write_intrinsics(&ds.intrinsics_path(&frame).unwrap(), &k).unwrap();
    }
    Layout {
        _dir: dir,
        completion,
        raw,
        ds,
        written,
        train,
        val,
        selection,
        test,
    }
}

fn assert_within_quantisation(read: &DepthMap, written: &DepthMap, what: &Path) {
    assert_eq!(read.size(), written.size(), "{}", what.display());
    for (a, b) in read.as_slice().iter().zip(written.as_slice()) {
        assert!(
            (a - b).abs() <= 0.5 / 256.0 + 1e-6,
            "{}: read {a}, wrote {b}",
            what.display()
        );
    }
}

#[test]
fn official_names_and_paths() {
    let l = layout();
    let r = FrameRef::new(drive(2), 5, Camera::Left);
    let f = CompletionFrame::ValSelection(r.clone());
    let sel = l.completion.join("depth_selection/val_selection_cropped");
    assert_eq!(
        l.ds.sparse_path(&f),
        sel.join("velodyne_raw/2011_09_26_drive_0002_sync_velodyne_raw_0000000005_image_02.png")
    );
    assert_eq!(
        l.ds.gt_path(&f).unwrap(),
        sel.join("groundtruth_depth/2011_09_26_drive_0002_sync_groundtruth_depth_0000000005_image_02.png")
    );
    assert_eq!(
        l.ds.image_path(&f).unwrap(),
        sel.join("image/2011_09_26_drive_0002_sync_image_0000000005_image_02.png")
    );
    assert_eq!(
        l.ds.intrinsics_path(&f).unwrap(),
        sel.join("intrinsics/2011_09_26_drive_0002_sync_image_0000000005_image_02.txt")
    );
    let t = CompletionFrame::Val(r.clone());
    assert_eq!(
        l.ds.sparse_path(&t),
        l.completion.join(
            "data_depth_velodyne/val/2011_09_26_drive_0002_sync/proj_depth/velodyne_raw/image_02/0000000005.png"
        )
    );
    assert_eq!(
        l.ds.gt_path(&t).unwrap(),
        l.completion.join(
            "data_depth_annotated/val/2011_09_26_drive_0002_sync/proj_depth/groundtruth/image_02/0000000005.png"
        )
    );
    assert_eq!(
        l.ds.image_path(&t).unwrap(),
        l.raw
            .join("2011_09_26/2011_09_26_drive_0002_sync/image_02/data/0000000005.png")
    );
    let test = CompletionFrame::Test(1);
    assert_eq!(
        l.ds.sparse_path(&test),
        l.completion
            .join("depth_selection/test_depth_completion_anonymous/velodyne_raw/0000000001.png")
    );
    assert_eq!(
        l.ds.intrinsics_path(&test).unwrap(),
        l.completion
            .join("depth_selection/test_depth_completion_anonymous/intrinsics/0000000001.txt")
    );
    assert_eq!(l.ds.gt_path(&test), None);
    assert_eq!(submission_file_name(&test), "0000000001.png");
}

#[test]
fn lists_the_frames_of_every_set() {
    let l = layout();
    let mut train: Vec<_> = l
        .train
        .iter()
        .cloned()
        .map(CompletionFrame::Train)
        .collect();
    train.sort();
    assert_eq!(l.ds.frames(CompletionSet::Train).unwrap(), train);
    let val: Vec<_> = l.val.iter().cloned().map(CompletionFrame::Val).collect();
    assert_eq!(l.ds.frames(CompletionSet::Val).unwrap(), val);
    let mut sel: Vec<_> = l
        .selection
        .iter()
        .cloned()
        .map(CompletionFrame::ValSelection)
        .collect();
    sel.sort();
    assert_eq!(l.ds.frames(CompletionSet::ValSelection).unwrap(), sel);
    let test: Vec<_> = l.test.iter().map(|&i| CompletionFrame::Test(i)).collect();
    assert_eq!(l.ds.frames(CompletionSet::Test).unwrap(), test);
    for f in l.ds.frames(CompletionSet::Train).unwrap() {
        assert_eq!(f.set(), CompletionSet::Train);
        assert_eq!(f.frame_ref().unwrap().drive.date(), DATE);
    }
}

#[test]
fn reads_depth_equal_to_what_was_written() {
    let l = layout();
    let mut checked = 0;
    for set in CompletionSet::ALL {
        for f in l.ds.frames(set).unwrap() {
            let sparse_path = l.ds.sparse_path(&f);
            let (_, w) = l.written.iter().find(|(p, _)| *p == sparse_path).unwrap();
            assert_within_quantisation(&l.ds.read_sparse(&f).unwrap(), w, &sparse_path);
            if let Some(gt_path) = l.ds.gt_path(&f) {
                let (_, w) = l.written.iter().find(|(p, _)| *p == gt_path).unwrap();
                assert_within_quantisation(&l.ds.read_gt(&f).unwrap(), w, &gt_path);
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 6 + 2 + 3 + 2);
}

#[test]
fn train_frames_read_with_the_crop_keep_each_scene_point_on_its_pixel() {
    let l = layout();
    let f = CompletionFrame::Train(FrameRef::new(drive(1), 6, Camera::Left));
    let full = l.ds.read_sample(&f, None).unwrap();
    assert_eq!(full.size(), NATIVE);
    assert_eq!(full.crop, None);
    let calib = calibration();
    let p_rect = calib.camera(Camera::Left).unwrap().p_rect;
    assert_eq!(full.k, p_rect.fixed_view::<3, 3>(0, 0).into_owned());

    let cropped = l.ds.read_sample(&f, Some(CROP)).unwrap();
    let w = cropped.crop.unwrap();
    assert_eq!((w.left, w.top, w.size, w.native), (6, 7, CROP, NATIVE));
    assert_eq!(cropped.size(), CROP);
    assert_eq!(
        (
            cropped.image.width() as usize,
            cropped.image.height() as usize
        ),
        (CROP.width, CROP.height)
    );
    assert_eq!(cropped.k[(0, 2)], full.k[(0, 2)] - 6.0);
    assert_eq!(cropped.k[(1, 2)], full.k[(1, 2)] - 7.0);
    assert_eq!(cropped.k[(0, 0)], full.k[(0, 0)]);
    assert_eq!(cropped.k[(1, 1)], full.k[(1, 1)]);

    // Points in front of the camera projected with the native K/P and with the cropped ones land
    // on the same scene pixel: same GT value, same RGB, indices shifted by (top, left).
    let p_crop = w.crop_projection(&p_rect);
    let gt_full = full.gt_m.as_ref().unwrap();
    let gt_crop = cropped.gt_m.as_ref().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut inside = 0;
    for _ in 0..2000 {
        let x = Vector3::new(
            rng.gen_range(-8.0..8.0),
            rng.gen_range(-3.0..3.0),
            rng.gen_range(2.0..40.0),
        );
        for (kn, kc) in [(full.k, cropped.k), (k3(&p_rect), k3(&p_crop))] {
            let (u, v) = project(&kn, &x);
            let (uc, vc) = project(&kc, &x);
            assert!((uc - (u - 6.0)).abs() < 1e-9 && (vc - (v - 7.0)).abs() < 1e-9);
        }
        let (uc, vc) = project(&cropped.k, &x);
        let (c, r) = (uc.round(), vc.round());
        if c < 0.0 || r < 0.0 || c >= CROP.width as f64 || r >= CROP.height as f64 {
            continue;
        }
        let (c, r) = (c as usize, r as usize);
        let (u, v) = project(&full.k, &x);
        let (cn, rn) = (u.round() as usize, v.round() as usize);
        assert_eq!((rn, cn), (r + 7, c + 6));
        assert_eq!(gt_crop.get(r, c), gt_full.get(rn, cn));
        assert_eq!(
            cropped.image.get_pixel(c as u32, r as u32),
            full.image.get_pixel(cn as u32, rn as u32)
        );
        inside += 1;
    }
    assert!(inside > 200, "only {inside} points inside the crop");
}

fn k3(p: &nalgebra::Matrix3x4<f64>) -> Matrix3<f64> {
    p.fixed_view::<3, 3>(0, 0).into_owned()
}

fn project(k: &Matrix3<f64>, x: &Vector3<f64>) -> (f64, f64) {
    let h = k * x;
    (h.x / h.z, h.y / h.z)
}

#[test]
fn cropped_sets_read_as_stored_and_check_the_crop_size() {
    let l = layout();
    let f = CompletionFrame::ValSelection(l.selection[2].clone());
    let s = l.ds.read_sample(&f, Some(CROP)).unwrap();
    assert_eq!(s.size(), CROP);
    assert_eq!(s.crop, None);
    assert_eq!(s.k[(0, 2)], 16.3);
    let e =
        l.ds.read_sample(&f, Some(KITTI_CROP))
            .unwrap_err()
            .to_string();
    assert!(
        e.contains("velodyne_raw_0000000017_image_03.png") && e.contains("1216"),
        "{e}"
    );
    let t = l.ds.read_sample(&CompletionFrame::Test(1), None).unwrap();
    assert!(t.gt_m.is_none());
    let e =
        l.ds.read_gt(&CompletionFrame::Test(1))
            .unwrap_err()
            .to_string();
    assert!(e.contains("no") && e.contains("test"), "{e}");
}

#[test]
fn selection_only_reads_cropped_sets_and_names_the_missing_raw_root() {
    let l = layout();
    let ds = CompletionDataset::selection_only(&l.completion);
    assert!(ds
        .read_sample(&CompletionFrame::Test(0), Some(CROP))
        .is_ok());
    let f = CompletionFrame::Train(l.train[0].clone());
    let e = ds.read_sample(&f, None).unwrap_err().to_string();
    assert!(e.contains("raw root"), "{e}");
}

#[test]
fn bad_inputs_give_errors_naming_the_file() {
    let l = layout();
    // Missing GT.
    let f = CompletionFrame::Train(l.train[1].clone());
    let gt = l.ds.gt_path(&f).unwrap();
    std::fs::remove_file(&gt).unwrap();
    let e = l.ds.read_sample(&f, None).unwrap_err().to_string();
    assert!(
        e.contains(&gt.display().to_string()) && e.contains("missing"),
        "{e}"
    );

    // Truncated sparse PNG.
    let f = CompletionFrame::Train(l.train[2].clone());
    let sp = l.ds.sparse_path(&f);
    let bytes = std::fs::read(&sp).unwrap();
    std::fs::write(&sp, &bytes[..bytes.len() / 2]).unwrap();
    let e = l.ds.read_sparse(&f).unwrap_err().to_string();
    assert!(e.contains(&sp.display().to_string()), "{e}");

    // GT of another size than the sparse input.
    let f = CompletionFrame::Val(l.val[0].clone());
    let gt = l.ds.gt_path(&f).unwrap();
    write_depth_png(&gt, &DepthMap::zeros(CROP)).unwrap();
    let e = l.ds.read_sample(&f, None).unwrap_err().to_string();
    assert!(
        e.contains(&gt.display().to_string()) && e.contains("32x20"),
        "{e}"
    );

    // Missing RGB in the raw root.
    let f = CompletionFrame::Val(l.val[1].clone());
    let img = l.ds.image_path(&f).unwrap();
    std::fs::remove_file(&img).unwrap();
    let e = l.ds.read_sample(&f, None).unwrap_err().to_string();
    assert!(e.contains("0000000006.png") && e.contains("missing"), "{e}");

    // Malformed intrinsics.
    let f = CompletionFrame::ValSelection(l.selection[0].clone());
    let k = l.ds.intrinsics_path(&f).unwrap();
    std::fs::write(&k, "31 0 16.3\n0 32 six\n0 0 1\n").unwrap();
    let e = l.ds.read_sample(&f, None).unwrap_err().to_string();
    assert!(
        e.contains(&format!("{}:2:", k.display())) && e.contains("six"),
        "{e}"
    );

    // A missing set folder.
    std::fs::remove_dir_all(
        l.completion
            .join("depth_selection/test_depth_completion_anonymous"),
    )
    .unwrap();
    let e = l.ds.frames(CompletionSet::Test).unwrap_err().to_string();
    assert!(
        e.contains("test_depth_completion_anonymous/velodyne_raw"),
        "{e}"
    );
}

#[test]
fn intrinsics_files_round_trip_and_reject_malformed_text() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("k.txt");
    let k = Matrix3::new(
        721.5377, 0.0, 596.5593, 0.0, 721.5377, 149.854, 0.0, 0.0, 1.0,
    );
    write_intrinsics(&p, &k).unwrap();
    assert_eq!(read_intrinsics(&p).unwrap(), k);
    let multi = "7.215377e+02 0.000000e+00 5.965593e+02\n0 7.215377e+02 1.49854e2\n0 0 1\n";
    assert_eq!(parse_intrinsics(&p, multi).unwrap(), k);
    for (text, line, needle) in [
        ("1 0 0 0 1 0 0 0", 1, "found 8 numbers"),
        ("1 0 0\n0 1 0\n0 0 1 4\n", 3, "more than 9"),
        ("1 0 0 0 1 0\n0 0 2\n", 2, "0 0 1"),
        ("1 0 0 0 1 0 0 0 nan", 1, "not finite"),
        ("-1 0 0 0 1 0 0 0 1", 1, "positive"),
        ("", 1, "found 0 numbers"),
    ] {
        let e = parse_intrinsics(&p, text).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("{}:{line}:", p.display())) && e.contains(needle),
            "{text:?}: {e}"
        );
    }
    let e = read_intrinsics(&dir.path().join("none.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.txt") && e.contains("missing"), "{e}");
}

#[test]
fn crop_window_moves_k_and_projections_by_the_offsets() {
    let c = CropWindow::kitti(ImageSize::new(1242, 375)).unwrap();
    assert_eq!((c.left, c.top, c.size), (13, 23, KITTI_CROP));
    let calib = calibration();
    for cam in [Camera::Left, Camera::Right] {
        let p = calib.camera(cam).unwrap().p_rect;
        let pc = c.crop_projection(&p);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let x = nalgebra::Vector4::new(
                rng.gen_range(-8.0..8.0),
                rng.gen_range(-3.0..3.0),
                rng.gen_range(2.0..40.0),
                1.0,
            );
            let (a, b) = (p * x, pc * x);
            assert!((b.z - a.z).abs() < 1e-12, "depth changed by the crop");
            assert!((b.x / b.z - (a.x / a.z - 13.0)).abs() < 1e-9);
            assert!((b.y / b.z - (a.y / a.z - 23.0)).abs() < 1e-9);
        }
    }
    let d = DepthMap::from_vec(NATIVE, (0..NATIVE.area()).map(|i| i as f32).collect()).unwrap();
    let w = CropWindow::bottom_centre(NATIVE, CROP).unwrap();
    let cd = w.crop_depth(&d).unwrap();
    assert_eq!(cd.get(0, 0), d.get(7, 6));
    assert_eq!(cd.get(19, 31), d.get(26, 37));
    assert!(w.crop_depth(&DepthMap::zeros(CROP)).is_none());
}

#[test]
fn submissions_are_png16_named_like_the_inputs() {
    let l = layout();
    let out = tempfile::tempdir().unwrap();
    let writer = SubmissionWriter::new(out.path().join("sub")).with_size(Some(CROP));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for f in
        l.ds.frames(CompletionSet::ValSelection)
            .unwrap()
            .into_iter()
            .chain(l.ds.frames(CompletionSet::Test).unwrap())
    {
        let pred = random_depth(&mut rng, CROP, 1.0);
        let p = writer.write(&f, &pred).unwrap();
        assert_eq!(
            p.file_name().unwrap(),
            l.ds.sparse_path(&f).file_name().unwrap(),
            "named like the input"
        );
        assert_within_quantisation(&read_depth_png(&p).unwrap(), &pred, &p);
    }
    let names: Vec<_> = std::fs::read_dir(writer.dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names.len(), 5, "no temporary files left: {names:?}");
    // Sorted prediction names pair with sorted GT names, as the devkit matches them.
    let sel = l.ds.frames(CompletionSet::ValSelection).unwrap();
    let mut by_pred: Vec<_> = sel.iter().map(|f| (submission_file_name(f), f)).collect();
    let mut by_gt: Vec<_> = sel.iter().map(|f| (l.ds.gt_path(f).unwrap(), f)).collect();
    by_pred.sort();
    by_gt.sort();
    assert!(by_pred.iter().zip(&by_gt).all(|(a, b)| a.1 == b.1));

    let e = SubmissionWriter::new(out.path())
        .write(&CompletionFrame::Test(3), &DepthMap::zeros(CROP))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("0000000003.png") && e.contains("1216x352"),
        "{e}"
    );
}
