//! A sequence of frames through one loaded model. A loader thread reads and preprocesses frame
//! i+1 (files, resize, sub-sampling, projection, PDR) while the calling thread runs the network,
//! GDC and the writers on frame i; a bounded channel keeps at most `prefetch` frames ahead. A
//! frame that fails (unreadable file, size mismatch, empty scan, …) is reported by name through
//! the progress callback and in the summary, and the stream goes on.
//!
//! Frames are scans ([`FrameInput`]) or depth-completion frames ([`SparseFrameInput`], from
//! [`FrameSource::Completion`]); each prediction goes to a [`PredictionSink`] (a [`FrameWriter`],
//! a [`crate::CompletionSink`], or none).

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fd_kitti::completion::{CompletionDataset, CompletionFrame};
use fd_kitti::image_io::read_rgb;
use fd_kitti::object::KittiObject;
use fd_kitti::velodyne::read_bin;
use fd_kitti::{Camera, FrameRef, KittiRaw};

use crate::predictor::size_policy;
use crate::{
    CameraCalib, FrameInput, FrameWriter, InferError, Prediction, Predictor, PreparedFrame,
    Preprocessor, SparseFrameInput, StageTimings, WrittenFiles,
};

/// Where a frame's calibration comes from.
#[derive(Debug, Clone)]
pub enum CalibSource {
    /// Already loaded (shared by many frames).
    Ready(Arc<CameraCalib>),
    /// A KITTI raw date folder, read when the frame is loaded.
    KittiRawDir(PathBuf, Camera),
    /// A KITTI object calibration file, read when the frame is loaded.
    KittiObjectFile(PathBuf, Camera),
}

impl CalibSource {
    fn load(&self) -> Result<Arc<CameraCalib>, InferError> {
        Ok(match self {
            CalibSource::Ready(c) => Arc::clone(c),
            CalibSource::KittiRawDir(d, cam) => Arc::new(CameraCalib::load_kitti_raw_dir(d, *cam)?),
            CalibSource::KittiObjectFile(f, cam) => {
                Arc::new(CameraCalib::load_kitti_object_file(f, *cam)?)
            }
        })
    }
}

/// A frame given by file paths.
#[derive(Debug, Clone)]
pub struct FrameFiles {
    /// Name for messages and output files.
    pub name: String,
    /// PNG or JPEG image.
    pub image: PathBuf,
    /// KITTI velodyne `.bin`.
    pub scan: PathBuf,
    /// Its calibration.
    pub calib: CalibSource,
}

impl FrameFiles {
    /// Reads the files (the time goes to [`StageTimings::read`]).
    pub fn load(&self) -> Result<FrameInput, InferError> {
        let t = Instant::now();
        let calib = self.calib.load()?;
        let image = read_rgb(&self.image)?;
        let scan = read_bin(&self.scan)?;
        Ok(FrameInput {
            name: self.name.clone(),
            image,
            cloud: scan.cloud,
            calib,
            image_path: Some(self.image.clone()),
            scan_path: Some(self.scan.clone()),
            read_time: t.elapsed(),
        })
    }
}

/// One frame of a stream.
#[derive(Debug, Clone)]
pub enum FrameSource {
    /// Already in memory.
    Memory(FrameInput),
    /// Files on disk.
    Files(FrameFiles),
    /// A frame of a KITTI raw dataset (image of the frame's camera, its velodyne scan, the
    /// date folder's calibration); named `<drive>_<frame:010>_<l|r>`.
    KittiRaw {
        /// The dataset (its calibration cache is shared between clones).
        raw: KittiRaw,
        /// The frame.
        frame: FrameRef,
    },
    /// A frame of a KITTI depth-completion layout (RGB, `velodyne_raw` sparse depth, K), as
    /// stored (the cropped sets are already 1216×352); named by
    /// [`fd_kitti::completion::submission_stem`] (its submission file's stem).
    Completion {
        /// The layout.
        dataset: CompletionDataset,
        /// The frame.
        frame: CompletionFrame,
    },
}

/// A frame read from its source: a scan or a depth-completion frame.
#[derive(Debug, Clone)]
pub enum LoadedFrame {
    /// Image + velodyne scan + calibration.
    Scan(FrameInput),
    /// Image + projected sparse depth + K.
    Sparse(SparseFrameInput),
}

impl LoadedFrame {
    /// Preprocesses it (scans with the image-size policy `check_size`, see
    /// [`crate::PredictorOptions::check_image_size`]).
    pub fn prepare(
        self,
        pre: &Preprocessor,
        check_size: bool,
    ) -> Result<PreparedFrame, InferError> {
        match self {
            LoadedFrame::Scan(input) => pre.prepare(size_policy(input, check_size)),
            LoadedFrame::Sparse(input) => pre.prepare_sparse(input),
        }
    }
}

/// Reads a completion frame's image, sparse depth and K (the time goes to
/// [`StageTimings::read`]).
pub fn load_completion_frame(
    dataset: &CompletionDataset,
    frame: &CompletionFrame,
) -> Result<SparseFrameInput, InferError> {
    let t = Instant::now();
    let image_path = dataset.image_path(frame)?;
    let image = read_rgb(&image_path)?;
    let sparse = dataset.read_sparse(frame)?;
    let k = dataset.intrinsics(frame)?;
    Ok(SparseFrameInput {
        name: fd_kitti::completion::submission_stem(frame),
        image,
        sparse_native_m: sparse,
        k,
        image_path: Some(image_path),
        sparse_path: Some(dataset.sparse_path(frame)),
        intrinsics_path: dataset.intrinsics_path(frame),
        read_time: t.elapsed(),
    })
}

/// The output name of a KITTI raw frame: `<date>_drive_NNNN_sync_<frame:010>_<l|r>`.
pub fn raw_frame_name(frame: &FrameRef) -> String {
    let side = match frame.camera {
        Camera::Right => "r",
        Camera::Left => "l",
        other => {
            return format!(
                "{}_{:010}_{}",
                frame.drive.name(),
                frame.frame,
                other.index()
            )
        }
    };
    format!("{}_{:010}_{side}", frame.drive.name(), frame.frame)
}

impl FrameSource {
    /// Frames of a KITTI raw dataset (e.g. a split's frames or a whole drive's).
    pub fn kitti_raw(raw: &KittiRaw, frames: &[FrameRef]) -> Vec<FrameSource> {
        frames
            .iter()
            .map(|f| FrameSource::KittiRaw {
                raw: raw.clone(),
                frame: f.clone(),
            })
            .collect()
    }

    /// Frames `ids` of a KITTI object split, camera `cam`, named `%06d`.
    pub fn kitti_object(obj: &KittiObject, ids: &[u32], cam: Camera) -> Vec<FrameSource> {
        ids.iter()
            .map(|&id| {
                FrameSource::Files(FrameFiles {
                    name: format!("{id:06}"),
                    image: obj.image_path(id, cam),
                    scan: obj.velodyne_path(id),
                    calib: CalibSource::KittiObjectFile(obj.calib_path(id), cam),
                })
            })
            .collect()
    }

    /// Frames of a KITTI depth-completion layout (e.g. `dataset.frames(CompletionSet::Test)?`).
    pub fn completion(dataset: &CompletionDataset, frames: &[CompletionFrame]) -> Vec<FrameSource> {
        frames
            .iter()
            .map(|f| FrameSource::Completion {
                dataset: dataset.clone(),
                frame: f.clone(),
            })
            .collect()
    }

    /// The frame's name.
    pub fn name(&self) -> String {
        match self {
            FrameSource::Memory(f) => f.name.clone(),
            FrameSource::Files(f) => f.name.clone(),
            FrameSource::KittiRaw { frame, .. } => raw_frame_name(frame),
            FrameSource::Completion { frame, .. } => fd_kitti::completion::submission_stem(frame),
        }
    }

    /// Reads it, whatever kind of frame it is.
    pub fn load_frame(self) -> Result<LoadedFrame, InferError> {
        match self {
            FrameSource::Completion { dataset, frame } => Ok(LoadedFrame::Sparse(
                load_completion_frame(&dataset, &frame)?,
            )),
            other => other.load().map(LoadedFrame::Scan),
        }
    }

    /// Reads a scan frame; a depth-completion frame is an error (use
    /// [`FrameSource::load_frame`]).
    pub fn load(self) -> Result<FrameInput, InferError> {
        match self {
            FrameSource::Memory(f) => Ok(f),
            FrameSource::Files(f) => f.load(),
            FrameSource::Completion { frame, .. } => Err(InferError::Frame {
                frame: frame.to_string(),
                reason: "a depth-completion frame has no scan; read it with load_frame".into(),
            }),
            FrameSource::KittiRaw { raw, frame } => {
                let t = Instant::now();
                let calib = raw.calibration(frame.drive.date())?;
                let calib = Arc::new(CameraCalib::from_kitti_raw(&calib, frame.camera)?);
                let image_path = raw.image_path(&frame)?;
                let image = read_rgb(&image_path)?;
                let scan_path = raw.velodyne_path(&frame.drive, frame.frame);
                let scan = raw.read_velodyne(&frame.drive, frame.frame)?;
                Ok(FrameInput {
                    name: raw_frame_name(&frame),
                    image,
                    cloud: scan.cloud,
                    calib,
                    image_path: Some(image_path),
                    scan_path: Some(scan_path),
                    read_time: t.elapsed(),
                })
            }
        }
    }
}

/// Stream settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamOptions {
    /// Frames the loader may prepare ahead of the network (≥ 1).
    pub prefetch: usize,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self { prefetch: 2 }
    }
}

/// What the progress callback sees after each frame.
#[derive(Debug)]
pub struct FrameReport<'a> {
    /// 0-based position in the stream.
    pub index: usize,
    /// Frames in the stream.
    pub total: usize,
    /// The frame's name.
    pub name: &'a str,
    /// The prediction and the files written, or why the frame failed.
    pub outcome: Result<(&'a Prediction, &'a WrittenFiles), &'a InferError>,
}

/// A frame that failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameFailure {
    /// Position in the stream.
    pub index: usize,
    /// The frame's name.
    pub name: String,
    /// The error, as text.
    pub error: String,
}

/// The result of a stream.
#[derive(Debug, Clone, Default)]
pub struct StreamSummary {
    /// Frames in the stream.
    pub frames: usize,
    /// Frames that produced a prediction (and were written).
    pub succeeded: usize,
    /// The failed frames, in order.
    pub failures: Vec<FrameFailure>,
    /// Whether the callback stopped the stream early.
    pub stopped: bool,
    /// Wall-clock time of the whole stream.
    pub wall: Duration,
    /// Mean per-stage time over the succeeded frames (stage sums exceed `wall / succeeded`
    /// when loading overlaps the network).
    pub mean_timings: StageTimings,
}

type Loaded = (usize, String, Result<PreparedFrame, InferError>);

/// Where the predictions of a stream go.
pub trait PredictionSink {
    /// Writes one prediction (adding the time to `pred.timings.write`).
    fn write(&self, pred: &mut Prediction) -> Result<WrittenFiles, InferError>;
}

impl PredictionSink for FrameWriter {
    fn write(&self, pred: &mut Prediction) -> Result<WrittenFiles, InferError> {
        FrameWriter::write(self, pred)
    }
}

/// Runs `sources` through `predictor`, writing each prediction with `writer` (if any) and
/// calling `progress` after every frame (return `ControlFlow::Break` to stop).
pub fn run_stream(
    predictor: &Predictor,
    sources: Vec<FrameSource>,
    writer: Option<&FrameWriter>,
    opts: &StreamOptions,
    progress: &mut dyn FnMut(&FrameReport) -> ControlFlow<()>,
) -> Result<StreamSummary, InferError> {
    let sink = writer.map(|w| w as &dyn PredictionSink);
    run_stream_to(predictor, sources, sink, opts, progress)
}

/// [`run_stream`] with any [`PredictionSink`] (e.g. a [`crate::CompletionSink`] writing
/// benchmark submission files).
pub fn run_stream_to(
    predictor: &Predictor,
    sources: Vec<FrameSource>,
    writer: Option<&dyn PredictionSink>,
    opts: &StreamOptions,
    progress: &mut dyn FnMut(&FrameReport) -> ControlFlow<()>,
) -> Result<StreamSummary, InferError> {
    let started = Instant::now();
    let total = sources.len();
    let pre = predictor.preprocessor();
    let check_size = predictor.options().check_image_size;
    let mut summary = StreamSummary {
        frames: total,
        ..StreamSummary::default()
    };
    let mut sums = StageTimings::default();
    std::thread::scope(|scope| -> Result<(), InferError> {
        let (tx, rx) = sync_channel::<Loaded>(opts.prefetch.max(1));
        let loader = std::thread::Builder::new()
            .name("fd-infer-loader".into())
            .spawn_scoped(scope, move || {
                for (index, source) in sources.into_iter().enumerate() {
                    let name = source.name();
                    let prepared = source
                        .load_frame()
                        .and_then(|input| input.prepare(pre, check_size));
                    // The receiver is gone when the stream was stopped: end quietly.
                    if tx.send((index, name, prepared)).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| InferError::Loader(e.to_string()))?;
        for (index, name, prepared) in rx.iter() {
            let result = prepared
                .and_then(|p| predictor.predict_prepared(p))
                .and_then(|mut pred| {
                    let written = match writer {
                        Some(w) => w.write(&mut pred)?,
                        None => WrittenFiles::default(),
                    };
                    Ok((pred, written))
                });
            let flow = match &result {
                Ok((pred, written)) => {
                    summary.succeeded += 1;
                    sums.add(&pred.timings);
                    progress(&FrameReport {
                        index,
                        total,
                        name: &name,
                        outcome: Ok((pred, written)),
                    })
                }
                Err(e) => {
                    tracing::warn!("frame {name}: {e}");
                    summary.failures.push(FrameFailure {
                        index,
                        name: name.clone(),
                        error: e.to_string(),
                    });
                    progress(&FrameReport {
                        index,
                        total,
                        name: &name,
                        outcome: Err(e),
                    })
                }
            };
            if flow.is_break() {
                summary.stopped = true;
                break;
            }
        }
        // Dropping the receiver (end of the loop's borrow) lets a blocked loader finish.
        drop(rx);
        loader
            .join()
            .map_err(|_| InferError::Loader("the loader thread panicked".into()))
    })?;
    summary.wall = started.elapsed();
    summary.mean_timings = sums.div(summary.succeeded as u32);
    Ok(summary)
}
