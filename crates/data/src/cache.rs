//! A bounded cache of decoded, resized frames and their network-size LiDAR maps.
//!
//! Each frame of a split is the centre of one sample and a neighbour of two, and every epoch
//! reads it again: with room for the whole set, the files are decoded once per run. With less
//! room, the epoch's order tells when each frame is needed next ([`FrameCache::plan`]): the
//! cache keeps the frames needed soonest and drops the one needed last (Belady's rule); a
//! frame the epoch needs no more is the first to go, and stays for the next epoch while
//! nothing needs its room. On a shuffled KITTI-sized order with room for
//! 1/8 of the frames that serves about 35 % of the lookups where oldest-first serves about 9 %
//! (`cargo bench -p fd-train --bench pipeline` measures it). Without a plan (random access) the
//! oldest insert goes first.
//!
//! The cache is split into shards with a lock each (held only to look up or insert an `Arc`),
//! so workers rarely meet on one.

use std::collections::{BinaryHeap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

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
        // The map's key, the Arc and the heap entry: about 200 bytes beside the arrays.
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

/// When a frame is needed next: a position in the epoch's order, or, without a plan, the
/// reverse of its insert count (so the oldest insert ranks as needed last).
type NextUse = u64;

/// Needed no more this epoch.
const NEVER: NextUse = u64::MAX;

/// The positions in the epoch's order at which each frame is used.
#[derive(Debug, Default)]
struct Plan {
    /// Sorted positions per frame.
    uses: HashMap<FrameRef, Vec<u64>>,
    /// The position of each sample index (`None`: not in this epoch).
    position: Vec<Option<u64>>,
}

impl Plan {
    /// The first use of `frame` after `position`.
    fn next_use(&self, frame: &FrameRef, position: u64) -> NextUse {
        let Some(uses) = self.uses.get(frame) else {
            return NEVER;
        };
        let i = uses.partition_point(|&p| p <= position);
        uses.get(i).copied().unwrap_or(NEVER)
    }
}

#[derive(Debug)]
struct Entry {
    frame: Arc<CachedFrame>,
    next_use: NextUse,
}

#[derive(Debug, Default)]
struct Shard {
    frames: HashMap<FrameRef, Entry>,
    /// (next use, frame) of every entry, with stale pairs left behind when an entry's next use
    /// changes; a pair is current when it matches the entry.
    by_next_use: BinaryHeap<(NextUse, FrameRef)>,
    bytes: usize,
}

impl Shard {
    fn set_next_use(&mut self, key: &FrameRef, next_use: NextUse) {
        if let Some(e) = self.frames.get_mut(key) {
            if e.next_use != next_use {
                e.next_use = next_use;
                self.by_next_use.push((next_use, key.clone()));
            }
        }
    }

    /// The entry needed last (dropping stale heap pairs on the way).
    fn latest(&mut self) -> Option<(NextUse, FrameRef)> {
        while let Some((n, key)) = self.by_next_use.peek() {
            if self.frames.get(key).is_some_and(|e| e.next_use == *n) {
                return Some((*n, key.clone()));
            }
            self.by_next_use.pop();
        }
        None
    }

    fn remove(&mut self, key: &FrameRef) {
        if let Some(e) = self.frames.remove(key) {
            self.bytes -= e.frame.bytes();
        }
    }
}

/// The frame cache: a memory cap, split over shards.
#[derive(Debug)]
pub struct FrameCache {
    shards: Vec<Mutex<Shard>>,
    shard_cap_bytes: usize,
    plan: RwLock<Option<Arc<Plan>>>,
    inserts: AtomicU64,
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
            plan: RwLock::new(None),
            inserts: AtomicU64::new(0),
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

    fn current_plan(&self) -> Option<Arc<Plan>> {
        self.plan.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Sets the epoch's order: `frames_of(i)` are the frames sample `i` reads, `order` the
    /// sample indices in the order they will be built (`n` samples in the set). Entries held
    /// from the last epoch are ranked by their first use in this one.
    pub(crate) fn plan(
        &self,
        n: usize,
        order: &[usize],
        frames_of: impl Fn(usize) -> Vec<FrameRef>,
    ) {
        if self.shard_cap_bytes == 0 {
            return;
        }
        let mut plan = Plan {
            uses: HashMap::new(),
            position: vec![None; n],
        };
        for (p, &i) in order.iter().enumerate() {
            if let Some(slot) = plan.position.get_mut(i) {
                *slot = Some(p as u64);
            }
            for f in frames_of(i) {
                plan.uses.entry(f).or_default().push(p as u64);
            }
        }
        let plan = Arc::new(plan);
        for shard in &self.shards {
            let mut s = shard.lock().unwrap_or_else(|p| p.into_inner());
            let keys: Vec<FrameRef> = s.frames.keys().cloned().collect();
            s.by_next_use.clear();
            for k in keys {
                let next = plan.uses.get(&k).map_or(NEVER, |u| u[0]);
                if let Some(e) = s.frames.get_mut(&k) {
                    e.next_use = next;
                }
                s.by_next_use.push((next, k));
            }
        }
        *self.plan.write().unwrap_or_else(|p| p.into_inner()) = Some(plan);
    }

    /// When `key`, read now by sample `index`, is needed next.
    fn next_use_after(&self, plan: Option<&Plan>, key: &FrameRef, index: usize) -> NextUse {
        match plan {
            Some(plan) => match plan.position.get(index).copied().flatten() {
                Some(p) => plan.next_use(key, p),
                // A sample outside the plan: rank like an unplanned insert.
                None => NEVER - 1,
            },
            None => NEVER - 1 - self.inserts.fetch_add(1, Ordering::Relaxed),
        }
    }

    /// The cached frame, or `load`'s (kept when the epoch needs it again and it ranks inside
    /// the cap); `index` is the sample reading it.
    pub(crate) fn get_or_load<E>(
        &self,
        key: &FrameRef,
        index: usize,
        load: impl FnOnce() -> Result<CachedFrame, E>,
    ) -> Result<Arc<CachedFrame>, E> {
        if self.shard_cap_bytes == 0 {
            self.misses.fetch_add(1, Ordering::Relaxed);
            return load().map(Arc::new);
        }
        let plan = self.current_plan();
        {
            let mut shard = self.shard(key);
            if let Some(f) = shard.frames.get(key).map(|e| Arc::clone(&e.frame)) {
                self.hits.fetch_add(1, Ordering::Relaxed);
                if plan.is_some() {
                    // After its last use this epoch it ranks last: the first to make room, and
                    // kept for the next epoch while nothing needs the room.
                    let next = self.next_use_after(plan.as_deref(), key, index);
                    shard.set_next_use(key, next);
                }
                return Ok(f);
            }
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        // Loaded outside the lock: two workers missing one frame at once both read it.
        let frame = Arc::new(load()?);
        let next_use = self.next_use_after(plan.as_deref(), key, index);
        let bytes = frame.bytes();
        if bytes > self.shard_cap_bytes {
            return Ok(frame);
        }
        let mut shard = self.shard(key);
        if shard.frames.contains_key(key) {
            return Ok(frame);
        }
        while shard.bytes + bytes > self.shard_cap_bytes {
            let Some((latest, victim)) = shard.latest() else {
                break;
            };
            // A frame this epoch needs no more only takes free room.
            if next_use == NEVER || latest <= next_use {
                // Everything held is needed before this frame: it is the one not to keep.
                return Ok(frame);
            }
            shard.remove(&victim);
        }
        shard.bytes += bytes;
        shard.by_next_use.push((next_use, key.clone()));
        shard.frames.insert(
            key.clone(),
            Entry {
                frame: Arc::clone(&frame),
                next_use,
            },
        );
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

#[cfg(test)]
mod tests {
    use super::*;
    use fd_geom::ImageSize;
    use fd_kitti::{Camera, DriveId};

    fn frame(i: u32) -> FrameRef {
        let drive = DriveId::new("2011_09_26", 1);
        FrameRef::new(drive, i, Camera::Left)
    }

    fn pixels(n: usize) -> CachedFrame {
        CachedFrame {
            rgb: vec![0; n],
            lidar: SparseDepth::empty(ImageSize::new(1, 1)),
            k_normalised: None,
        }
    }

    /// Lookups of `order` (samples i read frames i-1, i, i+1); hits.
    fn run(cache: &FrameCache, order: &[usize]) -> u64 {
        let before = cache.stats().hits;
        for &i in order {
            for f in [i, i + 1, i + 2] {
                cache
                    .get_or_load(&frame(f as u32), i, || Ok::<_, ()>(pixels(1 << 20)))
                    .unwrap();
            }
        }
        cache.stats().hits - before
    }

    #[test]
    fn the_plan_keeps_the_frames_needed_soonest_and_stays_under_the_cap() {
        // Room for 4 frames of 1 MiB (one shard), a shuffled epoch of 64 samples.
        let n = 64;
        let mut order: Vec<usize> = (0..n).collect();
        let mut x = 7usize;
        for i in (1..n).rev() {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1) >> 3;
            order.swap(i, x % (i + 1));
        }
        let fifo = FrameCache::new(5, 8 << 20);
        let fifo_hits = run(&fifo, &order);
        let planned = FrameCache::new(5, 8 << 20);
        planned.plan(n, &order, |i| (i..i + 3).map(|f| frame(f as u32)).collect());
        let planned_hits = run(&planned, &order);
        let st = planned.stats();
        assert!(st.bytes <= 5 << 20 && st.frames <= 4, "{st:?}");
        assert!(
            planned_hits > fifo_hits,
            "planned {planned_hits} hits, oldest-first {fifo_hits}"
        );
        // In order, each frame's three uses come one after the other: all but the first hit.
        let sequential: Vec<usize> = (0..n).collect();
        let c = FrameCache::new(5, 8 << 20);
        c.plan(n, &sequential, |i| {
            (i..i + 3).map(|f| frame(f as u32)).collect()
        });
        assert_eq!(run(&c, &sequential), (3 * n - (n + 2)) as u64);
    }

    #[test]
    fn no_room_means_no_hits() {
        let c = FrameCache::new(0, 1 << 20);
        assert_eq!(run(&c, &[0, 0, 1]), 0);
        assert_eq!(c.stats().frames, 0);
    }
}
