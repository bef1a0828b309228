//! Data-parallel replicas of one run (DDP's arithmetic on c10d, through [`fd_dist`]): every rank
//! holds the whole model, trains on its own shard of each epoch, and the ranks stay identical
//! because they start from rank 0's weights and optimiser state and apply the same averaged
//! gradients. BatchNorm uses each rank's own batch statistics; its running buffers are rank 0's
//! (broadcast before every step, as DDP's `broadcast_buffers`).

use std::collections::BTreeMap;
use std::time::Duration;

use fd_dist::data_parallel::{average_gradients, broadcast_tensors, verify_replicas, CommStats};
use fd_dist::{ProcessGroup, ReduceOp, WorldEnv};
use tch::{Kind, Tensor};

use crate::adam::Adam;
use crate::run::state::RunState;
use crate::TrainError;

/// The ranks of a data-parallel run, seen from one of them.
pub(crate) struct Replicas {
    group: ProcessGroup,
    /// Trainable parameters, in name order (the order of the gradient buckets on every rank).
    params: Vec<Tensor>,
    /// Variables without gradients (BatchNorm running statistics), in name order.
    buffers: Vec<Tensor>,
    /// Compare the weight checksums every this many steps (0 = never).
    check_every: u64,
}

impl Replicas {
    /// Joins the other ranks of `world` (None when the run has one rank). `variables` are every
    /// variable of the trained networks, by name.
    pub(crate) fn join(
        world: &WorldEnv,
        variables: &BTreeMap<String, Tensor>,
        timeout: Duration,
        check_every: u64,
    ) -> Result<Option<Self>, TrainError> {
        if !world.is_distributed() {
            return Ok(None);
        }
        let group = ProcessGroup::new(world, timeout)?;
        let (params, buffers): (Vec<&Tensor>, Vec<&Tensor>) =
            variables.values().partition(|v| v.requires_grad());
        Ok(Some(Self {
            group,
            params: params.into_iter().map(Tensor::shallow_clone).collect(),
            buffers: buffers.into_iter().map(Tensor::shallow_clone).collect(),
            check_every,
        }))
    }

    /// Number of ranks.
    pub(crate) fn world_size(&self) -> usize {
        self.group.world_size()
    }

    /// Copies rank 0's weights, buffers, Adam moments and step counters to every rank (at the
    /// start, and so after a resume that only rank 0 read).
    pub(crate) fn sync_start<C>(
        &self,
        opt: &mut Adam,
        state: &mut RunState<C>,
    ) -> Result<(), TrainError> {
        let mut everything: Vec<Tensor> = self.params.iter().map(Tensor::shallow_clone).collect();
        everything.extend(self.buffers.iter().map(Tensor::shallow_clone));
        everything.extend(opt.moments());
        broadcast_tensors(&self.group, &everything, 0)?;
        let mut counters = Tensor::from_slice(&[
            state.step as i64,
            state.epoch as i64,
            state.batch_in_epoch as i64,
            state.adam_steps as i64,
            state.world_size as i64,
        ]);
        self.group.broadcast(&mut counters, 0)?;
        let c = Vec::<i64>::try_from(&counters)?;
        state.step = c[0] as u64;
        state.epoch = c[1] as u64;
        state.batch_in_epoch = c[2] as u64;
        state.adam_steps = c[3] as u64;
        state.world_size = (c[4] as u64).max(1);
        opt.steps = state.adam_steps;
        Ok(())
    }

    /// Before a step's forward: rank 0's BatchNorm running statistics everywhere.
    pub(crate) fn before_step(&self) -> Result<CommStats, TrainError> {
        if self.buffers.is_empty() {
            return Ok(CommStats::default());
        }
        Ok(broadcast_tensors(&self.group, &self.buffers, 0)?)
    }

    /// After the backward: every gradient replaced by its mean over the ranks.
    pub(crate) fn after_backward(&self) -> Result<CommStats, TrainError> {
        Ok(average_gradients(&self.group, &self.params)?)
    }

    /// The mean over the ranks of each loss value (what the log shows).
    pub(crate) fn mean_values(&self, values: &[f64]) -> Result<Vec<f64>, TrainError> {
        let mut t = Tensor::from_slice(values);
        self.group.all_reduce(&mut t, ReduceOp::Sum)?;
        let world = self.world_size() as f64;
        Ok(Vec::<f64>::try_from(&t)?
            .into_iter()
            .map(|v| v / world)
            .collect())
    }

    /// True on every rank when any rank asks to stop.
    pub(crate) fn any(&self, flag: bool) -> Result<bool, TrainError> {
        let mut t = Tensor::from_slice(&[flag as i32]).to_kind(Kind::Int);
        self.group.all_reduce(&mut t, ReduceOp::Max)?;
        Ok(t.int64_value(&[0]) != 0)
    }

    /// Every `check_every` steps: the ranks' weights must agree. (BatchNorm buffers differ
    /// after each rank's forward until the next step copies rank 0's, so they are not
    /// compared.)
    pub(crate) fn check(&self, step: u64) -> Result<(), TrainError> {
        if self.check_every == 0 || !step.is_multiple_of(self.check_every) {
            return Ok(());
        }
        Ok(verify_replicas(&self.group, &self.params, step)?)
    }

    /// Waits for every rank (a rank that writes files makes the others wait for them).
    pub(crate) fn barrier(&self) -> Result<(), TrainError> {
        Ok(self.group.barrier()?)
    }
}
