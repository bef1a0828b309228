//! `fusiondepth bench`: per-frame time of the LiDAR pre-processing chain at 640×192 (sparsify to
//! 4 beams, project + pad + pool to the network map, PDR), stage by stage. The criterion bench
//! `cargo bench -p fd-geom --bench preprocess` measures the same chain with statistics.

use crate::args::BenchArgs;
use anyhow::{Context, Result};
use fd_geom::lidar_map::{lidar_map, LidarMapOptions};
use fd_geom::pdr::{PdrBuilder, PdrMode, PdrWindow};
use fd_geom::sparsify::BeamSampler;
use fd_geom::{ImageSize, PointCloud};
use fd_kitti::{Calibration, Camera};
use std::time::{Duration, Instant};

/// The scan and calibration to time: the user's, or a synthetic HDL-64E frame.
fn inputs(args: &BenchArgs) -> Result<(PointCloud, Calibration, String)> {
    match (&args.scan, &args.calib) {
        (Some(scan), Some(calib)) => {
            let cloud = fd_kitti::velodyne::read_bin(scan)?.cloud;
            let calib = Calibration::load_dir(calib)?;
            Ok((cloud, calib, scan.display().to_string()))
        }
        (None, None) => {
            let cfg = fd_synth::SynthConfig {
                frames: fd_synth::config::MIN_FRAMES,
                ..Default::default()
            };
            let scene = fd_synth::Scene::new(&cfg).context("building the synthetic scene")?;
            let cloud = scene
                .lidar_scan(0)
                .context("ray-casting the synthetic scan")?;
            Ok((
                cloud,
                scene.calibration().clone(),
                "synthetic HDL-64E scan".into(),
            ))
        }
        _ => anyhow::bail!("--scan and --calib go together"),
    }
}

/// Median of a list of durations, in microseconds.
fn median_us(times: &mut [Duration]) -> f64 {
    times.sort();
    times[times.len() / 2].as_secs_f64() * 1e6
}

/// Times each stage `iters` times and prints the medians.
pub fn run(args: BenchArgs) -> Result<()> {
    anyhow::ensure!(args.iters > 0, "--iters must be at least 1");
    let (cloud, calib, what) = inputs(&args)?;
    let image_from_velo = calib.image_from_velo(Camera::Left)?;
    let native = calib.camera(Camera::Left)?.size;
    let sampler = BeamSampler::new(Default::default())?;
    let opts = LidarMapOptions::default();
    let net = ImageSize::new(640, 192);
    let mut pdr = PdrBuilder::new(PdrMode::Stencil, PdrWindow::official_for(net))?;
    let (mut t_sparse, mut t_map, mut t_pdr, mut t_total) = (vec![], vec![], vec![], vec![]);
    let mut n_beam = 0;
    let mut n_pix = 0;
    for _ in 0..args.iters {
        let t0 = Instant::now();
        let sparse = sampler.sample(&cloud);
        let t1 = Instant::now();
        let map = lidar_map(&sparse, &image_from_velo, native, &opts, false)?;
        let div100 = map.to_depth_map_div100();
        let t2 = Instant::now();
        let p = pdr.build(&div100);
        let t3 = Instant::now();
        std::hint::black_box(&p);
        n_beam = sparse.len();
        n_pix = map.len();
        t_sparse.push(t1 - t0);
        t_map.push(t2 - t1);
        t_pdr.push(t3 - t2);
        t_total.push(t3 - t0);
    }
    println!("pre-processing per frame, median of {} runs ({what}: {} points -> {n_beam} 4-beam points -> {n_pix} LiDAR pixels at 640x192)", args.iters, cloud.len());
    println!(
        "  sparsify (4 beams)        {:>9.1} us",
        median_us(&mut t_sparse)
    );
    println!(
        "  project + pad + pool      {:>9.1} us",
        median_us(&mut t_map)
    );
    println!(
        "  PDR (stencil)             {:>9.1} us",
        median_us(&mut t_pdr)
    );
    let total = median_us(&mut t_total);
    println!(
        "  total                     {:>9.1} us  ({:.0} frames/s)",
        total,
        1e6 / total
    );
    Ok(())
}
