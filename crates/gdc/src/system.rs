//! Stage 4: the sparse least-squares system and its normal-equation operator.
//!
//! With M = I − W over all N points (free first, then anchors) and g the anchors' LiDAR depths,
//! GDC minimises ‖M·[x; g]‖² over the free depths x. A = M restricted to the free columns
//! (N × N_free, identity on the free rows).
//!
//! AᵀA·p is applied in one sweep over the rows: row i gathers its k neighbours to form
//! tᵢ = (A·p)ᵢ and immediately scatters −wᵢⱼ·tᵢ to column j of Aᵀ·t. Weights are recomputed
//! from the per-point coefficients (bit-identical every time), so per iteration only the u32
//! neighbour array and two coefficients per row stream through memory. The rows are split into
//! a fixed number of parts, each scattering into its own buffer; the buffers are then added in
//! part order. The result is therefore independent of the number of threads.
//!
//! The reference writes A = [I − W_PL,PL; W_L,PL], b = [W_PL,L·g; g − W_L,L·g]: our anchor rows
//! are the negation of its rows, which leaves AᵀA and Aᵀb exactly unchanged.

use crate::linalg::{dot_seq, CHUNK};
use crate::weights::WeightCoefficients;
use rayon::prelude::*;

/// Row parts scattered independently (in parallel). Fixed, not the thread count, so results
/// never depend on the machine; two keep both cores of a small machine busy, and batch runs
/// parallelise over frames anyway.
const SCATTER_PARTS: usize = 2;

/// Σ term(i) over the indices, with four fixed-order accumulators: rows are short, and a
/// single accumulator would make every addition wait for the previous one.
#[inline(always)]
fn sum_over(terms: impl ExactSizeIterator<Item = f64>) -> f64 {
    let mut acc = [0.0f64; 4];
    for (n, term) in terms.enumerate() {
        acc[n & 3] += term;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Scratch vectors of one operator application, allocated once per solve.
pub(crate) struct Workspace {
    /// A·p, one entry per point.
    t: Vec<f64>,
    /// Per part: its rows' contributions to Aᵀ·t, one entry per point.
    scatter: Vec<Vec<f64>>,
    /// Per part: the current row's k weights.
    row_weights: Vec<Vec<f64>>,
}

/// The normal equations AᵀA·x = Aᵀb of one frame.
pub(crate) struct NormalEquations<'a> {
    n_free: usize,
    k: usize,
    neighbors: &'a [u32],
    depths: &'a [f64],
    mean_slope: &'a [[f64; 2]],
    inv_k: f64,
    /// Aᵀb.
    pub(crate) rhs: Vec<f64>,
}

impl<'a> NormalEquations<'a> {
    /// Builds Aᵀb from the graph (`depths`: predicted depths of all N points; `anchor_depths`:
    /// the anchors' LiDAR depths, in point order).
    pub(crate) fn new(
        n_free: usize,
        neighbors: &'a [u32],
        k: usize,
        depths: &'a [f64],
        coef: &'a WeightCoefficients,
        anchor_depths: &[f64],
    ) -> Self {
        let n_points = n_free + anchor_depths.len();
        debug_assert_eq!(neighbors.len(), n_points * k);
        debug_assert_eq!(depths.len(), n_points);
        let inv_k = coef.inv_k;
        let mean_slope = &coef.mean_slope[..];

        // b = −(the constant part of M·[x; g]): anchor neighbours and the anchors' own g.
        let b: Vec<f64> = neighbors
            .par_chunks(k)
            .zip(mean_slope.par_iter())
            .enumerate()
            .map(|(i, (nb, &ms))| {
                let mut constant = if i >= n_free {
                    anchor_depths[i - n_free]
                } else {
                    0.0
                };
                for &j in nb {
                    let j = j as usize;
                    if j >= n_free {
                        let w = WeightCoefficients::weight(inv_k, ms, depths[j]);
                        constant -= w * anchor_depths[j - n_free];
                    }
                }
                -constant
            })
            .collect();

        // Aᵀb by one sequential scatter.
        let mut atb = b[..n_free].to_vec();
        for (i, (nb, &ms)) in neighbors.chunks_exact(k).zip(mean_slope).enumerate() {
            for &j in nb {
                let j = j as usize;
                if j < n_free {
                    atb[j] -= WeightCoefficients::weight(inv_k, ms, depths[j]) * b[i];
                }
            }
        }
        Self {
            n_free,
            k,
            neighbors,
            depths,
            mean_slope,
            inv_k,
            rhs: atb,
        }
    }

    /// Number of unknowns.
    pub(crate) fn n_free(&self) -> usize {
        self.n_free
    }

    /// Number of rows of A (free points and anchors).
    pub(crate) fn n_points(&self) -> usize {
        self.depths.len()
    }

    /// Stored non-zeros of M (k per point).
    pub(crate) fn nnz(&self) -> usize {
        self.neighbors.len()
    }

    /// Scratch space for [`NormalEquations::apply_normal_dot`].
    pub(crate) fn workspace(&self) -> Workspace {
        Workspace {
            t: vec![0.0; self.n_points()],
            scatter: vec![vec![0.0; self.n_points()]; SCATTER_PARTS],
            row_weights: vec![vec![0.0; self.k]; SCATTER_PARTS],
        }
    }

    /// Rows `first..first + t.len()`: writes (A·p) into `t` and adds their Aᵀ contributions
    /// (without the identity) into `scatter`, which it zeroes first.
    fn rows_pass(
        &self,
        first: usize,
        p: &[f64],
        t: &mut [f64],
        scatter: &mut [f64],
        w: &mut [f64],
    ) {
        scatter.fill(0.0);
        // The common k gets a fully unrolled body.
        match self.k {
            10 => self.rows_pass_k::<10>(first, p, t, scatter),
            _ => self.rows_pass_any(first, p, t, scatter, w),
        }
    }

    fn rows_pass_k<const K: usize>(
        &self,
        first: usize,
        p: &[f64],
        t: &mut [f64],
        scatter: &mut [f64],
    ) {
        let (n_free, inv_k) = (self.n_free, self.inv_k);
        let rows = first..first + t.len();
        let neighbors = &self.neighbors[rows.start * K..rows.end * K];
        let mean_slope = &self.mean_slope[rows];
        for (offset, ((ti, nb), &ms)) in t
            .iter_mut()
            .zip(neighbors.chunks_exact(K))
            .zip(mean_slope)
            .enumerate()
        {
            let i = first + offset;
            let mut w = [0.0f64; K];
            for (wl, &j) in w.iter_mut().zip(nb) {
                *wl = WeightCoefficients::weight(inv_k, ms, self.depths[j as usize]);
            }
            let acc = sum_over(w.iter().zip(nb).map(|(&wl, &j)| wl * p[j as usize]));
            let value = if i < n_free { p[i] - acc } else { -acc };
            *ti = value;
            for (&wl, &j) in w.iter().zip(nb) {
                scatter[j as usize] += wl * value;
            }
        }
    }

    fn rows_pass_any(
        &self,
        first: usize,
        p: &[f64],
        t: &mut [f64],
        scatter: &mut [f64],
        w: &mut [f64],
    ) {
        let (k, n_free, inv_k) = (self.k, self.n_free, self.inv_k);
        for (offset, ti) in t.iter_mut().enumerate() {
            let i = first + offset;
            let nb = &self.neighbors[i * k..(i + 1) * k];
            let ms = self.mean_slope[i];
            for (wl, &j) in w.iter_mut().zip(nb) {
                *wl = WeightCoefficients::weight(inv_k, ms, self.depths[j as usize]);
            }
            let acc = sum_over(w.iter().zip(nb).map(|(&wl, &j)| wl * p[j as usize]));
            let value = if i < n_free { p[i] - acc } else { -acc };
            *ti = value;
            for (&wl, &j) in w.iter().zip(nb) {
                scatter[j as usize] += wl * value;
            }
        }
    }

    /// `q = AᵀA·p`, returning p·q. `p` has one entry per point and is zero at the anchors; `q`
    /// has `n_free`; `partials` one entry per [`CHUNK`] of `q`.
    pub(crate) fn apply_normal_dot(
        &self,
        p: &[f64],
        ws: &mut Workspace,
        q: &mut [f64],
        partials: &mut [f64],
    ) -> f64 {
        debug_assert!(p[self.n_free..].iter().all(|&x| x == 0.0));
        let part_rows = self.n_points().div_ceil(SCATTER_PARTS).max(1);
        ws.t.par_chunks_mut(part_rows)
            .zip(ws.scatter.par_iter_mut())
            .zip(ws.row_weights.par_iter_mut())
            .enumerate()
            .for_each(|(part, ((t, scatter), w))| {
                self.rows_pass(part * part_rows, p, t, scatter, w);
            });
        let (t, scatter) = (&ws.t, &ws.scatter);
        partials
            .par_iter_mut()
            .zip(
                q.par_chunks_mut(CHUNK)
                    .zip(p[..self.n_free].par_chunks(CHUNK)),
            )
            .enumerate()
            .for_each(|(chunk, (part, (qc, pc)))| {
                let first = chunk * CHUNK;
                for (offset, qj) in qc.iter_mut().enumerate() {
                    let j = first + offset;
                    let mut contributions = 0.0;
                    for s in scatter {
                        contributions += s[j];
                    }
                    *qj = t[j] - contributions;
                }
                *part = dot_seq(pc, qc);
            });
        partials.iter().sum()
    }
}
