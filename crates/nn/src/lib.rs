//! FusionDepth networks on tch (libtorch): torchvision-layout ResNet encoders, the monodepth2
//! depth decoder with FusionDepth's image+PDR fusion (and the ablation variants), PoseNet, the
//! stage-2 RefineNet, and checkpoint I/O (official `.pth` folders read directly, torchvision
//! ImageNet ResNets, safetensors, and our own safetensors + JSON checkpoints).
//!
//! Every module is built under its official checkpoint stem with PyTorch's attribute names, so
//! official state_dict keys map 1:1 onto tch variable names (`encoder.encoder.layer1.0.conv1.weight`,
//! `depth.decoder.10.conv.weight`, `pose.net.3.bias`, …).
#![warn(missing_docs)]

pub mod checkpoint;
pub mod decoder;
pub mod device;
mod error;
pub mod geometry;
pub mod intrinsics;
pub mod layers;
pub mod nets;
pub mod pose;
pub mod pth;
pub mod raw;
pub mod refine;
pub mod resnet;

pub use checkpoint::{CheckpointMeta, FusionModel, LidarInput, ResizeFilter};
pub use decoder::{DepthDecoder, DepthOut};
pub use device::parse_device;
pub use error::NnError;
pub use geometry::{disp_to_depth, lower_median};
pub use intrinsics::{Intrinsics, IntrinsicsTensors};
pub use nets::{
    Architecture, DepthInput, DepthNet, Fusion, FusionNets, ModelInput, ModelOutput, RefineNet,
};
pub use pose::{PoseNet, RelPose, SourcePoses};
pub use resnet::{Backbone, Features, ResnetEncoder};

/// One value per output scale s = 0..3 (resolution H/2^s × W/2^s).
pub use fd_data::PerScale;
