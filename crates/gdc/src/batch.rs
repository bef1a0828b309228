//! Many frames: a streaming batch with a few frames in flight, per-frame errors and progress,
//! for long (resumable) runs over a data set.
//!
//! Frames are loaded by the caller's closure on the worker threads, corrected there, and handed
//! back one at a time, in completion order, to a callback on the calling thread (which can
//! write the result while the next frames are being computed). A frame that fails to load, fails
//! to correct or panics is reported to the callback and the batch goes on; the callback can stop
//! the batch. Each frame's result is the same as [`correct`]'s for it, whatever the number of
//! threads or frames in flight.

use crate::{correct, correct_subsampled, GdcCalib, GdcError, GdcOutput, GdcParams};
use fd_geom::DepthMap;
use std::ops::ControlFlow;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

/// One frame's inputs, owned, as the loader of [`correct_stream`] returns them.
#[derive(Debug, Clone)]
pub struct GdcInput {
    /// Predicted depth (m), 0 or less = no prediction.
    pub pred_depth_m: DepthMap,
    /// LiDAR depth (m) in the same image, ≤ 0 = no return.
    pub lidar_m: DepthMap,
    /// The camera the maps belong to.
    pub calib: GdcCalib,
    /// Voxel-subsample mask (row-major, one per pixel) when the parameters enable subsampling
    /// ([`correct_subsampled`]); `None` otherwise.
    pub subsample_mask: Option<Vec<bool>>,
}

/// Why a frame of a batch has no output. `E` is the loader's error type.
#[derive(Debug, thiserror::Error)]
pub enum BatchFrameError<E> {
    /// The loader failed.
    #[error("could not load the frame: {0}")]
    Load(E),
    /// The correction failed.
    #[error("GDC failed: {0}")]
    Gdc(GdcError),
    /// Loading or correcting panicked (a bug); the message of the panic.
    #[error("panicked: {0}")]
    Panicked(String),
}

/// How [`correct_stream`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BatchOptions {
    /// Frames corrected at the same time; 0 = one per thread of the current rayon pool.
    /// With 1, frames run one after the other on the calling thread, each using every thread
    /// of the current pool. With more, each frame in flight has a worker thread of its own
    /// (better throughput: no stage waits on another; ≈ 50 MB of memory per 375×1242 frame),
    /// and the callback runs on the calling thread meanwhile.
    pub frames_in_flight: usize,
}

/// Where a batch stands when the callback of [`correct_stream`] gets a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchProgress {
    /// The frame's index, `0..total`.
    pub index: usize,
    /// Frames finished so far, this one included.
    pub done: usize,
    /// Of those, the ones that failed, this one included.
    pub failed: usize,
    /// Frames in the batch.
    pub total: usize,
}

/// How a batch of [`correct_stream`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BatchSummary {
    /// Frames in the batch.
    pub total: usize,
    /// Frames handed to the callback.
    pub done: usize,
    /// Of those, the ones that failed.
    pub failed: usize,
    /// Whether the callback stopped the batch early.
    pub stopped: bool,
}

/// Corrects frames `0..count`, each loaded by `load(index)` on a worker thread, with a few
/// frames in flight (see [`BatchOptions`]), and hands each result to `on_frame` on the calling
/// thread as soon as it is ready (completion order; frames start in index order).
///
/// A failed frame (load error, GDC error, panic) is reported as `Err` and the batch goes on.
/// `on_frame` returning [`ControlFlow::Break`] stops the batch: no frame starts after that,
/// and frames still in flight are finished but not reported. For a resumable run, give the
/// loader only the frames still to do, and write each output atomically in `on_frame`.
pub fn correct_stream<E, L, C>(
    count: usize,
    params: &GdcParams,
    options: &BatchOptions,
    load: L,
    mut on_frame: C,
) -> BatchSummary
where
    E: Send,
    L: Fn(usize) -> Result<GdcInput, E> + Sync,
    C: FnMut(BatchProgress, Result<GdcOutput, BatchFrameError<E>>) -> ControlFlow<()>,
{
    let in_flight = match options.frames_in_flight {
        0 => rayon::current_num_threads(),
        n => n,
    }
    .clamp(1, count.max(1));
    let mut summary = BatchSummary {
        total: count,
        ..BatchSummary::default()
    };
    let mut report = |index: usize, result: Result<GdcOutput, BatchFrameError<E>>| {
        summary.done += 1;
        summary.failed += usize::from(result.is_err());
        let progress = BatchProgress {
            index,
            done: summary.done,
            failed: summary.failed,
            total: count,
        };
        let flow = on_frame(progress, result);
        summary.stopped = flow.is_break();
        flow
    };
    if in_flight == 1 {
        // One frame at a time, each on every thread of the current pool.
        for index in 0..count {
            if report(index, run_frame(index, params, &load)).is_break() {
                break;
            }
        }
        return summary;
    }

    // Several frames at a time, each on its own worker thread with a one-thread rayon pool:
    // the frame's parallel stages then run in order on that thread (same results), and no
    // frame can be delayed by another one's work stolen into its waits.
    let pools: Vec<rayon::ThreadPool> = (0..in_flight)
        .map_while(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build().ok())
        .collect();
    if pools.is_empty() {
        for index in 0..count {
            if report(index, run_frame(index, params, &load)).is_break() {
                break;
            }
        }
        return summary;
    }
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (next, stop, load) = (&next, &stop, &load);
    let (tx, rx) = mpsc::sync_channel(pools.len());
    std::thread::scope(|threads| {
        for pool in &pools {
            let tx = tx.clone();
            threads.spawn(move || loop {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let index = next.fetch_add(1, Ordering::Relaxed);
                if index >= count {
                    break;
                }
                let result = pool.install(|| run_frame(index, params, load));
                if tx.send((index, result)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        // Consumed: leaving the loop drops the receiver, so blocked senders give up.
        for (index, result) in rx {
            if report(index, result).is_break() {
                // Frames in flight finish but are not reported.
                stop.store(true, Ordering::Relaxed);
                break;
            }
        }
    });
    summary
}

fn run_frame<E, L>(
    index: usize,
    params: &GdcParams,
    load: &L,
) -> Result<GdcOutput, BatchFrameError<E>>
where
    L: Fn(usize) -> Result<GdcInput, E> + Sync,
{
    let attempt = catch_unwind(AssertUnwindSafe(|| {
        let input = load(index).map_err(BatchFrameError::Load)?;
        match &input.subsample_mask {
            None => correct(&input.pred_depth_m, &input.lidar_m, &input.calib, params),
            Some(mask) => correct_subsampled(
                &input.pred_depth_m,
                &input.lidar_m,
                &input.calib,
                params,
                mask,
            ),
        }
        .map_err(BatchFrameError::Gdc)
    }));
    attempt.unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".to_string());
        Err(BatchFrameError::Panicked(message))
    })
}
