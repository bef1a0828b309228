//! Depth evaluation exactly as the official scripts: KITTI Eigen metrics (monodepth2 /
//! FusionDepth `evaluate_depth.py`) and depth-completion metrics (`evaluate_completion.py`).
//!
//! - [`eigen_metrics`] / [`eigen_metrics_from_disparity`]: one image, Garg crop, median (or
//!   fixed, or LiDAR) scaling, clamping, seven metrics in numpy's f32 arithmetic.
//! - [`completion_metrics`]: one image, RMSE/MAE in mm, iRMSE/iMAE in 1/km.
//! - [`MetricsAccumulator`]: the unweighted mean over a split; [`format_table`], [`EvalReport`].
//! - [`resize_bilinear_cv2`]: `cv2.resize` INTER_LINEAR for f32 maps.
//! - [`Median`]: numpy (mean of the middle pair) and torch (lower middle) medians.
//!
//! All depths are metres; `0.0` in a GT or LiDAR map means "no value".
#![warn(missing_docs)]

pub mod accumulate;
pub mod completion;
pub mod crop;
pub mod eigen;
pub mod error;
pub mod error_map;
pub mod median;
pub mod report;
pub mod resize;
pub mod sum;

pub use accumulate::{ImageEval, ImageRecord, MetricSet, MetricsAccumulator, SplitSummary};
pub use completion::{
    completion_metrics, compute_completion_errors, CompletionConfig, CompletionMetrics,
};
pub use crop::{Crop, CropRule};
pub use eigen::{
    compute_eigen_errors, depth_from_disparity, eigen_metrics, eigen_metrics_from_disparity,
    lidar_median_ratio, EigenConfig, EigenMetrics, Scaling,
};
pub use error::MetricsError;
pub use error_map::{error_map, ErrorKind};
pub use median::Median;
pub use report::{format_table, EvalReport, TableStyle};
pub use resize::resize_bilinear_cv2;
pub use sum::{numpy_mean_f32, pairwise_sum_f32};
