//! RGB resizing for the training pipeline: `fast_image_resize`'s SIMD convolution on interleaved
//! 8-bit RGB (PIL-style fixed-point kernels, the support widened by the scale when shrinking, as
//! PIL's `ANTIALIAS` and the `image` crate do). It differs from the `image` crate's float
//! resize by rounding only: at most 1/255 on 99.9 % of values (tested in `tests/sample.rs`).

use fast_image_resize::images::{TypedCroppedImage, TypedImage, TypedImageRef};
use fast_image_resize::pixels::U8x3;
use fast_image_resize::{FilterType, ResizeAlg, ResizeOptions, Resizer};
use fd_geom::ImageSize;

use crate::ResizeFilter;

/// A pixel rectangle of a source image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    /// First column.
    pub left: usize,
    /// First row.
    pub top: usize,
    /// Width and height.
    pub size: ImageSize,
}

/// A resizer with its scratch buffers (one per worker thread; not shared).
#[derive(Default)]
pub struct RgbResizer {
    inner: Resizer,
}

impl std::fmt::Debug for RgbResizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RgbResizer")
            .field("cpu_extensions", &self.inner.cpu_extensions())
            .finish()
    }
}

fn algorithm(filter: ResizeFilter) -> ResizeAlg {
    ResizeAlg::Convolution(match filter {
        ResizeFilter::Lanczos3 => FilterType::Lanczos3,
        ResizeFilter::Triangle => FilterType::Bilinear,
    })
}

impl RgbResizer {
    /// A resizer using the best SIMD extensions of this CPU.
    pub fn new() -> Self {
        Self::default()
    }

    /// Resizes interleaved RGB `src` (`src_size`, optionally only the rectangle `crop` of it)
    /// into `dst` (`dst_size`, interleaved RGB).
    ///
    /// # Panics
    /// When a buffer's length does not match its size or `crop` is not inside the source:
    /// callers size their buffers from the same sizes.
    pub fn resize(
        &mut self,
        src: &[u8],
        src_size: ImageSize,
        crop: Option<PixelRect>,
        dst: &mut [u8],
        dst_size: ImageSize,
        filter: ResizeFilter,
    ) {
        assert_eq!(src.len(), 3 * src_size.area(), "source buffer size");
        assert_eq!(dst.len(), 3 * dst_size.area(), "destination buffer size");
        let Ok(src_view) =
            TypedImageRef::<U8x3>::from_buffer(src_size.width as u32, src_size.height as u32, src)
        else {
            unreachable!("u8 RGB needs no alignment and the length was checked")
        };
        let Ok(mut dst_view) =
            TypedImage::<U8x3>::from_buffer(dst_size.width as u32, dst_size.height as u32, dst)
        else {
            unreachable!("u8 RGB needs no alignment and the length was checked")
        };
        let options = ResizeOptions::new().resize_alg(algorithm(filter));
        // A crop is a view whose edges are the image's edges for the kernel (as cropping first
        // and resizing then), not a crop box, which would read the pixels around it.
        let result = match crop {
            Some(r) => {
                let view = TypedCroppedImage::from_ref(
                    &src_view,
                    r.left as u32,
                    r.top as u32,
                    r.size.width as u32,
                    r.size.height as u32,
                );
                let Ok(view) = view else {
                    panic!("crop {r:?} is outside the {src_size} image");
                };
                self.inner.resize_typed(&view, &mut dst_view, &options)
            }
            None => self.inner.resize_typed(&src_view, &mut dst_view, &options),
        };
        if let Err(e) = result {
            // Same pixel type and sizes checked above: nothing the caller can get wrong is left.
            unreachable!("fast_image_resize refused a checked U8x3 resize: {e}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_image_stays_constant_and_a_crop_takes_its_rectangle() {
        let src_size = ImageSize::new(40, 20);
        let mut src = vec![0u8; 3 * src_size.area()];
        // Left half 200, right half 10.
        for (i, px) in src.chunks_exact_mut(3).enumerate() {
            let v = if i % 40 < 20 { 200 } else { 10 };
            px.fill(v);
        }
        let dst_size = ImageSize::new(8, 4);
        let mut dst = vec![0u8; 3 * dst_size.area()];
        let mut r = RgbResizer::new();
        let left = PixelRect {
            left: 0,
            top: 0,
            size: ImageSize::new(20, 20),
        };
        r.resize(
            &src,
            src_size,
            Some(left),
            &mut dst,
            dst_size,
            ResizeFilter::Lanczos3,
        );
        assert!(dst.iter().all(|&v| v == 200), "{dst:?}");
        r.resize(
            &src,
            src_size,
            None,
            &mut dst,
            dst_size,
            ResizeFilter::Triangle,
        );
        assert_eq!(dst[0], 200);
        assert_eq!(dst[3 * 7], 10);
    }
}
