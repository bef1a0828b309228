//! Depth-map files: KITTI depth PNGs (16-bit grey, `value = round(depth_m · 256)`, 0 = no value)
//! and numpy `.npy` arrays of `f32` H×W (the inference/GDC outputs the pipeline exchanges).

use crate::atomic::{write_atomic, write_bytes_atomic};
use crate::image_io::{decode_any, extension_lower, read_file};
use crate::KittiError;
use fd_geom::{DepthMap, ImageSize};
use image::{DynamicImage, ImageBuffer, ImageFormat, Luma};
use npyz::WriterBuilder;
use std::io::Cursor;
use std::path::Path;

/// KITTI's depth PNG scale: stored value per metre.
pub const KITTI_DEPTH_SCALE: f32 = 256.0;

/// The largest depth a KITTI depth PNG can hold, 65535/256 ≈ 255.996 m.
pub const KITTI_DEPTH_MAX_M: f32 = 65535.0 / KITTI_DEPTH_SCALE;

/// What [`write_depth_png`] had to change to fit KITTI's 16-bit format.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DepthPngReport {
    /// Pixels deeper than [`KITTI_DEPTH_MAX_M`], stored as 65535.
    pub clamped: usize,
    /// Pixels that were NaN, infinite or negative, stored as 0 (no value).
    pub invalidated: usize,
}

/// One depth in metres as a KITTI PNG value: `round(depth_m · 256)` clamped to 65535; NaN,
/// ±∞ and negative depths become 0 (no value), +∞ clamps. Depths under 1/512 m round to 0.
pub fn kitti_png_value(depth_m: f32) -> u16 {
    if depth_m.is_nan() || depth_m <= 0.0 {
        return 0;
    }
    let v = (depth_m * KITTI_DEPTH_SCALE).round();
    if v >= 65535.0 {
        65535
    } else {
        v as u16
    }
}

/// Reads a KITTI depth PNG (16-bit grey) into metres; 0 stays 0 (no value). An 8-bit or colour
/// PNG, a JPEG, or a corrupt file is an error naming the path.
pub fn read_depth_png(path: &Path) -> Result<DepthMap, KittiError> {
    let bytes = read_file(path, "depth PNG")?;
    decode_depth_png(path, &bytes)
}

/// Decodes the bytes of a KITTI depth PNG; `path` is only used in messages.
pub fn decode_depth_png(path: &Path, bytes: &[u8]) -> Result<DepthMap, KittiError> {
    let (format, img) = decode_any(path, bytes)?;
    if format != ImageFormat::Png {
        return Err(KittiError::malformed(
            path,
            format!("a KITTI depth map is a 16-bit grey PNG, this is a {format:?} file"),
        ));
    }
    let DynamicImage::ImageLuma16(buf) = img else {
        return Err(KittiError::malformed(
            path,
            format!(
                "a KITTI depth map is a 16-bit grey PNG, this one has pixel type {:?}",
                img.color()
            ),
        ));
    };
    let size = ImageSize::new(buf.width() as usize, buf.height() as usize);
    let data: Vec<f32> = buf
        .as_raw()
        .iter()
        .map(|&v| f32::from(v) / KITTI_DEPTH_SCALE)
        .collect();
    DepthMap::from_vec(size, data).map_err(|e| KittiError::malformed(path, e.to_string()))
}

/// Writes a depth map in metres as a KITTI depth PNG, atomically (see [`kitti_png_value`]).
/// Clamped and invalidated pixels are counted in the report and logged as a warning.
pub fn write_depth_png(path: &Path, depth_m: &DepthMap) -> Result<DepthPngReport, KittiError> {
    let mut report = DepthPngReport::default();
    let values: Vec<u16> = depth_m
        .as_slice()
        .iter()
        .map(|&d| {
            if d.is_nan() || d < 0.0 {
                report.invalidated += 1;
            } else if d * KITTI_DEPTH_SCALE >= 65535.5 {
                report.clamped += 1;
            }
            kitti_png_value(d)
        })
        .collect();
    if report.clamped > 0 {
        tracing::warn!(
            "{}: {} pixels deeper than {KITTI_DEPTH_MAX_M} m clamped to the KITTI PNG maximum",
            path.display(),
            report.clamped
        );
    }
    if report.invalidated > 0 {
        tracing::warn!(
            "{}: {} NaN/negative pixels written as 0 (no value)",
            path.display(),
            report.invalidated
        );
    }
    let (w, h) = dims_u32(path, depth_m.size())?;
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(w, h, values)
        .ok_or_else(|| KittiError::malformed(path, "depth map data does not match its size"))?;
    let mut png = Cursor::new(Vec::new());
    DynamicImage::ImageLuma16(buf)
        .write_to(&mut png, ImageFormat::Png)
        .map_err(|e| KittiError::malformed(path, format!("cannot encode PNG: {e}")))?;
    write_bytes_atomic(path, &png.into_inner())?;
    Ok(report)
}

fn dims_u32(path: &Path, size: ImageSize) -> Result<(u32, u32), KittiError> {
    match (u32::try_from(size.width), u32::try_from(size.height)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(KittiError::malformed(
            path,
            format!("cannot write a {size} image"),
        )),
    }
}

/// Reads a `.npy` depth map: `f32` or `f64`, shape (H, W), (1, H, W) or (1, 1, H, W), C or
/// Fortran order. Values are taken as they are (NaN is kept; callers treat ≤ 0 as no value).
pub fn read_depth_npy(path: &Path) -> Result<DepthMap, KittiError> {
    let bytes = read_file(path, "depth .npy")?;
    decode_depth_npy(path, &bytes)
}

/// Decodes the bytes of a `.npy` depth map; `path` is only used in messages.
pub fn decode_depth_npy(path: &Path, bytes: &[u8]) -> Result<DepthMap, KittiError> {
    let npy = npyz::NpyFile::new(bytes)
        .map_err(|e| KittiError::malformed(path, format!("not a valid .npy file: {e}")))?;
    let shape = npy.shape().to_vec();
    let (h, w) = match shape.as_slice() {
        [h, w] | [1, h, w] | [1, 1, h, w] => (*h, *w),
        _ => {
            return Err(KittiError::malformed(
                path,
                format!(
                    "depth array has shape {shape:?}; expected (H, W), (1, H, W) or (1, 1, H, W)"
                ),
            ))
        }
    };
    let (h, w) = match (usize::try_from(h), usize::try_from(w)) {
        (Ok(h), Ok(w)) if h > 0 && w > 0 && h.checked_mul(w).is_some() => (h, w),
        _ => {
            return Err(KittiError::malformed(
                path,
                format!("depth array has unusable shape {shape:?}"),
            ))
        }
    };
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = npy.dtype();
    let truncated = |e: std::io::Error| {
        KittiError::malformed(
            path,
            format!("cannot read .npy data (truncated file?): {e}"),
        )
    };
    let data: Vec<f32> = match npy.try_data::<f32>() {
        Ok(reader) => reader.collect::<Result<_, _>>().map_err(truncated)?,
        Err(npy) => match npy.try_data::<f64>() {
            Ok(reader) => reader
                .map(|r| r.map(|v| v as f32))
                .collect::<Result<_, _>>()
                .map_err(truncated)?,
            Err(_) => {
                return Err(KittiError::malformed(
                    path,
                    format!(
                        "depth array has dtype {}; expected float32 or float64",
                        dtype.descr()
                    ),
                ))
            }
        },
    };
    if data.len() != h * w {
        return Err(KittiError::malformed(
            path,
            format!(
                "depth array holds {} values, shape {shape:?} needs {}",
                data.len(),
                h * w
            ),
        ));
    }
    let data = if fortran {
        // Column-major: element (r, c) is at c·H + r.
        let mut out = vec![0.0f32; h * w];
        for r in 0..h {
            for c in 0..w {
                out[r * w + c] = data[c * h + r];
            }
        }
        out
    } else {
        data
    };
    DepthMap::from_vec(ImageSize::new(w, h), data)
        .map_err(|e| KittiError::malformed(path, e.to_string()))
}

/// Writes a depth map as a little-endian `float32` `.npy` of shape (H, W), C order, atomically.
pub fn write_depth_npy(path: &Path, depth: &DepthMap) -> Result<(), KittiError> {
    let shape = [depth.height() as u64, depth.width() as u64];
    write_atomic(path, |w| {
        let mut writer = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(&shape)
            .writer(w)
            .begin_nd()?;
        writer.extend(depth.as_slice().iter().copied())?;
        writer.finish()
    })
}

/// The depth file formats, chosen by extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthFormat {
    /// KITTI 16-bit depth PNG (`.png`).
    KittiPng,
    /// numpy float array (`.npy`).
    Npy,
}

impl DepthFormat {
    /// The format of `path` by its extension (case-insensitive); other extensions are an error.
    pub fn from_path(path: &Path) -> Result<Self, KittiError> {
        match extension_lower(path).as_deref() {
            Some("png") => Ok(Self::KittiPng),
            Some("npy") => Ok(Self::Npy),
            _ => Err(KittiError::malformed(
                path,
                "unknown depth file extension; expected .png (KITTI 16-bit) or .npy",
            )),
        }
    }
}

/// Reads a depth map in metres from a KITTI depth PNG or a `.npy`, by extension.
pub fn read_depth(path: &Path) -> Result<DepthMap, KittiError> {
    match DepthFormat::from_path(path)? {
        DepthFormat::KittiPng => read_depth_png(path),
        DepthFormat::Npy => read_depth_npy(path),
    }
}

/// Writes a depth map in metres as a KITTI depth PNG or a `.npy`, by extension, atomically.
pub fn write_depth(path: &Path, depth_m: &DepthMap) -> Result<(), KittiError> {
    match DepthFormat::from_path(path)? {
        DepthFormat::KittiPng => write_depth_png(path, depth_m).map(|_| ()),
        DepthFormat::Npy => write_depth_npy(path, depth_m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_values_round_and_clamp() {
        assert_eq!(kitti_png_value(1.0), 256);
        assert_eq!(kitti_png_value(1.0 + 0.6 / 256.0), 257);
        assert_eq!(kitti_png_value(1.0 + 0.4 / 256.0), 256);
        assert_eq!(kitti_png_value(300.0), 65535);
        assert_eq!(kitti_png_value(f32::INFINITY), 65535);
        assert_eq!(kitti_png_value(f32::NAN), 0);
        assert_eq!(kitti_png_value(-3.0), 0);
        assert_eq!(kitti_png_value(0.0), 0);
    }

    #[test]
    fn report_counts_clamped_and_invalid() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let m = DepthMap::from_vec(
            ImageSize::new(3, 2),
            vec![1.0, 300.0, f32::NAN, -1.0, 0.0, 255.99],
        )
        .unwrap();
        let r = write_depth_png(&p, &m).unwrap();
        assert_eq!(
            r,
            DepthPngReport {
                clamped: 1,
                invalidated: 2
            }
        );
        let back = read_depth_png(&p).unwrap();
        assert_eq!(back.as_slice()[1], KITTI_DEPTH_MAX_M);
        assert_eq!(&back.as_slice()[2..5], &[0.0, 0.0, 0.0]);
    }

    #[test]
    fn unknown_extension_is_an_error() {
        let e = read_depth(Path::new("x/pred.tiff"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("pred.tiff") && e.contains(".npy"), "{e}");
    }
}
