//! Checkpoint folders of a run: `checkpoints/step_NNNNNNNN` written atomically (networks,
//! metadata, Adam moments, resume state), `checkpoints/LATEST` naming the newest, pruning to the
//! newest N.

use std::path::{Path, PathBuf};

use fd_nn::checkpoint::LATEST_FILE;
use fd_nn::{CheckpointMeta, FusionModel};

use crate::adam::Adam;
use crate::TrainError;

/// The Adam moments inside a checkpoint folder.
pub(crate) const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// The resume state inside a checkpoint folder.
pub(crate) const STATE_FILE: &str = "train_state.json";

/// The checkpoint folder of the run.
pub fn checkpoints_dir(out_dir: &Path) -> PathBuf {
    out_dir.join("checkpoints")
}

/// The newest complete checkpoint of a run (named by `checkpoints/LATEST`).
pub fn latest_checkpoint(out_dir: &Path) -> Option<PathBuf> {
    let dir = checkpoints_dir(out_dir);
    let name = std::fs::read_to_string(dir.join(LATEST_FILE)).ok()?;
    let p = dir.join(name.trim());
    p.join(STATE_FILE).is_file().then_some(p)
}

/// Replaces `path` with `bytes` atomically (a reader sees the old or the new file, never a
/// part).
pub(crate) fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    fd_kitti::atomic::write_bytes_atomic(path, bytes)?;
    Ok(())
}

/// Writes a checkpoint folder `checkpoints/step_NNNNNNNN` of `out_dir` atomically (weights +
/// `meta`, the optimiser moments, the resume state `state_json`): everything goes into a temp
/// folder that is renamed into place, then `LATEST` is replaced. With `keep > 0` only the
/// newest `keep` checkpoint folders are kept afterwards.
pub(crate) fn write_checkpoint(
    out_dir: &Path,
    step: u64,
    model: &FusionModel,
    meta: &CheckpointMeta,
    opt: &Adam,
    state_json: &[u8],
    keep: usize,
) -> Result<PathBuf, TrainError> {
    let root = checkpoints_dir(out_dir);
    std::fs::create_dir_all(&root).map_err(|e| TrainError::io(&root, e))?;
    let name = format!("step_{step:08}");
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| TrainError::io(&tmp, e))?;
    }
    model.save_checkpoint(&tmp, meta)?;
    opt.save(&tmp.join(OPTIMIZER_FILE))?;
    write_file_atomic(&tmp.join(STATE_FILE), state_json)?;
    if final_dir.exists() {
        std::fs::remove_dir_all(&final_dir).map_err(|e| TrainError::io(&final_dir, e))?;
    }
    std::fs::rename(&tmp, &final_dir).map_err(|e| TrainError::io(&final_dir, e))?;
    write_file_atomic(&root.join(LATEST_FILE), name.as_bytes())?;
    if keep > 0 {
        prune_checkpoints(&root, keep)?;
    }
    Ok(final_dir)
}

/// Removes all but the newest `keep` `step_*` folders of `root` (names sort by step).
fn prune_checkpoints(root: &Path, keep: usize) -> Result<(), TrainError> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .map_err(|e| TrainError::io(root, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("step_"))
        })
        .collect();
    dirs.sort();
    let n = dirs.len().saturating_sub(keep);
    for d in &dirs[..n] {
        std::fs::remove_dir_all(d).map_err(|e| TrainError::io(d, e))?;
    }
    Ok(())
}
