//! Per-image results and their unweighted mean over a split, as the official scripts report.

use serde::{Deserialize, Serialize};

use crate::median::Median;

/// A fixed, named list of metrics ([`crate::EigenMetrics`], [`crate::CompletionMetrics`]).
pub trait MetricSet: Copy {
    /// Column names in the official print order.
    const NAMES: &'static [&'static str];
    /// Values in the order of [`MetricSet::NAMES`].
    fn values(&self) -> Vec<f64>;
    /// Builds the set from values in the order of [`MetricSet::NAMES`] (`v.len() == NAMES.len()`).
    fn from_values(v: &[f64]) -> Self;
}

/// The result of evaluating one image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImageEval<M> {
    /// The metrics of this image.
    pub metrics: M,
    /// Number of pixels evaluated.
    pub n: usize,
    /// Scale ratio applied to the prediction (1 when none).
    pub ratio: f32,
}

/// One image's result with its identifier (e.g. the split line).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageRecord<M> {
    /// Caller-chosen identifier of the image.
    pub id: String,
    /// Its evaluation.
    #[serde(flatten)]
    pub eval: ImageEval<M>,
}

/// Mean metrics over a split plus the scale-ratio statistics the official script prints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SplitSummary<M> {
    /// Number of images averaged.
    pub images: usize,
    /// Unweighted mean over images of each metric (every image counts once, whatever its n).
    pub mean: M,
    /// Median of the per-image ratios (numpy convention).
    pub ratio_median: f64,
    /// Standard deviation of ratio / ratio_median (population std, like `np.std`).
    pub ratio_std_over_median: f64,
}

/// Collects per-image results and averages them over the split.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct MetricsAccumulator<M> {
    records: Vec<ImageRecord<M>>,
}

impl<M: MetricSet> MetricsAccumulator<M> {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self {
            records: Vec::new(),
        }
    }

    /// Adds one image's result.
    pub fn push(&mut self, id: impl Into<String>, eval: ImageEval<M>) {
        self.records.push(ImageRecord {
            id: id.into(),
            eval,
        });
    }

    /// The per-image records in insertion order.
    pub fn records(&self) -> &[ImageRecord<M>] {
        &self.records
    }

    /// Number of images added.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// True when no image was added.
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// The mean over images (`np.array(errors).mean(0)` in f64) and ratio statistics; `None`
    /// when empty.
    pub fn summary(&self) -> Option<SplitSummary<M>> {
        if self.records.is_empty() {
            return None;
        }
        let count = self.records.len() as f64;
        let mut sums = vec![0.0f64; M::NAMES.len()];
        for r in &self.records {
            for (s, v) in sums.iter_mut().zip(r.eval.metrics.values()) {
                *s += v;
            }
        }
        let means: Vec<f64> = sums.iter().map(|s| s / count).collect();
        let ratios: Vec<f32> = self.records.iter().map(|r| r.eval.ratio).collect();
        let ratio_median = f64::from(Median::NumpyMean.of(&ratios).unwrap_or(f32::NAN));
        let normalised: Vec<f64> = ratios
            .iter()
            .map(|&r| f64::from(r) / ratio_median)
            .collect();
        let mean_norm = normalised.iter().sum::<f64>() / count;
        let var = normalised
            .iter()
            .map(|x| (x - mean_norm).powi(2))
            .sum::<f64>()
            / count;
        Some(SplitSummary {
            images: self.records.len(),
            mean: M::from_values(&means),
            ratio_median,
            ratio_std_over_median: var.sqrt(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EigenMetrics;

    fn metrics(x: f64) -> EigenMetrics {
        EigenMetrics::from_values(&[x, 2.0 * x, 3.0 * x, 4.0 * x, 0.5, 0.75, 1.0])
    }

    #[test]
    fn mean_is_unweighted_over_images() {
        let mut acc = MetricsAccumulator::new();
        assert!(acc.summary().is_none());
        acc.push(
            "a",
            ImageEval {
                metrics: metrics(1.0),
                n: 10,
                ratio: 2.0,
            },
        );
        acc.push(
            "b",
            ImageEval {
                metrics: metrics(3.0),
                n: 1000,
                ratio: 2.0,
            },
        );
        let s = acc.summary().unwrap();
        assert_eq!(s.images, 2);
        assert_eq!(s.mean.abs_rel, 2.0);
        assert_eq!(s.mean.rmse, 6.0);
        assert_eq!(s.ratio_median, 2.0);
        assert_eq!(s.ratio_std_over_median, 0.0);
        assert_eq!(acc.records()[1].id, "b");
    }
}
