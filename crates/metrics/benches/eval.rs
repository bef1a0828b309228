//! Per-image evaluation cost at KITTI size (375×1242), including the cv2-style resize.

use criterion::{criterion_group, criterion_main, Criterion};
use fd_geom::{DepthMap, ImageSize};
use fd_metrics::{eigen_metrics, eigen_metrics_from_disparity, resize_bilinear_cv2, EigenConfig};

fn synthetic() -> (DepthMap, DepthMap) {
    let gt_size = ImageSize::new(1242, 375);
    // ~20k GT points like a projected 64-beam scan: every 24th pixel in the lower 60 %.
    let gt_data = (0..gt_size.area())
        .map(|i| {
            let row = i / gt_size.width;
            if row > 150 && i % 24 == 0 {
                3.0 + (i % 701) as f32 * 0.1
            } else {
                0.0
            }
        })
        .collect();
    let gt = DepthMap::from_vec(gt_size, gt_data).unwrap();
    let disp_size = ImageSize::new(640, 192);
    let disp = DepthMap::from_vec(
        disp_size,
        (0..disp_size.area())
            .map(|i| 0.02 + (i % 613) as f32 * 1e-3)
            .collect(),
    )
    .unwrap();
    (gt, disp)
}

fn bench(c: &mut Criterion) {
    let (gt, disp) = synthetic();
    let cfg = EigenConfig::default();
    let mut g = c.benchmark_group("eval_375x1242");
    g.sample_size(20);
    g.bench_function("resize_bilinear_cv2_192x640", |b| {
        b.iter(|| resize_bilinear_cv2(&disp, gt.size()).unwrap())
    });
    let depth = fd_metrics::depth_from_disparity(&disp, gt.size(), 1.0).unwrap();
    g.bench_function("eigen_metrics_median", |b| {
        b.iter(|| eigen_metrics(&depth, &gt, None, &cfg).unwrap())
    });
    g.bench_function("eigen_from_disparity_total", |b| {
        b.iter(|| eigen_metrics_from_disparity(&disp, &gt, None, &cfg).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
