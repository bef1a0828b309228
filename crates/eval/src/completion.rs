//! The completion evaluation of a KITTI depth-completion val selection, whatever the predictions
//! come from (submission-named files, or a model in memory).

use std::path::{Path, PathBuf};

use fd_geom::DepthMap;
use fd_kitti::completion::{
    submission_file_name, CompletionDataset, CompletionFrame, CompletionSet,
};
use fd_metrics::{completion_metrics, CompletionConfig, CompletionMetrics, MetricsAccumulator};

use crate::report::{create_image_dir, report, write_images, Report};
use crate::EvalError;

/// The val selection of a completion root and its frames (an empty selection is an error).
pub fn val_selection(root: &Path) -> Result<(CompletionDataset, Vec<CompletionFrame>), EvalError> {
    let dataset = CompletionDataset::selection_only(root);
    let frames = dataset.frames(CompletionSet::ValSelection)?;
    if frames.is_empty() {
        return Err(EvalError::EmptySelection {
            root: root.to_owned(),
        });
    }
    Ok((dataset, frames))
}

/// Per-frame completion metrics, the first frames' images, then the report.
#[derive(Debug)]
pub struct CompletionEval {
    cfg: CompletionConfig,
    acc: MetricsAccumulator<CompletionMetrics>,
    images: Option<PathBuf>,
    num_images: usize,
    pushed: usize,
}

impl CompletionEval {
    /// An empty evaluation; images of the first `num_images` frames go to `images` (created).
    pub fn new(
        cfg: CompletionConfig,
        images: Option<&Path>,
        num_images: usize,
    ) -> Result<Self, EvalError> {
        create_image_dir(images)?;
        Ok(Self {
            cfg,
            acc: MetricsAccumulator::new(),
            images: images.map(Path::to_owned),
            num_images,
            pushed: 0,
        })
    }

    /// Scores the prediction `pred_m` of `frame` (named `source` in messages) against `gt_m`.
    pub fn push(
        &mut self,
        frame: &CompletionFrame,
        pred_m: &DepthMap,
        gt_m: &DepthMap,
        source: &str,
    ) -> Result<(), EvalError> {
        if pred_m.size() != gt_m.size() {
            return Err(EvalError::SizeMismatch {
                source_name: source.to_owned(),
                pred: pred_m.size(),
                frame: frame.to_string(),
                gt: gt_m.size(),
            });
        }
        let e =
            completion_metrics(pred_m, gt_m, &self.cfg).map_err(|cause| EvalError::Metrics {
                what: source.to_owned(),
                cause,
            })?;
        if let Some(dir) = &self.images {
            if self.pushed < self.num_images {
                let stem = format!("{:06}", self.pushed);
                write_images(dir, &stem, &pred_m.scaled(e.ratio), gt_m)?;
            }
        }
        self.acc.push(frame.to_string(), e);
        self.pushed += 1;
        Ok(())
    }

    /// The table and the JSON report.
    pub fn finish(self) -> Result<Report, EvalError> {
        report(&self.acc, self.cfg, "val_selection_cropped")
    }
}

/// Completion metrics of the submission-named predictions in `pred_dir` on the val selection of
/// `root`; `progress` is called after each frame.
pub fn evaluate_val_selection(
    root: &Path,
    pred_dir: &Path,
    mut eval: CompletionEval,
    progress: &mut dyn FnMut(),
) -> Result<Report, EvalError> {
    let (dataset, frames) = val_selection(root)?;
    for f in &frames {
        let gt = dataset.read_gt(f)?;
        let pred_path = pred_dir.join(submission_file_name(f));
        let pred = fd_kitti::depth_io::read_depth(&pred_path)?;
        eval.push(f, &pred, &gt, &pred_path.display().to_string())?;
        progress();
    }
    eval.finish()
}
