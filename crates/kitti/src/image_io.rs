//! 8-bit RGB images (KITTI `image_02`/`image_03`, PNG originals or the JPEGs monodepth2 reads)
//! read into [`image::RgbImage`], size checks against the calibration, and atomic PNG/JPEG writes.
//! 16-bit colour PNGs (machine-vision and HDR cameras) are scaled to 8 bits on reading.

use crate::atomic::write_bytes_atomic;
use crate::KittiError;
use fd_geom::ImageSize;
use image::{DynamicImage, ImageFormat};
use std::io::Cursor;
use std::path::Path;

pub use image::RgbImage;

/// The JPEG quality monodepth2's README converts KITTI PNGs with.
pub const MONODEPTH2_JPEG_QUALITY: u8 = 92;

/// Says once per process that 16-bit colour is being scaled, instead of once per frame.
static SCALED_16_BIT: std::sync::Once = std::sync::Once::new();

/// How many trailing bytes of a JPEG are searched for the end-of-image marker.
const JPEG_EOI_SEARCH_BYTES: usize = 4096;

/// Reads a PNG or JPEG (the content decides, not the extension) as 8-bit RGB; grey images are
/// replicated to three channels, alpha is dropped and 16-bit colour is scaled to 8 bits
/// (`round(v · 255 / 65535)`, logged once per process). A missing, unreadable, corrupt or
/// truncated file, or a 16-bit grey one (a depth map), is an error naming the path.
pub fn read_rgb(path: &Path) -> Result<RgbImage, KittiError> {
    let bytes = read_file(path, "image")?;
    decode_rgb(path, &bytes)
}

/// Decodes the bytes of an image file as [`read_rgb`] does; `path` is only used in messages.
pub fn decode_rgb(path: &Path, bytes: &[u8]) -> Result<RgbImage, KittiError> {
    let (format, img) = decode_any(path, bytes)?;
    match &img {
        DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_)
        | DynamicImage::ImageRgb8(_)
        | DynamicImage::ImageRgba8(_) => {}
        DynamicImage::ImageRgb16(_) | DynamicImage::ImageRgba16(_) => {
            SCALED_16_BIT.call_once(|| {
                tracing::info!(
                    "{}: 16-bit colour image scaled to 8 bits (so are any others this run)",
                    path.display()
                )
            });
        }
        other => {
            return Err(KittiError::malformed(
                path,
                format!(
                    "{format:?} image has pixel type {:?}; expected 8- or 16-bit RGB, or \
                     8-bit grey (a 16-bit grey PNG is a depth map: read it with depth_io)",
                    other.color()
                ),
            ))
        }
    }
    Ok(match img {
        DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    })
}

/// Reads a whole file, mapping "not found" to [`KittiError::Missing`] with `what`.
pub(crate) fn read_file(path: &Path, what: &str) -> Result<Vec<u8>, KittiError> {
    std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: what.to_string(),
        },
        _ => KittiError::io(path, e),
    })
}

/// Decodes a PNG or JPEG into whatever pixel type it holds.
pub(crate) fn decode_any(
    path: &Path,
    bytes: &[u8],
) -> Result<(ImageFormat, DynamicImage), KittiError> {
    if bytes.is_empty() {
        return Err(KittiError::malformed(path, "empty image file (0 bytes)"));
    }
    let format = image::guess_format(bytes).map_err(|_| {
        KittiError::malformed(
            path,
            "not a PNG or JPEG file (unrecognised signature; corrupt or wrong file?)",
        )
    })?;
    if !matches!(format, ImageFormat::Png | ImageFormat::Jpeg) {
        return Err(KittiError::malformed(
            path,
            format!("{format:?} images are not supported; expected PNG or JPEG"),
        ));
    }
    if format == ImageFormat::Jpeg && !has_jpeg_end_marker(bytes) {
        // The JPEG decoder fills a cut-off scan with grey instead of failing; an interrupted
        // PNG→JPEG conversion must not pass silently.
        return Err(KittiError::malformed(
            path,
            "truncated JPEG: no end-of-image marker (FF D9) at the end of the file",
        ));
    }
    let img = image::load_from_memory_with_format(bytes, format).map_err(|e| {
        KittiError::malformed(path, format!("corrupt or truncated {format:?} image: {e}"))
    })?;
    Ok((format, img))
}

/// True when the end-of-image marker appears near the end of a JPEG stream. In entropy-coded
/// data 0xFF is always followed by 0x00 or a restart marker, so FF D9 there is the real EOI.
fn has_jpeg_end_marker(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(JPEG_EOI_SEARCH_BYTES)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

/// Reads only the header of an image file and returns its size.
pub fn read_image_size(path: &Path) -> Result<ImageSize, KittiError> {
    let (w, h) = image::image_dimensions(path).map_err(|e| match e {
        image::ImageError::IoError(io) if io.kind() == std::io::ErrorKind::NotFound => {
            KittiError::Missing {
                path: path.to_path_buf(),
                what: "image".into(),
            }
        }
        other => KittiError::malformed(path, format!("cannot read image header: {other}")),
    })?;
    Ok(ImageSize::new(w as usize, h as usize))
}

/// The size of an image.
pub fn rgb_size(img: &RgbImage) -> ImageSize {
    ImageSize::new(img.width() as usize, img.height() as usize)
}

/// Fails, naming `path`, when `actual != expected`; `expected_from` says where the expectation
/// comes from, e.g. `"calibration S_rect_02"`, giving
/// `image is 1240x370 but calibration S_rect_02 says 1242x375`.
pub fn expect_size(
    path: &Path,
    actual: ImageSize,
    expected: ImageSize,
    expected_from: &str,
) -> Result<(), KittiError> {
    expect_size_of("image", path, actual, expected, expected_from)
}

/// [`expect_size`] for any raster `what` (e.g. `"depth map"`).
pub fn expect_size_of(
    what: &str,
    path: &Path,
    actual: ImageSize,
    expected: ImageSize,
    expected_from: &str,
) -> Result<(), KittiError> {
    if actual == expected {
        return Ok(());
    }
    Err(KittiError::malformed(
        path,
        format!(
            "{what} is {}x{} but {expected_from} says {}x{}",
            actual.width, actual.height, expected.width, expected.height
        ),
    ))
}

/// Encodes an RGB image as PNG.
pub fn encode_png(path: &Path, img: &RgbImage) -> Result<Vec<u8>, KittiError> {
    let mut buf = Cursor::new(Vec::new());
    img.write_to(&mut buf, ImageFormat::Png)
        .map_err(|e| KittiError::malformed(path, format!("cannot encode PNG: {e}")))?;
    Ok(buf.into_inner())
}

/// Writes an RGB image as PNG, atomically.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<(), KittiError> {
    write_bytes_atomic(path, &encode_png(path, img)?)
}

/// Writes an RGB image as baseline JPEG of `quality` (1..=100), atomically.
pub fn write_jpeg(path: &Path, img: &RgbImage, quality: u8) -> Result<(), KittiError> {
    if !(1..=100).contains(&quality) {
        return Err(KittiError::malformed(
            path,
            format!("JPEG quality {quality} is outside 1..=100"),
        ));
    }
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
        .encode_image(img)
        .map_err(|e| KittiError::malformed(path, format!("cannot encode JPEG: {e}")))?;
    write_bytes_atomic(path, &buf)
}

/// Writes PNG or JPEG (quality [`MONODEPTH2_JPEG_QUALITY`]) by the extension of `path`
/// (`.png`, `.jpg`, `.jpeg`, case-insensitive), atomically.
pub fn write_rgb(path: &Path, img: &RgbImage) -> Result<(), KittiError> {
    match extension_lower(path).as_deref() {
        Some("png") => write_png(path, img),
        Some("jpg" | "jpeg") => write_jpeg(path, img, MONODEPTH2_JPEG_QUALITY),
        _ => Err(KittiError::malformed(
            path,
            "unknown image extension; expected .png, .jpg or .jpeg",
        )),
    }
}

/// The lower-cased extension of a path.
pub(crate) fn extension_lower(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 7) as u8, (y * 11) as u8, 128])
        })
    }

    #[test]
    fn png_round_trip_is_exact_and_jpeg_close() {
        let dir = tempfile::tempdir().unwrap();
        let img = gradient(33, 17);
        let p = dir.path().join("a.png");
        write_rgb(&p, &img).unwrap();
        assert_eq!(read_rgb(&p).unwrap(), img);
        assert_eq!(read_image_size(&p).unwrap(), ImageSize::new(33, 17));
        let j = dir.path().join("a.jpg");
        write_rgb(&j, &img).unwrap();
        let back = read_rgb(&j).unwrap();
        assert_eq!(rgb_size(&back), ImageSize::new(33, 17));
        let max_err = img
            .as_raw()
            .iter()
            .zip(back.as_raw())
            .map(|(&a, &b)| (i16::from(a) - i16::from(b)).abs())
            .max()
            .unwrap();
        assert!(max_err < 40, "{max_err}");
    }

    #[test]
    fn grey_is_replicated() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.png");
        let grey = image::GrayImage::from_fn(4, 3, |x, y| image::Luma([(x + 10 * y) as u8]));
        grey.save(&p).unwrap();
        let rgb = read_rgb(&p).unwrap();
        assert_eq!(rgb.get_pixel(3, 2).0, [23, 23, 23]);
    }

    #[test]
    fn size_mismatch_message() {
        let e = expect_size(
            Path::new("image_02/data/0000000000.png"),
            ImageSize::new(1240, 370),
            ImageSize::new(1242, 375),
            "calibration S_rect_02",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "image_02/data/0000000000.png: image is 1240x370 but calibration S_rect_02 says 1242x375"
        );
        assert!(expect_size(
            Path::new("x"),
            ImageSize::new(1, 2),
            ImageSize::new(1, 2),
            "y"
        )
        .is_ok());
    }
}
