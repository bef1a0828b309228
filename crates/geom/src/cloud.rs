//! LiDAR point clouds in the velodyne frame.

/// One LiDAR return in the velodyne frame: x forward, y left, z up (metres), then reflectance.
pub type VeloPoint = [f32; 4];

/// A LiDAR scan in the velodyne frame, in scan order (the order matters: the official beam
/// sparsifier keeps the *last* point that falls in a grid cell).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Points as (x, y, z, reflectance).
    pub points: Vec<VeloPoint>,
}

impl PointCloud {
    /// Wraps a list of points.
    pub fn new(points: Vec<VeloPoint>) -> Self {
        Self { points }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
