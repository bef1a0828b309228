//! Per-frame cost of the LiDAR pre-processing at 192×640 on the reference 64-beam scan:
//! sparsify (64 → 4 beams), projection (native 1242×375), pad-and-pool lidar map, PDR, and the
//! whole chain. Skips (with a message) when `shared/fixtures/reference` is absent.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use fd_geom::{
    compose_image_from_velo, lidar_map, pad_and_pool, project_velodyne, BeamSampler, BeamSelection,
    ImageSize, LidarAlignment, LidarMapOptions, Pdr, PdrBuilder, PdrMode, PdrWindow,
    ProjectionOptions, NET_SIZE,
};
use fd_kitti::{velodyne, Calibration, Camera};
use std::time::Duration;

const NATIVE: ImageSize = ImageSize::new(1242, 375);

fn preprocess(c: &mut Criterion) {
    let Some(dir) = fd_testutil::fixture_dir("reference") else {
        return;
    };
    let scan = velodyne::read_bin(&dir.join("velo64_0000000000.bin"))
        .expect("fixture scan")
        .cloud;
    let calib = Calibration::load_files(
        &dir.join("calib_cam_to_cam.txt"),
        &dir.join("calib_velo_to_cam.txt"),
        None,
    )
    .expect("fixture calibration");
    let m = compose_image_from_velo(
        &calib.camera(Camera::Left).expect("cam 2").p_rect,
        &calib.rect_from_cam0(),
        &calib.cam0_from_velo,
    );
    let proj = ProjectionOptions::default();
    let map_opts = LidarMapOptions::default();
    let sampler = BeamSampler::new(BeamSelection::default()).expect("sampler");
    let four = sampler.sample(&scan);
    let native = project_velodyne(&four, &m, NATIVE, &proj);
    let net = pad_and_pool(&native, NET_SIZE).expect("pad");
    let net_div100 = net.to_depth_map_div100();
    let mut builder = PdrBuilder::new(PdrMode::Stencil, PdrWindow::default()).expect("pdr");
    let mut out = Pdr::zeros(NET_SIZE);

    let mut g = c.benchmark_group("preprocess_192x640");
    g.sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    g.bench_function("sparsify_64_to_4beam", |b| {
        b.iter(|| sampler.sample(black_box(&scan)))
    });
    g.bench_function("project_4beam_native", |b| {
        b.iter(|| project_velodyne(black_box(&four), &m, NATIVE, &proj))
    });
    g.bench_function("project_64beam_native", |b| {
        b.iter(|| project_velodyne(black_box(&scan), &m, NATIVE, &proj))
    });
    g.bench_function("pad_pool_div100", |b| {
        b.iter(|| {
            pad_and_pool(black_box(&native), NET_SIZE)
                .expect("pad")
                .to_depth_map_div100()
        })
    });
    g.bench_function("aligned_lidar_map_div100", |b| {
        let aligned = LidarMapOptions {
            alignment: LidarAlignment::Aligned,
            ..map_opts
        };
        b.iter(|| {
            lidar_map(black_box(&four), &m, NATIVE, &aligned, false)
                .expect("map")
                .to_depth_map_div100()
        })
    });
    g.bench_function("pdr_stencil", |b| {
        b.iter(|| builder.build_into(black_box(&net_div100), &mut out))
    });
    let mut disc =
        PdrBuilder::new(PdrMode::Disc { radius: 2.0 }, PdrWindow::default()).expect("disc");
    g.bench_function("pdr_disc_r2", |b| {
        b.iter(|| disc.build_into(black_box(&net_div100), &mut out))
    });
    g.bench_function("total_sparsify_project_map_pdr", |b| {
        b.iter(|| {
            let four = sampler.sample(black_box(&scan));
            let map = lidar_map(&four, &m, NATIVE, &map_opts, false).expect("map");
            builder.build_into(&map.to_depth_map_div100(), &mut out);
        })
    });
    g.finish();
}

criterion_group!(benches, preprocess);
criterion_main!(benches);
