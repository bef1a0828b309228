//! Writes one frame resized to 640×192 by the `image` crate and by the pipeline's resizer (raw
//! RGB bytes), for comparing both against PIL, and times both (20 runs each, interleaved):
//! `resize_compare <png> <out prefix>`.
use fd_data::resize::RgbResizer;
use fd_data::ResizeFilter;
use fd_geom::ImageSize;
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut a = std::env::args().skip(1);
    let (Some(src), Some(out)) = (a.next(), a.next()) else {
        return Err("usage: resize_compare <png> <out prefix>".into());
    };
    let img = fd_kitti::image_io::read_rgb(std::path::Path::new(&src))?;
    let size = ImageSize::new(img.width() as usize, img.height() as usize);
    let net = ImageSize::new(640, 192);
    let old = image::imageops::resize(&img, 640, 192, image::imageops::FilterType::Lanczos3);
    std::fs::write(format!("{out}_image.raw"), old.as_raw())?;
    let mut new = vec![0u8; 3 * net.area()];
    RgbResizer::new().resize(
        img.as_raw(),
        size,
        None,
        &mut new,
        net,
        ResizeFilter::Lanczos3,
    );
    std::fs::write(format!("{out}_fir.raw"), &new)?;
    let mut resizer = RgbResizer::new();
    let (mut t_image, mut t_fir) = (0.0, 0.0);
    for _ in 0..20 {
        let t = std::time::Instant::now();
        let _ = image::imageops::resize(&img, 640, 192, image::imageops::FilterType::Lanczos3);
        t_image += t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        resizer.resize(
            img.as_raw(),
            size,
            None,
            &mut new,
            net,
            ResizeFilter::Lanczos3,
        );
        t_fir += t.elapsed().as_secs_f64();
    }
    println!(
        "{size} -> {net} Lanczos3: image crate {:.2} ms, fast_image_resize {:.2} ms",
        t_image / 20.0 * 1e3,
        t_fir / 20.0 * 1e3
    );
    Ok(())
}
