//! Depth-completion mode: a model over the frames of a KITTI depth-completion layout
//! ([`fd_kitti::completion`]), whose LiDAR input is the `velodyne_raw` PNG (the full scan already
//! projected at the image's size) with a 3×3 K instead of a scan and an extrinsic.
//!
//! - [`crate::FrameSource::completion`] streams a set's frames (the loader thread reads RGB,
//!   sparse PNG and intrinsics and preprocesses them while the network runs);
//!   [`crate::Predictor::predict_sparse`] runs one [`crate::SparseFrameInput`].
//! - [`CompletionSink`] writes each prediction as the benchmark's uint16 PNG
//!   ([`SubmissionWriter`], file names from [`fd_kitti::completion::submission_file_name`]); a test-set output folder
//!   is what one zips for the benchmark server.
//!
//! Models: a checkpoint trained on completion data records
//! [`fd_nn::LidarInput::FullScan`]; one trained on sub-sampled scans still runs (the map is fed
//! as given), but sees far denser LiDAR than it learnt from.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use fd_kitti::colormap::{write_colormap_png, ColorizeOptions};
use fd_kitti::completion::{submission_stem, CompletionFrame, SubmissionWriter};

use crate::stream::PredictionSink;
use crate::{InferError, Prediction, WrittenFiles};

/// Writes each prediction of a completion stream as a submission PNG16 (and optionally a colour
/// map into another folder, so the submission folder holds nothing else).
#[derive(Debug, Clone)]
pub struct CompletionSink {
    writer: SubmissionWriter,
    frames: HashMap<String, CompletionFrame>,
    colour_dir: Option<PathBuf>,
    colorize: ColorizeOptions,
}

impl CompletionSink {
    /// A sink for the predictions of `frames` (matched by [`submission_stem`]).
    pub fn new(writer: SubmissionWriter, frames: &[CompletionFrame]) -> Self {
        Self {
            writer,
            frames: frames
                .iter()
                .map(|f| (submission_stem(f), f.clone()))
                .collect(),
            colour_dir: None,
            colorize: ColorizeOptions::default(),
        }
    }

    /// Also writes a magma colour map of each prediction to `<dir>/<name>.png`.
    pub fn with_colour_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.colour_dir = Some(dir.into());
        self
    }

    /// The submission folder.
    pub fn dir(&self) -> &Path {
        self.writer.dir()
    }
}

impl PredictionSink for CompletionSink {
    fn write(&self, pred: &mut Prediction) -> Result<WrittenFiles, InferError> {
        let t = Instant::now();
        let frame = self
            .frames
            .get(&pred.name)
            .ok_or_else(|| InferError::Frame {
                frame: pred.name.clone(),
                reason: "not a frame of this completion stream".into(),
            })?;
        let mut out = WrittenFiles::default();
        let path = self.writer.write(frame, &pred.depth_m)?;
        out.png_clipped = pred
            .depth_m
            .as_slice()
            .iter()
            .filter(|&&d| d > fd_kitti::depth_io::KITTI_DEPTH_MAX_M)
            .count();
        out.paths.push(path);
        if let Some(dir) = &self.colour_dir {
            let p = dir.join(format!("{}.png", pred.name));
            write_colormap_png(&p, &pred.depth_m, &self.colorize)?;
            out.paths.push(p);
        }
        pred.timings.write += t.elapsed();
        Ok(out)
    }
}
