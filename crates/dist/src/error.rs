//! Errors of the distributed layer.

use thiserror::Error;

/// What can go wrong between ranks.
#[derive(Debug, Error)]
pub enum DistError {
    /// A launcher variable holds a value that cannot be used.
    #[error("environment variable {var}='{value}' is not {rule}")]
    Env {
        /// The variable.
        var: &'static str,
        /// Its value.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
    /// A variable a multi-rank run needs is not set.
    #[error("environment variable {var} is not set (WORLD_SIZE > 1 needs RANK, MASTER_ADDR and MASTER_PORT, as torchrun sets them)")]
    MissingEnv {
        /// The variable.
        var: &'static str,
    },
    /// The rendezvous or the process group could not be set up.
    #[error(
        "rank {rank} of {world_size} could not join the process group at {addr}:{port}: {message}"
    )]
    Init {
        /// This rank.
        rank: usize,
        /// Ranks in all.
        world_size: usize,
        /// Store host.
        addr: String,
        /// Store port.
        port: u16,
        /// What c10d said.
        message: String,
    },
    /// A collective failed: a peer stopped, hung past the timeout, or the network broke.
    #[error(
        "rank {rank}: {collective} failed{}: {message}",
        describe_missing(missing)
    )]
    Collective {
        /// This rank.
        rank: usize,
        /// Which collective.
        collective: crate::Collective,
        /// Ranks that did not report in after the failure (empty when unknown).
        missing: Vec<usize>,
        /// What c10d said.
        message: String,
    },
    /// A tensor the collectives cannot use as it is.
    #[error("{collective} needs a contiguous dense tensor on the group's device ({what})")]
    Tensor {
        /// Which collective.
        collective: crate::Collective,
        /// What was wrong.
        what: String,
    },
    /// The ranks' weights differ: the replicas drifted apart.
    #[error("the ranks' weights diverged at step {step}: checksums {checksums:?} (rank order)")]
    Diverged {
        /// The optimiser step at which the checksums were compared.
        step: u64,
        /// Each rank's checksum.
        checksums: Vec<f64>,
    },
    /// A tensor operation of libtorch failed.
    #[error("tensor operation failed: {0}")]
    Torch(#[from] tch::TchError),
}

fn describe_missing(missing: &[usize]) -> String {
    match missing {
        [] => String::new(),
        [one] => format!(" (rank {one} stopped or hung)"),
        many => format!(" (ranks {many:?} stopped or hung)"),
    }
}
