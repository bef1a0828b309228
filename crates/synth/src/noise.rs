//! Hash-based value noise: deterministic functions of a point and a seed, so a surface point
//! gets the same albedo in every frame whichever ray finds it.

/// A 32-bit integer mix with good avalanche (the "lowbias32" finaliser).
#[inline]
pub(crate) fn mix32(mut h: u32) -> u32 {
    h ^= h >> 16;
    h = h.wrapping_mul(0x7feb_352d);
    h ^= h >> 15;
    h = h.wrapping_mul(0x846c_a68b);
    h ^= h >> 16;
    h
}

/// A hash of a 3-D lattice point and a seed.
#[inline]
pub(crate) fn hash3(x: i64, y: i64, z: i64, seed: u32) -> u32 {
    let h = mix32(seed ^ 0x9e37_79b9);
    let h = mix32(h ^ (x as u32) ^ ((x >> 32) as u32).wrapping_mul(0x85eb_ca6b));
    let h = mix32(h ^ (y as u32).wrapping_mul(0xc2b2_ae35));
    mix32(h ^ (z as u32).wrapping_mul(0x27d4_eb2f))
}

/// A hash in [0, 1).
#[inline]
pub(crate) fn unit3(x: i64, y: i64, z: i64, seed: u32) -> f32 {
    (hash3(x, y, z, seed) >> 8) as f32 * (1.0 / 16_777_216.0)
}

#[inline]
fn fade(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Splits a coordinate into its lattice cell and the faded fraction within it.
#[inline]
fn cell(x: f64) -> (i64, f32) {
    let f = x.floor();
    (f as i64, fade((x - f) as f32))
}

/// Smooth 2-D value noise in [0, 1] with unit lattice spacing.
pub(crate) fn value2(x: f64, y: f64, seed: u32) -> f32 {
    let (ix, fx) = cell(x);
    let (iy, fy) = cell(y);
    let a = lerp(unit3(ix, iy, 0, seed), unit3(ix + 1, iy, 0, seed), fx);
    let b = lerp(
        unit3(ix, iy + 1, 0, seed),
        unit3(ix + 1, iy + 1, 0, seed),
        fx,
    );
    lerp(a, b, fy)
}

/// Smooth 3-D value noise in [0, 1] with unit lattice spacing.
pub(crate) fn value3(x: f64, y: f64, z: f64, seed: u32) -> f32 {
    let (ix, fx) = cell(x);
    let (iy, fy) = cell(y);
    let (iz, fz) = cell(z);
    let plane = |k: i64| {
        let a = lerp(unit3(ix, iy, k, seed), unit3(ix + 1, iy, k, seed), fx);
        let b = lerp(
            unit3(ix, iy + 1, k, seed),
            unit3(ix + 1, iy + 1, k, seed),
            fx,
        );
        lerp(a, b, fy)
    };
    lerp(plane(iz), plane(iz + 1), fz)
}

/// How much of a texture detail of size `size_m` survives a footprint of `footprint_m`: 1 while
/// the detail spans at least three footprints, fading to 0 at one and a half (a cheap stand-in
/// for the pixel's box filter, which would average it to its mean).
#[inline]
pub(crate) fn detail(size_m: f64, footprint_m: f64) -> f32 {
    if footprint_m <= 0.0 {
        return 1.0;
    }
    ((size_m / footprint_m - 1.5) / 1.5).clamp(0.0, 1.0) as f32
}

/// Fractal 2-D noise in [0, 1]: `octaves` layers, the first with wavelength `wavelength_m`,
/// each next one half as long and half as strong; layers finer than the footprint fade to their
/// mean.
pub(crate) fn fbm2(
    x: f64,
    y: f64,
    wavelength_m: f64,
    octaves: u32,
    seed: u32,
    footprint_m: f64,
) -> f32 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let mut lambda = wavelength_m;
    for o in 0..octaves {
        let keep = detail(lambda, footprint_m);
        if keep > 0.0 {
            let v = value2(x / lambda, y / lambda, seed.wrapping_add(o * 0x51ed));
            sum += amp * (keep * v + (1.0 - keep) * 0.5);
        } else {
            sum += amp * 0.5;
        }
        norm += amp;
        amp *= 0.5;
        lambda *= 0.5;
    }
    sum / norm
}

/// Fractal 3-D noise in [0, 1], as [`fbm2`].
pub(crate) fn fbm3(
    p: [f64; 3],
    wavelength_m: f64,
    octaves: u32,
    seed: u32,
    footprint_m: f64,
) -> f32 {
    let mut sum = 0.0;
    let mut norm = 0.0;
    let mut amp = 1.0;
    let mut lambda = wavelength_m;
    for o in 0..octaves {
        let keep = detail(lambda, footprint_m);
        if keep > 0.0 {
            let v = value3(
                p[0] / lambda,
                p[1] / lambda,
                p[2] / lambda,
                seed.wrapping_add(o * 0x51ed),
            );
            sum += amp * (keep * v + (1.0 - keep) * 0.5);
        } else {
            sum += amp * 0.5;
        }
        norm += amp;
        amp *= 0.5;
        lambda *= 0.5;
    }
    sum / norm
}

/// `∫₀ˣ` of the periodic indicator of `[0, width)` modulo `period`.
#[inline]
fn stripe_integral(x: f64, period: f64, width: f64) -> f64 {
    let k = (x / period).floor();
    k * width + (x - k * period).min(width)
}

/// The fraction of the footprint `[x − f/2, x + f/2]` covered by the stripes
/// `[start + k·period, start + k·period + width)`: the exact 1-D box filter of the stripes (the
/// plain indicator when `footprint_m` is 0).
#[inline]
pub(crate) fn stripes(x: f64, period: f64, start: f64, width: f64, footprint_m: f64) -> f32 {
    let x = x - start;
    if footprint_m <= 1e-9 {
        return f32::from(u8::from(x.rem_euclid(period) < width));
    }
    let a = x - footprint_m / 2.0;
    let b = x + footprint_m / 2.0;
    ((stripe_integral(b, period, width) - stripe_integral(a, period, width)) / footprint_m) as f32
}

/// The fraction of the footprint around `x` inside `[lo, hi]`.
#[inline]
pub(crate) fn interval(x: f64, lo: f64, hi: f64, footprint_m: f64) -> f32 {
    if footprint_m <= 1e-9 {
        return f32::from(u8::from(x >= lo && x <= hi));
    }
    let a = (x - footprint_m / 2.0).max(lo);
    let b = (x + footprint_m / 2.0).min(hi);
    ((b - a).max(0.0) / footprint_m) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_continuous_and_seeded() {
        let mut max_step = 0.0f32;
        let mut lo = f32::MAX;
        let mut hi = f32::MIN;
        for i in 0..2000 {
            let x = -37.3 + i as f64 * 0.01;
            let a = value3(x, 2.7, -5.1, 7);
            let b = value3(x + 0.001, 2.7, -5.1, 7);
            max_step = max_step.max((a - b).abs());
            lo = lo.min(a);
            hi = hi.max(a);
            assert!((0.0..=1.0).contains(&fbm2(x, 0.3, 0.7, 4, 3, 0.0)));
        }
        // Continuous: a 1 mm step never jumps by more than a few thousandths.
        assert!(max_step < 0.005, "{max_step}");
        // Not constant: spans most of [0, 1] over 20 lattice cells.
        assert!(hi - lo > 0.5, "{lo}..{hi}");
        assert_ne!(value2(0.5, 0.5, 1), value2(0.5, 0.5, 2));
    }

    #[test]
    fn filtered_stripes_are_the_box_filter() {
        // Stripes 1 wide every 4: brute-force box filter against the analytic one.
        for i in 0..400 {
            let x = -7.0 + i as f64 * 0.037;
            for fp in [0.3, 1.0, 2.5, 9.0] {
                let n = 4000;
                let mut hits = 0;
                for k in 0..n {
                    let s = x - fp / 2.0 + fp * (k as f64 + 0.5) / n as f64;
                    if (s - 0.5).rem_euclid(4.0) < 1.0 {
                        hits += 1;
                    }
                }
                let brute = hits as f32 / n as f32;
                let exact = stripes(x, 4.0, 0.5, 1.0, fp);
                assert!(
                    (brute - exact).abs() < 2e-3,
                    "x {x} fp {fp}: {brute} {exact}"
                );
            }
        }
        // Wide footprints converge to the duty cycle; zero footprint is the indicator.
        assert!((stripes(3.3, 4.0, 0.5, 1.0, 400.0) - 0.25).abs() < 0.01);
        assert_eq!(stripes(0.7, 4.0, 0.5, 1.0, 0.0), 1.0);
        assert_eq!(interval(0.0, -1.0, 1.0, 4.0), 0.5);
        // Octaves finer than the footprint fade to the mean.
        assert_eq!(fbm2(1.3, 2.2, 0.1, 3, 9, 10.0), 0.5);
        assert_eq!(detail(1.0, 0.0), 1.0);
    }
}
