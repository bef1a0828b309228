//! KITTI I/O for fusiondepth: the raw-data layout, calibration files, velodyne scans, images,
//! OXTS poses, timestamps, split files and depth/point-cloud files.
//!
//! Every reader returns a [`KittiError`] naming the file and what is wrong with it; nothing here
//! panics on user data. Every writer writes to a temporary file in the destination folder and
//! renames it into place, so an interrupted run never leaves a half-written file behind.
#![warn(missing_docs)]

pub mod atomic;
pub mod calib;
pub mod colormap;
pub mod completion;
pub mod depth_io;
pub mod error;
pub mod image_io;
pub mod lock;
pub mod object;
pub mod oxts;
pub mod pointcloud_io;
pub mod raw;
pub mod shard;
pub mod split;
pub mod timestamps;
pub mod velodyne;

pub use calib::{Calibration, Camera, RectifiedCamera};
pub use error::KittiError;
pub use image_io::RgbImage;
pub use oxts::OxtsPacket;
pub use raw::{DriveId, FrameNeeds, FrameRef, ImageExt, ImagePolicy, KittiRaw, Sensor};
pub use shard::Shard;
pub use split::{Split, SplitEntry};
pub use timestamps::{Timestamp, Timestamps};
