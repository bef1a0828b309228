//! Batches: samples written straight into a batch's tensors ([`build_batch`]), collation of
//! owned samples ([`collate`]), and the background [`Loader`] whose workers build whole batches
//! in parallel while the current step runs.
//!
//! Each of the W workers builds every W-th batch of the epoch with its own scratch space and
//! sends it on its own bounded channel; the trainer takes them round-robin, so batches arrive
//! in epoch order, no lock is shared on the hot path (the frame cache's shards aside), and at
//! most W·prefetch batches wait in memory. This is PyTorch's `DataLoader` with W worker
//! processes, in threads.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use tch::{Device, Kind, Tensor};

use fd_data::{SampleBuffers, SampleScratch};
use fd_nn::Intrinsics;

use crate::data::{DataConfig, PerFrame, SampleInfo, TrainBatch, TrainDataset, TrainSample};
use crate::TrainError;

/// Pixel `K` and `K⁻¹` per scale of samples with these normalised intrinsics, `[B,4,4]` each.
fn intrinsics_tensors(
    k_normalised: &[[f64; 4]],
    input_hw: [usize; 2],
) -> ([Tensor; 4], [Tensor; 4]) {
    let b = k_normalised.len() as i64;
    let kmat = |s: usize, inverse: bool| {
        let mut flat = Vec::with_capacity(k_normalised.len() * 16);
        for &k in k_normalised {
            let (k, inv) = Intrinsics::from_normalised(k).pixel_matrices(input_hw, s);
            flat.extend_from_slice(if inverse { &inv } else { &k });
        }
        Tensor::from_slice(&flat).view([b, 4, 4])
    };
    (
        std::array::from_fn(|s| kmat(s, false)),
        std::array::from_fn(|s| kmat(s, true)),
    )
}

/// Stacks owned samples into a CPU [`TrainBatch`] (one copy; the loader writes samples into
/// their batch directly instead, see [`build_batch`]).
pub fn collate(samples: &[TrainSample], cfg: &DataConfig) -> Result<TrainBatch, TrainError> {
    let b = samples.len() as i64;
    if b == 0 {
        return Err(TrainError::Config("empty batch".into()));
    }
    let [h, w] = cfg.input_hw.map(|d| d as i64);
    let stack = |get: &dyn Fn(&TrainSample) -> &[f32], shape: [i64; 3]| -> Tensor {
        let mut flat = Vec::with_capacity(samples.len() * (shape.iter().product::<i64>() as usize));
        for s in samples {
            flat.extend_from_slice(get(s));
        }
        Tensor::from_slice(&flat).view([b, shape[0], shape[1], shape[2]])
    };
    let frames = |get: &dyn Fn(&TrainSample) -> &PerFrame<Vec<f32>>, c: i64| PerFrame {
        prev: stack(&|s| &get(s).prev, [c, h, w]),
        cur: stack(&|s| &get(s).cur, [c, h, w]),
        next: stack(&|s| &get(s).next, [c, h, w]),
    };
    // Per-sample intrinsics: completion frames of different dates differ, and a flipped
    // sample's principal point is mirrored.
    let ks: Vec<[f64; 4]> = samples.iter().map(|s| s.k_normalised).collect();
    let (k, inv_k) = intrinsics_tensors(&ks, cfg.input_hw);
    Ok(TrainBatch {
        color: frames(&|s| &s.color, 3),
        color_pyramid: std::array::from_fn(|sc| {
            stack(&|s| &s.color_pyramid[sc], [3, h >> sc, w >> sc])
        }),
        color_aug: frames(&|s| &s.color_aug, 3),
        pdr: frames(&|s| &s.pdr, 2),
        lidar_div100: stack(&|s| &s.lidar_div100, [1, h, w]),
        k,
        inv_k,
    })
}

/// A new contiguous CPU f32 tensor.
fn cpu_f32(shape: [i64; 4]) -> Tensor {
    Tensor::empty(shape, (Kind::Float, Device::Cpu))
}

/// The values of a tensor made by [`cpu_f32`], to be written.
fn values_mut(t: &mut Tensor) -> &mut [f32] {
    let n = t.numel();
    // SAFETY: `t` comes from `cpu_f32` (a fresh, contiguous f32 CPU tensor of `n` values that no
    // other tensor views), and the `&mut` borrow keeps it alive and unaliased on our side for
    // the slice's lifetime.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

/// A tensor's values cut into one row per sample.
fn rows(t: &mut Tensor, len: usize) -> std::vec::IntoIter<&mut [f32]> {
    values_mut(t)
        .chunks_exact_mut(len)
        .collect::<Vec<_>>()
        .into_iter()
}

/// [`rows`] of each frame's tensor.
fn frame_rows(p: &mut PerFrame<Tensor>, len: usize) -> [std::vec::IntoIter<&mut [f32]>; 3] {
    let [a, c, n] = p.as_mut_array();
    [rows(a, len), rows(c, len), rows(n, len)]
}

fn take<'a>(it: &mut std::vec::IntoIter<&'a mut [f32]>) -> Option<&'a mut [f32]> {
    it.next()
}

/// Builds the samples `indices` of `dataset` (augmentation from (seed, epoch, index)) straight
/// into a CPU [`TrainBatch`]'s tensors; also returns what each sample drew.
pub fn build_batch(
    dataset: &TrainDataset,
    scratch: &mut SampleScratch,
    indices: &[usize],
    seed: u64,
    epoch: u64,
) -> Result<(TrainBatch, Vec<SampleInfo>), TrainError> {
    if indices.is_empty() {
        return Err(TrainError::Config("empty batch".into()));
    }
    let b = indices.len() as i64;
    let [h, w] = dataset.config().input_hw.map(|d| d as i64);
    let per_frame = |c: i64| PerFrame::from_array([0; 3].map(|_| cpu_f32([b, c, h, w])));
    let mut color = per_frame(3);
    let mut color_aug = per_frame(3);
    let mut pdr = per_frame(2);
    let mut pyramid: [Tensor; 4] = std::array::from_fn(|s| cpu_f32([b, 3, h >> s, w >> s]));
    let mut lidar = cpu_f32([b, 1, h, w]);
    let layout = dataset.layout();
    let mut color_rows = frame_rows(&mut color, layout.color());
    let mut aug_rows = frame_rows(&mut color_aug, layout.color());
    let mut pdr_rows = frame_rows(&mut pdr, layout.pdr());
    let [p0, p1, p2, p3] = &mut pyramid;
    let mut pyramid_rows = [
        rows(p0, layout.pyramid(0)),
        rows(p1, layout.pyramid(1)),
        rows(p2, layout.pyramid(2)),
        rows(p3, layout.pyramid(3)),
    ];
    let mut lidar_rows = rows(&mut lidar, layout.lidar());
    let mut infos = Vec::with_capacity(indices.len());
    for &i in indices {
        let mut next = take;
        let taken = (
            color_rows.each_mut().map(&mut next),
            aug_rows.each_mut().map(&mut next),
            pdr_rows.each_mut().map(&mut next),
            pyramid_rows.each_mut().map(&mut next),
            lidar_rows.next(),
        );
        let (
            [Some(c0), Some(c1), Some(c2)],
            [Some(a0), Some(a1), Some(a2)],
            [Some(d0), Some(d1), Some(d2)],
            [Some(l0), Some(l1), Some(l2), Some(l3)],
            Some(lidar_div100),
        ) = taken
        else {
            unreachable!("every tensor has one row per index")
        };
        infos.push(dataset.sample_into(
            i,
            seed,
            epoch,
            scratch,
            SampleBuffers {
                color: PerFrame::from_array([c0, c1, c2]),
                color_pyramid: [l0, l1, l2, l3],
                color_aug: PerFrame::from_array([a0, a1, a2]),
                pdr: PerFrame::from_array([d0, d1, d2]),
                lidar_div100,
            },
        )?);
    }
    let ks: Vec<[f64; 4]> = infos.iter().map(|s| s.k_normalised).collect();
    let (k, inv_k) = intrinsics_tensors(&ks, dataset.config().input_hw);
    Ok((
        TrainBatch {
            color,
            color_pyramid: pyramid,
            color_aug,
            pdr,
            lidar_div100: lidar,
            k,
            inv_k,
        },
        infos,
    ))
}

/// The background loader of one epoch: W worker threads, each building whole batches (every
/// W-th) into their tensors, delivered in order. `T` is what one batch becomes: a
/// [`TrainBatch`] for stage 1, the batch and its teachers for stage 2.
#[derive(Debug)]
pub struct Loader<T = TrainBatch> {
    receivers: Vec<Receiver<Result<T, TrainError>>>,
    next: usize,
    left: usize,
    stop: Arc<AtomicBool>,
    handles: Vec<JoinHandle<()>>,
}

impl Loader<TrainBatch> {
    /// Starts loading `batches` (from [`crate::data::epoch_batches`]) of `dataset` for `epoch`.
    pub fn start(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        seed: u64,
        epoch: u64,
    ) -> Result<Self, TrainError> {
        Self::start_with(dataset, batches, "fd-train", move |ds, scratch, idx| {
            Ok(build_batch(ds, scratch, idx, seed, epoch)?.0)
        })
    }
}

impl<T: Send + 'static> Loader<T> {
    /// Starts loading `batches` of `dataset`: `build` turns one batch's indices into a `T` with
    /// the worker's scratch space. [`DataConfig::workers`] threads (`<name>-data-N`) take every
    /// W-th batch. Loading stops after the first failed batch, which is delivered in its turn.
    pub fn start_with(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        name: &str,
        build: impl Fn(&TrainDataset, &mut SampleScratch, &[usize]) -> Result<T, TrainError>
            + Send
            + Sync
            + 'static,
    ) -> Result<Self, TrainError> {
        dataset.plan_epoch(&batches.concat());
        let cfg = dataset.config();
        let workers = cfg.worker_count().min(batches.len()).max(1);
        let prefetch = cfg.prefetch.max(1);
        let left = batches.len();
        let batches = Arc::new(batches);
        let build = Arc::new(build);
        let stop = Arc::new(AtomicBool::new(false));
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx) = sync_channel(prefetch);
            let mut scratch = dataset.scratch()?;
            let (dataset, batches, build, stop) = (
                Arc::clone(&dataset),
                Arc::clone(&batches),
                Arc::clone(&build),
                Arc::clone(&stop),
            );
            let handle = std::thread::Builder::new()
                .name(format!("{name}-data-{w}"))
                .spawn(move || {
                    for idx in batches.iter().skip(w).step_by(workers) {
                        if stop.load(Ordering::Relaxed) {
                            return;
                        }
                        let batch = build(&dataset, &mut scratch, idx);
                        let failed = batch.is_err();
                        if tx.send(batch).is_err() || failed {
                            return;
                        }
                    }
                })
                .map_err(|e| TrainError::Loader(e.to_string()))?;
            receivers.push(rx);
            handles.push(handle);
        }
        Ok(Self {
            receivers,
            next: 0,
            left,
            stop,
            handles,
        })
    }
}

impl<T> Iterator for Loader<T> {
    type Item = Result<T, TrainError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.left == 0 {
            return None;
        }
        let item = self.receivers[self.next].recv().unwrap_or_else(|_| {
            // A worker only hangs up early after sending its error, so this one panicked.
            Err(TrainError::Loader(format!(
                "data worker {} stopped without delivering its batch",
                self.next
            )))
        });
        self.next = (self.next + 1) % self.receivers.len();
        // After a failure the other workers' later batches are not wanted.
        self.left = if item.is_err() { 0 } else { self.left - 1 };
        Some(item)
    }
}

impl<T> Drop for Loader<T> {
    fn drop(&mut self) {
        // Dropping the receivers makes a blocked `send` fail, so each worker ends after at most
        // the batch it is building.
        self.stop.store(true, Ordering::Relaxed);
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
