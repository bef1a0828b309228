//! The sparse LiDAR map at network resolution (default 640×192): the `4beam` network input, the
//! stage-1 SI-loss target and the PDR's input.
//!
//! Two ways to bring the native-resolution projection (e.g. 1242×375) to the network size:
//!
//! - [`LidarAlignment::Pad`] (**official**, default): the native map is zero-padded to twice the
//!   network size (1280×384) — all extra rows at the **top**, extra columns split floor-half left,
//!   the rest right — then 2×2 max-pooled (stride 2, ceil mode), which keeps the **farthest**
//!   point of each block. The RGB, however, is stretched to the network size, so the map is not
//!   pixel-aligned with the image (for 1242×375 up to ±9.5 px at the left/right edges and 4.5 px at
//!   the top). The official checkpoints were trained on this.
//! - [`LidarAlignment::Aligned`]: the points are projected straight into the resized image with
//!   the same per-axis stretch as the RGB (see [`project_velodyne_scaled`]), so the map lines up
//!   with the network image; several points in one pixel keep the **nearest**.
//!
//! Values stay in metres; the network channel is metres/100
//! ([`SparseDepth::to_depth_map_div100`]). A flipped sample uses the mirrored map
//! ([`SparseDepth::flipped_lr`]), as the official data loader does.

use crate::projection::{
    project_velodyne, project_velodyne_scaled, ProjectionOptions, SparseDepth,
};
use crate::{GeomError, ImageSize, PointCloud};
use nalgebra::Matrix3x4;
use serde::{Deserialize, Serialize};

/// The network input size of the official runs: 640×192 (W×H).
pub const NET_SIZE: ImageSize = ImageSize::new(640, 192);

/// How the LiDAR map is brought to network resolution (goes into checkpoint metadata).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub enum LidarAlignment {
    /// Pad to 2× the network size, then 2×2 max-pool (official; misaligned with the RGB).
    #[default]
    Pad,
    /// Project with the RGB's resize scale, nearest point wins (aligned with the RGB).
    Aligned,
}

/// Zero padding that takes a native map to the padded size (nothing is added at the bottom).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PadOffsets {
    /// Rows added above.
    pub top: usize,
    /// Columns added on the left (floor of half the extra columns).
    pub left: usize,
    /// Columns added on the right (the rest).
    pub right: usize,
}

/// The official padding from `native` to `padded` (e.g. 1242×375 → 1280×384: top 9, left 19,
/// right 19; 1241×376: 8 / 19 / 20). Fails when `padded` is smaller than `native`.
pub fn pad_offsets(native: ImageSize, padded: ImageSize) -> Result<PadOffsets, GeomError> {
    if padded.width < native.width || padded.height < native.height {
        return Err(GeomError::SizeMismatch {
            what: "LiDAR pad target (it must be at least the native image size)".into(),
            expected: format!(">= {native}"),
            found: padded.to_string(),
        });
    }
    let extra = padded.width - native.width;
    Ok(PadOffsets {
        top: padded.height - native.height,
        left: extra / 2,
        right: extra - extra / 2,
    })
}

/// The native map zero-padded to `padded` with [`pad_offsets`].
pub fn pad(native: &SparseDepth, padded: ImageSize) -> Result<SparseDepth, GeomError> {
    let off = pad_offsets(native.size, padded)?;
    let mut out = SparseDepth::empty(padded);
    out.pixels.extend(
        native
            .pixels
            .iter()
            .filter(|p| p.row < native.size.height && p.col < native.size.width)
            .map(|p| crate::projection::ProjectedPixel {
                row: p.row + off.top,
                col: p.col + off.left,
                depth: p.depth,
            }),
    );
    Ok(out)
}

/// 2×2 max-pooling with stride 2 in ceil mode (`F.max_pool2d(·, 2, ceil_mode=True)`): output
/// size `ceil(H/2)×ceil(W/2)`, each output pixel the largest depth of its block.
pub fn max_pool_2x2(map: &SparseDepth) -> SparseDepth {
    let size = ImageSize::new(map.size.width.div_ceil(2), map.size.height.div_ceil(2));
    let candidates = map
        .pixels
        .iter()
        .filter(|p| p.row < map.size.height && p.col < map.size.width)
        .map(|p| (((p.row / 2) * size.width + p.col / 2) as u32, p.depth))
        .collect();
    SparseDepth::from_candidates(size, candidates, true)
}

/// Options of [`lidar_map`]. Default: 640×192, [`LidarAlignment::Pad`], camera-z depth, devkit
/// pixels — the official `4beam` map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct LidarMapOptions {
    /// Network input size (W×H).
    pub net_size: ImageSize,
    /// Pad-and-pool (official) or aligned projection.
    pub alignment: LidarAlignment,
    /// Depth kind and pixel convention of the projection.
    pub projection: ProjectionOptions,
}

impl Default for LidarMapOptions {
    fn default() -> Self {
        Self {
            net_size: NET_SIZE,
            alignment: LidarAlignment::Pad,
            projection: ProjectionOptions::default(),
        }
    }
}

/// Checks the sizes a pad-mode map needs: twice the network size must hold the native image.
fn check_pad_sizes(native: ImageSize, net: ImageSize) -> Result<ImageSize, GeomError> {
    let padded = ImageSize::new(2 * net.width, 2 * net.height);
    if net.area() == 0 || padded.width < native.width || padded.height < native.height {
        return Err(GeomError::SizeMismatch {
            what: format!(
                "network size for the padded LiDAR map (native {native} is padded to twice the \
                 network size, which must be at least the native size; use Aligned otherwise)"
            ),
            expected: format!(
                ">= {}x{} (WxH)",
                native.width.div_ceil(2),
                native.height.div_ceil(2)
            ),
            found: net.to_string(),
        });
    }
    Ok(padded)
}

/// The network-resolution LiDAR map of a scan, in metres. `native_size` is the size of the
/// camera image the calibration belongs to (`S_rect_02` for parity); `flip` mirrors the map
/// for a flipped sample.
pub fn lidar_map(
    cloud: &PointCloud,
    image_from_velo: &Matrix3x4<f64>,
    native_size: ImageSize,
    opts: &LidarMapOptions,
    flip: bool,
) -> Result<SparseDepth, GeomError> {
    let map = match opts.alignment {
        LidarAlignment::Pad => {
            check_pad_sizes(native_size, opts.net_size)?;
            let native = project_velodyne(cloud, image_from_velo, native_size, &opts.projection);
            pad_and_pool(&native, opts.net_size)?
        }
        LidarAlignment::Aligned => {
            if opts.net_size.area() == 0 || native_size.area() == 0 {
                return Err(GeomError::InvalidParameter(format!(
                    "aligned LiDAR map: empty size (native {native_size}, network {})",
                    opts.net_size
                )));
            }
            let su = opts.net_size.width as f64 / native_size.width as f64;
            let sv = opts.net_size.height as f64 / native_size.height as f64;
            project_velodyne_scaled(
                cloud,
                image_from_velo,
                su,
                sv,
                opts.net_size,
                &opts.projection,
            )?
        }
    };
    Ok(if flip { map.flipped_lr() } else { map })
}

/// Pad mode from an already projected native map: pad to `2 × net_size`, then 2×2 max-pool.
pub fn pad_and_pool(native: &SparseDepth, net_size: ImageSize) -> Result<SparseDepth, GeomError> {
    let padded = check_pad_sizes(native.size, net_size)?;
    Ok(max_pool_2x2(&pad(native, padded)?))
}

/// Moves every pixel of a sparse map onto a resized grid of `out_size` the way an image resize
/// maps pixel centres (edges map to edges): 0-based centre `x` goes to
/// `round_half_even((x + 0.5)·s − 0.5)` per axis; several pixels landing on one keep the
/// **nearest** depth. This is [`project_velodyne_scaled`] for points sitting on the pixel
/// centres, so it is independent of the pixel convention the map was projected with.
pub fn rescale_sparse(native: &SparseDepth, out_size: ImageSize) -> Result<SparseDepth, GeomError> {
    if native.size.area() == 0 || out_size.area() == 0 || out_size.area() > u32::MAX as usize {
        return Err(GeomError::InvalidParameter(format!(
            "rescaling a sparse map from {} to {out_size}: empty or oversized grid",
            native.size
        )));
    }
    let su = out_size.width as f64 / native.size.width as f64;
    let sv = out_size.height as f64 / native.size.height as f64;
    let map = |x: usize, s: f64, n: usize| -> usize {
        let y = ((x as f64 + 0.5) * s - 0.5).round_ties_even();
        // Centres map inside [-0.5, n - 0.5], so clamping only catches the rounding at the edges.
        y.clamp(0.0, (n - 1) as f64) as usize
    };
    let candidates = native
        .pixels
        .iter()
        .filter(|p| p.row < native.size.height && p.col < native.size.width)
        .map(|p| {
            let row = map(p.row, sv, out_size.height);
            let col = map(p.col, su, out_size.width);
            ((row * out_size.width + col) as u32, p.depth)
        })
        .collect();
    Ok(SparseDepth::from_candidates(out_size, candidates, false))
}

/// The network-resolution LiDAR map of an already projected native sparse map, e.g. a KITTI
/// depth-completion `velodyne_raw` PNG (the full scan projected by the devkit): Pad pads and
/// pools exactly as [`lidar_map`] does after projecting, Aligned uses [`rescale_sparse`].
/// `flip` mirrors the result for a flipped sample.
pub fn lidar_map_from_sparse(
    native: &SparseDepth,
    net_size: ImageSize,
    alignment: LidarAlignment,
    flip: bool,
) -> Result<SparseDepth, GeomError> {
    let map = match alignment {
        LidarAlignment::Pad => pad_and_pool(native, net_size)?,
        LidarAlignment::Aligned => rescale_sparse(native, net_size)?,
    };
    Ok(if flip { map.flipped_lr() } else { map })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::{DepthKind, PixelConvention, ProjectedPixel};

    fn px(row: usize, col: usize, depth: f64) -> ProjectedPixel {
        ProjectedPixel { row, col, depth }
    }

    #[test]
    fn official_pad_offsets() {
        let to = ImageSize::new(1280, 384);
        // The examples of fusiondepth-reference.md §4 (W×H → top/left/right).
        for (w, h, top, left, right) in [
            (1242, 375, 9, 19, 19),
            (1224, 370, 14, 28, 28),
            (1238, 374, 10, 21, 21),
            (1226, 370, 14, 27, 27),
            (1241, 376, 8, 19, 20),
        ] {
            let o = pad_offsets(ImageSize::new(w, h), to).unwrap();
            assert_eq!((o.top, o.left, o.right), (top, left, right), "{w}x{h}");
        }
        assert!(pad_offsets(ImageSize::new(1300, 375), to).is_err());
    }

    #[test]
    fn pool_keeps_farthest_and_uses_ceil_mode() {
        let map = SparseDepth {
            size: ImageSize::new(5, 3),
            pixels: vec![
                px(0, 0, 4.0),
                px(1, 1, 9.0),
                px(1, 4, 2.0),
                px(2, 0, 1.0),
                px(2, 1, 3.0),
            ],
        };
        let pooled = max_pool_2x2(&map);
        assert_eq!(pooled.size, ImageSize::new(3, 2));
        assert_eq!(
            pooled.pixels,
            vec![px(0, 0, 9.0), px(0, 2, 2.0), px(1, 0, 3.0)]
        );
    }

    #[test]
    fn pad_and_pool_maps_pixels_like_the_official_rule() {
        let native = SparseDepth {
            size: ImageSize::new(1242, 375),
            pixels: vec![px(0, 0, 5.0), px(374, 1241, 7.0)],
        };
        let net = pad_and_pool(&native, NET_SIZE).unwrap();
        // (v + 9)/2, (u + 19)/2: (0,0) → (4, 9); (374,1241) → (191, 630).
        assert_eq!(net.pixels, vec![px(4, 9, 5.0), px(191, 630, 7.0)]);
        // A network size whose double cannot hold the native image is a clear error.
        let e = pad_and_pool(&native, ImageSize::new(320, 96))
            .unwrap_err()
            .to_string();
        assert!(e.contains("Aligned") && e.contains("621x188"), "{e}");
    }

    #[test]
    fn aligned_mode_follows_the_rgb_resize() {
        // Pinhole along +x: u = 621 − 600·y/x, v = 186 − 600·z/x.
        let m = Matrix3x4::new(
            621.0, -600.0, 0.0, 0.0, //
            186.0, 0.0, -600.0, 0.0, //
            1.0, 0.0, 0.0, 0.0,
        );
        let native = ImageSize::new(1242, 375);
        let cloud = PointCloud::new(vec![[10.0, 0.0, 0.0, 0.0], [10.0, 10.35, -2.0, 0.0]]);
        let opts = LidarMapOptions {
            alignment: LidarAlignment::Aligned,
            projection: ProjectionOptions {
                depth: DepthKind::CameraZ,
                pixel: PixelConvention::Centered,
            },
            ..Default::default()
        };
        let map = lidar_map(&cloud, &m, native, &opts, false).unwrap();
        // (621, 186) → ((621.5)·640/1242 − 0.5, (186.5)·192/375 − 0.5) = (319.75, 94.99).
        assert!(
            map.pixels.iter().any(|p| (p.row, p.col) == (95, 320)),
            "{map:?}"
        );
        // u = 621 − 621 = 0 → 0.5·640/1242 − 0.5 ≈ −0.24 → column 0.
        assert!(map.pixels.iter().any(|p| p.col == 0), "{map:?}");
        let flipped = lidar_map(&cloud, &m, native, &opts, true).unwrap();
        assert_eq!(flipped, map.flipped_lr());
        assert!(flipped.pixels.iter().any(|p| p.col == 639));
        // Pad mode puts it elsewhere: ((186 + 9)/2, (621 + 19)/2) = (97, 320).
        let pad_opts = LidarMapOptions {
            alignment: LidarAlignment::Pad,
            ..opts
        };
        let padded = lidar_map(&cloud, &m, native, &pad_opts, false).unwrap();
        assert!(
            padded.pixels.iter().any(|p| (p.row, p.col) == (97, 320)),
            "{padded:?}"
        );
    }

    #[test]
    fn sparse_maps_follow_the_same_placement_as_projected_scans() {
        let native = SparseDepth {
            size: ImageSize::new(1242, 375),
            pixels: vec![
                px(0, 0, 5.0),
                px(186, 620, 9.0),
                px(186, 621, 4.0),
                px(374, 1241, 7.0),
            ],
        };
        // Pad mode is the same function the scan path ends in.
        let pad = lidar_map_from_sparse(&native, NET_SIZE, LidarAlignment::Pad, false).unwrap();
        assert_eq!(pad, pad_and_pool(&native, NET_SIZE).unwrap());
        // Aligned: centre 620 → 620.5·640/1242 − 0.5 = 319.24 → 319, 621 → 319.75 → 320;
        // row 186 → 186.5·192/375 − 0.5 = 94.99 → 95; the corners stay corners.
        let al = lidar_map_from_sparse(&native, NET_SIZE, LidarAlignment::Aligned, false).unwrap();
        assert_eq!(
            al.pixels,
            vec![
                px(0, 0, 5.0),
                px(95, 319, 9.0),
                px(95, 320, 4.0),
                px(191, 639, 7.0)
            ]
        );
        // Halving merges neighbours, and the nearest depth wins.
        let half = rescale_sparse(&native, ImageSize::new(621, 188)).unwrap();
        // 620 → 309.75 → 310, 621 → 310.25 → 310: one pixel, depth 4 (nearer than 9).
        assert!(half.pixels.contains(&px(93, 310, 4.0)), "{half:?}");
        assert_eq!(half.len(), 3);
        // Scale 1 is the identity.
        assert_eq!(rescale_sparse(&native, native.size).unwrap(), native);
        let flipped =
            lidar_map_from_sparse(&native, NET_SIZE, LidarAlignment::Aligned, true).unwrap();
        assert_eq!(flipped, al.flipped_lr());
        assert!(rescale_sparse(&native, ImageSize::new(0, 5)).is_err());
    }

    #[test]
    fn aligned_sparse_map_agrees_with_the_aligned_projection_within_a_pixel() {
        let m = Matrix3x4::new(
            621.0, -600.0, 0.0, 0.0, //
            186.0, 0.0, -600.0, 0.0, //
            1.0, 0.0, 0.0, 0.0,
        );
        let native = ImageSize::new(1242, 375);
        let pts: Vec<[f32; 4]> = (0..200)
            .map(|i| {
                let x = 5.0 + (i % 17) as f32;
                [
                    x,
                    (i as f32 * 0.37).sin() * x,
                    (i as f32 * 0.11).cos() * 0.25 * x,
                    0.0,
                ]
            })
            .collect();
        let proj = ProjectionOptions {
            depth: DepthKind::CameraZ,
            pixel: PixelConvention::Centered,
        };
        let opts = LidarMapOptions {
            alignment: LidarAlignment::Aligned,
            projection: proj,
            ..Default::default()
        };
        let mut seen = 0;
        // Point by point, so collisions cannot hide a misplaced pixel.
        for pt in pts {
            let cloud = PointCloud::new(vec![pt]);
            let direct = lidar_map(&cloud, &m, native, &opts, false).unwrap();
            let via_native = lidar_map_from_sparse(
                &crate::projection::project_velodyne(&cloud, &m, native, &proj),
                NET_SIZE,
                LidarAlignment::Aligned,
                false,
            )
            .unwrap();
            assert_eq!(direct.len(), via_native.len(), "{pt:?}");
            if let (Some(p), Some(q)) = (direct.pixels.first(), via_native.pixels.first()) {
                seen += 1;
                assert!(
                    p.row.abs_diff(q.row) <= 1 && p.col.abs_diff(q.col) <= 1,
                    "{p:?} {q:?}"
                );
                assert_eq!(p.depth, q.depth);
            }
        }
        assert!(seen > 100, "{seen}");
    }

    #[test]
    fn alignment_serde_names() {
        assert_eq!(
            serde_json::to_string(&LidarAlignment::Pad).unwrap(),
            "\"Pad\""
        );
        let a: LidarAlignment = serde_json::from_str("\"Aligned\"").unwrap();
        assert_eq!(a, LidarAlignment::Aligned);
    }
}
