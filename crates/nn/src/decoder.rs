//! monodepth2-topology disparity decoders: the stage-1 depth decoder (with FusionDepth's optional
//! output-level PDR input) and the stage-2 `refine2d` deep decoder.

use tch::{nn, Tensor};

use crate::layers::{
    dispconv_slot, upconv_slot, upsample_nearest2x, Conv3x3, ConvBlock, DEC_CHANNELS,
};
use crate::resnet::Features;
use crate::PerScale;

/// Sigmoid disparities at scales 0..3 (`disp[s]`: `[B,1,H/2^s,W/2^s]`).
#[derive(Debug)]
pub struct DepthOut {
    /// Per scale, finest first.
    pub disp: PerScale<Tensor>,
}

/// One upconv: a ConvBlock, or two (`in→in`, `in→out`) in the deep refine decoder.
#[derive(Debug)]
enum Upconv {
    Single(ConvBlock),
    Deep(ConvBlock, ConvBlock),
}

impl Upconv {
    fn new(p: &nn::Path, deep: bool, c_in: i64, c_out: i64) -> Self {
        if deep {
            Upconv::Deep(
                ConvBlock::new(&(p / 0), c_in, c_in),
                ConvBlock::new(&(p / 1), c_in, c_out),
            )
        } else {
            Upconv::Single(ConvBlock::new(p, c_in, c_out))
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        match self {
            Upconv::Single(b) => b.forward(x),
            Upconv::Deep(a, b) => b.forward(&a.forward(x)),
        }
    }
}

/// What a decoder concatenates besides the upsampled features and skips.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecoderConfig {
    /// Two ConvBlocks per upconv (the refiner's `deep = True`).
    pub deep: bool,
    /// Channels of a per-scale map concatenated after the skip at stages 0..3 (6 in the
    /// refiner: disparity, x, y, z, PDR depth, PDR confidence); 0 for none.
    pub map_channels: i64,
    /// Channels concatenated to the final features before the scale-0 disparity conv
    /// (2 for FusionDepth's output-level PDR fusion, `--cat2end`); 0 for none.
    pub scale0_extra_channels: i64,
}

impl DecoderConfig {
    /// The stage-1 depth decoder.
    pub const DEPTH: DecoderConfig = DecoderConfig {
        deep: false,
        map_channels: 0,
        scale0_extra_channels: 0,
    };
    /// The stage-1 depth decoder with the PDR concatenated before the scale-0 head.
    pub const DEPTH_OUTPUT_FUSION: DecoderConfig = DecoderConfig {
        deep: false,
        map_channels: 0,
        scale0_extra_channels: 2,
    };
    /// The stage-2 RefineNet decoder (`DepthDecoder(road=True, catxy=True, deep=True)`).
    pub const REFINE2D: DecoderConfig = DecoderConfig {
        deep: true,
        map_channels: 6,
        scale0_extra_channels: 0,
    };
}

/// monodepth2's `DepthDecoder` and FusionDepth's variants. Built at `p`, keys are
/// `{p}.decoder.{N}.conv.conv.*` (ConvBlocks; `{p}.decoder.{N}.{0,1}.conv.conv.*` when deep) and
/// `{p}.decoder.{10+s}.conv.*` (disparity heads), N from [`upconv_slot`].
#[derive(Debug)]
pub struct DepthDecoder {
    upconvs: Vec<[Upconv; 2]>, // index: stage 0..4
    dispconvs: Vec<Conv3x3>,   // index: scale 0..3
    config: DecoderConfig,
    enc_channels: [i64; 5],
}

impl DepthDecoder {
    /// A decoder for encoder channels `enc_channels` (f0..f4).
    pub fn new(p: &nn::Path, enc_channels: [i64; 5], config: DecoderConfig) -> Self {
        let d = p / "decoder";
        let mut upconvs = Vec::with_capacity(5);
        for stage in 0..5 {
            let c_in0 = if stage == 4 {
                enc_channels[4]
            } else {
                DEC_CHANNELS[stage + 1]
            };
            let mut c_in1 = DEC_CHANNELS[stage];
            if stage > 0 {
                c_in1 += enc_channels[stage - 1];
            }
            if stage <= 3 {
                c_in1 += config.map_channels;
            }
            let u0 = Upconv::new(
                &(&d / upconv_slot(stage, 0)),
                config.deep,
                c_in0,
                DEC_CHANNELS[stage],
            );
            let u1 = Upconv::new(
                &(&d / upconv_slot(stage, 1)),
                config.deep,
                c_in1,
                DEC_CHANNELS[stage],
            );
            upconvs.push([u0, u1]);
        }
        let dispconvs = (0..4)
            .map(|s| {
                let extra = if s == 0 {
                    config.scale0_extra_channels
                } else {
                    0
                };
                Conv3x3::new(&(&d / dispconv_slot(s)), DEC_CHANNELS[s] + extra, 1)
            })
            .collect();
        Self {
            upconvs,
            dispconvs,
            config,
            enc_channels,
        }
    }

    /// The configuration.
    pub fn config(&self) -> DecoderConfig {
        self.config
    }

    /// Encoder channels this decoder was built for.
    pub fn enc_channels(&self) -> [i64; 5] {
        self.enc_channels
    }

    /// Decodes `features` (already fused, e.g. image + PDR). `maps[s]` (`[B,map_channels,H/2^s,W/2^s]`)
    /// is required iff `map_channels > 0`; `scale0_extra` (`[B,extra,H,W]`) iff
    /// `scale0_extra_channels > 0`. Callers validate shapes ([`crate::nets`] does).
    pub fn forward(
        &self,
        features: &Features,
        maps: Option<&PerScale<Tensor>>,
        scale0_extra: Option<&Tensor>,
    ) -> DepthOut {
        let disp = self.decode(features, maps, scale0_extra, true);
        let disp = disp.map(|d| d.unwrap_or_else(|| unreachable!("all four scales are decoded")));
        DepthOut { disp }
    }

    /// The scale-0 disparity `[B,1,H,W]` alone (the heads of scales 1–3 are skipped): what
    /// inference reads. Equal to [`Self::forward`]'s `disp[0]`.
    pub fn forward_finest(
        &self,
        features: &Features,
        maps: Option<&PerScale<Tensor>>,
        scale0_extra: Option<&Tensor>,
    ) -> Tensor {
        let [d0, ..] = self.decode(features, maps, scale0_extra, false);
        d0.unwrap_or_else(|| unreachable!("scale 0 is always decoded"))
    }

    fn decode(
        &self,
        features: &Features,
        maps: Option<&PerScale<Tensor>>,
        scale0_extra: Option<&Tensor>,
        coarse_heads: bool,
    ) -> [Option<Tensor>; 4] {
        let mut x = features.f[4].shallow_clone();
        let mut disp: [Option<Tensor>; 4] = Default::default();
        for stage in (0..5).rev() {
            x = self.upconvs[stage][0].forward(&x);
            let mut parts = vec![upsample_nearest2x(&x)];
            if stage > 0 {
                parts.push(features.f[stage - 1].shallow_clone());
            }
            if stage <= 3 {
                if let Some(m) = maps {
                    parts.push(m[stage].shallow_clone());
                }
            }
            x = Tensor::cat(&parts, 1);
            x = self.upconvs[stage][1].forward(&x);
            if stage == 0 || (coarse_heads && stage <= 3) {
                let head_in = match (stage, scale0_extra) {
                    (0, Some(extra)) => Tensor::cat(&[x.shallow_clone(), extra.shallow_clone()], 1),
                    _ => x.shallow_clone(),
                };
                disp[stage] = Some(self.dispconvs[stage].forward(&head_in).sigmoid());
            }
        }
        disp
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn features(b: i64, h: i64, w: i64, ch: [i64; 5]) -> Features {
        Features {
            f: std::array::from_fn(|i| {
                let s = 1 << (i + 1);
                Tensor::rand([b, ch[i], h / s, w / s], (Kind::Float, Device::Cpu))
            }),
        }
    }

    #[test]
    fn refine_decoder_shapes_match_the_official_table() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = DepthDecoder::new(
            &(vs.root() / "refine2d_decoder"),
            [64, 64, 128, 256, 512],
            DecoderConfig::REFINE2D,
        );
        let v = vs.variables();
        // README §2.1: N → (.0 [out,in], .1 [out,in]).
        let table = [
            (512, 512, 256, 512),
            (512, 512, 256, 512),
            (256, 256, 128, 256),
            (262, 262, 128, 262),
            (128, 128, 64, 128),
            (134, 134, 64, 134),
            (64, 64, 32, 64),
            (102, 102, 32, 102),
            (32, 32, 16, 32),
            (22, 22, 16, 22),
        ];
        for (n, (o0, i0, o1, i1)) in table.into_iter().enumerate() {
            let k0 = format!("refine2d_decoder.decoder.{n}.0.conv.conv.weight");
            let k1 = format!("refine2d_decoder.decoder.{n}.1.conv.conv.weight");
            assert_eq!(v[&k0].size(), vec![o0, i0, 3, 3], "{k0}");
            assert_eq!(v[&k1].size(), vec![o1, i1, 3, 3], "{k1}");
        }
        for (s, c) in [16, 32, 64, 128].into_iter().enumerate() {
            let k = format!("refine2d_decoder.decoder.{}.conv.weight", 10 + s);
            assert_eq!(v[&k].size(), vec![1, c, 3, 3]);
        }
    }

    #[test]
    fn depth_decoder_outputs_four_sigmoid_scales() {
        let vs = nn::VarStore::new(Device::Cpu);
        let ch = [64, 64, 128, 256, 512];
        let dec = DepthDecoder::new(
            &(vs.root() / "depth"),
            ch,
            DecoderConfig::DEPTH_OUTPUT_FUSION,
        );
        assert_eq!(
            vs.variables()["depth.decoder.10.conv.weight"].size(),
            vec![1, 18, 3, 3]
        );
        let f = features(1, 64, 96, ch);
        let pdr = Tensor::rand([1, 2, 64, 96], (Kind::Float, Device::Cpu));
        let out = tch::no_grad(|| dec.forward(&f, None, Some(&pdr)));
        for s in 0..4 {
            assert_eq!(out.disp[s].size(), vec![1, 1, 64 >> s, 96 >> s]);
            let (lo, hi) = (
                out.disp[s].min().double_value(&[]),
                out.disp[s].max().double_value(&[]),
            );
            assert!(lo > 0.0 && hi < 1.0);
        }
    }
}
