//! Where the time of one training frame goes, stage by stage, on a KITTI-layout drive:
//! `cargo run --release -p fd-data --example frame_costs -- <kitti root> <split file>`
//! (e.g. the drive `FD_BENCH_DIR` of `cargo bench -p fd-train --bench pipeline` keeps).

use std::time::Instant;

use fd_data::augment::jitter_in_place;
use fd_data::resize::RgbResizer;
use fd_data::{DataConfig, JitterConfig};
use fd_geom::{lidar_map, BeamSampler, ImageSize, LidarMapOptions, PdrBuilder, PdrWindow};
use fd_kitti::{ImageExt, ImagePolicy, KittiRaw};
use rand::SeedableRng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(root), Some(split)) = (args.next(), args.next()) else {
        return Err("usage: frame_costs <kitti root> <split file>".into());
    };
    let frames: Vec<_> = fd_kitti::split::read_split(std::path::Path::new(&split))?
        .frames()
        .take(40)
        .cloned()
        .collect();
    let cfg = DataConfig::default();
    let net = cfg.net_size();
    let mut resizer = RgbResizer::new();
    let sampler = BeamSampler::new(cfg.beams.clone())?;
    let mut pdr = PdrBuilder::new(cfg.pdr_mode, PdrWindow::official_for(net))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut t = [0f64; 11];
    let names = [
        "read image file",
        "decode PNG",
        "decode JPEG",
        "resize to 640x192",
        "parse velodyne",
        "sample 4 beams",
        "project + pool",
        "PDR",
        "u8 -> f32 planes",
        "jitter (all 4 ops)",
        "read velodyne file",
    ];
    let mut lap = |i: usize, s: &mut Instant| {
        t[i] += s.elapsed().as_secs_f64() * 1e3;
        *s = Instant::now();
    };
    for f in &frames {
        let png_raw = KittiRaw::new(&root).with_image_policy(ImagePolicy {
            prefer: ImageExt::Png,
            fallback: false,
        });
        let jpg_raw = KittiRaw::new(&root).with_image_policy(ImagePolicy {
            prefer: ImageExt::Jpg,
            fallback: false,
        });
        let mut s = Instant::now();
        let png_bytes = std::fs::read(png_raw.image_path(f)?)?;
        lap(0, &mut s);
        let img = fd_kitti::image_io::decode_rgb(std::path::Path::new("png"), &png_bytes)?;
        lap(1, &mut s);
        let jpg_bytes = std::fs::read(jpg_raw.image_path(f)?)?;
        s = Instant::now();
        let _ = fd_kitti::image_io::decode_rgb(std::path::Path::new("jpg"), &jpg_bytes)?;
        lap(2, &mut s);
        let size = ImageSize::new(img.width() as usize, img.height() as usize);
        let mut small = vec![0u8; 3 * net.area()];
        resizer.resize(img.as_raw(), size, None, &mut small, net, cfg.resize);
        lap(3, &mut s);
        let vpath = png_raw.velodyne_path(&f.drive, f.frame);
        let vbytes = std::fs::read(&vpath)?;
        lap(10, &mut s);
        let scan = fd_kitti::velodyne::parse_bin(&vpath, &vbytes)?;
        lap(4, &mut s);
        let cloud = sampler.sample(&scan.cloud);
        lap(5, &mut s);
        let calib = png_raw.calibration(f.drive.date())?;
        let opts = LidarMapOptions {
            net_size: net,
            alignment: cfg.lidar_alignment,
            ..LidarMapOptions::default()
        };
        let map = lidar_map(
            &cloud,
            &calib.image_from_velo(f.camera)?,
            size,
            &opts,
            false,
        )?;
        lap(6, &mut s);
        let _ = pdr.build(&map.to_depth_map_div100());
        lap(7, &mut s);
        let mut planes = vec![0f32; 3 * net.area()];
        let n = net.area();
        for (i, px) in small.chunks_exact(3).enumerate() {
            for c in 0..3 {
                planes[c * n + i] = f32::from(px[c]) / 255.0;
            }
        }
        lap(8, &mut s);
        let jitter = JitterConfig {
            prob: 1.0,
            ..JitterConfig::default()
        };
        jitter_in_place(&mut planes, n, &jitter, &mut rng);
        lap(9, &mut s);
    }
    let n = frames.len() as f64;
    for (name, ms) in names.iter().zip(t) {
        println!("{name:<20} {:7.3} ms/frame", ms / n);
    }
    Ok(())
}
