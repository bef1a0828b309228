//! The loss curve of a run (`loss_curve.png`), drawn by hand: a plotting crate for one line
//! chart is not worth its dependencies.

use std::path::Path;

use crate::run::checkpoint::write_file_atomic;
use crate::TrainError;

/// Draws the loss curve (log-free, min–max scaled) as a 640×320 PNG.
pub fn plot_loss_curve(points: &[(u64, f64)], path: &Path) -> Result<(), TrainError> {
    let (w, h) = (640u32, 320u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let finite: Vec<_> = points.iter().filter(|(_, v)| v.is_finite()).collect();
    if finite.len() >= 2 {
        let (s0, s1) = (finite[0].0 as f64, finite[finite.len() - 1].0 as f64);
        let lo = finite.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let hi = finite.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let span = (hi - lo).max(1e-12);
        let margin = 10.0;
        let to_px = |s: u64, v: f64| {
            let x = margin + (s as f64 - s0) / (s1 - s0).max(1.0) * (w as f64 - 2.0 * margin);
            let y = margin + (hi - v) / span * (h as f64 - 2.0 * margin);
            (x, y)
        };
        for pair in finite.windows(2) {
            let (a, b) = (to_px(pair[0].0, pair[0].1), to_px(pair[1].0, pair[1].1));
            let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
                if x >= 0.0 && y >= 0.0 && (x as u32) < w && (y as u32) < h {
                    img.put_pixel(x as u32, y as u32, image::Rgb([200, 30, 30]));
                }
            }
        }
    }
    let mut bytes = Vec::new();
    image::DynamicImage::ImageRgb8(img)
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|cause| TrainError::ImageEncode {
            path: path.to_path_buf(),
            cause,
        })?;
    write_file_atomic(path, &bytes)
}
