//! float32 sums and means that follow numpy's pairwise summation.
//!
//! numpy reduces a contiguous f32 array with a recursive pairwise sum: blocks of at most 128
//! values are summed with 8 interleaved accumulators, larger ranges are split in two at a
//! multiple of 8. Reproducing that order (in f32) keeps our per-image metrics within a few
//! ulps of the official ones instead of drifting with the pixel count.

/// Largest block summed with the 8-accumulator loop (numpy's `PW_BLOCKSIZE`).
const PAIRWISE_BLOCK: usize = 128;

/// numpy's pairwise f32 sum of `values`, in numpy's order.
pub fn pairwise_sum_f32(values: &[f32]) -> f32 {
    let n = values.len();
    if n < 8 {
        values.iter().fold(0.0f32, |acc, &v| acc + v)
    } else if n <= PAIRWISE_BLOCK {
        let mut r = [0.0f32; 8];
        r.copy_from_slice(&values[..8]);
        let unrolled_end = n - n % 8;
        for chunk in values[8..unrolled_end].chunks_exact(8) {
            for (acc, &v) in r.iter_mut().zip(chunk) {
                *acc += v;
            }
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &v in &values[unrolled_end..] {
            res += v;
        }
        res
    } else {
        let mut half = n / 2;
        half -= half % 8;
        pairwise_sum_f32(&values[..half]) + pairwise_sum_f32(&values[half..])
    }
}

/// `np.mean` of an f32 array: the pairwise f32 sum divided by the count, rounded to f32.
///
/// Returns NaN for an empty slice, like numpy; callers reject empty masks before this.
pub fn numpy_mean_f32(values: &[f32]) -> f32 {
    // numpy divides the f32 sum by an intp count in f64 and casts back; for counts below 2^24
    // that equals the correctly rounded f32 quotient.
    (f64::from(pairwise_sum_f32(values)) / values.len() as f64) as f32
}

/// Mean of `values` mapped through `f`, evaluated exactly like `np.mean(f(values))` in f32.
pub(crate) fn numpy_mean_map<T: Copy>(values: &[T], f: impl Fn(T) -> f32) -> f32 {
    let mapped: Vec<f32> = values.iter().map(|&v| f(v)).collect();
    numpy_mean_f32(&mapped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sums_are_sequential() {
        assert_eq!(pairwise_sum_f32(&[]), 0.0);
        assert_eq!(pairwise_sum_f32(&[1.0, 2.0, 3.0]), 6.0);
    }

    #[test]
    fn pairwise_is_closer_to_exact_than_sequential_on_a_long_sum() {
        // 10^6 copies of 0.1: sequential f32 accumulation drifts by percent; pairwise does not.
        let v = vec![0.1f32; 1_000_000];
        let exact = 0.1f32 as f64 * 1e6;
        let seq = v.iter().fold(0.0f32, |a, &x| a + x) as f64;
        let pw = pairwise_sum_f32(&v) as f64;
        assert!((pw - exact).abs() / exact < 1e-6, "pairwise {pw}");
        assert!((seq - exact).abs() / exact > 1e-3, "sequential {seq}");
    }

    #[test]
    fn block_order_is_numpys_interleaved_accumulators() {
        // 17 values: accumulators r[j] = v[j] + v[8 + j], the tree
        // ((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7)), then v[16]. With v0 = 2^24 every other value
        // is 1: sequential f32 summation loses every +1, the pairwise order keeps most.
        let mut v = vec![1.0f32; 17];
        v[0] = 16_777_216.0;
        let r: Vec<f32> = (0..8).map(|j| v[j] + v[8 + j]).collect();
        let tree = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        let expected = tree + v[16];
        assert_eq!(pairwise_sum_f32(&v), expected);
        let sequential = v.iter().fold(0.0f32, |a, &x| a + x);
        assert_eq!(sequential, 16_777_216.0, "every +1 is lost sequentially");
        assert!(expected > sequential);
    }

    #[test]
    fn mean_of_constant_is_exact() {
        assert_eq!(numpy_mean_f32(&[0.25; 1000]), 0.25);
        assert!(numpy_mean_f32(&[]).is_nan());
    }
}
