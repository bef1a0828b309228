//! Stage 5: conjugate gradients on the normal equations, from the prediction, with SciPy's
//! stopping rule.
//!
//! This reproduces `scipy.sparse.linalg.cg(AᵀA, Aᵀb, x0, tol=recon_tol)` as SciPy ≤ 1.11 runs it
//! when `atol` is not given (the "legacy" tolerance), which is how the reference calls it:
//! 1. r₀ = Aᵀb − AᵀA·x₀. If ‖r₀‖ ≤ recon_tol (an *absolute* test) return x₀.
//! 2. atol = recon_tol·‖Aᵀb‖ (recon_tol itself when Aᵀb = 0). If ‖r₀‖ < atol return x₀.
//! 3. Unpreconditioned Hestenes–Stiefel iterations on the recursively updated residual r. After
//!    iteration `it`, if ‖r‖ ≤ atol and `it` > 1, r is replaced by the true residual
//!    Aᵀb − AᵀA·x and re-tested; iteration continues from that r if the re-test fails.
//! 4. Stop after `max_iters` iterations (SciPy default 10·N_free) without convergence.

use crate::linalg::{chunk_count, difference, dot, update_direction, update_solution};

/// The operator CG needs: AᵀA applied to a direction, and Aᵀb. Both solvers share the loop and
/// its stopping rule; they differ only in how the product is computed.
pub(crate) trait NormalOperator {
    /// Scratch space of one application, allocated once per solve.
    type Workspace;
    /// Number of unknowns (free points).
    fn n_free(&self) -> usize;
    /// Number of rows of A (free points and anchors).
    fn n_points(&self) -> usize;
    /// Aᵀb.
    fn rhs(&self) -> &[f64];
    /// A fresh workspace.
    fn workspace(&self) -> Self::Workspace;
    /// `q = AᵀA·p`, returning p·q. `p` has one entry per point and is zero at the anchors; `q`
    /// has `n_free`; `partials` one entry per chunk of `q`.
    fn apply_normal_dot(
        &self,
        p: &[f64],
        ws: &mut Self::Workspace,
        q: &mut [f64],
        partials: &mut [f64],
    ) -> f64;
}

/// How the CG solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CgReport {
    /// Iterations run (each applies AᵀA once).
    pub iterations: usize,
    /// Whether the tolerance test passed (SciPy `info == 0`).
    pub converged: bool,
    /// Whether CG stopped on a non-positive or non-finite curvature pᵀAᵀAp.
    pub breakdown: bool,
    /// ‖Aᵀb − AᵀA·x‖ of the last residual CG held.
    pub residual_norm: f64,
    /// The absolute tolerance it was compared with.
    pub tolerance_abs: f64,
    /// ‖Aᵀb‖.
    pub rhs_norm: f64,
}

impl CgReport {
    /// The report before the first residual: ‖Aᵀb‖ and SciPy's legacy absolute tolerance,
    /// `recon_tol`·‖Aᵀb‖ (`recon_tol` itself when Aᵀb = 0).
    pub fn for_rhs(rhs_norm: f64, recon_tol: f64) -> Self {
        Self {
            rhs_norm,
            tolerance_abs: if rhs_norm == 0.0 {
                recon_tol
            } else {
                recon_tol * rhs_norm
            },
            ..Self::default()
        }
    }

    /// SciPy's test on the initial residual ‖r₀‖ (stored in `residual_norm`): an absolute
    /// `recon_tol`, or below the absolute tolerance.
    pub fn start_is_converged(&self, recon_tol: f64) -> bool {
        self.residual_norm <= recon_tol || self.residual_norm < self.tolerance_abs
    }

    /// ‖r‖ / ‖Aᵀb‖ (0 when the right-hand side is zero).
    pub fn relative_residual(&self) -> f64 {
        if self.rhs_norm > 0.0 {
            self.residual_norm / self.rhs_norm
        } else {
            0.0
        }
    }
}

/// Solves in place from `x` (the initial guess of the free depths on entry).
pub(crate) fn solve<Op: NormalOperator>(
    sys: &Op,
    x_free: &mut [f64],
    recon_tol: f64,
    max_iters: usize,
) -> CgReport {
    let n = sys.n_free();
    debug_assert_eq!(x_free.len(), n);
    let mut partials = vec![0.0; chunk_count(n)];
    // x and p carry zeros at the anchors so A can gather them without a branch.
    let mut x = vec![0.0; sys.n_points()];
    x[..n].copy_from_slice(x_free);
    let mut p = vec![0.0; sys.n_points()];
    let mut r = vec![0.0; n];
    let mut q = vec![0.0; n];
    let mut ws = sys.workspace();

    let rhs = sys.rhs();
    let mut report = CgReport::for_rhs(dot(rhs, rhs, &mut partials).sqrt(), recon_tol);

    let true_residual =
        |x: &[f64], r: &mut [f64], ws: &mut Op::Workspace, q: &mut [f64], parts: &mut [f64]| {
            sys.apply_normal_dot(x, ws, q, parts);
            difference(rhs, q, r, parts)
        };

    let mut rr = true_residual(&x, &mut r, &mut ws, &mut q, &mut partials);
    report.residual_norm = rr.sqrt();
    if report.start_is_converged(recon_tol) {
        report.converged = true;
        return report;
    }

    let mut rho_prev = 0.0;
    while report.iterations < max_iters {
        report.iterations += 1;
        let rho = rr;
        if report.iterations > 1 {
            update_direction(rho / rho_prev, &r, &mut p[..n]);
        } else {
            p[..n].copy_from_slice(&r);
        }
        let curvature = sys.apply_normal_dot(&p, &mut ws, &mut q, &mut partials);
        if !(curvature > 0.0 && curvature.is_finite()) {
            report.breakdown = true;
            break;
        }
        let alpha = rho / curvature;
        rr = update_solution(alpha, &p[..n], &q, &mut x[..n], &mut r, &mut partials);
        report.residual_norm = rr.sqrt();
        if report.residual_norm <= report.tolerance_abs {
            if report.iterations == 1 {
                report.converged = true;
                break;
            }
            rr = true_residual(&x, &mut r, &mut ws, &mut q, &mut partials);
            report.residual_norm = rr.sqrt();
            if report.residual_norm <= report.tolerance_abs {
                report.converged = true;
                break;
            }
        }
        rho_prev = rho;
    }
    x_free.copy_from_slice(&x[..n]);
    report
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::system::NormalEquations;
    use crate::weights::closed_form_weights;
    use crate::{DegeneratePolicy, GdcSolver};

    /// A chain of 6 points: free 0..4 at positions 0..4 with predicted depths on the ramp
    /// 12, 14, 16, 18; anchors 4 (position −1, depth 10) and 5 (position 4, depth 20). Free points
    /// are reconstructed from their chain neighbours, anchors from their two nearest free points
    /// (closed-form weights 2 and −1), so the ramp has zero residual everywhere.
    const NEIGHBORS: [u32; 12] = [4, 1, 0, 2, 1, 3, 2, 5, 0, 1, 3, 2];
    const DEPTHS: [f64; 6] = [12.0, 14.0, 16.0, 18.0, 10.0, 20.0];
    const ANCHORS: [f64; 2] = [10.0, 20.0];

    fn chain_weights() -> Vec<f64> {
        let (w, _) = closed_form_weights(&DEPTHS, &NEIGHBORS, 2, DegeneratePolicy::Fail).unwrap();
        assert_eq!(&w[8..], &[2.0, -1.0, 2.0, -1.0]);
        w
    }

    #[test]
    fn converges_to_the_interpolant_on_a_chain() {
        let weights = chain_weights();
        let sys = NormalEquations::new(4, &NEIGHBORS, &weights, 2, &ANCHORS, GdcSolver::Reference);
        let mut x = vec![0.0; 4];
        let report = solve(&sys, &mut x, 1e-12, 100);
        assert!(report.converged && !report.breakdown, "{report:?}");
        // Free points between anchors 10 (left of 0) and 20 (right of 3) interpolate linearly.
        for (i, xi) in x.iter().enumerate() {
            assert!((xi - (12.0 + 2.0 * i as f64)).abs() < 1e-8, "x = {x:?}");
        }
        assert!(report.iterations <= 4, "CG on 4 unknowns: {report:?}");
    }

    #[test]
    fn zero_tolerance_runs_exactly_the_cap() {
        let weights = chain_weights();
        let sys = NormalEquations::new(4, &NEIGHBORS, &weights, 2, &ANCHORS, GdcSolver::Reference);
        let mut x = vec![0.0; 4];
        let report = solve(&sys, &mut x, 0.0, 2);
        assert_eq!(report.iterations, 2);
        assert!(!report.converged);
    }

    #[test]
    fn starts_at_the_solution_means_no_iterations() {
        let weights = chain_weights();
        let sys = NormalEquations::new(4, &NEIGHBORS, &weights, 2, &ANCHORS, GdcSolver::Reference);
        let mut x = DEPTHS[..4].to_vec();
        let report = solve(&sys, &mut x, 5e-4, 100);
        assert_eq!(report.iterations, 0);
        assert!(report.converged);
    }
}
