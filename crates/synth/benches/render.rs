//! Rendering cost of one synthetic frame (both colour cameras with depth, plus the LiDAR scan).

use criterion::{criterion_group, criterion_main, Criterion};
use fd_kitti::Camera;
use fd_synth::{Scene, SynthConfig};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("synth_frame");
    group.sample_size(10);
    for (w, h) in [(248usize, 75usize), (1242, 375)] {
        let cfg = SynthConfig {
            frames: 10,
            width: w,
            height: h,
            ..SynthConfig::default()
        };
        let scene = Scene::new(&cfg).expect("valid config");
        group.bench_function(format!("two_cameras_{w}x{h}"), |b| {
            b.iter(|| {
                let l = scene.render_frame(3, Camera::Left).expect("frame");
                let r = scene.render_frame(3, Camera::Right).expect("frame");
                (l.rgb.len(), r.rgb.len())
            })
        });
    }
    let scene = Scene::new(&SynthConfig {
        frames: 10,
        ..SynthConfig::default()
    })
    .expect("valid config");
    group.bench_function("hdl64_scan_0.18deg", |b| {
        b.iter(|| scene.lidar_scan(3).expect("frame").len())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
