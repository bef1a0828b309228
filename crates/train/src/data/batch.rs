//! The stage-1 training batch: NCHW f32 tensors on one device, with named fields.

use tch::{Device, Tensor};

use fd_nn::PerScale;

use crate::data::PerFrame;

/// A stage-1 batch. Only frame 0 needs the un-augmented pyramid (smoothness at scale s); the
/// photometric loss always compares at scale 0, so the source frames carry scale 0 only.
#[derive(Debug)]
pub struct TrainBatch {
    /// Un-augmented RGB in [0, 1] at scale 0, `[B,3,H,W]`: warp sources and photometric target.
    pub color: PerFrame<Tensor>,
    /// Un-augmented frame-0 pyramid, `color_pyramid[s]`: `[B,3,H/2^s,W/2^s]` (smoothness).
    pub color_pyramid: PerScale<Tensor>,
    /// Jittered scale-0 frames, `[B,3,H,W]`: the network inputs.
    pub color_aug: PerFrame<Tensor>,
    /// PDRs `[B,2,H,W]` = (depth in metres/100, confidence in [0, 1]).
    pub pdr: PerFrame<Tensor>,
    /// Raw sparse LiDAR depth of frame 0 in metres/100, 0 = no return, `[B,1,H,W]`.
    pub lidar_div100: Tensor,
    /// Pixel intrinsics per scale, `[B,4,4]`.
    pub k: PerScale<Tensor>,
    /// Their inverses, `[B,4,4]`.
    pub inv_k: PerScale<Tensor>,
}

impl TrainBatch {
    /// Batch size.
    pub fn len(&self) -> i64 {
        self.color.cur.size()[0]
    }

    /// True for an empty batch.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `[H, W]` at scale 0.
    pub fn hw(&self) -> [i64; 2] {
        let s = self.color.cur.size();
        [s[2], s[3]]
    }

    /// The batch moved to `device`.
    pub fn to_device(&self, device: Device) -> TrainBatch {
        let mv = |t: &Tensor| t.to_device(device);
        TrainBatch {
            color: self.color.map(mv),
            color_pyramid: std::array::from_fn(|s| mv(&self.color_pyramid[s])),
            color_aug: self.color_aug.map(mv),
            pdr: self.pdr.map(mv),
            lidar_div100: mv(&self.lidar_div100),
            k: std::array::from_fn(|s| mv(&self.k[s])),
            inv_k: std::array::from_fn(|s| mv(&self.inv_k[s])),
        }
    }
}
