//! The Pseudo Dense Representation (PDR): the 2-channel encoder input FusionDepth builds from the
//! sparse LiDAR map (channel 0 = expanded depth in metres/100, channel 1 = confidence).
//!
//! Each LiDAR pixel ("centre") proposes its depth to the pixels of a neighbourhood with a
//! confidence that falls with distance. Every output pixel keeps the **highest** confidence it was
//! offered and the **mean** of the depths offered at that confidence; uncovered pixels stay
//! `(0, 0)`. Centres are visited in row-major order and sums are `f32`, which makes the output
//! bit-identical to the official `gen2channel.get_4beam_2channel` (a strictly higher confidence
//! resets the running sum and count, an equal one adds to them; confidences are `f32`, so the
//! 1/3's compare equal).
//!
//! Neighbourhoods ([`PdrMode`]):
//! - [`PdrMode::Stencil`] (official, default): 9 pixels — the centre (confidence 1), `(±1, 0)`
//!   (1/2), `(±2, 0)` and the four diagonals `(±1, ±1)` (1/3); **no same-row neighbours**. That is
//!   confidence `1/(1 + L1 distance)` on a vertical/diagonal stencil.
//! - [`PdrMode::Disc`] (the paper's description): every pixel within Euclidean distance `radius`
//!   (pixels) of the centre, with confidence `1/(1 + r)` (the paper's `1/r` is infinite at the
//!   centre; this keeps 1 there, like the code). Overlaps at equal (maximal) confidence are
//!   averaged, exactly as in the stencil mode.
//!
//! Centres are only taken inside a [`PdrWindow`]: the official generator hard-codes rows 76–189
//! and columns 2–637 of a 192×640 map (LiDAR pixels outside still exist in the `4beam` map, they
//! just get no PDR). Writes that fall outside the map are dropped.

use crate::{DepthMap, GeomError, ImageSize};
use serde::{Deserialize, Serialize};

/// The neighbourhood each LiDAR pixel expands into.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum PdrMode {
    /// The official 9-pixel vertical/diagonal stencil.
    #[default]
    Stencil,
    /// A Euclidean disc of `radius` pixels with confidence `1/(1 + r)`.
    Disc {
        /// Radius in pixels (0 ≤ radius ≤ [`MAX_DISC_RADIUS`]).
        radius: f32,
    },
}

/// Largest disc radius accepted (a 65×65 neighbourhood).
pub const MAX_DISC_RADIUS: f32 = 32.0;

/// The half-open rectangle of pixels allowed to act as centres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PdrWindow {
    /// `[first, end)` rows.
    pub rows: [usize; 2],
    /// `[first, end)` columns.
    pub cols: [usize; 2],
}

impl PdrWindow {
    /// Rows 76–189, columns 2–637 (inclusive): the official window at 192×640.
    pub const OFFICIAL_192X640: Self = Self {
        rows: [76, 190],
        cols: [2, 638],
    };

    /// Every pixel may be a centre (what the 96×320 reference fixtures use).
    pub const FULL: Self = Self {
        rows: [0, usize::MAX],
        cols: [0, usize::MAX],
    };

    /// The official window generalised to `size`: rows from `⌊76·H/192⌋` to `H − 3`, columns 2 to
    /// `W − 3` (inclusive), i.e. the stencil never leaves the map and the top ~40 % (sky) is
    /// skipped. Exactly [`Self::OFFICIAL_192X640`] at 192×640. (The official completion variant
    /// hard-codes rows 110–349 at 352×1216 instead; pass such a window explicitly.)
    pub fn official_for(size: ImageSize) -> Self {
        Self {
            rows: [size.height * 76 / 192, size.height.saturating_sub(2)],
            cols: [2, size.width.saturating_sub(2)],
        }
    }

    /// True when `(row, col)` may be a centre.
    #[inline]
    pub fn contains(&self, row: usize, col: usize) -> bool {
        (self.rows[0]..self.rows[1]).contains(&row) && (self.cols[0]..self.cols[1]).contains(&col)
    }
}

impl Default for PdrWindow {
    fn default() -> Self {
        Self::OFFICIAL_192X640
    }
}

/// A PDR: two maps of the input's size.
#[derive(Debug, Clone, PartialEq)]
pub struct Pdr {
    /// Expanded depth, metres/100 (0 where uncovered).
    pub depth_div100: DepthMap,
    /// Confidence in (0, 1] (0 where uncovered).
    pub confidence: DepthMap,
}

impl Pdr {
    /// An all-empty PDR of `size`.
    pub fn zeros(size: ImageSize) -> Self {
        Self {
            depth_div100: DepthMap::zeros(size),
            confidence: DepthMap::zeros(size),
        }
    }

    /// The map size.
    pub fn size(&self) -> ImageSize {
        self.depth_div100.size()
    }
}

/// One neighbourhood offset: (Δrow, Δcol, confidence).
type Tap = (isize, isize, f32);

/// Builds PDRs; keeps its scratch buffer between frames (build one per worker thread).
#[derive(Debug, Clone)]
pub struct PdrBuilder {
    mode: PdrMode,
    window: PdrWindow,
    taps: Vec<Tap>,
    /// Number of depths summed at the kept confidence. Never needs clearing: the first proposal
    /// a pixel receives always beats its confidence 0 and sets the count to 1.
    count: Vec<u32>,
}

impl PdrBuilder {
    /// A builder for `mode` with centres restricted to `window`. Fails for a disc radius that is
    /// negative, not finite or above [`MAX_DISC_RADIUS`].
    pub fn new(mode: PdrMode, window: PdrWindow) -> Result<Self, GeomError> {
        let taps = match mode {
            PdrMode::Stencil => {
                let third = 1.0f32 / 3.0;
                vec![
                    (0, 0, 1.0),
                    (-1, 0, 0.5),
                    (1, 0, 0.5),
                    (-2, 0, third),
                    (2, 0, third),
                    (-1, -1, third),
                    (-1, 1, third),
                    (1, -1, third),
                    (1, 1, third),
                ]
            }
            PdrMode::Disc { radius } => {
                if !(radius.is_finite() && (0.0..=MAX_DISC_RADIUS).contains(&radius)) {
                    return Err(GeomError::InvalidParameter(format!(
                        "PDR disc radius must be in [0, {MAX_DISC_RADIUS}] pixels, got {radius}"
                    )));
                }
                let reach = radius.floor() as isize;
                let mut taps = Vec::new();
                for dr in -reach..=reach {
                    for dc in -reach..=reach {
                        let r2 = (dr * dr + dc * dc) as f32;
                        if r2 <= radius * radius {
                            taps.push((dr, dc, 1.0 / (1.0 + r2.sqrt())));
                        }
                    }
                }
                taps
            }
        };
        Ok(Self {
            mode,
            window,
            taps,
            count: Vec::new(),
        })
    }

    /// The neighbourhood mode.
    pub fn mode(&self) -> PdrMode {
        self.mode
    }

    /// The centre window.
    pub fn window(&self) -> PdrWindow {
        self.window
    }

    /// The PDR of a sparse map in metres/100 (pixels `> 0` are LiDAR returns).
    pub fn build(&mut self, lidar_div100: &DepthMap) -> Pdr {
        let mut out = Pdr::zeros(lidar_div100.size());
        self.build_into(lidar_div100, &mut out);
        out
    }

    /// Like [`Self::build`], writing into `out` (reallocated only when its size differs).
    pub fn build_into(&mut self, lidar_div100: &DepthMap, out: &mut Pdr) {
        let size = lidar_div100.size();
        if out.size() != size || out.confidence.size() != size {
            *out = Pdr::zeros(size);
        } else {
            out.depth_div100.as_mut_slice().fill(0.0);
            out.confidence.as_mut_slice().fill(0.0);
        }
        if self.count.len() < size.area() {
            self.count.resize(size.area(), 0);
        }
        let (w, h) = (size.width, size.height);
        let input = lidar_div100.as_slice();
        let depth = out.depth_div100.as_mut_slice();
        let conf = out.confidence.as_mut_slice();
        let count = &mut self.count[..size.area()];
        let rows = self.window.rows[0]..self.window.rows[1].min(h);
        let cols = self.window.cols[0]..self.window.cols[1].min(w);
        for r in rows {
            let line = &input[r * w..(r + 1) * w];
            for c in cols.clone() {
                let v = line[c];
                if v.is_nan() || v <= 0.0 {
                    continue;
                }
                for &(dr, dc, tap_conf) in &self.taps {
                    let (rr, cc) = (r as isize + dr, c as isize + dc);
                    if rr < 0 || cc < 0 || rr >= h as isize || cc >= w as isize {
                        continue;
                    }
                    let i = rr as usize * w + cc as usize;
                    let kept = conf[i];
                    if tap_conf > kept {
                        conf[i] = tap_conf;
                        depth[i] = v;
                        count[i] = 1;
                    } else if tap_conf == kept {
                        depth[i] += v;
                        count[i] += 1;
                    }
                }
            }
        }
        for ((d, &k), &n) in depth.iter_mut().zip(conf.iter()).zip(count.iter()) {
            if k > 0.0 && n > 1 {
                *d /= n as f32;
            }
        }
    }
}

/// One-shot PDR of a sparse map in metres/100 (use a [`PdrBuilder`] in loops).
pub fn pdr(lidar_div100: &DepthMap, mode: PdrMode, window: PdrWindow) -> Result<Pdr, GeomError> {
    Ok(PdrBuilder::new(mode, window)?.build(lidar_div100))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map5(points: &[(usize, usize, f32)]) -> DepthMap {
        let mut m = DepthMap::zeros(ImageSize::new(5, 5));
        for &(r, c, v) in points {
            m.set(r, c, v);
        }
        m
    }

    fn grid(m: &DepthMap) -> Vec<Vec<f32>> {
        m.as_slice()
            .chunks(m.width())
            .map(<[f32]>::to_vec)
            .collect()
    }

    #[test]
    fn stencil_on_a_single_centre() {
        let p = pdr(&map5(&[(2, 2, 0.1)]), PdrMode::Stencil, PdrWindow::FULL).unwrap();
        let t = 1.0f32 / 3.0;
        let want_conf = vec![
            vec![0.0, 0.0, t, 0.0, 0.0],
            vec![0.0, t, 0.5, t, 0.0],
            vec![0.0, 0.0, 1.0, 0.0, 0.0], // no same-row neighbours
            vec![0.0, t, 0.5, t, 0.0],
            vec![0.0, 0.0, t, 0.0, 0.0],
        ];
        assert_eq!(grid(&p.confidence), want_conf);
        for (d, c) in p
            .depth_div100
            .as_slice()
            .iter()
            .zip(p.confidence.as_slice())
        {
            assert_eq!(*d, if *c > 0.0 { 0.1 } else { 0.0 });
        }
    }

    #[test]
    fn stencil_ties_average_and_higher_confidence_wins() {
        // Centres two rows apart in one column, and one two columns to the side.
        let m = map5(&[(0, 2, 0.2), (2, 2, 0.4), (2, 0, 0.8)]);
        let p = pdr(&m, PdrMode::Stencil, PdrWindow::FULL).unwrap();
        let (d, c) = (&p.depth_div100, &p.confidence);
        // (1,2): 1/2 from both column neighbours → mean.
        assert_eq!((c.get(1, 2), d.get(1, 2)), (0.5, (0.2f32 + 0.4) / 2.0));
        // (1,1): diagonal 1/3 from all three → their mean, summed in row-major centre order
        // (0,2), (2,0), (2,2).
        assert_eq!(c.get(1, 1), 1.0 / 3.0);
        assert_eq!(d.get(1, 1), (0.2f32 + 0.8 + 0.4) / 3.0);
        // (0,2) is a centre: its own 1 beats the 1/3 of (2,2) two rows below.
        assert_eq!((c.get(0, 2), d.get(0, 2)), (1.0, 0.2));
        // (2,1): same-row neighbour of both (2,0) and (2,2): never written.
        assert_eq!((c.get(2, 1), d.get(2, 1)), (0.0, 0.0));
        // (3,1): diagonal of both (2,0) and (2,2).
        assert_eq!(d.get(3, 1), (0.8f32 + 0.4) / 2.0);
    }

    #[test]
    fn window_limits_centres_not_writes() {
        let m = map5(&[(0, 0, 0.3), (2, 2, 0.5)]);
        let win = PdrWindow {
            rows: [1, 5],
            cols: [1, 5],
        };
        let p = pdr(&m, PdrMode::Stencil, win).unwrap();
        assert_eq!(p.confidence.get(0, 0), 0.0, "(0,0) is outside the window");
        assert_eq!(
            p.confidence.get(0, 2),
            1.0 / 3.0,
            "writes may leave the window"
        );
        assert_eq!(
            PdrWindow::official_for(ImageSize::new(640, 192)),
            PdrWindow::OFFICIAL_192X640
        );
    }

    #[test]
    fn disc_mode_uses_euclidean_distance() {
        let p = pdr(
            &map5(&[(2, 2, 0.1)]),
            PdrMode::Disc { radius: 2.0 },
            PdrWindow::FULL,
        )
        .unwrap();
        let c = &p.confidence;
        assert_eq!(c.get(2, 2), 1.0);
        assert_eq!(c.get(2, 3), 0.5, "same-row neighbours are covered");
        assert_eq!(c.get(2, 0), 1.0 / 3.0);
        assert_eq!(c.get(3, 3), 1.0 / (1.0 + 2f32.sqrt()));
        assert_eq!(c.get(4, 3), 0.0, "distance √5 > 2");
        assert_eq!(c.count_valid(), 13);
        // Two centres at equal distance of (2,2) average there.
        let q = pdr(
            &map5(&[(2, 1, 0.2), (2, 3, 0.6)]),
            PdrMode::Disc { radius: 1.0 },
            PdrWindow::FULL,
        )
        .unwrap();
        assert_eq!(
            (q.confidence.get(2, 2), q.depth_div100.get(2, 2)),
            (0.5, (0.2f32 + 0.6) / 2.0)
        );
        assert!(PdrBuilder::new(PdrMode::Disc { radius: -1.0 }, PdrWindow::FULL).is_err());
        assert!(PdrBuilder::new(PdrMode::Disc { radius: f32::NAN }, PdrWindow::FULL).is_err());
    }

    #[test]
    fn builder_reuse_clears_previous_frame() {
        let mut b = PdrBuilder::new(PdrMode::Stencil, PdrWindow::FULL).unwrap();
        let first = b.build(&map5(&[(1, 1, 0.7), (3, 1, 0.1)]));
        let mut out = first.clone();
        let m = map5(&[(2, 3, 0.2)]);
        b.build_into(&m, &mut out);
        assert_eq!(out, pdr(&m, PdrMode::Stencil, PdrWindow::FULL).unwrap());
        assert_eq!(out.confidence.count_valid(), 9);
    }
}
