//! Behaviour on small synthetic frames: edge cases, errors, determinism. No fixtures needed.

use fd_gdc::{
    build_graph, correct, correct_batch, correct_stream, correct_subsampled, BatchFrameError,
    BatchOptions, DegeneratePolicy, GdcCalib, GdcError, GdcFrame, GdcInput, GdcParams, GdcStatus,
};
use fd_geom::{DepthMap, ImageSize};
use std::ops::ControlFlow;

const W: usize = 160;
const H: usize = 60;

/// A camera looking at a ground plane 1.65 m below it (the pitch band sees only ground), with
/// a slightly tilted horizon so depths vary along rows too.
fn calib() -> GdcCalib {
    GdcCalib {
        f_u: 150.0,
        f_v: 150.0,
        c_u: 80.0,
        c_v: 20.0,
        b_x: -0.06,
        b_y: 0.0,
    }
}

fn true_depth(r: usize, c: usize) -> f32 {
    let k = calib();
    let ray_y = (r as f64 - k.c_v) / k.f_v + 0.0005 * (c as f64 - k.c_u) / k.f_u;
    if ray_y <= 0.0 {
        0.0
    } else {
        (1.65 / ray_y).min(100.0) as f32
    }
}

/// (prediction, LiDAR): the prediction is 6 % too far with a smooth ripple; LiDAR samples the
/// truth on a few rows (every other pixel).
fn frame() -> (DepthMap, DepthMap) {
    let size = ImageSize::new(W, H);
    let mut pred = Vec::with_capacity(W * H);
    let mut lidar = Vec::with_capacity(W * H);
    for r in 0..H {
        for c in 0..W {
            let t = true_depth(r, c);
            let ripple =
                1.0 + 0.02 * ((c as f32) * 0.11).sin() + 0.003 * ((r * 7 + c * 3) % 5) as f32;
            pred.push(if t > 0.0 { t * 1.06 * ripple } else { 100.0 });
            let beam = [30, 36, 44, 54].contains(&r) && c % 2 == 0;
            lidar.push(if beam { t } else { 0.0 });
        }
    }
    (
        DepthMap::from_vec(size, pred).unwrap(),
        DepthMap::from_vec(size, lidar).unwrap(),
    )
}

/// The band and box of the FusionDepth preset, widened so this small camera sees enough ground.
fn params() -> GdcParams {
    GdcParams {
        consider_range_deg: (-0.1, 15.0),
        ..GdcParams::fusiondepth_beams()
    }
}

#[test]
fn corrects_towards_the_lidar_and_pastes_it() {
    let (pred, lidar) = frame();
    let out = correct(&pred, &lidar, &calib(), &params()).unwrap();
    assert_eq!(out.status, GdcStatus::Corrected);
    assert!(out.masks.anchor_count() > 0 && out.masks.free_count() > 0);
    // Mean error over free pixels between the beams.
    let mut before = 0.0;
    let mut after = 0.0;
    for (i, &free) in out.masks.free.iter().enumerate() {
        let t = true_depth(i / W, i % W);
        if free && (30..=54).contains(&(i / W)) && lidar.as_slice()[i] <= 0.0 {
            before += (pred.as_slice()[i] - t).abs();
            after += (out.depth_m.as_slice()[i] - t).abs();
        }
    }
    assert!(after < 0.9 * before, "error {before} -> {after}");
    for (i, &g) in lidar.as_slice().iter().enumerate() {
        if g > 0.0 {
            assert_eq!(out.depth_m.as_slice()[i], g);
        } else if !out.masks.free[i] {
            assert_eq!(out.depth_m.as_slice()[i], pred.as_slice()[i]);
        }
    }
}

#[test]
fn lidar_outside_the_band_is_pasted_but_never_anchors() {
    let (pred, mut lidar) = frame();
    // A LiDAR return in the sky rows (outside the box and the band).
    lidar.set(2, 10, 33.0);
    let out = correct(&pred, &lidar, &calib(), &params()).unwrap();
    assert_eq!(out.depth_m.get(2, 10), 33.0);
    assert!(!out.masks.anchor[2 * W + 10] && !out.masks.free[2 * W + 10]);
}

#[test]
fn without_anchors_the_prediction_comes_back_with_lidar_pasted() {
    let (pred, _) = frame();
    let mut lidar = DepthMap::zeros(pred.size());
    lidar.set(1, 1, 7.5); // outside the band: pasted, no anchor
    let out = correct(&pred, &lidar, &calib(), &params()).unwrap();
    assert_eq!(out.status, GdcStatus::NoAnchors);
    assert_eq!(out.cg.iterations, 0);
    let mut expected = pred.clone();
    expected.set(1, 1, 7.5);
    assert_eq!(out.depth_m, expected);
}

#[test]
fn negative_lidar_means_no_return() {
    let (pred, lidar) = frame();
    let minus_one: Vec<f32> = lidar
        .as_slice()
        .iter()
        .map(|&v| if v > 0.0 { v } else { -1.0 })
        .collect();
    let minus_one = DepthMap::from_vec(lidar.size(), minus_one).unwrap();
    let a = correct(&pred, &lidar, &calib(), &params()).unwrap();
    let b = correct(&pred, &minus_one, &calib(), &params()).unwrap();
    assert_eq!(a.depth_m, b.depth_m);
}

#[test]
fn too_few_points_is_not_an_error() {
    let size = ImageSize::new(3, 3);
    let pred = DepthMap::from_vec(size, vec![10.0; 9]).unwrap();
    let mut lidar = DepthMap::zeros(size);
    lidar.set(2, 1, 10.5);
    let wide = GdcParams {
        consider_range_deg: (-60.0, 60.0),
        ..GdcParams::fusiondepth_beams()
    };
    let k = GdcCalib {
        f_u: 10.0,
        f_v: 10.0,
        c_u: 1.0,
        c_v: 1.0,
        b_x: 0.0,
        b_y: 0.0,
    };
    let out = correct(&pred, &lidar, &k, &wide).unwrap();
    assert_eq!(out.status, GdcStatus::TooFewPoints);
    assert_eq!(out.depth_m.get(2, 1), 10.5);
}

#[test]
fn equal_neighbour_depths_follow_the_policy() {
    // A flat, constant-depth prediction: every neighbourhood is degenerate.
    let (_, lidar) = frame();
    let flat = DepthMap::from_vec(ImageSize::new(W, H), vec![12.0; W * H]).unwrap();
    let mut lidar_flat = lidar.clone();
    for v in lidar_flat.as_mut_slice() {
        if *v > 0.0 {
            *v = 12.5;
        }
    }
    let wide = GdcParams {
        consider_range_deg: (-30.0, 30.0),
        ..params()
    };
    let out = correct(&flat, &lidar_flat, &calib(), &wide).unwrap();
    assert!(out.degenerate_rows > 0);
    assert!(out.depth_m.as_slice().iter().all(|v| v.is_finite()));
    let fail = GdcParams {
        degenerate: DegeneratePolicy::Fail,
        ..wide
    };
    let err = correct(&flat, &lidar_flat, &calib(), &fail).unwrap_err();
    assert!(
        matches!(err, GdcError::DegenerateNeighbourhood { .. }),
        "{err}"
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let (mut pred, lidar) = frame();
    let small = DepthMap::zeros(ImageSize::new(W - 1, H));
    let err = correct(&pred, &small, &calib(), &params()).unwrap_err();
    assert!(matches!(err, GdcError::SizeMismatch { .. }), "{err}");

    pred.set(3, 4, f32::NAN);
    let err = correct(&pred, &lidar, &calib(), &params()).unwrap_err();
    match err {
        GdcError::NonFinite { row, col, .. } => assert_eq!((row, col), (3, 4)),
        other => panic!("unexpected {other}"),
    }
    let (pred, mut lidar) = frame();
    lidar.set(5, 6, f32::INFINITY);
    assert!(matches!(
        correct(&pred, &lidar, &calib(), &params()),
        Err(GdcError::NonFinite { .. })
    ));

    let (pred, lidar) = frame();
    let mut bad = calib();
    bad.f_u = 0.0;
    assert!(matches!(
        correct(&pred, &lidar, &bad, &params()),
        Err(GdcError::InvalidCalibration(_))
    ));
    let zero_k = GdcParams { k: 0, ..params() };
    assert!(matches!(
        correct(&pred, &lidar, &calib(), &zero_k),
        Err(GdcError::InvalidParameter(_))
    ));
    let sub = GdcParams::plpp_batch();
    assert!(matches!(
        correct_subsampled(&pred, &lidar, &calib(), &sub, &[true; 3]),
        Err(GdcError::SubsampleMaskSize { .. })
    ));
}

#[test]
fn results_do_not_depend_on_threads_or_batching() {
    let (pred, lidar) = frame();
    let k = calib();
    let p = params();
    let many = correct(&pred, &lidar, &k, &p).unwrap();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| correct(&pred, &lidar, &k, &p).unwrap());
    assert_eq!(many.depth_m, one.depth_m);
    assert_eq!(many.cg.iterations, one.cg.iterations);
    let frames = [GdcFrame {
        pred_depth_m: &pred,
        lidar_m: &lidar,
        calib: &k,
    }; 3];
    for r in correct_batch(&frames, &p) {
        assert_eq!(r.unwrap().depth_m, many.depth_m);
    }
}

#[test]
fn gdc_lowers_its_own_objective() {
    let (pred, lidar) = frame();
    let k = calib();
    let graph = build_graph(&pred, &lidar, &k, &params(), None).unwrap();
    let out = correct(&pred, &lidar, &k, &params()).unwrap();
    // Before: the prediction with anchors clamped to the LiDAR (the CG start).
    let mut start = pred.clone();
    for (o, &g) in start.as_mut_slice().iter_mut().zip(lidar.as_slice()) {
        if g > 0.0 {
            *o = g;
        }
    }
    let (before, after) = (
        graph.reconstruction_error(&start),
        graph.reconstruction_error(&out.depth_m),
    );
    // CG on the normal equations lowers ‖A·x − b‖ monotonically from its start.
    assert!(after < before, "objective {before} -> {after}");
}

/// Frames for the streaming tests: index 1 fails to load, index 3 has a mismatched LiDAR map
/// (a GDC error), index 4 panics in the loader; the others are the test frame.
fn stream_input(index: usize) -> Result<GdcInput, String> {
    let (pred, lidar) = frame();
    match index {
        1 => Err(format!("frame {index}: no such file")),
        3 => Ok(GdcInput {
            lidar_m: DepthMap::zeros(ImageSize::new(W, H - 1)),
            pred_depth_m: pred,
            calib: calib(),
            subsample_mask: None,
        }),
        4 => panic!("loader bug"),
        _ => Ok(GdcInput {
            pred_depth_m: pred,
            lidar_m: lidar,
            calib: calib(),
            subsample_mask: None,
        }),
    }
}

#[test]
fn stream_reports_every_frame_and_failures_do_not_stop_it() {
    let (pred, lidar) = frame();
    let expected = correct(&pred, &lidar, &calib(), &params()).unwrap();
    // The caller outside any pool, then inside a one-thread pool (it must help, not deadlock).
    for pool_threads in [None, Some(1)] {
        for frames_in_flight in [0, 1, 3] {
            let n = 7;
            let mut seen = vec![false; n];
            let mut last_done = 0;
            let mut run = || {
                correct_stream(
                    n,
                    &params(),
                    &BatchOptions { frames_in_flight },
                    stream_input,
                    |progress, result| {
                        assert!(!seen[progress.index], "frame {} twice", progress.index);
                        seen[progress.index] = true;
                        assert_eq!(progress.done, last_done + 1);
                        last_done = progress.done;
                        assert_eq!(progress.total, n);
                        match (progress.index, result) {
                            (1, Err(BatchFrameError::Load(e))) => assert!(e.contains("frame 1")),
                            (3, Err(BatchFrameError::Gdc(GdcError::SizeMismatch { .. }))) => {}
                            (4, Err(BatchFrameError::Panicked(m))) => assert_eq!(m, "loader bug"),
                            (i, Ok(out)) if ![1, 3, 4].contains(&i) => {
                                assert_eq!(out.depth_m, expected.depth_m);
                                assert_eq!(out.cg.iterations, expected.cg.iterations);
                            }
                            (i, r) => panic!("frame {i}: unexpected {:?}", r.map(|o| o.status)),
                        }
                        ControlFlow::Continue(())
                    },
                )
            };
            let summary = match pool_threads {
                None => run(),
                Some(t) => rayon::ThreadPoolBuilder::new()
                    .num_threads(t)
                    .build()
                    .unwrap()
                    .install(run),
            };
            assert!(seen.iter().all(|&s| s), "{seen:?}");
            assert_eq!((summary.total, summary.done, summary.failed), (n, n, 3));
            assert!(!summary.stopped);
        }
    }
}

#[test]
fn stream_stops_when_asked() {
    let mut calls = 0;
    let summary = correct_stream(
        50,
        &params(),
        &BatchOptions {
            frames_in_flight: 2,
        },
        |_| stream_input(0),
        |_, result| {
            calls += 1;
            assert!(result.is_ok());
            ControlFlow::Break(())
        },
    );
    assert_eq!(calls, 1);
    assert!(summary.stopped);
    assert_eq!((summary.done, summary.failed, summary.total), (1, 0, 50));
}
