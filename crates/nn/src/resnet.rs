//! ResNet-18/50 encoders in torchvision layout, as monodepth2's `ResnetEncoder` wraps them
//! (attribute `encoder`), with a configurable number of conv1 input channels.

use serde::{Deserialize, Serialize};
use tch::nn::{self, ModuleT};
use tch::Tensor;

/// The ResNet depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Backbone {
    /// ResNet-18 (BasicBlock × `[2,2,2,2]`); the paper's and the fixtures' choice.
    #[default]
    ResNet18,
    /// ResNet-50 (Bottleneck × `[3,4,6,3]`, stride on the 3×3 conv); `options.py`'s default.
    ResNet50,
}

impl Backbone {
    /// 18 or 50.
    pub fn num_layers(self) -> u32 {
        match self {
            Backbone::ResNet18 => 18,
            Backbone::ResNet50 => 50,
        }
    }

    /// The backbone with `n` layers.
    pub fn from_num_layers(n: u32) -> Option<Self> {
        match n {
            18 => Some(Backbone::ResNet18),
            50 => Some(Backbone::ResNet50),
            _ => None,
        }
    }

    /// Channels of the features f0..f4.
    pub fn channels(self) -> [i64; 5] {
        match self {
            Backbone::ResNet18 => [64, 64, 128, 256, 512],
            Backbone::ResNet50 => [64, 256, 512, 1024, 2048],
        }
    }

    fn blocks(self) -> [usize; 4] {
        match self {
            Backbone::ResNet18 => [2, 2, 2, 2],
            Backbone::ResNet50 => [3, 4, 6, 3],
        }
    }

    fn expansion(self) -> i64 {
        match self {
            Backbone::ResNet18 => 1,
            Backbone::ResNet50 => 4,
        }
    }
}

/// Encoder features f0..f4 (`[B,C_i,H/2^(i+1),W/2^(i+1)]`).
#[derive(Debug)]
pub struct Features {
    /// f0 (after conv1/bn/relu) … f4 (after layer4).
    pub f: [Tensor; 5],
}

impl Features {
    /// Element-wise sum per level: FusionDepth's feature-level fusion of image and PDR features.
    pub fn fused_sum(&self, other: &Features) -> Features {
        Features {
            f: std::array::from_fn(|i| &self.f[i] + &other.f[i]),
        }
    }

    /// Shallow copies (shared storage) of the five maps.
    pub fn shallow_clone(&self) -> Features {
        Features {
            f: std::array::from_fn(|i| self.f[i].shallow_clone()),
        }
    }

    /// The same features with autograd history cut (frozen encoders in stage 2).
    pub fn detach(&self) -> Features {
        Features {
            f: std::array::from_fn(|i| self.f[i].detach()),
        }
    }
}

/// Mean and std of monodepth2's scalar input normalisation, applied to every channel (PDRs too).
pub const INPUT_MEAN: f64 = 0.45;
/// See [`INPUT_MEAN`].
pub const INPUT_STD: f64 = 0.225;

fn conv_init() -> nn::Init {
    // torchvision's ResNet init: kaiming normal, fan_out, ReLU gain.
    nn::Init::Kaiming {
        dist: nn::init::NormalOrUniform::Normal,
        fan: nn::init::FanInOut::FanOut,
        non_linearity: nn::init::NonLinearity::ReLU,
    }
}

fn conv(p: nn::Path, c_in: i64, c_out: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    let cfg = nn::ConvConfig {
        stride,
        padding,
        bias: false,
        ws_init: conv_init(),
        ..Default::default()
    };
    nn::conv2d(p, c_in, c_out, k, cfg)
}

fn bn(p: nn::Path, c: i64) -> nn::BatchNorm {
    nn::batch_norm2d(p, c, Default::default())
}

#[derive(Debug)]
struct Block {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
    conv2: nn::Conv2D,
    bn2: nn::BatchNorm,
    /// Bottleneck only.
    conv3: Option<(nn::Conv2D, nn::BatchNorm)>,
    downsample: Option<(nn::Conv2D, nn::BatchNorm)>,
}

impl Block {
    fn new(p: &nn::Path, backbone: Backbone, c_in: i64, planes: i64, stride: i64) -> Self {
        let c_out = planes * backbone.expansion();
        let downsample = (stride != 1 || c_in != c_out).then(|| {
            let d = p / "downsample";
            (
                conv(&d / "0", c_in, c_out, 1, stride, 0),
                bn(&d / "1", c_out),
            )
        });
        match backbone {
            Backbone::ResNet18 => Block {
                conv1: conv(p / "conv1", c_in, planes, 3, stride, 1),
                bn1: bn(p / "bn1", planes),
                conv2: conv(p / "conv2", planes, planes, 3, 1, 1),
                bn2: bn(p / "bn2", planes),
                conv3: None,
                downsample,
            },
            Backbone::ResNet50 => Block {
                conv1: conv(p / "conv1", c_in, planes, 1, 1, 0),
                bn1: bn(p / "bn1", planes),
                conv2: conv(p / "conv2", planes, planes, 3, stride, 1),
                bn2: bn(p / "bn2", planes),
                conv3: Some((
                    conv(p / "conv3", planes, c_out, 1, 1, 0),
                    bn(p / "bn3", c_out),
                )),
                downsample,
            },
        }
    }

    // In place where torchvision is (`ReLU(inplace=True)`, `out += identity`): the same values
    // with fewer allocations. Safe under autograd: BatchNorm's backward reads its input, not
    // its output, and ReLU's reads its result.
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = x.apply(&self.conv1).apply_t(&self.bn1, train);
        let _ = y.relu_();
        y = y.apply(&self.conv2).apply_t(&self.bn2, train);
        if let Some((c3, b3)) = &self.conv3 {
            let _ = y.relu_();
            y = y.apply(c3).apply_t(b3, train);
        }
        match &self.downsample {
            Some((c, b)) => {
                let _ = y.g_add_(&x.apply(c).apply_t(b, train));
            }
            None => {
                let _ = y.g_add_(x);
            }
        }
        let _ = y.relu_();
        y
    }
}

/// monodepth2's `ResnetEncoder`: a torchvision ResNet under attribute `encoder`, fc unused.
/// Built at `p`, its keys are `{p}.encoder.conv1.weight`, `{p}.encoder.layer1.0.bn1.running_mean`, ….
#[derive(Debug)]
pub struct ResnetEncoder {
    conv1: nn::Conv2D,
    bn1: nn::BatchNorm,
    layers: [Vec<Block>; 4],
    backbone: Backbone,
    in_channels: i64,
}

impl ResnetEncoder {
    /// An encoder whose conv1 takes `in_channels` channels: 3 (RGB), 2 (PDR), 4 (two PDRs or
    /// RGB + sparse LiDAR), 5 (RGB + PDR) or 6 (two RGB frames).
    pub fn new(p: &nn::Path, backbone: Backbone, in_channels: i64) -> Self {
        let e = p / "encoder";
        let mut c_in = 64;
        let planes = [64, 128, 256, 512];
        let strides = [1, 2, 2, 2];
        let layers = std::array::from_fn(|i| {
            let lp = &e / format!("layer{}", i + 1);
            (0..backbone.blocks()[i])
                .map(|b| {
                    let stride = if b == 0 { strides[i] } else { 1 };
                    let block = Block::new(&(&lp / b), backbone, c_in, planes[i], stride);
                    c_in = planes[i] * backbone.expansion();
                    block
                })
                .collect()
        });
        // conv1 of the 3- and 6-channel encoders is (or is derived from) ImageNet's; the others
        // are fresh convs with PyTorch's default init, as the reference builds them.
        let conv1 = if in_channels == 3 || in_channels == 6 {
            conv(&e / "conv1", in_channels, 64, 7, 2, 3)
        } else {
            let cfg = nn::ConvConfig {
                bias: false,
                ..crate::layers::torch_default_conv(in_channels, 7, 2, 3)
            };
            nn::conv2d(&e / "conv1", in_channels, 64, 7, cfg)
        };
        Self {
            conv1,
            bn1: bn(&e / "bn1", 64),
            layers,
            backbone,
            in_channels,
        }
    }

    /// The backbone.
    pub fn backbone(&self) -> Backbone {
        self.backbone
    }

    /// Channels conv1 expects.
    pub fn in_channels(&self) -> i64 {
        self.in_channels
    }

    /// `x`: `[B,in_channels,H,W]`, raw (RGB in 0..1, PDR in metres/100 and confidence); the
    /// (x − 0.45)/0.225 normalisation happens here. `train` selects BatchNorm batch statistics.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Features {
        let x = (x - INPUT_MEAN) / INPUT_STD;
        let mut f0 = x.apply(&self.conv1).apply_t(&self.bn1, train);
        let _ = f0.relu_();
        let mut h = f0.max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        let mut out: Vec<Tensor> = Vec::with_capacity(4);
        for layer in &self.layers {
            for block in layer {
                h = block.forward_t(&h, train);
            }
            out.push(h.shallow_clone());
        }
        let [f1, f2, f3, f4]: [Tensor; 4] = match out.try_into() {
            Ok(a) => a,
            Err(_) => unreachable!("four layers"),
        };
        Features {
            f: [f0, f1, f2, f3, f4],
        }
    }
}

impl ModuleT for ResnetEncoder {
    fn forward_t(&self, xs: &Tensor, train: bool) -> Tensor {
        ResnetEncoder::forward_t(self, xs, train).f[4].shallow_clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn feature_shapes_and_channels() {
        for backbone in [Backbone::ResNet18, Backbone::ResNet50] {
            let vs = nn::VarStore::new(Device::Cpu);
            let enc = ResnetEncoder::new(&(vs.root() / "encoder"), backbone, 2);
            let x = Tensor::rand([1, 2, 64, 96], (Kind::Float, Device::Cpu));
            let f = tch::no_grad(|| enc.forward_t(&x, false));
            let hw = [(32, 48), (16, 24), (8, 12), (4, 6), (2, 3)];
            for (i, (h, w)) in hw.into_iter().enumerate() {
                assert_eq!(
                    f.f[i].size(),
                    vec![1, backbone.channels()[i], h, w],
                    "{backbone:?} f{i}"
                );
            }
        }
    }

    #[test]
    fn torchvision_key_names() {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = ResnetEncoder::new(&(vs.root() / "pose_encoder"), Backbone::ResNet50, 6);
        let vars = vs.variables();
        for k in [
            "pose_encoder.encoder.conv1.weight",
            "pose_encoder.encoder.layer1.0.downsample.0.weight",
            "pose_encoder.encoder.layer1.0.conv3.weight",
            "pose_encoder.encoder.layer3.5.bn3.running_var",
            "pose_encoder.encoder.layer4.0.downsample.1.bias",
        ] {
            assert!(vars.contains_key(k), "missing {k}");
        }
        assert_eq!(
            vars["pose_encoder.encoder.conv1.weight"].size(),
            vec![64, 6, 7, 7]
        );
        assert_eq!(
            vars["pose_encoder.encoder.layer3.0.conv2.weight"].size(),
            vec![256, 256, 3, 3]
        );
        // R-50 layer1 has a downsample (64 → 256); R-18 does not.
        let vs18 = nn::VarStore::new(Device::Cpu);
        let _ = ResnetEncoder::new(&(vs18.root() / "e"), Backbone::ResNet18, 3);
        assert!(!vs18
            .variables()
            .contains_key("e.encoder.layer1.0.downsample.0.weight"));
    }
}
