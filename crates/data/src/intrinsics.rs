//! Camera intrinsics as the networks use them: normalised by the image size (so one set serves
//! every input resolution), turned into pixel `K` and `K⁻¹` per decoder scale.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics normalised by the image size: `(fx/W, fy/H, cx/W, cy/H)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// `[fx/W, fy/H, cx/W, cy/H]`.
    pub normalised: [f64; 4],
}

impl Intrinsics {
    /// monodepth2's KITTI average `(0.58, 1.92, 0.5, 0.5)`, what the official models trained with.
    pub const KITTI: Intrinsics = Intrinsics {
        normalised: crate::KITTI_NORMALISED_K,
    };

    /// From normalised `[fx/W, fy/H, cx/W, cy/H]`.
    pub fn from_normalised(normalised: [f64; 4]) -> Self {
        Self { normalised }
    }

    /// From pixel `[fx, fy, cx, cy]` of an image `width_px × height_px`.
    pub fn from_pixels(fx_fy_cx_cy_px: [f64; 4], width_px: usize, height_px: usize) -> Self {
        let [fx, fy, cx, cy] = fx_fy_cx_cy_px;
        let (w, h) = (width_px as f64, height_px as f64);
        Self {
            normalised: [fx / w, fy / h, cx / w, cy / h],
        }
    }

    /// Pixel `K` and `K⁻¹` (`[4,4]` row-major) at decoder `scale` of an `input_hw` input: row 0 ×
    /// W/2^s and row 1 × H/2^s, with the integer division of the reference's data loader.
    pub fn pixel_matrices(&self, input_hw: [usize; 2], scale: usize) -> ([f32; 16], [f32; 16]) {
        let w = (input_hw[1] >> scale) as f64;
        let h = (input_hw[0] >> scale) as f64;
        let [fx, fy, cx, cy] = self.normalised;
        let (fx, fy, cx, cy) = (fx * w, fy * h, cx * w, cy * h);
        let k = [
            fx, 0., cx, 0., 0., fy, cy, 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ];
        let inv = [
            1. / fx,
            0.,
            -cx / fx,
            0.,
            0.,
            1. / fy,
            -cy / fy,
            0.,
            0.,
            0.,
            1.,
            0.,
            0.,
            0.,
            0.,
            1.,
        ];
        (k.map(|v| v as f32), inv.map(|v| v as f32))
    }
}

impl Default for Intrinsics {
    fn default() -> Self {
        Self::KITTI
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_matrices_match_the_reference_at_192x640() {
        let (k, inv) = Intrinsics::KITTI.pixel_matrices([192, 640], 0);
        assert_eq!([k[0], k[2], k[5], k[6]], [371.2, 320.0, 368.64, 96.0]);
        // K · K⁻¹ = I on the 3×3 block.
        for r in 0..3 {
            for c in 0..3 {
                let v: f32 = (0..4).map(|i| k[r * 4 + i] * inv[i * 4 + c]).sum();
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-6, "({r},{c}) = {v}");
            }
        }
        let (k1, _) = Intrinsics::KITTI.pixel_matrices([192, 640], 1);
        assert_eq!(k1[0], 185.6);
    }

    #[test]
    fn pixels_round_trip_through_normalised() {
        let k = Intrinsics::from_pixels([721.5377, 721.5377, 609.5593, 172.854], 1242, 375);
        let (px, _) = k.pixel_matrices([375, 1242], 0);
        assert!((f64::from(px[0]) - 721.5377).abs() < 1e-3);
        assert!((f64::from(px[6]) - 172.854).abs() < 1e-3);
    }
}
