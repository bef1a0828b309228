//! `fusiondepth`: dense metric depth from a camera frame and a sparse LiDAR scan.
//!
//! A thin binary over the library crates: `args` knows clap, each `cmd::*` module is a few lines
//! of glue around library calls, and errors are reported once, here, with their full context.

mod args;
mod cmd;
mod progress;

use clap::Parser;

fn main() {
    let cli = args::Cli::parse();
    init_logging(cli.verbose);
    if let Err(err) = cmd::run(cli.command) {
        eprintln!("error: {err:#}");
        std::process::exit(2);
    }
}

fn init_logging(verbose: u8) {
    let default = match verbose {
        0 => "warn,fusiondepth=info",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_env("FUSIONDEPTH_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
}
