//! Synthetic KITTI-format drives: a ray-cast static street scene seen by the KITTI 2011_09_26
//! colour cameras and a simulated HDL-64E, written in the exact KITTI raw layout with dense
//! ground truth beside it. Everything is a deterministic function of [`SynthConfig`].
//!
//! Geometry contract: pixel (r, c) is the ray through (u, v) = (c, r) of the rectified camera
//! whose optical centre is `X_rect0 = −K⁻¹ · P_rect_0X[:, 3]`; its depth is camera z, which is
//! the `w` that `P_rect_0X · R_rect_00 · [R|T]` gives for a velodyne point. The calibration used
//! to render is bit-for-bit what the written files read back as.
//!
//! Layout written by [`generate_drive`] under `out`:
//! ```text
//! <date>/calib_{cam_to_cam,velo_to_cam,imu_to_velo}.txt
//! <date>/<date>_drive_NNNN_sync/image_0{2,3}/{timestamps.txt,data/%010d.png}
//! <date>/<date>_drive_NNNN_sync/velodyne_points/{timestamps{,_start,_end}.txt,data/%010d.bin}
//! <date>/<date>_drive_NNNN_sync/oxts/{dataformat.txt,timestamps.txt,data/%010d.txt}
//! <date>/<date>_drive_NNNN_sync/gt/{depth_02,depth_03}/%010d.npy   (f32 H×W camera-z metres, 0 = sky)
//! <date>/<date>_drive_NNNN_sync/gt/poses_02.txt                    (frame-0 camera 2 ← camera 2, 3×4 rows)
//! <date>/<date>_drive_NNNN_sync/gt/synth_config.json
//! splits/synth/{train,val,test}_files.txt                          (`<date>/<drive>_sync <frame> <l|r>`)
//! ```
#![warn(missing_docs)]

pub mod camera;
pub mod completion;
pub mod config;
mod geometry;
mod noise;
pub mod oxts;
pub mod scene;

pub use camera::{kitti_calibration, PinholeCamera, NATIVE_SIZE};
pub use config::{SplitFrames, SynthConfig};
pub use scene::{RenderedView, Scene};

use fd_geom::ImageSize;
use fd_kitti::atomic::{write_atomic, write_bytes_atomic};
use fd_kitti::split::write_split;
use fd_kitti::timestamps::{write_timestamps, Timestamp};
use fd_kitti::{Calibration, Camera, DriveId, FrameRef, KittiError};
use nalgebra::Matrix4;
use std::path::{Path, PathBuf};

/// What can go wrong while generating a drive.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    /// A setting is out of range or inconsistent.
    #[error("invalid synth config: {0}")]
    Config(String),
    /// Writing or re-reading a KITTI file failed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// An operating-system error on a path.
    #[error("{}: {cause}", .path.display())]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error (printed in the message, so not a `#[source]`: said once).
        cause: std::io::Error,
    },
    /// A frame index past the end of the drive.
    #[error("frame {frame} is out of range: the drive has {frames} frames")]
    FrameOutOfRange {
        /// The frame asked for.
        frame: usize,
        /// How many frames there are.
        frames: usize,
    },
    /// The written calibration did not read back to what was rendered with.
    #[error("{}: calibration read back differs from the one rendered with", .path.display())]
    CalibrationMismatch {
        /// The date folder.
        path: PathBuf,
    },
}

impl SynthError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            cause: source,
        }
    }
}

/// The settings a drive was generated with, relative to the drive folder; also marks a folder
/// as fd-synth output that a new run may replace.
pub const CONFIG_FILE: &str = "gt/synth_config.json";

/// Where a generated drive was written.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthDrive {
    /// The `--out` folder (the KITTI root holding `<date>/` and `splits/`).
    pub root: PathBuf,
    /// The date folder name, e.g. `2011_09_26`.
    pub date: String,
    /// The drive folder name, e.g. `2011_09_26_drive_0001_sync`.
    pub drive: String,
    /// `root/<date>`.
    pub date_dir: PathBuf,
    /// `root/<date>/<drive>`.
    pub drive_dir: PathBuf,
    /// `root/splits/synth`.
    pub split_dir: PathBuf,
    /// Number of frames.
    pub frames: usize,
    /// Image size of both colour cameras.
    pub size: ImageSize,
    /// Which frames each split file lists.
    pub splits: SplitFrames,
}

impl SynthDrive {
    /// `drive_dir/image_0X/data/%010d.png`.
    pub fn image_path(&self, cam: Camera, frame: usize) -> PathBuf {
        self.drive_dir
            .join(cam.folder())
            .join("data")
            .join(format!("{frame:010}.png"))
    }

    /// `drive_dir/velodyne_points/data/%010d.bin`.
    pub fn velodyne_path(&self, frame: usize) -> PathBuf {
        self.drive_dir
            .join("velodyne_points/data")
            .join(format!("{frame:010}.bin"))
    }

    /// `drive_dir/gt/depth_0X/%010d.npy` (camera 2 or 3).
    pub fn gt_depth_path(&self, cam: Camera, frame: usize) -> PathBuf {
        self.drive_dir
            .join(format!("gt/depth_{:02}", cam.index()))
            .join(format!("{frame:010}.npy"))
    }

    /// `drive_dir/gt/poses_02.txt`.
    pub fn poses_path(&self) -> PathBuf {
        self.drive_dir.join("gt/poses_02.txt")
    }

    /// `drive_dir/oxts/data/%010d.txt`.
    pub fn oxts_path(&self, frame: usize) -> PathBuf {
        self.drive_dir
            .join("oxts/data")
            .join(format!("{frame:010}.txt"))
    }
}

/// Writes RGB8 pixels as a PNG, atomically.
fn write_png(path: &Path, rgb: &[u8], size: ImageSize) -> Result<(), SynthError> {
    use image::ImageEncoder;
    write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(
                rgb,
                size.width as u32,
                size.height as u32,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(std::io::Error::other)
    })?;
    Ok(())
}

fn write_lines(path: &Path, lines: &[String]) -> Result<(), SynthError> {
    write_atomic(path, |w| {
        for l in lines {
            writeln!(w, "{l}")?;
        }
        Ok(())
    })?;
    Ok(())
}

/// The 12 numbers (row-major 3×4) of a pose line.
pub fn pose_line(m: &Matrix4<f64>) -> String {
    let mut v = Vec::with_capacity(12);
    for r in 0..3 {
        for c in 0..4 {
            v.push(format!("{:.12e}", m[(r, c)]));
        }
    }
    v.join(" ")
}

fn same_rig(a: &Calibration, b: &Calibration) -> bool {
    a.r_rect_00 == b.r_rect_00
        && a.cameras == b.cameras
        && a.cam0_from_velo == b.cam0_from_velo
        && a.velo_from_imu == b.velo_from_imu
}

/// Generates a drive under `out` (see the crate docs for the layout) and returns where it went.
/// `progress(done, total)` is called after each frame is written.
pub fn generate_drive(
    cfg: &SynthConfig,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<SynthDrive, SynthError> {
    cfg.validate()?;
    let date_dir = out.join(&cfg.date);
    let drive = cfg.drive_folder();
    let drive_dir = date_dir.join(&drive);
    let split_dir = out.join("splits/synth");

    // A previous synthetic drive in the same place is replaced whole, so no frame of a longer
    // earlier run survives beside the new time stamps; anything else is left alone.
    if drive_dir.exists() {
        if drive_dir.join(CONFIG_FILE).is_file() {
            std::fs::remove_dir_all(&drive_dir).map_err(|e| SynthError::io(&drive_dir, e))?;
        } else {
            return Err(SynthError::Config(format!(
                "{} exists and is not a drive fd-synth wrote (no {CONFIG_FILE}); refusing to overwrite it",
                drive_dir.display()
            )));
        }
    }
    let calib = kitti_calibration(cfg.size());
    calib.write_dir(&date_dir)?;
    let read_back = Calibration::load_dir(&date_dir)?;
    if !same_rig(&calib, &read_back) {
        return Err(SynthError::CalibrationMismatch { path: date_dir });
    }
    let scene = Scene::with_calibration(cfg, read_back)?;
    let splits = SplitFrames::for_drive(cfg.frames, cfg.val_fraction, cfg.test_fraction);
    let result = SynthDrive {
        root: out.to_path_buf(),
        date: cfg.date.clone(),
        drive: drive.clone(),
        date_dir: date_dir.clone(),
        drive_dir: drive_dir.clone(),
        split_dir: split_dir.clone(),
        frames: cfg.frames,
        size: cfg.size(),
        splits: splits.clone(),
    };
    tracing::info!(
        "generating {} frames of {} at {} into {}",
        cfg.frames,
        drive,
        cfg.size(),
        drive_dir.display()
    );

    let packets = oxts::oxts_packets(&scene);
    for (frame, packet) in packets.iter().enumerate() {
        for cam in [Camera::Left, Camera::Right] {
            let view = scene.render_frame(frame, cam)?;
            write_png(&result.image_path(cam, frame), &view.rgb, view.size())?;
            fd_kitti::depth_io::write_depth_npy(&result.gt_depth_path(cam, frame), &view.depth_m)?;
        }
        let cloud = scene.lidar_scan(frame)?;
        fd_kitti::velodyne::write_bin(&result.velodyne_path(frame), &cloud)?;
        fd_kitti::oxts::write_oxts(&result.oxts_path(frame), packet)?;
        progress(frame + 1, cfg.frames);
    }

    // 10 Hz from 13:02:25 of the configured day; the velodyne sweep spans ±50 ms around it.
    let start = Timestamp::parse(&format!("{} 13:02:25", cfg.date.replace('_', "-")))
        .map_err(|e| SynthError::Config(format!("date `{}`: {e}", cfg.date)))?;
    let seconds: Vec<f64> = (0..cfg.frames)
        .map(|k| k as f64 * oxts::FRAME_PERIOD_S)
        .collect();
    for folder in ["image_02", "image_03", "oxts", "velodyne_points"] {
        write_timestamps(
            &drive_dir.join(folder).join("timestamps.txt"),
            &seconds,
            &start,
        )?;
    }
    for (name, shift_s) in [
        ("timestamps_start.txt", -0.05),
        ("timestamps_end.txt", 0.05),
    ] {
        write_timestamps(
            &drive_dir.join("velodyne_points").join(name),
            &seconds,
            &start.plus_seconds(shift_s),
        )?;
    }
    fd_kitti::oxts::write_dataformat(&drive_dir.join("oxts"))?;

    let poses: Vec<String> = (0..cfg.frames)
        .map(|k| scene.first_cam2_from_cam2(k).map(|m| pose_line(&m)))
        .collect::<Result<_, _>>()?;
    write_lines(&result.poses_path(), &poses)?;
    let json = serde_json::to_string_pretty(cfg)
        .map_err(|e| SynthError::Config(format!("cannot serialise the config: {e}")))?;
    write_bytes_atomic(&drive_dir.join(CONFIG_FILE), json.as_bytes())?;

    let drive_id = DriveId::new(&cfg.date, cfg.drive);
    let refs = |frames: &[usize], cams: &[Camera]| -> Vec<FrameRef> {
        frames
            .iter()
            .flat_map(|&f| {
                cams.iter()
                    .map(|&c| FrameRef::new(drive_id.clone(), f as u32, c))
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let both = [Camera::Left, Camera::Right];
    write_split(
        &split_dir.join("train_files.txt"),
        &refs(&splits.train, &both),
    )?;
    write_split(&split_dir.join("val_files.txt"), &refs(&splits.val, &both))?;
    write_split(
        &split_dir.join("test_files.txt"),
        &refs(&splits.test, &[Camera::Left]),
    )?;
    Ok(result)
}
