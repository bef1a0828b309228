//! Text tables and JSON for evaluation results.

use serde::{Deserialize, Serialize};

use crate::accumulate::{ImageRecord, MetricSet, MetricsAccumulator, SplitSummary};
use crate::MetricsError;

/// Layout of [`format_table`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TableStyle {
    /// A GitHub-flavoured markdown table.
    Markdown,
    /// Fixed-width columns for a terminal.
    Plain,
}

/// A table with one row per `(label, metrics)` and one column per metric, 3 decimals (the
/// precision of the official print-out and of the paper's tables).
pub fn format_table<M: MetricSet>(rows: &[(&str, M)], style: TableStyle) -> String {
    let label_width = rows
        .iter()
        .map(|(l, _)| l.chars().count())
        .chain(std::iter::once(0))
        .max()
        .unwrap_or(0);
    let col_width = M::NAMES.iter().map(|n| n.len()).max().unwrap_or(0).max(8);
    let mut out = String::new();
    match style {
        TableStyle::Markdown => {
            out.push_str(&format!("| {:label_width$} |", ""));
            for name in M::NAMES {
                out.push_str(&format!(" {name:>col_width$} |"));
            }
            out.push('\n');
            out.push_str(&format!("|{}|", "-".repeat(label_width + 2)));
            for _ in M::NAMES {
                out.push_str(&format!("{}:|", "-".repeat(col_width + 1)));
            }
            out.push('\n');
            for (label, m) in rows {
                out.push_str(&format!("| {label:label_width$} |"));
                for v in m.values() {
                    out.push_str(&format!(" {v:>col_width$.3} |"));
                }
                out.push('\n');
            }
        }
        TableStyle::Plain => {
            out.push_str(&format!("{:label_width$}", ""));
            for name in M::NAMES {
                out.push_str(&format!("  {name:>col_width$}"));
            }
            out.push('\n');
            for (label, m) in rows {
                out.push_str(&format!("{label:label_width$}"));
                for v in m.values() {
                    out.push_str(&format!("  {v:>col_width$.3}"));
                }
                out.push('\n');
            }
        }
    }
    out
}

/// Everything an evaluation run reports: its settings, the split mean and every image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport<C, M> {
    /// The evaluation settings used ([`crate::EigenConfig`] or [`crate::CompletionConfig`]).
    pub config: C,
    /// Mean over images; `None` when no image was evaluated.
    pub summary: Option<SplitSummary<M>>,
    /// Per-image results in evaluation order.
    pub images: Vec<ImageRecord<M>>,
}

impl<C: Serialize, M: MetricSet + Serialize> EvalReport<C, M> {
    /// Collects the report of an accumulator.
    pub fn new(config: C, acc: &MetricsAccumulator<M>) -> Self {
        Self {
            config,
            summary: acc.summary(),
            images: acc.records().to_vec(),
        }
    }

    /// Pretty-printed JSON.
    pub fn to_json(&self) -> Result<String, MetricsError> {
        Ok(serde_json::to_string_pretty(self)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EigenConfig, EigenMetrics, ImageEval};

    fn m() -> EigenMetrics {
        EigenMetrics::from_values(&[0.1156, 0.903, 4.863, 0.193, 0.877, 0.959, 0.981])
    }

    #[test]
    fn tables_have_one_column_per_metric() {
        let md = format_table(&[("ours", m())], TableStyle::Markdown);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 3);
        assert!(lines[0].contains("abs_rel") && lines[0].contains("a3"));
        assert_eq!(lines[2].matches('|').count(), 9, "{md}");
        assert!(
            lines[2].contains("0.116") && lines[2].contains("4.863"),
            "{md}"
        );
        let plain = format_table(&[("ours", m())], TableStyle::Plain);
        assert_eq!(plain.lines().nth(1).unwrap().split_whitespace().count(), 8);
    }

    #[test]
    fn report_round_trips_through_json() {
        let mut acc = MetricsAccumulator::new();
        acc.push(
            "2011_09_26/x 69 l",
            ImageEval {
                metrics: m(),
                n: 5,
                ratio: 1.5,
            },
        );
        let report = EvalReport::new(EigenConfig::default(), &acc);
        let json = report.to_json().unwrap();
        assert!(
            json.contains("\"median_gt\"") && json.contains("\"ratio\": 1.5"),
            "{json}"
        );
        let back: EvalReport<EigenConfig, EigenMetrics> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, report);
    }
}
