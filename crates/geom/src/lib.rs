//! Framework-free geometry for fusiondepth.
//!
//! Frames used throughout (rerun's "say which space" rule):
//! - **velodyne**: x forward, y left, z up, metres (KITTI `.bin` files).
//! - **cam0 / rect**: x right, y down, z forward, metres; `rect` is after `R_rect_00`, the frame
//!   `P_rect_0X` projects from.
//! - **image**: pixel column `u` (right), row `v` (down); pixel (r, c) of a map covers the unit square
//!   whose centre is at (u, v) = (c, r) for the official (monodepth2) conventions.
#![warn(missing_docs)]

pub mod cloud;
pub mod depth_map;
pub mod error;

pub use cloud::{PointCloud, VeloPoint};
pub use depth_map::{DepthMap, ImageSize};
pub use error::GeomError;
