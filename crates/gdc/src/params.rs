//! GDC parameters and the presets of the pipelines that call it.

use crate::GdcError;

/// The box a lifted point must lie in to take part (rectified camera frame, metres):
/// `z_min < z < z_max`, `x_min ≤ x < x_max`, `y_min ≤ y < y_max` (y points down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionFilter {
    /// Exclusive lower bound on depth z.
    pub z_min_m: f64,
    /// Exclusive upper bound on depth z.
    pub z_max_m: f64,
    /// Inclusive lower bound on x (right).
    pub x_min_m: f64,
    /// Exclusive upper bound on x.
    pub x_max_m: f64,
    /// Inclusive lower bound on y (down): −1 is 1 m above the camera.
    pub y_min_m: f64,
    /// Exclusive upper bound on y: 2.5 m below the camera (the ground is at ≈ +1.65).
    pub y_max_m: f64,
}

impl RegionFilter {
    /// The official box: 1 < z < 80, −40 ≤ x < 40, −1 ≤ y < 2.5.
    pub const OFFICIAL: Self = Self {
        z_min_m: 1.0,
        z_max_m: 80.0,
        x_min_m: -40.0,
        x_max_m: 40.0,
        y_min_m: -1.0,
        y_max_m: 2.5,
    };

    /// Whether the point `[x, y, z]` lies in the box.
    #[inline]
    pub fn contains(&self, p: &[f64; 3]) -> bool {
        p[2] > self.z_min_m
            && p[2] < self.z_max_m
            && p[0] >= self.x_min_m
            && p[0] < self.x_max_m
            && p[1] >= self.y_min_m
            && p[1] < self.y_max_m
    }
}

/// What to do when all neighbour depths of a point are equal (Σ(z_j − z̄)² = 0), where the
/// reconstruction weights are undefined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DegeneratePolicy {
    /// Use the uniform weights 1/k for that point (the minimum-norm least-squares weights).
    #[default]
    UniformWeights,
    /// Fail the frame with [`GdcError::DegenerateNeighbourhood`], as the reference does
    /// (FusionDepth then keeps the undecorated prediction).
    Fail,
}

/// Which implementation of the CG sweep solves the normal equations. Both give the same bits
/// (a test holds them to it on the parity fixtures); `Reference` is the plain loop, kept as the
/// readable definition and as the path the parity tests name.
///
/// A faster-converging method (preconditioned CG, a better start, f32 storage) was measured and
/// rejected: the method's result is an early-stopped CG iterate, and any such change moves it.
/// Storing the weights in f32 alone moved the corrected pixels by 3.4–6.7 mm on average (up to
/// 7 cm), more than the 2 mm the result may move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GdcSolver {
    /// The unrolled sweep without bounds checks: the default.
    #[default]
    Fast,
    /// The plain sweep, one generic loop.
    Reference,
}

impl GdcSolver {
    /// Every solver, in the order of [`GdcSolver::name`]'s documentation.
    pub const ALL: [Self; 2] = [Self::Fast, Self::Reference];

    /// The name used in flags and config files: `fast` or `reference`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fast => "fast",
            Self::Reference => "reference",
        }
    }

    /// Parses [`GdcSolver::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Parameters of [`crate::correct`]. Use a preset and adjust fields as needed.
#[derive(Debug, Clone, PartialEq)]
pub struct GdcParams {
    /// Neighbours per point (self excluded).
    pub k: usize,
    /// The reference's ridge term on the weight system. It cancels exactly in the closed-form
    /// solution, so it has no effect; kept so parameter sets read like the reference's.
    pub w_tol: f64,
    /// CG relative tolerance: stop when ‖AᵀA·x − Aᵀb‖ ≤ `recon_tol`·‖Aᵀb‖ (SciPy ≤ 1.11
    /// `cg(tol=recon_tol)` with the legacy `atol`). `0.0` runs exactly `max_iters` iterations.
    pub recon_tol: f64,
    /// Pitch band (degrees) for pseudo-LiDAR points: low ≤ asin(y/‖p‖) < high, positive below the
    /// optical axis.
    pub consider_range_deg: (f64, f64),
    /// Iteration cap (SciPy's `maxiter`); `None` = SciPy's default of 10 × the number of free
    /// points. The tolerance test still applies; set `recon_tol = 0.0` for a fixed count.
    pub max_iters: Option<usize>,
    /// The region box applied to lifted prediction and LiDAR points.
    pub region: RegionFilter,
    /// Maximum |prediction − LiDAR| (m) for a LiDAR pixel to become an anchor (exclusive).
    pub anchor_max_diff_m: f64,
    /// Whether pseudo-LiDAR points are restricted to a voxel-subsample mask (PL++ batch mode);
    /// the mask is then an input of [`crate::correct_subsampled`].
    pub subsample: bool,
    /// Behaviour on equal neighbour depths.
    pub degenerate: DegeneratePolicy,
    /// How CG applies the normal equations.
    pub solver: GdcSolver,
}

impl Default for GdcParams {
    fn default() -> Self {
        Self::fusiondepth_beams()
    }
}

impl GdcParams {
    /// FusionDepth's teacher for beam inputs (`inf_gdc.py`, `evaluate_depth.py --eval_gdc`):
    /// k 10, W_tol 3e‑5, recon_tol 5e‑4, band (−0.1°, 4.0°).
    pub fn fusiondepth_beams() -> Self {
        Self {
            k: 10,
            w_tol: 3e-5,
            recon_tol: 5e-4,
            consider_range_deg: (-0.1, 4.0),
            max_iters: None,
            region: RegionFilter::OFFICIAL,
            anchor_max_diff_m: 2.0,
            subsample: false,
            degenerate: DegeneratePolicy::UniformWeights,
            solver: GdcSolver::Fast,
        }
    }

    /// FusionDepth with random-point LiDAR input: band (−1.5°, 9°). (`evaluate_depth.py` uses
    /// (−10°, 10°) for random sampling with more than 4 beams: set `consider_range_deg`.)
    pub fn fusiondepth_random() -> Self {
        Self {
            consider_range_deg: (-1.5, 9.0),
            ..Self::fusiondepth_beams()
        }
    }

    /// FusionDepth's completion evaluation: band (−3°, 9°).
    pub fn completion() -> Self {
        Self {
            consider_range_deg: (-3.0, 9.0),
            ..Self::fusiondepth_beams()
        }
    }

    /// Pseudo-LiDAR++ `main_batch.py` defaults: W_tol 1e‑5, band (−0.1°, 3.0°), voxel
    /// subsampling on (the mask is an input).
    pub fn plpp_batch() -> Self {
        Self {
            w_tol: 1e-5,
            consider_range_deg: (-0.1, 3.0),
            subsample: true,
            ..Self::fusiondepth_beams()
        }
    }

    /// The band in radians, converted as `np.radians` does.
    pub fn consider_range_rad(&self) -> (f64, f64) {
        let (lo, hi) = self.consider_range_deg;
        (lo.to_radians(), hi.to_radians())
    }

    /// Checks every field for a usable value.
    pub fn validate(&self) -> Result<(), GdcError> {
        let bad = |m: String| Err(GdcError::InvalidParameter(m));
        if self.k == 0 {
            return bad("k must be at least 1".into());
        }
        if self.k > u32::MAX as usize / 2 {
            return bad(format!("k = {} is too large", self.k));
        }
        if !(self.recon_tol.is_finite() && self.recon_tol >= 0.0) {
            return bad(format!(
                "recon_tol must be finite and ≥ 0, got {}",
                self.recon_tol
            ));
        }
        let (lo, hi) = self.consider_range_deg;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return bad(format!(
                "consider_range_deg must be finite with low < high, got ({lo}, {hi})"
            ));
        }
        let r = &self.region;
        let pairs = [
            ("z", r.z_min_m, r.z_max_m),
            ("x", r.x_min_m, r.x_max_m),
            ("y", r.y_min_m, r.y_max_m),
        ];
        for (axis, min, max) in pairs {
            if !(min.is_finite() && max.is_finite() && min < max) {
                return bad(format!(
                    "region filter on {axis} must be finite with min < max, got [{min}, {max})"
                ));
            }
        }
        if !(self.anchor_max_diff_m.is_finite() && self.anchor_max_diff_m > 0.0) {
            return bad(format!(
                "anchor_max_diff_m must be finite and > 0, got {}",
                self.anchor_max_diff_m
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_differ_only_where_documented() {
        let b = GdcParams::fusiondepth_beams();
        assert_eq!(b.consider_range_deg, (-0.1, 4.0));
        assert_eq!(
            GdcParams::fusiondepth_random().consider_range_deg,
            (-1.5, 9.0)
        );
        assert_eq!(GdcParams::completion().consider_range_deg, (-3.0, 9.0));
        let p = GdcParams::plpp_batch();
        assert!(p.subsample && p.w_tol == 1e-5 && p.consider_range_deg == (-0.1, 3.0));
        for preset in [b, p, GdcParams::completion()] {
            preset.validate().unwrap();
        }
    }

    #[test]
    fn validate_rejects_bad_values() {
        let mut p = GdcParams::fusiondepth_beams();
        p.k = 0;
        assert!(p.validate().is_err());
        let mut p = GdcParams::fusiondepth_beams();
        p.consider_range_deg = (4.0, -0.1);
        assert!(p.validate().is_err());
        let mut p = GdcParams::fusiondepth_beams();
        p.recon_tol = f64::NAN;
        assert!(p.validate().is_err());
    }

    #[test]
    fn region_bounds_are_half_open_as_documented() {
        let r = RegionFilter::OFFICIAL;
        assert!(r.contains(&[-40.0, -1.0, 1.0001]));
        assert!(!r.contains(&[40.0, 0.0, 10.0]));
        assert!(!r.contains(&[0.0, 2.5, 10.0]));
        assert!(!r.contains(&[0.0, 0.0, 1.0]));
        assert!(!r.contains(&[0.0, 0.0, 80.0]));
    }
}
