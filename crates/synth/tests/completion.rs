//! A generated drive written in the depth-completion layout and read back with fd-kitti's reader.

use fd_geom::projection::project_velodyne;
use fd_geom::{DepthMap, ImageSize};
use fd_kitti::completion::{
    read_intrinsics, CompletionFrame, CompletionSet, CropWindow, SubmissionWriter,
};
use fd_kitti::depth_io::{read_depth_npy, read_depth_png};
use fd_kitti::image_io::read_rgb;
use fd_kitti::{Calibration, Camera};
use fd_synth::completion::{write_completion_layout, CompletionLayoutOptions, SynthCompletion};
use fd_synth::{generate_drive, SynthConfig, SynthDrive};
use std::path::Path;
use std::sync::OnceLock;

/// 320×96 drive cropped to 300×80: left = (320 − 300)/2 = 10, top = 96 − 80 = 16.
const CROP: ImageSize = ImageSize::new(300, 80);

fn drive() -> &'static SynthDrive {
    static DRIVE: OnceLock<SynthDrive> = OnceLock::new();
    DRIVE.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fd-synth-completion-drive");
        let _ = std::fs::remove_dir_all(&out);
        let cfg = SynthConfig {
            frames: 8,
            seed: 11,
            width: 320,
            height: 96,
            ..SynthConfig::default()
        };
        generate_drive(&cfg, &out, &|_, _| {}).expect("generate the test drive")
    })
}

fn options() -> CompletionLayoutOptions {
    CompletionLayoutOptions::for_drive(drive()).with_crop(CROP)
}

/// One layout shared by the read-only tests.
fn layout() -> &'static SynthCompletion {
    static LAYOUT: OnceLock<SynthCompletion> = OnceLock::new();
    LAYOUT.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fd-synth-completion");
        let _ = std::fs::remove_dir_all(&out);
        write_completion_layout(drive(), &out, &options(), &|_, _| {}).expect("write the layout")
    })
}

fn calib() -> Calibration {
    Calibration::load_dir(&drive().date_dir).unwrap()
}

fn assert_within_quantisation(read: &DepthMap, expected: &DepthMap, what: &str) {
    assert_eq!(read.size(), expected.size(), "{what}");
    let mut valid = 0;
    for (a, b) in read.as_slice().iter().zip(expected.as_slice()) {
        assert!(
            (a - b).abs() <= 0.5 / 256.0 + 1e-5,
            "{what}: read {a}, expected {b}"
        );
        valid += usize::from(*b > 0.0);
    }
    assert!(valid > 0, "{what}: no valid pixels");
}

/// The scan of `frame` projected into `cam` the way the layout's options say, at native size.
fn native_lidar(frame: usize, cam: Camera) -> DepthMap {
    let c = calib();
    let scan = fd_kitti::velodyne::read_bin(&drive().velodyne_path(frame)).unwrap();
    project_velodyne(
        &scan.cloud,
        &c.image_from_velo(cam).unwrap(),
        drive().size,
        &options().projection,
    )
    .to_depth_map()
}

fn native_gt(frame: usize, cam: Camera) -> DepthMap {
    let mut gt = read_depth_npy(&drive().gt_depth_path(cam, frame)).unwrap();
    let max = options().gt_max_depth_m;
    for d in gt.as_mut_slice() {
        if *d > max {
            *d = 0.0;
        }
    }
    gt
}

#[test]
fn reader_lists_the_written_frames() {
    let l = layout();
    let d = drive();
    let ds = l.dataset();
    for set in CompletionSet::ALL {
        assert_eq!(ds.frames(set).unwrap(), l.frames(set), "{set}");
    }
    assert_eq!(l.train.len(), 2 * d.splits.train.len());
    assert_eq!(l.val.len(), 2 * d.splits.val.len());
    assert_eq!(l.selection.len(), 2 * d.splits.val.len());
    assert_eq!(l.test.len(), d.splits.test.len());
    let frames: Vec<usize> = l.test_sources.iter().map(|r| r.frame as usize).collect();
    assert_eq!(frames, d.splits.test);
    let text = std::fs::read_to_string(l.root.join("synth_test_sources.txt")).unwrap();
    assert_eq!(text.lines().count(), l.test.len());
    assert_eq!((l.crop.left, l.crop.top, l.crop.size), (10, 16, CROP));
}

#[test]
fn depth_reads_back_as_written() {
    let l = layout();
    let ds = l.dataset();
    for f in l.train.iter().chain(&l.val).take(4) {
        let r = f.frame_ref().unwrap();
        let (frame, cam) = (r.frame as usize, r.camera);
        let s = ds.read_sample(f, None).unwrap();
        assert_within_quantisation(&s.sparse_m, &native_lidar(frame, cam), &f.to_string());
        assert_within_quantisation(
            s.gt_m.as_ref().unwrap(),
            &native_gt(frame, cam),
            &f.to_string(),
        );
        // Reading a train/val frame with the crop gives exactly the val-selection files' content.
        let c = ds.read_sample(f, Some(CROP)).unwrap();
        assert_eq!(c.crop, Some(l.crop));
        assert_eq!(c.sparse_m, l.crop.crop_depth(&s.sparse_m).unwrap());
    }
    let crop = l.crop;
    for f in &l.selection {
        let r = f.frame_ref().unwrap();
        let (frame, cam) = (r.frame as usize, r.camera);
        let s = ds.read_sample(f, Some(CROP)).unwrap();
        let what = f.to_string();
        assert_within_quantisation(
            &s.sparse_m,
            &crop.crop_depth(&native_lidar(frame, cam)).unwrap(),
            &what,
        );
        assert_within_quantisation(
            s.gt_m.as_ref().unwrap(),
            &crop.crop_depth(&native_gt(frame, cam)).unwrap(),
            &what,
        );
        let rgb = read_rgb(&drive().image_path(cam, frame)).unwrap();
        assert_eq!(s.image, crop.crop_rgb(&rgb).unwrap(), "{what}: image");
    }
    for (f, src) in l.test.iter().zip(&l.test_sources) {
        let CompletionFrame::Test(i) = f else {
            panic!("{f} is not a test frame")
        };
        let s = ds.read_sample(f, Some(CROP)).unwrap();
        assert!(s.gt_m.is_none());
        let gt = read_depth_png(&l.test_gt_path(*i)).unwrap();
        assert_within_quantisation(
            &gt,
            &crop
                .crop_depth(&native_gt(src.frame as usize, Camera::Left))
                .unwrap(),
            "test GT",
        );
    }
}

#[test]
fn selection_intrinsics_are_the_cropped_p_rect_k() {
    let l = layout();
    let ds = l.dataset();
    let c = calib();
    let mut n = 0;
    for f in l.selection.iter().chain(&l.test) {
        let cam = f.frame_ref().map_or(Camera::Left, |r| r.camera);
        let p = c.camera(cam).unwrap().p_rect;
        let k = read_intrinsics(&ds.intrinsics_path(f).unwrap()).unwrap();
        assert_eq!(k[(0, 0)], p[(0, 0)], "{f}");
        assert_eq!(k[(1, 1)], p[(1, 1)], "{f}");
        assert_eq!(k[(0, 2)], p[(0, 2)] - 10.0, "{f}");
        assert_eq!(k[(1, 2)], p[(1, 2)] - 16.0, "{f}");
        assert_eq!((k[(0, 1)], k[(1, 0)]), (p[(0, 1)], p[(1, 0)]));
        assert_eq!((k[(2, 0)], k[(2, 1)], k[(2, 2)]), (0.0, 0.0, 1.0));
        // Train/val K (from the raw calibration) cropped by the reader is the same matrix.
        n += 1;
    }
    assert_eq!(n, l.selection.len() + l.test.len());
    let f = &l.train[0];
    let s = ds.read_sample(f, Some(CROP)).unwrap();
    let p = c.camera(f.frame_ref().unwrap().camera).unwrap().p_rect;
    assert_eq!(s.k[(0, 2)], p[(0, 2)] - 10.0);
    assert_eq!(s.k[(1, 2)], p[(1, 2)] - 16.0);
}

/// Projecting the raw scan with the cropped projection `T · P_rect · R_rect · [R|T]` straight into
/// the crop gives the val selection's velodyne_raw (the points land on the same pixels), and
/// those pixels hold the same scene surface in the cropped GT.
#[test]
fn cropped_projection_lands_on_the_same_scene_points() {
    let l = layout();
    let ds = l.dataset();
    let c = calib();
    let mut compared = 0usize;
    let mut differ = 0usize;
    let mut rel_errors = Vec::new();
    for f in &l.selection {
        let r = f.frame_ref().unwrap();
        let scan = fd_kitti::velodyne::read_bin(&drive().velodyne_path(r.frame as usize)).unwrap();
        let p = l
            .crop
            .crop_projection(&c.image_from_velo(r.camera).unwrap());
        let direct = project_velodyne(&scan.cloud, &p, CROP, &options().projection).to_depth_map();
        let s = ds.read_sample(f, Some(CROP)).unwrap();
        let gt = s.gt_m.as_ref().unwrap();
        for ((&a, &b), &g) in direct
            .as_slice()
            .iter()
            .zip(s.sparse_m.as_slice())
            .zip(gt.as_slice())
        {
            if a > 0.0 || b > 0.0 {
                compared += 1;
                if (a > 0.0) != (b > 0.0) || (a - b).abs() > 0.5 / 256.0 + 1e-5 {
                    differ += 1;
                }
            }
            if b > 0.0 && g > 0.0 {
                rel_errors.push(((b - g) / g).abs());
            }
        }
    }
    assert!(compared > 1000, "only {compared} LiDAR pixels");
    // Only points within float rounding of a pixel boundary may round the other way.
    assert!(
        differ * 1000 <= compared,
        "{differ} of {compared} LiDAR pixels moved"
    );
    rel_errors.sort_by(f32::total_cmp);
    let median = rel_errors[rel_errors.len() / 2];
    assert!(median < 0.01, "median |LiDAR − GT|/GT = {median}");
}

#[test]
fn submissions_of_the_test_set_read_back() {
    let l = layout();
    let out = tempfile::tempdir().unwrap();
    let writer = SubmissionWriter::new(out.path()).with_size(Some(CROP));
    for f in &l.test {
        let CompletionFrame::Test(i) = f else {
            panic!("{f} is not a test frame")
        };
        let gt = read_depth_png(&l.test_gt_path(*i)).unwrap();
        let p = writer.write(f, &gt).unwrap();
        assert_eq!(p, out.path().join(format!("{i:010}.png")));
        assert_eq!(read_depth_png(&p).unwrap(), gt);
    }
}

#[test]
fn bad_requests_and_damaged_layouts_give_clear_errors() {
    let d = drive();
    let tmp = tempfile::tempdir().unwrap();
    // The KITTI crop does not fit a 320×96 drive.
    let e = write_completion_layout(
        d,
        tmp.path(),
        &CompletionLayoutOptions::for_drive(d),
        &|_, _| {},
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("1216x352") && e.contains("320x96"), "{e}");
    // A frame past the end.
    let mut opts = options();
    opts.test_frames.push(99);
    let e = write_completion_layout(d, tmp.path(), &opts, &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("test_frames") && e.contains("99"), "{e}");
    // A completion layout fd-synth did not write is left alone.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(foreign.join("depth_selection")).unwrap();
    let e = write_completion_layout(d, &foreign, &options(), &|_, _| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("refusing"), "{e}");

    // A small layout of its own (one frame per set), damaged after writing; a rerun repairs it.
    let mut opts = options();
    opts.train_frames.truncate(1);
    opts.val_frames.truncate(1);
    opts.selection_frames.truncate(1);
    opts.test_frames.truncate(1);
    let out = tmp.path().join("own");
    let l = write_completion_layout(d, &out, &opts, &|_, _| {}).unwrap();
    let ds = l.dataset();
    let f = &l.selection[0];
    let gt = ds.gt_path(f).unwrap();
    std::fs::remove_file(&gt).unwrap();
    let e = ds.read_sample(f, None).unwrap_err().to_string();
    assert!(e.contains(&gt.display().to_string()), "{e}");
    let k = ds.intrinsics_path(f).unwrap();
    std::fs::write(&k, "1 0 0 0 1 0 0 0\n").unwrap();
    let e = ds.intrinsics(f).unwrap_err().to_string();
    assert!(e.contains(&format!("{}:1:", k.display())), "{e}");
    let sp = ds.sparse_path(&l.train[0]);
    let bytes = std::fs::read(&sp).unwrap();
    std::fs::write(&sp, &bytes[..bytes.len() / 3]).unwrap();
    let e = ds.read_sparse(&l.train[0]).unwrap_err().to_string();
    assert!(e.contains(&sp.display().to_string()), "{e}");
    let again = write_completion_layout(d, &out, &opts, &|_, _| {}).unwrap();
    assert!(again.dataset().read_sample(f, Some(CROP)).is_ok());
    assert!(again.dataset().read_sparse(&l.train[0]).is_ok());
    let w = CropWindow::bottom_centre(d.size, CROP).unwrap();
    assert_eq!(w, again.crop);
}

/// The default options on a drive of KITTI's native size: the real 1216×352 crop (left 13,
/// top 23). Slow on a small machine, so opt-in.
#[test]
#[ignore = "renders a 1242x375 drive; run with --ignored"]
fn kitti_size_drive_gets_the_benchmark_crop() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        frames: 8,
        seed: 3,
        ..SynthConfig::default()
    };
    let t = std::time::Instant::now();
    let d = generate_drive(&cfg, &tmp.path().join("raw"), &|_, _| {}).unwrap();
    let gen_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let l = write_completion_layout(
        &d,
        &tmp.path().join("completion"),
        &CompletionLayoutOptions::for_drive(&d),
        &|_, _| {},
    )
    .unwrap();
    eprintln!(
        "generate {gen_s:.1} s, layout {:.1} s",
        t.elapsed().as_secs_f64()
    );
    assert_eq!((l.crop.left, l.crop.top), (13, 23));
    let ds = l.dataset();
    let f = &l.selection[0];
    let s = ds
        .read_sample(f, Some(fd_kitti::completion::KITTI_CROP))
        .unwrap();
    let p = Calibration::load_dir(&d.date_dir)
        .unwrap()
        .camera(f.frame_ref().unwrap().camera)
        .unwrap()
        .p_rect;
    assert_eq!(s.k[(0, 2)], p[(0, 2)] - 13.0);
    assert_eq!(s.k[(1, 2)], p[(1, 2)] - 23.0);
    let submission = SubmissionWriter::new(tmp.path().join("submission"));
    for f in &l.test {
        submission.write(f, &ds.read_sparse(f).unwrap()).unwrap();
    }
}

#[test]
fn train_neighbours_give_every_train_frame_its_triplet_without_touching_other_sets() {
    let base = options();
    let opts = base.clone().with_train_neighbours();
    let others: Vec<usize> = base
        .val_frames
        .iter()
        .chain(&base.selection_frames)
        .chain(&base.test_frames)
        .copied()
        .collect();
    for &f in &base.train_frames {
        for n in [f - 1, f, f + 1] {
            assert!(opts.train_frames.contains(&n), "frame {n} of {f}'s triplet");
        }
    }
    assert!(opts.train_frames.iter().all(|f| !others.contains(f)));
    assert_eq!(opts.train_frames.len(), base.train_frames.len() + 2);
    assert!(opts.train_frames.windows(2).all(|w| w[0] < w[1]));
}
