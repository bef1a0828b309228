//! The part of a run configuration both stages share, flattened into each stage's config (its
//! keys sit at the top level of the JSON/TOML file, next to the stage's own), and the optimiser
//! settings with the official schedule.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use fd_kitti::split::read_split;
use fd_kitti::FrameRef;

use crate::data::DataConfig;
use crate::eval::GtSource;
use crate::run::replicas::Replicas;
use crate::settings::{check_data, invalid, positive};
use crate::TrainError;

/// Reads the JSON file `path` as a `T` (unknown keys are errors where `T` denies them); the
/// error names the file.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| TrainError::json(path.display(), e))
}

/// Optimiser settings; the schedule is derived from the batch size unless overridden.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Samples per step (official default 5; the paper uses 8).
    pub batch_size: usize,
    /// Override of 136 // bs.
    pub epochs: Option<u64>,
    /// Override of 1e-4·bs/8.
    pub lr: Option<f64>,
    /// Override of int(80/bs) (epochs between ×0.1 decays).
    pub lr_step_epochs: Option<u64>,
    /// Stop after this many optimiser steps in total (None = the whole schedule).
    pub max_steps: Option<u64>,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self {
            batch_size: 5,
            epochs: None,
            lr: None,
            lr_step_epochs: None,
            max_steps: None,
        }
    }
}

/// The derived schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Number of epochs.
    pub epochs: u64,
    /// Initial learning rate.
    pub lr: f64,
    /// StepLR period in epochs.
    pub lr_step_epochs: u64,
    /// StepLR factor (0.1).
    pub lr_gamma: f64,
}

impl Schedule {
    /// Learning rate during `epoch` (0-based).
    pub fn lr_at(&self, epoch: u64) -> f64 {
        self.lr
            * self
                .lr_gamma
                .powi((epoch / self.lr_step_epochs.max(1)) as i32)
    }
}

impl OptimConfig {
    /// epochs = 136 // bs, lr = 1e-4·bs/8, ×0.1 every int(80/bs) epochs (reference §10.1).
    pub fn schedule(&self) -> Schedule {
        let bs = self.batch_size.max(1) as u64;
        Schedule {
            epochs: self.epochs.unwrap_or((136 / bs).max(1)),
            lr: self.lr.unwrap_or(1e-4 * bs as f64 / 8.0),
            lr_step_epochs: self.lr_step_epochs.unwrap_or((80 / bs).max(1)),
            lr_gamma: 0.1,
        }
    }
}

/// The settings every run has, whichever stage it trains. Stage configs hold it as
/// `#[serde(flatten)] common` and keep `deny_unknown_fields` themselves: serde then rejects
/// every key that neither the stage config nor this struct takes (a flattened struct takes only
/// its own field names), so this struct must not deny unknown keys itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RunCommon {
    /// KITTI raw root.
    pub data_dir: PathBuf,
    /// Training split file.
    pub train_split: PathBuf,
    /// Held-out validation split (never the test split); None = no validation.
    pub val_split: Option<PathBuf>,
    /// Data pipeline (stage 2 takes the input size and LiDAR settings from its stage-1
    /// checkpoint and uses the augmentation, resize filter and workers from here).
    pub data: DataConfig,
    /// Optimiser (the official schedule formulas in both stages).
    pub optim: OptimConfig,
    /// Seed of the weights init (stage 2: the RefineNet's), data order, augmentation and the
    /// tie-break noise.
    pub seed: u64,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// Checkpoint every this many steps (0 = only at epoch ends).
    pub checkpoint_every: u64,
    /// Validate every this many steps (0 = only at epoch ends).
    pub val_every: u64,
    /// At most this many validation frames (evenly spaced over the split; 0 = all).
    pub val_max_frames: usize,
    /// Validation GT.
    pub val_gt: GtSource,
    /// Continue from the newest checkpoint in the output folder if there is one.
    pub resume: bool,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub torch_threads: usize,
    /// Keep only the newest this many checkpoints (0 = all). Each holds the networks and the
    /// Adam moments: about 0.5 GB for ResNet-18 stage 1.
    pub keep_checkpoints: usize,
    /// Data-parallel runs (`WORLD_SIZE` > 1): a collective that has not completed after this
    /// many seconds fails the run, naming the ranks that stopped or hung (c10d's default 1800).
    pub dist_timeout_s: u64,
    /// Data-parallel runs: compare the ranks' weight checksums every this many steps (0 =
    /// never); a difference stops the run with an error naming the step.
    pub replica_check_every: u64,
}

impl Default for RunCommon {
    fn default() -> Self {
        Self {
            data_dir: PathBuf::new(),
            train_split: PathBuf::new(),
            val_split: None,
            data: DataConfig::default(),
            optim: OptimConfig::default(),
            seed: 0,
            device: "cpu".into(),
            checkpoint_every: 1000,
            val_every: 2000,
            val_max_frames: 200,
            val_gt: GtSource::Velodyne,
            resume: false,
            torch_threads: 0,
            keep_checkpoints: 3,
            dist_timeout_s: 1800,
            replica_check_every: 100,
        }
    }
}

impl RunCommon {
    /// Checks the optimiser and data numbers (finite, in range); the error names the config key.
    pub fn validate(&self) -> Result<(), TrainError> {
        if self.dist_timeout_s == 0 {
            return Err(invalid("dist_timeout_s", 0, "must be at least 1 second"));
        }
        check_optim(&self.optim)?;
        check_data(&self.data)
    }

    /// The validation frames of the split ([`select_val_frames`] with this run's settings).
    pub(crate) fn val_frames(&self) -> Result<Vec<FrameRef>, TrainError> {
        select_val_frames(
            self.val_split.as_deref(),
            &self.train_split,
            self.val_max_frames,
        )
    }

    /// The device of the run, with libtorch's thread count set when one is configured. A
    /// data-parallel rank asked for `cuda` takes `cuda:LOCAL_RANK`, as torchrun scripts do.
    pub(crate) fn start_device(
        &self,
        world: &fd_dist::WorldEnv,
    ) -> Result<tch::Device, TrainError> {
        let device = if world.is_distributed() && self.device.trim() == "cuda" {
            fd_nn::parse_device(&format!("cuda:{}", world.local_rank))?
        } else {
            fd_nn::parse_device(&self.device)?
        };
        if self.torch_threads > 0 {
            tch::set_num_threads(self.torch_threads as i32);
        }
        Ok(device)
    }
}

impl RunCommon {
    /// The output folder's lock, taken by the one process that writes there (rank 0 of a
    /// data-parallel run); a second run into the same folder is refused.
    pub(crate) fn lock_out_dir(
        &self,
        world: &fd_dist::WorldEnv,
        out_dir: &Path,
    ) -> Result<Option<fd_kitti::lock::FolderLock>, TrainError> {
        if !world.is_primary() {
            return Ok(None);
        }
        Ok(Some(fd_kitti::lock::FolderLock::acquire(out_dir)?))
    }

    /// The other ranks of a data-parallel run (None with one rank), over the trained networks'
    /// `variables` (those that require gradients are averaged, the others are rank 0's).
    pub(crate) fn join_replicas(
        &self,
        world: &fd_dist::WorldEnv,
        variables: &std::collections::BTreeMap<String, tch::Tensor>,
    ) -> Result<Option<Replicas>, TrainError> {
        Replicas::join(
            world,
            variables,
            std::time::Duration::from_secs(self.dist_timeout_s),
            self.replica_check_every,
        )
    }
}

fn check_optim(o: &OptimConfig) -> Result<(), TrainError> {
    if o.batch_size == 0 {
        return Err(invalid("optim.batch_size", 0, "must be at least 1"));
    }
    if let Some(lr) = o.lr {
        positive("optim.lr", lr)?;
    }
    for (key, v) in [
        ("optim.epochs", o.epochs),
        ("optim.lr_step_epochs", o.lr_step_epochs),
        ("optim.max_steps", o.max_steps),
    ] {
        if v == Some(0) {
            return Err(invalid(
                key,
                0,
                "must be at least 1 (leave it out for the default)",
            ));
        }
    }
    Ok(())
}

/// The validation frames: at most `n` (0 = all) evenly spaced frames of `val_split`, which must
/// not be the training split.
pub(crate) fn select_val_frames(
    val_split: Option<&Path>,
    train_split: &Path,
    n: usize,
) -> Result<Vec<FrameRef>, TrainError> {
    let Some(path) = val_split else {
        return Ok(Vec::new());
    };
    if path == train_split {
        return Err(TrainError::Config(
            "the validation split must be held out, not the training split".into(),
        ));
    }
    let all: Vec<FrameRef> = read_split(path)?.frames().cloned().collect();
    if n == 0 || all.len() <= n {
        return Ok(all);
    }
    Ok((0..n).map(|i| all[i * all.len() / n].clone()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_schedule_from_batch_size() {
        let s8 = OptimConfig {
            batch_size: 8,
            ..OptimConfig::default()
        }
        .schedule();
        assert_eq!((s8.epochs, s8.lr_step_epochs), (17, 10));
        assert!((s8.lr - 1e-4).abs() < 1e-12);
        let s5 = OptimConfig::default().schedule();
        assert_eq!((s5.epochs, s5.lr_step_epochs), (27, 16));
        assert!((s5.lr - 6.25e-5).abs() < 1e-12);
        assert!((s5.lr_at(16) - 6.25e-6).abs() < 1e-15);
        assert_eq!(s5.lr_at(15), s5.lr);
    }
}
