//! What an evaluation run gives back: the printed table and the JSON report, and the colour
//! images of the first frames.

use std::path::Path;

use fd_geom::DepthMap;
use fd_kitti::colormap::{colorize_error, write_colormap_png, ColorizeOptions, ErrorMapOptions};
use fd_metrics::{format_table, EvalReport, MetricSet, MetricsAccumulator, TableStyle};

use crate::EvalError;

/// The outcome of an evaluation run.
#[derive(Debug, Clone)]
pub struct Report {
    /// The metrics table (markdown) with the image count and the scale-ratio spread.
    pub table: String,
    /// The JSON report (configuration, per-image metrics, summary).
    pub json: String,
    /// Things a person should know that did not stop the run (e.g. a prediction resized
    /// across aspect ratios), one line each.
    pub warnings: Vec<String>,
}

/// The table and JSON report of an accumulator under `label`.
pub fn report<C: serde::Serialize, M: MetricSet + serde::Serialize>(
    acc: &MetricsAccumulator<M>,
    cfg: C,
    label: &str,
) -> Result<Report, EvalError> {
    let summary = acc.summary().ok_or(EvalError::NothingEvaluated)?;
    let mut table = format_table(&[(label, summary.mean)], TableStyle::Markdown);
    table.push_str(&format!(
        "\n{} images; scale ratio median {:.3}, std/median {:.3}",
        summary.images, summary.ratio_median, summary.ratio_std_over_median
    ));
    let json = EvalReport::new(cfg, acc)
        .to_json()
        .map_err(|cause| EvalError::Report { cause })?;
    Ok(Report {
        table,
        json,
        warnings: Vec::new(),
    })
}

/// Colour images of one evaluated frame under `dir`: `{stem}_pred.png` (prediction),
/// `{stem}_gt.png` (GT, sparse) and `{stem}_error.png` (error map).
pub fn write_images(
    dir: &Path,
    stem: &str,
    pred_m: &DepthMap,
    gt_m: &DepthMap,
) -> Result<(), EvalError> {
    let opts = ColorizeOptions::default();
    write_colormap_png(&dir.join(format!("{stem}_pred.png")), pred_m, &opts)?;
    write_colormap_png(&dir.join(format!("{stem}_gt.png")), gt_m, &opts)?;
    let err = colorize_error(pred_m, gt_m, &ErrorMapOptions::default()).map_err(|cause| {
        EvalError::Image {
            what: format!("error image {stem}"),
            cause,
        }
    })?;
    fd_kitti::image_io::write_png(&dir.join(format!("{stem}_error.png")), &err)?;
    Ok(())
}

/// Creates the image folder when one is asked for.
pub(crate) fn create_image_dir(dir: Option<&Path>) -> Result<(), EvalError> {
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir).map_err(|e| EvalError::io(dir, e))?;
    }
    Ok(())
}
