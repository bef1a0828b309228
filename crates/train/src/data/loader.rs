//! Batches: the seeded batch order of an epoch, collation into a [`TrainBatch`], and the
//! background loader that builds the next batches while the current step runs.

use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use tch::{Kind, Tensor};

use fd_nn::Intrinsics;

use crate::data::{DataConfig, PerFrame, TrainBatch, TrainDataset, TrainSample};
use crate::TrainError;

/// Stacks samples into a CPU [`TrainBatch`].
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
    let kmat = |s: usize, inverse: bool| {
        let mut flat = Vec::with_capacity(samples.len() * 16);
        for sample in samples {
            let (k, inv) =
                Intrinsics::from_normalised(sample.k_normalised).pixel_matrices(cfg.input_hw, s);
            flat.extend_from_slice(if inverse { &inv } else { &k });
        }
        Tensor::from_slice(&flat).view([b, 4, 4])
    };
    Ok(TrainBatch {
        color: frames(&|s| &s.color, 3),
        color_pyramid: std::array::from_fn(|sc| {
            stack(&|s| &s.color_pyramid[sc], [3, h >> sc, w >> sc])
        }),
        color_aug: frames(&|s| &s.color_aug, 3),
        pdr: frames(&|s| &s.pdr, 2),
        lidar_div100: stack(&|s| &s.lidar_div100, [1, h, w]).to_kind(Kind::Float),
        k: std::array::from_fn(|s| kmat(s, false)),
        inv_k: std::array::from_fn(|s| kmat(s, true)),
    })
}

/// The sample order of one epoch: a seeded shuffle, then whole batches only (drop_last).
pub fn epoch_batches(n: usize, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_add(epoch.wrapping_mul(0x2545_F491_4F6C_DD1D)));
    idx.shuffle(&mut rng);
    idx.chunks_exact(batch_size.max(1))
        .map(|c| c.to_vec())
        .collect()
}

/// A background thread that builds the batches of one epoch in order, each batch's samples in
/// parallel (rayon), keeping up to `prefetch` batches ready. `T` is what one batch becomes:
/// a [`TrainBatch`] for stage 1, the batch and its teachers for stage 2.
#[derive(Debug)]
pub struct Loader<T = TrainBatch> {
    rx: Receiver<Result<T, TrainError>>,
    handle: Option<JoinHandle<()>>,
}

impl Loader<TrainBatch> {
    /// Starts loading `batches` (from [`epoch_batches`]) of `dataset` for `epoch`.
    pub fn start(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        seed: u64,
        epoch: u64,
    ) -> Result<Self, TrainError> {
        Self::start_with(
            dataset,
            batches,
            "fd-train",
            move |ds, i| ds.sample(i, seed, epoch),
            |cfg, samples| collate(&samples, cfg),
        )
    }
}

impl<T: Send + 'static> Loader<T> {
    /// Starts loading `batches` of `dataset`: `item` builds one sample's part (in parallel),
    /// `assemble` turns a batch's parts into a `T`. Threads are named `<name>-loader` and
    /// `<name>-data-N`. Loading stops after the first failed batch, which is delivered.
    pub fn start_with<S: Send>(
        dataset: Arc<TrainDataset>,
        batches: Vec<Vec<usize>>,
        name: &str,
        item: impl Fn(&TrainDataset, usize) -> Result<S, TrainError> + Send + Sync + 'static,
        assemble: impl Fn(&DataConfig, Vec<S>) -> Result<T, TrainError> + Send + 'static,
    ) -> Result<Self, TrainError> {
        let cfg = dataset.config().clone();
        let (tx, rx) = sync_channel(cfg.prefetch.max(1));
        let data_name = format!("{name}-data");
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.workers)
            .thread_name(move |i| format!("{data_name}-{i}"))
            .build()
            .map_err(|e| TrainError::Loader(e.to_string()))?;
        let handle = std::thread::Builder::new()
            .name(format!("{name}-loader"))
            .spawn(move || {
                for idx in batches {
                    let parts: Result<Vec<S>, TrainError> =
                        pool.install(|| idx.par_iter().map(|&i| item(&dataset, i)).collect());
                    let batch = parts.and_then(|p| assemble(&cfg, p));
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        return;
                    }
                }
            })
            .map_err(|e| TrainError::Loader(e.to_string()))?;
        Ok(Self {
            rx,
            handle: Some(handle),
        })
    }
}

impl<T> Iterator for Loader<T> {
    type Item = Result<T, TrainError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.rx.recv().ok()
    }
}

impl<T> Drop for Loader<T> {
    fn drop(&mut self) {
        // Dropping the receiver first makes a blocked `send` fail, so the thread ends.
        let (_tx, rx) = sync_channel(1);
        drop(std::mem::replace(&mut self.rx, rx));
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epochs_are_shuffled_deterministically_and_drop_the_last_partial_batch() {
        let a = epoch_batches(10, 3, 7, 0);
        assert_eq!(a.len(), 3);
        assert_eq!(a, epoch_batches(10, 3, 7, 0));
        assert_ne!(a, epoch_batches(10, 3, 7, 1));
    }
}
