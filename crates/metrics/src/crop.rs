//! Evaluation crops: the Garg crop monodepth2 uses, the Eigen crop of BTS-style code, or none.

use fd_geom::ImageSize;
use serde::{Deserialize, Serialize};

/// A rectangle of rows `[top, bottom)` and columns `[left, right)` (exclusive ends).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Crop {
    /// First row inside the crop.
    pub top: usize,
    /// One past the last row inside the crop.
    pub bottom: usize,
    /// First column inside the crop.
    pub left: usize,
    /// One past the last column inside the crop.
    pub right: usize,
}

/// Garg crop fractions `[top, bottom, left, right]` of (H, H, W, W), as in monodepth2.
const GARG_FRACTIONS: [f64; 4] = [0.408_108_11, 0.991_891_89, 0.035_947_71, 0.964_052_29];
/// Eigen crop fractions (BTS/AdaBins-style code), same layout.
const EIGEN_FRACTIONS: [f64; 4] = [0.332_432_4, 0.913_513_51, 0.035_947_7, 0.964_052_29];

impl Crop {
    /// The Garg crop for an image of `size`: `int32(fraction · H or W)` computed in f64, so
    /// 375×1242 gives rows 153..371 and columns 44..1197.
    pub fn garg(size: ImageSize) -> Self {
        Self::from_fractions(size, GARG_FRACTIONS)
    }

    /// The Eigen crop for an image of `size` (not used by monodepth2; rows 124..342 at 375×1242).
    pub fn eigen(size: ImageSize) -> Self {
        Self::from_fractions(size, EIGEN_FRACTIONS)
    }

    /// The whole image.
    pub fn none(size: ImageSize) -> Self {
        Self {
            top: 0,
            bottom: size.height,
            left: 0,
            right: size.width,
        }
    }

    fn from_fractions(size: ImageSize, f: [f64; 4]) -> Self {
        // Truncation, not rounding: 0.99189189 · 370 = 366.99999… gives 366, as in numpy's
        // astype(np.int32).
        let h = size.height as f64;
        let w = size.width as f64;
        Self {
            top: (f[0] * h) as usize,
            bottom: ((f[1] * h) as usize).min(size.height),
            left: (f[2] * w) as usize,
            right: ((f[3] * w) as usize).min(size.width),
        }
    }

    /// `[top, bottom, left, right]`, the order the official scripts print.
    pub fn as_array(&self) -> [usize; 4] {
        [self.top, self.bottom, self.left, self.right]
    }

    /// True when pixel (`row`, `col`) lies inside the crop.
    #[inline]
    pub fn contains(&self, row: usize, col: usize) -> bool {
        (self.top..self.bottom).contains(&row) && (self.left..self.right).contains(&col)
    }

    /// Number of pixels inside the crop.
    pub fn area(&self) -> usize {
        self.bottom.saturating_sub(self.top) * self.right.saturating_sub(self.left)
    }
}

/// Which crop to apply, resolved per image from its size.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropRule {
    /// [`Crop::garg`] (monodepth2's `eigen` split).
    #[default]
    Garg,
    /// [`Crop::eigen`].
    Eigen,
    /// [`Crop::none`] (monodepth2's other splits).
    None,
}

impl CropRule {
    /// The concrete crop for an image of `size`.
    pub fn crop_for(self, size: ImageSize) -> Crop {
        match self {
            CropRule::Garg => Crop::garg(size),
            CropRule::Eigen => Crop::eigen(size),
            CropRule::None => Crop::none(size),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Sizes and crops quoted from gdc-and-eval.md §5.4.
    #[test]
    fn garg_and_eigen_crops_match_the_reference_table() {
        let cases = [
            ((375, 1242), [153, 371, 44, 1197], [124, 342, 44, 1197]),
            ((370, 1224), [151, 366, 43, 1180], [122, 337, 43, 1180]),
            ((374, 1238), [152, 370, 44, 1193], [124, 341, 44, 1193]),
            ((370, 1226), [151, 366, 44, 1181], [122, 337, 44, 1181]),
            ((376, 1241), [153, 372, 44, 1196], [124, 343, 44, 1196]),
        ];
        for ((h, w), garg, eigen) in cases {
            let size = ImageSize::new(w, h);
            assert_eq!(Crop::garg(size).as_array(), garg, "garg {h}x{w}");
            assert_eq!(Crop::eigen(size).as_array(), eigen, "eigen {h}x{w}");
        }
    }

    #[test]
    fn none_covers_everything() {
        let size = ImageSize::new(7, 3);
        let c = CropRule::None.crop_for(size);
        assert_eq!(c.area(), 21);
        assert!(c.contains(2, 6) && !c.contains(3, 0));
    }
}
