//! FusionDepth's stage-1 training samples, without libtorch: triplets (frames −1, 0, +1 of one
//! camera) from KITTI raw and a split file, resized to the training resolution with the frame-0
//! pyramid, colour-jittered network inputs, a consistent horizontal flip, normalised intrinsics,
//! and the N-beam LiDAR map and PDRs built on the fly from the raw velodyne scans.
//!
//! The same samples can come from the KITTI depth-completion layout instead
//! ([`TrainDataset::completion`]): the frames of its `train` drives, RGB from KITTI raw, all three
//! frames cut to the benchmark's 1216×352 bottom crop (intrinsics moved with it), and the LiDAR
//! input is the full projected scan of `data_depth_velodyne` (no beam sampling), brought to the
//! network size with the same alignment rules.
//!
//! Every sample draws its augmentation from a ChaCha8 stream seeded by (seed, epoch, index), so
//! a sample is the same whatever thread built it, and whether its frames came from the
//! [`FrameCache`] or from the files. A sample is written into caller-owned buffers
//! ([`SampleBuffers`]), so a loader can build it straight into its batch tensors.
#![warn(missing_docs)]

pub mod augment;
mod cache;
mod config;
mod dataset;
mod error;
mod intrinsics;
mod order;
pub mod resize;

pub use cache::{CacheStats, FrameCache};
pub use config::{
    DataConfig, JitterConfig, LidarInput, ResizeFilter, DEFAULT_CACHE_MIB, KITTI_NORMALISED_K,
};
pub use dataset::{
    normalise_k, SampleBuffers, SampleInfo, SampleLayout, SampleScratch, TrainDataset, TrainSample,
};
pub use error::DataError;
pub use intrinsics::Intrinsics;
pub use order::{epoch_batches, epoch_order, shard_batches};

/// One value per decoder scale s = 0..3 (resolution H/2^s × W/2^s).
pub type PerScale<T> = [T; 4];

/// One value per frame of a training triplet (frame ids −1, 0, +1 of one camera).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PerFrame<T> {
    /// Frame −1.
    pub prev: T,
    /// Frame 0 (the target view).
    pub cur: T,
    /// Frame +1.
    pub next: T,
}

impl<T> PerFrame<T> {
    /// Applies `f` to each frame.
    pub fn map<U>(&self, mut f: impl FnMut(&T) -> U) -> PerFrame<U> {
        PerFrame {
            prev: f(&self.prev),
            cur: f(&self.cur),
            next: f(&self.next),
        }
    }

    /// `[prev, cur, next]` by reference.
    pub fn as_array(&self) -> [&T; 3] {
        [&self.prev, &self.cur, &self.next]
    }

    /// `[prev, cur, next]` by mutable reference.
    pub fn as_mut_array(&mut self) -> [&mut T; 3] {
        [&mut self.prev, &mut self.cur, &mut self.next]
    }

    /// From `[prev, cur, next]`.
    pub fn from_array([prev, cur, next]: [T; 3]) -> Self {
        Self { prev, cur, next }
    }
}
