//! Synthetic KITTI-format drives.
