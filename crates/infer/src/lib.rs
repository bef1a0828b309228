//! FusionDepth inference: a camera frame, its sparse LiDAR scan and the calibration in; dense
//! metric depth, point clouds and per-stage timings out.
#![warn(missing_docs)]
