//! Sparse-LiDAR simulation: the Pseudo-LiDAR++ / FusionDepth angular-grid beam sampler.
//!
//! A 64-beam velodyne scan becomes a few-beam scan by binning points on an elevation × azimuth
//! grid and keeping whole grid rows (an elevation-bin approximation of laser rings, not the true
//! laser id). The official rule, which this module reproduces bit for bit:
//!
//! 1. **Box filter** (velodyne frame, metres): `0 ≤ x < 120`, `−50 ≤ y < 50`, `−2.5 ≤ z < 1.5`.
//! 2. **Grid** of 64 rows × 1024 columns. With `d = |(x,y,z)|`, `r = |(x,y)|` (zeros replaced by
//!    1e−6), column `= trunc((45° − asin(y/r)) / (90°/1024))` and row
//!    `= trunc((2° − asin(z/d)) / 0.4°)`, both clipped to the grid (row `k` ≈ elevation
//!    `(2 − 0.4(k+1), 2 − 0.4k]` degrees; everything above +2° lands in row 0, azimuths beyond ±45°
//!    on the border columns). Each cell keeps the **last** point of the scan that falls into it.
//! 3. **Selection**: the cells of the selected rows, in the order the rows are given, each row by
//!    column `0..1024`; empty cells are skipped (so at most 1024 points per row). Or, for the
//!    random variant, every non-empty cell of all rows (row-major), each kept with probability
//!    `1.8·n / #non-empty` (the 1.8 compensates for about half of the points falling outside the
//!    camera's field of view).
//!
//! Numerics follow numpy 2 on the official `f32` scan: `d`, `r`, `y/r`, `z/d` and the arcsines
//! are `f32`; the angle offsets, the divisions by the bin widths and the truncation are `f64`.

use crate::{GeomError, PointCloud, VeloPoint};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// The official box filter: points outside it are dropped before binning (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SparsifyBox {
    /// `[min, max)` of velodyne x (forward).
    pub x_m: [f32; 2],
    /// `[min, max)` of velodyne y (left).
    pub y_m: [f32; 2],
    /// `[min, max)` of velodyne z (up).
    pub z_m: [f32; 2],
}

impl SparsifyBox {
    /// `0 ≤ x < 120`, `−50 ≤ y < 50`, `−2.5 ≤ z < 1.5`: the official values.
    pub const OFFICIAL: Self = Self {
        x_m: [0.0, 120.0],
        y_m: [-50.0, 50.0],
        z_m: [-2.5, 1.5],
    };

    /// True when the point lies inside the half-open box (false for NaN coordinates).
    #[inline]
    pub fn contains(&self, p: &VeloPoint) -> bool {
        p[0] >= self.x_m[0]
            && p[0] < self.x_m[1]
            && p[1] >= self.y_m[0]
            && p[1] < self.y_m[1]
            && p[2] >= self.z_m[0]
            && p[2] < self.z_m[1]
    }
}

impl Default for SparsifyBox {
    fn default() -> Self {
        Self::OFFICIAL
    }
}

/// The elevation × azimuth grid: `rows` bins of `0.4°·64/rows` from +2° down, `cols` bins of
/// `90°/cols` over azimuth ±45°.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct AngularGrid {
    /// Number of elevation bins (official: 64).
    pub rows: usize,
    /// Number of azimuth bins (official: 1024).
    pub cols: usize,
}

impl AngularGrid {
    /// 64 × 1024, the grid of `prepare_4beam_data_for_prediction.sh`.
    pub const OFFICIAL: Self = Self {
        rows: 64,
        cols: 1024,
    };

    /// The grid cell `(row, col)` of a point (no box filter applied here).
    pub fn cell(&self, p: &VeloPoint) -> GridCell {
        GridCell {
            row: self.row(p),
            col: self.col(p),
        }
    }

    /// The elevation bin of a point: `trunc((2° − asin(z/d)) / 0.4°)`, clipped.
    #[inline]
    pub fn row(&self, p: &VeloPoint) -> usize {
        let (x, y, z) = (p[0], p[1], p[2]);
        let mut d = (x * x + y * y + z * z).sqrt();
        if d == 0.0 {
            d = 1e-6;
        }
        let dtheta = (0.4 * 64.0 / self.rows as f64).to_radians();
        let theta = 2f64.to_radians() - f64::from((z / d).asin());
        clip_bin(theta / dtheta, self.rows)
    }

    /// The azimuth bin of a point: `trunc((45° − asin(y/r)) / (90°/cols))`, clipped.
    #[inline]
    pub fn col(&self, p: &VeloPoint) -> usize {
        let (x, y) = (p[0], p[1]);
        let mut r = (x * x + y * y).sqrt();
        if r == 0.0 {
            r = 1e-6;
        }
        let dphi = (90.0 / self.cols as f64).to_radians();
        let phi = 45f64.to_radians() - f64::from((y / r).asin());
        clip_bin(phi / dphi, self.cols)
    }
}

/// `as i64` truncates towards zero (saturating), like numpy's `astype(int)`; then clipped to
/// `0..n`.
#[inline]
fn clip_bin(v: f64, n: usize) -> usize {
    ((v as i64).max(0) as usize).min(n - 1)
}

impl Default for AngularGrid {
    fn default() -> Self {
        Self::OFFICIAL
    }
}

/// A cell of the [`AngularGrid`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GridCell {
    /// Elevation bin (0 = highest).
    pub row: usize,
    /// Azimuth bin (0 = leftmost, +45°).
    pub col: usize,
}

/// A set of grid rows to keep, in output order (no duplicates).
///
/// Serialised as a plain list of row numbers.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "Vec<usize>", into = "Vec<usize>")]
pub struct BeamRows(Cow<'static, [usize]>);

impl BeamRows {
    /// Rows 2, 7, 12, 16: the current official 4-beam set (default; commit c72bf5b, the released
    /// checkpoints).
    pub const FUSIONDEPTH: Self = Self(Cow::Borrowed(&[2, 7, 12, 16]));
    /// Rows 5, 7, 9, 11: the paper-time 4-beam set (Pseudo-LiDAR++ README).
    pub const PAPER: Self = Self(Cow::Borrowed(&[5, 7, 9, 11]));
    /// Row 9: the official 1-beam set.
    pub const ONE: Self = Self(Cow::Borrowed(&[9]));
    /// Rows 9, 11: the official 2-beam set.
    pub const TWO: Self = Self(Cow::Borrowed(&[9, 11]));
    /// Rows 7, 9, 11: the official 3-beam set.
    pub const THREE: Self = Self(Cow::Borrowed(&[7, 9, 11]));

    /// Any non-empty set of distinct rows, kept in the given order. Rows are checked against the
    /// grid when a [`BeamSampler`] is built.
    pub fn new(rows: Vec<usize>) -> Result<Self, GeomError> {
        if rows.is_empty() {
            return Err(GeomError::InvalidParameter(
                "beam rows: the row list is empty".into(),
            ));
        }
        for (i, r) in rows.iter().enumerate() {
            if rows[..i].contains(r) {
                return Err(GeomError::InvalidParameter(format!(
                    "beam rows: row {r} is listed twice in {rows:?}"
                )));
            }
        }
        Ok(Self(Cow::Owned(rows)))
    }

    /// The rows, in output order.
    pub fn rows(&self) -> &[usize] {
        &self.0
    }
}

impl Default for BeamRows {
    fn default() -> Self {
        Self::FUSIONDEPTH
    }
}

impl TryFrom<Vec<usize>> for BeamRows {
    type Error = GeomError;
    fn try_from(rows: Vec<usize>) -> Result<Self, GeomError> {
        Self::new(rows)
    }
}

impl From<BeamRows> for Vec<usize> {
    fn from(b: BeamRows) -> Self {
        b.0.into_owned()
    }
}

/// What a [`BeamSampler`] keeps.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum BeamSelection {
    /// Whole grid rows (`--line_spec`).
    Rows(BeamRows),
    /// About `points` points in the camera's view (`--random_sample n`): every non-empty cell of
    /// the whole grid is kept with probability `1.8·points / #non-empty`, drawn from a ChaCha8
    /// stream seeded with `seed` (the same scan and seed give the same output).
    Random {
        /// Target number of points (the official variants use 100 and 200).
        points: usize,
        /// Seed of the random stream.
        seed: u64,
    },
}

impl Default for BeamSelection {
    fn default() -> Self {
        Self::Rows(BeamRows::FUSIONDEPTH)
    }
}

/// A sampled scan with the grid cell of every kept point.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledScan {
    /// The kept points (x, y, z, reflectance), in output order.
    pub cloud: PointCloud,
    /// The grid cell of each kept point, same order.
    pub cells: Vec<GridCell>,
}

/// Turns a dense scan into a sparse one (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BeamSampler {
    grid: AngularGrid,
    filter: SparsifyBox,
    selection: BeamSelection,
}

impl BeamSampler {
    /// A sampler on the official grid and box filter; fails when a row is outside the grid.
    pub fn new(selection: BeamSelection) -> Result<Self, GeomError> {
        Self::with_grid(selection, AngularGrid::OFFICIAL, SparsifyBox::OFFICIAL)
    }

    /// A sampler on any grid and box; fails on an empty grid or a row outside it.
    pub fn with_grid(
        selection: BeamSelection,
        grid: AngularGrid,
        filter: SparsifyBox,
    ) -> Result<Self, GeomError> {
        if grid.rows == 0
            || grid.cols == 0
            || grid.rows.saturating_mul(grid.cols) > u32::MAX as usize
        {
            return Err(GeomError::InvalidParameter(format!(
                "angular grid {}×{} (rows×cols) is empty or too large",
                grid.rows, grid.cols
            )));
        }
        if let BeamSelection::Rows(rows) = &selection {
            if let Some(r) = rows.rows().iter().find(|&&r| r >= grid.rows) {
                return Err(GeomError::InvalidParameter(format!(
                    "beam row {r} is outside the {}-row angular grid",
                    grid.rows
                )));
            }
        }
        Ok(Self {
            grid,
            filter,
            selection,
        })
    }

    /// The selection this sampler applies.
    pub fn selection(&self) -> &BeamSelection {
        &self.selection
    }

    /// The grid it bins on.
    pub fn grid(&self) -> AngularGrid {
        self.grid
    }

    /// The sparse scan (reflectance kept), in output order.
    pub fn sample(&self, cloud: &PointCloud) -> PointCloud {
        self.sample_with_cells(cloud).cloud
    }

    /// The sparse scan together with each point's grid cell.
    pub fn sample_with_cells(&self, cloud: &PointCloud) -> SampledScan {
        let cols = self.grid.cols;
        // Point index + 1 of the last writer of each cell; 0 = empty.
        let mut owner = vec![0u32; self.grid.rows * cols];
        // With a row selection only the kept rows' cells matter: the azimuth (a second arcsine)
        // is computed for their points only. The cells of kept rows are the same either way.
        let wanted: Option<Vec<bool>> = match &self.selection {
            BeamSelection::Rows(rows) => {
                let mut w = vec![false; self.grid.rows];
                for &r in rows.rows() {
                    if let Some(slot) = w.get_mut(r) {
                        *slot = true;
                    }
                }
                Some(w)
            }
            BeamSelection::Random { .. } => None,
        };
        for (i, p) in cloud.points.iter().enumerate() {
            if self.filter.contains(p) {
                let row = self.grid.row(p);
                if wanted.as_ref().is_some_and(|w| !w[row]) {
                    continue;
                }
                owner[row * cols + self.grid.col(p)] = i as u32 + 1;
            }
        }
        let mut out = SampledScan {
            cloud: PointCloud::default(),
            cells: Vec::new(),
        };
        let keep = |out: &mut SampledScan, row: usize, col: usize, slot: u32| {
            out.cloud.points.push(cloud.points[slot as usize - 1]);
            out.cells.push(GridCell { row, col });
        };
        match &self.selection {
            BeamSelection::Rows(rows) => {
                for &row in rows.rows() {
                    for col in 0..cols {
                        let slot = owner[row * cols + col];
                        if slot != 0 {
                            keep(&mut out, row, col, slot);
                        }
                    }
                }
            }
            BeamSelection::Random { points, seed } => {
                let occupied = owner.iter().filter(|&&s| s != 0).count();
                if occupied == 0 {
                    return out;
                }
                let p_keep = 1.8 * *points as f64 / occupied as f64;
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(*seed);
                for (i, &slot) in owner.iter().enumerate() {
                    if slot != 0 && rng.gen::<f64>() < p_keep {
                        keep(&mut out, i / cols, i % cols, slot);
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point at range `range_m` with the given elevation and azimuth (degrees; +azimuth = left).
    fn at(elev_deg: f64, azim_deg: f64, range_m: f64, tag: f32) -> VeloPoint {
        let (e, a) = (elev_deg.to_radians(), azim_deg.to_radians());
        [
            (range_m * e.cos() * a.cos()) as f32,
            (range_m * e.cos() * a.sin()) as f32,
            (range_m * e.sin()) as f32,
            tag,
        ]
    }

    #[test]
    fn cells_follow_the_bin_rule() {
        let g = AngularGrid::OFFICIAL;
        // Bin centres: row k covers elevation (2 − 0.4(k+1), 2 − 0.4k].
        assert_eq!(g.cell(&at(1.0, 0.0, 20.0, 0.0)).row, 2);
        assert_eq!(g.cell(&at(-1.0, 0.0, 20.0, 0.0)).row, 7);
        assert_eq!(g.cell(&at(5.0, 0.0, 20.0, 0.0)).row, 0); // above +2°: clipped
        assert_eq!(g.cell(&at(-40.0, 0.0, 2.0, 0.0)).row, 63);
        // Azimuth +45° (left) is column 0, straight ahead the middle, −45° the right edge.
        assert_eq!(g.cell(&at(0.0, -0.05, 20.0, 0.0)).col, 512);
        assert_eq!(g.cell(&at(0.0, 60.0, 20.0, 0.0)).col, 0);
        assert_eq!(g.cell(&at(0.0, -60.0, 20.0, 0.0)).col, 1023);
        assert_eq!(g.cell(&at(0.0, 44.95, 20.0, 0.0)).col, 0);
        assert_eq!(g.cell(&at(0.0, 44.85, 20.0, 0.0)).col, 1);
    }

    #[test]
    fn rows_select_last_writer_in_row_then_column_order() {
        let cloud = PointCloud::new(vec![
            at(-1.0, -10.0, 20.0, 1.0), // row 7, right
            at(1.0, 10.0, 20.0, 2.0),   // row 2, left
            at(-1.0, 10.0, 20.0, 3.0),  // row 7, left
            at(-1.0, -10.0, 25.0, 4.0), // row 7, right again: replaces tag 1
            at(-3.0, 0.0, 20.0, 5.0),   // row 12, not selected
            at(1.0, 0.0, 130.0, 6.0),   // outside the box (x ≥ 120)
        ]);
        let rows = BeamRows::new(vec![7, 2]).unwrap();
        let s = BeamSampler::new(BeamSelection::Rows(rows))
            .unwrap()
            .sample_with_cells(&cloud);
        let tags: Vec<f32> = s.cloud.points.iter().map(|p| p[3]).collect();
        assert_eq!(tags, vec![3.0, 4.0, 2.0]);
        assert_eq!(
            s.cells.iter().map(|c| c.row).collect::<Vec<_>>(),
            vec![7, 7, 2]
        );
        assert!(s.cells[0].col < s.cells[1].col);
    }

    #[test]
    fn named_sets_and_validation() {
        assert_eq!(BeamRows::default().rows(), &[2, 7, 12, 16]);
        assert_eq!(BeamRows::PAPER.rows(), &[5, 7, 9, 11]);
        assert_eq!(BeamRows::THREE.rows(), &[7, 9, 11]);
        assert!(BeamRows::new(vec![]).is_err());
        assert!(BeamRows::new(vec![3, 3]).is_err());
        let e = BeamSampler::new(BeamSelection::Rows(BeamRows::new(vec![64]).unwrap()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("row 64"), "{e}");
        let bad = AngularGrid { rows: 0, cols: 8 };
        assert!(
            BeamSampler::with_grid(BeamSelection::default(), bad, SparsifyBox::OFFICIAL).is_err()
        );
    }

    #[test]
    fn random_selection_is_seeded_and_near_target() {
        // 1 point in each of 64×200 cells, all in front.
        let mut pts = Vec::new();
        for row in 0..64 {
            for col in 0..200 {
                let elev = 2.0 - 0.4 * row as f64 - 0.2;
                let azim = 40.0 - 0.4 * col as f64;
                pts.push(at(elev, azim, 10.0, 0.0));
            }
        }
        let cloud = PointCloud::new(pts);
        let sample = |seed| {
            BeamSampler::new(BeamSelection::Random { points: 500, seed })
                .unwrap()
                .sample_with_cells(&cloud)
        };
        let a = sample(7);
        assert_eq!(a, sample(7));
        assert_ne!(a.cloud, sample(8).cloud);
        // Expected 1.8·500 = 900 of the occupied cells; binomial sd ≈ 29.
        let n = a.cloud.len();
        assert!((750..1050).contains(&n), "{n}");
        assert!(a.cells.windows(2).all(|w| w[0] < w[1]));
        // A probability above 1 keeps every occupied cell.
        let all = BeamSampler::new(BeamSelection::Random {
            points: 1_000_000,
            seed: 1,
        })
        .unwrap()
        .sample(&cloud);
        let occupied = BeamSampler::new(BeamSelection::Rows(
            BeamRows::new((0..64).collect()).unwrap(),
        ))
        .unwrap()
        .sample(&cloud);
        assert_eq!(all.len(), occupied.len());
    }

    #[test]
    fn beam_rows_serde_is_a_list() {
        let json = serde_json::to_string(&BeamRows::FUSIONDEPTH).unwrap();
        assert_eq!(json, "[2,7,12,16]");
        let back: BeamRows = serde_json::from_str("[9,11]").unwrap();
        assert_eq!(back, BeamRows::TWO);
        assert!(serde_json::from_str::<BeamRows>("[1,1]").is_err());
    }
}
