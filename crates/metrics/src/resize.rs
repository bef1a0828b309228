//! Bilinear resizing that reproduces `cv2.resize(src, (W, H))` (INTER_LINEAR) on float32 maps.
//!
//! The official Eigen evaluation resizes the 192×640 *disparity* to the GT size with OpenCV and
//! only then inverts it, so matching OpenCV's sampling matters for parity. The arithmetic below is
//! the one that reproduces the fixture's `cv2.resize` output bit for bit (all 18 937 compared
//! pixels of `shared/fixtures/reference` §8.1, 192×640 → 375×1242):
//! - half-pixel centres: `src = (dst + 0.5) · (1 / (out / in)) − 0.5` in f64, split into
//!   `floor` and a fraction that is then rounded to f32;
//! - a tap outside the image is clamped to the border (both taps on the border pixel);
//! - horizontal pass first, each pass a lerp with a fused multiply-add:
//!   `a + (b − a)·t` as `fma(b − a, t, a)` in f32.
//!
//! Rounding the source coordinate to f32 first (the classic OpenCV formula) or blending as
//! `a·(1−t) + b·t` leaves most pixels 1–40 ulps away instead.

use fd_geom::{DepthMap, ImageSize};

use crate::MetricsError;

/// One output coordinate's source taps: the two indices (equal on a border) and the fraction.
#[derive(Debug, Clone, Copy)]
struct Taps {
    first: usize,
    second: usize,
    frac: f32,
}

fn taps(src_len: usize, dst_len: usize) -> Vec<Taps> {
    let scale = 1.0 / (dst_len as f64 / src_len as f64);
    let last = src_len as i64 - 1;
    (0..dst_len)
        .map(|d| {
            let coord = (d as f64 + 0.5) * scale - 0.5;
            let floor = coord.floor();
            let s = floor as i64;
            if s < 0 || s >= last {
                let border = s.clamp(0, last) as usize;
                Taps {
                    first: border,
                    second: border,
                    frac: 0.0,
                }
            } else {
                Taps {
                    first: s as usize,
                    second: s as usize + 1,
                    frac: (coord - floor) as f32,
                }
            }
        })
        .collect()
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    (b - a).mul_add(t, a)
}

/// Resizes any f32 map (depth or disparity) to `out` like `cv2.resize(src, (out.width,
/// out.height))` with the default INTER_LINEAR.
///
/// A same-size resize is a copy, as in OpenCV.
pub fn resize_bilinear_cv2(src: &DepthMap, out: ImageSize) -> Result<DepthMap, MetricsError> {
    let in_size = src.size();
    if in_size.area() == 0 || out.area() == 0 {
        return Err(MetricsError::InvalidParameter(format!(
            "cannot resize {in_size} to {out}: both sizes must be non-empty"
        )));
    }
    if in_size == out {
        return Ok(src.clone());
    }
    let cols = taps(in_size.width, out.width);
    let rows = taps(in_size.height, out.height);

    // Horizontal pass, only for the source rows some output row reads.
    let mut needed = vec![false; in_size.height];
    for t in &rows {
        needed[t.first] = true;
        needed[t.second] = true;
    }
    let mut horizontal = vec![0.0f32; in_size.height * out.width];
    for ((row_in, row_out), _) in src
        .as_slice()
        .chunks_exact(in_size.width)
        .zip(horizontal.chunks_exact_mut(out.width))
        .zip(&needed)
        .filter(|(_, &needed)| needed)
    {
        for (o, t) in row_out.iter_mut().zip(&cols) {
            *o = lerp(row_in[t.first], row_in[t.second], t.frac);
        }
    }

    let mut data = vec![0.0f32; out.area()];
    for (row_out, t) in data.chunks_exact_mut(out.width).zip(&rows) {
        let upper = &horizontal[t.first * out.width..(t.first + 1) * out.width];
        let lower = &horizontal[t.second * out.width..(t.second + 1) * out.width];
        for ((o, &a), &b) in row_out.iter_mut().zip(upper).zip(lower) {
            *o = lerp(a, b, t.frac);
        }
    }
    Ok(DepthMap::from_vec(out, data)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(w: usize, h: usize, f: impl Fn(usize, usize) -> f32) -> DepthMap {
        let data = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| f(r, c))
            .collect();
        DepthMap::from_vec(ImageSize::new(w, h), data).unwrap()
    }

    #[test]
    fn same_size_is_a_copy() {
        let m = map(5, 3, |r, c| (r * 7 + c) as f32 * 0.3);
        assert_eq!(resize_bilinear_cv2(&m, m.size()).unwrap(), m);
    }

    #[test]
    fn constant_map_stays_constant_in_the_interior_and_on_column_borders() {
        let m = map(4, 3, |_, _| 2.5);
        let out = resize_bilinear_cv2(&m, ImageSize::new(9, 7)).unwrap();
        assert!(out.as_slice().iter().all(|&v| (v - 2.5).abs() < 1e-6));
    }

    #[test]
    fn linear_ramp_is_reproduced_between_half_pixel_centres() {
        // A ramp in x is linear, so bilinear sampling returns it exactly at src = (d+0.5)·s − 0.5,
        // and clamps to the border values outside [0, W−1].
        let m = map(4, 2, |_, c| c as f32);
        let out = resize_bilinear_cv2(&m, ImageSize::new(8, 2)).unwrap();
        let expected = [0.0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0];
        for (c, e) in expected.iter().enumerate() {
            assert!(
                (out.get(0, c) - e).abs() < 1e-6,
                "col {c}: {}",
                out.get(0, c)
            );
        }
    }

    #[test]
    fn downscale_picks_midpoints() {
        let m = map(6, 1, |_, c| c as f32);
        let out = resize_bilinear_cv2(&m, ImageSize::new(3, 1)).unwrap();
        assert_eq!(out.as_slice(), &[0.5, 2.5, 4.5]);
    }

    #[test]
    fn empty_sizes_are_rejected() {
        let m = map(2, 2, |_, _| 1.0);
        assert!(resize_bilinear_cv2(&m, ImageSize::new(0, 3)).is_err());
    }
}
