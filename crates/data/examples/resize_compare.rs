//! Writes one frame resized to 640×192 by the `image` crate and by the pipeline's resizer (raw
//! RGB bytes), for comparing both against PIL: `resize_compare <png> <out prefix>`.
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
    Ok(())
}
