//! Stage 2: the directed k-nearest-neighbour graph over the pseudo-LiDAR points.
//!
//! The reference queries a kd-tree (pykdtree) for the k+1 nearest points and drops "self". We
//! compute the same exact sets faster by using where the points come from: every point is a
//! pixel lifted along its ray, so it re-projects onto its own pixel, and all points within a
//! distance r of a point p lie on pixels whose rays pass within r of p. For a ball B(p, r) that
//! pixel set is bounded exactly and cheaply: image rows are planes through the line
//! {y = b_y, z = 0}, and the ball covers the angles ψ ± asin(r/ρ) about it (ρ: the distance of p
//! from the line); columns likewise about {x = b_x, z = 0}.
//!
//! So, per point: guess r (the previous point's k-th distance, a little enlarged; a small
//! window's k-th distance for the first point of a chunk), scan the pixels of B(p, r) keeping the
//! k nearest candidates closer than r, and if k were found they are exactly the k nearest (every
//! closer point was scanned); otherwise enlarge r and repeat. Points whose ball would cover too
//! many pixels (isolated points, balls reaching behind the camera) are answered by an exact kiddo
//! k-d tree, built only when needed. Squared distances are computed as the reference does, so
//! the sets agree up to the order among exactly equal distances (implementation-defined there
//! too).

use crate::GdcCalib;
use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;
use rayon::prelude::*;
use std::num::NonZeroUsize;
use std::sync::OnceLock;

/// Points per rayon task.
const QUERY_CHUNK: usize = 1024;
/// Half-size of the seed window (5×5 pixels).
const INITIAL_RADIUS_PX: usize = 2;
/// Largest half-size the seed window may grow to before falling back to the k-d tree.
const MAX_RADIUS_PX: usize = 64;
/// Largest pixel rectangle around a ball before falling back to the k-d tree. Isolated points
/// ("flying pixels" on blurred depth edges) need wide searches, which the depth-range blocks
/// make cheap; building the tree for them would cost more.
const MAX_RECT_AREA_PX: usize = 1024 * 1024;
/// A search that needed a rectangle larger than this does not pass its radius on.
const HINT_MAX_AREA_PX: usize = 64 * 64;
/// Enlargements of the radius before falling back to the k-d tree.
const MAX_ROUNDS: usize = 6;
/// The previous point's k-th distance times this is the next point's first guess.
const HINT_MARGIN: f64 = 1.3;
/// Slack (pixels) on projected spans for rounding in lifting and re-projection (~1e-9 px).
const PIXEL_TOLERANCE: f64 = 1e-4;
/// Pixels per bounding-box block of a row.
const BLOCK_PX: usize = 16;

/// Where the points live in the image.
pub(crate) struct PixelGrid<'a> {
    /// Image width.
    pub(crate) width: usize,
    /// Image height.
    pub(crate) height: usize,
    /// Row-major pixel index of each point (distinct).
    pub(crate) pixels: &'a [u32],
    /// Camera that lifted them.
    pub(crate) calib: &'a GdcCalib,
}

/// The k best (squared distance, index) pairs seen so far, ascending, below a cut-off.
struct TopK {
    k: usize,
    len: usize,
    d2: Vec<f64>,
    idx: Vec<u32>,
    cutoff: f64,
}

impl TopK {
    fn new(k: usize) -> Self {
        Self {
            k,
            len: 0,
            d2: vec![0.0; k],
            idx: vec![0; k],
            cutoff: f64::INFINITY,
        }
    }

    /// Empties the set; only squared distances below `cutoff` will be accepted.
    fn reset(&mut self, cutoff: f64) {
        self.len = 0;
        self.cutoff = cutoff;
    }

    /// Squared distances at or above this cannot enter.
    #[inline]
    fn threshold(&self) -> f64 {
        if self.len == self.k {
            self.d2[self.k - 1]
        } else {
            self.cutoff
        }
    }

    /// Inserts a candidate that passed [`TopK::threshold`] (after any equal ones).
    #[inline(always)]
    fn insert(&mut self, d2: f64, j: u32) {
        let mut at = if self.len == self.k {
            self.k - 1
        } else {
            self.len
        };
        while at > 0 && self.d2[at - 1] > d2 {
            self.d2[at] = self.d2[at - 1];
            self.idx[at] = self.idx[at - 1];
            at -= 1;
        }
        self.d2[at] = d2;
        self.idx[at] = j;
        self.len = (self.len + 1).min(self.k);
    }

    fn is_full(&self) -> bool {
        self.len == self.k
    }

    /// The k-th smallest distance (not squared); call only when full.
    fn kth_distance(&self) -> f64 {
        self.d2[self.k - 1].sqrt()
    }
}

/// Point positions laid out by pixel, +∞ where a pixel holds no point, so window scans read
/// contiguous memory without branching on emptiness.
///
/// Each row is also cut into blocks of [`BLOCK_PX`] pixels with the bounding box of their
/// points: a block whose box is at least the current cut-off distance from p is skipped without
/// reading its points (exact: no point is closer than its box). On surfaces seen at grazing
/// angles — the ground, most of GDC's pitch band — neighbouring rows are far apart in depth, so
/// this skips a good part of the ball's rectangle.
struct PixelCloud {
    width: usize,
    /// The rows that hold points: `first_row..=last_row` (only those are stored).
    first_row: usize,
    last_row: usize,
    xyz: Vec<[f64; 3]>,
    point: Vec<u32>,
    blocks_per_row: usize,
    /// Per block: the bounding box of its points, [min, max] per axis; [+∞, −∞] when empty.
    block_box: Vec<[[f64; 2]; 3]>,
}

impl PixelCloud {
    fn new(positions: &[[f64; 3]], grid: &PixelGrid<'_>) -> Self {
        let width = grid.width;
        let rows = grid.pixels.iter().map(|&px| px as usize / width);
        let first_row = rows.clone().min().unwrap_or(0);
        let last_row = rows.max().unwrap_or(0);
        let n_rows = last_row - first_row + 1;
        let blocks_per_row = width.div_ceil(BLOCK_PX);
        let mut c = Self {
            width,
            first_row,
            last_row,
            blocks_per_row,
            block_box: vec![[[f64::INFINITY, f64::NEG_INFINITY]; 3]; blocks_per_row * n_rows],
            xyz: vec![[f64::INFINITY; 3]; width * n_rows],
            point: vec![u32::MAX; width * n_rows],
        };
        let offset = first_row * width;
        for (i, (&px, p)) in grid.pixels.iter().zip(positions).enumerate() {
            let local = px as usize - offset;
            c.xyz[local] = *p;
            c.point[local] = i as u32;
            let b = &mut c.block_box[(local / width) * blocks_per_row + (local % width) / BLOCK_PX];
            for (range, &v) in b.iter_mut().zip(p) {
                *range = [range[0].min(v), range[1].max(v)];
            }
        }
        c
    }

    /// The position of the point at global pixel `px` (which must hold one).
    fn position(&self, px: usize) -> [f64; 3] {
        self.xyz[px - self.first_row * self.width]
    }

    /// Offers the points of row `row`, columns `c0..=c1`, to `top`, except pixel `own`,
    /// skipping blocks that cannot hold a candidate.
    #[inline]
    fn scan_row(&self, p: &[f64; 3], row: usize, c0: usize, c1: usize, own: usize, top: &mut TopK) {
        let local_row = row - self.first_row;
        let base = local_row * self.width;
        let blocks =
            &self.block_box[local_row * self.blocks_per_row..(local_row + 1) * self.blocks_per_row];
        let xyz = &self.xyz[base..base + self.width];
        let points = &self.point[base..base + self.width];
        let own = own.wrapping_sub(row * self.width);
        let mut threshold = top.threshold();
        let (b0, b1) = (c0 / BLOCK_PX, c1 / BLOCK_PX);
        for (b, bb) in blocks.iter().enumerate().take(b1 + 1).skip(b0) {
            // Squared distance to the block's bounding box (+∞ for an empty block).
            let gap = |a: usize| (bb[a][0] - p[a]).max(p[a] - bb[a][1]).max(0.0);
            let (gx, gy, gz) = (gap(0), gap(1), gap(2));
            if gx * gx + gy * gy + gz * gz >= threshold {
                continue;
            }
            let lo = (b * BLOCK_PX).max(c0);
            let hi = ((b + 1) * BLOCK_PX).min(c1 + 1);
            let mut d2 = [f64::INFINITY; BLOCK_PX];
            for (l, q) in xyz[lo..hi].iter().enumerate() {
                let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                d2[l] = dx * dx + dy * dy + dz * dz;
            }
            if d2.iter().fold(false, |any, &d| any | (d < threshold)) {
                for (l, &d) in d2[..hi - lo].iter().enumerate() {
                    // The point itself has d2 = 0; empty pixels hold +∞ and never pass.
                    if d < threshold && lo + l != own {
                        top.insert(d, points[lo + l]);
                        threshold = top.threshold();
                    }
                }
            }
        }
    }
}

/// The `k` nearest neighbours of every point (self excluded), nearest first, as an `N × k`
/// row-major index array. Requires `positions.len() > k`; `positions[i]` must be the lift of
/// pixel `grid.pixels[i]`.
pub(crate) fn knn_graph(positions: &[[f64; 3]], grid: &PixelGrid<'_>, k: usize) -> Vec<u32> {
    let n = positions.len();
    debug_assert!(n > k && grid.pixels.len() == n);
    let cloud = PixelCloud::new(positions, grid);
    let tree = OnceLock::new();
    let mut neighbors = vec![0u32; n * k];
    neighbors
        .par_chunks_mut(QUERY_CHUNK * k)
        .enumerate()
        .for_each(|(chunk, out)| {
            let mut top = TopK::new(k);
            let mut hint = None;
            for (offset, row_out) in out.chunks_exact_mut(k).enumerate() {
                let i = chunk * QUERY_CHUNK + offset;
                if window_search(i, grid, &cloud, &mut top, &mut hint) {
                    row_out.copy_from_slice(&top.idx);
                } else {
                    let tree = tree.get_or_init(|| {
                        ImmutableKdTree::<f64, u32, 3, 32>::new_from_slice(positions)
                    });
                    tree_search(tree, positions, i, row_out);
                }
            }
        });
    neighbors
}

/// Exact k-NN of point `i` by pixel windows; `false` when the k-d tree must answer instead.
/// On success the neighbours are in `top`, nearest first. `radius_hint` carries the previous
/// point's k-th neighbour distance (row-major neighbours have similar ones) and is updated.
fn window_search(
    i: usize,
    grid: &PixelGrid<'_>,
    cloud: &PixelCloud,
    top: &mut TopK,
    radius_hint: &mut Option<f64>,
) -> bool {
    let (w, h, k) = (grid.width, grid.height, grid.calib);
    let px = grid.pixels[i] as usize;
    let (row, col) = (px / w, px % w);
    let p = cloud.position(px);
    // Rows outside first_row..=last_row hold no points.
    let (row_lo, row_hi) = (cloud.first_row, cloud.last_row);

    let mut radius = match radius_hint.take() {
        Some(r) => r * HINT_MARGIN,
        None => {
            // Seed: the k-th distance within a growing square window.
            let mut half = INITIAL_RADIUS_PX;
            loop {
                top.reset(f64::INFINITY);
                let (c0, c1) = (col.saturating_sub(half), (col + half).min(w - 1));
                let (r0, r1) = (
                    row.saturating_sub(half).max(row_lo),
                    (row + half).min(row_hi),
                );
                for r in centre_out(row, r0, r1) {
                    cloud.scan_row(&p, r, c0, c1, px, top);
                }
                if top.is_full() {
                    break top.kth_distance();
                }
                half *= 2;
                if half > MAX_RADIUS_PX {
                    return false;
                }
            }
        }
    };
    for _ in 0..MAX_ROUNDS {
        // Inflated so that rounding in the distances cannot exclude a point at exactly `radius`.
        let r = radius * (1.0 + 1e-9);
        let rows = tangent_span(p[1] - k.b_y, p[2], r, k.f_v, k.c_v)
            .and_then(|s| clip_span(s, h))
            .map(|(a, b)| (a.max(row_lo), b.min(row_hi)));
        let cols = tangent_span(p[0] - k.b_x, p[2], r, k.f_u, k.c_u).and_then(|s| clip_span(s, w));
        let (Some((r0, r1)), Some((c0, c1))) = (rows, cols) else {
            return false;
        };
        let area = (r1 - r0 + 1) * (c1 - c0 + 1);
        if area > MAX_RECT_AREA_PX {
            return false;
        }
        top.reset(r * r);
        // Own row first: its points usually tighten the cut-off the most. Then the rows
        // alternately above and below. Once k candidates are held, the ball of the current
        // k-th distance bounds the rows and columns still worth scanning (exact: every point
        // of a pixel row or column outside its span is at least that far).
        let (mut lo, mut hi, mut cl, mut ch) = (r0, r1, c0, c1);
        let mut tightened_at = f64::INFINITY;
        let (mut above, mut below) = (row, row);
        let mut v = row;
        loop {
            cloud.scan_row(&p, v, cl, ch, px, top);
            if top.is_full() && top.threshold() < tightened_at {
                tightened_at = top.threshold();
                let rt = tightened_at.sqrt() * (1.0 + 1e-9);
                if let Some((a, b)) =
                    tangent_span(p[1] - k.b_y, p[2], rt, k.f_v, k.c_v).and_then(|s| clip_span(s, h))
                {
                    (lo, hi) = (lo.max(a), hi.min(b));
                }
                if let Some((a, b)) =
                    tangent_span(p[0] - k.b_x, p[2], rt, k.f_u, k.c_u).and_then(|s| clip_span(s, w))
                {
                    (cl, ch) = (cl.max(a), ch.min(b));
                }
            }
            let up = above.checked_sub(1).filter(|&u| u >= lo);
            let down = Some(below + 1).filter(|&d| d <= hi);
            v = match (up, down) {
                (Some(u), Some(d)) if row - u <= d - row => u,
                (_, Some(d)) => d,
                (Some(u), None) => u,
                (None, None) => break,
            };
            if v < row {
                above = v;
            } else {
                below = v;
            }
        }
        if top.is_full() {
            // Every point within r was scanned, and k of them were found. An isolated point's
            // large radius would be a poor guess for its neighbour: re-seed instead.
            *radius_hint = (area <= HINT_MAX_AREA_PX).then(|| top.kth_distance());
            return true;
        }
        // Points on a surface: their count grows with the radius squared.
        radius *= if top.len > 0 {
            ((top.k as f64 / top.len as f64).sqrt() * 1.1).min(2.0)
        } else {
            2.0
        };
    }
    false
}

/// `centre`, then alternately the rows above and below it, within `first..=last`.
fn centre_out(centre: usize, first: usize, last: usize) -> impl Iterator<Item = usize> {
    let reach = (centre - first).max(last - centre);
    std::iter::once(centre).chain((1..=reach).flat_map(move |d| {
        let above = centre.checked_sub(d).filter(|&r| r >= first);
        let below = Some(centre + d).filter(|&r| r <= last);
        above.into_iter().chain(below)
    }))
}

/// Pixel coordinates along one image axis (focal length `f`, principal point `c`) covered by a
/// ball of radius `r` whose centre is `lateral` off the optical axis at `depth`.
///
/// That axis's pixel lines are planes through a line through the camera centre; the ball spans
/// the angles φ ± δ about it with tan φ = lateral/depth and sin δ = r/ρ (ρ: the centre's
/// distance from the line), i.e. the pixels c + f·tan(φ ± δ). `None` if the ball reaches behind
/// the camera.
fn tangent_span(lateral: f64, depth: f64, r: f64, f: f64, c: f64) -> Option<(f64, f64)> {
    let rho2 = lateral * lateral + depth * depth;
    if !(depth > 0.0 && r * r < rho2) {
        return None;
    }
    let tan_phi = lateral / depth;
    let tan_delta = r / (rho2 - r * r).sqrt();
    // tan(φ ∓ δ) = (tan φ ∓ tan δ) / (1 ± tan φ tan δ); the denominators stay positive while
    // φ ∓ δ is within ±90°.
    let (lo_den, hi_den) = (1.0 + tan_phi * tan_delta, 1.0 - tan_phi * tan_delta);
    if !(lo_den > 0.0 && hi_den > 0.0) {
        return None;
    }
    let a = c + f * (tan_phi - tan_delta) / lo_den;
    let b = c + f * (tan_phi + tan_delta) / hi_den;
    Some((a.min(b) - PIXEL_TOLERANCE, a.max(b) + PIXEL_TOLERANCE))
}

/// The integer pixels of `[lo, hi]` within `0..n`; `None` if there are none.
fn clip_span((lo, hi): (f64, f64), n: usize) -> Option<(usize, usize)> {
    let max = (n - 1) as f64;
    if !(lo.is_finite() && hi.is_finite()) || hi < 0.0 || lo > max {
        return None;
    }
    // Casting truncates toward zero, which is floor for these non-negative values.
    let first = lo.max(0.0);
    let first = first as usize + usize::from(first > (first as usize) as f64);
    let last = hi.min(max) as usize;
    (first <= last).then_some((first, last))
}

#[cfg(test)]
#[inline]
fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

/// Exact k-NN of point `i` from the k-d tree (k+1 nearest, self removed).
fn tree_search(
    tree: &ImmutableKdTree<f64, u32, 3, 32>,
    positions: &[[f64; 3]],
    i: usize,
    out: &mut [u32],
) {
    let k = out.len();
    let query_n = NonZeroUsize::new(k + 1).unwrap_or(NonZeroUsize::MIN);
    let found = tree.nearest_n::<SquaredEuclidean>(&positions[i], query_n);
    // With exact duplicates the reference may keep the point itself; we always drop it.
    let skip = found
        .iter()
        .position(|nn| nn.item as usize == i)
        .unwrap_or(0);
    let kept = found
        .iter()
        .enumerate()
        .filter(|&(j, _)| j != skip)
        .map(|(_, nn)| nn.item);
    for (slot, item) in out.iter_mut().zip(kept) {
        *slot = item;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(positions: &[[f64; 3]], i: usize, k: usize) -> Vec<u32> {
        let mut d: Vec<(f64, u32)> = positions
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(j, p)| (dist2(p, &positions[i]), j as u32))
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut v: Vec<u32> = d[..k].iter().map(|x| x.1).collect();
        v.sort_unstable();
        v
    }

    fn calib() -> GdcCalib {
        GdcCalib {
            f_u: 300.0,
            f_v: 280.0,
            c_u: 40.0,
            c_v: 20.0,
            b_x: -0.06,
            b_y: 0.001,
        }
    }

    /// A lifted 40×80 image: a ground plane, a near box with a blurred edge, a far wall, some
    /// pixels missing — the kinds of structure (grazing angles, depth jumps) the search must get
    /// right.
    fn scene() -> (Vec<[f64; 3]>, Vec<u32>, usize, usize) {
        let (w, h) = (80usize, 40usize);
        let k = calib();
        let mut s = 12345u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut positions, mut pixels) = (Vec::new(), Vec::new());
        for r in 0..h {
            for c in 0..w {
                let noise = rnd();
                if noise < 0.1 {
                    continue; // holes, like pixels outside the band or the subsample mask
                }
                let ground = if r as f64 > k.c_v + 1.0 {
                    1.65 * k.f_v / (r as f64 - k.c_v)
                } else {
                    f64::INFINITY
                };
                let object = if (30..50).contains(&c) {
                    6.0 + 0.1 * (c as f64 - 30.0)
                } else {
                    25.0
                };
                let d = ground.min(object) * (1.0 + 0.01 * (noise - 0.5));
                positions.push(k.lift(r, c, d));
                pixels.push((r * w + c) as u32);
            }
        }
        (positions, pixels, w, h)
    }

    #[test]
    fn window_search_matches_brute_force() {
        let (positions, pixels, w, h) = scene();
        let k = calib();
        let grid = PixelGrid {
            width: w,
            height: h,
            pixels: &pixels,
            calib: &k,
        };
        for kk in [1, 10] {
            let nb = knn_graph(&positions, &grid, kk);
            for i in 0..positions.len() {
                let row = &nb[i * kk..(i + 1) * kk];
                assert!(!row.contains(&(i as u32)));
                let ds: Vec<f64> = row
                    .iter()
                    .map(|&j| dist2(&positions[i], &positions[j as usize]))
                    .collect();
                assert!(
                    ds.windows(2).all(|p| p[0] <= p[1]),
                    "not nearest-first at {i}"
                );
                let mut got = row.to_vec();
                got.sort_unstable();
                assert_eq!(got, brute_force(&positions, i, kk), "point {i}, k {kk}");
            }
        }
    }

    #[test]
    fn tree_fallback_handles_isolated_points() {
        // Points ~100 px apart: windows stay empty, so the k-d tree answers.
        let k = calib();
        let (w, h) = (400usize, 300usize);
        let mut pixels = Vec::new();
        let mut positions = Vec::new();
        for i in 0..15usize {
            let (r, c) = ((i * 97) % h, (i * 131) % w);
            pixels.push((r * w + c) as u32);
            positions.push(k.lift(r, c, 5.0 + i as f64));
        }
        let grid = PixelGrid {
            width: w,
            height: h,
            pixels: &pixels,
            calib: &k,
        };
        let kk = 3;
        let nb = knn_graph(&positions, &grid, kk);
        for i in 0..positions.len() {
            let mut got = nb[i * kk..(i + 1) * kk].to_vec();
            assert!(!got.contains(&(i as u32)), "self in row {i}");
            got.sort_unstable();
            assert_eq!(got, brute_force(&positions, i, kk), "point {i}");
        }
    }

    #[test]
    fn tree_search_drops_the_point_itself_among_duplicates() {
        // Lifted pixels never coincide (distinct rays, z > 1), but the tree path must not
        // depend on that.
        let positions = vec![
            [0.0, 0.0, 5.0],
            [0.0, 0.0, 5.0],
            [0.0, 0.1, 5.0],
            [0.3, 0.0, 5.0],
        ];
        let tree = ImmutableKdTree::<f64, u32, 3, 32>::new_from_slice(&positions);
        for i in 0..2 {
            let mut out = [0u32; 2];
            tree_search(&tree, &positions, i, &mut out);
            assert_eq!(out, [1 - i as u32, 2]);
        }
    }

    #[test]
    fn survives_a_noise_free_wall() {
        // Every z equal: exact distance ties everywhere; sets must still be k distinct others.
        let k = calib();
        let (w, h) = (60usize, 30usize);
        let pixels: Vec<u32> = (0..(w * h) as u32).collect();
        let positions: Vec<[f64; 3]> = (0..w * h).map(|i| k.lift(i / w, i % w, 20.0)).collect();
        let grid = PixelGrid {
            width: w,
            height: h,
            pixels: &pixels,
            calib: &k,
        };
        let kk = 10;
        let nb = knn_graph(&positions, &grid, kk);
        for (i, row) in nb.chunks_exact(kk).enumerate() {
            assert!(!row.contains(&(i as u32)), "self in row {i}");
            let mut r = row.to_vec();
            r.sort_unstable();
            r.dedup();
            assert_eq!(r.len(), kk, "duplicate neighbours in row {i}");
            let worst = row
                .iter()
                .map(|&j| dist2(&positions[i], &positions[j as usize]))
                .fold(0.0, f64::max);
            let truth = brute_force(&positions, i, kk);
            let truth_worst = truth
                .iter()
                .map(|&j| dist2(&positions[i], &positions[j as usize]))
                .fold(0.0, f64::max);
            assert_eq!(worst, truth_worst, "k-th distance of row {i}");
        }
    }
}
