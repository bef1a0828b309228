//! Image, depth (PNG16 / npy) and colour-map files: round trips and bad input naming the file.

use fd_geom::{DepthMap, ImageSize};
use fd_kitti::colormap::{colorize_depth, write_colormap_png, ColorizeOptions};
use fd_kitti::depth_io::{
    read_depth, read_depth_npy, read_depth_png, write_depth, write_depth_npy, write_depth_png,
    KITTI_DEPTH_MAX_M,
};
use fd_kitti::image_io::{read_rgb, write_jpeg, write_png};
use fd_kitti::RgbImage;
use npyz::WriterBuilder;
use rand::{Rng, SeedableRng};
use std::path::Path;

fn rng() -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(7)
}

fn photo(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 5) as u8, (x ^ y) as u8])
    })
}

fn assert_names(e: &fd_kitti::KittiError, file: &str, what: &str) {
    let msg = e.to_string();
    assert!(msg.contains(file), "error does not name `{file}`: {msg}");
    assert!(msg.contains(what), "error does not say `{what}`: {msg}");
}

#[test]
fn corrupt_and_truncated_images_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = rng();

    let noise = dir.path().join("noise.png");
    let bytes: Vec<u8> = (0..4096).map(|_| r.gen()).collect();
    std::fs::write(&noise, &bytes).unwrap();
    assert_names(
        &read_rgb(&noise).unwrap_err(),
        "noise.png",
        "not a PNG or JPEG",
    );

    // A PNG signature followed by garbage.
    let sig = dir.path().join("sig.png");
    let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
    b.extend((0..2000).map(|_| r.gen::<u8>()));
    std::fs::write(&sig, &b).unwrap();
    assert_names(
        &read_rgb(&sig).unwrap_err(),
        "sig.png",
        "corrupt or truncated Png",
    );

    // A valid PNG cut in half.
    let good = dir.path().join("good.png");
    write_png(&good, &photo(64, 32)).unwrap();
    let full = std::fs::read(&good).unwrap();
    let cut = dir.path().join("0000000042.png");
    std::fs::write(&cut, &full[..full.len() / 2]).unwrap();
    assert_names(&read_rgb(&cut).unwrap_err(), "0000000042.png", "Png");

    // A valid JPEG cut short (the decoder alone would fill it with grey).
    let jpg = dir.path().join("good.jpg");
    write_jpeg(&jpg, &photo(64, 32), 92).unwrap();
    read_rgb(&jpg).unwrap();
    let full = std::fs::read(&jpg).unwrap();
    let cut = dir.path().join("0000000043.jpg");
    std::fs::write(&cut, &full[..full.len() * 2 / 3]).unwrap();
    assert_names(
        &read_rgb(&cut).unwrap_err(),
        "0000000043.jpg",
        "truncated JPEG",
    );

    let empty = dir.path().join("empty.jpg");
    std::fs::write(&empty, b"").unwrap();
    assert_names(&read_rgb(&empty).unwrap_err(), "empty.jpg", "0 bytes");
    assert_names(
        &read_rgb(&dir.path().join("absent.png")).unwrap_err(),
        "absent.png",
        "missing image",
    );

    // A depth PNG is not a colour image, and a colour image is not a depth map.
    let depth = dir.path().join("depth.png");
    write_depth_png(&depth, &DepthMap::zeros(ImageSize::new(4, 4))).unwrap();
    assert_names(
        &read_rgb(&depth).unwrap_err(),
        "depth.png",
        "16-bit grey PNG is a depth map",
    );
    assert_names(
        &read_depth_png(&good).unwrap_err(),
        "good.png",
        "16-bit grey PNG",
    );
    assert_names(&read_depth_png(&jpg).unwrap_err(), "good.jpg", "Jpeg");
}

#[test]
fn sixteen_bit_colour_images_are_scaled_to_eight_bits() {
    let dir = tempfile::tempdir().unwrap();
    let levels = [0u16, 1, 128, 129, 257, 32_767, 32_896, 65_534, 65_535];
    let w = levels.len() as u32;
    let rgb16 = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(w, 2, |x, y| {
        let v = levels[x as usize];
        image::Rgb([v, 65_535 - v, if y == 0 { v } else { 0 }])
    });
    let rgb_path = dir.path().join("rgb16.png");
    rgb16.save(&rgb_path).unwrap();
    let rgba16 = image::ImageBuffer::<image::Rgba<u16>, Vec<u16>>::from_fn(w, 2, |x, y| {
        let p = rgb16.get_pixel(x, y).0;
        image::Rgba([p[0], p[1], p[2], (x as u16) * 1000])
    });
    let rgba_path = dir.path().join("rgba16.png");
    rgba16.save(&rgba_path).unwrap();
    let to8 = |v: u16| (f64::from(v) * 255.0 / 65_535.0).round() as u8;
    for path in [&rgb_path, &rgba_path] {
        let img = read_rgb(path).unwrap();
        assert_eq!((img.width(), img.height()), (w, 2));
        for (x, y, p) in img.enumerate_pixels() {
            let want = rgb16.get_pixel(x, y).0.map(to8);
            // Alpha is dropped, as for 8-bit RGBA: the colour does not depend on it.
            assert_eq!(p.0, want, "{} pixel ({x}, {y})", path.display());
        }
    }
    // 16-bit grey stays refused: in KITTI layouts it is a depth map.
    let grey16 =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(4, 4, image::Luma([300]));
    let grey_path = dir.path().join("grey16.png");
    grey16.save(&grey_path).unwrap();
    assert_names(
        &read_rgb(&grey_path).unwrap_err(),
        "grey16.png",
        "depth map",
    );
}

#[test]
fn png16_round_trip_within_quantisation() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = rng();
    let size = ImageSize::new(97, 31);
    let data: Vec<f32> = (0..size.area())
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                r.gen_range(0.01..250.0)
            }
        })
        .collect();
    let depth = DepthMap::from_vec(size, data).unwrap();
    let p = dir
        .path()
        .join("proj_depth/groundtruth/image_02/0000000005.png");
    let report = write_depth_png(&p, &depth).unwrap();
    assert_eq!((report.clamped, report.invalidated), (0, 0));
    let back = read_depth_png(&p).unwrap();
    assert_eq!(back.size(), size);
    for (&a, &b) in depth.as_slice().iter().zip(back.as_slice()) {
        // Rounding to the nearest 1/256 m: at most half a step off, zeros stay zeros.
        assert!((a - b).abs() <= 0.5 / 256.0 + 1e-6, "{a} -> {b}");
        assert_eq!(a == 0.0, b == 0.0);
        assert_eq!((b * 256.0).fract(), 0.0);
    }
    // Too deep values clamp to the format's maximum.
    let deep = DepthMap::from_vec(ImageSize::new(2, 1), vec![1000.0, 3.0]).unwrap();
    assert_eq!(write_depth_png(&p, &deep).unwrap().clamped, 1);
    assert_eq!(
        read_depth(&p).unwrap().as_slice(),
        &[KITTI_DEPTH_MAX_M, 3.0]
    );
}

fn write_npy_f64(path: &Path, shape: &[u64], data: &[f64], fortran: bool) {
    let mut buf = Vec::new();
    let opts = npyz::WriteOptions::<f64>::new()
        .default_dtype()
        .shape(shape);
    let opts = if fortran {
        opts.order(npyz::Order::Fortran)
    } else {
        opts
    };
    let mut w = opts.writer(&mut buf).begin_nd().unwrap();
    w.extend(data.iter().copied()).unwrap();
    w.finish().unwrap();
    std::fs::write(path, buf).unwrap();
}

#[test]
fn npy_round_trip_and_accepted_layouts() {
    let dir = tempfile::tempdir().unwrap();
    let size = ImageSize::new(5, 3);
    let data: Vec<f32> = (0..15).map(|i| i as f32 * 0.37 + 0.001).collect();
    let depth = DepthMap::from_vec(size, data.clone()).unwrap();

    let p = dir.path().join("inf_gdc_4beam/0_l.npy");
    write_depth_npy(&p, &depth).unwrap();
    assert_eq!(read_depth_npy(&p).unwrap(), depth);
    let via_ext = dir.path().join("x.NPY");
    write_depth(&via_ext, &depth).unwrap();
    assert_eq!(read_depth(&via_ext).unwrap(), depth);

    let wide: Vec<f64> = data.iter().map(|&v| f64::from(v)).collect();
    for (name, shape) in [
        ("a.npy", vec![3u64, 5]),
        ("b.npy", vec![1, 3, 5]),
        ("c.npy", vec![1, 1, 3, 5]),
    ] {
        let q = dir.path().join(name);
        write_npy_f64(&q, &shape, &wide, false);
        assert_eq!(read_depth_npy(&q).unwrap(), depth, "{name}");
    }
    // Fortran order: the same logical array stored column-major.
    let mut col_major = Vec::new();
    for c in 0..5 {
        for r in 0..3 {
            col_major.push(wide[r * 5 + c]);
        }
    }
    let f = dir.path().join("f.npy");
    write_npy_f64(&f, &[3, 5], &col_major, true);
    assert_eq!(read_depth_npy(&f).unwrap(), depth);

    // Bad inputs.
    let bad_shape = dir.path().join("batch2.npy");
    write_npy_f64(
        &bad_shape,
        &[2, 3, 5],
        &[wide.clone(), wide.clone()].concat(),
        false,
    );
    assert_names(
        &read_depth_npy(&bad_shape).unwrap_err(),
        "batch2.npy",
        "shape [2, 3, 5]",
    );

    let ints = dir.path().join("ints.npy");
    let mut buf = Vec::new();
    let mut w = npyz::WriteOptions::<i32>::new()
        .default_dtype()
        .shape(&[3, 5])
        .writer(&mut buf)
        .begin_nd()
        .unwrap();
    w.extend(0..15).unwrap();
    w.finish().unwrap();
    std::fs::write(&ints, buf).unwrap();
    assert_names(
        &read_depth_npy(&ints).unwrap_err(),
        "ints.npy",
        "expected float32 or float64",
    );

    let full = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.npy");
    std::fs::write(&cut, &full[..full.len() - 7]).unwrap();
    assert_names(&read_depth_npy(&cut).unwrap_err(), "cut.npy", "truncated");
    let junk = dir.path().join("junk.npy");
    std::fs::write(&junk, b"definitely not numpy").unwrap();
    assert_names(
        &read_depth_npy(&junk).unwrap_err(),
        "junk.npy",
        "not a valid .npy",
    );
}

#[test]
fn colormap_png_is_written_atomically_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let mut depth = DepthMap::zeros(ImageSize::new(16, 8));
    for r in 0..8 {
        for c in 0..16 {
            if (r + c) % 3 != 0 {
                depth.set(r, c, 1.0 + (r * 16 + c) as f32 * 0.5);
            }
        }
    }
    let p = dir.path().join("vis/0000000000_disp.png");
    let opts = ColorizeOptions::default();
    write_colormap_png(&p, &depth, &opts).unwrap();
    let back = read_rgb(&p).unwrap();
    assert_eq!(back, colorize_depth(&depth, &opts));
    assert_eq!(back.get_pixel(0, 0).0, [0, 0, 0]);
    assert_ne!(back.get_pixel(1, 0).0, [0, 0, 0]);
    // Only the final file is left in the folder.
    assert_eq!(std::fs::read_dir(p.parent().unwrap()).unwrap().count(), 1);
}
