//! PoseNet: an RGB-pair ResNet encoder plus a PDR-pair encoder whose last features are summed,
//! and monodepth2's pose decoder.

use tch::{nn, Tensor};

use crate::geometry::transformation_from_parameters;
use crate::layers::torch_default_conv;
use crate::resnet::{Backbone, ResnetEncoder};

/// monodepth2 `PoseDecoder` with one input feature and two predicted frames. Keys `{p}.net.{0..3}.*`:
/// squeeze 1×1 C→256, two 3×3 256→256 (zero pad 1), 1×1 256→12.
#[derive(Debug)]
pub struct PoseDecoder {
    squeeze: nn::Conv2D,
    conv1: nn::Conv2D,
    conv2: nn::Conv2D,
    out: nn::Conv2D,
}

/// Raw pose outputs: `[B,2,1,3]` each; index `[:,0]` is the one used downstream.
#[derive(Debug)]
pub struct PoseOut {
    /// Axis-angle rotation vectors.
    pub axisangle: Tensor,
    /// Translations (network units).
    pub translation: Tensor,
}

impl PoseDecoder {
    /// A decoder for `c_enc` input channels (512 for ResNet-18, 2048 for ResNet-50).
    pub fn new(p: &nn::Path, c_enc: i64) -> Self {
        let n = p / "net";
        Self {
            squeeze: nn::conv2d(&n / 0, c_enc, 256, 1, torch_default_conv(c_enc, 1, 1, 0)),
            conv1: nn::conv2d(&n / 1, 256, 256, 3, torch_default_conv(256, 3, 1, 1)),
            conv2: nn::conv2d(&n / 2, 256, 256, 3, torch_default_conv(256, 3, 1, 1)),
            out: nn::conv2d(&n / 3, 256, 12, 1, torch_default_conv(256, 1, 1, 0)),
        }
    }

    /// `feature`: `[B,C,h,w]` (the summed last encoder features) → poses ×0.01.
    pub fn forward(&self, feature: &Tensor) -> PoseOut {
        let x = feature.apply(&self.squeeze).relu();
        let x = x.apply(&self.conv1).relu();
        let x = x.apply(&self.conv2).relu();
        let x = x.apply(&self.out);
        // Spatial mean (W first, then H, as the reference reduces), then the 0.01 output scale.
        let x = x.mean_dim(3, false, None).mean_dim(2, false, None) * 0.01;
        let x = x.view([-1, 2, 1, 6]);
        PoseOut {
            axisangle: x.narrow(3, 0, 3),
            translation: x.narrow(3, 3, 3),
        }
    }
}

/// The relative pose of one source frame.
#[derive(Debug)]
pub struct RelPose {
    /// `[B,2,1,3]` raw prediction.
    pub axisangle: Tensor,
    /// `[B,2,1,3]` raw prediction.
    pub translation: Tensor,
    /// `[B,4,4]`: maps frame-0 camera points into the source camera (monodepth2 `cam_T_cam`),
    /// already inverted for the previous frame.
    pub src_from_cur: Tensor,
}

impl RelPose {
    /// The pose from the raw prediction: `src_from_cur` from the axis-angle and translation of
    /// the first frame pair, inverted when the source is the previous frame (`src_is_prev`).
    pub fn from_prediction(axisangle: Tensor, translation: Tensor, src_is_prev: bool) -> Self {
        let src_from_cur = transformation_from_parameters(
            &axisangle.select(1, 0),
            &translation.select(1, 0),
            src_is_prev,
        );
        Self {
            axisangle,
            translation,
            src_from_cur,
        }
    }
}

/// Poses of the previous and next frame relative to the current one.
#[derive(Debug)]
pub struct SourcePoses {
    /// Frame −1.
    pub prev: RelPose,
    /// Frame +1.
    pub next: RelPose,
}

/// FusionDepth's PoseNet: `pose_encoder` (6-channel RGB pair), optional `beam_encoder_pose`
/// (4-channel PDR pair), `pose` decoder, each under its checkpoint stem.
#[derive(Debug)]
pub struct PoseNet {
    /// Stem `pose_encoder`.
    pub rgb_encoder: ResnetEncoder,
    /// Stem `beam_encoder_pose`; `None` for image-only pose.
    pub pdr_encoder: Option<ResnetEncoder>,
    /// Stem `pose`.
    pub decoder: PoseDecoder,
}

impl PoseNet {
    /// Builds the three modules under `root / {pose_encoder, beam_encoder_pose, pose}`.
    pub fn new(root: &nn::Path, backbone: Backbone, with_pdr: bool) -> Self {
        Self {
            rgb_encoder: ResnetEncoder::new(&(root / "pose_encoder"), backbone, 6),
            pdr_encoder: with_pdr
                .then(|| ResnetEncoder::new(&(root / "beam_encoder_pose"), backbone, 4)),
            decoder: PoseDecoder::new(&(root / "pose"), backbone.channels()[4]),
        }
    }

    /// Pose of a temporally ordered pair: `rgb_pair` `[B,6,H,W]` (earlier frame first),
    /// `pdr_pair` `[B,4,H,W]` in the same order (required iff the net has a PDR encoder).
    pub fn forward_pair_t(
        &self,
        rgb_pair: &Tensor,
        pdr_pair: Option<&Tensor>,
        train: bool,
    ) -> PoseOut {
        let rgb = self.rgb_encoder.forward_t(rgb_pair, train).f[4].shallow_clone();
        // Out of place: `+=` would overwrite a ReLU output autograd saved and break backward().
        let f = match (&self.pdr_encoder, pdr_pair) {
            (Some(enc), Some(pdr)) => &rgb + &enc.forward_t(pdr, train).f[4],
            _ => rgb,
        };
        self.decoder.forward(&f)
    }

    /// One source frame: the pair is `(src, cur)` for the previous frame and `(cur, src)` for
    /// the next, and the previous frame's transform is inverted.
    pub fn relative_pose_t(
        &self,
        cur: (&Tensor, Option<&Tensor>),
        src: (&Tensor, Option<&Tensor>),
        src_is_prev: bool,
        train: bool,
    ) -> RelPose {
        let (first, second) = if src_is_prev { (src, cur) } else { (cur, src) };
        let rgb = Tensor::cat(&[first.0, second.0], 1);
        let pdr = match (first.1, second.1) {
            (Some(a), Some(b)) => Some(Tensor::cat(&[a, b], 1)),
            _ => None,
        };
        let out = self.forward_pair_t(&rgb, pdr.as_ref(), train);
        RelPose::from_prediction(out.axisangle, out.translation, src_is_prev)
    }

    /// Both source frames (`Trainer.predict_poses`).
    pub fn predict_t(
        &self,
        color: [&Tensor; 3],
        pdr: Option<[&Tensor; 3]>,
        train: bool,
    ) -> SourcePoses {
        let [prev, cur, next] = color;
        let pdr = pdr.map(|[a, b, c]| (Some(a), Some(b), Some(c)));
        let (pp, pc, pn) = pdr.unwrap_or((None, None, None));
        SourcePoses {
            prev: self.relative_pose_t((cur, pc), (prev, pp), true, train),
            next: self.relative_pose_t((cur, pc), (next, pn), false, train),
        }
    }
}
