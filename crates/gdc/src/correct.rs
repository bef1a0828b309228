//! The whole correction: validation, stages 1–5, output assembly.

use crate::cg::{self, CgReport};
use crate::knn::{knn_graph, PixelGrid};
use crate::masks::{compute_masks, GdcMasks};
use crate::system::NormalEquations;
use crate::weights::closed_form_weights;
use crate::{GdcCalib, GdcError, GdcParams};
use fd_geom::DepthMap;
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// Wall-clock time of each stage of one call.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GdcTimings {
    /// Input validation, lifting and masks.
    pub masks: Duration,
    /// Lifting the points and their k nearest neighbours.
    pub knn: Duration,
    /// Closed-form reconstruction weights.
    pub weights: Duration,
    /// The right-hand side Aᵀb.
    pub assemble: Duration,
    /// The CG solve.
    pub cg: Duration,
    /// The whole call, output assembly included.
    pub total: Duration,
}

/// Whether the solve ran, or why the prediction was returned as is (LiDAR still pasted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GdcStatus {
    /// The free points were solved for.
    Corrected,
    /// No anchor survived the masks: the reference's CG exits at once from the prediction.
    NoAnchors,
    /// No free point to correct.
    NoFreePoints,
    /// Fewer than k + 1 points, so no k-neighbour graph exists.
    TooFewPoints,
}

/// The result of [`correct`].
#[derive(Debug, Clone)]
pub struct GdcOutput {
    /// The corrected depth (m): the prediction with free pixels replaced by the solution and every
    /// LiDAR pixel (> 0) overwritten by its LiDAR depth. With subsampling, pixels outside the
    /// subsample mask (and not LiDAR) are 0 ("no value"; the reference writes −1).
    pub depth_m: DepthMap,
    /// Free and anchor pixels.
    pub masks: GdcMasks,
    /// Whether the solve ran.
    pub status: GdcStatus,
    /// How CG ended (all zeros unless `status` is `Corrected`).
    pub cg: CgReport,
    /// Points whose neighbour depths were all equal (given uniform weights).
    pub degenerate_rows: usize,
    /// Stage timings.
    pub timings: GdcTimings,
}

/// Stages 1–3 of one frame: masks, the neighbour graph and its weights, in point order (free
/// pixels row-major, then anchor pixels row-major).
#[derive(Debug, Clone)]
pub struct GdcGraph {
    /// Free and anchor pixels.
    pub masks: GdcMasks,
    /// Row-major pixel index of each point, free points first.
    pub point_pixels: Vec<u32>,
    /// Number of free points (the first `n_free` of `point_pixels`).
    pub n_free: usize,
    /// Neighbours per point.
    pub k: usize,
    /// `N × k` neighbour point indices, nearest first (empty unless there are > k points).
    pub neighbors: Vec<u32>,
    /// `N × k` reconstruction weights in the layout of `neighbors`, each row summing to 1.
    pub weights: Vec<f64>,
    /// Predicted depth of each point (m).
    pub depths_m: Vec<f64>,
    /// Rows given uniform weights because their neighbour depths were all equal.
    pub degenerate_rows: usize,
    /// Time spent on the stages run so far (the later fields stay zero).
    pub timings: GdcTimings,
}

impl GdcGraph {
    /// Number of points (free + anchors).
    pub fn n_points(&self) -> usize {
        self.point_pixels.len()
    }

    /// Whether the graph exists (more than k points).
    pub fn has_edges(&self) -> bool {
        !self.neighbors.is_empty()
    }

    /// Whether these points call for a solve, or why the prediction is kept (from the point
    /// counts alone, so it holds for [`select_points`]' graphs without edges too).
    pub fn status(&self) -> GdcStatus {
        if self.n_points() == self.n_free {
            GdcStatus::NoAnchors
        } else if self.n_free == 0 {
            GdcStatus::NoFreePoints
        } else if self.n_points() <= self.k {
            GdcStatus::TooFewPoints
        } else {
            GdcStatus::Corrected
        }
    }

    /// The result of solving these points: the prediction with the free pixels set to
    /// `solution` (the free depths, empty unless [`GdcGraph::status`] is `Corrected`) and every
    /// LiDAR pixel pasted (only the subsample mask's pixels, if one is given), with
    /// `cg`, this graph's timings and, as the total, the time since `started`.
    pub fn into_output(
        self,
        pred_depth_m: &DepthMap,
        lidar_m: &DepthMap,
        subsample_mask: Option<&[bool]>,
        solution: &[f64],
        cg: CgReport,
        started: Instant,
    ) -> GdcOutput {
        let status = self.status();
        let depth_m = corrected_depth(
            pred_depth_m,
            lidar_m,
            subsample_mask,
            &self.point_pixels[..self.n_free],
            solution,
        );
        let mut timings = self.timings;
        timings.total = started.elapsed();
        GdcOutput {
            depth_m,
            masks: self.masks,
            status,
            cg,
            degenerate_rows: self.degenerate_rows,
            timings,
        }
    }

    /// The error for point `point`, whose neighbour depths are all equal, under
    /// [`crate::DegeneratePolicy::Fail`] (`width`: the image width, to name its pixel).
    pub fn degenerate_error(&self, point: usize, width: usize) -> GdcError {
        let px = self.point_pixels[point] as usize;
        GdcError::DegenerateNeighbourhood {
            row: px / width,
            col: px % width,
            k: self.k,
        }
    }

    /// The anchors' LiDAR depths (m), in point order.
    pub fn anchor_depths_m(&self, lidar_m: &DepthMap) -> Vec<f64> {
        let lidar = lidar_m.as_slice();
        self.point_pixels[self.n_free..]
            .iter()
            .map(|&px| f64::from(lidar[px as usize]))
            .collect()
    }

    /// Σᵢ (zᵢ − Σⱼ wᵢⱼ zⱼ)² with z read from `depth_m` at the points' pixels: the quantity GDC
    /// minimises over the free points. Useful to check that a map is "more reconstructible".
    pub fn reconstruction_error(&self, depth_m: &DepthMap) -> f64 {
        let z: Vec<f64> = self
            .point_pixels
            .iter()
            .map(|&px| f64::from(depth_m.as_slice()[px as usize]))
            .collect();
        let k = self.k;
        self.neighbors
            .par_chunks(k)
            .zip(self.weights.par_chunks(k))
            .enumerate()
            .map(|(i, (nb, w))| {
                let recon: f64 = nb.iter().zip(w).map(|(&j, &wj)| wj * z[j as usize]).sum();
                (z[i] - recon).powi(2)
            })
            .sum()
    }
}

/// One frame for [`correct_batch`].
#[derive(Debug, Clone, Copy)]
pub struct GdcFrame<'a> {
    /// Predicted depth (m), 0 or less = no prediction.
    pub pred_depth_m: &'a DepthMap,
    /// LiDAR depth (m) in the same image, ≤ 0 = no return.
    pub lidar_m: &'a DepthMap,
    /// The camera the maps belong to.
    pub calib: &'a GdcCalib,
}

/// Corrects `pred_depth_m` with the sparse `lidar_m` (both metres, same size; LiDAR ≤ 0 means no
/// return) by graph-based depth correction, following Pseudo-LiDAR++'s `GDC` exactly.
///
/// Thread-safe and free of global state; results do not depend on the number of rayon threads.
pub fn correct(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
) -> Result<GdcOutput, GdcError> {
    check_subsample(params, None)?;
    on_pool(|| run(pred_depth_m, lidar_m, calib, params, None))
}

/// Whether a subsample mask is given exactly when `params.subsample` asks for one.
pub fn check_subsample(
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
) -> Result<(), GdcError> {
    match (params.subsample, subsample_mask.is_some()) {
        (true, false) => Err(GdcError::SubsampleMismatch(
            "these parameters enable voxel subsampling: give the subsample mask \
             (correct_subsampled)",
        )),
        (false, true) => Err(GdcError::SubsampleMismatch(
            "a subsample mask was given but params.subsample is false",
        )),
        _ => Ok(()),
    }
}

/// [`correct`] restricted to the pseudo-LiDAR pixels of `subsample_mask` (row-major, one per
/// pixel), as Pseudo-LiDAR++'s batch mode does after its random voxel subsampling.
pub fn correct_subsampled(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: &[bool],
) -> Result<GdcOutput, GdcError> {
    check_subsample(params, Some(subsample_mask))?;
    on_pool(|| run(pred_depth_m, lidar_m, calib, params, Some(subsample_mask)))
}

/// Runs `f` on a rayon worker thread. Called from outside the pool, every parallel loop inside
/// would hand its work to the pool and put the caller to sleep until it is done: several
/// thread switches per CG iteration, which cost more than the loop itself on one thread.
fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

/// [`correct`] over many frames in parallel (rayon), results in input order.
pub fn correct_batch(
    frames: &[GdcFrame<'_>],
    params: &GdcParams,
) -> Vec<Result<GdcOutput, GdcError>> {
    frames
        .par_iter()
        .map(|f| correct(f.pred_depth_m, f.lidar_m, f.calib, params))
        .collect()
}

/// Stages 1–3 only (masks, neighbours, weights), for parity checks and diagnostics.
pub fn build_graph(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
) -> Result<GdcGraph, GdcError> {
    graph_stages(pred_depth_m, lidar_m, calib, params, subsample_mask, true)
}

/// Stage 1 only (validation, masks, the points and their predicted depths): a [`GdcGraph`]
/// without edges, for solvers that build the graph themselves (the libtorch GDC).
pub fn select_points(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
) -> Result<GdcGraph, GdcError> {
    let start = Instant::now();
    validate(pred_depth_m, lidar_m, calib, params, subsample_mask)?;
    let masks = compute_masks(pred_depth_m, lidar_m, calib, params, subsample_mask);
    let mut point_pixels = masks.free_pixels();
    let n_free = point_pixels.len();
    point_pixels.extend(masks.anchor_pixels());
    let pred = pred_depth_m.as_slice();
    let depths_m = point_pixels
        .iter()
        .map(|&px| f64::from(pred[px as usize]))
        .collect();
    Ok(GdcGraph {
        masks,
        point_pixels,
        n_free,
        k: params.k,
        neighbors: Vec::new(),
        weights: Vec::new(),
        depths_m,
        degenerate_rows: 0,
        timings: GdcTimings {
            masks: start.elapsed(),
            ..GdcTimings::default()
        },
    })
}

/// Stages 1–3; without `always_link`, the neighbours and weights are skipped when there is
/// nothing to solve (no anchor or no free point).
fn graph_stages(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
    always_link: bool,
) -> Result<GdcGraph, GdcError> {
    let mut graph = select_points(pred_depth_m, lidar_m, calib, params, subsample_mask)?;
    let mut timings = graph.timings;
    let (k, n_free) = (graph.k, graph.n_free);
    let width = pred_depth_m.width();
    let nothing_to_solve = n_free == 0 || n_free == graph.n_points();
    if graph.n_points() <= k || (nothing_to_solve && !always_link) {
        graph.timings = timings;
        return Ok(graph);
    }

    let t = Instant::now();
    let positions: Vec<[f64; 3]> = graph
        .point_pixels
        .par_iter()
        .zip(graph.depths_m.par_iter())
        .map(|(&px, &d)| calib.lift(px as usize / width, px as usize % width, d))
        .collect();
    let pixel_grid = PixelGrid {
        width,
        height: pred_depth_m.height(),
        pixels: &graph.point_pixels,
        calib,
    };
    graph.neighbors = knn_graph(&positions, &pixel_grid, k);
    timings.knn = t.elapsed();

    let t = Instant::now();
    match closed_form_weights(&graph.depths_m, &graph.neighbors, k, params.degenerate) {
        Ok((weights, degenerate_rows)) => {
            graph.weights = weights;
            graph.degenerate_rows = degenerate_rows;
        }
        Err(point) => return Err(graph.degenerate_error(point, width)),
    }
    timings.weights = t.elapsed();
    graph.timings = timings;
    Ok(graph)
}

fn run(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
) -> Result<GdcOutput, GdcError> {
    let start = Instant::now();
    let graph = graph_stages(pred_depth_m, lidar_m, calib, params, subsample_mask, false)?;
    let mut timings = graph.timings;
    let n_free = graph.n_free;
    let n_anchor = graph.n_points() - n_free;

    let status = graph.status();

    let mut solution = Vec::new();
    let mut report = CgReport::default();
    if status == GdcStatus::Corrected {
        let t = Instant::now();
        let anchor_depths = graph.anchor_depths_m(lidar_m);
        let sys = NormalEquations::new(
            n_free,
            &graph.neighbors,
            &graph.weights,
            graph.k,
            &anchor_depths,
            params.solver,
        );
        timings.assemble = t.elapsed();

        let t = Instant::now();
        solution = graph.depths_m[..n_free].to_vec();
        let max_iters = params.max_iters.unwrap_or(10 * n_free);
        report = cg::solve(&sys, &mut solution, params.recon_tol, max_iters);
        timings.cg = t.elapsed();
        tracing::debug!(
            n_free,
            n_anchor,
            nnz = sys.nnz(),
            iterations = report.iterations,
            converged = report.converged,
            solver = params.solver.name(),
            "GDC solve"
        );
    }

    let mut graph = graph;
    graph.timings = timings;
    Ok(graph.into_output(
        pred_depth_m,
        lidar_m,
        subsample_mask,
        &solution,
        report,
        start,
    ))
}

/// The output map of a correction: the prediction (only the subsample mask's pixels, if one is
/// given; 0 elsewhere) with the free pixels set to `solution` and every LiDAR pixel pasted.
fn corrected_depth(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    subsample_mask: Option<&[bool]>,
    free_pixels: &[u32],
    solution: &[f64],
) -> DepthMap {
    let mut out = match subsample_mask {
        None => pred_depth_m.clone(),
        Some(mask) => {
            let mut m = DepthMap::zeros(pred_depth_m.size());
            for ((o, &p), &keep) in m
                .as_mut_slice()
                .iter_mut()
                .zip(pred_depth_m.as_slice())
                .zip(mask)
            {
                if keep {
                    *o = p;
                }
            }
            m
        }
    };
    let data = out.as_mut_slice();
    for (&px, &x) in free_pixels.iter().zip(solution) {
        data[px as usize] = x as f32;
    }
    for (o, &g) in data.iter_mut().zip(lidar_m.as_slice()) {
        if g > 0.0 {
            *o = g;
        }
    }
    out
}

fn validate(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
) -> Result<(), GdcError> {
    params.validate()?;
    calib.validate()?;
    let size = pred_depth_m.size();
    if lidar_m.size() != size {
        return Err(GdcError::SizeMismatch {
            what: "the LiDAR depth map",
            expected: size,
            found: lidar_m.size(),
        });
    }
    if let Some(mask) = subsample_mask {
        if mask.len() != size.area() {
            return Err(GdcError::SubsampleMaskSize {
                size,
                expected: size.area(),
                found: mask.len(),
            });
        }
    }
    if size.area() > u32::MAX as usize / (params.k + 1) {
        return Err(GdcError::InvalidParameter(format!(
            "a {size} map is too large for 32-bit point indices with k = {}",
            params.k
        )));
    }
    for (what, map) in [
        ("the predicted depth map", pred_depth_m),
        ("the LiDAR depth map", lidar_m),
    ] {
        if let Some(i) = map.as_slice().iter().position(|v| !v.is_finite()) {
            return Err(GdcError::NonFinite {
                what,
                row: i / size.width,
                col: i % size.width,
                value: map.as_slice()[i],
            });
        }
    }
    Ok(())
}
