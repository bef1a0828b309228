//! FusionDepth inference: a camera frame, its sparse LiDAR scan and the calibration in; dense
//! metric depth, point clouds and per-stage timings out.
//!
//! - [`Predictor`]: loads any checkpoint (ours or an official weights folder) and reproduces the
//!   preprocessing its [`fd_nn::CheckpointMeta`] names; [`Predictor::predict`] gives a
//!   [`Prediction`] at the native image size (camera-z metres), optionally GDC-corrected.
//! - [`CameraCalib`]: KITTI raw date folder, KITTI object calibration file, or pinhole intrinsics
//!   plus a 4×4 velodyne→camera extrinsic.
//! - [`FrameWriter`]: KITTI PNG16, `.npy`, magma PNG, PLY (optionally RGB) and velodyne-frame
//!   KITTI `.bin` per frame, all written atomically.
//! - [`run_stream`]: a sequence of frames with the model loaded once; reading/preprocessing of
//!   frame i+1 overlaps the network on frame i; per-frame errors are reported, not fatal.
//! - [`export_detection`]: pseudo-LiDAR export over a KITTI object layout for 3-D detectors.
//! - [`completion`]: KITTI depth-completion frames (sparse `velodyne_raw` map + K in,
//!   [`Predictor::predict_sparse`]) and benchmark submission PNGs ([`CompletionSink`]).
#![warn(missing_docs)]

pub mod calib;
pub mod completion;
pub mod detection;
mod error;
pub mod evaluate;
pub mod output;
pub mod predictor;
pub mod preprocess;
pub mod stream;

use std::time::Duration;

use serde::Serialize;

pub use calib::CameraCalib;
pub use completion::CompletionSink;
pub use detection::{export_detection, DetectionExport};
pub use error::InferError;
pub use evaluate::evaluate_completion;
pub use output::{CloudOptions, FrameWriter, OutputOptions, WrittenFiles};
pub use predictor::{
    BeamMode, DepthScale, GdcSummary, Prediction, Predictor, PredictorOptions, RefineIntrinsics,
};
pub use preprocess::{
    FrameInput, PreparedFrame, PreprocessConfig, Preprocessor, ResizeFilter, SparseFrameInput,
};
pub use stream::{
    load_completion_frame, run_stream, run_stream_to, FrameFiles, FrameReport, FrameSource,
    LoadedFrame, PredictionSink, StreamOptions, StreamSummary,
};

/// Wall-clock time of each stage of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StageTimings {
    /// Reading and decoding the image, scan and calibration files.
    pub read: Duration,
    /// Resizing the RGB to the network size.
    pub resize: Duration,
    /// Sub-sampling the scan to the selected beams.
    pub sparsify: Duration,
    /// Projecting the LiDAR (network-size map and native-size map).
    pub project: Duration,
    /// Building the PDR.
    pub pdr: Duration,
    /// The network forward (including tensor transfers).
    pub network: Duration,
    /// Disparity upsampling to the native size and conversion to metres.
    pub upsample: Duration,
    /// GDC, when enabled.
    pub gdc: Duration,
    /// Writing the outputs.
    pub write: Duration,
}

impl StageTimings {
    /// The stages as `(name, duration)`, in pipeline order.
    pub fn stages(&self) -> [(&'static str, Duration); 9] {
        [
            ("read", self.read),
            ("resize", self.resize),
            ("sparsify", self.sparsify),
            ("project", self.project),
            ("pdr", self.pdr),
            ("network", self.network),
            ("upsample", self.upsample),
            ("gdc", self.gdc),
            ("write", self.write),
        ]
    }

    /// The sum of all stages.
    pub fn total(&self) -> Duration {
        self.stages().iter().map(|(_, d)| *d).sum()
    }

    /// Stage-wise sum (for means over a stream).
    pub fn add(&mut self, other: &StageTimings) {
        self.read += other.read;
        self.resize += other.resize;
        self.sparsify += other.sparsify;
        self.project += other.project;
        self.pdr += other.pdr;
        self.network += other.network;
        self.upsample += other.upsample;
        self.gdc += other.gdc;
        self.write += other.write;
    }

    /// Every stage divided by `n` (unchanged for 0).
    pub fn div(&self, n: u32) -> StageTimings {
        if n == 0 {
            return *self;
        }
        StageTimings {
            read: self.read / n,
            resize: self.resize / n,
            sparsify: self.sparsify / n,
            project: self.project / n,
            pdr: self.pdr / n,
            network: self.network / n,
            upsample: self.upsample / n,
            gdc: self.gdc / n,
            write: self.write / n,
        }
    }
}
