//! The resume state of a run, stored next to each checkpoint: the step counters and the run's
//! configuration.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::run::checkpoint::STATE_FILE;
use crate::TrainError;

/// Resume state stored next to each checkpoint: the counters and the run's config `C`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunState<C> {
    /// Steps done.
    pub step: u64,
    /// Epoch in progress.
    pub epoch: u64,
    /// Batches of that epoch already done.
    pub batch_in_epoch: u64,
    /// Adam's bias-correction counter.
    pub adam_steps: u64,
    /// Data-parallel ranks the steps were taken with (`batch_in_epoch` counts one rank's
    /// batches); states written before data-parallel runs existed had one.
    #[serde(default = "one_rank")]
    pub world_size: u64,
    /// The config of the run.
    pub config: C,
}

impl<C: Clone + DeserializeOwned> RunState<C> {
    /// A fresh run of `config`.
    pub fn new(config: &C) -> Self {
        Self {
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
            adam_steps: 0,
            world_size: 1,
            config: config.clone(),
        }
    }

    /// Takes the counters of the state saved in checkpoint `dir` (the config stays this run's).
    pub(crate) fn resume_from(&mut self, dir: &Path) -> Result<(), TrainError> {
        let path = dir.join(STATE_FILE);
        let old: RunState<C> = crate::run::common::read_json(&path)?;
        self.step = old.step;
        self.epoch = old.epoch;
        self.batch_in_epoch = old.batch_in_epoch;
        self.adam_steps = old.adam_steps;
        self.world_size = old.world_size;
        Ok(())
    }
}

impl<C> RunState<C> {
    /// Goes on with `world_size` ranks from a state saved with its own number: the place in
    /// the epoch (`batch_in_epoch` counts one rank's batches) is converted through the samples
    /// already done, whole batches only (a partly done batch is done again).
    pub(crate) fn continue_with_ranks(&mut self, world_size: usize) {
        let world = world_size.max(1) as u64;
        let saved = self.world_size.max(1);
        if saved != world {
            self.batch_in_epoch = self.batch_in_epoch * saved / world;
            self.world_size = world;
        }
    }
}

fn one_rank() -> u64 {
    1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_number_of_ranks_keeps_the_samples_done() {
        let mut s = RunState::new(&());
        s.batch_in_epoch = 5;
        s.world_size = 2;
        // Two ranks did 5 batches each: one rank goes on after 10 of its batches.
        s.continue_with_ranks(1);
        assert_eq!((s.batch_in_epoch, s.world_size), (10, 1));
        // Ten batches of one rank are three whole batches of three ranks.
        s.continue_with_ranks(3);
        assert_eq!((s.batch_in_epoch, s.world_size), (3, 3));
        s.continue_with_ranks(3);
        assert_eq!(s.batch_in_epoch, 3);
    }
}
