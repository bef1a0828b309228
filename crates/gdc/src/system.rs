//! Stage 4: the sparse least-squares system and its normal-equation operator.
//!
//! With M = I − W over all N points (free first, then anchors) and g the anchors' LiDAR depths,
//! GDC minimises ‖M·[x; g]‖² over the free depths x. A = M restricted to the free columns
//! (N × N_free, identity on the free rows).
//!
//! AᵀA·p is applied in one sweep over the rows: row i gathers its k neighbours to form
//! tᵢ = (A·p)ᵢ and immediately scatters −wᵢⱼ·tᵢ to column j of Aᵀ·t, so A is stored once, in
//! the neighbour layout (u32 index and f64 weight per entry), with no transposed copy. The rows
//! are split into a fixed number of parts, each scattering into its own buffer; the buffers are
//! then added in part order. The result is therefore independent of the number of threads.
//!
//! The reference writes A = [I − W_PL,PL; W_L,PL], b = [W_PL,L·g; g − W_L,L·g]: our anchor rows
//! are the negation of its rows, which leaves AᵀA and Aᵀb exactly unchanged.

use crate::cg::NormalOperator;
use crate::linalg::{dot_seq, CHUNK};
use crate::GdcSolver;
use rayon::prelude::*;
use std::ops::Range;

/// Row parts scattered independently (in parallel; the combining pass is written for two).
/// Fixed, not the thread count, so results never depend on the machine; two keep both cores
/// of a small machine busy, and batch runs parallelise over frames anyway.
const SCATTER_PARTS: usize = 2;

/// Σ of the terms with four fixed-order accumulators: rows are short, and a single
/// accumulator would make every addition wait for the previous one.
#[inline(always)]
fn sum_over(terms: impl Iterator<Item = f64>) -> f64 {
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
    /// Per part: its rows' contributions to Aᵀ·t (without the identity), one entry per point.
    /// Zero at the free points between applications (the combining pass clears what it
    /// reads); entries at anchors are never read and never cleared.
    scatter: [Vec<f64>; SCATTER_PARTS],
}

/// The normal equations AᵀA·x = Aᵀb of one frame.
pub(crate) struct NormalEquations<'a> {
    n_free: usize,
    k: usize,
    /// N × k neighbour indices (point order).
    neighbors: &'a [u32],
    /// N × k weights in the same layout.
    weights: &'a [f64],
    /// Which row kernel applies the operator.
    solver: GdcSolver,
    /// Aᵀb.
    pub(crate) rhs: Vec<f64>,
}

impl<'a> NormalEquations<'a> {
    /// Builds Aᵀb from the graph (`anchor_depths`: the anchors' LiDAR depths, in point order).
    pub(crate) fn new(
        n_free: usize,
        neighbors: &'a [u32],
        weights: &'a [f64],
        k: usize,
        anchor_depths: &[f64],
        solver: GdcSolver,
    ) -> Self {
        let n_points = n_free + anchor_depths.len();
        debug_assert_eq!(neighbors.len(), n_points * k);
        debug_assert_eq!(weights.len(), n_points * k);
        // The operator's inner loop relies on this to index without bounds checks.
        assert!(
            neighbors.iter().all(|&j| (j as usize) < n_points),
            "neighbour index out of range"
        );

        // b = −(the constant part of M·[x; g]): anchor neighbours and the anchors' own g.
        let b: Vec<f64> = neighbors
            .par_chunks(k)
            .zip(weights.par_chunks(k))
            .enumerate()
            .map(|(i, (nb, w))| {
                let mut constant = if i >= n_free {
                    anchor_depths[i - n_free]
                } else {
                    0.0
                };
                for (&j, &wj) in nb.iter().zip(w) {
                    let j = j as usize;
                    if j >= n_free {
                        constant -= wj * anchor_depths[j - n_free];
                    }
                }
                -constant
            })
            .collect();

        // Aᵀb by one sequential scatter.
        let mut atb = b[..n_free].to_vec();
        for (i, (nb, w)) in neighbors
            .chunks_exact(k)
            .zip(weights.chunks_exact(k))
            .enumerate()
        {
            for (&j, &wj) in nb.iter().zip(w) {
                let j = j as usize;
                if j < n_free {
                    atb[j] -= wj * b[i];
                }
            }
        }
        Self {
            n_free,
            k,
            neighbors,
            weights,
            solver,
            rhs: atb,
        }
    }

    /// Stored non-zeros of M (k per point).
    pub(crate) fn nnz(&self) -> usize {
        self.neighbors.len()
    }

    /// Rows `rows`: writes (A·p) into `t` (indexed from `rows.start`) and adds their Aᵀ
    /// contributions (without the identity) into `scatter`.
    fn rows_pass(&self, rows: Range<usize>, p: &[f64], t: &mut [f64], scatter: &mut [f64]) {
        match (self.solver, self.k) {
            // Measured on a 375×1242 frame (AMD EPYC with AVX-512, best of 6 runs): this
            // unrolled body without bounds checks takes 0.65 ms an iteration, the AVX2 version
            // with gathers it replaced 0.74 ms, and the plain loop 1.05 ms.
            (GdcSolver::Fast, 10) => self.rows_pass_k::<10>(rows, p, t, scatter),
            (_, k) => self.rows_pass_dyn(k, rows, p, t, scatter),
        }
    }

    #[inline(always)]
    fn rows_pass_k<const K: usize>(
        &self,
        rows: Range<usize>,
        p: &[f64],
        t: &mut [f64],
        scatter: &mut [f64],
    ) {
        let n_free = self.n_free;
        let n_points = self.n_points();
        assert!(p.len() >= n_points && scatter.len() >= n_points);
        let neighbors = &self.neighbors[rows.start * K..rows.end * K];
        let weights = &self.weights[rows.start * K..rows.end * K];
        for (((i, ti), nb), w) in rows
            .zip(t.iter_mut())
            .zip(neighbors.chunks_exact(K))
            .zip(weights.chunks_exact(K))
        {
            // SAFETY: `new` checked that every neighbour index is below n_points, and p and
            // scatter hold n_points entries (asserted above).
            let acc = sum_over(
                w.iter()
                    .zip(nb)
                    .map(|(&wl, &j)| wl * unsafe { *p.get_unchecked(j as usize) }),
            );
            let value = if i < n_free { p[i] - acc } else { -acc };
            *ti = value;
            for (&wl, &j) in w.iter().zip(nb) {
                // SAFETY: as above.
                unsafe { *scatter.get_unchecked_mut(j as usize) += wl * value };
            }
        }
    }

    #[inline(always)]
    fn rows_pass_dyn(
        &self,
        k: usize,
        rows: Range<usize>,
        p: &[f64],
        t: &mut [f64],
        scatter: &mut [f64],
    ) {
        let n_free = self.n_free;
        let neighbors = &self.neighbors[rows.start * k..rows.end * k];
        let weights = &self.weights[rows.start * k..rows.end * k];
        for (((i, ti), nb), w) in rows
            .zip(t.iter_mut())
            .zip(neighbors.chunks_exact(k))
            .zip(weights.chunks_exact(k))
        {
            let acc = sum_over(w.iter().zip(nb).map(|(&wl, &j)| wl * p[j as usize]));
            let value = if i < n_free { p[i] - acc } else { -acc };
            *ti = value;
            for (&wl, &j) in w.iter().zip(nb) {
                scatter[j as usize] += wl * value;
            }
        }
    }
}

impl NormalOperator for NormalEquations<'_> {
    type Workspace = Workspace;

    fn n_free(&self) -> usize {
        self.n_free
    }

    fn n_points(&self) -> usize {
        self.neighbors.len() / self.k
    }

    fn rhs(&self) -> &[f64] {
        &self.rhs
    }

    fn workspace(&self) -> Workspace {
        Workspace {
            t: vec![0.0; self.n_points()],
            scatter: std::array::from_fn(|_| vec![0.0; self.n_points()]),
        }
    }

    fn apply_normal_dot(
        &self,
        p: &[f64],
        ws: &mut Workspace,
        q: &mut [f64],
        partials: &mut [f64],
    ) -> f64 {
        debug_assert!(p[self.n_free..].iter().all(|&x| x == 0.0));
        let n = self.n_points();
        let part_rows = n.div_ceil(SCATTER_PARTS).max(1);
        ws.t.par_chunks_mut(part_rows)
            .zip(ws.scatter.par_iter_mut())
            .enumerate()
            .for_each(|(part, (t, scatter))| {
                let start = part * part_rows;
                self.rows_pass(start..start + t.len(), p, t, scatter);
            });
        // q = t − Σ_parts scatter, clearing the scatter buffers for the next application while
        // their lines are in cache.
        let t = &ws.t;
        let [s0, s1] = &mut ws.scatter;
        partials
            .par_iter_mut()
            .zip(
                q.par_chunks_mut(CHUNK)
                    .zip(p[..self.n_free].par_chunks(CHUNK)),
            )
            .zip(s0.par_chunks_mut(CHUNK).zip(s1.par_chunks_mut(CHUNK)))
            .enumerate()
            .for_each(|(chunk, ((part, (qc, pc)), (c0, c1)))| {
                let tc = &t[chunk * CHUNK..chunk * CHUNK + qc.len()];
                for (((qj, &tj), a), b) in
                    qc.iter_mut().zip(tc).zip(c0.iter_mut()).zip(c1.iter_mut())
                {
                    *qj = tj - (*a + *b);
                    *a = 0.0;
                    *b = 0.0;
                }
                *part = dot_seq(pc, qc);
            });
        partials.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random 10-neighbour graph over `n` points with rough weights and directions.
    fn random_system(n: usize, n_free: usize) -> (Vec<u32>, Vec<f64>, Vec<f64>) {
        let mut s = 99u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut neighbors = Vec::new();
        for i in 0..n {
            let mut row: Vec<u32> = Vec::new();
            while row.len() < 10 {
                let j = ((i as f64 + (rnd() - 0.5) * 60.0).clamp(0.0, (n - 1) as f64)) as u32;
                if j as usize != i && !row.contains(&j) {
                    row.push(j);
                }
            }
            neighbors.extend(row);
        }
        let weights = (0..n * 10).map(|_| rnd() * 0.4 - 0.1).collect();
        let p = (0..n)
            .map(|i| if i < n_free { rnd() * 10.0 - 5.0 } else { 0.0 })
            .collect();
        (neighbors, weights, p)
    }

    #[test]
    fn every_rows_pass_gives_the_same_bits() {
        let (n, n_free) = (500, 450);
        let (neighbors, weights, p) = random_system(n, n_free);
        let anchors = vec![0.0; n - n_free];
        let fast =
            NormalEquations::new(n_free, &neighbors, &weights, 10, &anchors, GdcSolver::Fast);
        let reference = NormalEquations::new(
            n_free,
            &neighbors,
            &weights,
            10,
            &anchors,
            GdcSolver::Reference,
        );
        let run = |pass: &dyn Fn(&mut [f64], &mut [f64])| {
            let (mut t, mut scatter) = (vec![0.0; n], vec![0.0; n]);
            pass(&mut t, &mut scatter);
            (t, scatter)
        };
        let bits = |v: &(Vec<f64>, Vec<f64>)| -> Vec<u64> {
            v.0.iter().chain(&v.1).map(|x| x.to_bits()).collect()
        };
        let unrolled = run(&|t, s| fast.rows_pass_k::<10>(0..n, &p, t, s));
        let generic = run(&|t, s| fast.rows_pass_dyn(10, 0..n, &p, t, s));
        assert_eq!(bits(&unrolled), bits(&generic));
        assert_eq!(
            bits(&unrolled),
            bits(&run(&|t, s| fast.rows_pass(0..n, &p, t, s)))
        );
        assert_eq!(
            bits(&unrolled),
            bits(&run(&|t, s| reference.rows_pass(0..n, &p, t, s)))
        );
    }
}
