//! A c10d process group over the shim: rendezvous, collectives, and a failure report that names
//! the ranks that stopped.

use std::ffi::{c_char, c_void, CString};
use std::ptr::NonNull;
use std::time::Duration;

use tch::{Device, Tensor};

use crate::ffi;
use crate::{DistError, WorldEnv};

/// How long, after a failed collective, a rank waits for the others to report their own failure
/// before it names the silent ones.
const FAILURE_REPORT_WAIT: Duration = Duration::from_secs(3);

/// The collective operations (named in errors).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Collective {
    /// `all_reduce`.
    AllReduce,
    /// `broadcast`.
    Broadcast,
    /// `all_gather`.
    AllGather,
    /// `barrier`.
    Barrier,
}

impl std::fmt::Display for Collective {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Collective::AllReduce => "all-reduce",
            Collective::Broadcast => "broadcast",
            Collective::AllGather => "all-gather",
            Collective::Barrier => "barrier",
        })
    }
}

/// How [`ProcessGroup::all_reduce`] combines the ranks' values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReduceOp {
    /// Element-wise sum.
    Sum,
    /// Element-wise maximum.
    Max,
    /// Element-wise minimum.
    Min,
}

impl ReduceOp {
    fn code(self) -> i32 {
        match self {
            ReduceOp::Sum => 0,
            ReduceOp::Max => 1,
            ReduceOp::Min => 2,
        }
    }
}

/// A gloo process group over every rank of a [`WorldEnv`]; tensors live on the CPU.
#[derive(Debug)]
pub struct ProcessGroup {
    raw: NonNull<ffi::RawGroup>,
    rank: usize,
    world_size: usize,
    timeout: Duration,
}

// The c10d objects behind `raw` are thread-safe; the group is used from one thread at a time
// (`&mut self` where it matters is not needed: c10d serialises the collectives itself).
unsafe impl Send for ProcessGroup {}

impl Drop for ProcessGroup {
    fn drop(&mut self) {
        // SAFETY: `raw` came from fd_dist_new_gloo and is freed once.
        unsafe { ffi::fd_dist_free(self.raw.as_ptr()) }
    }
}

/// `text`, from the variable `var`, as a C string.
fn c_string(text: &str, var: &'static str) -> Result<CString, DistError> {
    CString::new(text).map_err(|_| DistError::Env {
        var,
        value: text.to_owned(),
        rule: "free of NUL bytes",
    })
}

impl ProcessGroup {
    /// Meets the other ranks at the store `env` names (rank 0 hosts it unless a launcher agent
    /// does) and builds the gloo group. Every collective fails after `timeout`.
    pub fn new(env: &WorldEnv, timeout: Duration) -> Result<Self, DistError> {
        let init_error = |message: String| DistError::Init {
            rank: env.rank,
            world_size: env.world_size,
            addr: env.master_addr.clone(),
            port: env.master_port,
            message,
        };
        let host = c_string(&env.master_addr, "MASTER_ADDR")?;
        let (is_server, prefix) = match &env.agent_store_attempt {
            Some(attempt) => (false, format!("/worker/attempt_{attempt}/fusiondepth/")),
            None => (env.rank == 0, "fusiondepth/".to_owned()),
        };
        let prefix = c_string(&prefix, "TORCHELASTIC_RESTART_COUNT")?;
        let interfaces = c_string(&env.gloo_interfaces, "GLOO_SOCKET_IFNAME")?;
        let mut err: *mut c_char = std::ptr::null_mut();
        let timeout_ms = i64::try_from(timeout.as_millis()).unwrap_or(i64::MAX);
        // SAFETY: the strings outlive the call; `err` is written only on failure.
        let raw = unsafe {
            ffi::fd_dist_new_gloo(
                host.as_ptr(),
                env.master_port,
                env.rank as i32,
                env.world_size as i32,
                is_server as i32,
                prefix.as_ptr(),
                interfaces.as_ptr(),
                timeout_ms,
                &mut err,
            )
        };
        match NonNull::new(raw) {
            Some(raw) => Ok(Self {
                raw,
                rank: env.rank,
                world_size: env.world_size,
                timeout,
            }),
            // SAFETY: a null group comes with the shim's message.
            None => Err(init_error(unsafe { ffi::take_error(err) })),
        }
    }

    /// This process's rank.
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// Number of ranks.
    pub fn world_size(&self) -> usize {
        self.world_size
    }

    /// The collective timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    fn check_tensor(collective: Collective, t: &Tensor) -> Result<(), DistError> {
        let what = if t.device() != Device::Cpu {
            Some(format!(
                "it is on {:?}; gloo groups take CPU tensors",
                t.device()
            ))
        } else if !t.is_contiguous() {
            Some("it is not contiguous".to_owned())
        } else if t.is_sparse() {
            Some("it is sparse".to_owned())
        } else {
            None
        };
        match what {
            Some(what) => Err(DistError::Tensor { collective, what }),
            None => Ok(()),
        }
    }

    /// Turns a shim status into a result; on failure, asks the store which ranks are silent.
    fn finish(
        &self,
        collective: Collective,
        status: i32,
        err: *mut c_char,
    ) -> Result<(), DistError> {
        if status == 0 {
            return Ok(());
        }
        // SAFETY: a failed call sets `err`.
        let message = unsafe { ffi::take_error(err) };
        Err(DistError::Collective {
            rank: self.rank,
            collective,
            missing: self.silent_ranks(),
            message,
        })
    }

    /// Ranks that do not report a failure of their own within [`FAILURE_REPORT_WAIT`]. When the
    /// store is unreachable its host (rank 0 unless a launcher agent hosts it) is named.
    fn silent_ranks(&self) -> Vec<usize> {
        let mut missing = vec![0u8; self.world_size];
        let mut err: *mut c_char = std::ptr::null_mut();
        let wait_ms = FAILURE_REPORT_WAIT.min(self.timeout).as_millis() as i64;
        // SAFETY: `missing` has world_size bytes.
        let status = unsafe {
            ffi::fd_dist_missing_peers(
                self.raw.as_ptr(),
                self.rank as i32,
                self.world_size as i32,
                wait_ms,
                missing.as_mut_ptr(),
                &mut err,
            )
        };
        if status != 0 {
            // SAFETY: a failed call sets `err`.
            let _ = unsafe { ffi::take_error(err) };
            return if self.rank == 0 { Vec::new() } else { vec![0] };
        }
        (0..self.world_size).filter(|&r| missing[r] != 0).collect()
    }

    /// Combines `tensor` over every rank in place.
    pub fn all_reduce(&self, tensor: &mut Tensor, op: ReduceOp) -> Result<(), DistError> {
        Self::check_tensor(Collective::AllReduce, tensor)?;
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: `as_mut_ptr` is tch's at::Tensor*, alive for the call.
        let status = unsafe {
            ffi::fd_dist_all_reduce(
                self.raw.as_ptr(),
                tensor.as_mut_ptr() as *mut c_void,
                op.code(),
                &mut err,
            )
        };
        self.finish(Collective::AllReduce, status, err)
    }

    /// Copies rank `root`'s `tensor` into every rank's `tensor`.
    pub fn broadcast(&self, tensor: &mut Tensor, root: usize) -> Result<(), DistError> {
        Self::check_tensor(Collective::Broadcast, tensor)?;
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: as in all_reduce.
        let status = unsafe {
            ffi::fd_dist_broadcast(
                self.raw.as_ptr(),
                tensor.as_mut_ptr() as *mut c_void,
                root as i32,
                &mut err,
            )
        };
        self.finish(Collective::Broadcast, status, err)
    }

    /// Every rank's `tensor`, stacked in rank order (shape `[world_size, ...]`).
    pub fn all_gather(&self, tensor: &Tensor) -> Result<Tensor, DistError> {
        Self::check_tensor(Collective::AllGather, tensor)?;
        let mut shape = vec![self.world_size as i64];
        shape.extend(tensor.size());
        let mut out = Tensor::f_empty(shape.as_slice(), (tensor.kind(), tensor.device()))?;
        let mut input = tensor.shallow_clone();
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: both pointers are live at::Tensor*; `out` has one row per rank.
        let status = unsafe {
            ffi::fd_dist_all_gather(
                self.raw.as_ptr(),
                input.as_mut_ptr() as *mut c_void,
                out.as_mut_ptr() as *mut c_void,
                &mut err,
            )
        };
        self.finish(Collective::AllGather, status, err)?;
        Ok(out)
    }

    /// Waits until every rank reaches this point.
    pub fn barrier(&self) -> Result<(), DistError> {
        let mut err: *mut c_char = std::ptr::null_mut();
        // SAFETY: the group is live.
        let status = unsafe { ffi::fd_dist_barrier(self.raw.as_ptr(), &mut err) };
        self.finish(Collective::Barrier, status, err)
    }
}
