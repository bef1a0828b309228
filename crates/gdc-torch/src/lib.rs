//! GDC on libtorch tensors: the correction of [`fd_gdc::correct`] on any device libtorch drives
//! (`cpu`, `cuda:N`), for GPUs, where the 70 000-point neighbour search and the ~110 CG
//! iterations of a 375×1242 frame are a few dozen kernels each.
//!
//! Same method, same stopping rule, in f64 throughout:
//! 1. Points and masks: [`fd_gdc::select_points`] (cheap, on the CPU).
//! 2. Exact k nearest neighbours by pixel windows: the points are a depth image, so each query
//!    is compared with the points of a window of pixels around its own, and its answer is kept
//!    only when the ball of its k-th distance projects inside that window (the CPU search's
//!    projected-ball bound); the others try a larger window, and at last every point.
//! 3. The closed-form reconstruction weights.
//! 4. CG on the normal equations from the prediction, SciPy's legacy tolerance. Aᵀ is applied by
//!    gathers over a transposed copy of the graph, not by atomic scatters, so a device's result
//!    does not change from run to run.
//!
//! Sums run in libtorch's order, not the CPU solver's, so the result is that of the CPU solver
//! up to rounding carried through an early-stopped CG (the tests hold it to the fixture
//! tolerances of Pseudo-LiDAR++ itself).

#![warn(missing_docs)]

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

use fd_gdc::{
    CgReport, DegeneratePolicy, GdcCalib, GdcError, GdcGraph, GdcOutput, GdcParams, GdcStatus,
    GdcTimings,
};
use fd_geom::DepthMap;
use tch::{Device, Kind, Tensor};

/// Slack (pixels) on projected spans, as in the CPU search.
const PIXEL_TOLERANCE: f64 = 1e-4;

/// What can go wrong in [`correct_on_device`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceGdcError {
    /// The inputs or parameters (the same checks as [`fd_gdc::correct`]).
    #[error(transparent)]
    Gdc(#[from] GdcError),
    /// libtorch failed on the device (out of memory, a missing backend, …).
    #[error("GDC on {device}: libtorch: {reason}")]
    Torch {
        /// The device, as libtorch names it.
        device: String,
        /// libtorch's message.
        reason: String,
    },
}

/// How the neighbour search looks for candidates. Any setting gives the exact neighbours; a
/// window too small only sends more queries on to the next one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KnnSearch {
    /// Half-sizes `[rows, cols]` (px) of the pixel windows tried in turn around each query:
    /// a query is answered by the first window that provably holds its k nearest points, and
    /// by all points when none does.
    pub windows: Vec<[usize; 2]>,
    /// Query–candidate distances held at once (bounds device memory: 8 bytes each, a few
    /// tensors of this size live together).
    pub pairs_per_chunk: usize,
}

impl Default for KnnSearch {
    fn default() -> Self {
        Self {
            windows: vec![[6, 8], [12, 20], [24, 40]],
            pairs_per_chunk: 1 << 21,
        }
    }
}

impl KnnSearch {
    /// The defaults with chunks sized for `device` (larger on a GPU, where they are fewer
    /// kernel launches).
    pub fn for_device(device: Device) -> Self {
        Self {
            pairs_per_chunk: if device.is_cuda() { 1 << 25 } else { 1 << 21 },
            ..Self::default()
        }
    }
}

/// Diagnostics of one device correction besides [`GdcOutput`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeviceGdcStats {
    /// Queries whose neighbours were not provably inside their tile window and were searched
    /// among all points.
    pub full_search_queries: usize,
    /// Largest number of rows that name one point as a neighbour (width of Aᵀ's gather).
    pub max_in_degree: usize,
}

/// [`fd_gdc::correct`] (or, with a mask, [`fd_gdc::correct_subsampled`]) on `device`.
pub fn correct_on_device(
    device: Device,
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
    search: &KnnSearch,
) -> Result<(GdcOutput, DeviceGdcStats), DeviceGdcError> {
    fd_gdc::check_subsample(params, subsample_mask)?;
    let start = Instant::now();
    let mut graph = fd_gdc::select_points(pred_depth_m, lidar_m, calib, params, subsample_mask)?;
    let mut timings = graph.timings;
    let status = graph.status();
    let mut solution = Vec::new();
    let mut report = CgReport::default();
    let mut stats = DeviceGdcStats::default();
    if status == GdcStatus::Corrected {
        let solved = guarded(device, || {
            solve(
                device,
                &graph,
                pred_depth_m.width(),
                lidar_m,
                calib,
                params,
                search,
                &mut timings,
            )
        })?
        .map_err(|failure| match failure {
            Failure::Torch(e) => torch_error(device, e.to_string()),
            Failure::Degenerate(point) => {
                graph.degenerate_error(point, pred_depth_m.width()).into()
            }
        })?;
        solution = solved.solution;
        report = solved.report;
        graph.degenerate_rows = solved.degenerate_rows;
        stats = solved.stats;
    }
    graph.timings = timings;
    let out = graph.into_output(
        pred_depth_m,
        lidar_m,
        subsample_mask,
        &solution,
        report,
        start,
    );
    Ok((out, stats))
}

/// Stages 1–2 on `device`: the points of [`fd_gdc::select_points`] with their `N × k`
/// neighbours (nearest first; weights left empty), to check the search against
/// [`fd_gdc::build_graph`].
pub fn neighbors_on_device(
    device: Device,
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample_mask: Option<&[bool]>,
    search: &KnnSearch,
) -> Result<(GdcGraph, DeviceGdcStats), DeviceGdcError> {
    let mut graph = fd_gdc::select_points(pred_depth_m, lidar_m, calib, params, subsample_mask)?;
    let mut stats = DeviceGdcStats::default();
    if graph.n_points() > graph.k {
        let (neighbors, full_search) = guarded(device, || {
            let (_, neighbors, full_search) =
                lift_and_link(device, &graph, pred_depth_m.width(), calib, search)?;
            let neighbors = Vec::<i64>::try_from(&neighbors.f_to_device(Device::Cpu)?.view([-1]))?;
            Ok::<_, tch::TchError>((neighbors, full_search))
        })?
        .map_err(|e| torch_error(device, e.to_string()))?;
        graph.neighbors = neighbors.into_iter().map(|j| j as u32).collect();
        stats.full_search_queries = full_search;
    }
    Ok((graph, stats))
}

fn torch_error(device: Device, reason: String) -> DeviceGdcError {
    DeviceGdcError::Torch {
        device: format!("{device:?}"),
        reason,
    }
}

/// Runs `f` without autograd, turning a libtorch panic (tch's infallible operators panic on
/// libtorch errors, e.g. device memory running out) into an error.
fn guarded<T>(device: Device, f: impl FnOnce() -> T) -> Result<T, DeviceGdcError> {
    catch_unwind(AssertUnwindSafe(|| {
        let _no_grad = tch::no_grad_guard();
        f()
    }))
    .map_err(|panic| {
        let reason = panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
            .unwrap_or_else(|| "panicked".into());
        torch_error(device, reason)
    })
}

enum Failure {
    Torch(tch::TchError),
    /// The first point whose neighbour depths are all equal, under [`DegeneratePolicy::Fail`].
    Degenerate(usize),
}

impl From<tch::TchError> for Failure {
    fn from(e: tch::TchError) -> Self {
        Self::Torch(e)
    }
}

struct Solved {
    solution: Vec<f64>,
    report: CgReport,
    degenerate_rows: usize,
    stats: DeviceGdcStats,
}

/// Waits for the device, so that stage timings mean something on CUDA.
fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

fn elapsed(device: Device, since: Instant) -> Duration {
    sync(device);
    since.elapsed()
}

#[allow(clippy::too_many_arguments)]
fn solve(
    device: Device,
    graph: &GdcGraph,
    width: usize,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    search: &KnnSearch,
    timings: &mut GdcTimings,
) -> Result<Solved, Failure> {
    let (n, n_free, k) = (graph.n_points(), graph.n_free, graph.k);
    let f64_on = (Kind::Double, device);

    let t = Instant::now();
    let (depth, neighbors, full_search_queries) =
        lift_and_link(device, graph, width, calib, search)?;
    timings.knn = elapsed(device, t);

    let t = Instant::now();
    let flat = neighbors.view([-1]);
    let z_nb = depth.f_index_select(0, &flat)?.view([n as i64, k as i64]);
    let inv_k = 1.0 / k as f64;
    let mean = z_nb.f_sum_dim_intlist(1, true, Kind::Double)? * inv_k;
    let dev = &z_nb - &mean;
    let spread = (&dev * &dev).f_sum_dim_intlist(1, true, Kind::Double)?;
    let degenerate = spread.eq(0.0);
    let degenerate_rows =
        usize::try_from(degenerate.sum(Kind::Int64).int64_value(&[])).unwrap_or(0);
    if degenerate_rows > 0 && params.degenerate == DegeneratePolicy::Fail {
        let first = degenerate.view([-1]).nonzero().int64_value(&[0, 0]);
        return Err(Failure::Degenerate(first as usize));
    }
    let slope = ((depth.view([-1, 1]) - &mean) / &spread).f_masked_fill(&degenerate, 0.0)?;
    let weights = slope * &dev + inv_k;
    timings.weights = elapsed(device, t);

    let t = Instant::now();
    let op = Operator::new(n, n_free, &neighbors, &weights, device)?;
    // b = −(the constant part of (I − W)·[x; g]): the anchors' own g less their anchor
    // neighbours' share.
    let anchors = Tensor::f_from_slice(&graph.anchor_depths_m(lidar_m))?.f_to_device(device)?;
    let g = Tensor::f_cat(&[Tensor::f_zeros([n_free as i64], f64_on)?, anchors], 0)?;
    let g_nb = g.f_index_select(0, &flat)?.view([n as i64, k as i64]);
    let constant = &g - (&weights * g_nb).f_sum_dim_intlist(1, false, Kind::Double)?;
    let b = -constant;
    let rhs = op.transpose_apply(&b)?;
    timings.assemble = elapsed(device, t);

    let t = Instant::now();
    let x0 = depth.narrow(0, 0, n_free as i64);
    let max_iters = params.max_iters.unwrap_or(10 * n_free);
    let (x, report) = cg(&op, &rhs, &x0, params.recon_tol, max_iters)?;
    let solution = Vec::<f64>::try_from(&x.f_to_device(Device::Cpu)?)?;
    timings.cg = elapsed(device, t);
    tracing::debug!(
        n_free,
        n_anchor = n - n_free,
        iterations = report.iterations,
        converged = report.converged,
        ?device,
        full_search_queries,
        "GDC solve on tensors"
    );
    Ok(Solved {
        solution,
        report,
        degenerate_rows,
        stats: DeviceGdcStats {
            full_search_queries,
            max_in_degree: op.max_in_degree,
        },
    })
}

/// The points' predicted depths on `device` and their neighbours (see [`knn`]).
fn lift_and_link(
    device: Device,
    graph: &GdcGraph,
    width: usize,
    calib: &GdcCalib,
    search: &KnnSearch,
) -> Result<(Tensor, Tensor, usize), tch::TchError> {
    let pixels: Vec<i64> = graph.point_pixels.iter().map(|&p| i64::from(p)).collect();
    let pixels = Tensor::f_from_slice(&pixels)?.f_to_device(device)?;
    let depth = Tensor::f_from_slice(&graph.depths_m)?.f_to_device(device)?;
    let row = pixels.f_floor_divide_scalar(width as i64)?;
    let col = pixels.f_remainder(width as i64)?;
    // The CPU lift's operation order, so that both searches see the same positions.
    let x = (col.to_kind(Kind::Double) - calib.c_u) * &depth / calib.f_u + calib.b_x;
    let y = (row.to_kind(Kind::Double) - calib.c_v) * &depth / calib.f_v + calib.b_y;
    let positions = [x, y, depth.shallow_clone()];
    let (neighbors, full_search) = knn(
        &positions,
        &graph.point_pixels,
        width,
        calib,
        graph.k,
        search,
    )?;
    Ok((depth, neighbors, full_search))
}

/// The exact k nearest neighbours (self excluded, nearest first) of every point: `[N, k]` int64,
/// and the number of queries that needed the full search.
fn knn(
    positions: &[Tensor; 3],
    point_pixels: &[u32],
    width: usize,
    calib: &GdcCalib,
    k: usize,
    search: &KnnSearch,
) -> Result<(Tensor, usize), tch::TchError> {
    let device = positions[0].device();
    let i64_on = (Kind::Int64, device);
    let n = point_pixels.len() as i64;
    let row_of = |p: &u32| (*p as usize / width) as i64;
    let first_row = point_pixels.iter().map(row_of).min().unwrap_or(0);
    let last_row = point_pixels.iter().map(row_of).max().unwrap_or(0);
    let pad_r = search.windows.iter().map(|w| w[0]).max().unwrap_or(0) as i64;
    let pad_c = search.windows.iter().map(|w| w[1]).max().unwrap_or(0) as i64;
    let (w, band_rows) = (width as i64, last_row - first_row + 1);
    let padded_w = w + 2 * pad_c;

    // Point index + 1 per pixel of the points' rows, 0 for none, with a border of zeros wide
    // enough for every window.
    let rows: Vec<i64> = point_pixels.iter().map(row_of).collect();
    let rows = Tensor::f_from_slice(&rows)?.f_to_device(device)?;
    let cols: Vec<i64> = point_pixels
        .iter()
        .map(|&p| (p as usize % width) as i64)
        .collect();
    let cols = Tensor::f_from_slice(&cols)?.f_to_device(device)?;
    let centre = (&rows - first_row + pad_r) * padded_w + &cols + pad_c;
    let mut image = Tensor::f_zeros([(band_rows + 2 * pad_r) * padded_w], i64_on)?;
    let _ = image.f_index_copy_(0, &centre, &Tensor::f_arange_start(1, n + 1, i64_on)?)?;

    let mut neighbors = Tensor::f_zeros([n, k as i64], i64_on)?;
    let mut pending = Tensor::f_arange(n, i64_on)?;
    for &[half_r, half_c] in &search.windows {
        let (half_r, half_c) = (half_r as i64, half_c as i64);
        let c_len = (2 * half_r + 1) * (2 * half_c + 1);
        if c_len <= k as i64 || pending.size()[0] == 0 {
            continue;
        }
        let dr = Tensor::f_arange_start(-half_r, half_r + 1, i64_on)?;
        let dc = Tensor::f_arange_start(-half_c, half_c + 1, i64_on)?;
        let offsets = (dr.view([-1, 1]) * padded_w + dc.view([1, -1])).view([1, -1]);
        let per_chunk = (search.pairs_per_chunk as i64 / c_len).max(1);
        let mut rejected = Vec::new();
        let mut start = 0;
        while start < pending.size()[0] {
            let len = per_chunk.min(pending.size()[0] - start);
            let q = pending.narrow(0, start, len);
            let cand = image
                .f_index_select(
                    0,
                    &(centre.f_index_select(0, &q)?.view([-1, 1]) + &offsets).view([-1]),
                )?
                .view([len, c_len])
                - 1;
            let (d2, nb) = nearest(positions, &q.view([-1, 1]), &cand, k)?;
            // The ball of the k-th distance must project inside the window; a window side at
            // the edge of the points' rows or of the image bounds nothing.
            let kth = d2.select(2, k as i64 - 1).view([-1]);
            let r = kth.sqrt() * (1.0 + 1e-9);
            let at = |axis: &Tensor| axis.f_index_select(0, &q);
            let (qx, qy, depth) = (at(&positions[0])?, at(&positions[1])?, at(&positions[2])?);
            let (row, col) = (rows.f_index_select(0, &q)?, cols.f_index_select(0, &q)?);
            let bound = |v: Tensor, open: Tensor, beyond: f64| {
                v.to_kind(Kind::Double).masked_fill(&open, beyond)
            };
            let r0 = bound(
                &row - half_r,
                (&row - half_r).le(first_row),
                f64::NEG_INFINITY,
            );
            let r1 = bound(&row + half_r, (&row + half_r).ge(last_row), f64::INFINITY);
            let c0 = bound(&col - half_c, (&col - half_c).le(0), f64::NEG_INFINITY);
            let c1 = bound(&col + half_c, (&col + half_c).ge(w - 1), f64::INFINITY);
            let (rows_ok, lo_r, hi_r) =
                tangent_span(&(qy - calib.b_y), &depth, &r, calib.f_v, calib.c_v);
            let (cols_ok, lo_c, hi_c) =
                tangent_span(&(qx - calib.b_x), &depth, &r, calib.f_u, calib.c_u);
            let inside = rows_ok
                .logical_and(&cols_ok)
                .logical_and(&kth.isfinite())
                .logical_and(&lo_r.gt_tensor(&(r0 - 1.0)))
                .logical_and(&hi_r.lt_tensor(&(r1 + 1.0)))
                .logical_and(&lo_c.gt_tensor(&(c0 - 1.0)))
                .logical_and(&hi_c.lt_tensor(&(c1 + 1.0)));
            let accepted = inside.nonzero().view([-1]);
            let _ = neighbors.f_index_copy_(
                0,
                &q.f_index_select(0, &accepted)?,
                &nb.view([-1, k as i64]).f_index_select(0, &accepted)?,
            )?;
            rejected.push(q.f_index_select(0, &inside.logical_not().nonzero().view([-1]))?);
            start += len;
        }
        pending = Tensor::f_cat(&rejected, 0)?;
        tracing::debug!(
            half_r,
            half_c,
            left = pending.size()[0],
            "GDC neighbour window"
        );
    }
    let n_full = pending.size()[0];
    if n_full > 0 {
        // Every point is a candidate of these queries.
        let all = Tensor::f_arange(n, i64_on)?.view([1, -1]);
        let per_chunk = (search.pairs_per_chunk as i64 / n).max(1);
        let mut start = 0;
        while start < n_full {
            let len = per_chunk.min(n_full - start);
            let q = pending.narrow(0, start, len).view([1, -1]);
            let (_, nb) = nearest(positions, &q, &all, k)?;
            let _ = neighbors.f_index_copy_(0, &q.view([-1]), &nb.view([-1, k as i64]))?;
            start += len;
        }
    }
    Ok((neighbors, n_full as usize))
}

/// For groups of query indices `q` `[T, Q]` and candidate indices `c` `[T, C]` (−1: none), the k
/// smallest squared distances `[T, Q, k]` (ascending; +∞ where fewer than k candidates) and
/// their point indices.
fn nearest(
    positions: &[Tensor; 3],
    q: &Tensor,
    c: &Tensor,
    k: usize,
) -> Result<(Tensor, Tensor), tch::TchError> {
    let (t, q_len, c_len) = (q.size()[0], q.size()[1], c.size()[1]);
    let (q_at, c_at) = (q.clamp_min(0).view([-1]), c.clamp_min(0).view([-1]));
    let squared = |axis: &Tensor| -> Result<Tensor, tch::TchError> {
        let d = axis.f_index_select(0, &q_at)?.view([t, q_len, 1])
            - axis.f_index_select(0, &c_at)?.view([t, 1, c_len]);
        Ok(&d * &d)
    };
    // (dx² + dy²) + dz², as the CPU search sums them.
    let d2 = squared(&positions[0])? + squared(&positions[1])? + squared(&positions[2])?;
    let c_b = c.view([t, 1, c_len]);
    let unusable = c_b.lt(0).logical_or(&c_b.eq_tensor(&q.view([t, q_len, 1])));
    let d2 = d2.f_masked_fill(&unusable, f64::INFINITY)?;
    let (d2, arg) = d2.f_topk(k as i64, 2, false, true)?;
    let nb = c
        .view([t, 1, c_len])
        .expand([t, q_len, c_len], false)
        .f_gather(2, &arg, false)?;
    Ok((d2, nb))
}

/// The pixel span along one image axis of balls of radius `r` (see the CPU search's
/// `tangent_span`): whether it exists (the ball is in front of the camera), and its bounds.
fn tangent_span(
    lateral: &Tensor,
    depth: &Tensor,
    r: &Tensor,
    f: f64,
    c: f64,
) -> (Tensor, Tensor, Tensor) {
    let rho2 = lateral * lateral + depth * depth;
    let r2 = r * r;
    let tan_phi = lateral / depth;
    let tan_delta = r / (&rho2 - &r2).sqrt();
    let lo_den = &tan_phi * &tan_delta + 1.0;
    let hi_den = 1.0 - &tan_phi * &tan_delta;
    let a = (&tan_phi - &tan_delta) / &lo_den * f + c;
    let b = (&tan_phi + &tan_delta) / &hi_den * f + c;
    let ok = depth
        .gt(0.0)
        .logical_and(&r2.lt_tensor(&rho2))
        .logical_and(&lo_den.gt(0.0))
        .logical_and(&hi_den.gt(0.0));
    (
        ok,
        a.minimum(&b) - PIXEL_TOLERANCE,
        a.maximum(&b) + PIXEL_TOLERANCE,
    )
}

/// AᵀA of one frame on tensors: A = (I − W) restricted to the free columns.
struct Operator {
    n: i64,
    n_free: i64,
    k: i64,
    /// `[N·k]` neighbour indices.
    neighbors: Tensor,
    /// `[N, k]` weights.
    weights: Tensor,
    /// `[N_free, D]`: the rows naming each free point, padded with the index N (a zero slot).
    rows_t: Tensor,
    /// `[N_free, D]`: their weights, 0 in the padding.
    weights_t: Tensor,
    max_in_degree: usize,
}

impl Operator {
    fn new(
        n: usize,
        n_free: usize,
        neighbors: &Tensor,
        weights: &Tensor,
        device: Device,
    ) -> Result<Self, tch::TchError> {
        let (n, n_free) = (n as i64, n_free as i64);
        let k = neighbors.size()[1];
        let i64_on = (Kind::Int64, device);
        let cols = neighbors.view([-1]);
        let rows = Tensor::f_arange(n, i64_on)?.f_repeat_interleave_self_int(k, 0, None)?;
        let free = cols.lt(n_free).nonzero().view([-1]);
        let (cols_f, rows_f) = (
            cols.f_index_select(0, &free)?,
            rows.f_index_select(0, &free)?,
        );
        let w_f = weights.view([-1]).f_index_select(0, &free)?;
        // Entries grouped by column, each group in row order (a stable sort keeps it).
        let (cols_s, order) = cols_f.f_sort_stable(true, 0, false)?;
        let (rows_s, w_s) = (
            rows_f.f_index_select(0, &order)?,
            w_f.f_index_select(0, &order)?,
        );
        let counts = cols_s.f_bincount::<Tensor>(None, n_free)?;
        let max_in_degree = counts.max().int64_value(&[]).max(1);
        let starts = counts.f_cumsum(0, Kind::Int64)? - &counts;
        let slot =
            Tensor::f_arange(cols_s.size()[0], i64_on)? - starts.f_index_select(0, &cols_s)?;
        let mut rows_t = Tensor::f_full([n_free, max_in_degree], n, i64_on)?;
        let _ = rows_t.f_index_put_(&[Some(&cols_s), Some(&slot)], &rows_s, false)?;
        let mut weights_t = Tensor::f_zeros([n_free, max_in_degree], (Kind::Double, device))?;
        let _ = weights_t.f_index_put_(&[Some(&cols_s), Some(&slot)], &w_s, false)?;
        Ok(Self {
            n,
            n_free,
            k,
            neighbors: cols.shallow_clone(),
            weights: weights.shallow_clone(),
            rows_t: rows_t.view([-1]),
            weights_t,
            max_in_degree: max_in_degree as usize,
        })
    }

    /// Aᵀ·v for v with one entry per point.
    fn transpose_apply(&self, v: &Tensor) -> Result<Tensor, tch::TchError> {
        let v_ext = Tensor::f_cat(&[v, &v.f_new_zeros([1], (Kind::Double, v.device()))?], 0)?;
        let gathered = v_ext
            .f_index_select(0, &self.rows_t)?
            .view([self.n_free, -1]);
        Ok(v.narrow(0, 0, self.n_free)
            - (&self.weights_t * gathered).f_sum_dim_intlist(1, false, Kind::Double)?)
    }

    /// AᵀA·p for `p_ext` of N + 1 entries, zero at the anchors and at the end.
    fn apply(&self, p_ext: &Tensor) -> Result<Tensor, tch::TchError> {
        let gathered = p_ext
            .f_index_select(0, &self.neighbors)?
            .view([self.n, self.k]);
        let t = p_ext.narrow(0, 0, self.n)
            - (&self.weights * gathered).f_sum_dim_intlist(1, false, Kind::Double)?;
        self.transpose_apply(&t)
    }
}

/// CG from `x0` with the stopping rule of `fd_gdc`'s CPU solver (SciPy ≤ 1.11, legacy `atol`);
/// one device-to-host transfer per iteration.
fn cg(
    op: &Operator,
    rhs: &Tensor,
    x0: &Tensor,
    recon_tol: f64,
    max_iters: usize,
) -> Result<(Tensor, CgReport), tch::TchError> {
    let (n, n_free) = (op.n, op.n_free);
    let dot = |a: &Tensor, b: &Tensor| (a * b).sum(Kind::Double);
    let host = |t: &Tensor| -> Result<Vec<f64>, tch::TchError> {
        Vec::<f64>::try_from(&t.f_to_device(Device::Cpu)?.view([-1]))
    };
    // x and p carry zeros at the anchors and in the extra slot, so A can gather them.
    let x_ext = rhs.f_new_zeros([n + 1], (Kind::Double, rhs.device()))?;
    x_ext.narrow(0, 0, n_free).f_copy_(x0)?;
    let p_ext = x_ext.f_zeros_like()?;
    let mut report = CgReport::for_rhs(host(&dot(rhs, rhs))?[0].sqrt(), recon_tol);
    let x_free = |x_ext: &Tensor| x_ext.narrow(0, 0, n_free);
    let mut r = rhs - op.apply(&x_ext)?;
    let mut rr = host(&dot(&r, &r))?[0];
    report.residual_norm = rr.sqrt();
    if report.start_is_converged(recon_tol) {
        report.converged = true;
        return Ok((x_free(&x_ext), report));
    }
    let mut rho_prev = 0.0;
    while report.iterations < max_iters {
        report.iterations += 1;
        let rho = rr;
        let mut p = x_free(&p_ext);
        if report.iterations > 1 {
            let direction = &r + &p * (rho / rho_prev);
            p.f_copy_(&direction)?;
        } else {
            p.f_copy_(&r)?;
        }
        let q = op.apply(&p_ext)?;
        let curvature = dot(&p, &q);
        // A step of 0 on breakdown leaves x and r as they were, as the CPU solver does by
        // stopping before the update.
        let usable = curvature.gt(0.0).logical_and(&curvature.isfinite());
        let alpha = (curvature.reciprocal() * rho).f_masked_fill(&usable.logical_not(), 0.0)?;
        let mut x = x_free(&x_ext);
        let _ = x.f_add_(&(&p * &alpha))?;
        r -= &q * &alpha;
        let scalars = host(&Tensor::f_stack(&[curvature, dot(&r, &r)], 0)?)?;
        if !(scalars[0] > 0.0 && scalars[0].is_finite()) {
            report.breakdown = true;
            break;
        }
        rr = scalars[1];
        report.residual_norm = rr.sqrt();
        if report.residual_norm <= report.tolerance_abs {
            if report.iterations == 1 {
                report.converged = true;
                break;
            }
            r = rhs - op.apply(&x_ext)?;
            rr = host(&dot(&r, &r))?[0];
            report.residual_norm = rr.sqrt();
            if report.residual_norm <= report.tolerance_abs {
                report.converged = true;
                break;
            }
        }
        rho_prev = rho;
    }
    Ok((x_free(&x_ext), report))
}
