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
