//! Data-parallel training on libtorch's own distributed engine (c10d), which tch does not bind.
//!
//! A small C++ shim (`src/shim.cpp`, compiled against the installed libtorch's headers) exposes
//! a `TCPStore` rendezvous and a gloo process group; this crate wraps it in [`ProcessGroup`]
//! with typed errors, reads the environment that `torchrun` (or an equivalent `srun` line) sets
//! ([`WorldEnv`]), and adds what DDP does around the collectives: weights broadcast from rank 0,
//! gradients averaged through flattened buckets, and a weight checksum compared across ranks
//! ([`data_parallel`]).

mod env;
mod error;
mod ffi;
mod group;

pub mod data_parallel;

pub use env::{WorldEnv, DEFAULT_TIMEOUT};
pub use error::DistError;
pub use group::{Collective, ProcessGroup, ReduceOp};
