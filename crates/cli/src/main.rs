//! `fusiondepth`: dense metric depth from a camera frame and a sparse LiDAR scan.
//!
//! A thin binary over the library crates: `args` knows clap, each `cmd::*` module is a few lines
//! of glue around library calls, and errors are reported once, here, with their full context.

mod args;
mod cmd;
mod progress;

use clap::Parser;

/// mimalloc keeps freed pages for reuse: with glibc's allocator, the multi-megabyte buffers of
/// each training frame (decoded image, velodyne scan, PDR planes) go back to the kernel and cost
/// ~1.5 ms of page faults per frame to get again.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    let cli = args::Cli::parse();
    init_logging(cli.verbose);
    // libtorch's CUDA backend must be loaded before its first CUDA query (a seed, a device
    // count), or CUDA stays off for the process; `--device` values are checked later.
    #[cfg(feature = "nn")]
    if asks_for_cuda(std::env::args()) {
        let _ = fd_nn::device::load_cuda_backend();
    }
    if let Err(err) = cmd::run(cli.command) {
        eprintln!("error: {err:#}");
        std::process::exit(2);
    }
}

#[cfg(feature = "nn")]
/// Whether the command line names a CUDA device (`--device cuda[:N]` or `--device=cuda...`).
fn asks_for_cuda(args: impl Iterator<Item = String>) -> bool {
    let mut previous_was_flag = false;
    for arg in args {
        let value = match arg.strip_prefix("--device=") {
            Some(v) => Some(v.to_owned()),
            None if previous_was_flag => Some(arg.clone()),
            None => None,
        };
        if value.is_some_and(|v| {
            let v = v.trim().to_ascii_lowercase();
            v.starts_with("cuda") || v == "gpu"
        }) {
            return true;
        }
        previous_was_flag = arg == "--device";
    }
    false
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        // A data-parallel rank other than 0 says only what went wrong.
        _ if progress::is_secondary_rank() => "error",
        // The libraries' info lines are once per run (a resume, 16-bit images scaled, the size
        // of a completion training set); per-frame detail stays at debug.
        0 => "warn,fusiondepth=info,fd_kitti=info,fd_train=info",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("FUSIONDEPTH_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    // Colour only for a person at a terminal: a log redirected to a file or a pipe stays plain
    // text, and NO_COLOR (no-color.org) turns it off everywhere.
    let colour = std::io::IsTerminal::is_terminal(&std::io::stderr())
        && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(colour)
        .with_target(false)
        .init();
}
