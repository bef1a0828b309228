//! Colour augmentation: torchvision's `ColorJitter` (brightness, contrast, saturation, hue in a
//! random order) on CHW planes.

use rand::seq::SliceRandom;
use rand::Rng;

use crate::data::JitterConfig;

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
    let s = if max == 0.0 { 0.0 } else { d / max };
    (h, s, max)
}

fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = h.rem_euclid(1.0) * 6.0;
    let i = h6.floor();
    let f = h6 - i;
    let p = v * (1.0 - s);
    let q = v * (1.0 - s * f);
    let t = v * (1.0 - s * (1.0 - f));
    match i as i32 % 6 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

fn gray(r: f32, g: f32, b: f32) -> f32 {
    0.299 * r + 0.587 * g + 0.114 * b
}

/// torchvision `ColorJitter` on a CHW \[0, 1\] image: the four operations with fresh factors in a
/// random order (the official run draws them independently per frame).
pub fn jitter(mut chw: Vec<f32>, n: usize, cfg: &JitterConfig, rng: &mut impl Rng) -> Vec<f32> {
    let draw = |rng: &mut dyn rand::RngCore, [a, b]: [f64; 2]| -> f32 {
        if b > a {
            rng.gen_range(a..b) as f32
        } else {
            a as f32
        }
    };
    let mut order = [0usize, 1, 2, 3];
    order.shuffle(rng);
    let factors = [
        draw(rng, cfg.brightness),
        draw(rng, cfg.contrast),
        draw(rng, cfg.saturation),
        draw(rng, cfg.hue),
    ];
    for op in order {
        let f = factors[op];
        let (r, rest) = chw.split_at_mut(n);
        let (g, b) = rest.split_at_mut(n);
        match op {
            0 => {
                for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                    *v = (*v * f).clamp(0.0, 1.0);
                }
            }
            1 => {
                let mean = (0..n).map(|i| gray(r[i], g[i], b[i])).sum::<f32>() / n as f32;
                for v in r.iter_mut().chain(g.iter_mut()).chain(b.iter_mut()) {
                    *v = (*v * f + mean * (1.0 - f)).clamp(0.0, 1.0);
                }
            }
            2 => {
                for i in 0..n {
                    let y = gray(r[i], g[i], b[i]);
                    r[i] = (r[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                    g[i] = (g[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                    b[i] = (b[i] * f + y * (1.0 - f)).clamp(0.0, 1.0);
                }
            }
            _ => {
                for i in 0..n {
                    let (h, s, v) = rgb_to_hsv(r[i], g[i], b[i]);
                    let (nr, ng, nb) = hsv_to_rgb(h + f, s, v);
                    r[i] = nr;
                    g[i] = ng;
                    b[i] = nb;
                }
            }
        }
    }
    chw
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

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
}
