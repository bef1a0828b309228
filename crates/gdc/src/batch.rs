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
use std::time::Duration;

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
    /// Frames corrected at the same time; 0 = one per thread of the current rayon pool. Each
    /// frame's own parallel stages use idle threads, so 1 gives one frame at a time on every
    /// core, and more frames in flight give better throughput on small machines at the cost of
    /// memory (≈ 50 MB per 375×1242 frame).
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
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut summary = BatchSummary {
        total: count,
        ..BatchSummary::default()
    };
    // Unbounded: a caller that is itself a pool thread may run frames while it polls, and
    // must never block on its own channel. At most `in_flight` results wait here otherwise.
    let (tx, rx) = mpsc::channel();
    let worker = Worker {
        count,
        params,
        load: &load,
        next: &next,
        stop: &stop,
    };
    let on_pool_thread = rayon::current_thread_index().is_some();
    rayon::in_place_scope(|scope| {
        for _ in 0..in_flight {
            worker.spawn_next(scope, tx.clone());
        }
        drop(tx);
        loop {
            let message = if on_pool_thread {
                // Help the pool while waiting, or this thread's share of the work would idle.
                match rx.try_recv() {
                    Ok(m) => m,
                    Err(mpsc::TryRecvError::Disconnected) => break,
                    Err(mpsc::TryRecvError::Empty) => {
                        if rayon::yield_now() != Some(rayon::Yield::Executed) {
                            match rx.recv_timeout(Duration::from_millis(1)) {
                                Ok(m) => m,
                                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                                Err(mpsc::RecvTimeoutError::Disconnected) => break,
                            }
                        } else {
                            continue;
                        }
                    }
                }
            } else {
                match rx.recv() {
                    Ok(m) => m,
                    Err(_) => break,
                }
            };
            let (index, result) = message;
            if summary.stopped {
                continue;
            }
            summary.done += 1;
            summary.failed += usize::from(result.is_err());
            let progress = BatchProgress {
                index,
                done: summary.done,
                failed: summary.failed,
                total: count,
            };
            if on_frame(progress, result).is_break() {
                summary.stopped = true;
                stop.store(true, Ordering::Relaxed);
            }
        }
    });
    summary
}

/// Message from a frame task: its index and result.
type Finished<E> = (usize, Result<GdcOutput, BatchFrameError<E>>);

/// What every frame task shares.
struct Worker<'a, L> {
    count: usize,
    params: &'a GdcParams,
    load: &'a L,
    next: &'a AtomicUsize,
    stop: &'a AtomicBool,
}

impl<L> Clone for Worker<'_, L> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<L> Copy for Worker<'_, L> {}

impl<'a, L> Worker<'a, L> {
    /// Spawns a task for the next frame, which spawns the one after when done: one frame per
    /// task keeps the number in flight fixed and lets a polling caller return to its loop.
    fn spawn_next<'s, E>(self, scope: &rayon::Scope<'s>, tx: mpsc::Sender<Finished<E>>)
    where
        'a: 's,
        E: Send + 's,
        L: Fn(usize) -> Result<GdcInput, E> + Sync,
    {
        if self.stop.load(Ordering::Relaxed) {
            return;
        }
        let index = self.next.fetch_add(1, Ordering::Relaxed);
        if index >= self.count {
            return;
        }
        scope.spawn(move |scope| {
            let result = run_frame(index, self.params, self.load);
            if tx.send((index, result)).is_ok() {
                self.spawn_next(scope, tx);
            }
        });
    }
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
