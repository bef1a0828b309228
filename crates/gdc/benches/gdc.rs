//! GDC speed at 192×640, 352×1216 (fixture inputs) and 375×1242 (re-created synthetic scene:
//! ≈ 70 600 free pixels and ≈ 830 anchors, as on real KITTI frames), FusionDepth teacher
//! settings, for each solver, and how far the solvers' outputs are apart (they should not be). Compare with `shared/fixtures/gdc/timings.jsonl`
//! (Python reference: 0.12–0.26 s at 192×640, 0.54–1.04 s at 352×1216, 0.6–1.3 s at native).
//!
//! Besides criterion's timings this prints, per resolution: the point counts, CG iterations,
//! ms/frame and FPS with the median of each stage over a few runs, for one frame at a time on
//! one thread and on all threads, and for batch mode (`correct_stream`, 2 frames in flight),
//! each with the load average at that moment (other load on a shared machine slows all of it).

mod common;

use common::{frame, load_average, median, BenchFrame};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use fd_gdc::{
    correct, correct_batch, correct_stream, BatchOptions, GdcFrame, GdcInput, GdcParams, GdcSolver,
    GdcTimings,
};
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

const RESOLUTIONS: [(usize, usize); 3] = [(192, 640), (352, 1216), (375, 1242)];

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
        (0..5)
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
        "[gdc {} {}, {} solver, single frame, {threads} thread(s)] N_free {} N_anchor {} lidar px {} | CG {} iters \
         (rel {:.2e}) | {:.1} ms/frame = {:.1} FPS (median) | median wall ms: masks {:.2} knn {:.2} \
         weights {:.2} assemble {:.2} cg {:.2} total {:.2}{cpu} | load {}",
        f.label,
        f.source,
        params.solver.name(),
        o.masks.free_count(),
        o.masks.anchor_count(),
        f.lidar.count_valid(),
        o.cg.iterations,
        o.cg.relative_residual(),
        stage(|t| t.total),
        1e3 / stage(|t| t.total),
        stage(|t| t.masks),
        stage(|t| t.knn),
        stage(|t| t.weights),
        stage(|t| t.assemble),
        stage(|t| t.cg),
        stage(|t| t.total),
        load_average(),
    );
}

/// How far the fast solver's output is from the reference solver's on this frame.
fn print_solver_difference(f: &BenchFrame, params: &GdcParams) {
    let (fast, reference) = common::with_both_solvers(f, params);
    let (max, mean) = common::corrected_difference(&fast, &reference);
    eprintln!(
        "[gdc {} fast vs reference solver] CG iters {} vs {} | over {} corrected pixels: max |Δ| {:.2e} m, mean |Δ| {:.2e} m",
        f.label,
        fast.cg.iterations,
        reference.cg.iterations,
        fast.masks.free_count(),
        max,
        mean
    );
}

/// Batch mode as a data-set run does it: `frames` copies of the frame through
/// [`correct_stream`] with `in_flight` frames at once; prints ms/frame, FPS and the median
/// stage times of the frames (each frame's own wall-clock stages, overlapping other frames).
fn print_batch(f: &BenchFrame, params: &GdcParams, frames: usize, in_flight: usize) {
    let input = GdcInput {
        pred_depth_m: f.pred.clone(),
        lidar_m: f.lidar.clone(),
        calib: f.calib,
        subsample_mask: None,
    };
    let mut timings = Vec::new();
    let start = Instant::now();
    let summary = correct_stream(
        frames,
        params,
        &BatchOptions {
            frames_in_flight: in_flight,
        },
        |_| Ok::<_, std::convert::Infallible>(input.clone()),
        |_, result| {
            timings.push(result.expect("gdc").timings);
            ControlFlow::Continue(())
        },
    );
    let per_frame = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    assert_eq!(summary.done, frames);
    let stage = |get: fn(&GdcTimings) -> Duration| {
        median(timings.iter().map(get).collect()).as_secs_f64() * 1e3
    };
    eprintln!(
        "[gdc {} batch, {in_flight} in flight, {frames} frames, {} threads] {per_frame:.1} ms/frame = \
         {:.1} FPS | median per-frame wall ms: knn {:.1} weights {:.1} cg {:.1} total {:.1} | load {}",
        f.label,
        rayon::current_num_threads(),
        1e3 / per_frame,
        stage(|t| t.knn),
        stage(|t| t.weights),
        stage(|t| t.cg),
        stage(|t| t.total),
        load_average(),
    );
}

/// The same batch through [`correct_batch`] (a rayon parallel iterator over frames, each frame's
/// stages nested in it), for comparison with [`print_batch`].
fn print_par_batch(f: &BenchFrame, params: &GdcParams, frames: usize) {
    let batch: Vec<GdcFrame> = (0..frames)
        .map(|_| GdcFrame {
            pred_depth_m: &f.pred,
            lidar_m: &f.lidar,
            calib: &f.calib,
        })
        .collect();
    let start = Instant::now();
    for r in correct_batch(&batch, params) {
        r.expect("gdc");
    }
    let per_frame = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
    eprintln!(
        "[gdc {} correct_batch (rayon over frames), {frames} frames, {} threads] {per_frame:.1} ms/frame = \
         {:.1} FPS | load {}",
        f.label,
        rayon::current_num_threads(),
        1e3 / per_frame,
        load_average(),
    );
}

fn bench_gdc(c: &mut Criterion) {
    let params = GdcParams::fusiondepth_beams();
    let frames: Vec<BenchFrame> = RESOLUTIONS.iter().map(|&(h, w)| frame(h, w)).collect();
    for f in &frames {
        for solver in GdcSolver::ALL {
            let p = GdcParams {
                solver,
                ..params.clone()
            };
            print_stages(f, &p, 1);
            print_stages(f, &p, rayon::current_num_threads());
        }
        print_solver_difference(f, &params);
        print_batch(f, &params, 8, 2);
        print_par_batch(f, &params, 8);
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

    // Batch mode, as a data-set run does it: 4 frames per call, 2 in flight.
    let mut group = c.benchmark_group("gdc_stream4");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(6));
    for f in &frames {
        let input = GdcInput {
            pred_depth_m: f.pred.clone(),
            lidar_m: f.lidar.clone(),
            calib: f.calib,
            subsample_mask: None,
        };
        group.throughput(Throughput::Elements(4));
        group.bench_with_input(BenchmarkId::from_parameter(&f.label), &input, |b, input| {
            b.iter(|| {
                let summary = correct_stream(
                    4,
                    &params,
                    &BatchOptions {
                        frames_in_flight: 2,
                    },
                    |_| Ok::<_, std::convert::Infallible>(input.clone()),
                    |_, r| {
                        r.expect("gdc");
                        ControlFlow::Continue(())
                    },
                );
                assert_eq!(summary.done, 4);
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_gdc);
criterion_main!(benches);
