//! What DDP does around the collectives, for named tensors of a tch `VarStore`: weights broadcast
//! from rank 0, gradients averaged through flattened buckets, and a weight checksum compared
//! across ranks.
//!
//! Tensors are grouped by dtype and packed into flat buckets of at most [`BUCKET_BYTES`] (DDP's
//! default `bucket_cap_mb` is 25), so a step costs a few large all-reduces instead of one per
//! parameter. The buckets cross the group on the CPU (gloo); tensors on a GPU are copied there
//! and back.

use std::time::Instant;

use tch::{Device, Kind, Tensor};

use crate::{DistError, ProcessGroup, ReduceOp};

/// Largest flat bucket, in bytes.
pub const BUCKET_BYTES: usize = 25 << 20;

/// Relative difference between two ranks' weight checksums above which the replicas are said to
/// have diverged. Ranks on one kind of CPU agree bit for bit (same averaged gradients, same
/// element-wise optimiser); the margin allows for machines whose kernels round differently.
pub const CHECKSUM_REL_TOLERANCE: f64 = 1e-6;

/// Traffic of the collectives of one call, for benchmarks and the step timing.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CommStats {
    /// Collective calls made.
    pub calls: usize,
    /// Bytes each rank contributed.
    pub bytes: usize,
    /// Wall time, in seconds.
    pub seconds: f64,
}

fn element_bytes(kind: Kind) -> usize {
    match kind {
        Kind::Double | Kind::Int64 | Kind::ComplexFloat => 8,
        Kind::Half | Kind::BFloat16 | Kind::Int16 => 2,
        Kind::Uint8 | Kind::Int8 | Kind::Bool => 1,
        _ => 4,
    }
}

/// Indices of `tensors` in buckets: same dtype and device, at most [`BUCKET_BYTES`] each (a
/// larger tensor gets a bucket of its own). Order follows `tensors`, so every rank, given the
/// tensors in the same order, builds the same buckets.
fn buckets(tensors: &[Tensor]) -> Vec<Vec<usize>> {
    let mut out: Vec<(Kind, Device, usize, Vec<usize>)> = Vec::new();
    let mut finished = Vec::new();
    for (i, t) in tensors.iter().enumerate() {
        let kind = t.kind();
        let device = t.device();
        let bytes = t.numel() * element_bytes(kind);
        let slot = out
            .iter()
            .position(|(k, d, used, _)| *k == kind && *d == device && used + bytes <= BUCKET_BYTES);
        match slot {
            Some(s) => {
                out[s].2 += bytes;
                out[s].3.push(i);
            }
            None => {
                // The open bucket of this dtype is full: it is closed, so order stays stable.
                if let Some(full) = out
                    .iter()
                    .position(|(k, d, _, _)| *k == kind && *d == device)
                {
                    finished.push(out.remove(full).3);
                }
                out.push((kind, device, bytes, vec![i]));
            }
        }
    }
    finished.extend(out.into_iter().map(|(_, _, _, idx)| idx));
    finished
}

/// Runs `collective` on the flattened bucket of `members`, then writes the result back.
fn through_buckets(
    group: &ProcessGroup,
    tensors: &[Tensor],
    mut collective: impl FnMut(&ProcessGroup, &mut Tensor) -> Result<(), DistError>,
) -> Result<CommStats, DistError> {
    let started = Instant::now();
    let mut stats = CommStats::default();
    tch::no_grad(|| -> Result<(), DistError> {
        for members in buckets(tensors) {
            let flat: Vec<Tensor> = members.iter().map(|&i| tensors[i].reshape(-1)).collect();
            let device = tensors[members[0]].device();
            let mut bucket = Tensor::f_cat(&flat, 0)?.f_to_device(Device::Cpu)?;
            stats.calls += 1;
            stats.bytes += bucket.numel() * element_bytes(bucket.kind());
            collective(group, &mut bucket)?;
            let bucket = bucket.f_to_device(device)?;
            let mut offset = 0i64;
            for &i in &members {
                let mut t = tensors[i].shallow_clone();
                let n = t.numel() as i64;
                let part = bucket.f_narrow(0, offset, n)?.f_view(t.size().as_slice())?;
                t.f_copy_(&part)?;
                offset += n;
            }
        }
        Ok(())
    })?;
    stats.seconds = started.elapsed().as_secs_f64();
    Ok(stats)
}

/// Copies rank `root`'s values of `tensors` into every rank's (weights at the start and after a
/// resume; BatchNorm buffers before each step, as DDP's `broadcast_buffers`).
pub fn broadcast_tensors(
    group: &ProcessGroup,
    tensors: &[Tensor],
    root: usize,
) -> Result<CommStats, DistError> {
    through_buckets(group, tensors, |g, b| g.broadcast(b, root))
}

/// Replaces each parameter's gradient by its mean over the ranks. A parameter without a
/// gradient on this rank contributes zeros and keeps none (a rank that skips a parameter the
/// others update drifts apart, which [`verify_replicas`] reports).
pub fn average_gradients(group: &ProcessGroup, params: &[Tensor]) -> Result<CommStats, DistError> {
    let world = group.world_size() as f64;
    let mut grads = Vec::with_capacity(params.len());
    for p in params {
        let g = p.grad();
        grads.push(if g.defined() {
            g
        } else {
            p.f_zeros_like()?.detach()
        });
    }
    through_buckets(group, &grads, |g, b| {
        g.all_reduce(b, ReduceOp::Sum)?;
        let _ = b.f_div_scalar_(world)?;
        Ok(())
    })
}

/// A checksum of `tensors` (sum and sum of magnitudes, in f64), equal on replicas that agree.
pub fn checksum(tensors: &[Tensor]) -> Result<f64, DistError> {
    tch::no_grad(|| {
        let mut total = 0.0;
        for t in tensors {
            let d = t.f_to_kind(Kind::Double)?;
            total += d.f_sum(Kind::Double)?.f_double_value(&[])?;
            total += d.f_abs()?.f_sum(Kind::Double)?.f_double_value(&[])?;
        }
        Ok(total)
    })
}

/// Compares every rank's [`checksum`] of `tensors`; `step` is named in the error when they
/// differ by more than [`CHECKSUM_REL_TOLERANCE`].
pub fn verify_replicas(
    group: &ProcessGroup,
    tensors: &[Tensor],
    step: u64,
) -> Result<(), DistError> {
    let mine = checksum(tensors)?;
    let gathered = group.all_gather(&Tensor::from_slice(&[mine]))?;
    let checksums: Vec<f64> = Vec::<f64>::try_from(gathered.f_reshape(-1)?)?;
    let reference = checksums[0];
    let scale = reference.abs().max(1e-30);
    if checksums
        .iter()
        .any(|c| !c.is_finite() || (c - reference).abs() / scale > CHECKSUM_REL_TOLERANCE)
    {
        return Err(DistError::Diverged { step, checksums });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_keep_order_and_dtype_and_cap() {
        let big = (BUCKET_BYTES / 4) as i64;
        let tensors = vec![
            Tensor::zeros([10], (Kind::Float, Device::Cpu)),
            Tensor::zeros([10], (Kind::Double, Device::Cpu)),
            Tensor::zeros([big], (Kind::Float, Device::Cpu)),
            Tensor::zeros([5], (Kind::Float, Device::Cpu)),
        ];
        let b = buckets(&tensors);
        let mut all: Vec<usize> = b.iter().flatten().copied().collect();
        all.sort();
        assert_eq!(all, vec![0, 1, 2, 3]);
        for bucket in &b {
            let kinds: Vec<Kind> = bucket.iter().map(|&i| tensors[i].kind()).collect();
            assert!(kinds.windows(2).all(|w| w[0] == w[1]), "{b:?}");
            let bytes: usize = bucket
                .iter()
                .map(|&i| tensors[i].numel() * element_bytes(tensors[i].kind()))
                .sum();
            assert!(bytes <= BUCKET_BYTES || bucket.len() == 1, "{b:?}");
        }
        // The full-size tensor closes the first float bucket: 0 then 2 then 3.
        assert!(
            b.contains(&vec![0]) && b.contains(&vec![2]) && b.contains(&vec![3]),
            "{b:?}"
        );
    }

    #[test]
    fn checksum_sees_a_sign_change() {
        let a = vec![Tensor::from_slice(&[1.0f32, -2.0, 3.0])];
        let b = vec![Tensor::from_slice(&[1.0f32, 2.0, 3.0])];
        assert_ne!(checksum(&a).unwrap(), checksum(&b).unwrap());
    }
}
