//! The stage-1 forward pass (reference §7): depth from frame 0 (+ PDR), poses of frames ±1,
//! view synthesis at every scale from the disparity upsampled to scale 0, and the losses.

use tch::Tensor;

use fd_nn::geometry::depth_from_disp;
use fd_nn::layers::resize_bilinear;
use fd_nn::nets::DepthInput;
use fd_nn::pose::RelPose;
use fd_nn::{FusionNets, PerScale, PoseNet, SourcePoses};

use crate::data::TrainBatch;
use crate::stage1::losses::{stage1_losses, CommonInputs, LossConfig, LossTerms, ScaleInputs};
use crate::stage1::warp::{warp, GridConvention};
use crate::TrainError;

/// What one stage-1 forward computed.
#[derive(Debug)]
pub struct Stage1Output {
    /// Sigmoid disparities per scale at their own resolution.
    pub disp: PerScale<Tensor>,
    /// Network depth at scale 0 from each upsampled disparity (network units).
    pub depth: PerScale<Tensor>,
    /// Predicted source poses.
    pub poses: SourcePoses,
    /// Warped `[prev, next]` frames per scale, `[B,3,H,W]`.
    pub warped: PerScale<[Tensor; 2]>,
    /// The losses.
    pub terms: LossTerms,
    /// Scale-0 argmin map `[B,H,W]` (0, 1 identity; 2, 3 reprojection).
    pub min_index0: Tensor,
}

/// Runs depth + pose + view synthesis + losses. `train` selects BatchNorm batch statistics.
pub fn stage1_forward(
    nets: &FusionNets,
    batch: &TrainBatch,
    loss: &LossConfig,
    grid: GridConvention,
    train: bool,
) -> Result<Stage1Output, TrainError> {
    let pose_net = nets
        .pose
        .as_ref()
        .ok_or_else(|| TrainError::MissingNetwork("stage-1 training needs the PoseNet".into()))?;
    let fwd = nets.depth.forward_t(
        &DepthInput {
            color: &batch.color_aug.cur,
            pdr: Some(&batch.pdr.cur),
            lidar_div100: Some(&batch.lidar_div100),
        },
        train,
    )?;
    let pdr = nets
        .arch
        .pose_pdr
        .then_some([&batch.pdr.prev, &batch.pdr.cur, &batch.pdr.next]);
    let poses = predict_poses(pose_net, batch.color_aug.as_array(), pdr, train);
    let disp = fwd.out.disp;
    let (depth, warped) = synthesise_views(batch, &disp, &poses, grid);
    let (common, scales) = loss_inputs(batch, &disp, &depth, &warped);
    let (terms, min_index0) = stage1_losses(&common, &scales, loss);
    Ok(Stage1Output {
        disp,
        depth,
        poses,
        warped,
        terms,
        min_index0,
    })
}

/// Depth at scale 0 from each scale's upsampled disparity (network units, or metres when the
/// disparity is of metric depth), and frames −1, +1 warped into frame 0 with it, per scale.
pub(crate) fn synthesise_views(
    batch: &TrainBatch,
    disp: &PerScale<Tensor>,
    poses: &SourcePoses,
    grid: GridConvention,
) -> (PerScale<Tensor>, PerScale<[Tensor; 2]>) {
    let [h, w] = batch.hw();
    let depth: PerScale<Tensor> =
        std::array::from_fn(|s| depth_from_disp(&resize_bilinear(&disp[s], h, w)));
    let warped = std::array::from_fn(|s| {
        [
            (&batch.color.prev, &poses.prev.src_from_cur),
            (&batch.color.next, &poses.next.src_from_cur),
        ]
        .map(|(src, t)| warp(src, &depth[s], &batch.k[0], &batch.inv_k[0], t, grid))
    });
    (depth, warped)
}

/// The photometric/smoothness loss inputs of a batch and its synthesised views.
pub(crate) fn loss_inputs<'a>(
    batch: &'a TrainBatch,
    disp: &'a PerScale<Tensor>,
    depth: &'a PerScale<Tensor>,
    warped: &'a PerScale<[Tensor; 2]>,
) -> (CommonInputs<'a>, [ScaleInputs<'a>; 4]) {
    let scales = std::array::from_fn(|s| ScaleInputs {
        disp: &disp[s],
        depth: &depth[s],
        color_s: &batch.color_pyramid[s],
        warped: [&warped[s][0], &warped[s][1]],
    });
    let common = CommonInputs {
        target: &batch.color.cur,
        sources: [&batch.color.prev, &batch.color.next],
        lidar_div100: &batch.lidar_div100,
    };
    (common, scales)
}

/// `PoseNet::predict_t` without its in-place feature sum (`f += pdr_f4` modifies the ReLU output
/// autograd saved, so backward fails; reported to fd-nn). Same arithmetic otherwise.
fn predict_poses(
    net: &PoseNet,
    color: [&Tensor; 3],
    pdr: Option<[&Tensor; 3]>,
    train: bool,
) -> SourcePoses {
    let one = |src: usize, src_is_prev: bool| -> RelPose {
        let (a, b) = if src_is_prev { (src, 1) } else { (1, src) };
        let rgb = Tensor::cat(&[color[a], color[b]], 1);
        let rgb_f4 = net.rgb_encoder.forward_t(&rgb, train).f[4].shallow_clone();
        // A new tensor, never `+=`: autograd saved the ReLU output for its backward.
        let f = match (&net.pdr_encoder, pdr) {
            (Some(enc), Some(p)) => {
                let pair = Tensor::cat(&[p[a], p[b]], 1);
                rgb_f4.g_add(&enc.forward_t(&pair, train).f[4])
            }
            _ => rgb_f4,
        };
        let out = net.decoder.forward(&f);
        RelPose::from_prediction(out.axisangle, out.translation, src_is_prev)
    };
    SourcePoses {
        prev: one(0, true),
        next: one(2, false),
    }
}
