//! The optimisation loop both stages run: epochs of seeded batches from a background loader, a
//! per-step torch seed, a NaN stop (loss before each step, weights before each checkpoint),
//! Adam, the effective config and a CSV loss log written from the first step, validation and
//! checkpoints every N steps and at epoch ends, and a progress report after every step. A stage
//! supplies its loader, its losses (`StepLosses`), its validation and its checkpoint writer
//! (`StepStage`); the loop knows nothing else of it.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;
use tch::Tensor;

use crate::adam::Adam;
use crate::data::{shard_batches, Loader};
use crate::eval::EvalSummary;
use crate::run::checkpoint::write_file_atomic;
use crate::run::common::{OptimConfig, Schedule};
use crate::run::log::{append_line, LossLog};
use crate::run::replicas::Replicas;
use crate::run::state::RunState;
use crate::TrainError;

/// The effective run configuration, written into the run folder when the loop starts.
pub const RUN_CONFIG_FILE: &str = "run_config.json";

/// How often new `log.csv` rows are appended between checkpoints, so a run that is watched (or
/// dies) before its first checkpoint still shows its losses.
const LOG_WRITE_INTERVAL: Duration = Duration::from_secs(10);

/// Where one optimiser step's time went, in seconds. On a GPU the device is synchronised before
/// each split point, so each part holds its kernels, not only their launches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StepTiming {
    /// Waiting for the loader's next batch.
    pub data_s: f64,
    /// Moving the batch to the device, the forward pass and the losses.
    pub forward_s: f64,
    /// The backward pass.
    pub backward_s: f64,
    /// The optimiser update.
    pub optimiser_s: f64,
    /// Data-parallel runs: the collectives (BatchNorm buffers from rank 0, the gradient
    /// all-reduce, the mean of the losses), including waiting for the slowest rank.
    pub comm_s: f64,
}

/// Share of the step spent waiting for data above which the progress says the run is
/// data-bound.
pub const DATA_BOUND_SHARE: f64 = 0.3;

impl StepTiming {
    /// The whole step.
    pub fn total_s(&self) -> f64 {
        self.data_s + self.forward_s + self.backward_s + self.optimiser_s + self.comm_s
    }

    /// Waiting for data over the whole step (0 for an empty timing).
    pub fn data_share(&self) -> f64 {
        let t = self.total_s();
        if t > 0.0 {
            self.data_s / t
        } else {
            0.0
        }
    }

    /// True when waiting for data takes more than [`DATA_BOUND_SHARE`] of the step.
    pub fn is_data_bound(&self) -> bool {
        self.data_share() > DATA_BOUND_SHARE
    }

    /// `"123 ms: data 42 %, forward 30 ms, backward 40 ms, optimiser 2 ms"`, with `", comm 9 ms"`
    /// when the run is data-parallel.
    pub fn describe(&self) -> String {
        let comm = if self.comm_s > 0.0 {
            format!(", comm {:.0} ms", 1e3 * self.comm_s)
        } else {
            String::new()
        };
        format!(
            "{:.0} ms: data {:.0} %, forward {:.0} ms, backward {:.0} ms, optimiser {:.0} ms{comm}",
            1e3 * self.total_s(),
            100.0 * self.data_share(),
            1e3 * self.forward_s,
            1e3 * self.backward_s,
            1e3 * self.optimiser_s
        )
    }

    fn add(&mut self, o: &StepTiming) {
        self.data_s += o.data_s;
        self.forward_s += o.forward_s;
        self.backward_s += o.backward_s;
        self.optimiser_s += o.optimiser_s;
        self.comm_s += o.comm_s;
    }

    fn scaled(&self, k: f64) -> StepTiming {
        StepTiming {
            data_s: self.data_s * k,
            forward_s: self.forward_s * k,
            backward_s: self.backward_s * k,
            optimiser_s: self.optimiser_s * k,
            comm_s: self.comm_s * k,
        }
    }
}

/// Waits for the device's queued kernels, so the host clock measures them.
fn synchronise(device: tch::Device) {
    if let tch::Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// What the progress callback sees after every step.
#[derive(Debug, Clone, Serialize)]
pub struct StepReport {
    /// Optimiser steps done.
    pub step: u64,
    /// Total steps of the run.
    pub total_steps: u64,
    /// Current epoch (0-based).
    pub epoch: u64,
    /// Learning rate used.
    pub lr: f64,
    /// Total loss of this step.
    pub loss: f64,
    /// Named loss terms.
    pub terms: Vec<(String, f64)>,
    /// Training throughput over the run so far.
    pub samples_per_s: f64,
    /// Where this step's time went.
    pub timing: StepTiming,
    /// Mean step timing over the last [`TIMING_WINDOW`] steps (what the progress shows).
    pub timing_recent: StepTiming,
    /// Estimated seconds left.
    pub eta_s: f64,
    /// Validation result, when one ran after this step.
    pub val: Option<EvalSummary>,
    /// Checkpoint written after this step.
    pub checkpoint: Option<PathBuf>,
}

/// Steps averaged in [`StepReport::timing_recent`].
pub const TIMING_WINDOW: usize = 20;

/// What a finished run returns.
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// Steps done in total (including before a resume).
    pub steps: u64,
    /// Steps done by this call.
    pub steps_this_run: u64,
    /// The newest checkpoint.
    pub last_checkpoint: Option<PathBuf>,
    /// Last validation.
    pub last_val: Option<EvalSummary>,
    /// Mean training throughput of this call.
    pub samples_per_s: f64,
    /// Mean step timing of this call.
    pub timing_mean: StepTiming,
    /// Data-parallel ranks of the run (1 without a launcher).
    pub world_size: usize,
    /// Bytes each rank sent into the collectives per step (gradients, BatchNorm buffers; 0 with
    /// one rank).
    pub comm_bytes_per_step: u64,
    /// Whether the callback stopped the run early.
    pub stopped_by_callback: bool,
}

/// The settings of [`run_step_loop`].
#[derive(Debug, Clone)]
pub(crate) struct LoopSettings<'a> {
    /// Where `log.csv`, `val.jsonl` and the loss curve go.
    pub out_dir: &'a Path,
    /// Seed of the batch order and the per-step torch seed.
    pub seed: u64,
    /// Samples per step and rank.
    pub batch_size: usize,
    /// This process's data-parallel rank.
    pub rank: usize,
    /// Data-parallel ranks (each takes its own shard of every epoch).
    pub world_size: usize,
    /// Samples in the dataset.
    pub dataset_len: usize,
    /// Whole batches per epoch (of one rank's shard).
    pub per_epoch: u64,
    /// The step limit of the run (`optim.max_steps`).
    pub max_steps: Option<u64>,
    /// Epochs and learning rates.
    pub schedule: Schedule,
    /// Validate every this many steps (0 = at epoch ends only).
    pub val_every: u64,
    /// Checkpoint every this many steps (0 = at epoch ends only).
    pub checkpoint_every: u64,
}

impl<'a> LoopSettings<'a> {
    /// The settings of a run over `dataset_len` samples with `optim`'s batch size (per rank),
    /// schedule and step limit, for rank `world.rank` of `world.world_size`. Fails when the
    /// samples do not fill one batch per rank (`samples` names them).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        out_dir: &'a Path,
        seed: u64,
        optim: &OptimConfig,
        dataset_len: usize,
        samples: &str,
        val_every: u64,
        checkpoint_every: u64,
        world: &fd_dist::WorldEnv,
    ) -> Result<Self, TrainError> {
        let schedule = optim.schedule();
        let world_size = world.world_size.max(1);
        let per_epoch = (dataset_len / world_size / optim.batch_size.max(1)) as u64;
        if per_epoch == 0 {
            let ranks = if world_size > 1 {
                format!(" on each of {world_size} ranks")
            } else {
                String::new()
            };
            return Err(TrainError::Config(format!(
                "the training split has {dataset_len} {samples}, fewer than one batch of {}{ranks}",
                optim.batch_size
            )));
        }
        Ok(Self {
            out_dir,
            seed,
            batch_size: optim.batch_size,
            rank: world.rank,
            world_size,
            dataset_len,
            per_epoch,
            max_steps: optim.max_steps,
            schedule,
            val_every,
            checkpoint_every,
        })
    }

    /// The step at which a run that stands at `state` ends: the rest of the schedule's epochs
    /// at this world size, capped by the step limit.
    pub fn total_steps_from<C>(&self, state: &RunState<C>) -> u64 {
        let left_in_schedule = self
            .schedule
            .epochs
            .saturating_sub(state.epoch)
            .saturating_mul(self.per_epoch)
            .saturating_sub(state.batch_in_epoch.min(self.per_epoch));
        (state.step + left_in_schedule).min(self.max_steps.unwrap_or(u64::MAX))
    }
}

/// What the step loop needs of a stage's losses.
pub(crate) trait StepLosses {
    /// The scalar that is minimised.
    fn total(&self) -> &Tensor;
    /// `(name, value)` pairs for the log, `total` first.
    fn named(&self) -> Vec<(String, f64)>;
}

/// One stage's part of [`run_step_loop`].
pub(crate) trait StepStage<C> {
    /// What the loader delivers per step.
    type Batch: Send + 'static;
    /// The stage's loss terms.
    type Losses: StepLosses;
    /// The loader of `batches` (sample indices) of `epoch`.
    fn loader(
        &self,
        batches: Vec<Vec<usize>>,
        epoch: u64,
    ) -> Result<Loader<Self::Batch>, TrainError>;
    /// The losses of one batch; `state.step` steps are done before it.
    fn losses(
        &mut self,
        batch: Self::Batch,
        state: &RunState<C>,
    ) -> Result<Self::Losses, TrainError>;
    /// The validation summary, or `None` when the run has no validation set.
    fn validate(&mut self) -> Result<Option<EvalSummary>, TrainError>;
    /// Writes the checkpoint of `state` and returns its folder.
    fn checkpoint(&mut self, opt: &Adam, state: &RunState<C>) -> Result<PathBuf, TrainError>;
    /// The device the steps run on.
    fn device(&self) -> tch::Device;
}

/// Runs the steps from `state` to the end of the schedule (see the module docs). `progress` may
/// stop the run with `ControlFlow::Break`; nothing more is written then, as after a crash.
///
/// With `replicas` (a data-parallel run) every rank runs this loop on its own shard: rank 0's
/// weights, optimiser state and counters are copied to the others first, gradients are averaged
/// after each backward, the logged losses are the ranks' mean, and only rank 0 writes the
/// configuration, the log, validation results and checkpoints. A stop asked for on any rank
/// stops every rank after the same step.
pub(crate) fn run_step_loop<C: Serialize, S: StepStage<C>>(
    settings: &LoopSettings<'_>,
    stage: &mut S,
    opt: &mut Adam,
    state: &mut RunState<C>,
    mut last_checkpoint: Option<PathBuf>,
    replicas: Option<&Replicas>,
    progress: &mut dyn FnMut(&StepReport) -> ControlFlow<()>,
) -> Result<TrainSummary, TrainError> {
    let lp = settings;
    let primary = lp.rank == 0;
    if let Some(r) = replicas {
        r.sync_start(opt, state)?;
    }
    state.continue_with_ranks(lp.world_size);
    let total_steps = lp.total_steps_from(state);
    let mut log = None;
    if primary {
        let config_json = serde_json::to_vec_pretty(&state.config)
            .map_err(|e| TrainError::json("run configuration", e))?;
        write_file_atomic(&lp.out_dir.join(RUN_CONFIG_FILE), &config_json)?;
        log = Some(LossLog::open(lp.out_dir, state.step)?);
    }
    let mut log_written: Option<Instant> = None;
    let start_step = state.step;
    let started = Instant::now();
    let mut last_val = None;
    let mut stopped = false;
    // Samples per step over every rank.
    let bs = (lp.batch_size * lp.world_size) as f64;
    let device = stage.device();
    let mut recent: std::collections::VecDeque<StepTiming> = Default::default();
    let mut timing_sum = StepTiming::default();
    let mut comm_bytes: u64 = 0;

    'epochs: while state.step < total_steps && state.epoch < lp.schedule.epochs {
        let lr = lp.schedule.lr_at(state.epoch);
        opt.lr = lr;
        let batches: Vec<Vec<usize>> = shard_batches(
            lp.dataset_len,
            lp.batch_size,
            lp.seed,
            state.epoch,
            lp.rank,
            lp.world_size,
        )
        .into_iter()
        .skip(state.batch_in_epoch as usize)
        .collect();
        let mut loader = stage.loader(batches, state.epoch)?;
        loop {
            let waited = Instant::now();
            let Some(batch) = loader.next() else {
                break;
            };
            let batch = batch?;
            let mut timing = StepTiming {
                data_s: waited.elapsed().as_secs_f64(),
                ..StepTiming::default()
            };
            if let Some(r) = replicas {
                let stats = r.before_step()?;
                timing.comm_s += stats.seconds;
                comm_bytes += stats.bytes as u64;
            }
            let forward = Instant::now();
            // The tie-break noise of the minimum re-projection is drawn per step (and per
            // rank: each rank's batch is its own).
            let step_seed = lp.seed ^ (state.step + 1).wrapping_mul(0x9E37_79B9);
            tch::manual_seed(step_seed.wrapping_add((lp.rank as u64) << 40) as i64);
            let terms = stage.losses(batch, state)?;
            // Reading the loss waits for the forward kernels.
            let mut loss = terms.total().double_value(&[]);
            timing.forward_s = forward.elapsed().as_secs_f64();
            let mut named = terms.named();
            if let Some(r) = replicas {
                // The ranks' mean: what the log shows, and a NaN on any rank stops them all.
                let comm = Instant::now();
                let values: Vec<f64> = std::iter::once(loss)
                    .chain(named.iter().map(|(_, v)| *v))
                    .collect();
                let mean = r.mean_values(&values)?;
                loss = mean[0];
                for ((_, v), m) in named.iter_mut().zip(&mean[1..]) {
                    *v = *m;
                }
                timing.comm_s += comm.elapsed().as_secs_f64();
            }
            if !loss.is_finite() {
                return Err(TrainError::NonFiniteLoss {
                    step: state.step + 1,
                    value: loss,
                    last_checkpoint,
                });
            }
            let backward = Instant::now();
            opt.zero_grad();
            terms.total().backward();
            synchronise(device);
            timing.backward_s = backward.elapsed().as_secs_f64();
            if let Some(r) = replicas {
                let stats = r.after_backward()?;
                timing.comm_s += stats.seconds;
                comm_bytes += stats.bytes as u64;
            }
            let update = Instant::now();
            opt.step();
            synchronise(device);
            timing.optimiser_s = update.elapsed().as_secs_f64();
            timing_sum.add(&timing);
            if recent.len() == TIMING_WINDOW {
                recent.pop_front();
            }
            recent.push_back(timing);
            let mut timing_recent = StepTiming::default();
            for t in &recent {
                timing_recent.add(t);
            }
            let timing_recent = timing_recent.scaled(1.0 / recent.len() as f64);
            state.step += 1;
            state.batch_in_epoch += 1;
            state.adam_steps = opt.steps;
            drop(terms);
            if let Some(r) = replicas {
                r.check(state.step)?;
            }
            if let Some(log) = log.as_mut() {
                log.push(state.step, state.epoch, lr, loss, &named, &timing);
            }

            let epoch_done = state.batch_in_epoch >= lp.per_epoch;
            let finished = state.step >= total_steps;
            if epoch_done {
                state.epoch += 1;
                state.batch_in_epoch = 0;
            }
            let due = |every: u64| {
                (every > 0 && state.step.is_multiple_of(every)) || epoch_done || finished
            };
            let mut val_report = None;
            if primary && due(lp.val_every) {
                if let Some(summary) = stage.validate()? {
                    let line = serde_json::json!({"step": state.step, "val": summary});
                    append_line(&lp.out_dir.join("val.jsonl"), &line.to_string())?;
                    val_report = Some(summary.clone());
                    last_val = Some(summary);
                }
            }
            let mut ckpt = None;
            let checkpoint_due = primary && due(lp.checkpoint_every);
            if let Some(log) = log.as_mut() {
                if checkpoint_due || log_written.is_none_or(|t| t.elapsed() >= LOG_WRITE_INTERVAL) {
                    log.write()?;
                    log_written = Some(Instant::now());
                }
            }
            if checkpoint_due {
                if let Some(parameter) = opt.first_non_finite() {
                    return Err(TrainError::NonFiniteWeights {
                        step: state.step,
                        parameter: parameter.to_owned(),
                        last_checkpoint,
                    });
                }
                let dir = stage.checkpoint(opt, state)?;
                ckpt = Some(dir.clone());
                last_checkpoint = Some(dir);
            }
            let elapsed = started.elapsed().as_secs_f64().max(1e-9);
            let done = (state.step - start_step) as f64;
            let report = StepReport {
                step: state.step,
                total_steps,
                epoch: state.epoch,
                lr,
                loss,
                terms: named,
                samples_per_s: done * bs / elapsed,
                timing,
                timing_recent,
                eta_s: elapsed / done * total_steps.saturating_sub(state.step) as f64,
                val: val_report,
                checkpoint: ckpt,
            };
            let mut stop = progress(&report).is_break();
            if let Some(r) = replicas {
                stop = r.any(stop)?;
            }
            if stop {
                stopped = true;
                break 'epochs;
            }
            if finished {
                break 'epochs;
            }
        }
    }
    if !stopped {
        if let Some(mut log) = log {
            log.finish(lp.out_dir)?;
        }
    }
    if let Some(r) = replicas {
        // Nobody leaves before rank 0 has written the last checkpoint and the log.
        r.barrier()?;
    }
    let elapsed = started.elapsed().as_secs_f64().max(1e-9);
    Ok(TrainSummary {
        steps: state.step,
        steps_this_run: state.step - start_step,
        last_checkpoint,
        last_val,
        samples_per_s: (state.step - start_step) as f64 * bs / elapsed,
        timing_mean: timing_sum.scaled(1.0 / (state.step - start_step).max(1) as f64),
        world_size: lp.world_size,
        comm_bytes_per_step: comm_bytes / (state.step - start_step).max(1),
        stopped_by_callback: stopped,
    })
}
