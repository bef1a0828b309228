//! A generated drive rewritten in the KITTI depth-completion layout (see
//! [`fd_kitti::completion`]), so completion readers, evaluation and submission export can run on
//! synthetic data with known ground truth.
//!
//! What [`write_completion_layout`] writes under `out` (the drive itself stays the raw root the
//! train/val RGB and calibration are read from):
//! ```text
//! data_depth_velodyne/{train,val}/<drive>/proj_depth/velodyne_raw/image_0{2,3}/%010d.png
//! data_depth_annotated/{train,val}/<drive>/proj_depth/groundtruth/image_0{2,3}/%010d.png
//! depth_selection/val_selection_cropped/{image,velodyne_raw,groundtruth_depth,intrinsics}/…
//! depth_selection/test_depth_completion_anonymous/{image,velodyne_raw,intrinsics}/%010d.*
//! synth_test_groundtruth/%010d.png      (the test set's cropped GT, which KITTI keeps secret)
//! synth_test_sources.txt                (line i: `<date>/<drive> <frame> l`, the source of test i)
//! synth_completion.json                 (the options used; marks the folder as fd-synth output)
//! ```
//!
//! - velodyne_raw: the drive's full 64-beam scan (`velodyne_points/*.bin`, read back from disk)
//!   projected into each camera with `P_rect_0X · R_rect_00 · [R|T]` at the native size, camera-z
//!   depth. The pixel rule defaults to [`PixelConvention::Centered`], the synthetic renderer's
//!   own (pixel (r, c) is the ray through (u, v) = (c, r)), so LiDAR pixels agree with the GT.
//! - groundtruth: the dense rendered GT (camera z) at every pixel with `0 < depth ≤
//!   gt_max_depth_m` (sky and farther surfaces are 0). It is denser than KITTI's accumulated GT,
//!   which only makes the metrics less noisy.
//! - The synthetic drive is one drive; its split's train frames go to `train`, its val frames to
//!   `val` and to the val selection (both cameras), its test frames (camera 2) to the test set.
//! - The cropped sets use [`CropWindow::bottom_centre`] with [`CompletionLayoutOptions::crop`]
//!   (default [`KITTI_CROP`], 1216×352, which needs a drive of at least that size such as the
//!   default 1242×375; small test drives pass a smaller crop, e.g. 300×80 for 320×96). Their
//!   intrinsics files hold `T · K`, K being the left 3×3 block of the written `P_rect_0X`.

use crate::{SynthDrive, SynthError};
use fd_geom::projection::{project_velodyne, DepthKind, PixelConvention, ProjectionOptions};
use fd_geom::{DepthMap, ImageSize};
use fd_kitti::atomic::write_bytes_atomic;
use fd_kitti::completion::{
    k_of_projection, selection_stem, write_intrinsics, CompletionDataset, CompletionFrame,
    CompletionSet, CropWindow, SelectionKind, KITTI_CROP,
};
use fd_kitti::depth_io::{read_depth_npy, write_depth_png};
use fd_kitti::image_io::{read_rgb, write_png};
use fd_kitti::{Calibration, Camera, DriveId, FrameRef};
use std::path::{Path, PathBuf};

/// Marks a completion folder as fd-synth output (and records the options used).
pub const COMPLETION_MARKER: &str = "synth_completion.json";
/// The test set's hidden ground truth, `%010d.png`, cropped.
pub const TEST_GT_DIR: &str = "synth_test_groundtruth";
/// The split-file line of each test index's source frame.
pub const TEST_SOURCES_FILE: &str = "synth_test_sources.txt";

/// The folders [`write_completion_layout`] owns under `out` (replaced on a rerun).
const OWNED: [&str; 4] = [
    fd_kitti::completion::VELODYNE_DIR,
    fd_kitti::completion::ANNOTATED_DIR,
    "depth_selection",
    TEST_GT_DIR,
];

/// How to write the completion layout.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CompletionLayoutOptions {
    /// Size of the val selection and test frames (KITTI: 1216×352).
    pub crop: ImageSize,
    /// How the scan is projected (default camera z, centred pixels; see the module docs).
    pub projection: ProjectionOptions,
    /// GT pixels deeper than this are written as 0 (no value).
    pub gt_max_depth_m: f32,
    /// Drive frames of `train` (both cameras).
    pub train_frames: Vec<usize>,
    /// Drive frames of `val` (both cameras).
    pub val_frames: Vec<usize>,
    /// Drive frames of the val selection (both cameras).
    pub selection_frames: Vec<usize>,
    /// Drive frames of the test set (camera 2), numbered 0, 1, … in this order.
    pub test_frames: Vec<usize>,
}

impl CompletionLayoutOptions {
    /// The KITTI crop, centred pixels, GT up to 100 m (about the HDL-64's useful range), and the
    /// drive's own split: train → train, val → val and val selection, test → test.
    pub fn for_drive(drive: &SynthDrive) -> Self {
        Self {
            crop: KITTI_CROP,
            projection: ProjectionOptions {
                depth: DepthKind::CameraZ,
                pixel: PixelConvention::Centered,
            },
            gt_max_depth_m: 100.0,
            train_frames: drive.splits.train.clone(),
            val_frames: drive.splits.val.clone(),
            selection_frames: drive.splits.val.clone(),
            test_frames: drive.splits.test.clone(),
        }
    }

    /// The same options with another crop size.
    pub fn with_crop(mut self, crop: ImageSize) -> Self {
        self.crop = crop;
        self
    }

    /// The same options with the frames just before and after each train frame added to
    /// `train` (unless they belong to another set), so every train frame has the previous and
    /// next frame a self-supervised trainer's triplets need, as in KITTI's own train drives.
    pub fn with_train_neighbours(mut self) -> Self {
        let taken: std::collections::BTreeSet<usize> = self
            .val_frames
            .iter()
            .chain(&self.selection_frames)
            .chain(&self.test_frames)
            .copied()
            .collect();
        let mut train: std::collections::BTreeSet<usize> =
            self.train_frames.iter().copied().collect();
        for &f in &self.train_frames {
            for n in [f.checked_sub(1), f.checked_add(1)].into_iter().flatten() {
                if !taken.contains(&n) {
                    train.insert(n);
                }
            }
        }
        self.train_frames = train.into_iter().collect();
        self
    }
}

/// What [`write_completion_layout`] wrote.
#[derive(Debug, Clone)]
pub struct SynthCompletion {
    /// The completion root (`out`).
    pub root: PathBuf,
    /// The KITTI raw root holding the drive (RGB and calibration of train/val frames).
    pub raw_root: PathBuf,
    /// Where the cropped sets sit in the native image.
    pub crop: CropWindow,
    /// The frames of each set, sorted as [`CompletionDataset::frames`] lists them.
    pub train: Vec<CompletionFrame>,
    /// Val frames.
    pub val: Vec<CompletionFrame>,
    /// Val-selection frames.
    pub selection: Vec<CompletionFrame>,
    /// Test frames (indices 0..n).
    pub test: Vec<CompletionFrame>,
    /// The drive frame behind each test index.
    pub test_sources: Vec<FrameRef>,
}

impl SynthCompletion {
    /// The layout as a dataset (with the drive as raw root).
    pub fn dataset(&self) -> CompletionDataset {
        CompletionDataset::new(&self.root, &self.raw_root)
    }

    /// The written frames of `set`.
    pub fn frames(&self, set: CompletionSet) -> &[CompletionFrame] {
        match set {
            CompletionSet::Train => &self.train,
            CompletionSet::Val => &self.val,
            CompletionSet::ValSelection => &self.selection,
            CompletionSet::Test => &self.test,
        }
    }

    /// The hidden, cropped GT of test index `index`.
    pub fn test_gt_path(&self, index: u32) -> PathBuf {
        test_gt_path(&self.root, index)
    }
}

/// `<root>/synth_test_groundtruth/%010d.png`.
pub fn test_gt_path(root: &Path, index: u32) -> PathBuf {
    root.join(TEST_GT_DIR).join(format!("{index:010}.png"))
}

/// One camera frame of the drive, prepared at the native size.
struct NativeFrame {
    sparse_m: DepthMap,
    gt_m: DepthMap,
    k: nalgebra::Matrix3<f64>,
}

fn native_frame(
    drive: &SynthDrive,
    calib: &Calibration,
    opts: &CompletionLayoutOptions,
    frame: usize,
    camera: Camera,
) -> Result<NativeFrame, SynthError> {
    let cam = calib.camera(camera)?;
    let scan = fd_kitti::velodyne::read_bin(&drive.velodyne_path(frame))?;
    let sparse = project_velodyne(
        &scan.cloud,
        &calib.image_from_velo(camera)?,
        cam.size,
        &opts.projection,
    );
    let gt_path = drive.gt_depth_path(camera, frame);
    let mut gt = read_depth_npy(&gt_path)?;
    if gt.size() != cam.size {
        return Err(SynthError::Kitti(fd_kitti::KittiError::malformed(
            &gt_path,
            format!(
                "GT is {} but S_rect_{:02} is {}",
                gt.size(),
                camera.index(),
                cam.size
            ),
        )));
    }
    for d in gt.as_mut_slice() {
        if !(d.is_finite() && *d > 0.0 && *d <= opts.gt_max_depth_m) {
            *d = 0.0;
        }
    }
    Ok(NativeFrame {
        sparse_m: sparse.to_depth_map(),
        gt_m: gt,
        k: k_of_projection(&cam.p_rect),
    })
}

fn prepare_out(out: &Path) -> Result<(), SynthError> {
    if out.join(COMPLETION_MARKER).is_file() {
        for dir in OWNED {
            let d = out.join(dir);
            if d.exists() {
                std::fs::remove_dir_all(&d).map_err(|e| SynthError::io(&d, e))?;
            }
        }
        return Ok(());
    }
    let busy = OWNED.iter().any(|d| out.join(d).exists());
    if busy {
        return Err(SynthError::Config(format!(
            "{} already holds a completion layout that fd-synth did not write (no {COMPLETION_MARKER}); refusing to overwrite it",
            out.display()
        )));
    }
    Ok(())
}

/// Writes the frames of a generated drive in the depth-completion layout under `out` (see the
/// module docs) and returns what went where. A previous fd-synth layout in `out` is replaced;
/// another completion layout there is an error. `progress(done, total)` counts camera frames.
pub fn write_completion_layout(
    drive: &SynthDrive,
    out: &Path,
    opts: &CompletionLayoutOptions,
    progress: &dyn Fn(usize, usize),
) -> Result<SynthCompletion, SynthError> {
    let window = CropWindow::bottom_centre(drive.size, opts.crop).ok_or_else(|| {
        SynthError::Config(format!(
            "the drive is {} and cannot be cropped to {}: generate it at least that large \
             (e.g. 1242x375 for the KITTI crop) or pass a smaller crop",
            drive.size, opts.crop
        ))
    })?;
    for (name, frames) in [
        ("train_frames", &opts.train_frames),
        ("val_frames", &opts.val_frames),
        ("selection_frames", &opts.selection_frames),
        ("test_frames", &opts.test_frames),
    ] {
        if let Some(&f) = frames.iter().find(|&&f| f >= drive.frames) {
            return Err(SynthError::Config(format!(
                "{name}: frame {f} is out of range: the drive has {} frames",
                drive.frames
            )));
        }
    }
    if opts.gt_max_depth_m.is_nan() || opts.gt_max_depth_m <= 0.0 {
        return Err(SynthError::Config(format!(
            "gt_max_depth_m must be > 0, got {}",
            opts.gt_max_depth_m
        )));
    }
    prepare_out(out)?;
    let json = serde_json::to_string_pretty(opts)
        .map_err(|e| SynthError::Config(format!("cannot serialise the options: {e}")))?;
    write_bytes_atomic(&out.join(COMPLETION_MARKER), json.as_bytes())?;

    let calib = Calibration::load_dir(&drive.date_dir)?;
    let ds = CompletionDataset::new(out, &drive.root);
    let drive_id = DriveId::parse(&format!("{}/{}", drive.date, drive.drive))
        .map_err(|e| SynthError::Config(e.to_string()))?;
    let both = [Camera::Left, Camera::Right];
    let total = 2 * (opts.train_frames.len() + opts.val_frames.len() + opts.selection_frames.len())
        + opts.test_frames.len();
    let mut done = 0;
    let mut tick = || {
        done += 1;
        progress(done, total);
    };

    let mut result = SynthCompletion {
        root: out.to_path_buf(),
        raw_root: drive.root.clone(),
        crop: window,
        train: Vec::new(),
        val: Vec::new(),
        selection: Vec::new(),
        test: Vec::new(),
        test_sources: Vec::new(),
    };
    for (set, frames) in [
        (CompletionSet::Train, &opts.train_frames),
        (CompletionSet::Val, &opts.val_frames),
    ] {
        for &f in frames {
            for camera in both {
                let r = FrameRef::new(drive_id.clone(), f as u32, camera);
                let frame = match set {
                    CompletionSet::Train => CompletionFrame::Train(r),
                    _ => CompletionFrame::Val(r),
                };
                let native = native_frame(drive, &calib, opts, f, camera)?;
                write_depth_png(&ds.sparse_path(&frame), &native.sparse_m)?;
                write_depth_png(&gt_path(&ds, &frame)?, &native.gt_m)?;
                match set {
                    CompletionSet::Train => result.train.push(frame),
                    _ => result.val.push(frame),
                }
                tick();
            }
        }
    }
    let crop_err = |what: &str| SynthError::Config(format!("{what} does not match the drive size"));
    for &f in &opts.selection_frames {
        for camera in both {
            let r = FrameRef::new(drive_id.clone(), f as u32, camera);
            let frame = CompletionFrame::ValSelection(r.clone());
            let native = native_frame(drive, &calib, opts, f, camera)?;
            let sparse = window
                .crop_depth(&native.sparse_m)
                .ok_or_else(|| crop_err("LiDAR map"))?;
            let gt = window
                .crop_depth(&native.gt_m)
                .ok_or_else(|| crop_err("GT"))?;
            let rgb = read_rgb(&drive.image_path(camera, f))?;
            let rgb = window.crop_rgb(&rgb).ok_or_else(|| crop_err("image"))?;
            write_depth_png(&ds.sparse_path(&frame), &sparse)?;
            write_depth_png(&gt_path(&ds, &frame)?, &gt)?;
            write_png(
                &ds.cropped_dir(CompletionSet::ValSelection, "image")
                    .join(format!("{}.png", selection_stem(&r, SelectionKind::Image))),
                &rgb,
            )?;
            write_intrinsics(&intrinsics_path(&ds, &frame)?, &window.crop_k(&native.k))?;
            result.selection.push(frame);
            tick();
        }
    }
    let mut sources = Vec::with_capacity(opts.test_frames.len());
    for (i, &f) in opts.test_frames.iter().enumerate() {
        let index =
            u32::try_from(i).map_err(|_| SynthError::Config("too many test frames".into()))?;
        let frame = CompletionFrame::Test(index);
        let native = native_frame(drive, &calib, opts, f, Camera::Left)?;
        let sparse = window
            .crop_depth(&native.sparse_m)
            .ok_or_else(|| crop_err("LiDAR map"))?;
        let gt = window
            .crop_depth(&native.gt_m)
            .ok_or_else(|| crop_err("GT"))?;
        let rgb = read_rgb(&drive.image_path(Camera::Left, f))?;
        let rgb = window.crop_rgb(&rgb).ok_or_else(|| crop_err("image"))?;
        write_depth_png(&ds.sparse_path(&frame), &sparse)?;
        write_depth_png(&test_gt_path(out, index), &gt)?;
        write_png(
            &ds.cropped_dir(CompletionSet::Test, "image")
                .join(format!("{index:010}.png")),
            &rgb,
        )?;
        write_intrinsics(&intrinsics_path(&ds, &frame)?, &window.crop_k(&native.k))?;
        let source = FrameRef::new(drive_id.clone(), f as u32, Camera::Left);
        sources.push(source.to_string());
        result.test_sources.push(source);
        result.test.push(frame);
        tick();
    }
    let mut text = sources.join("\n");
    if !text.is_empty() {
        text.push('\n');
    }
    write_bytes_atomic(&out.join(TEST_SOURCES_FILE), text.as_bytes())?;
    result.train.sort();
    result.val.sort();
    result.selection.sort();
    tracing::info!(
        "completion layout of {} written to {} ({} train, {} val, {} selection, {} test frames, crop {})",
        drive.drive,
        out.display(),
        result.train.len(),
        result.val.len(),
        result.selection.len(),
        result.test.len(),
        opts.crop
    );
    Ok(result)
}

fn gt_path(ds: &CompletionDataset, frame: &CompletionFrame) -> Result<PathBuf, SynthError> {
    ds.gt_path(frame)
        .ok_or_else(|| SynthError::Config(format!("{frame} has no ground-truth file")))
}

fn intrinsics_path(ds: &CompletionDataset, frame: &CompletionFrame) -> Result<PathBuf, SynthError> {
    ds.intrinsics_path(frame)
        .ok_or_else(|| SynthError::Config(format!("{frame} has no intrinsics file")))
}
