//! Per-frame outputs, each kind in its own folder under the output directory, every file
//! written through a temp file and a rename (fd-kitti's writers):
//!
//! ```text
//! <out>/depth_png/<name>.png     KITTI depth PNG16: round(metres·256), 0 = no value, ≥ 255.996 m clipped
//! <out>/depth_npy/<name>.npy     f32 H×W metres (camera z)
//! <out>/depth_color/<name>.png   magma on inverse depth (monodepth2's visualisation)
//! <out>/cloud_ply/<name>.ply     back-projected points (frame of `CloudOptions::ply_frame`), optional RGB
//! <out>/cloud_bin/<name>.bin     KITTI velodyne .bin (x, y, z, reflectance f32) in the velodyne frame
//! ```
//!
//! Point clouds: every pixel with a depth is lifted through the camera's own projection
//! (`X_rect = K⁻¹·(w·(c, r, 1)ᵀ − P[:, 3])`, pixel (r, c) centred on (u, v) = (c, r)), so a point
//! projected back with `image_from_velo` lands on the pixel it came from.

use std::path::{Path, PathBuf};
use std::time::Instant;

use fd_geom::DepthMap;
use fd_kitti::colormap::{write_colormap_png, ColorizeOptions};
use fd_kitti::depth_io::{write_depth_npy, write_depth_png};
use fd_kitti::pointcloud_io::{
    backproject_with_projection, write_kitti_bin, write_ply, ColoredCloud, PlyFormat, PointFrame,
    Reflectance,
};
use nalgebra::Vector4;
use serde::{Deserialize, Serialize};

use crate::{CameraCalib, InferError, Prediction};

/// Which points go into a cloud and in which frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CloudOptions {
    /// Drop points deeper than this (camera z, metres).
    pub max_depth_m: Option<f32>,
    /// Drop points higher than this above the velodyne (velodyne z, metres); Pseudo-LiDAR's
    /// `generate_lidar.py` keeps z < 1 m.
    pub max_height_m: Option<f32>,
    /// Keep every n-th pixel along rows and columns (1 = all).
    pub stride: usize,
    /// Frame of the PLY points (the `.bin` is always in the velodyne frame).
    pub ply_frame: PointFrame,
    /// Colour PLY points with the image.
    pub ply_rgb: bool,
    /// PLY encoding.
    pub ply_format: PlyFormat,
    /// Fourth value of the `.bin` points.
    pub reflectance: Reflectance,
}

impl Default for CloudOptions {
    fn default() -> Self {
        Self {
            max_depth_m: None,
            max_height_m: None,
            stride: 1,
            ply_frame: PointFrame::Velodyne,
            ply_rgb: true,
            ply_format: PlyFormat::BinaryLittleEndian,
            reflectance: Reflectance::Zero,
        }
    }
}

/// Which files to write and their folder names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutputOptions {
    /// Folder of KITTI PNG16 depth (`None` = not written).
    pub depth_png: Option<String>,
    /// Folder of `.npy` depth.
    pub depth_npy: Option<String>,
    /// Folder of colour-mapped PNGs.
    pub depth_color: Option<String>,
    /// Folder of PLY clouds.
    pub cloud_ply: Option<String>,
    /// Folder of velodyne-frame KITTI `.bin` clouds.
    pub cloud_bin: Option<String>,
    /// Cloud settings.
    pub cloud: CloudOptions,
    /// Colour-map settings.
    pub colorize: ColorizeOptions,
}

impl OutputOptions {
    /// Nothing selected; enable kinds with the `with_*` builders.
    pub fn none() -> Self {
        Self {
            depth_png: None,
            depth_npy: None,
            depth_color: None,
            cloud_ply: None,
            cloud_bin: None,
            cloud: CloudOptions::default(),
            colorize: ColorizeOptions::default(),
        }
    }

    /// Every kind, default folder names.
    pub fn all() -> Self {
        Self::none()
            .with_depth_png()
            .with_depth_npy()
            .with_depth_color()
            .with_cloud_ply()
            .with_cloud_bin()
    }

    /// Adds `depth_png/`.
    pub fn with_depth_png(mut self) -> Self {
        self.depth_png = Some("depth_png".into());
        self
    }

    /// Adds `depth_npy/`.
    pub fn with_depth_npy(mut self) -> Self {
        self.depth_npy = Some("depth_npy".into());
        self
    }

    /// Adds `depth_color/`.
    pub fn with_depth_color(mut self) -> Self {
        self.depth_color = Some("depth_color".into());
        self
    }

    /// Adds `cloud_ply/`.
    pub fn with_cloud_ply(mut self) -> Self {
        self.cloud_ply = Some("cloud_ply".into());
        self
    }

    /// Adds `cloud_bin/`.
    pub fn with_cloud_bin(mut self) -> Self {
        self.cloud_bin = Some("cloud_bin".into());
        self
    }
}

/// The files written for one frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WrittenFiles {
    /// Every file, in the order written.
    pub paths: Vec<PathBuf>,
    /// PNG16 pixels deeper than 255.996 m (stored as 65535).
    pub png_clipped: usize,
    /// Points written to the clouds.
    pub cloud_points: usize,
}

/// Writes the selected outputs of each frame under one folder.
#[derive(Debug, Clone)]
pub struct FrameWriter {
    out_dir: PathBuf,
    opts: OutputOptions,
}

fn check_name(name: &str) -> Result<(), InferError> {
    let bad = name.is_empty()
        || name == "."
        || name == ".."
        || name.contains(['/', '\\'])
        || name.chars().any(char::is_control);
    if bad {
        return Err(InferError::Config(format!(
            "frame name `{name}` cannot be a file name (empty, `..`, or contains a path separator)"
        )));
    }
    Ok(())
}

/// The points of `depth_m` lifted through `calib` into `frame` (velodyne, rect, or the camera's
/// own rectified frame), filtered by `opts`; colours from `image` when given.
pub fn point_cloud(
    depth_m: &DepthMap,
    calib: &CameraCalib,
    frame: PointFrame,
    image: Option<&fd_kitti::RgbImage>,
    opts: &CloudOptions,
) -> Result<ColoredCloud, InferError> {
    let stride = opts.stride.max(1);
    let mut masked = depth_m.clone();
    let w = masked.width();
    for (i, v) in masked.as_mut_slice().iter_mut().enumerate() {
        let keep_px = (i / w).is_multiple_of(stride) && (i % w).is_multiple_of(stride);
        let keep_depth = opts.max_depth_m.is_none_or(|m| *v <= m);
        if !(keep_px && keep_depth) {
            *v = 0.0;
        }
    }
    let mut cloud = backproject_with_projection(&masked, &calib.p_rect, image).map_err(|e| {
        InferError::BadCalibration {
            calib: calib.source.clone(),
            reason: e.to_string(),
        }
    })?;
    let velo_from_rect = calib.velo_from_rect()?;
    let to_frame = match frame {
        PointFrame::Rect => None,
        PointFrame::Camera => Some(calib.camera_from_rect()?),
        PointFrame::Velodyne => Some(velo_from_rect),
    };
    let mut keep = Vec::with_capacity(cloud.len());
    for p in &mut cloud.points_m {
        let rect = Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
        let height_ok = opts
            .max_height_m
            .is_none_or(|h| (velo_from_rect * rect).z < f64::from(h));
        keep.push(height_ok);
        if let Some(m) = &to_frame {
            let v = m * rect;
            *p = [v.x as f32, v.y as f32, v.z as f32];
        }
    }
    if keep.iter().any(|k| !k) {
        let mut it = keep.iter();
        cloud.points_m.retain(|_| *it.next().unwrap_or(&false));
        let mut it = keep.iter();
        cloud.pixels.retain(|_| *it.next().unwrap_or(&false));
        if let Some(c) = cloud.colors.as_mut() {
            let mut it = keep.iter();
            c.retain(|_| *it.next().unwrap_or(&false));
        }
    }
    cloud.frame = frame;
    Ok(cloud)
}

impl FrameWriter {
    /// A writer into `out_dir` (created on the first write).
    pub fn new(out_dir: impl Into<PathBuf>, opts: OutputOptions) -> Self {
        Self {
            out_dir: out_dir.into(),
            opts,
        }
    }

    /// The output folder.
    pub fn out_dir(&self) -> &Path {
        &self.out_dir
    }

    /// The options.
    pub fn options(&self) -> &OutputOptions {
        &self.opts
    }

    fn path(&self, dir: &Option<String>, name: &str, ext: &str) -> Option<PathBuf> {
        dir.as_ref()
            .map(|d| self.out_dir.join(d).join(format!("{name}.{ext}")))
    }

    /// Where `name`'s PNG16 depth goes (when selected).
    pub fn depth_png_path(&self, name: &str) -> Option<PathBuf> {
        self.path(&self.opts.depth_png, name, "png")
    }

    /// Every file the selected outputs of `name` go to.
    pub fn output_paths(&self, name: &str) -> Vec<PathBuf> {
        let o = &self.opts;
        [
            self.path(&o.depth_png, name, "png"),
            self.path(&o.depth_npy, name, "npy"),
            self.path(&o.depth_color, name, "png"),
            self.path(&o.cloud_ply, name, "ply"),
            self.path(&o.cloud_bin, name, "bin"),
        ]
        .into_iter()
        .flatten()
        .collect()
    }

    /// Whether every selected output of `name` exists (a resumed job skips the frame). Files
    /// are written whole (temp file, then rename), so one that exists is complete.
    pub fn has_outputs(&self, name: &str) -> bool {
        let paths = self.output_paths(name);
        !paths.is_empty() && paths.iter().all(|p| p.is_file())
    }

    /// Where `name`'s velodyne `.bin` goes (when selected).
    pub fn cloud_bin_path(&self, name: &str) -> Option<PathBuf> {
        self.path(&self.opts.cloud_bin, name, "bin")
    }

    /// Writes the selected outputs of `pred`; adds the time to `pred.timings.write`.
    pub fn write(&self, pred: &mut Prediction) -> Result<WrittenFiles, InferError> {
        let t = Instant::now();
        check_name(&pred.name)?;
        let o = &self.opts;
        let name = pred.name.as_str();
        let mut out = WrittenFiles::default();
        if let Some(p) = self.path(&o.depth_png, name, "png") {
            out.png_clipped = write_depth_png(&p, &pred.depth_m)?.clamped;
            out.paths.push(p);
        }
        if let Some(p) = self.path(&o.depth_npy, name, "npy") {
            write_depth_npy(&p, &pred.depth_m)?;
            out.paths.push(p);
        }
        if let Some(p) = self.path(&o.depth_color, name, "png") {
            write_colormap_png(&p, &pred.depth_m, &o.colorize)?;
            out.paths.push(p);
        }
        if let Some(p) = self.path(&o.cloud_ply, name, "ply") {
            let image = o.cloud.ply_rgb.then_some(&pred.image);
            let cloud = point_cloud(
                &pred.depth_m,
                &pred.calib,
                o.cloud.ply_frame,
                image,
                &o.cloud,
            )?;
            write_ply(&p, &cloud, o.cloud.ply_format)?;
            out.cloud_points = cloud.len();
            out.paths.push(p);
        }
        if let Some(p) = self.path(&o.cloud_bin, name, "bin") {
            let grey = o.cloud.reflectance == Reflectance::Grey;
            let cloud = point_cloud(
                &pred.depth_m,
                &pred.calib,
                PointFrame::Velodyne,
                grey.then_some(&pred.image),
                &o.cloud,
            )?;
            write_kitti_bin(&p, &cloud, o.cloud.reflectance)?;
            out.cloud_points = cloud.len();
            out.paths.push(p);
        }
        pred.timings.write += t.elapsed();
        Ok(out)
    }
}
