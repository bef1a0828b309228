//! Medians with the two conventions the reference code mixes.

use serde::{Deserialize, Serialize};

/// How the median of an even number of values is defined.
///
/// The official code uses both: `np.median` (evaluation scripts) averages the two middle
/// values, `torch.median` (refiner LiDAR ratio) returns the lower one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Median {
    /// `np.median`: the mean of the two middle values for even counts, computed in f32.
    NumpyMean,
    /// `torch.median`: the lower of the two middle values for even counts.
    TorchLower,
}

impl Median {
    /// The median of `values` (reordered in place, O(n) selection); `None` when empty.
    ///
    /// Like numpy and torch, any NaN in the input makes the result NaN.
    pub fn of_mut(self, values: &mut [f32]) -> Option<f32> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        if values.iter().any(|v| v.is_nan()) {
            return Some(f32::NAN);
        }
        let upper_idx = n / 2;
        let (left, &mut upper, _) = values.select_nth_unstable_by(upper_idx, f32::total_cmp);
        if n % 2 == 1 {
            return Some(upper);
        }
        // Even count: the lower middle value is the largest element of the left partition.
        let lower = left.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        Some(match self {
            // np.median takes np.mean of the two middle values: an f32 sum, then / 2.
            Median::NumpyMean => (lower + upper) / 2.0,
            Median::TorchLower => lower,
        })
    }

    /// The median of a copy of `values`; `None` when empty.
    pub fn of(self, values: &[f32]) -> Option<f32> {
        self.of_mut(&mut values.to_vec())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn odd_count_is_the_middle_value_in_both_conventions() {
        let v = [5.0, 1.0, 3.0, 9.0, 7.0];
        assert_eq!(Median::NumpyMean.of(&v), Some(5.0));
        assert_eq!(Median::TorchLower.of(&v), Some(5.0));
    }

    #[test]
    fn even_count_differs_between_conventions() {
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(Median::NumpyMean.of(&v), Some(2.5));
        assert_eq!(Median::TorchLower.of(&v), Some(2.0));
    }

    #[test]
    fn empty_and_nan() {
        assert_eq!(Median::NumpyMean.of(&[]), None);
        assert!(Median::TorchLower
            .of(&[1.0, f32::NAN, 2.0])
            .unwrap()
            .is_nan());
    }

    #[test]
    fn matches_a_full_sort_on_many_sizes() {
        let mut state = 12345u32;
        for n in 1..60usize {
            let v: Vec<f32> = (0..n)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 8) as f32 / 1000.0
                })
                .collect();
            let mut sorted = v.clone();
            sorted.sort_by(f32::total_cmp);
            let (lo, hi) = (sorted[(n - 1) / 2], sorted[n / 2]);
            assert_eq!(Median::TorchLower.of(&v), Some(lo), "n={n}");
            assert_eq!(Median::NumpyMean.of(&v), Some((lo + hi) / 2.0), "n={n}");
        }
    }
}
