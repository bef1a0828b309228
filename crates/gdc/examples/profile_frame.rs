//! Runs GDC on one realistic 375×1242 frame many times, for a profiler
//! (`perf record cargo run --release -p fd-gdc --example profile_frame -- [runs] [solver]`).

#[path = "../benches/common/mod.rs"]
mod common;

use fd_gdc::{correct, GdcParams, GdcSolver};

fn main() {
    let mut args = std::env::args().skip(1);
    let runs: usize = args.next().and_then(|a| a.parse().ok()).unwrap_or(20);
    let solver = args
        .next()
        .map(|a| GdcSolver::from_name(&a).expect("solver: fast or reference"))
        .unwrap_or_default();
    let frame = common::drive_frame(0);
    let params = GdcParams {
        solver,
        ..GdcParams::fusiondepth_beams()
    };
    let mut total = std::time::Duration::ZERO;
    for _ in 0..runs {
        let out = correct(&frame.pred, &frame.lidar, &frame.calib, &params).expect("gdc");
        total += out.timings.total;
        eprintln!("{:?}", out.timings);
    }
    eprintln!(
        "mean {:.1} ms/frame",
        total.as_secs_f64() * 1e3 / runs as f64
    );
}
