//! Stage 2 (reference §6.4, §8.2, §10.2): the RefineNet decoder trained on top of the frozen
//! stage-1 networks with the photometric + smoothness loss of stage 1 and the scale-invariant
//! distillation term against the cached GDC teacher ([`crate::stage2::teacher`]).
//!
//! Differences from the official `refiner.py`, on purpose:
//! - The frozen networks stay in eval mode: BatchNorm uses and keeps its stage-1 running
//!   statistics (the official `set_train()` lets them drift and saves the drifted values).
//! - By default the frozen poses' translations are converted to metres (× the stage-1 metres per
//!   unit) before warping with the refined depth, which the distillation makes metric; the
//!   official code warps metric depth with poses at the stage-1 scale, so its photometric and
//!   distillation terms pull towards different scales ([`PoseTranslation::AsPredicted`]).
//! - The LiDAR-ratio window of the refine maps is the reference's 192×640 Garg window scaled to
//!   the input size ([`RatioWindow::for_input`]; identical at 192×640).
//!
//! A stage-2 checkpoint holds every network (the stage-1 ones unchanged), so one folder is a
//! usable model. Its metadata keeps the stage-1 preprocessing, `metres_per_unit` included (it
//! describes the stage-1 decoder that feeds the refine maps); the RefineNet output is metres.

use std::path::Path;

use tch::{Device, Tensor};

use fd_geom::DepthMap;
use fd_kitti::{FrameRef, KittiRaw};
use fd_nn::nets::{RefineForward, RefineInput};
use fd_nn::pose::RelPose;
use fd_nn::refine::RatioWindow;
use fd_nn::{
    Architecture, Fusion, FusionModel, FusionNets, Intrinsics, ModelOutput, PerScale, SourcePoses,
};

use crate::data::{DataConfig, TrainBatch};
use crate::eval::{evaluate_with, model_disparity, EvalFrame, EvalSummary, GtSource};
use crate::stage1::forward::{loss_inputs, synthesise_views};
use crate::stage1::losses::{lidar_si_loss, stage1_losses, LidarLoss, LossConfig, LossTerms};
use crate::stage1::GridConvention;
use crate::stage2::config::{PoseTranslation, RefineLossConfig};
use crate::stage2::teacher::Stage1Model;
use crate::TrainError;

/// The stage-2 forward ([`FusionNets::refine_t`]): the frozen stage-1 part under `no_grad` in
/// eval mode, then the RefineNet decoder (with autograd when it is enabled).
pub fn refine_forward(nets: &FusionNets, input: &RefineInput) -> Result<RefineForward, TrainError> {
    check_refinable(&nets.arch)?;
    if nets.refine.is_none() {
        return Err(TrainError::MissingNetwork(
            "these networks have no RefineNet".into(),
        ));
    }
    Ok(nets.refine_t(input)?)
}

pub(crate) fn check_refinable(arch: &Architecture) -> Result<(), TrainError> {
    if arch.fusion != Fusion::Feature {
        return Err(TrainError::Config(format!(
            "RefineNet needs the feature-fusion stage-1 network (image and PDR encoders), not {:?}",
            arch.fusion
        )));
    }
    Ok(())
}

/// The loss terms of one stage-2 batch.
#[derive(Debug)]
pub struct RefineLossTerms {
    /// Photometric + smoothness over 4 scales, as stage 1 (its `total` is Σ_s/4).
    pub photometric: LossTerms,
    /// Weighted distillation term (0 when no pixel passes the mask).
    pub distill: Tensor,
    /// Pixels that passed the distillation mask.
    pub distill_valid: i64,
    /// photometric.total + distill.
    pub total: Tensor,
}

impl RefineLossTerms {
    /// `(name, value)` pairs for logs: `total`, `distill`, `distill_valid`, then the stage-1
    /// photometric terms (its `lidar_*` columns are 0).
    pub fn named(&self) -> Vec<(String, f64)> {
        let mut out = vec![
            ("total".to_owned(), self.total.double_value(&[])),
            ("distill".to_owned(), self.distill.double_value(&[])),
            ("distill_valid".to_owned(), self.distill_valid as f64),
        ];
        out.extend(
            self.photometric
                .named()
                .into_iter()
                .skip(1)
                .filter(|(k, _)| !k.starts_with("lidar_")),
        );
        out
    }
}

/// What one stage-2 forward computed.
#[derive(Debug)]
pub struct Stage2Output {
    /// RefineNet output (sigmoid disparities per scale).
    pub refined: RefineForward,
    /// Refined depth in metres at scale 0 from each upsampled disparity.
    pub depth_m: PerScale<Tensor>,
    /// The losses.
    pub terms: RefineLossTerms,
}

/// Frozen stage-1 poses (eval mode, no autograd), translations scaled by `scale`.
fn frozen_poses(
    nets: &FusionNets,
    batch: &TrainBatch,
    scale: f64,
) -> Result<SourcePoses, TrainError> {
    let pose = nets.pose.as_ref().ok_or_else(|| {
        TrainError::MissingNetwork("stage-2 training needs the stage-1 PoseNet".into())
    })?;
    Ok(tch::no_grad(|| {
        let pdr = nets
            .arch
            .pose_pdr
            .then_some([&batch.pdr.prev, &batch.pdr.cur, &batch.pdr.next]);
        let p = pose.predict_t(batch.color_aug.as_array(), pdr, false);
        if scale == 1.0 {
            return p;
        }
        let rescale = |r: RelPose, invert: bool| {
            let translation = &r.translation * scale;
            RelPose::from_prediction(r.axisangle, translation, invert)
        };
        SourcePoses {
            prev: rescale(p.prev, true),
            next: rescale(p.next, false),
        }
    }))
}

/// The stage-2 forward and loss (reference `refiner.py` `process_batch` + `compute_losses`).
/// `teacher_m`: GDC target `[B,1,H,W]` (metres, flipped with the sample); `metres_per_unit`:
/// the stage-1 units of the poses; `gated`: whether the |D − G| gate applies.
pub fn stage2_forward(
    nets: &FusionNets,
    batch: &TrainBatch,
    teacher_m: &Tensor,
    loss: &RefineLossConfig,
    grid: GridConvention,
    metres_per_unit: f64,
    gated: bool,
) -> Result<Stage2Output, TrainError> {
    let [h, w] = batch.hw();
    let refined = refine_forward(
        nets,
        &RefineInput {
            color: &batch.color_aug.cur,
            pdr: &batch.pdr.cur,
            lidar_div100: &batch.lidar_div100,
            inv_k: &batch.inv_k,
            window: RatioWindow::for_input([h as usize, w as usize]),
        },
    )?;
    let scale = match loss.pose_translation {
        PoseTranslation::ToMetres => metres_per_unit,
        PoseTranslation::AsPredicted => 1.0,
    };
    let poses = frozen_poses(nets, batch, scale)?;
    let disp = &refined.out.disp;
    let (depth_m, warped) = synthesise_views(batch, disp, &poses, grid);
    let (common, scales) = loss_inputs(batch, disp, &depth_m, &warped);
    let photo_cfg = LossConfig {
        lidar: LidarLoss::Off,
        ..loss.photometric.clone()
    };
    let (photometric, _) = stage1_losses(&common, &scales, &photo_cfg);
    let (distill, distill_valid) =
        lidar_si_loss(&depth_m[0], teacher_m, &loss.distill_config(gated));
    let total = &photometric.total + &distill;
    Ok(Stage2Output {
        refined,
        depth_m,
        terms: RefineLossTerms {
            photometric,
            distill,
            distill_valid,
            total,
        },
    })
}

/// 1/(refined depth in metres) at the network resolution for one prepared frame (eval mode;
/// `data` supplies the intrinsics of the refine maps): the form [`evaluate_with`] and the
/// official scripts take (cv2 resize of the disparity to the GT size, then invert).
pub fn predict_refined_disparity(
    nets: &FusionNets,
    frame: &EvalFrame,
    data: &DataConfig,
    device: Device,
) -> Result<DepthMap, TrainError> {
    model_disparity(
        nets,
        frame,
        ModelOutput::Refined,
        Intrinsics::from_normalised(data.intrinsics),
        device,
    )
}

/// Evaluates the RefineNet output of a stage-2 model (metric protocol: metres, factor 1).
pub fn evaluate_refined(
    nets: &FusionNets,
    raw: &KittiRaw,
    frames: &[FrameRef],
    data: &DataConfig,
    gt: GtSource,
    device: Device,
) -> Result<EvalSummary, TrainError> {
    evaluate_with(
        &|f| predict_refined_disparity(nets, f, data, device),
        raw,
        frames,
        data,
        gt,
        1.0,
    )
}

/// Stage-1 variables the refiner keeps frozen: every variable outside the RefineNet.
pub(crate) fn is_refine_var(name: &str) -> bool {
    name.starts_with("refine2d_decoder.")
}

pub(crate) fn copy_vars(
    dst: &FusionModel,
    src: &FusionModel,
    what: &Path,
    all: bool,
) -> Result<(), TrainError> {
    let from = src.vs.variables();
    tch::no_grad(|| -> Result<(), TrainError> {
        for (k, mut v) in dst.vs.variables() {
            match from.get(&k) {
                Some(s) => {
                    v.f_copy_(s)?;
                }
                None if all || !is_refine_var(&k) => {
                    return Err(TrainError::MissingCheckpointKey {
                        dir: what.to_path_buf(),
                        key: k.clone(),
                    });
                }
                None => {}
            }
        }
        Ok(())
    })
}

/// The stage-2 networks before training: the stage-1 architecture plus a RefineNet initialised
/// from `seed` (and [`RefineLossConfig::init_depth_m`]), with every stage-1 variable copied in.
/// A stage-1 folder that already has a RefineNet initialises it too (as the reference loads an
/// existing `refine2d_decoder.pth`).
pub fn initial_refine_model(
    stage1: &Stage1Model,
    loss: &RefineLossConfig,
    seed: u64,
) -> Result<FusionModel, TrainError> {
    let s1_arch = stage1.model.nets.arch;
    check_refinable(&s1_arch)?;
    tch::manual_seed(seed as i64);
    let model = FusionModel::new(
        Architecture {
            refine: true,
            ..s1_arch
        },
        stage1.device,
    );
    if let Some(d) = loss.init_depth_m {
        init_refine_depth(&model, d)?;
    }
    copy_vars(&model, &stage1.model, &stage1.dir, false)?;
    Ok(model)
}

/// Sets the biases of the RefineNet's disparity heads so that it starts at `depth_m`:
/// sigmoid⁻¹((1/depth − 1/100)/(1/0.1 − 1/100)).
fn init_refine_depth(model: &FusionModel, depth_m: f64) -> Result<(), TrainError> {
    let (lo, hi) = (fd_nn::geometry::MIN_DEPTH, fd_nn::geometry::MAX_DEPTH);
    if !(depth_m > lo && depth_m < hi) {
        return Err(TrainError::Config(format!(
            "init_depth_m = {depth_m} must lie strictly between {lo} and {hi}"
        )));
    }
    let disp = (1.0 / depth_m - 1.0 / hi) / (1.0 / lo - 1.0 / hi);
    let logit = (disp / (1.0 - disp)).ln();
    let heads: Vec<String> = (0..4)
        .map(|s| {
            format!(
                "refine2d_decoder.decoder.{}.conv.bias",
                fd_nn::layers::dispconv_slot(s)
            )
        })
        .collect();
    let vars = model.vs.variables();
    tch::no_grad(|| -> Result<(), TrainError> {
        for h in &heads {
            let v = vars
                .get(h)
                .ok_or_else(|| TrainError::MissingNetwork(format!("the RefineNet has no {h}")))?;
            let _ = v.shallow_clone().fill_(logit);
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn official_distillation_weight_and_mask() {
        let cfg = RefineLossConfig::default();
        let d = Tensor::full([1, 1, 2, 2], 10.0, (Kind::Float, Device::Cpu));
        // Three pixels within the 2 m gate (one 1.5 m off), one outside it.
        let g = Tensor::from_slice(&[10.0f32, 10.0, 11.5, 20.0]).view([1, 1, 2, 2]);
        let (v, n) = lidar_si_loss(&d, &g, &cfg.distill_config(true));
        assert_eq!(n, 3);
        let e = [0.0f64, 0.0, (10.0f64 / 11.5).ln()];
        let m = e.iter().sum::<f64>() / 3.0;
        let m2 = e.iter().map(|x| x * x).sum::<f64>() / 3.0;
        let want = 0.08 * (m2 - 0.3 * m * m).sqrt();
        assert!((v.double_value(&[]) - want).abs() < 1e-6, "{v:?} vs {want}");
        let (_, n_open) = lidar_si_loss(&d, &g, &cfg.distill_config(false));
        assert_eq!(n_open, 4);
    }
}
