//! monodepth2 building blocks shared by the decoders.

use tch::{nn, Tensor};

/// monodepth2 `Conv3x3`: reflection pad 1, then a 3×3 conv with bias. Keys `{p}.conv.{weight,bias}`.
#[derive(Debug)]
pub struct Conv3x3 {
    conv: nn::Conv2D,
}

impl Conv3x3 {
    /// A `c_in → c_out` conv under `p`.
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64) -> Self {
        Self {
            conv: nn::conv2d(
                p / "conv",
                c_in,
                c_out,
                3,
                torch_default_conv(c_in, 3, 1, 0),
            ),
        }
    }

    /// `[B,c_in,H,W] → [B,c_out,H,W]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.reflection_pad2d([1, 1, 1, 1]).apply(&self.conv)
    }
}

/// PyTorch's default `nn.Conv2d` initialisation: weight and bias ~ U(±1/√fan_in), fan_in =
/// c_in·k² (kaiming_uniform with a = √5). tch's default (ReLU gain) would start the decoders
/// and the pose head at a different scale than the reference.
pub fn torch_default_conv(c_in: i64, k: i64, stride: i64, padding: i64) -> nn::ConvConfig {
    let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
    nn::ConvConfig {
        stride,
        padding,
        ws_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        bs_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        ..Default::default()
    }
}

/// monodepth2 `ConvBlock`: [`Conv3x3`] then ELU(α = 1). Keys `{p}.conv.conv.{weight,bias}`.
#[derive(Debug)]
pub struct ConvBlock {
    conv: Conv3x3,
}

impl ConvBlock {
    /// A `c_in → c_out` block under `p`.
    pub fn new(p: &nn::Path, c_in: i64, c_out: i64) -> Self {
        Self {
            conv: Conv3x3::new(&(p / "conv"), c_in, c_out),
        }
    }

    /// `[B,c_in,H,W] → [B,c_out,H,W]`. The ELU runs in place, as monodepth2's
    /// `nn.ELU(inplace=True)` (a conv's backward does not read its output).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut y = self.conv.forward(x);
        let _ = y.elu_();
        y
    }
}

/// Nearest-neighbour ×2 upsampling (`F.interpolate(scale_factor=2, mode="nearest")`).
pub fn upsample_nearest2x(x: &Tensor) -> Tensor {
    let (h, w) = (x.size()[2], x.size()[3]);
    x.upsample_nearest2d([2 * h, 2 * w], 2.0, 2.0)
}

/// Bilinear resize to `[h, w]` with `align_corners = False` (PyTorch's default).
pub fn resize_bilinear(x: &Tensor, h: i64, w: i64) -> Tensor {
    x.upsample_bilinear2d([h, w], false, None, None)
}

/// 2×2 max-pool, stride 2, `ceil_mode = True`, applied `times` times.
pub fn max_pool2x_times(x: &Tensor, times: usize) -> Tensor {
    let mut y = x.shallow_clone();
    for _ in 0..times {
        y = y.max_pool2d([2, 2], [2, 2], [0, 0], [1, 1], true);
    }
    y
}

/// Slot of upconv `(stage, j)` in monodepth2's `decoder` ModuleList (OrderedDict insertion
/// order): upconv(4,0)=0, upconv(4,1)=1, upconv(3,0)=2, …, upconv(0,1)=9; dispconv(s)=10+s.
pub fn upconv_slot(stage: usize, j: usize) -> usize {
    2 * (4 - stage) + j
}

/// Slot of the scale-`s` disparity conv in the `decoder` ModuleList.
pub fn dispconv_slot(scale: usize) -> usize {
    10 + scale
}

/// monodepth2 decoder channels per stage.
pub const DEC_CHANNELS: [i64; 5] = [16, 32, 64, 128, 256];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_follow_the_module_list_order() {
        let mut order = Vec::new();
        for stage in (0..5).rev() {
            for j in 0..2 {
                order.push(upconv_slot(stage, j));
            }
        }
        order.extend((0..4).map(dispconv_slot));
        assert_eq!(order, (0..14).collect::<Vec<_>>());
    }

    #[test]
    fn nearest_upsampling_repeats_pixels() {
        let x = Tensor::from_slice(&[1f32, 2., 3., 4.]).view([1, 1, 2, 2]);
        let y = upsample_nearest2x(&x);
        let v: Vec<f32> = Vec::try_from(y.flatten(0, -1)).unwrap();
        assert_eq!(
            v,
            vec![1., 1., 2., 2., 1., 1., 2., 2., 3., 3., 4., 4., 3., 3., 4., 4.]
        );
    }

    #[test]
    fn ceil_mode_pooling_keeps_the_odd_edge() {
        let x = Tensor::from_slice(&[1f32, 5., 2., 3., 0., 7.]).view([1, 1, 2, 3]);
        let y = max_pool2x_times(&x, 1);
        assert_eq!(y.size(), vec![1, 1, 1, 2]);
        let v: Vec<f32> = Vec::try_from(y.flatten(0, -1)).unwrap();
        assert_eq!(v, vec![5., 7.]);
    }
}
