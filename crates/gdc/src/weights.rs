//! Stage 3: the reconstruction ("LLE") weights, in closed form.
//!
//! The reference solves, per point, min ‖w‖² s.t. Σw = 1 and Σ w_j z_j = z_i over its
//! neighbours' *predicted depths* z_j (a bordered (k+2)×(k+2) system whose ridge term cancels).
//! The solution is w_j = 1/k + (z_i − z̄)(z_j − z̄) / Σ_l (z_l − z̄)².
//!
//! Computed as w_j = 1/k + s·(z_j − z̄) with s = (z_i − z̄)/Σ(z_l − z̄)²: O(k) per point.

use crate::DegeneratePolicy;
use rayon::prelude::*;

const WEIGHT_CHUNK: usize = 2048;

/// Weights `N × k` in the layout of `neighbors` and the number of degenerate rows (given
/// uniform weights), or the index of the first degenerate point under
/// [`DegeneratePolicy::Fail`].
pub(crate) fn closed_form_weights(
    depths: &[f64],
    neighbors: &[u32],
    k: usize,
    policy: DegeneratePolicy,
) -> Result<(Vec<f64>, usize), usize> {
    let inv_k = 1.0 / k as f64;
    let mut weights = vec![0.0f64; neighbors.len()];
    let per_chunk: Vec<(usize, Option<usize>)> = weights
        .par_chunks_mut(WEIGHT_CHUNK * k)
        .zip(neighbors.par_chunks(WEIGHT_CHUNK * k))
        .enumerate()
        .map(|(chunk, (w_out, nb))| {
            let mut count = 0usize;
            let mut first = None;
            for (offset, (w_row, nb_row)) in w_out
                .chunks_exact_mut(k)
                .zip(nb.chunks_exact(k))
                .enumerate()
            {
                let i = chunk * WEIGHT_CHUNK + offset;
                let mean = nb_row.iter().map(|&j| depths[j as usize]).sum::<f64>() * inv_k;
                let spread: f64 = nb_row
                    .iter()
                    .map(|&j| (depths[j as usize] - mean).powi(2))
                    .sum();
                // All neighbour depths equal: the constraints are inconsistent (or redundant);
                // uniform weights are the minimum-norm least-squares choice.
                let slope = if spread == 0.0 {
                    count += 1;
                    first.get_or_insert(i);
                    0.0
                } else {
                    (depths[i] - mean) / spread
                };
                for (w, &j) in w_row.iter_mut().zip(nb_row) {
                    *w = inv_k + slope * (depths[j as usize] - mean);
                }
            }
            (count, first)
        })
        .collect();
    if policy == DegeneratePolicy::Fail {
        if let Some(first) = per_chunk.iter().find_map(|c| c.1) {
            return Err(first);
        }
    }
    Ok((weights, per_chunk.iter().map(|c| c.0).sum()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every point's neighbours are all the others, in index order.
    fn all_others(n: usize) -> Vec<u32> {
        (0..n)
            .flat_map(|i| (0..n as u32).filter(move |&j| j as usize != i))
            .collect()
    }

    #[test]
    fn weights_reproduce_the_depth_with_minimum_norm() {
        let depths = [10.3, 9.0, 10.0, 11.5, 12.0];
        let nb = all_others(5);
        let (w, degenerate) = closed_form_weights(&depths, &nb, 4, DegeneratePolicy::Fail).unwrap();
        assert_eq!(degenerate, 0);
        for (i, (row, nb_row)) in w.chunks_exact(4).zip(nb.chunks_exact(4)).enumerate() {
            let z: Vec<f64> = nb_row.iter().map(|&j| depths[j as usize]).collect();
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            let recon: f64 = row.iter().zip(&z).map(|(w, z)| w * z).sum();
            assert!((recon - depths[i]).abs() < 1e-12, "row {i}");
            // Adding any direction that keeps both constraints (Σd = 0, Σ d·z = 0) grows ‖w‖.
            let mean = z.iter().sum::<f64>() / 4.0;
            let spread: f64 = z.iter().map(|z| (z - mean).powi(2)).sum();
            let raw = [1.0, -1.0, -1.0, 1.0];
            let along = raw.iter().zip(&z).map(|(d, z)| d * (z - mean)).sum::<f64>() / spread;
            let dir: Vec<f64> = raw
                .iter()
                .zip(&z)
                .map(|(d, z)| d - along * (z - mean))
                .collect();
            assert!(dir.iter().sum::<f64>().abs() < 1e-12);
            assert!(dir.iter().zip(&z).map(|(d, z)| d * z).sum::<f64>().abs() < 1e-10);
            let norm: f64 = row.iter().map(|w| w * w).sum();
            let moved: f64 = row
                .iter()
                .zip(&dir)
                .map(|(w, d)| (w + 0.05 * d).powi(2))
                .sum();
            assert!(moved > norm, "row {i}");
        }
    }

    #[test]
    fn equal_depths_follow_the_policy() {
        let depths = [5.0, 7.0, 7.0, 7.0];
        let nb = all_others(4);
        let (w, degenerate) =
            closed_form_weights(&depths, &nb, 3, DegeneratePolicy::UniformWeights).unwrap();
        assert_eq!(degenerate, 1);
        assert!(w[..3].iter().all(|&x| (x - 1.0 / 3.0).abs() < 1e-15));
        assert_eq!(
            closed_form_weights(&depths, &nb, 3, DegeneratePolicy::Fail).unwrap_err(),
            0
        );
    }
}
