//! A model over a KITTI depth-completion val selection, scored in memory: the loader thread reads
//! and preprocesses the next frame while the network runs, and each prediction is scored as
//! `fd_eval` scores submission files.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::Path;

use fd_eval::{CompletionEval, Report};
use fd_kitti::completion::{submission_stem, CompletionFrame};

use crate::{run_stream_to, FrameSource, InferError, Predictor, StreamOptions, StreamSummary};

/// Scores `predictor` on the val selection of the completion root `root` with `eval`;
/// `progress` is called after each frame. The first frame that fails or cannot be scored
/// stops the run with its error.
pub fn evaluate_completion(
    predictor: &Predictor,
    root: &Path,
    mut eval: CompletionEval,
    progress: &mut dyn FnMut(),
) -> Result<(Report, StreamSummary), InferError> {
    let (dataset, frames) = fd_eval::val_selection(root)?;
    let by_name: HashMap<String, &CompletionFrame> =
        frames.iter().map(|f| (submission_stem(f), f)).collect();
    let mut failure: Option<InferError> = None;
    let mut score = |r: &crate::FrameReport| {
        let scored = (|| -> Result<(), InferError> {
            let frame = by_name.get(r.name).ok_or_else(|| InferError::Frame {
                frame: r.name.to_owned(),
                reason: "not a val-selection frame".into(),
            })?;
            let (pred, _) = r.outcome.map_err(|e| InferError::Frame {
                frame: r.name.to_owned(),
                reason: e.to_string(),
            })?;
            let gt = dataset.read_gt(frame)?;
            eval.push(frame, &pred.depth_m, &gt, &format!("prediction of {frame}"))?;
            Ok(())
        })();
        progress();
        match scored {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                failure = Some(e);
                ControlFlow::Break(())
            }
        }
    };
    let summary = run_stream_to(
        predictor,
        FrameSource::completion(&dataset, &frames),
        None,
        &StreamOptions::default(),
        &mut score,
    )?;
    if let Some(e) = failure {
        return Err(e);
    }
    Ok((eval.finish()?, summary))
}
