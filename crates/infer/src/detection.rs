//! Pseudo-LiDAR export for 3-D detection over a KITTI object layout.
//!
//! For every frame `%06d` of `<root>/<split>/image_2` (its `velodyne/%06d.bin` as the sparse
//! LiDAR input, `calib/%06d.txt` as calibration) it writes, under `<out>/<split>/`:
//!
//! ```text
//! <depth_dir>/%06d.png   KITTI depth PNG16 (uint16, metres·256, 0 = none) at the image size:
//!                        what PatchNet and FusionDepth's export_detection.py hand the detector
//! <cloud_dir>/%06d.bin   pseudo-LiDAR: every depth pixel back-projected with P2 and taken into
//!                        the velodyne frame through (R0_rect · Tr_velo_to_cam)⁻¹, as float32
//!                        (x, y, z, reflectance 0) — what Pseudo-LiDAR / Pseudo-LiDAR++ pipelines
//!                        (Frustum PointNets, AVOD, PointRCNN) read in place of `velodyne/`
//! ```
//!
//! Default names are `depth` and `pseudo-lidar_velodyne`; point the detector's velodyne folder
//! at the latter and keep the dataset's own `calib/`, `image_2/` and `label_2/`. Points higher
//! than 1 m above the velodyne are dropped by default, as Pseudo-LiDAR's `generate_lidar.py`
//! does. Depth is metric through the checkpoint's scale (or the chosen [`crate::DepthScale`]),
//! not median-scaled to ground truth as the reference's export is by default.

use std::ops::ControlFlow;
use std::path::Path;

use fd_kitti::object::KittiObject;
use fd_kitti::Camera;
use serde::{Deserialize, Serialize};

use crate::{
    run_stream, CloudOptions, FrameReport, FrameSource, FrameWriter, InferError, OutputOptions,
    Predictor, StreamOptions, StreamSummary,
};

/// Settings of [`export_detection`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionExport {
    /// Folder (under `<out>/<split>/`) of the PNG16 depth maps.
    pub depth_dir: String,
    /// Folder of the pseudo-LiDAR `.bin` clouds.
    pub cloud_dir: String,
    /// Which points the clouds keep.
    pub cloud: CloudOptions,
    /// The camera whose images are used (camera 2 for every KITTI detector).
    pub camera: Camera,
}

impl Default for DetectionExport {
    fn default() -> Self {
        Self {
            depth_dir: "depth".into(),
            cloud_dir: "pseudo-lidar_velodyne".into(),
            cloud: CloudOptions {
                max_height_m: Some(1.0),
                ..CloudOptions::default()
            },
            camera: Camera::Left,
        }
    }
}

impl DetectionExport {
    /// The writer for `<out>/<split>/`.
    pub fn writer(&self, out: &Path, obj: &KittiObject) -> FrameWriter {
        let mut opts = OutputOptions::none();
        opts.depth_png = Some(self.depth_dir.clone());
        opts.cloud_bin = Some(self.cloud_dir.clone());
        opts.cloud = self.cloud;
        FrameWriter::new(out.join(obj.split().folder()), opts)
    }
}

/// Exports frames `ids` (all frames with an image when `None`) of `obj` with `predictor` into
/// `out` (see the module docs for the layout). Frames that fail are reported and skipped.
pub fn export_detection(
    predictor: &Predictor,
    obj: &KittiObject,
    ids: Option<&[u32]>,
    out: &Path,
    export: &DetectionExport,
    progress: &mut dyn FnMut(&FrameReport) -> ControlFlow<()>,
) -> Result<StreamSummary, InferError> {
    let all;
    let ids = match ids {
        Some(ids) => ids,
        None => {
            all = obj.frames(export.camera)?;
            &all
        }
    };
    let sources = FrameSource::kitti_object(obj, ids, export.camera);
    let writer = export.writer(out, obj);
    run_stream(
        predictor,
        sources,
        Some(&writer),
        &StreamOptions::default(),
        progress,
    )
}
