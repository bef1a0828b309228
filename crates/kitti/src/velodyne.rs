//! Velodyne scans as KITTI stores them: raw little-endian `f32` quadruples (x, y, z, reflectance)
//! in the velodyne frame (x forward, y left, z up, metres).

use crate::atomic::write_atomic;
use crate::KittiError;
use fd_geom::{PointCloud, VeloPoint};
use std::path::Path;

/// A scan read from disk, with what was dropped on the way in.
#[derive(Debug, Clone)]
pub struct VeloScan {
    /// The finite points, in file order.
    pub cloud: PointCloud,
    /// How many points had a NaN or infinite coordinate and were dropped.
    pub dropped_nonfinite: usize,
}

/// Reads a KITTI velodyne `.bin`. Fails, naming the file, when it is missing, empty or not a
/// whole number of 16-byte points; points with a non-finite coordinate are dropped and counted
/// (a warning is logged) rather than propagated into projections.
pub fn read_bin(path: &Path) -> Result<VeloScan, KittiError> {
    let bytes = std::fs::read(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => KittiError::Missing {
            path: path.to_path_buf(),
            what: "velodyne scan".into(),
        },
        _ => KittiError::io(path, e),
    })?;
    parse_bin(path, &bytes)
}

/// Parses the bytes of a velodyne `.bin`; `path` is only used in error messages.
pub fn parse_bin(path: &Path, bytes: &[u8]) -> Result<VeloScan, KittiError> {
    if bytes.is_empty() {
        return Err(KittiError::malformed(path, "empty scan (0 bytes)"));
    }
    if !bytes.len().is_multiple_of(16) {
        return Err(KittiError::malformed(
            path,
            format!(
                "truncated scan: {} bytes is not a multiple of 16 (4 x f32 per point); {} trailing bytes",
                bytes.len(),
                bytes.len() % 16
            ),
        ));
    }
    // Decoded in one exact-size pass, then the rare non-finite points dropped in a second: the
    // branch-free first pass runs at memory speed (a scan is ~120 000 points).
    let mut points: Vec<VeloPoint> = bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect();
    let read = points.len();
    points.retain(|p| p[..3].iter().all(|v| v.is_finite()));
    let dropped = read - points.len();
    if dropped > 0 {
        tracing::warn!(
            "{}: dropped {dropped} of {} points with non-finite coordinates",
            path.display(),
            dropped + points.len()
        );
    }
    if points.is_empty() {
        return Err(KittiError::malformed(
            path,
            format!("no finite points (all {dropped} points are NaN/inf)"),
        ));
    }
    Ok(VeloScan {
        cloud: PointCloud::new(points),
        dropped_nonfinite: dropped,
    })
}

/// Writes a point cloud as a KITTI velodyne `.bin`, atomically.
pub fn write_bin(path: &Path, cloud: &PointCloud) -> Result<(), KittiError> {
    let mut bytes = Vec::with_capacity(cloud.len() * 16);
    for p in &cloud.points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic(path, |w| w.write_all(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("0000000000.bin");
        let cloud = PointCloud::new(vec![[1.0, 2.0, 3.0, 0.5], [-4.0, 5.5, -0.25, 0.0]]);
        write_bin(&p, &cloud).unwrap();
        let back = read_bin(&p).unwrap();
        assert_eq!(back.cloud, cloud);
        assert_eq!(back.dropped_nonfinite, 0);
    }

    #[test]
    fn bad_scans_are_clear_errors() {
        let p = Path::new("drive/velodyne_points/data/0000000007.bin");
        let e = parse_bin(p, &[0u8; 37]).unwrap_err().to_string();
        assert!(
            e.contains("0000000007.bin") && e.contains("not a multiple of 16"),
            "{e}"
        );
        let e = parse_bin(p, &[]).unwrap_err().to_string();
        assert!(e.contains("empty scan"), "{e}");
        let e = read_bin(Path::new("/nonexistent/x.bin"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing velodyne scan"), "{e}");
    }

    #[test]
    fn nonfinite_points_are_dropped_and_counted() {
        let mut bytes = Vec::new();
        for p in [
            [1.0f32, 2.0, 3.0, 0.1],
            [f32::NAN, 0.0, 0.0, 0.0],
            [0.0, f32::INFINITY, 1.0, 0.0],
        ] {
            for v in p {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        let s = parse_bin(Path::new("x.bin"), &bytes).unwrap();
        assert_eq!(s.cloud.len(), 1);
        assert_eq!(s.dropped_nonfinite, 2);
        let all_nan: Vec<u8> = [f32::NAN; 4].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert!(parse_bin(Path::new("x.bin"), &all_nan).is_err());
    }
}
