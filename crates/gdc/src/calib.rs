//! The part of a rectified projection matrix that GDC uses to lift pixels.

use crate::GdcError;
use nalgebra::Matrix3x4;

/// Pinhole parameters of the rectified camera whose image is corrected (pixels and metres).
///
/// Lifting a pixel at integer column `c`, row `r` with depth `d` (rectified camera frame:
/// x right, y down, z forward) gives `((c − c_u)·d/f_u + b_x, (r − c_v)·d/f_v + b_y, d)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GdcCalib {
    /// Horizontal focal length `P[0,0]` (px).
    pub f_u: f64,
    /// Vertical focal length `P[1,1]` (px).
    pub f_v: f64,
    /// Principal point column `P[0,2]` (px).
    pub c_u: f64,
    /// Principal point row `P[1,2]` (px).
    pub c_v: f64,
    /// Horizontal offset of this camera from the rectified reference, `P[0,3] / (−f_u)` (m).
    pub b_x: f64,
    /// Vertical offset, `P[1,3] / (−f_v)` (m).
    pub b_y: f64,
}

impl GdcCalib {
    /// Derives the parameters from a row-major 3×4 rectified projection `P_rect_0X` (possibly
    /// cropped or scaled), as Pseudo-LiDAR++'s `Calibration` does.
    pub fn from_p_rect(p: &[[f64; 4]; 3]) -> Result<Self, GdcError> {
        if p.iter().flatten().any(|v| !v.is_finite()) {
            return Err(GdcError::InvalidCalibration(format!(
                "projection matrix holds a non-finite value: {p:?}"
            )));
        }
        let (f_u, f_v) = (p[0][0], p[1][1]);
        if f_u == 0.0 || f_v == 0.0 {
            return Err(GdcError::InvalidCalibration(format!(
                "zero focal length (f_u = {f_u}, f_v = {f_v})"
            )));
        }
        Ok(Self {
            f_u,
            f_v,
            c_u: p[0][2],
            c_v: p[1][2],
            b_x: p[0][3] / -f_u,
            b_y: p[1][3] / -f_v,
        })
    }

    /// [`GdcCalib::from_p_rect`] for an nalgebra matrix (e.g. `fd_kitti`'s `p_rect`).
    pub fn from_matrix(p: &Matrix3x4<f64>) -> Result<Self, GdcError> {
        let mut rows = [[0.0; 4]; 3];
        for (r, row) in rows.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = p[(r, c)];
            }
        }
        Self::from_p_rect(&rows)
    }

    /// Checks that every value is finite and the focal lengths are non-zero.
    pub fn validate(&self) -> Result<(), GdcError> {
        let all = [self.f_u, self.f_v, self.c_u, self.c_v, self.b_x, self.b_y];
        if all.iter().any(|v| !v.is_finite()) || self.f_u == 0.0 || self.f_v == 0.0 {
            return Err(GdcError::InvalidCalibration(format!("{self:?}")));
        }
        Ok(())
    }

    /// The rectified-camera point of pixel (`row`, `col`) at depth `depth_m`.
    #[inline]
    pub fn lift(&self, row: usize, col: usize, depth_m: f64) -> [f64; 3] {
        [
            (col as f64 - self.c_u) * depth_m / self.f_u + self.b_x,
            (row as f64 - self.c_v) * depth_m / self.f_v + self.b_y,
            depth_m,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn baselines_follow_the_sign_convention() {
        // KITTI 2011_09_26 P_rect_02 (fixtures README §1.1).
        let p = [
            [721.5377, 0.0, 609.5593, 44.85728],
            [0.0, 721.5377, 172.854, 0.2163791],
            [0.0, 0.0, 1.0, 0.002745884],
        ];
        let k = GdcCalib::from_p_rect(&p).unwrap();
        assert!((k.b_x - 44.85728 / -721.5377).abs() < 1e-15);
        assert!(k.b_x < 0.0 && k.b_y < 0.0);
        let m = Matrix3x4::from_fn(|r, c| p[r][c]);
        assert_eq!(GdcCalib::from_matrix(&m).unwrap(), k);
        // The principal point at depth d lifts to the camera-offset axis.
        let pt = k.lift(0, 0, 10.0);
        assert!((pt[0] - ((0.0 - 609.5593) * 10.0 / 721.5377 + k.b_x)).abs() < 1e-12);
    }

    #[test]
    fn rejects_degenerate_matrices() {
        let mut p = [[0.0; 4]; 3];
        assert!(GdcCalib::from_p_rect(&p).is_err());
        p[0][0] = 700.0;
        p[1][1] = 700.0;
        p[2][3] = f64::NAN;
        assert!(GdcCalib::from_p_rect(&p).is_err());
    }
}
