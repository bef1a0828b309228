//! Tensor geometry helpers: disparity ↔ depth, axis-angle poses, back-projection, medians.

use tch::{Device, Kind, Tensor};

use crate::NnError;

/// monodepth2 `disp_to_depth` bounds used by FusionDepth: depth in [0.1, 100] network units.
pub const MIN_DEPTH: f64 = 0.1;
/// See [`MIN_DEPTH`].
pub const MAX_DEPTH: f64 = 100.0;

/// `(scaled_disp, depth)` from a sigmoid disparity: scaled = 1/max + (1/min − 1/max)·disp,
/// depth = 1/scaled (network units, about metres/26 after stage 1).
pub fn disp_to_depth(disp: &Tensor, min_depth: f64, max_depth: f64) -> (Tensor, Tensor) {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    let scaled = disp * (max_disp - min_disp) + min_disp;
    let depth = scaled.reciprocal();
    (scaled, depth)
}

/// [`disp_to_depth`] with FusionDepth's (0.1, 100): returns the depth only.
pub fn depth_from_disp(disp: &Tensor) -> Tensor {
    disp_to_depth(disp, MIN_DEPTH, MAX_DEPTH).1
}

/// Rotation matrices `[B,4,4]` (homogeneous, translation 0) from axis-angle vectors `[B,1,3]`
/// (Rodrigues; angle = ‖v‖, axis = v/(angle + 1e-7), as monodepth2 computes it).
pub fn rot_from_axisangle(vec: &Tensor) -> Tensor {
    let b = vec.size()[0];
    let angle = vec.norm_scalaropt_dim(2, [2], true);
    let axis = vec / (&angle + 1e-7);
    let ca = angle.cos();
    let sa = angle.sin();
    let c = 1.0 - &ca;
    let comp = |i: i64| axis.select(2, i).unsqueeze(1); // [B,1,1]
    let (x, y, z) = (comp(0), comp(1), comp(2));
    let (xs, ys, zs) = (&x * &sa, &y * &sa, &z * &sa);
    let (x_c, y_c, z_c) = (&x * &c, &y * &c, &z * &c);
    let (xy_c, yz_c, zx_c) = (&x * &y_c, &y * &z_c, &z * &x_c);
    let zero = Tensor::zeros([b, 1, 1], (vec.kind(), vec.device()));
    let one = Tensor::ones([b, 1, 1], (vec.kind(), vec.device()));
    let rows = [
        [
            &x * &x_c + &ca,
            &xy_c - &zs,
            &zx_c + &ys,
            zero.shallow_clone(),
        ],
        [
            &xy_c + &zs,
            &y * &y_c + &ca,
            &yz_c - &xs,
            zero.shallow_clone(),
        ],
        [
            &zx_c - &ys,
            &yz_c + &xs,
            &z * &z_c + &ca,
            zero.shallow_clone(),
        ],
        [
            zero.shallow_clone(),
            zero.shallow_clone(),
            zero.shallow_clone(),
            one,
        ],
    ];
    let rows: Vec<Tensor> = rows.iter().map(|r| Tensor::cat(r, 2)).collect(); // each [B,1,4]
    Tensor::cat(&rows, 1).view([b, 4, 4])
}

/// Homogeneous translation matrices `[B,4,4]` from translations `[B,1,3]` (or `[B,3]`).
pub fn translation_matrix(t: &Tensor) -> Tensor {
    let b = t.size()[0];
    let t = t.contiguous().view([b, 3, 1]);
    let top = Tensor::cat(
        &[
            Tensor::eye(3, (t.kind(), t.device())).expand([b, 3, 3], false),
            t,
        ],
        2,
    );
    let bottom = Tensor::from_slice(&[0f32, 0., 0., 1.])
        .to_kind(top.kind())
        .to_device(top.device())
        .view([1, 1, 4])
        .expand([b, 1, 4], false);
    Tensor::cat(&[top, bottom], 1)
}

/// The 4×4 transform from a predicted axis-angle `[B,1,3]` and translation `[B,1,3]`:
/// `T(t)·R`, or for `invert` (source frame before the target) `Rᵀ·T(−t)`.
pub fn transformation_from_parameters(
    axisangle: &Tensor,
    translation: &Tensor,
    invert: bool,
) -> Tensor {
    let r = rot_from_axisangle(axisangle);
    if invert {
        let r_t = r.transpose(1, 2);
        let t = translation_matrix(&(translation * -1.0));
        r_t.matmul(&t)
    } else {
        translation_matrix(translation).matmul(&r)
    }
}

/// Pixel coordinates `(u, v, 1)` as a `[3, H·W]` tensor of `kind` (u = column, v = row, integers).
pub fn pixel_grid(h: i64, w: i64, kind: Kind, device: Device) -> Tensor {
    let opts = (kind, device);
    let u = Tensor::arange(w, opts)
        .view([1, w])
        .expand([h, w], false)
        .reshape([1, h * w]);
    let v = Tensor::arange(h, opts)
        .view([h, 1])
        .expand([h, w], false)
        .reshape([1, h * w]);
    let ones = Tensor::ones([1, h * w], opts);
    Tensor::cat(&[u, v, ones], 0)
}

/// Camera-frame points `[B,3,H,W]` = depth · (`inv_K[:3,:3]` · (u, v, 1)ᵀ) at integer pixels.
/// `depth`: `[B,1,H,W]`; `inv_k`: `[B,4,4]` or `[4,4]`.
pub fn backproject(depth: &Tensor, inv_k: &Tensor) -> Tensor {
    let s = depth.size();
    let (b, h, w) = (s[0], s[2], s[3]);
    let inv_k = if inv_k.dim() == 2 {
        inv_k.unsqueeze(0).expand([b, 4, 4], false)
    } else {
        inv_k.shallow_clone()
    };
    let k3 = inv_k.narrow(1, 0, 3).narrow(2, 0, 3);
    let pix = pixel_grid(h, w, depth.kind(), depth.device());
    let rays = k3.matmul(&pix); // [B,3,HW]
    (depth.reshape([b, 1, h * w]) * rays).view([b, 3, h, w])
}

/// `torch.median` of all elements: for an even count the **lower** of the two middle values.
/// FusionDepth's refiner LiDAR ratio depends on this (numpy's median averages instead).
pub fn lower_median(values: &Tensor) -> Result<f32, NnError> {
    if values.numel() == 0 {
        return Err(NnError::InvalidInput("median of an empty set".into()));
    }
    Ok(values.median().to_kind(Kind::Float).double_value(&[]) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vec_of(t: &Tensor) -> Vec<f32> {
        Vec::try_from(t.to_kind(Kind::Float).flatten(0, -1)).unwrap()
    }

    #[test]
    fn disp_to_depth_spans_the_bounds() {
        let d = Tensor::from_slice(&[0f32, 1.0, 0.5]);
        let (scaled, depth) = disp_to_depth(&d, 0.1, 100.0);
        let depth = vec_of(&depth);
        assert!((depth[0] - 100.0).abs() < 1e-3 && (depth[1] - 0.1).abs() < 1e-6);
        assert!((vec_of(&scaled)[2] - (0.01 + 9.99 * 0.5)).abs() < 1e-6);
    }

    #[test]
    fn rotation_is_orthonormal_and_inversion_undoes_the_forward_transform() {
        let aa = Tensor::from_slice(&[0.1f32, -0.2, 0.3, 0.0, 0.0, 0.0]).view([2, 1, 3]);
        let t = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 0.1, 0.2, 0.3]).view([2, 1, 3]);
        let r = rot_from_axisangle(&aa).narrow(1, 0, 3).narrow(2, 0, 3);
        let rrt = r.matmul(&r.transpose(1, 2));
        let eye = Tensor::eye(3, (Kind::Float, Device::Cpu)).expand([2, 3, 3], false);
        assert!(vec_of(&(rrt - &eye)).iter().all(|v| v.abs() < 1e-6));
        // Zero rotation gives the identity despite the 1e-7 guard.
        let r1 = vec_of(&r.get(1));
        assert_eq!(r1, vec![1., 0., 0., 0., 1., 0., 0., 0., 1.]);
        // M(invert) · M(forward) = I.
        let fwd = transformation_from_parameters(&aa, &t, false);
        let inv = transformation_from_parameters(&aa, &t, true);
        let eye4 = Tensor::eye(4, (Kind::Float, Device::Cpu)).expand([2, 4, 4], false);
        assert!(vec_of(&(inv.matmul(&fwd) - eye4))
            .iter()
            .all(|v| v.abs() < 1e-6));
        // Forward = T(t)·R: the last column is t.
        let col: Vec<f32> = vec_of(&fwd.get(0).narrow(0, 0, 3).select(1, 3));
        assert_eq!(col, vec![0.5, -1.0, 2.0]);
    }

    #[test]
    fn rotation_about_z_by_90_degrees() {
        let aa = Tensor::from_slice(&[0f32, 0., std::f32::consts::FRAC_PI_2]).view([1, 1, 3]);
        let r = vec_of(&rot_from_axisangle(&aa));
        let want = [
            0., -1., 0., 0., 1., 0., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ];
        for (a, b) in r.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{r:?}");
        }
    }

    #[test]
    fn backprojection_inverts_the_intrinsics() {
        let k_inv = Tensor::from_slice(&[
            0.5f32, 0., -1., 0., 0., 0.25, -0.5, 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ])
        .view([4, 4]);
        let depth = Tensor::full([1, 1, 2, 3], 2.0, (Kind::Float, Device::Cpu));
        let p = backproject(&depth, &k_inv);
        // Pixel (v=1, u=2): x = 2·(0.5·2 − 1) = 0, y = 2·(0.25·1 − 0.5) = −0.5, z = 2.
        let px: Vec<f32> = (0..3)
            .map(|c| p.double_value(&[0, c, 1, 2]) as f32)
            .collect();
        assert_eq!(px, vec![0.0, -0.5, 2.0]);
    }

    #[test]
    fn lower_median_takes_the_lower_middle_value() {
        let even = Tensor::from_slice(&[4f32, 1., 3., 2.]);
        assert_eq!(lower_median(&even).unwrap(), 2.0);
        let odd = Tensor::from_slice(&[5f32, 1., 3.]);
        assert_eq!(lower_median(&odd).unwrap(), 3.0);
        assert!(lower_median(&Tensor::zeros([0], (Kind::Float, Device::Cpu))).is_err());
    }
}
