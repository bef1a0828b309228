//! GDC on libtorch tensors ([`fd_gdc_torch::correct_on_device`]) against the CPU solver
//! ([`fd_gdc::correct`]) on the realistic 375×1242 frames of a synthetic drive (≈ 70 600 free
//! pixels and ≈ 820 anchors, FusionDepth teacher settings), interleaved frame by frame.
//!
//! `cargo bench -p fd-gdc-torch --bench gdc_device`; device from `FUSIONDEPTH_DEVICE` (default
//! cpu), frames from `FD_BENCH_FRAMES` (default 4). Prints per frame and as medians: the wall
//! time of each, the device's stage split (masks, neighbours, weights, assembly, CG), the
//! queries that took the full neighbour search, how far the two outputs are apart over the
//! corrected pixels, and the load average. The first device frame (warm-up: CUDA context,
//! kernels) is run twice and only the second run counted.

#[path = "../../gdc/benches/common/mod.rs"]
mod common;

use common::{corrected_difference, load_average, median};
use fd_gdc::{correct, GdcParams, GdcTimings};
use fd_gdc_torch::{correct_on_device, KnnSearch};
use std::time::{Duration, Instant};

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn main() {
    // `cargo bench` passes `--bench`; this bench takes no other arguments.
    let device = match std::env::var("FUSIONDEPTH_DEVICE") {
        Ok(spec) => fd_nn::parse_device(&spec).unwrap_or_else(|e| {
            eprintln!("gdc_device: {e}");
            std::process::exit(2)
        }),
        Err(_) => tch::Device::Cpu,
    };
    let frames: usize = std::env::var("FD_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    let params = GdcParams::fusiondepth_beams();
    let search = KnnSearch::for_device(device);
    println!(
        "GDC on {device:?} vs fd_gdc::correct ({} rayon threads, {} torch threads), {frames} \
         frames 375x1242 | load before {}",
        rayon::current_num_threads(),
        tch::get_num_threads(),
        load_average()
    );
    let (mut cpu_ms, mut dev_ms) = (Vec::new(), Vec::new());
    let mut stages: Vec<GdcTimings> = Vec::new();
    for i in 0..frames {
        let f = common::drive_frame(i);
        let run_device = || {
            let t = Instant::now();
            let out =
                correct_on_device(device, &f.pred, &f.lidar, &f.calib, &params, None, &search)
                    .unwrap_or_else(|e| panic!("frame {i}: {e}"));
            (out, ms(t.elapsed()))
        };
        if i == 0 {
            run_device();
        }
        // Alternate which runs first, so drifting load hits both alike.
        let (cpu, (dev, stats), t_cpu, t_dev) = if i % 2 == 0 {
            let t = Instant::now();
            let cpu = correct(&f.pred, &f.lidar, &f.calib, &params).expect("cpu gdc");
            let t_cpu = ms(t.elapsed());
            let (dev, t_dev) = run_device();
            (cpu, dev, t_cpu, t_dev)
        } else {
            let (dev, t_dev) = run_device();
            let t = Instant::now();
            let cpu = correct(&f.pred, &f.lidar, &f.calib, &params).expect("cpu gdc");
            (cpu, dev, ms(t.elapsed()), t_dev)
        };
        let (max, mean) = corrected_difference(&cpu, &dev);
        let s = dev.timings;
        println!(
            "frame {i}: N_free {} N_anchor {} | CPU {t_cpu:.1} ms ({} iters) | {device:?} {t_dev:.1} \
             ms ({} iters): masks {:.1} knn {:.1} weights {:.1} assemble {:.1} cg {:.1} | \
             {} full-search queries | |Δ| max {max:.2e} mean {mean:.2e} m",
            cpu.masks.free_count(),
            cpu.masks.anchor_count(),
            cpu.cg.iterations,
            dev.cg.iterations,
            ms(s.masks),
            ms(s.knn),
            ms(s.weights),
            ms(s.assemble),
            ms(s.cg),
            stats.full_search_queries,
        );
        cpu_ms.push(t_cpu);
        dev_ms.push(t_dev);
        stages.push(s);
    }
    let stage =
        |get: fn(&GdcTimings) -> Duration| median(stages.iter().map(|s| ms(get(s))).collect());
    let (c, d) = (median(cpu_ms), median(dev_ms));
    println!(
        "median: CPU {c:.1} ms, {device:?} {d:.1} ms (ratio CPU/device {:.2}) | device stages: \
         knn {:.1} weights {:.1} assemble {:.1} cg {:.1} | load after {}",
        c / d,
        stage(|t| t.knn),
        stage(|t| t.weights),
        stage(|t| t.assemble),
        stage(|t| t.cg),
        load_average()
    );
}
