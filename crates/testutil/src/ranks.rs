//! Multi-process tests on 127.0.0.1: the variables torchrun sets for each rank.

use std::process::Command;

/// A TCP port free on 127.0.0.1 at the time of the call (the rendezvous port of a test).
pub fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind an ephemeral port");
    listener.local_addr().expect("local address").port()
}

/// Gives `cmd` the environment torchrun gives rank `rank` of `world` meeting at
/// 127.0.0.1:`port`, with gloo on the loopback interface.
pub fn as_rank(cmd: &mut Command, rank: usize, world: usize, port: u16) -> &mut Command {
    cmd.env("RANK", rank.to_string())
        .env("LOCAL_RANK", rank.to_string())
        .env("WORLD_SIZE", world.to_string())
        .env("MASTER_ADDR", "127.0.0.1")
        .env("MASTER_PORT", port.to_string())
        .env("GLOO_SOCKET_IFNAME", "lo")
}

/// Starts `world` copies of the running test binary, each running only `test` as one rank of a
/// group meeting on a free port, with `env` added; their output is captured (so the ranks'
/// test-harness lines do not interleave with the parent's).
pub fn spawn_test_ranks(
    test: &str,
    world: usize,
    env: &[(&str, &std::ffi::OsStr)],
) -> Vec<std::process::Child> {
    let port = free_port();
    (0..world)
        .map(|rank| {
            let mut cmd = Command::new(std::env::current_exe().expect("test binary path"));
            cmd.args(["--exact", test, "--nocapture", "--test-threads=1"]);
            for (k, v) in env {
                cmd.env(k, v);
            }
            as_rank(&mut cmd, rank, world, port)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("start a rank")
        })
        .collect()
}

/// Waits for every rank; panics with the stderr of the first that failed.
pub fn expect_all_succeed(children: Vec<std::process::Child>) {
    for (rank, child) in children.into_iter().enumerate() {
        let out = child.wait_with_output().expect("wait for a rank");
        assert!(
            out.status.success(),
            "rank {rank} failed: {:?}\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
