//! `fusiondepth project`: LiDAR scans projected into the image, at native or network
//! resolution, written as KITTI depth PNG / `.npy` / colour PNG for inspection.

use super::{for_each_parallel, indexed_path, open_split, projection_options, read_lidar};
use crate::args::{parse_size, AlignmentArg, MapFormat, ProjectArgs};
use anyhow::Result;
use fd_geom::lidar_map::{lidar_map, LidarAlignment, LidarMapOptions};
use fd_geom::projection::project_velodyne;
use fd_geom::DepthMap;
use fd_kitti::colormap::{write_colormap_png, ColorizeOptions};
use std::path::Path;

/// The fd-geom alignment of a CLI flag.
pub(crate) fn alignment(a: AlignmentArg) -> LidarAlignment {
    match a {
        AlignmentArg::Pad => LidarAlignment::Pad,
        AlignmentArg::Aligned => LidarAlignment::Aligned,
    }
}

/// Writes `map` in each requested format as `<out>/<index:06>.<ext>`.
pub(crate) fn write_map(
    out: &Path,
    index: usize,
    map: &DepthMap,
    formats: &[MapFormat],
) -> Result<()> {
    for f in formats {
        match f {
            MapFormat::Png16 => {
                fd_kitti::depth_io::write_depth_png(&indexed_path(out, index, "png"), map)?;
            }
            MapFormat::Npy => {
                fd_kitti::depth_io::write_depth_npy(&indexed_path(out, index, "npy"), map)?
            }
            MapFormat::Color => write_colormap_png(
                &out.join(format!("{index:06}_color.png")),
                map,
                &ColorizeOptions::default(),
            )?,
        }
    }
    Ok(())
}

/// Projects every split line's scan into that line's camera.
pub fn run(args: ProjectArgs) -> Result<()> {
    let (raw, split) = open_split(&args.split)?;
    let opts = projection_options(args.depth, args.pixel);
    let net_size = args.net_size.as_deref().map(parse_size).transpose()?;
    let frames: Vec<_> = split.frames().cloned().collect();
    for_each_parallel(&frames, "frames", super::frame_label, |i, frame| {
        let calib = raw.calibration(frame.drive.date())?;
        let image_from_velo = calib.image_from_velo(frame.camera)?;
        let native = calib.camera(frame.camera)?.size;
        let cloud = read_lidar(&raw, frame, &args.lidar_folder)?;
        let map = match net_size {
            None => {
                let m = project_velodyne(&cloud, &image_from_velo, native, &opts);
                if args.flip {
                    m.flipped_lr()
                } else {
                    m
                }
            }
            Some(net_size) => {
                let map_opts = LidarMapOptions {
                    net_size,
                    alignment: alignment(args.alignment),
                    projection: opts,
                };
                lidar_map(&cloud, &image_from_velo, native, &map_opts, args.flip)?
            }
        };
        write_map(&args.out, i, &map.to_depth_map(), &args.format)
    })?;
    println!("wrote {} maps to {}", frames.len(), args.out.display());
    Ok(())
}
