//! A bounded cache of decoded, resized frames and their network-size LiDAR maps.
//!
//! Each frame of a split is the centre of one sample and a neighbour of two, and every epoch
//! reads it again: with room for the whole set, the files are decoded once per run. The cache is
//! split into shards with a lock each (held only to look up or insert an `Arc`), so workers
//! rarely meet on one; within a shard the oldest insert goes first when the cap is reached.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use fd_geom::{ProjectedPixel, SparseDepth};
use fd_kitti::FrameRef;

/// What a sample needs of one frame that does not depend on its augmentation: the RGB at the
/// network size, un-flipped, and the un-flipped LiDAR map at the network size.
#[derive(Debug)]
pub(crate) struct CachedFrame {
    /// Interleaved RGB at the network size.
    pub rgb: Vec<u8>,
    /// The LiDAR map at the network size, metres.
    pub lidar: SparseDepth,
    /// Normalised intrinsics of this frame after its completion crop (`None` for KITTI raw,
    /// whose intrinsics are the configured ones).
    pub k_normalised: Option<[f64; 4]>,
}

impl CachedFrame {
    fn bytes(&self) -> usize {
        // The map's key, the Arc and the queue entry: about 200 bytes beside the arrays.
        self.rgb.len() + self.lidar.pixels.len() * std::mem::size_of::<ProjectedPixel>() + 200
    }
}

/// Hit and size counters of a [`FrameCache`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CacheStats {
    /// Frames served from memory.
    pub hits: u64,
    /// Frames read from their files.
    pub misses: u64,
    /// Frames held now.
    pub frames: usize,
    /// Bytes held now (arrays and bookkeeping).
    pub bytes: usize,
}

impl CacheStats {
    /// Hits over lookups (0 before the first lookup).
    pub fn hit_rate(&self) -> f64 {
        let n = self.hits + self.misses;
        if n == 0 {
            0.0
        } else {
            self.hits as f64 / n as f64
        }
    }
}

#[derive(Debug, Default)]
struct Shard {
    frames: HashMap<FrameRef, Arc<CachedFrame>>,
    order: VecDeque<FrameRef>,
    bytes: usize,
}

/// The frame cache: a memory cap, split over shards.
#[derive(Debug)]
pub struct FrameCache {
    shards: Vec<Mutex<Shard>>,
    shard_cap_bytes: usize,
    hits: AtomicU64,
    misses: AtomicU64,
}

/// Most shards: enough that 64 workers rarely wait on one.
const MAX_SHARDS: usize = 64;

impl FrameCache {
    /// A cache holding at most `cap_mib` MiB (0: holds nothing, every lookup misses) of frames
    /// of about `frame_bytes` each. A small cap gets fewer shards, so that each still holds
    /// several frames.
    pub fn new(cap_mib: usize, frame_bytes: usize) -> Self {
        let cap_bytes = cap_mib.saturating_mul(1 << 20);
        let shards = (cap_bytes / (8 * frame_bytes.max(1))).clamp(1, MAX_SHARDS);
        Self {
            shards: (0..shards).map(|_| Mutex::default()).collect(),
            shard_cap_bytes: cap_bytes / shards,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    fn shard(&self, key: &FrameRef) -> std::sync::MutexGuard<'_, Shard> {
        use std::hash::{Hash, Hasher};
        // Fixed keys: a frame goes to the same shard in every run.
        let mut h = std::collections::hash_map::DefaultHasher::new();
        key.hash(&mut h);
        let i = (h.finish() as usize) % self.shards.len();
        // A poisoned shard only means a thread panicked between two consistent states of a map
        // of Arcs; the map is still usable.
        self.shards[i].lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The cached frame, or `load`'s (inserted when it fits).
    pub(crate) fn get_or_load<E>(
        &self,
        key: &FrameRef,
        load: impl FnOnce() -> Result<CachedFrame, E>,
    ) -> Result<Arc<CachedFrame>, E> {
        if self.shard_cap_bytes > 0 {
            if let Some(f) = self.shard(key).frames.get(key) {
                self.hits.fetch_add(1, Ordering::Relaxed);
                return Ok(Arc::clone(f));
            }
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        // Loaded outside the lock: two workers missing one frame at once both read it.
        let frame = Arc::new(load()?);
        let bytes = frame.bytes();
        if bytes <= self.shard_cap_bytes {
            let mut shard = self.shard(key);
            if !shard.frames.contains_key(key) {
                while shard.bytes + bytes > self.shard_cap_bytes {
                    let Some(old) = shard.order.pop_front() else {
                        break;
                    };
                    if let Some(f) = shard.frames.remove(&old) {
                        shard.bytes -= f.bytes();
                    }
                }
                shard.bytes += bytes;
                shard.order.push_back(key.clone());
                shard.frames.insert(key.clone(), Arc::clone(&frame));
            }
        }
        Ok(frame)
    }

    /// The counters now.
    pub fn stats(&self) -> CacheStats {
        let (mut frames, mut bytes) = (0, 0);
        for s in &self.shards {
            let s = s.lock().unwrap_or_else(|p| p.into_inner());
            frames += s.frames.len();
            bytes += s.bytes;
        }
        CacheStats {
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            frames,
            bytes,
        }
    }
}
