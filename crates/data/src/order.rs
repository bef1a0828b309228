//! The seeded sample order of an epoch.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The shuffled sample indices `0..n` of `epoch`: the same for every process given the seed.
pub fn epoch_order(n: usize, seed: u64, epoch: u64) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_add(epoch.wrapping_mul(0x2545_F491_4F6C_DD1D)));
    idx.shuffle(&mut rng);
    idx
}

/// The batches of one epoch: [`epoch_order`], then whole batches only (drop_last).
pub fn epoch_batches(n: usize, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    epoch_order(n, seed, epoch)
        .chunks_exact(batch_size.max(1))
        .map(|c| c.to_vec())
        .collect()
}

/// Rank `rank`'s batches of one epoch among `world_size` data-parallel ranks: every rank draws
/// the same [`epoch_order`], drops its tail so each rank gets `n / world_size` samples, takes every
/// `world_size`-th sample from position `rank` (PyTorch's `DistributedSampler` with
/// `drop_last=True`), then whole batches only. With one rank it is [`epoch_batches`].
pub fn shard_batches(
    n: usize,
    batch_size: usize,
    seed: u64,
    epoch: u64,
    rank: usize,
    world_size: usize,
) -> Vec<Vec<usize>> {
    let world = world_size.max(1);
    let per_rank = n / world;
    let order = epoch_order(n, seed, epoch);
    let shard: Vec<usize> = order[..per_rank * world]
        .iter()
        .skip(rank)
        .step_by(world)
        .copied()
        .collect();
    shard
        .chunks_exact(batch_size.max(1))
        .map(|c| c.to_vec())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_are_disjoint_equal_and_one_rank_is_the_whole_epoch() {
        assert_eq!(shard_batches(23, 4, 3, 2, 0, 1), epoch_batches(23, 4, 3, 2));
        let world = 3;
        let shards: Vec<Vec<Vec<usize>>> = (0..world)
            .map(|r| shard_batches(23, 2, 3, 2, r, world))
            .collect();
        for s in &shards {
            // 23 / 3 = 7 samples per rank, 3 whole batches of 2.
            assert_eq!(s.len(), 3);
        }
        let mut all: Vec<usize> = shards.iter().flatten().flatten().copied().collect();
        let total = all.len();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), total, "a sample went to two ranks");
        // Same order on every rank: rank r's k-th sample is the global order's (k·world + r)-th.
        let order = epoch_order(23, 3, 2);
        assert_eq!(shards[1][0], vec![order[1], order[4]]);
    }

    #[test]
    fn epochs_are_shuffled_deterministically_and_drop_the_last_partial_batch() {
        let a = epoch_batches(10, 3, 7, 0);
        assert_eq!(a.len(), 3);
        assert_eq!(a, epoch_batches(10, 3, 7, 0));
        assert_ne!(a, epoch_batches(10, 3, 7, 1));
        let mut all: Vec<usize> = epoch_order(10, 7, 0);
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
    }
}
