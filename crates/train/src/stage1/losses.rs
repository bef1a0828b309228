//! Stage-1 losses (reference §8.1): SSIM + L1 photometric error, per-pixel minimum reprojection
//! with the identity auto-mask, edge-aware smoothness, and the LiDAR scale-invariant term.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use fd_nn::PerScale;

/// Which LiDAR supervision the stage-1 loss adds at every scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum LidarLoss {
    /// No LiDAR term (pure self-supervision).
    Off,
    /// The official term: network depth × `metres_per_unit` (26) compared with the LiDAR.
    #[serde(alias = "scale-invariant")]
    ScaleInvariant {
        /// Network depth units → metres (the reference's hard-coded 26).
        metres_per_unit: f64,
    },
    /// Like the official term without the ×26: the network predicts metres directly.
    Metric,
}

impl Default for LidarLoss {
    fn default() -> Self {
        LidarLoss::ScaleInvariant {
            metres_per_unit: 26.0,
        }
    }
}

impl LidarLoss {
    /// Metres per network depth unit implied by this term (1 without a LiDAR term).
    pub fn metres_per_unit(self) -> f64 {
        match self {
            LidarLoss::ScaleInvariant { metres_per_unit } => metres_per_unit,
            _ => 1.0,
        }
    }
}

/// Loss settings; `Default` is the official stage-1 run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// SSIM share of the photometric error (0.85; the rest is L1).
    pub ssim_weight: f64,
    /// Smoothness weight at scale 0 (1e-3; divided by 2^s).
    pub smoothness_weight: f64,
    /// Standard deviation of the tie-break noise added to the identity losses (1e-5; 0 = none).
    pub automask_noise: f64,
    /// The LiDAR term.
    pub lidar: LidarLoss,
    /// Weight of the LiDAR term (0.1).
    pub lidar_weight: f64,
    /// LiDAR gate |D − L| < gate (metres, 2.0).
    pub lidar_gate_m: f64,
    /// Variance focus of the scale-invariant log error (0.3).
    pub lidar_variance_focus: f64,
    /// Depth range (metres) of the LiDAR mask: L > min, min < D < max (1, 80).
    pub lidar_range_m: [f64; 2],
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            ssim_weight: 0.85,
            smoothness_weight: 1e-3,
            automask_noise: 1e-5,
            lidar: LidarLoss::default(),
            lidar_weight: 0.1,
            lidar_gate_m: 2.0,
            lidar_variance_focus: 0.3,
            lidar_range_m: [1.0, 80.0],
        }
    }
}

/// The loss terms of one batch (scalar tensors; `total` carries the graph).
#[derive(Debug)]
pub struct LossTerms {
    /// Mean over pixels of the per-pixel minimum photometric error, per scale.
    pub photometric: PerScale<Tensor>,
    /// Unweighted edge-aware smoothness of the mean-normalised disparity, per scale.
    pub smooth: PerScale<Tensor>,
    /// photometric + weight·smooth/2^s, per scale (the reference's `loss/s`).
    pub scale_loss: PerScale<Tensor>,
    /// Weighted LiDAR term per scale (0 when off or when no pixel passes the mask).
    pub lidar_si: PerScale<Tensor>,
    /// Pixels that passed the LiDAR mask, per scale.
    pub lidar_valid: PerScale<i64>,
    /// Fraction of pixels whose minimum came from an identity (un-warped) source, per scale.
    pub automask_identity_frac: PerScale<f64>,
    /// Σ_s (scale_loss + lidar_si) / 4.
    pub total: Tensor,
}

impl LossTerms {
    /// `(name, value)` pairs for logs: `total`, `photometric/s`, `smooth/s`, `lidar_si/s`, ….
    pub fn named(&self) -> Vec<(String, f64)> {
        let v = |t: &Tensor| t.double_value(&[]);
        let mut out = vec![("total".to_owned(), v(&self.total))];
        for s in 0..4 {
            out.push((format!("photometric/{s}"), v(&self.photometric[s])));
            out.push((format!("smooth/{s}"), v(&self.smooth[s])));
            out.push((format!("lidar_si/{s}"), v(&self.lidar_si[s])));
            out.push((format!("lidar_valid/{s}"), self.lidar_valid[s] as f64));
            out.push((
                format!("automask_identity_frac/{s}"),
                self.automask_identity_frac[s],
            ));
        }
        out
    }
}

const SSIM_C1: f64 = 0.01 * 0.01;
const SSIM_C2: f64 = 0.03 * 0.03;

/// Per-pixel, per-channel `clamp((1 − SSIM(x, y))/2, 0, 1)` with 3×3 mean pooling after
/// reflection padding by 1.
pub fn ssim_term(x: &Tensor, y: &Tensor) -> Tensor {
    let x = x.reflection_pad2d([1, 1, 1, 1]);
    let y = y.reflection_pad2d([1, 1, 1, 1]);
    let pool = |t: &Tensor| t.avg_pool2d([3, 3], [1, 1], [0, 0], false, true, None::<i64>);
    let mu_x = pool(&x);
    let mu_y = pool(&y);
    let sigma_x = pool(&(&x * &x)) - &mu_x * &mu_x;
    let sigma_y = pool(&(&y * &y)) - &mu_y * &mu_y;
    let sigma_xy = pool(&(&x * &y)) - &mu_x * &mu_y;
    let n = (&mu_x * &mu_y * 2.0 + SSIM_C1) * (sigma_xy * 2.0 + SSIM_C2);
    let d = (&mu_x * &mu_x + &mu_y * &mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2);
    let one_minus: Tensor = 1.0 - n / d;
    (one_minus / 2.0).clamp(0.0, 1.0)
}

/// Photometric error `[B,1,H,W]` = w·mean_c SSIM term + (1 − w)·mean_c |pred − target|.
pub fn photometric_error(pred: &Tensor, target: &Tensor, ssim_weight: f64) -> Tensor {
    let kind = pred.kind();
    let l1 = (target - pred).abs().mean_dim(&[1i64][..], true, kind);
    let ssim = ssim_term(pred, target).mean_dim(&[1i64][..], true, kind);
    ssim * ssim_weight + l1 * (1.0 - ssim_weight)
}

/// Edge-aware smoothness: mean(|∂x d|·exp(−mean_c|∂x I|)) + mean(|∂y d|·exp(−mean_c|∂y I|)),
/// forward differences.
pub fn smooth_loss(disp: &Tensor, img: &Tensor) -> Tensor {
    let (h, w) = (disp.size()[2], disp.size()[3]);
    let dx = |t: &Tensor| t.narrow(3, 0, w - 1) - t.narrow(3, 1, w - 1);
    let dy = |t: &Tensor| t.narrow(2, 0, h - 1) - t.narrow(2, 1, h - 1);
    let gdx = dx(disp).abs();
    let gdy = dy(disp).abs();
    let kind = disp.kind();
    let gix = dx(img).abs().mean_dim(&[1i64][..], true, kind);
    let giy = dy(img).abs().mean_dim(&[1i64][..], true, kind);
    (gdx * (-gix).exp()).mean(kind) + (gdy * (-giy).exp()).mean(kind)
}

/// Disparity divided by its per-image spatial mean (+1e-7).
pub fn mean_normalised(disp: &Tensor) -> Tensor {
    let kind = disp.kind();
    let mean = disp
        .mean_dim(&[2i64][..], true, kind)
        .mean_dim(&[3i64][..], true, kind);
    disp / (mean + 1e-7)
}

/// The LiDAR scale-invariant term and its mask count. `depth_m`: network depth in metres
/// (already × 26 for the official term), `lidar_m`: LiDAR depth in metres (0 = none). Pixels:
/// L > min, min < D < max, |D − L| < gate, pooled over the batch. An empty mask gives 0.
pub fn lidar_si_loss(depth_m: &Tensor, lidar_m: &Tensor, cfg: &LossConfig) -> (Tensor, i64) {
    let [lo, hi] = cfg.lidar_range_m;
    let mask = tch::no_grad(|| {
        lidar_m
            .gt(lo)
            .logical_and(&depth_m.gt(lo))
            .logical_and(&depth_m.lt(hi))
            .logical_and(&(depth_m - lidar_m).abs().lt(cfg.lidar_gate_m))
    });
    let n = mask.sum(Kind::Int64).int64_value(&[]);
    if n == 0 {
        return (Tensor::zeros([], (depth_m.kind(), depth_m.device())), 0);
    }
    let g = depth_m.masked_select(&mask).log() - lidar_m.masked_select(&mask).log();
    let mean_g = g.mean(g.kind());
    let var = (&g * &g).mean(g.kind()) - &mean_g * &mean_g * cfg.lidar_variance_focus;
    // A rounding-negative variance would give NaN; the floor keeps the value finite.
    (var.clamp_min(0.0).sqrt() * cfg.lidar_weight, n)
}

/// Everything the stage-1 loss needs at one scale, already upsampled to scale 0.
#[derive(Debug)]
pub struct ScaleInputs<'a> {
    /// Sigmoid disparity at its own resolution `[B,1,H/2^s,W/2^s]` (smoothness).
    pub disp: &'a Tensor,
    /// Network depth at scale 0 from the upsampled disparity `[B,1,H,W]`.
    pub depth: &'a Tensor,
    /// Frame-0 un-augmented colour at scale s (smoothness edges).
    pub color_s: &'a Tensor,
    /// Warped sources `[prev, next]` at scale 0.
    pub warped: [&'a Tensor; 2],
}

/// Loss inputs shared by all scales.
#[derive(Debug)]
pub struct CommonInputs<'a> {
    /// Frame-0 colour at scale 0 (target).
    pub target: &'a Tensor,
    /// Un-warped sources `[prev, next]` at scale 0 (identity auto-mask).
    pub sources: [&'a Tensor; 2],
    /// Frame-0 LiDAR in metres/100 `[B,1,H,W]`.
    pub lidar_div100: &'a Tensor,
}

/// The stage-1 loss over 4 scales (reference `compute_losses`). Also returns the scale-0
/// argmin index map `[B,H,W]` (0, 1 = identity prev/next; 2, 3 = reprojection prev/next).
pub fn stage1_losses(
    common: &CommonInputs,
    scales: &[ScaleInputs; 4],
    cfg: &LossConfig,
) -> (LossTerms, Tensor) {
    let target = common.target;
    let mut identity = Tensor::cat(
        &[
            photometric_error(common.sources[0], target, cfg.ssim_weight),
            photometric_error(common.sources[1], target, cfg.ssim_weight),
        ],
        1,
    );
    if cfg.automask_noise > 0.0 {
        let noise = identity.randn_like() * cfg.automask_noise;
        identity += noise;
    }
    let lidar_m = common.lidar_div100 * 100.0;
    let mut photometric = Vec::with_capacity(4);
    let mut smooth = Vec::with_capacity(4);
    let mut scale_loss = Vec::with_capacity(4);
    let mut lidar_si = Vec::with_capacity(4);
    let mut lidar_valid = [0i64; 4];
    let mut id_frac = [0f64; 4];
    let mut min_index0 = None;
    let mut total: Option<Tensor> = None;
    for (s, sc) in scales.iter().enumerate() {
        let reproj = Tensor::cat(
            &[
                photometric_error(sc.warped[0], target, cfg.ssim_weight),
                photometric_error(sc.warped[1], target, cfg.ssim_weight),
            ],
            1,
        );
        let combined = Tensor::cat(&[&identity, &reproj], 1);
        let (to_optimise, idx) = combined.min_dim(1, false);
        id_frac[s] =
            tch::no_grad(|| idx.lt(2).to_kind(Kind::Double).mean(Kind::Double)).double_value(&[]);
        if s == 0 {
            min_index0 = Some(idx);
        }
        let photo = to_optimise.mean(to_optimise.kind());
        let sm = smooth_loss(&mean_normalised(sc.disp), sc.color_s);
        let loss = &photo + &sm * cfg.smoothness_weight / f64::from(1u32 << s);
        let (si, n) = match cfg.lidar {
            LidarLoss::Off => (Tensor::zeros([], (target.kind(), target.device())), 0),
            l => lidar_si_loss(&(sc.depth * l.metres_per_unit()), &lidar_m, cfg),
        };
        lidar_valid[s] = n;
        let t = match total.take() {
            None => &loss + &si,
            Some(t) => t + &loss + &si,
        };
        total = Some(t);
        photometric.push(photo);
        smooth.push(sm);
        scale_loss.push(loss);
        lidar_si.push(si);
    }
    let to4 = |v: Vec<Tensor>| -> PerScale<Tensor> {
        let mut it = v.into_iter();
        std::array::from_fn(|_| {
            it.next()
                .unwrap_or_else(|| Tensor::zeros([], (target.kind(), target.device())))
        })
    };
    let total = total.unwrap_or_else(|| Tensor::zeros([], (target.kind(), target.device()))) / 4.0;
    let terms = LossTerms {
        photometric: to4(photometric),
        smooth: to4(smooth),
        scale_loss: to4(scale_loss),
        lidar_si: to4(lidar_si),
        lidar_valid,
        automask_identity_frac: id_frac,
        total,
    };
    let idx = min_index0.unwrap_or_else(|| Tensor::zeros([0], (Kind::Int64, target.device())));
    (terms, idx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn ssim_of_identical_images_is_zero_and_differs_otherwise() {
        let a = Tensor::rand([1, 3, 10, 12], (Kind::Float, Device::Cpu));
        let same = f64::try_from(ssim_term(&a, &a).abs().max()).unwrap();
        assert!(same < 1e-4, "{same}");
        let b = Tensor::rand([1, 3, 10, 12], (Kind::Float, Device::Cpu));
        let diff = f64::try_from(ssim_term(&a, &b).mean(Kind::Float)).unwrap();
        assert!(diff > 0.1, "{diff}");
    }

    #[test]
    fn empty_lidar_mask_gives_zero_not_nan() {
        let d = Tensor::full([1, 1, 4, 4], 5.0, (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let l = Tensor::zeros([1, 1, 4, 4], (Kind::Float, Device::Cpu));
        let (si, n) = lidar_si_loss(&d, &l, &LossConfig::default());
        assert_eq!(n, 0);
        assert_eq!(si.double_value(&[]), 0.0);
        // A scale mismatch within the gate gives a positive, finite term.
        let l = Tensor::full([1, 1, 4, 4], 6.0, (Kind::Float, Device::Cpu));
        let (si, n) = lidar_si_loss(&d, &l, &LossConfig::default());
        assert_eq!(n, 16);
        let v = si.double_value(&[]);
        let g = (5.0f64 / 6.0).ln();
        assert!((v - 0.1 * (g * g * 0.7).sqrt()).abs() < 1e-6, "{v}");
    }

    #[test]
    fn smoothness_vanishes_on_constant_disparity() {
        let d = Tensor::full([2, 1, 6, 8], 0.3, (Kind::Float, Device::Cpu));
        let img = Tensor::rand([2, 3, 6, 8], (Kind::Float, Device::Cpu));
        assert_eq!(
            smooth_loss(&mean_normalised(&d), &img).double_value(&[]),
            0.0
        );
        let ramp = Tensor::arange(8, (Kind::Float, Device::Cpu))
            .view([1, 1, 1, 8])
            .expand([2, 1, 6, 8], false);
        assert!(smooth_loss(&ramp, &img).double_value(&[]) > 0.0);
    }
}
