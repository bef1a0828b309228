//! GDC speed at 192×640, 352×1216 (fixture inputs) and 375×1242 (re-created synthetic scene),
//! FusionDepth teacher settings. Compare with `shared/fixtures/gdc/timings.jsonl`
//! (Python reference: 0.12–0.26 s at 192×640, 0.54–1.04 s at 352×1216, 0.6–1.3 s at native).
//!
//! Besides criterion's timings this prints, per resolution, the point counts, CG iterations and
//! the median of each stage over a few runs.

mod common;

use common::{frame, BenchFrame};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fd_gdc::{correct, correct_batch, GdcFrame, GdcParams, GdcTimings};
use std::time::Duration;

const RESOLUTIONS: [(usize, usize); 3] = [(192, 640), (352, 1216), (375, 1242)];

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// CPU time this thread has run, from `/proc/thread-self/schedstat` (Linux); lets us report
/// uncontended costs on a shared machine where wall-clock times are inflated by other load.
fn thread_cpu_time() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(Duration::from_nanos(ns))
}

/// Runs `runs` corrections on a `threads`-thread pool and prints the median wall-clock stage
/// times; with one thread also the median CPU time per frame (immune to other load).
fn print_stages(f: &BenchFrame, params: &GdcParams, threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let runs: Vec<_> = pool.install(|| {
        (0..7)
            .map(|_| {
                let cpu0 = thread_cpu_time();
                let out = correct(&f.pred, &f.lidar, &f.calib, params).expect("gdc");
                let cpu = cpu0.zip(thread_cpu_time()).map(|(a, b)| b - a);
                (out, cpu)
            })
            .collect()
    });
    let stage = |get: fn(&GdcTimings) -> Duration| {
        median(runs.iter().map(|(o, _)| get(&o.timings)).collect()).as_secs_f64() * 1e3
    };
    let cpu = if threads == 1 {
        runs.iter()
            .map(|r| r.1)
            .collect::<Option<Vec<_>>>()
            .map(|v| format!(" | CPU {:.2} ms/frame", median(v).as_secs_f64() * 1e3))
            .unwrap_or_default()
    } else {
        String::new()
    };
    let o = &runs[0].0;
    eprintln!(
        "[gdc {} {}, {threads} thread(s)] N_free {} N_anchor {} lidar px {} | CG {} iters (rel {:.2e}) | \
         median wall ms: masks {:.2} knn {:.2} weights {:.2} assemble {:.2} cg {:.2} total {:.2}{cpu}",
        f.label,
        f.source,
        o.masks.free_count(),
        o.masks.anchor_count(),
        f.lidar.count_valid(),
        o.cg.iterations,
        o.cg.relative_residual(),
        stage(|t| t.masks),
        stage(|t| t.knn),
        stage(|t| t.weights),
        stage(|t| t.assemble),
        stage(|t| t.cg),
        stage(|t| t.total),
    );
}

fn bench_gdc(c: &mut Criterion) {
    let params = GdcParams::fusiondepth_beams();
    let frames: Vec<BenchFrame> = RESOLUTIONS.iter().map(|&(h, w)| frame(h, w)).collect();
    for f in &frames {
        print_stages(f, &params, 1);
        print_stages(f, &params, rayon::current_num_threads());
    }

    let mut group = c.benchmark_group("gdc_frame");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(4));
    for f in &frames {
        group.throughput(Throughput::Elements(1));
        group.bench_with_input(BenchmarkId::from_parameter(&f.label), f, |b, f| {
            b.iter(|| correct(&f.pred, &f.lidar, &f.calib, &params).expect("gdc"))
        });
    }
    group.finish();

    // Frame-level parallelism, as the batch subcommand runs it: 4 frames per call.
    let mut group = c.benchmark_group("gdc_batch4");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(6));
    for f in &frames {
        let batch: Vec<GdcFrame> = (0..4)
            .map(|_| GdcFrame {
                pred_depth_m: &f.pred,
                lidar_m: &f.lidar,
                calib: &f.calib,
            })
            .collect();
        group.throughput(Throughput::Elements(batch.len() as u64));
        group.bench_with_input(BenchmarkId::from_parameter(&f.label), &batch, |b, batch| {
            b.iter(|| {
                for r in correct_batch(batch, &params) {
                    r.expect("gdc");
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_gdc);
criterion_main!(benches);
