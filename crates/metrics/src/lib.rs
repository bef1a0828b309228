//! Depth evaluation: KITTI Eigen and depth-completion metrics.
