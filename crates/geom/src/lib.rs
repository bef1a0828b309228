//! Framework-free geometry for fusiondepth.
//!
//! Frames used throughout (rerun's "say which space" rule):
//! - **velodyne**: x forward, y left, z up, metres (KITTI `.bin` files).
//! - **cam0 / rect**: x right, y down, z forward, metres; `rect` is after `R_rect_00`, the frame
//!   `P_rect_0X` projects from.
//! - **image**: pixel column `u` (right), row `v` (down); pixel (r, c) of a map covers the unit square
//!   whose centre is at (u, v) = (c, r) for the official (monodepth2) conventions. Exception: the
//!   official LiDAR projection (KITTI devkit rule, [`PixelConvention::KittiDevkit`], the default)
//!   puts pixel (r, c) at (u, v) = (c + 1, r + 1); see [`projection`].
//!
//! LiDAR pre-processing, in pipeline order: [`sparsify`] (64 → 4 beams), [`projection`] (scan →
//! native-resolution sparse depth), [`mod@lidar_map`] (→ network resolution, pad-and-pool or aligned),
//! [`mod@pdr`] (→ the 2-channel Pseudo Dense Representation).
#![warn(missing_docs)]

pub mod cloud;
pub mod depth_map;
pub mod error;
pub mod lidar_map;
pub mod pdr;
pub mod projection;
pub mod sparsify;

pub use cloud::{PointCloud, VeloPoint};
pub use depth_map::{DepthMap, ImageSize};
pub use error::GeomError;
pub use lidar_map::{
    lidar_map, lidar_map_from_sparse, max_pool_2x2, pad, pad_and_pool, pad_offsets, rescale_sparse,
    LidarAlignment, LidarMapOptions, PadOffsets, NET_SIZE,
};
pub use pdr::{pdr, Pdr, PdrBuilder, PdrMode, PdrWindow};
pub use projection::{
    compose_image_from_velo, project_velodyne, project_velodyne_scaled, DepthKind, PixelConvention,
    ProjectedPixel, ProjectionOptions, SparseDepth,
};
pub use sparsify::{
    AngularGrid, BeamRows, BeamSampler, BeamSelection, GridCell, SampledScan, SparsifyBox,
};
