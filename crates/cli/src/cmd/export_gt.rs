//! `fusiondepth export-gt`: the ground-truth depth of every split line, projected from the full
//! velodyne scan as the official `export_gt_depth.py` does (camera 02, velodyne-x depth, devkit
//! pixels by default), written as `.npy` (exact f32) or KITTI depth PNG in split order.

use super::{for_each_parallel, indexed_path, open_split, projection_options, read_lidar};
use crate::args::ExportGtArgs;
use anyhow::Result;
use fd_geom::projection::project_velodyne;
use fd_kitti::Camera;

/// Projects and writes every line's GT.
pub fn run(args: ExportGtArgs) -> Result<()> {
    let (raw, split) = open_split(&args.split)?;
    let opts = projection_options(args.depth, args.pixel);
    let frames: Vec<_> = split.frames().cloned().collect();
    for_each_parallel(&frames, "frames", super::frame_label, |i, frame| {
        let cam = if args.left_camera_only {
            Camera::Left
        } else {
            frame.camera
        };
        let calib = raw.calibration(frame.drive.date())?;
        let image_from_velo = calib.image_from_velo(cam)?;
        let size = calib.camera(cam)?.size;
        let cloud = read_lidar(&raw, frame, "velodyne_points")?;
        let gt = project_velodyne(&cloud, &image_from_velo, size, &opts).to_depth_map();
        fd_kitti::depth_io::write_depth(&indexed_path(&args.out, i, args.format.ext()), &gt)?;
        Ok(())
    })?;
    fd_kitti::split::write_split(&args.out.join("split.txt"), &frames)?;
    println!("wrote {} GT maps to {}", frames.len(), args.out.display());
    Ok(())
}
