//! Dense row-major depth maps and image sizes.

use crate::GeomError;
use serde::{Deserialize, Serialize};

/// Width × height of an image or map, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ImageSize {
    /// Number of columns.
    pub width: usize,
    /// Number of rows.
    pub height: usize,
}

impl ImageSize {
    /// A size of `width` columns and `height` rows.
    pub const fn new(width: usize, height: usize) -> Self {
        Self { width, height }
    }

    /// Number of pixels.
    pub const fn area(&self) -> usize {
        self.width * self.height
    }
}

impl std::fmt::Display for ImageSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{} (WxH)", self.width, self.height)
    }
}

/// A row-major H×W map of `f32` depths; `0.0` means "no value".
///
/// The unit is whatever the producer documents (metres for LiDAR, GT and evaluation inputs;
/// metres/100 for the network-facing LiDAR channel). Variable names carry it (`depth_m`,
/// `lidar_div100`).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    size: ImageSize,
    data: Vec<f32>,
}

impl DepthMap {
    /// An all-zero (all invalid) map.
    pub fn zeros(size: ImageSize) -> Self {
        Self {
            size,
            data: vec![0.0; size.area()],
        }
    }

    /// Wraps row-major data; fails when `data.len() != width * height`.
    pub fn from_vec(size: ImageSize, data: Vec<f32>) -> Result<Self, GeomError> {
        if data.len() != size.area() {
            return Err(GeomError::SizeMismatch {
                what: "depth map data length".into(),
                expected: format!("{} ({size})", size.area()),
                found: data.len().to_string(),
            });
        }
        Ok(Self { size, data })
    }

    /// The map's size.
    pub fn size(&self) -> ImageSize {
        self.size
    }

    /// Number of columns.
    pub fn width(&self) -> usize {
        self.size.width
    }

    /// Number of rows.
    pub fn height(&self) -> usize {
        self.size.height
    }

    /// Row-major values.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// Mutable row-major values.
    pub fn as_mut_slice(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the map, returning its row-major values.
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }

    /// The value at `(row, col)`; panics when out of bounds (an internal-invariant check).
    #[inline]
    pub fn get(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.size.width + col]
    }

    /// Sets the value at `(row, col)`; panics when out of bounds.
    #[inline]
    pub fn set(&mut self, row: usize, col: usize, value: f32) {
        let w = self.size.width;
        self.data[row * w + col] = value;
    }

    /// Number of pixels holding a value (> 0).
    pub fn count_valid(&self) -> usize {
        self.data.iter().filter(|&&d| d > 0.0).count()
    }

    /// The map mirrored left-right (column `c` becomes `W - 1 - c`).
    pub fn flipped_lr(&self) -> Self {
        let w = self.size.width;
        let mut data = Vec::with_capacity(self.data.len());
        for row in self.data.chunks_exact(w) {
            data.extend(row.iter().rev());
        }
        Self {
            size: self.size,
            data,
        }
    }

    /// Every value multiplied by `factor` (invalid zeros stay zero).
    pub fn scaled(&self, factor: f32) -> Self {
        Self {
            size: self.size,
            data: self.data.iter().map(|&d| d * factor).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_vec_rejects_wrong_length() {
        let err = DepthMap::from_vec(ImageSize::new(3, 2), vec![0.0; 5]).unwrap_err();
        assert!(err.to_string().contains("expected 6"), "{err}");
    }

    #[test]
    fn flip_mirrors_columns() {
        let m = DepthMap::from_vec(ImageSize::new(3, 2), vec![1., 2., 3., 4., 5., 6.]).unwrap();
        assert_eq!(m.flipped_lr().as_slice(), &[3., 2., 1., 6., 5., 4.]);
        assert_eq!(m.flipped_lr().flipped_lr(), m);
        assert_eq!(m.count_valid(), 6);
    }
}
