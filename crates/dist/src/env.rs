//! The process's place in the world, from the variables `torchrun` sets (and that an `srun` line
//! or a job script can set the same way).

use std::time::Duration;

use crate::DistError;

/// c10d's default collective timeout (PyTorch's `default_pg_timeout`).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30 * 60);

/// Where this process stands among the ranks and how they meet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorldEnv {
    /// This process's rank, 0-based (`RANK`).
    pub rank: usize,
    /// Number of ranks (`WORLD_SIZE`).
    pub world_size: usize,
    /// Rank on this machine (`LOCAL_RANK`); picks the GPU.
    pub local_rank: usize,
    /// Host of the rendezvous store (`MASTER_ADDR`).
    pub master_addr: String,
    /// Port of the rendezvous store (`MASTER_PORT`).
    pub master_port: u16,
    /// Set when a launcher agent hosts the store (`TORCHELASTIC_USE_AGENT_STORE=True`, as
    /// torchrun does): every rank is then a client and keys live under the restart attempt.
    pub agent_store_attempt: Option<String>,
    /// Network interfaces gloo uses (`GLOO_SOCKET_IFNAME`, comma-separated; empty: the one the
    /// host name resolves to).
    pub gloo_interfaces: String,
}

impl WorldEnv {
    /// One process alone (world size 1): what a run without a launcher is.
    pub fn single() -> Self {
        Self {
            rank: 0,
            world_size: 1,
            local_rank: 0,
            master_addr: "127.0.0.1".into(),
            master_port: 29500,
            agent_store_attempt: None,
            gloo_interfaces: String::new(),
        }
    }

    /// Reads the process environment: [`WorldEnv::single`] when `WORLD_SIZE` is unset,
    /// otherwise every variable a multi-rank run needs, each checked.
    pub fn from_env() -> Result<Self, DistError> {
        Self::from_lookup(|key| std::env::var(key).ok())
    }

    /// As [`WorldEnv::from_env`], reading variables through `lookup` (tests pass a map).
    pub fn from_lookup(lookup: impl Fn(&str) -> Option<String>) -> Result<Self, DistError> {
        let Some(world) = lookup("WORLD_SIZE") else {
            return Ok(Self::single());
        };
        let number = |key: &'static str, text: &str| -> Result<usize, DistError> {
            text.trim().parse::<usize>().map_err(|_| DistError::Env {
                var: key,
                value: text.to_owned(),
                rule: "a non-negative integer",
            })
        };
        let world_size = number("WORLD_SIZE", &world)?;
        if world_size == 0 {
            return Err(DistError::Env {
                var: "WORLD_SIZE",
                value: world,
                rule: "at least 1",
            });
        }
        let required = |key: &'static str| -> Result<String, DistError> {
            match lookup(key) {
                Some(v) => Ok(v),
                None if world_size == 1 && key != "MASTER_PORT" && key != "MASTER_ADDR" => {
                    Ok("0".into())
                }
                None => Err(DistError::MissingEnv { var: key }),
            }
        };
        let rank = number("RANK", &required("RANK")?)?;
        if rank >= world_size {
            return Err(DistError::Env {
                var: "RANK",
                value: rank.to_string(),
                rule: "below WORLD_SIZE",
            });
        }
        let local_rank = match lookup("LOCAL_RANK") {
            Some(v) => number("LOCAL_RANK", &v)?,
            None => rank,
        };
        let (master_addr, master_port) = if world_size == 1 {
            let single = Self::single();
            (
                lookup("MASTER_ADDR").unwrap_or(single.master_addr),
                single.master_port,
            )
        } else {
            let port_text = required("MASTER_PORT")?;
            let port = port_text
                .trim()
                .parse::<u16>()
                .ok()
                .filter(|p| *p > 0)
                .ok_or(DistError::Env {
                    var: "MASTER_PORT",
                    value: port_text.clone(),
                    rule: "a port number from 1 to 65535",
                })?;
            (required("MASTER_ADDR")?, port)
        };
        let agent =
            lookup("TORCHELASTIC_USE_AGENT_STORE").is_some_and(|v| v.eq_ignore_ascii_case("true"));
        let agent_store_attempt =
            agent.then(|| lookup("TORCHELASTIC_RESTART_COUNT").unwrap_or_else(|| "0".into()));
        Ok(Self {
            rank,
            world_size,
            local_rank,
            master_addr,
            master_port,
            agent_store_attempt,
            gloo_interfaces: lookup("GLOO_SOCKET_IFNAME").unwrap_or_default(),
        })
    }

    /// More than one rank.
    pub fn is_distributed(&self) -> bool {
        self.world_size > 1
    }

    /// Rank 0: the one that writes checkpoints, logs and plots.
    pub fn is_primary(&self) -> bool {
        self.rank == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> Result<WorldEnv, DistError> {
        let map: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        WorldEnv::from_lookup(|k| map.get(k).cloned())
    }

    #[test]
    fn no_launcher_is_one_rank() {
        assert_eq!(env(&[]).unwrap(), WorldEnv::single());
    }

    #[test]
    fn torchrun_variables_are_read() {
        let w = env(&[
            ("WORLD_SIZE", "4"),
            ("RANK", "3"),
            ("LOCAL_RANK", "1"),
            ("MASTER_ADDR", "node0"),
            ("MASTER_PORT", "29400"),
            ("TORCHELASTIC_USE_AGENT_STORE", "True"),
            ("TORCHELASTIC_RESTART_COUNT", "2"),
        ])
        .unwrap();
        assert_eq!((w.rank, w.world_size, w.local_rank), (3, 4, 1));
        assert_eq!((w.master_addr.as_str(), w.master_port), ("node0", 29400));
        assert_eq!(w.agent_store_attempt.as_deref(), Some("2"));
        assert!(w.is_distributed() && !w.is_primary());
    }

    #[test]
    fn bad_values_name_the_variable() {
        let base = [
            ("WORLD_SIZE", "2"),
            ("MASTER_ADDR", "h"),
            ("MASTER_PORT", "1"),
        ];
        let with = |extra: (&'static str, &'static str)| {
            let mut v = base.to_vec();
            v.push(extra);
            env(&v).unwrap_err().to_string()
        };
        assert!(with(("RANK", "2")).contains("RANK"));
        assert!(with(("RANK", "x")).contains("'x'"));
        let missing = env(&[("WORLD_SIZE", "2"), ("RANK", "0")]).unwrap_err();
        assert!(
            matches!(missing, DistError::MissingEnv { var: "MASTER_PORT" }),
            "{missing}"
        );
        let port = env(&[
            ("WORLD_SIZE", "2"),
            ("RANK", "0"),
            ("MASTER_ADDR", "h"),
            ("MASTER_PORT", "70000"),
        ])
        .unwrap_err();
        assert!(port.to_string().contains("MASTER_PORT"), "{port}");
    }
}
