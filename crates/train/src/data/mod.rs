//! The stage-1 training data: the samples of [`fd_data`] (triplets from KITTI raw or the
//! completion layout, resized, flipped and jittered, with LiDAR map, PDRs and intrinsics; no
//! libtorch there), batched into tensors here by the [`Loader`].

pub mod batch;
pub mod loader;

pub use batch::TrainBatch;
pub use fd_data::augment::jitter;
pub use fd_data::{
    epoch_batches, epoch_order, normalise_k, shard_batches, CacheStats, DataConfig, JitterConfig,
    PerFrame, ResizeFilter, SampleBuffers, SampleInfo, SampleLayout, SampleScratch, TrainDataset,
    TrainSample,
};
pub use loader::{build_batch, collate, Loader};
