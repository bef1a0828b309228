//! The assembled networks: DepthNet (encoders + fused decoder), PoseNet, RefineNet, and the
//! bundle of all of them under their official checkpoint stems.

use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

use crate::decoder::{DecoderConfig, DepthDecoder, DepthOut};
use crate::geometry::{disp_to_depth, MAX_DEPTH, MIN_DEPTH};
use crate::intrinsics::{Intrinsics, IntrinsicsTensors};
use crate::pose::PoseNet;
use crate::refine::{refine_maps, RatioWindow, RefineMaps};
use crate::resnet::{Backbone, Features, ResnetEncoder};
use crate::{NnError, PerScale};

/// Where the LiDAR information enters the depth network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Fusion {
    /// FusionDepth: a separate PDR encoder (`beam_encoder`), features summed at all 5 levels.
    #[default]
    Feature,
    /// Monocular baseline: image encoder only.
    #[serde(alias = "image-only")]
    ImageOnly,
    /// Input level, raw LiDAR: RGB + sparse depth/100 as a 4-channel input (`--cat_4beam_to_color`).
    #[serde(alias = "input-sparse")]
    InputSparse,
    /// Input level, PDR: RGB + PDR as a 5-channel input (`--cat2start`).
    #[serde(alias = "input-pdr")]
    InputPdr,
    /// Output level: the PDR concatenated before the scale-0 disparity head (`--cat2end`).
    Output,
}

impl Fusion {
    /// conv1 input channels of the image encoder.
    pub fn image_encoder_channels(self) -> i64 {
        match self {
            Fusion::InputSparse => 4,
            Fusion::InputPdr => 5,
            _ => 3,
        }
    }

    /// True when the network needs the PDR as input.
    pub fn needs_pdr(self) -> bool {
        matches!(self, Fusion::Feature | Fusion::InputPdr | Fusion::Output)
    }

    /// True when the network needs the sparse LiDAR map as input.
    pub fn needs_lidar(self) -> bool {
        matches!(self, Fusion::InputSparse)
    }
}

/// Which networks exist and how they are wired; enough to rebuild them from a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// ResNet-18 or -50 for every encoder.
    pub backbone: Backbone,
    /// Depth-network fusion mode.
    pub fusion: Fusion,
    /// Build PoseNet (training needs it; inference does not).
    pub pose: bool,
    /// PoseNet gets the PDR-pair encoder (`beam_encoder_pose`).
    pub pose_pdr: bool,
    /// Build the stage-2 RefineNet decoder (`refine2d_decoder`).
    pub refine: bool,
}

impl Architecture {
    /// Only the depth network (ResNet-18 encoders, `fusion`): what inference needs, without
    /// PoseNet or RefineNet.
    pub fn depth_only(fusion: Fusion) -> Self {
        Self {
            backbone: Backbone::ResNet18,
            fusion,
            pose: false,
            pose_pdr: false,
            refine: false,
        }
    }
}

impl Default for Architecture {
    /// The official FusionDepth ResNet-18 setup with all networks.
    fn default() -> Self {
        Self {
            backbone: Backbone::ResNet18,
            fusion: Fusion::Feature,
            pose: true,
            pose_pdr: true,
            refine: true,
        }
    }
}

/// Inputs of the depth network at scale 0 (`[B,C,H,W]`, H and W multiples of 32).
#[derive(Debug, Clone, Copy)]
pub struct DepthInput<'a> {
    /// RGB in [0, 1], `[B,3,H,W]`.
    pub color: &'a Tensor,
    /// PDR `[B,2,H,W]` (depth in metres/100, confidence), for the modes that use it.
    pub pdr: Option<&'a Tensor>,
    /// Raw sparse LiDAR depth in metres/100 `[B,1,H,W]`, for [`Fusion::InputSparse`].
    pub lidar_div100: Option<&'a Tensor>,
}

/// What DepthNet computed.
#[derive(Debug)]
pub struct DepthForward {
    /// Image-encoder features (for input-level fusion: of the concatenated input).
    pub image: Features,
    /// PDR-encoder features ([`Fusion::Feature`] only).
    pub pdr: Option<Features>,
    /// The disparities.
    pub out: DepthOut,
}

/// Stage-1 depth network: `encoder`, optional `beam_encoder` (PDR), `depth` decoder.
#[derive(Debug)]
pub struct DepthNet {
    /// Stem `encoder`.
    pub encoder: ResnetEncoder,
    /// Stem `beam_encoder` ([`Fusion::Feature`] only).
    pub pdr_encoder: Option<ResnetEncoder>,
    /// Stem `depth`.
    pub decoder: DepthDecoder,
    fusion: Fusion,
}

fn check_shape(what: &str, t: &Tensor, want: &[i64]) -> Result<(), NnError> {
    if t.size() != want {
        return Err(NnError::InvalidInput(format!(
            "{what} has shape {:?}, expected {want:?}",
            t.size()
        )));
    }
    Ok(())
}

impl DepthNet {
    /// Builds the modules under `root / {encoder, beam_encoder, depth}`.
    pub fn new(root: &nn::Path, backbone: Backbone, fusion: Fusion) -> Self {
        let dec = if fusion == Fusion::Output {
            DecoderConfig::DEPTH_OUTPUT_FUSION
        } else {
            DecoderConfig::DEPTH
        };
        Self {
            encoder: ResnetEncoder::new(
                &(root / "encoder"),
                backbone,
                fusion.image_encoder_channels(),
            ),
            pdr_encoder: (fusion == Fusion::Feature)
                .then(|| ResnetEncoder::new(&(root / "beam_encoder"), backbone, 2)),
            decoder: DepthDecoder::new(&(root / "depth"), backbone.channels(), dec),
            fusion,
        }
    }

    /// The fusion mode.
    pub fn fusion(&self) -> Fusion {
        self.fusion
    }

    fn validate(&self, input: &DepthInput) -> Result<(i64, i64, i64), NnError> {
        let s = input.color.size();
        if s.len() != 4 || s[1] != 3 {
            return Err(NnError::InvalidInput(format!(
                "color has shape {s:?}, expected [B,3,H,W]"
            )));
        }
        let (b, h, w) = (s[0], s[2], s[3]);
        if h % 32 != 0 || w % 32 != 0 {
            return Err(NnError::InvalidInput(format!(
                "input size {h}×{w} is not a multiple of 32 (the encoder downsamples 5 times)"
            )));
        }
        if self.fusion.needs_pdr() {
            let pdr = input.pdr.ok_or_else(|| {
                NnError::InvalidInput(format!("{:?} fusion needs the PDR", self.fusion))
            })?;
            check_shape("PDR", pdr, &[b, 2, h, w])?;
        }
        if self.fusion.needs_lidar() {
            let l = input.lidar_div100.ok_or_else(|| {
                NnError::InvalidInput("input-level LiDAR fusion needs the sparse map".into())
            })?;
            check_shape("LiDAR map", l, &[b, 1, h, w])?;
        }
        Ok((b, h, w))
    }

    /// The encoders alone: image features (of the concatenated input for input-level fusion)
    /// and, for [`Fusion::Feature`], the PDR features; `train` selects BatchNorm batch statistics.
    pub fn encode_t(
        &self,
        input: &DepthInput,
        train: bool,
    ) -> Result<(Features, Option<Features>), NnError> {
        self.validate(input)?;
        let pdr = input.pdr;
        let image_in = match self.fusion {
            Fusion::InputSparse => Tensor::cat(&[input.color, required(input.lidar_div100)?], 1),
            Fusion::InputPdr => Tensor::cat(&[input.color, required(pdr)?], 1),
            _ => input.color.shallow_clone(),
        };
        let image = self.encoder.forward_t(&image_in, train);
        let pdr_features = match &self.pdr_encoder {
            Some(enc) => Some(enc.forward_t(required(pdr)?, train)),
            None => None,
        };
        Ok((image, pdr_features))
    }

    /// Encodes and decodes; `train` selects BatchNorm batch statistics.
    pub fn forward_t(&self, input: &DepthInput, train: bool) -> Result<DepthForward, NnError> {
        let (image, pdr_features) = self.encode_t(input, train)?;
        let out = match &pdr_features {
            Some(p) => self.decoder.forward(&image.fused_sum(p), None, None),
            None if self.fusion == Fusion::Output => self.decoder.forward(&image, None, input.pdr),
            None => self.decoder.forward(&image, None, None),
        };
        Ok(DepthForward {
            image,
            pdr: pdr_features,
            out,
        })
    }

    /// The scale-0 sigmoid disparity `[B,1,H,W]` only (eval-mode BatchNorm): what inference
    /// reads, without the coarser heads or kept features. Equal to `forward_t(input, false)`'s
    /// `out.disp[0]`.
    pub fn predict_disp0(&self, input: &DepthInput) -> Result<Tensor, NnError> {
        let (image, pdr_features) = self.encode_t(input, false)?;
        Ok(match &pdr_features {
            Some(p) => self.decoder.forward_finest(&image.fused_sum(p), None, None),
            None if self.fusion == Fusion::Output => {
                self.decoder.forward_finest(&image, None, input.pdr)
            }
            None => self.decoder.forward_finest(&image, None, None),
        })
    }

    /// The decoder on image features alone (no PDR added): the refiner's initial depth with
    /// the reference default `--refine_depthnet_with_beam false`.
    pub fn decode_image_only(&self, image: &Features) -> DepthOut {
        self.decoder.forward(image, None, None)
    }
}

fn required(t: Option<&Tensor>) -> Result<&Tensor, NnError> {
    t.ok_or_else(|| NnError::InvalidInput("missing input tensor".into()))
}

/// Stage-2 RefineNet decoder (stem `refine2d_decoder`), fed with the frozen stage-1 encoders.
#[derive(Debug)]
pub struct RefineNet {
    /// The deep decoder.
    pub decoder: DepthDecoder,
}

impl RefineNet {
    /// Builds the decoder under `root / refine2d_decoder`.
    pub fn new(root: &nn::Path, backbone: Backbone) -> Self {
        Self {
            decoder: DepthDecoder::new(
                &(root / "refine2d_decoder"),
                backbone.channels(),
                DecoderConfig::REFINE2D,
            ),
        }
    }

    /// `fused`: image + PDR features; `maps`: the 6-channel maps per scale.
    pub fn forward(&self, fused: &Features, maps: &PerScale<Tensor>) -> DepthOut {
        self.decoder.forward(fused, Some(maps), None)
    }
}

/// Stage-2 inputs (frame 0 only).
#[derive(Debug, Clone, Copy)]
pub struct RefineInput<'a> {
    /// RGB `[B,3,H,W]`.
    pub color: &'a Tensor,
    /// PDR `[B,2,H,W]`.
    pub pdr: &'a Tensor,
    /// Sparse LiDAR in metres/100, `[B,1,H,W]`.
    pub lidar_div100: &'a Tensor,
    /// Inverse intrinsics per scale, `[B,4,4]` or `[4,4]`.
    pub inv_k: &'a PerScale<Tensor>,
    /// Where the LiDAR/prediction median ratio of the refine maps is taken
    /// ([`RatioWindow::for_input`] of the input size).
    pub window: RatioWindow,
}

/// What the stage-2 forward computed.
#[derive(Debug)]
pub struct RefineForward {
    /// The image-only stage-1 scale-0 disparity `[B,1,H,W]` the refine maps start from.
    pub initial_disp0: Tensor,
    /// The 6-channel maps.
    pub maps: RefineMaps,
    /// The refined disparities.
    pub out: DepthOut,
}

/// Every network of a FusionDepth run, each under its official checkpoint stem.
#[derive(Debug)]
pub struct FusionNets {
    /// The architecture they were built for.
    pub arch: Architecture,
    /// DepthNet.
    pub depth: DepthNet,
    /// PoseNet, when built.
    pub pose: Option<PoseNet>,
    /// RefineNet decoder, when built.
    pub refine: Option<RefineNet>,
}

impl FusionNets {
    /// Builds the networks `arch` asks for under `root`.
    pub fn new(root: &nn::Path, arch: Architecture) -> Self {
        Self {
            arch,
            depth: DepthNet::new(root, arch.backbone, arch.fusion),
            pose: arch
                .pose
                .then(|| PoseNet::new(root, arch.backbone, arch.pose_pdr)),
            refine: arch.refine.then(|| RefineNet::new(root, arch.backbone)),
        }
    }

    fn refine_net(&self) -> Result<&RefineNet, NnError> {
        let refine = self
            .refine
            .as_ref()
            .ok_or_else(|| NnError::InvalidInput("these networks have no RefineNet".into()))?;
        if self.arch.fusion != Fusion::Feature {
            return Err(NnError::InvalidInput(
                "RefineNet needs the feature-fusion DepthNet (image and PDR encoders)".into(),
            ));
        }
        Ok(refine)
    }

    /// The frozen stage-1 part of the stage-2 forward, as the reference refiner runs it: the
    /// encoders (eval-mode BatchNorm, no autograd), the initial disparity from the image
    /// features alone, the refine maps, and the fused features. The fused stage-1 decoder
    /// does not run: nothing in stage 2 reads it.
    pub fn refine_start(&self, input: &RefineInput) -> Result<RefineStart, NnError> {
        self.refine_net()?;
        tch::no_grad(|| {
            let (image, pdr_features) = self.depth.encode_t(
                &DepthInput {
                    color: input.color,
                    pdr: Some(input.pdr),
                    lidar_div100: None,
                },
                false,
            )?;
            let pdr_features =
                pdr_features.ok_or_else(|| NnError::InvalidInput("missing PDR features".into()))?;
            let initial_disp0 = self.depth.decoder.forward_finest(&image, None, None);
            let maps = refine_maps(
                &initial_disp0,
                input.lidar_div100,
                input.pdr,
                input.inv_k,
                input.window,
            )?;
            Ok(RefineStart {
                fused: image.fused_sum(&pdr_features),
                initial_disp0,
                maps,
            })
        })
    }

    /// The stage-2 forward: [`Self::refine_start`], then the RefineNet decoder (with autograd
    /// when it is enabled: the stage-2 trainer learns through it).
    pub fn refine_t(&self, input: &RefineInput) -> Result<RefineForward, NnError> {
        let refine = self.refine_net()?;
        let start = self.refine_start(input)?;
        let out = refine.forward(&start.fused, &start.maps.maps);
        Ok(RefineForward {
            initial_disp0: start.initial_disp0,
            maps: start.maps,
            out,
        })
    }

    /// The model's depth for prepared inputs (eval mode, no autograd): the scaled disparity
    /// `[B,1,H,W]` at network resolution (`disp_to_depth`'s first output, 0.01…10), in
    /// 1/stage-1 units for [`ModelOutput::Stage1`] and 1/metres for [`ModelOutput::Refined`].
    pub fn predict(&self, input: &ModelInput, output: ModelOutput) -> Result<Tensor, NnError> {
        tch::no_grad(|| {
            let disp0 = match output {
                ModelOutput::Stage1 => self.depth.predict_disp0(&DepthInput {
                    color: input.color,
                    pdr: Some(input.pdr),
                    lidar_div100: Some(input.lidar_div100),
                })?,
                ModelOutput::Refined => {
                    let refine = self.refine_net()?;
                    let s = input.color.size();
                    if s.len() != 4 {
                        return Err(NnError::InvalidInput(format!(
                            "color has shape {s:?}, expected [B,3,H,W]"
                        )));
                    }
                    let hw = [s[2] as usize, s[3] as usize];
                    let inv_k = input.intrinsics.inv_k_per_scale(hw, input.color.device());
                    let start = self.refine_start(&RefineInput {
                        color: input.color,
                        pdr: input.pdr,
                        lidar_div100: input.lidar_div100,
                        inv_k: &inv_k,
                        window: RatioWindow::for_input(hw),
                    })?;
                    refine
                        .decoder
                        .forward_finest(&start.fused, Some(&start.maps.maps), None)
                }
            };
            Ok(disp_to_depth(&disp0, MIN_DEPTH, MAX_DEPTH).0)
        })
    }
}

/// Inputs of [`FusionNets::predict`] at network resolution (`[B,C,H,W]`, H and W multiples of 32).
#[derive(Debug, Clone, Copy)]
pub struct ModelInput<'a> {
    /// RGB in [0, 1], `[B,3,H,W]`.
    pub color: &'a Tensor,
    /// PDR `[B,2,H,W]` (depth in metres/100, confidence).
    pub pdr: &'a Tensor,
    /// Sparse LiDAR depth in metres/100 `[B,1,H,W]` (0 = no return).
    pub lidar_div100: &'a Tensor,
    /// Intrinsics the refine maps are back-projected with (stage 2 only).
    pub intrinsics: Intrinsics,
}

/// Which depth [`FusionNets::predict`] returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelOutput {
    /// The stage-1 fused DepthNet (network units: × the checkpoint's metres per unit).
    Stage1,
    /// The stage-2 RefineNet (metres).
    Refined,
}

/// The frozen stage-1 part of a stage-2 forward ([`FusionNets::refine_start`]).
#[derive(Debug)]
pub struct RefineStart {
    /// The image-only stage-1 scale-0 disparity `[B,1,H,W]` the refine maps start from.
    pub initial_disp0: Tensor,
    /// The 6-channel maps.
    pub maps: RefineMaps,
    /// Image + PDR features, the RefineNet decoder's input.
    pub fused: Features,
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn every_fusion_mode_builds_and_decodes() {
        let opts = (Kind::Float, Device::Cpu);
        let color = Tensor::rand([1, 3, 64, 96], opts);
        let pdr = Tensor::rand([1, 2, 64, 96], opts);
        let lidar = Tensor::rand([1, 1, 64, 96], opts);
        for fusion in [
            Fusion::Feature,
            Fusion::ImageOnly,
            Fusion::InputSparse,
            Fusion::InputPdr,
            Fusion::Output,
        ] {
            let vs = nn::VarStore::new(Device::Cpu);
            let net = DepthNet::new(&vs.root(), Backbone::ResNet18, fusion);
            let v = vs.variables();
            let conv1 = v["encoder.encoder.conv1.weight"].size()[1];
            assert_eq!(conv1, fusion.image_encoder_channels(), "{fusion:?}");
            assert_eq!(
                v.contains_key("beam_encoder.encoder.conv1.weight"),
                fusion == Fusion::Feature,
                "{fusion:?}"
            );
            let head_in = v["depth.decoder.10.conv.weight"].size()[1];
            assert_eq!(head_in, if fusion == Fusion::Output { 18 } else { 16 });
            let input = DepthInput {
                color: &color,
                pdr: Some(&pdr),
                lidar_div100: Some(&lidar),
            };
            let out = tch::no_grad(|| net.forward_t(&input, false)).unwrap();
            assert_eq!(out.out.disp[0].size(), vec![1, 1, 64, 96], "{fusion:?}");
            assert_eq!(out.pdr.is_some(), fusion == Fusion::Feature);
            // Modes that read the PDR (or the sparse map) must change their output with it.
            let input2 = DepthInput {
                color: &color,
                pdr: Some(&(&pdr * 0.5)),
                lidar_div100: Some(&(&lidar * 0.5)),
            };
            let out2 = tch::no_grad(|| net.forward_t(&input2, false)).unwrap();
            let changed = !out.out.disp[0].equal(&out2.out.disp[0]);
            assert_eq!(changed, fusion != Fusion::ImageOnly, "{fusion:?}");
        }
    }

    #[test]
    fn predict_equals_the_full_forward_bit_for_bit() {
        let opts = (Kind::Float, Device::Cpu);
        tch::manual_seed(1);
        let (h, w) = (64, 192);
        let color = Tensor::rand([1, 3, h, w], opts);
        let pdr = Tensor::rand([1, 2, h, w], opts);
        // Sparse LiDAR: one pixel in 8 has a return between 5 and 40 m.
        let keep = Tensor::rand([1, 1, h, w], opts).lt(0.125);
        let lidar = (Tensor::rand([1, 1, h, w], opts) * 0.35 + 0.05) * keep.to_kind(Kind::Float);
        let vs = nn::VarStore::new(Device::Cpu);
        let nets = FusionNets::new(&vs.root(), Architecture::default());
        let input = ModelInput {
            color: &color,
            pdr: &pdr,
            lidar_div100: &lidar,
            intrinsics: Intrinsics::KITTI,
        };
        let full = tch::no_grad(|| {
            nets.depth.forward_t(
                &DepthInput {
                    color: &color,
                    pdr: Some(&pdr),
                    lidar_div100: Some(&lidar),
                },
                false,
            )
        })
        .unwrap();
        let stage1 = nets.predict(&input, ModelOutput::Stage1).unwrap();
        // The former inference path: full forward, bilinear resize to the input size, scaling.
        let old_path = |disp0: &Tensor| {
            disp_to_depth(
                &crate::layers::resize_bilinear(disp0, h, w),
                MIN_DEPTH,
                MAX_DEPTH,
            )
            .0
        };
        assert!(stage1.equal(&old_path(&full.out.disp[0])), "stage 1");

        let inv_k = Intrinsics::KITTI.inv_k_per_scale([h as usize, w as usize], Device::Cpu);
        let refined = tch::no_grad(|| {
            nets.refine_t(&RefineInput {
                color: &color,
                pdr: &pdr,
                lidar_div100: &lidar,
                inv_k: &inv_k,
                window: RatioWindow::for_input([h as usize, w as usize]),
            })
        })
        .unwrap();
        // The refine maps start from the image-only decode, not the fused one.
        let image_only = tch::no_grad(|| nets.depth.decode_image_only(&full.image));
        assert!(refined.initial_disp0.equal(&image_only.disp[0]));
        let stage2 = nets.predict(&input, ModelOutput::Refined).unwrap();
        assert!(stage2.equal(&old_path(&refined.out.disp[0])), "stage 2");
        assert!(!stage2.equal(&stage1));
    }
}
