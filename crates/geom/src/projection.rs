//! Projection of a velodyne scan into a camera image: a sparse depth map.
//!
//! The projection matrix is the 3×4 `image_from_velo = P_rect_0X · R_rect_00 · [R|T]` that
//! `fd_kitti::Calibration::image_from_velo` builds (velodyne metres → homogeneous pixels). A point
//! `X = (x, y, z, 1)` maps to `(u', v', w) = image_from_velo · X` and to the image position
//! `(u, v) = (u'/w, v'/w)`.
//!
//! # Pixel conventions
//!
//! - [`PixelConvention::KittiDevkit`] (**the default**): `col = round(u) − 1`, `row = round(v) − 1`
//!   with round-half-to-even. This is the rule of the KITTI MATLAB devkit that monodepth2's
//!   `generate_depth_map` and FusionDepth copy; it treats `(u, v)` as 1-based, so pixel `(r, c)`
//!   has its centre at `(u, v) = (c + 1, r + 1)`. It is the default because the official
//!   checkpoints were trained on it and the official `gt_depths.npz` and every published number
//!   use it; changing it shifts all LiDAR pixels by one row and one column.
//! - [`PixelConvention::Centered`]: `col = round(u)`, `row = round(v)`, no `−1`. Geometrically
//!   correct for `P_rect` (0-based pixel centres): pixel `(r, c)` has its centre at
//!   `(u, v) = (c, r)`, so a point on the optical axis lands on `(cy, cx)`.
//!
//! # Rules shared with the official code
//!
//! - Only points with velodyne `x ≥ 0` are projected (the official pre-filter).
//! - Depth is [`DepthKind::CameraZ`] (`w`, camera z plus the ~2.7 mm `P[2,3]` term) or
//!   [`DepthKind::VeloX`] (velodyne x, what the evaluation ground truth stores).
//! - Only pixels with `0 ≤ col < width`, `0 ≤ row < height` are kept; pass the size of `S_rect_02`
//!   for parity, as monodepth2 does even for camera 3.
//! - Several points in one pixel: the smallest depth (the nearest point) is kept. monodepth2
//!   detects duplicates with an off-by-one linear index (pixel `(r, W−1)` aliases `(r+1, 0)`); that
//!   quirk is not reproduced (the reference fixtures, incl. camera 3's 26 collisions, do not
//!   depend on it).
//! - Non-positive depths are dropped. Deviation from the official code, for degenerate points only:
//!   points behind the camera (`w ≤ 0`, velodyne `0 ≤ x ≲ 0.27 m`) are dropped in both depth modes;
//!   the official code mirrors them through the projection centre and, for `VeloX`, keeps them.
//!
//! The arithmetic follows numpy's: the scan's `f32` coordinates are widened to `f64`,
//! `image_from_velo · X` is summed in the order `((m0·x + m1·y) + m2·z) + m3` with fused
//! multiply-adds (what OpenBLAS's `dgemm` does), then `u'/w`, `v'/w` in `f64`. With the matrix
//! from [`compose_image_from_velo`] every depth of the reference fixtures is bit-exact.

use crate::{DepthMap, GeomError, ImageSize, PointCloud};
use nalgebra::{Matrix3x4, Matrix4};
use serde::{Deserialize, Serialize};

/// Which depth a projected LiDAR pixel stores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum DepthKind {
    /// The projected `w` (≈ rectified camera z, incl. the `P[2,3]` term): monodepth2's
    /// `vel_depth=False`, used for FusionDepth's 4-beam network input and loss target.
    #[default]
    CameraZ,
    /// The velodyne x coordinate: monodepth2's `vel_depth=True`, used for the evaluation GT
    /// (`gt_depths.npz`, `4beam.npz`) and the GDC LiDAR input.
    VeloX,
}

/// How a continuous image position becomes a pixel index (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum PixelConvention {
    /// `round_half_even(u) − 1`: the KITTI devkit / monodepth2 / FusionDepth rule (default).
    #[default]
    KittiDevkit,
    /// `round_half_even(u)`: pixel `(r, c)` is centred on `(u, v) = (c, r)`.
    Centered,
}

/// Options of [`project_velodyne`]; the default is the official `(CameraZ, KittiDevkit)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct ProjectionOptions {
    /// Which depth to store.
    pub depth: DepthKind,
    /// How positions become pixel indices.
    pub pixel: PixelConvention,
}

/// One pixel of a sparse depth map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectedPixel {
    /// Row (0-based, down).
    pub row: usize,
    /// Column (0-based, right).
    pub col: usize,
    /// Depth in metres (`f64`, as the official `generate_depth_map` returns it).
    pub depth: f64,
}

/// A sparse depth map: at most one entry per pixel, in row-major order, all inside `size`,
/// all depths `> 0` (metres unless the producer says otherwise).
#[derive(Debug, Clone, PartialEq)]
pub struct SparseDepth {
    /// Size of the dense map these pixels belong to.
    pub size: ImageSize,
    /// The pixels holding a depth, row-major, unique.
    pub pixels: Vec<ProjectedPixel>,
}

impl SparseDepth {
    /// An empty map of `size`.
    pub fn empty(size: ImageSize) -> Self {
        Self {
            size,
            pixels: Vec::new(),
        }
    }

    /// The positive pixels of a dense map, widened to `f64`.
    pub fn from_depth_map(map: &DepthMap) -> Self {
        let w = map.width();
        let pixels = map
            .as_slice()
            .iter()
            .enumerate()
            .filter(|(_, &d)| d > 0.0)
            .map(|(i, &d)| ProjectedPixel {
                row: i / w,
                col: i % w,
                depth: f64::from(d),
            })
            .collect();
        Self {
            size: map.size(),
            pixels,
        }
    }

    /// Number of pixels holding a depth.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// True when no pixel holds a depth.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Row-major flat index of every pixel (`row · width + col`), in order.
    pub fn flat_indices(&self) -> Vec<usize> {
        self.pixels
            .iter()
            .map(|p| p.row * self.size.width + p.col)
            .collect()
    }

    /// The dense `f32` map (same unit as the depths; 0 where empty). Pixels outside `size`
    /// (only possible if the public fields were edited by hand) are skipped.
    pub fn to_depth_map(&self) -> DepthMap {
        self.dense_with(|d| d as f32)
    }

    /// The dense map in metres/100, computed as the official code does it
    /// (`map.astype(float32) / 100` — an `f32` division, not a multiplication by 0.01).
    pub fn to_depth_map_div100(&self) -> DepthMap {
        self.dense_with(|d| d as f32 / 100.0)
    }

    fn dense_with(&self, f: impl Fn(f64) -> f32) -> DepthMap {
        let mut map = DepthMap::zeros(self.size);
        let (w, h) = (self.size.width, self.size.height);
        let data = map.as_mut_slice();
        for p in &self.pixels {
            if p.row < h && p.col < w {
                data[p.row * w + p.col] = f(p.depth);
            }
        }
        map
    }

    /// The map mirrored left-right (column `c` becomes `width − 1 − c`), still row-major.
    pub fn flipped_lr(&self) -> Self {
        let w = self.size.width;
        let mut pixels = Vec::with_capacity(self.pixels.len());
        let mut start = 0;
        while start < self.pixels.len() {
            let row = self.pixels[start].row;
            let end = start
                + self.pixels[start..]
                    .iter()
                    .take_while(|p| p.row == row)
                    .count();
            pixels.extend(
                self.pixels[start..end]
                    .iter()
                    .rev()
                    .map(|p| ProjectedPixel {
                        row: p.row,
                        col: w - 1 - p.col,
                        depth: p.depth,
                    }),
            );
            start = end;
        }
        Self {
            size: self.size,
            pixels,
        }
    }

    /// Builds a map from unsorted `(flat index, depth)` candidates, keeping per pixel the
    /// smallest (`keep_max == false`) or largest depth.
    pub(crate) fn from_candidates(
        size: ImageSize,
        mut candidates: Vec<(u32, f64)>,
        keep_max: bool,
    ) -> Self {
        // Depths are positive and finite, so their bit patterns order like the values.
        if keep_max {
            candidates.sort_unstable_by_key(|&(i, d)| (i, std::cmp::Reverse(d.to_bits())));
        } else {
            candidates.sort_unstable_by_key(|&(i, d)| (i, d.to_bits()));
        }
        candidates.dedup_by_key(|c| c.0);
        let w = size.width;
        let pixels = candidates
            .into_iter()
            .map(|(i, depth)| ProjectedPixel {
                row: i as usize / w,
                col: i as usize % w,
                depth,
            })
            .collect();
        Self { size, pixels }
    }
}

/// `p_rect · rect_from_cam0 · cam0_from_velo`, evaluated as monodepth2's
/// `np.dot(np.dot(P_rect, R_rect), Tr)` is: left product first, each entry a fused multiply-add
/// chain over the inner index in order (OpenBLAS `dgemm`). The result is bit-identical to the
/// official matrix, so projected depths match the official ones bit for bit; nalgebra's `*`
/// (separate multiply and add) differs in the last bit of some entries.
pub fn compose_image_from_velo(
    p_rect: &Matrix3x4<f64>,
    rect_from_cam0: &Matrix4<f64>,
    cam0_from_velo: &Matrix4<f64>,
) -> Matrix3x4<f64> {
    let product = |a: &Matrix3x4<f64>, b: &Matrix4<f64>| {
        Matrix3x4::from_fn(|i, j| {
            (1..4).fold(a[(i, 0)] * b[(0, j)], |acc, k| {
                a[(i, k)].mul_add(b[(k, j)], acc)
            })
        })
    };
    product(&product(p_rect, rect_from_cam0), cam0_from_velo)
}

/// Projects a velodyne scan into an image of `size` (see the module docs for the rules).
pub fn project_velodyne(
    cloud: &PointCloud,
    image_from_velo: &Matrix3x4<f64>,
    size: ImageSize,
    opts: &ProjectionOptions,
) -> SparseDepth {
    let candidates = project_candidates(cloud, image_from_velo, None, size, opts);
    SparseDepth::from_candidates(size, candidates, false)
}

/// Projects a velodyne scan straight into a resized image of `out_size`, where the native
/// image was stretched by `scale_u` horizontally and `scale_v` vertically (e.g. 640/1242 and
/// 192/375). Positions are mapped the way an image resize maps pixel centres (pixel edges map to
/// pixel edges): in 0-based centre coordinates `x_out = (x + 0.5)·s − 0.5`. The result is then
/// rounded with the chosen convention, so `scale = 1` reproduces [`project_velodyne`]. Nearest
/// depth wins on collisions. Fails when a scale is not finite and positive.
pub fn project_velodyne_scaled(
    cloud: &PointCloud,
    image_from_velo: &Matrix3x4<f64>,
    scale_u: f64,
    scale_v: f64,
    out_size: ImageSize,
    opts: &ProjectionOptions,
) -> Result<SparseDepth, GeomError> {
    for (name, s) in [("scale_u", scale_u), ("scale_v", scale_v)] {
        if !(s.is_finite() && s > 0.0) {
            return Err(GeomError::InvalidParameter(format!(
                "projection {name} must be finite and > 0, got {s}"
            )));
        }
    }
    let scale = (scale_u != 1.0 || scale_v != 1.0).then_some((scale_u, scale_v));
    let candidates = project_candidates(cloud, image_from_velo, scale, out_size, opts);
    Ok(SparseDepth::from_candidates(out_size, candidates, false))
}

/// `m[row] · (x, y, z, 1)` in numpy/OpenBLAS order: an FMA chain over the four columns.
#[inline]
fn row_dot(m: &Matrix3x4<f64>, row: usize, x: f64, y: f64, z: f64) -> f64 {
    let acc = m[(row, 0)] * x;
    let acc = m[(row, 1)].mul_add(y, acc);
    let acc = m[(row, 2)].mul_add(z, acc);
    acc + m[(row, 3)]
}

fn project_candidates(
    cloud: &PointCloud,
    m: &Matrix3x4<f64>,
    scale: Option<(f64, f64)>,
    size: ImageSize,
    opts: &ProjectionOptions,
) -> Vec<(u32, f64)> {
    let (w_px, h_px) = (size.width as f64, size.height as f64);
    // Index = round(position) − offset must land in [0, size).
    let offset = match opts.pixel {
        PixelConvention::KittiDevkit => 1.0,
        PixelConvention::Centered => 0.0,
    };
    let mut out = Vec::with_capacity(cloud.len() / 2);
    if size.area() == 0 || size.area() > u32::MAX as usize {
        return out;
    }
    for p in &cloud.points {
        if p[0].is_nan() || p[0] < 0.0 {
            continue;
        }
        let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let w = row_dot(m, 2, x, y, z);
        if w.is_nan() || w <= 0.0 {
            continue;
        }
        let depth = match opts.depth {
            DepthKind::CameraZ => w,
            DepthKind::VeloX => x,
        };
        if !(depth > 0.0 && depth.is_finite()) {
            continue;
        }
        let mut u = row_dot(m, 0, x, y, z) / w;
        let mut v = row_dot(m, 1, x, y, z) / w;
        if let Some((su, sv)) = scale {
            // Resize maps pixel edges to edges; the devkit's 1-based centres sit at +1.
            let half = 0.5 - offset;
            u = (u + half) * su - half;
            v = (v + half) * sv - half;
        }
        let col = u.round_ties_even() - offset;
        let row = v.round_ties_even() - offset;
        // NaN fails these comparisons too.
        if !(col >= 0.0 && col < w_px && row >= 0.0 && row < h_px) {
            continue;
        }
        let idx = row as usize * size.width + col as usize;
        out.push((idx as u32, depth));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pinhole camera looking along velodyne +x: u = cx + f·(−y)/x, v = cy + f·(−z)/x, w = x.
    fn camera(f: f64, cx: f64, cy: f64) -> Matrix3x4<f64> {
        Matrix3x4::new(
            cx, -f, 0.0, 0.0, //
            cy, 0.0, -f, 0.0, //
            1.0, 0.0, 0.0, 0.0,
        )
    }

    const SIZE: ImageSize = ImageSize::new(20, 10);

    #[test]
    fn optical_axis_lands_on_principal_point_per_convention() {
        let m = camera(10.0, 7.0, 4.0);
        let cloud = PointCloud::new(vec![[5.0, 0.0, 0.0, 0.3]]);
        let centred = ProjectionOptions {
            depth: DepthKind::CameraZ,
            pixel: PixelConvention::Centered,
        };
        let s = project_velodyne(&cloud, &m, SIZE, &centred);
        assert_eq!(s.pixels.len(), 1);
        assert_eq!((s.pixels[0].row, s.pixels[0].col), (4, 7));
        assert_eq!(s.pixels[0].depth, 5.0);
        let devkit = project_velodyne(&cloud, &m, SIZE, &ProjectionOptions::default());
        assert_eq!((devkit.pixels[0].row, devkit.pixels[0].col), (3, 6));
    }

    #[test]
    fn rounding_is_half_to_even_then_minus_one() {
        let m = camera(10.0, 0.0, 0.0);
        // u = −10·y/x, v = −10·z/x: u = 2.5 → round 2 → col 1; u = 3.5 → 4 → col 3;
        // v = 1.25 → 1 → row 0.
        let cloud = PointCloud::new(vec![[4.0, -1.0, -0.5, 0.0], [20.0, -7.0, -2.5, 0.0]]);
        let s = project_velodyne(&cloud, &m, SIZE, &ProjectionOptions::default());
        let cols: Vec<usize> = s.pixels.iter().map(|p| p.col).collect();
        assert_eq!(cols, vec![1, 3]);
        assert!(s.pixels.iter().all(|p| p.row == 0), "{s:?}");
    }

    #[test]
    fn collisions_keep_nearest_and_velo_x_depth() {
        let m = camera(10.0, 7.0, 4.0);
        let cloud = PointCloud::new(vec![
            [8.0, 0.0, 0.0, 0.0],
            [3.0, 0.0, 0.0, 0.0],
            [6.0, 0.0, 0.0, 0.0],
            [-3.0, 0.0, 0.0, 0.0], // behind: x < 0 is never projected
            [f32::NAN, 0.0, 0.0, 0.0],
            [5.0, -100.0, 0.0, 0.0], // outside the image
        ]);
        for depth in [DepthKind::CameraZ, DepthKind::VeloX] {
            let opts = ProjectionOptions {
                depth,
                pixel: PixelConvention::Centered,
            };
            let s = project_velodyne(&cloud, &m, SIZE, &opts);
            assert_eq!(s.pixels.len(), 1, "{s:?}");
            assert_eq!(s.pixels[0].depth, 3.0);
        }
        // VeloX differs from w once the camera sits behind the velodyne.
        let mut shifted = m;
        shifted[(2, 3)] = 0.5;
        let opts = ProjectionOptions {
            depth: DepthKind::VeloX,
            pixel: PixelConvention::Centered,
        };
        let s = project_velodyne(
            &PointCloud::new(vec![[4.0, 0.0, 0.0, 0.0]]),
            &shifted,
            SIZE,
            &opts,
        );
        assert_eq!(s.pixels[0].depth, 4.0);
    }

    #[test]
    fn output_is_row_major_and_dense_round_trips() {
        let m = camera(10.0, 7.0, 4.0);
        let cloud = PointCloud::new(vec![
            [10.0, -5.0, -3.0, 0.0],
            [10.0, 5.0, 3.0, 0.0],
            [10.0, 0.0, -3.0, 0.0],
        ]);
        let opts = ProjectionOptions {
            depth: DepthKind::CameraZ,
            pixel: PixelConvention::Centered,
        };
        let s = project_velodyne(&cloud, &m, SIZE, &opts);
        let idx = s.flat_indices();
        assert!(idx.windows(2).all(|w| w[0] < w[1]), "{idx:?}");
        assert_eq!(idx.len(), 3);
        let dense = s.to_depth_map();
        assert_eq!(dense.count_valid(), 3);
        assert_eq!(SparseDepth::from_depth_map(&dense), s);
        let flipped = s.flipped_lr();
        assert_eq!(flipped.to_depth_map(), dense.flipped_lr());
        assert_eq!(flipped.flipped_lr(), s);
    }

    #[test]
    fn composed_matrix_equals_the_plain_product_up_to_rounding() {
        let p = camera(721.5, 609.6, 172.9);
        let mut r = Matrix4::identity();
        r[(0, 1)] = 9.8e-3;
        r[(1, 0)] = -9.9e-3;
        let mut t = Matrix4::new(
            7.5e-3, -1.0, -6.2e-4, -4.1e-3, //
            1.5e-2, 7.3e-4, -1.0, -7.6e-2, //
            1.0, 7.5e-3, 1.5e-2, -2.7e-1, //
            0.0, 0.0, 0.0, 1.0,
        );
        t[(2, 3)] = -0.2717806;
        let ours = compose_image_from_velo(&p, &r, &t);
        let plain = p * r * t;
        let scale = plain.abs().max();
        assert!(
            (ours - plain).abs().max() <= 1e-14 * scale,
            "{ours} vs {plain}"
        );
        assert_eq!(
            compose_image_from_velo(&p, &Matrix4::identity(), &Matrix4::identity()),
            p
        );
    }

    #[test]
    fn scaled_projection_maps_pixel_edges_to_edges() {
        let m = camera(10.0, 7.0, 4.0);
        let cloud = PointCloud::new(vec![[5.0, 0.0, 0.0, 0.0], [5.0, 2.0, 1.0, 0.0]]);
        let opts = ProjectionOptions {
            depth: DepthKind::CameraZ,
            pixel: PixelConvention::Centered,
        };
        let unscaled = project_velodyne(&cloud, &m, SIZE, &opts);
        let same = project_velodyne_scaled(&cloud, &m, 1.0, 1.0, SIZE, &opts).unwrap();
        assert_eq!(same, unscaled);
        // Halving: centre x = 7 → (7.5)·0.5 − 0.5 = 3.25 → 3; y = 4 → 1.75 → 2.
        let half = ImageSize::new(10, 5);
        let s = project_velodyne_scaled(&cloud, &m, 0.5, 0.5, half, &opts).unwrap();
        assert!(s.pixels.iter().any(|p| (p.row, p.col) == (2, 3)), "{s:?}");
        // Devkit: (u − 0.5)·s + 0.5 = 3.75 → 4, −1 → 3; v: 2.25 → 2, −1 → 1.
        let d = project_velodyne_scaled(&cloud, &m, 0.5, 0.5, half, &Default::default()).unwrap();
        assert!(d.pixels.iter().any(|p| (p.row, p.col) == (1, 3)), "{d:?}");
        assert!(project_velodyne_scaled(&cloud, &m, 0.0, 1.0, half, &opts).is_err());
        assert!(project_velodyne_scaled(&cloud, &m, 1.0, f64::NAN, half, &opts).is_err());
    }
}
