//! View synthesis (monodepth2 `BackprojectDepth` / `Project3D` + `grid_sample`): back-project the
//! target depth with inv K, move the points with the predicted pose, project with K·T, and
//! bilinearly sample the source image with border padding.

use serde::{Deserialize, Serialize};
use tch::Tensor;

/// How projected pixel coordinates are normalised for `grid_sample`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GridConvention {
    /// The official code (default, needed for loss parity): u/(W−1) normalisation with
    /// PyTorch's default `align_corners = False`, so a projected pixel u samples the source at
    /// u·W/(W−1) − 0.5 (a 0.16 % stretch and −0.5 px shift at 640 px; monodepth2 issue #52).
    #[default]
    Official,
    /// Exact: u/(W−1) normalisation with `align_corners = True`, so u samples pixel u.
    #[serde(alias = "align-corners")]
    AlignCorners,
}

impl GridConvention {
    fn align_corners(self) -> bool {
        matches!(self, GridConvention::AlignCorners)
    }
}

/// Guard of the perspective division, as the reference.
const PROJECTION_EPS: f64 = 1e-7;

/// Homogeneous camera points `[B,4,H·W]` from depth `[B,1,H,W]` and inv K `[B,4,4]` (or `[4,4]`).
pub fn backproject_homogeneous(depth: &Tensor, inv_k: &Tensor) -> Tensor {
    let s = depth.size();
    let (b, h, w) = (s[0], s[2], s[3]);
    let pts = fd_nn::geometry::backproject(depth, inv_k).view([b, 3, h * w]);
    let ones = Tensor::ones([b, 1, h * w], (pts.kind(), pts.device()));
    Tensor::cat(&[pts, ones], 1)
}

/// Normalised sampling grid `[B,H,W,2]` of camera points `[B,4,H·W]` seen from the source camera
/// `src_from_cur` `[B,4,4]` with intrinsics `k` (`[B,4,4]` or `[4,4]`).
pub fn project_to_grid(
    points: &Tensor,
    k: &Tensor,
    src_from_cur: &Tensor,
    h: i64,
    w: i64,
) -> Tensor {
    let b = points.size()[0];
    let k = if k.dim() == 2 {
        k.unsqueeze(0).expand([b, 4, 4], false)
    } else {
        k.shallow_clone()
    };
    let p = k.matmul(src_from_cur).narrow(1, 0, 3);
    let cam = p.matmul(points); // [B,3,HW]
    let pix = cam.narrow(1, 0, 2) / (cam.narrow(1, 2, 1) + PROJECTION_EPS);
    let pix = pix.view([b, 2, h, w]).permute([0, 2, 3, 1]);
    let norm = Tensor::from_slice(&[(w - 1) as f32, (h - 1) as f32])
        .to_kind(pix.kind())
        .to_device(pix.device());
    (pix / norm - 0.5) * 2.0
}

/// Bilinear `grid_sample` with border padding under `convention`.
pub fn sample(source: &Tensor, grid: &Tensor, convention: GridConvention) -> Tensor {
    // interpolation 0 = bilinear, padding 1 = border (ATen's enum order).
    Tensor::grid_sampler(source, grid, 0, 1, convention.align_corners())
}

/// Warps `source` `[B,C,H,W]` into the target view given target depth `[B,1,H,W]`.
pub fn warp(
    source: &Tensor,
    depth: &Tensor,
    k: &Tensor,
    inv_k: &Tensor,
    src_from_cur: &Tensor,
    convention: GridConvention,
) -> Tensor {
    let s = depth.size();
    let points = backproject_homogeneous(depth, inv_k);
    let grid = project_to_grid(&points, k, src_from_cur, s[2], s[3]);
    sample(source, &grid, convention)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn intrinsics(h: i64, w: i64) -> (Tensor, Tensor) {
        let (k, inv) = fd_nn::Intrinsics::KITTI.pixel_matrices([h as usize, w as usize], 0);
        let t = |m: &[f32; 16]| Tensor::from_slice(m).view([4, 4]);
        (t(&k), t(&inv))
    }

    #[test]
    fn identity_pose_reproduces_the_image_with_align_corners_and_shifts_it_officially() {
        let (h, w) = (8, 12);
        let img = Tensor::rand([1, 3, h, w], (Kind::Float, Device::Cpu));
        let depth = Tensor::full([1, 1, h, w], 5.0, (Kind::Float, Device::Cpu));
        let (k, inv) = intrinsics(h, w);
        let eye = Tensor::eye(4, (Kind::Float, Device::Cpu)).unsqueeze(0);
        let exact = warp(&img, &depth, &k, &inv, &eye, GridConvention::AlignCorners);
        let d = f64::try_from((&exact - &img).abs().max()).unwrap();
        assert!(d < 1e-5, "align-corners identity warp differs by {d}");
        let official = warp(&img, &depth, &k, &inv, &eye, GridConvention::Official);
        let d = f64::try_from((&official - &img).abs().max()).unwrap();
        assert!(
            d > 1e-3,
            "the official convention should resample, not copy"
        );
    }

    #[test]
    fn lateral_camera_motion_shifts_the_image_by_the_disparity() {
        let (h, w) = (8, 32);
        let ramp = Tensor::arange(w, (Kind::Float, Device::Cpu))
            .view([1, 1, 1, w])
            .expand([1, 1, h, w], false)
            .contiguous();
        let depth_m = 10.0;
        let depth = Tensor::full([1, 1, h, w], depth_m, (Kind::Float, Device::Cpu));
        let (k, inv) = intrinsics(h, w);
        let fx = 0.58 * w as f64;
        // Source camera 1 m to the right: a point appears fx·1/z px further left in it.
        let baseline_m = 1.0;
        let t = Tensor::from_slice(&[
            1f32,
            0.,
            0.,
            -baseline_m as f32,
            0.,
            1.,
            0.,
            0.,
            0.,
            0.,
            1.,
            0.,
            0.,
            0.,
            0.,
            1.,
        ])
        .view([1, 4, 4]);
        let out = warp(&ramp, &depth, &k, &inv, &t, GridConvention::AlignCorners);
        let shift = fx * baseline_m / depth_m;
        let got = out.double_value(&[0, 0, 3, 16]);
        assert!(
            (got - (16.0 - shift)).abs() < 1e-4,
            "{got} vs {}",
            16.0 - shift
        );
    }
}
