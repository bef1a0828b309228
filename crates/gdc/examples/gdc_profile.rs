//! Runs GDC repeatedly on one bench frame for profiling, and checks the output against a dump
//! of an earlier build (bit for bit), so that speed changes can be shown not to change results.
//!
//! `cargo run --release -p fd-gdc --example gdc_profile -- <H>x<W> <runs> [threads] [--dump FILE | --check FILE]`
//!
//! Prints wall-clock and CPU time per frame (the CPU time of the calling pool thread, which is
//! the whole cost with one thread and is less disturbed by other load on a shared machine), and
//! the CPU time of stages 1–3 alone (`build_graph`).

#[path = "../benches/common/mod.rs"]
mod common;

use fd_gdc::{build_graph, correct, GdcParams};
use std::time::Instant;

/// CPU time of this thread (ms), from `/proc/thread-self/schedstat`.
fn thread_cpu_ms() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |ns| ns * 1e-6)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let res = args.first().map(String::as_str).unwrap_or("375x1242");
    let (h, w) = res.split_once('x').expect("HxW");
    let (h, w): (usize, usize) = (h.parse().expect("H"), w.parse().expect("W"));
    let runs: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10);
    let threads: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let f = common::frame(h, w);
    eprintln!("frame {} ({})", f.label, f.source);
    let params = GdcParams::fusiondepth_beams();
    let (mut best, mut best_cpu, mut best_graph_cpu) =
        (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut best_stage = [f64::INFINITY; 3];
    let mut out = None;
    for _ in 0..runs {
        let t = Instant::now();
        let (o, cpu, graph_cpu) = pool.install(|| {
            let c0 = thread_cpu_ms();
            let o = correct(&f.pred, &f.lidar, &f.calib, &params).expect("gdc");
            let c1 = thread_cpu_ms();
            let g = build_graph(&f.pred, &f.lidar, &f.calib, &params, None).expect("graph");
            std::hint::black_box(g);
            (o, c1 - c0, thread_cpu_ms() - c1)
        });
        let ms = t.elapsed().as_secs_f64() * 1e3;
        best = best.min(ms);
        best_cpu = best_cpu.min(cpu);
        best_graph_cpu = best_graph_cpu.min(graph_cpu);
        let tm = &o.timings;
        for (b, d) in best_stage.iter_mut().zip([tm.knn, tm.weights, tm.cg]) {
            *b = b.min(d.as_secs_f64() * 1e3);
        }
        out = Some(o);
    }
    eprintln!(
        "{res}: CPU {best_cpu:.1} ms/frame, stages 1-3 CPU {best_graph_cpu:.1} ms (best of {runs}; \
         best wall: frame+graph {best:.1} ms, knn {:.1} weights {:.1} cg {:.1} ms)",
        best_stage[0], best_stage[1], best_stage[2]
    );
    let out = out.expect("runs > 0");
    let bytes: Vec<u8> = std::iter::once(out.cg.iterations as u32)
        .chain(out.depth_m.as_slice().iter().map(|v| v.to_bits()))
        .flat_map(u32::to_le_bytes)
        .collect();
    match (args.get(3).map(String::as_str), args.get(4)) {
        (Some("--dump"), Some(path)) => std::fs::write(path, &bytes).expect("dump"),
        (Some("--check"), Some(path)) => {
            let old = std::fs::read(path).expect("read dump");
            let old_iters = u32::from_le_bytes(old[..4].try_into().expect("4 bytes"));
            let differ = old[4..]
                .chunks_exact(4)
                .zip(bytes[4..].chunks_exact(4))
                .filter(|(a, b)| a != b)
                .count();
            let max = old[4..]
                .chunks_exact(4)
                .zip(out.depth_m.as_slice())
                .map(|(a, &b)| (f32::from_le_bytes(a.try_into().expect("4 bytes")) - b).abs())
                .fold(0.0f32, f32::max);
            eprintln!(
                "check {res}: iterations {} (was {old_iters}), {differ} pixels differ, max |diff| {max:.3e} m",
                out.cg.iterations
            );
        }
        _ => {}
    }
}
