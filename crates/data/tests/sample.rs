//! The samples against the former pipeline, rebuilt here from its parts: the native frame
//! flipped, then resized with the `image` crate's float kernels (Lanczos3) for RGB and pyramid,
//! and the LiDAR map projected with the flip, on a real-size 1242×375 drive.
//!
//! Stated bound (what the SIMD resize and flip-after-resize change): RGB and pyramid within
//! 1/255 on ≥ 99.9 % of values and within 3/255 everywhere; the jittered inputs, whose factors
//! stretch those differences, within 3/255 on ≥ 99.9 % and 6/255 everywhere; LiDAR map, PDRs,
//! intrinsics and the augmentation draws identical. Cached and uncached samples are identical.

use fd_data::{DataConfig, DataError, PerFrame, TrainDataset, TrainSample};
use fd_geom::{lidar_map, BeamSampler, ImageSize, LidarMapOptions, PdrBuilder, PdrWindow};
use fd_kitti::KittiRaw;
use image::imageops::{flip_horizontal, resize, FilterType};
use image::RgbImage;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn planes(img: &RgbImage) -> Vec<f32> {
    let n = (img.width() * img.height()) as usize;
    let mut out = vec![0f32; 3 * n];
    for (i, p) in img.pixels().enumerate() {
        for c in 0..3 {
            out[c * n + i] = f32::from(p[c]) / 255.0;
        }
    }
    out
}

/// The former pipeline's sample (RGB, pyramid, jittered inputs, PDRs, LiDAR, flags).
fn former(ds: &TrainDataset, index: usize, seed: u64, epoch: u64) -> TrainSample {
    let cfg = ds.config();
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
    );
    let jittered = rng.gen::<f64>() < cfg.jitter.prob;
    let flipped = rng.gen::<f64>() < cfg.flip_prob;
    let raw = ds.raw();
    let cur = &ds.frames()[index];
    let [h, w] = cfg.input_hw;
    let net = ImageSize::new(w, h);
    let refs = [
        cur.neighbour(-1).unwrap(),
        cur.clone(),
        cur.neighbour(1).unwrap(),
    ];
    let calib = raw.calibration(cur.drive.date()).unwrap();
    let image_from_velo = calib.image_from_velo(cur.camera).unwrap();
    let sampler = BeamSampler::new(cfg.beams.clone()).unwrap();
    let mut pdr_builder = PdrBuilder::new(cfg.pdr_mode, PdrWindow::official_for(net)).unwrap();
    let opts = LidarMapOptions {
        net_size: net,
        alignment: cfg.lidar_alignment,
        ..LidarMapOptions::default()
    };
    let (mut color, mut pdr, mut pyramid, mut lidar) = (vec![], vec![], vec![], vec![]);
    for (slot, f) in refs.iter().enumerate() {
        let native = raw.read_image(f).unwrap();
        let size = ImageSize::new(native.width() as usize, native.height() as usize);
        let native = if flipped {
            flip_horizontal(&native)
        } else {
            native
        };
        let s0 = resize(&native, w as u32, h as u32, FilterType::Lanczos3);
        if slot == 1 {
            let mut prev = s0.clone();
            pyramid.push(planes(&s0));
            for s in 1..4 {
                prev = resize(
                    &prev,
                    (w >> s) as u32,
                    (h >> s) as u32,
                    FilterType::Lanczos3,
                );
                pyramid.push(planes(&prev));
            }
        }
        color.push(planes(&s0));
        let scan = raw.read_velodyne(&f.drive, f.frame).unwrap();
        let map = lidar_map(
            &sampler.sample(&scan.cloud),
            &image_from_velo,
            size,
            &opts,
            flipped,
        )
        .unwrap()
        .to_depth_map_div100();
        let p = pdr_builder.build(&map);
        let mut planes = p.depth_div100.into_vec();
        planes.extend_from_slice(p.confidence.as_slice());
        pdr.push(planes);
        if slot == 1 {
            lidar = map.into_vec();
        }
    }
    let color = PerFrame::from_array([color[0].clone(), color[1].clone(), color[2].clone()]);
    let color_aug = if jittered {
        color.map(|c| fd_data::augment::jitter(c.clone(), h * w, &cfg.jitter, &mut rng))
    } else {
        color.clone()
    };
    let k = cfg.intrinsics;
    TrainSample {
        index,
        color,
        color_pyramid: std::array::from_fn(|s| pyramid[s].clone()),
        color_aug,
        pdr: PerFrame::from_array([pdr[0].clone(), pdr[1].clone(), pdr[2].clone()]),
        lidar_div100: lidar,
        k_normalised: if flipped {
            [k[0], k[1], 1.0 - k[2], k[3]]
        } else {
            k
        },
        flipped,
        jittered,
    }
}

/// (fraction of values within `levels`/255, largest difference in 1/255 steps).
fn resize_difference(a: &[f32], b: &[f32], levels: f32) -> (f64, f32) {
    assert_eq!(a.len(), b.len());
    let step = 1.0 / 255.0;
    let within = a
        .iter()
        .zip(b)
        .filter(|(x, y)| (*x - *y).abs() <= levels * step * 1.0001)
        .count();
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / step)
        .fold(0f32, f32::max);
    (within as f64 / a.len() as f64, worst)
}

fn drive(dir: &std::path::Path) -> fd_synth::SynthDrive {
    let cfg = fd_synth::SynthConfig {
        frames: 8,
        seed: 11,
        ..fd_synth::SynthConfig::default()
    };
    fd_synth::generate_drive(&cfg, dir, &|_, _| ()).expect("synthetic drive")
}

fn dataset(drive: &fd_synth::SynthDrive, cache_mib: usize) -> TrainDataset {
    let cfg = DataConfig {
        cache_mib,
        jitter: fd_data::JitterConfig {
            prob: 0.5,
            ..Default::default()
        },
        ..DataConfig::default()
    };
    TrainDataset::from_split_file(
        KittiRaw::new(&drive.root),
        &drive.split_dir.join("train_files.txt"),
        cfg,
    )
    .expect("dataset")
}

#[test]
fn samples_match_the_former_pipeline_within_the_resize_bound_and_the_cache_changes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = drive(tmp.path());
    let cached = dataset(&drive, 256);
    let uncached = dataset(&drive, 0);
    assert!(!cached.is_empty());
    let (mut flips, mut jitters) = ([false; 2], [false; 2]);
    let mut checked = 0;
    for seed in 0..12u64 {
        let index = seed as usize % cached.len();
        let new = cached.sample(index, seed, 3).unwrap();
        let old = former(&cached, index, seed, 3);
        assert_eq!(
            (new.flipped, new.jittered, new.k_normalised),
            (old.flipped, old.jittered, old.k_normalised)
        );
        flips[usize::from(new.flipped)] = true;
        jitters[usize::from(new.jittered)] = true;
        let rgb = new
            .color
            .as_array()
            .into_iter()
            .zip(old.color.as_array())
            .chain(new.color_pyramid.iter().zip(old.color_pyramid.iter()));
        for (a, b) in rgb {
            let (within, worst) = resize_difference(a, b, 1.0);
            assert!(
                within >= 0.999 && worst <= 3.0,
                "sample {index} seed {seed}: {:.4} % within 1/255, worst {worst:.2}/255",
                100.0 * within
            );
        }
        // The jitter's factors (up to 1.2, and saturation's 1 + 0.2 grey) stretch those
        // differences.
        for (a, b) in new
            .color_aug
            .as_array()
            .into_iter()
            .zip(old.color_aug.as_array())
        {
            let (within, worst) = resize_difference(a, b, 3.0);
            assert!(
                within >= 0.999 && worst <= 6.0,
                "sample {index} seed {seed}: jittered input {:.4} % within 3/255, worst {worst:.2}/255",
                100.0 * within
            );
        }
        for (a, b) in new.pdr.as_array().into_iter().zip(old.pdr.as_array()) {
            assert!(a == b, "sample {index} seed {seed}: PDR differs");
        }
        assert!(new.lidar_div100 == old.lidar_div100);
        assert!(new.lidar_div100.iter().any(|&v| v > 0.0));
        // The cache is invisible: the same sample again (now from memory) and without a cache.
        let again = cached.sample(index, seed, 3).unwrap();
        let plain = uncached.sample(index, seed, 3).unwrap();
        for other in [&again, &plain] {
            assert!(other.color == new.color && other.color_aug == new.color_aug);
            assert!(other.color_pyramid == new.color_pyramid && other.pdr == new.pdr);
            assert!(other.lidar_div100 == new.lidar_div100);
        }
        checked += 1;
    }
    assert_eq!(checked, 12);
    assert!(
        flips == [true; 2] && jitters == [true; 2],
        "draws cover both branches"
    );
    let stats = cached.cache_stats();
    assert!(
        stats.hits > 0 && stats.frames > 0 && stats.bytes > 0,
        "{stats:?}"
    );
    assert_eq!(uncached.cache_stats().hits, 0);
}

#[test]
fn a_bounded_cache_stays_under_its_cap_and_a_missing_image_names_its_file() {
    let tmp = tempfile::tempdir().unwrap();
    let drive = drive(tmp.path());
    // Room for about 3 frames of 640×192 RGB.
    let ds = dataset(&drive, 1);
    for i in 0..ds.len() {
        ds.sample(i, 0, 0).unwrap();
    }
    let stats = ds.cache_stats();
    assert!(stats.bytes <= 1 << 20, "{stats:?}");
    assert!(stats.frames >= 1 && stats.frames <= 3, "{stats:?}");

    let victim = ds.frames()[0].clone();
    let path = ds.raw().image_path(&victim).unwrap();
    std::fs::remove_file(&path).unwrap();
    let fresh = dataset(&drive, 0);
    let e = fresh.sample(0, 0, 0).unwrap_err();
    let stem = path.file_stem().unwrap().to_string_lossy().to_string();
    assert!(
        e.to_string().contains(&stem) && e.to_string().contains("image_02"),
        "{e}"
    );
    assert!(matches!(
        fresh.sample(fresh.len(), 0, 0),
        Err(DataError::OutOfRange { .. })
    ));
}
