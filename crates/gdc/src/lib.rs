//! Graph-based depth correction (GDC): Pseudo-LiDAR++'s correction of a dense depth prediction
//! with sparse LiDAR, as FusionDepth uses it to make its distillation targets.
//!
//! The algorithm (`shared/reference/gdc-and-eval.md` §2), in the rectified camera frame
//! (x right, y down, z forward, metres):
//! 1. Lift every pixel of the prediction and of the LiDAR map with integer pixel coordinates.
//!    Pseudo-LiDAR points inside the region box and the pitch band are *considered*; LiDAR
//!    pixels inside the box whose pseudo-LiDAR point is considered and agrees within 2 m become
//!    *anchors*; the other considered pixels are *free*.
//! 2. k = 10 nearest neighbours (self excluded) of every free/anchor point, in 3-D, at the
//!    *predicted* positions: exact, by pixel-window search with a projected-ball bound (points
//!    are lifted pixels), with a [`kiddo`] k-d tree for the rare isolated point.
//! 3. Reconstruction weights from the predicted depths only, in closed form (O(k) per point).
//! 4. Minimise ‖(I − W)·[x; g]‖² over the free depths x with the anchors clamped to the LiDAR g,
//!    by CG on the normal equations from x = prediction with SciPy's legacy stopping rule
//!    (early stopping is part of the method: solving to convergence is worse). AᵀA is applied
//!    implicitly, A·p and Aᵀ(A·p) in one sweep, with no allocation inside the iterations.
//!    [`GdcSolver::Fast`] (the default) runs an unrolled sweep, [`GdcSolver::Reference`] the
//!    plain loop the parity tests were first written against; the two give the same bits.
//! 5. Output: the prediction with free pixels replaced and every LiDAR pixel pasted.
//!
//! The same correction on libtorch tensors (for GPUs) is the `fd-gdc-torch` crate.
//!
//! Entry points: [`correct`], [`correct_subsampled`] (PL++ batch mode), [`correct_batch`]
//! (frames in memory), [`correct_stream`] (a data set: frames loaded on demand, a few in
//! flight, per-frame errors and progress), and [`build_graph`] for stage-by-stage parity
//! checks. There is no global state; every reduction runs in fixed chunks, so results are
//! bit-identical for any number of threads, frames in flight or CPU features.
//!
//! Speed (375×1242, FusionDepth settings, ≈ 70 600 free pixels and ≈ 820 anchors as on real
//! frames; `benches/gdc.rs` for the stage split, `benches/plpp.rs` against Pseudo-LiDAR++ side by
//! side): ≈ 170 ms per frame on one thread of a 2-core AMD EPYC VM and ≈ 120 ms on two, about half
//! neighbour search and half CG (≈ 104–118 iterations). One frame uses every rayon thread
//! (fine-grained: it needs idle cores to gain); for a data set, [`correct_stream`] keeps one
//! frame in flight per core, each frame on its own thread.
#![warn(missing_docs)]

mod batch;
mod calib;
mod cg;
mod correct;
mod error;
mod knn;
mod linalg;
mod masks;
mod params;
mod system;
mod weights;

pub use batch::{
    correct_stream, BatchFrameError, BatchOptions, BatchProgress, BatchSummary, GdcInput,
};
pub use calib::GdcCalib;
pub use cg::CgReport;
pub use correct::{
    build_graph, check_subsample, correct, correct_batch, correct_subsampled, select_points,
    GdcFrame, GdcGraph, GdcOutput, GdcStatus, GdcTimings,
};
pub use error::GdcError;
pub use masks::GdcMasks;
pub use params::{DegeneratePolicy, GdcParams, GdcSolver, RegionFilter};
