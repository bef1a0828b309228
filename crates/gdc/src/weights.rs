//! Stage 3: the reconstruction ("LLE") weights, in closed form.
//!
//! The reference solves, per point, min ‖w‖² s.t. Σw = 1 and Σ w_j z_j = z_i over its
//! neighbours' *predicted depths* z_j (a bordered (k+2)×(k+2) system whose ridge term cancels).
//! The solution is w_j = 1/k + (z_i − z̄)(z_j − z̄) / Σ_l (z_l − z̄)².
//!
//! We keep two numbers per point, the neighbour mean z̄ and the slope s = (z_i − z̄)/Σ(z_l − z̄)²,
//! so w_j = 1/k + s·(z_j − z̄). CG recomputes weights from them on the fly: that moves 4 bytes per
//! non-zero through memory instead of 12, and gives bit-identical weights every time.

use crate::DegeneratePolicy;
use rayon::prelude::*;

const WEIGHT_CHUNK: usize = 2048;

/// Per-point weight coefficients: w_ij = 1/k + slope_i·(z_j − mean_i).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct WeightCoefficients {
    /// 1/k.
    pub(crate) inv_k: f64,
    /// (mean_i, slope_i) per point; degenerate rows have slope 0 (uniform weights).
    pub(crate) mean_slope: Vec<[f64; 2]>,
    /// Rows whose neighbour depths were all equal.
    pub(crate) degenerate_rows: usize,
}

impl WeightCoefficients {
    /// The weight of neighbour depth `z_j` in a row with coefficients `ms`.
    #[inline(always)]
    pub(crate) fn weight(inv_k: f64, ms: [f64; 2], z_j: f64) -> f64 {
        inv_k + ms[1] * (z_j - ms[0])
    }

    /// All weights, `N × k` in the layout of `neighbors`.
    pub(crate) fn materialize(&self, depths: &[f64], neighbors: &[u32], k: usize) -> Vec<f64> {
        let inv_k = self.inv_k;
        neighbors
            .par_chunks(k)
            .zip(self.mean_slope.par_iter())
            .flat_map_iter(|(nb, &ms)| {
                nb.iter()
                    .map(move |&j| Self::weight(inv_k, ms, depths[j as usize]))
            })
            .collect()
    }
}

/// The coefficients of every point, or the index of the first degenerate point under
/// [`DegeneratePolicy::Fail`].
pub(crate) fn closed_form_weights(
    depths: &[f64],
    neighbors: &[u32],
    k: usize,
    policy: DegeneratePolicy,
) -> Result<WeightCoefficients, usize> {
    let n = depths.len();
    let inv_k = 1.0 / k as f64;
    let mut mean_slope = vec![[0.0f64; 2]; n];
    let per_chunk: Vec<(usize, Option<usize>)> = mean_slope
        .par_chunks_mut(WEIGHT_CHUNK)
        .zip(neighbors.par_chunks(WEIGHT_CHUNK * k))
        .enumerate()
        .map(|(chunk, (ms_out, nb))| {
            let mut count = 0usize;
            let mut first = None;
            for (offset, (ms, nb_row)) in ms_out.iter_mut().zip(nb.chunks_exact(k)).enumerate() {
                let i = chunk * WEIGHT_CHUNK + offset;
                let mean = nb_row.iter().map(|&j| depths[j as usize]).sum::<f64>() * inv_k;
                let spread: f64 = nb_row
                    .iter()
                    .map(|&j| (depths[j as usize] - mean).powi(2))
                    .sum();
                if spread == 0.0 {
                    count += 1;
                    first.get_or_insert(i);
                    *ms = [mean, 0.0];
                } else {
                    *ms = [mean, (depths[i] - mean) / spread];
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
    Ok(WeightCoefficients {
        inv_k,
        mean_slope,
        degenerate_rows: per_chunk.iter().map(|c| c.0).sum(),
    })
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
        let coef = closed_form_weights(&depths, &nb, 4, DegeneratePolicy::Fail).unwrap();
        assert_eq!(coef.degenerate_rows, 0);
        let w = coef.materialize(&depths, &nb, 4);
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
        let coef = closed_form_weights(&depths, &nb, 3, DegeneratePolicy::UniformWeights).unwrap();
        assert_eq!(coef.degenerate_rows, 1);
        let w = coef.materialize(&depths, &nb, 3);
        assert!(w[..3].iter().all(|&x| (x - 1.0 / 3.0).abs() < 1e-15));
        assert_eq!(
            closed_form_weights(&depths, &nb, 3, DegeneratePolicy::Fail).unwrap_err(),
            0
        );
    }
}
