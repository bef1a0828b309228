//! Stage 1: lifting pixels and choosing the free ("PL") and anchor ("L") points.

use crate::{GdcCalib, GdcParams};
use fd_geom::{DepthMap, ImageSize};
use rayon::prelude::*;
use std::f64::consts::FRAC_PI_2;

/// Which pixels take part in the solve, row-major, one entry per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GdcMasks {
    /// The map size.
    pub size: ImageSize,
    /// Free unknowns ("PL", the reference's `pred_mask`): considered pseudo-LiDAR pixels that are
    /// not anchors.
    pub free: Vec<bool>,
    /// Anchors ("L", the reference's `gt_mask`): LiDAR pixels inside the region box whose
    /// pseudo-LiDAR point is considered and within `anchor_max_diff_m` of the LiDAR depth.
    pub anchor: Vec<bool>,
}

impl GdcMasks {
    /// Row-major pixel indices of the free points: the first part of the point order.
    pub fn free_pixels(&self) -> Vec<u32> {
        indices_of(&self.free)
    }

    /// Row-major pixel indices of the anchors: the second part of the point order.
    pub fn anchor_pixels(&self) -> Vec<u32> {
        indices_of(&self.anchor)
    }

    /// Number of free points.
    pub fn free_count(&self) -> usize {
        self.free.iter().filter(|&&b| b).count()
    }

    /// Number of anchors.
    pub fn anchor_count(&self) -> usize {
        self.anchor.iter().filter(|&&b| b).count()
    }
}

fn indices_of(mask: &[bool]) -> Vec<u32> {
    mask.iter()
        .enumerate()
        .filter(|(_, &m)| m)
        .map(|(i, _)| i as u32)
        .collect()
}

/// The pitch band low ≤ asin(y/‖p‖) < high.
struct PitchBand {
    lo: f64,
    hi: f64,
    sin_lo: f64,
    sin_hi: f64,
}

impl PitchBand {
    /// Margin on sin θ outside which the test is decided without `asin` (far above its error).
    const SAFE: f64 = 1e-9;

    fn new((lo, hi): (f64, f64)) -> Self {
        Self {
            lo,
            hi,
            sin_lo: lo.clamp(-FRAC_PI_2, FRAC_PI_2).sin(),
            sin_hi: hi.clamp(-FRAC_PI_2, FRAC_PI_2).sin(),
        }
    }

    /// The reference's test on θ = asin(y/‖p‖). asin is monotonic, so points clearly inside or
    /// outside are decided on sin θ itself; only those within [`PitchBand::SAFE`] of an edge
    /// pay for the exact `asin`.
    #[inline]
    fn contains(&self, p: &[f64; 3]) -> bool {
        let norm = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let s = p[1] / norm;
        if s > self.sin_lo + Self::SAFE && s < self.sin_hi - Self::SAFE {
            return true;
        }
        if s < self.sin_lo - Self::SAFE || s > self.sin_hi + Self::SAFE {
            return false;
        }
        let theta = s.asin();
        theta >= self.lo && theta < self.hi
    }
}

/// Computes the masks (inputs already validated by the caller).
///
/// A pixel's pseudo-LiDAR point is *considered* when it lies in the region box and in the pitch
/// band (and in the subsample mask, if any). The band is not tested on LiDAR points.
pub(crate) fn compute_masks(
    pred_depth_m: &DepthMap,
    lidar_m: &DepthMap,
    calib: &GdcCalib,
    params: &GdcParams,
    subsample: Option<&[bool]>,
) -> GdcMasks {
    let size = pred_depth_m.size();
    let width = size.width;
    let band = PitchBand::new(params.consider_range_rad());
    let region = params.region;
    let mut free = vec![false; size.area()];
    let mut anchor = vec![false; size.area()];
    if width == 0 {
        return GdcMasks { size, free, anchor };
    }
    free.par_chunks_mut(width)
        .zip(anchor.par_chunks_mut(width))
        .enumerate()
        .for_each(|(row, (free_row, anchor_row))| {
            let base = row * width;
            let pred_row = &pred_depth_m.as_slice()[base..base + width];
            let lidar_row = &lidar_m.as_slice()[base..base + width];
            for col in 0..width {
                let d = f64::from(pred_row[col]);
                let p = calib.lift(row, col, d);
                let considered = region.contains(&p)
                    && subsample.is_none_or(|m| m[base + col])
                    && band.contains(&p);
                if !considered {
                    continue;
                }
                let g = f64::from(lidar_row[col]);
                let is_anchor = g > 0.0
                    && region.contains(&calib.lift(row, col, g))
                    && (d - g).abs() < params.anchor_max_diff_m;
                anchor_row[col] = is_anchor;
                free_row[col] = !is_anchor;
            }
        });
    GdcMasks { size, free, anchor }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pitch_band_shortcut_agrees_with_asin() {
        let band = PitchBand::new(((-0.1f64).to_radians(), 4.0f64.to_radians()));
        // Points whose sin θ sweeps both edges in steps of 1e-12, down to a few ulps from them.
        for &edge in &[band.sin_lo, band.sin_hi] {
            for step in -2000i64..=2000 {
                let s = edge + step as f64 * 1e-12;
                let (x, z) = (0.3f64, 10.0f64);
                let y = s * (x * x + z * z).sqrt() / (1.0 - s * s).sqrt();
                let p = [x, y, z];
                let norm = (x * x + y * y + z * z).sqrt();
                let theta = (y / norm).asin();
                let exact = theta >= band.lo && theta < band.hi;
                assert_eq!(band.contains(&p), exact, "point {p:?}");
            }
        }
    }
}
