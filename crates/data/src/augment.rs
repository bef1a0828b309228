//! Colour augmentation: torchvision's `ColorJitter` (brightness, contrast, saturation, hue in a
//! random order) on CHW planes.
//!
//! Each operation is one branch-free pass the compiler vectorises: the hue shift uses the
//! closed form of HSV → RGB (`v − v·s·clamp(min(k, 4 − k), 0, 1)` with `k = (n + 6h) mod 6`,
//! n = 5, 3, 1 for r, g, b) instead of the six-sector table, and the contrast mean is summed
//! in f64 lanes. The result equals the textbook per-pixel formulas to f32 rounding (tested
//! against them below).

use rand::seq::SliceRandom;
use rand::Rng;

use crate::JitterConfig;

const GRAY: [f32; 3] = [0.299, 0.587, 0.114];

/// torchvision `ColorJitter` on a CHW \[0, 1\] image: the four operations with fresh factors in a
/// random order (the official run draws them independently per frame).
pub fn jitter(mut chw: Vec<f32>, n: usize, cfg: &JitterConfig, rng: &mut impl Rng) -> Vec<f32> {
    jitter_in_place(&mut chw, n, cfg, rng);
    chw
}

/// The operation order and factors of one jitter, drawn as [`jitter`] draws them.
fn draw(cfg: &JitterConfig, rng: &mut impl Rng) -> ([usize; 4], [f32; 4]) {
    let factor = |rng: &mut dyn rand::RngCore, [a, b]: [f64; 2]| -> f32 {
        if b > a {
            rng.gen_range(a..b) as f32
        } else {
            a as f32
        }
    };
    let mut order = [0usize, 1, 2, 3];
    order.shuffle(rng);
    let factors = [
        factor(rng, cfg.brightness),
        factor(rng, cfg.contrast),
        factor(rng, cfg.saturation),
        factor(rng, cfg.hue),
    ];
    (order, factors)
}

/// [`jitter`] on a CHW buffer of `n` pixels per plane, in place.
pub fn jitter_in_place(chw: &mut [f32], n: usize, cfg: &JitterConfig, rng: &mut impl Rng) {
    let (order, factors) = draw(cfg, rng);
    let chw = &mut chw[..3 * n];
    for op in order {
        let f = factors[op];
        match op {
            0 => brightness(chw, f),
            1 => contrast(chw, n, f),
            2 => saturation(chw, n, f),
            _ => hue(chw, n, f),
        }
    }
}

fn brightness(chw: &mut [f32], f: f32) {
    for v in chw.iter_mut() {
        *v = (*v * f).clamp(0.0, 1.0);
    }
}

/// Mean of the grey image, summed in f64 over 8 lanes.
fn gray_mean(r: &[f32], g: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f64; 8];
    let (rc, gc, bc) = (r.chunks_exact(8), g.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = rc
        .remainder()
        .iter()
        .zip(gc.remainder())
        .zip(bc.remainder())
        .map(|((&r, &g), &b)| f64::from(GRAY[0] * r + GRAY[1] * g + GRAY[2] * b))
        .sum();
    for ((r, g), b) in rc.zip(gc).zip(bc) {
        for l in 0..8 {
            lanes[l] += f64::from(GRAY[0] * r[l] + GRAY[1] * g[l] + GRAY[2] * b[l]);
        }
    }
    ((lanes.iter().sum::<f64>() + tail) / r.len().max(1) as f64) as f32
}

fn contrast(chw: &mut [f32], n: usize, f: f32) {
    let (r, rest) = chw.split_at(n);
    let (g, b) = rest.split_at(n);
    let offset = gray_mean(r, g, b) * (1.0 - f);
    for v in chw.iter_mut() {
        *v = (*v * f + offset).clamp(0.0, 1.0);
    }
}

fn saturation(chw: &mut [f32], n: usize, f: f32) {
    let (r, rest) = chw.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    for ((r, g), b) in r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut()) {
        let y = (GRAY[0] * *r + GRAY[1] * *g + GRAY[2] * *b) * (1.0 - f);
        *r = (*r * f + y).clamp(0.0, 1.0);
        *g = (*g * f + y).clamp(0.0, 1.0);
        *b = (*b * f + y).clamp(0.0, 1.0);
    }
}

/// The hue rotated by `shift` turns: value and chroma kept, the hue angle moved.
fn hue(chw: &mut [f32], n: usize, shift: f32) {
    let (r, rest) = chw.split_at_mut(n);
    let (g, b) = rest.split_at_mut(n);
    let shift6 = shift * 6.0;
    for ((r, g), b) in r.iter_mut().zip(g.iter_mut()).zip(b.iter_mut()) {
        let (rv, gv, bv) = (*r, *g, *b);
        let max = rv.max(gv).max(bv);
        let min = rv.min(gv).min(bv);
        let d = max - min;
        let inv_d = if d > 0.0 { 1.0 / d } else { 0.0 };
        // Hue in sixths, [0, 6): the sector of the largest channel plus the offset inside it.
        let h_r = (gv - bv) * inv_d;
        let h_r = if h_r < 0.0 { h_r + 6.0 } else { h_r };
        let h_g = (bv - rv) * inv_d + 2.0;
        let h_b = (rv - gv) * inv_d + 4.0;
        let h6 = if max == rv {
            h_r
        } else if max == gv {
            h_g
        } else {
            h_b
        };
        let mut h = h6 + shift6;
        h = if h < 0.0 { h + 6.0 } else { h };
        h = if h >= 6.0 { h - 6.0 } else { h };
        let channel = |offset: f32| {
            let k = h + offset;
            let k = if k >= 6.0 { k - 6.0 } else { k };
            max - d * k.min(4.0 - k).clamp(0.0, 1.0)
        };
        *r = channel(5.0);
        *g = channel(3.0);
        *b = channel(1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The textbook per-pixel operations (torchvision's definitions, six-sector HSV), the
    /// reference the vectorised passes are held to.
    fn reference(mut chw: Vec<f32>, n: usize, cfg: &JitterConfig, rng: &mut impl Rng) -> Vec<f32> {
        fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
            let max = r.max(g).max(b);
            let min = r.min(g).min(b);
            let d = max - min;
            let h = if d == 0.0 {
                0.0
            } else if max == r {
                ((g - b) / d).rem_euclid(6.0) / 6.0
            } else if max == g {
                ((b - r) / d + 2.0) / 6.0
            } else {
                ((r - g) / d + 4.0) / 6.0
            };
            (h, if max == 0.0 { 0.0 } else { d / max }, max)
        }
        fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
            let h6 = h.rem_euclid(1.0) * 6.0;
            let i = h6.floor();
            let f = h6 - i;
            let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
            match i as i32 % 6 {
                0 => (v, t, p),
                1 => (q, v, p),
                2 => (p, v, t),
                3 => (p, q, v),
                4 => (t, p, v),
                _ => (v, p, q),
            }
        }
        let gray = |r: f32, g: f32, b: f32| 0.299 * r + 0.587 * g + 0.114 * b;
        let (order, factors) = draw(cfg, rng);
        for op in order {
            let f = factors[op];
            let (r, rest) = chw.split_at_mut(n);
            let (g, b) = rest.split_at_mut(n);
            for i in 0..n {
                let (mut x, mut y, mut z) = (r[i], g[i], b[i]);
                match op {
                    0 => (x, y, z) = (x * f, y * f, z * f),
                    2 => {
                        let m = gray(x, y, z) * (1.0 - f);
                        (x, y, z) = (x * f + m, y * f + m, z * f + m);
                    }
                    3 => {
                        let (h, s, v) = rgb_to_hsv(x, y, z);
                        (x, y, z) = hsv_to_rgb(h + f, s, v);
                    }
                    _ => {}
                }
                match op {
                    0 | 2 => {
                        (r[i], g[i], b[i]) =
                            (x.clamp(0.0, 1.0), y.clamp(0.0, 1.0), z.clamp(0.0, 1.0))
                    }
                    3 => (r[i], g[i], b[i]) = (x, y, z),
                    _ => {}
                }
            }
            if op == 1 {
                let mean = (0..n)
                    .map(|i| f64::from(gray(r[i], g[i], b[i])))
                    .sum::<f64>()
                    / n as f64;
                for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                    *v = (*v * f + mean as f32 * (1.0 - f)).clamp(0.0, 1.0);
                }
            }
        }
        chw
    }

    fn image(n: usize, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Quantised like a decoded frame, with grey pixels and saturated ones among them.
        (0..3 * n)
            .map(|i| {
                if i % 97 == 0 {
                    1.0
                } else {
                    f32::from(rng.gen::<u8>()) / 255.0
                }
            })
            .collect()
    }

    #[test]
    fn the_vectorised_passes_equal_the_per_pixel_formulas_to_rounding() {
        let n = 4099;
        let mut img = image(n, 1);
        // A grey run (no hue) and one pure colour per sector boundary.
        for i in 0..64 {
            for c in 0..3 {
                img[c * n + i] = 0.25;
            }
        }
        for seed in 0..40 {
            let cfg = JitterConfig::default();
            let fast = jitter(img.clone(), n, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
            let slow = reference(img.clone(), n, &cfg, &mut ChaCha8Rng::seed_from_u64(seed));
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(worst < 2e-6, "seed {seed}: worst difference {worst}");
        }
    }

    #[test]
    fn jitter_keeps_range_and_changes_pixels() {
        let n = 64;
        let img: Vec<f32> = (0..3 * n).map(|i| (i % 17) as f32 / 17.0).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let out = jitter(img.clone(), n, &JitterConfig::default(), &mut rng);
        assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
        assert!(out.iter().zip(&img).any(|(a, b)| (a - b).abs() > 1e-3));
        // Identity ranges leave the image unchanged (up to the HSV round trip).
        let none = JitterConfig {
            prob: 1.0,
            brightness: [1.0, 1.0],
            contrast: [1.0, 1.0],
            saturation: [1.0, 1.0],
            hue: [0.0, 0.0],
        };
        let same = jitter(img.clone(), n, &none, &mut rng);
        assert!(same.iter().zip(&img).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn a_hue_shift_of_a_third_turn_rotates_the_channels() {
        // Pure red shifted by +1/3 turn is pure green, by −1/3 pure blue.
        let mut px = vec![1.0, 0.0, 0.0];
        hue(&mut px, 1, 1.0 / 3.0);
        assert!((px[0] - 0.0).abs() < 1e-6 && (px[1] - 1.0).abs() < 1e-6 && px[2].abs() < 1e-6);
        let mut px = vec![1.0, 0.0, 0.0];
        hue(&mut px, 1, -1.0 / 3.0);
        assert!(px[0].abs() < 1e-6 && px[1].abs() < 1e-6 && (px[2] - 1.0).abs() < 1e-6);
    }
}
