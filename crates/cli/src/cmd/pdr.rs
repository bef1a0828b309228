//! `fusiondepth pdr`: the pseudo dense representation of each split line, written like the
//! official `2channel` files (`.npy` of shape (2, H, W): depth/100, confidence) plus a colour
//! PNG of the expanded depth.

use super::{for_each_parallel, indexed_path, open_split, read_lidar};
use crate::args::{parse_size, PdrArgs, PdrModeArg};
use anyhow::Result;
use fd_geom::lidar_map::{lidar_map, LidarMapOptions};
use fd_geom::pdr::{Pdr, PdrBuilder, PdrMode, PdrWindow};
use fd_kitti::colormap::{write_colormap_png, ColorizeOptions};
use std::path::Path;

/// The PDR mode the flags ask for.
pub(crate) fn mode(args: &PdrArgs) -> PdrMode {
    match args.mode {
        PdrModeArg::Stencil => PdrMode::Stencil,
        PdrModeArg::Disc => PdrMode::Disc {
            radius: args.radius,
        },
    }
}

/// Writes a PDR as a (2, H, W) little-endian f32 `.npy`, atomically.
pub(crate) fn write_pdr_npy(path: &Path, pdr: &Pdr) -> Result<()> {
    use npyz::WriterBuilder;
    let size = pdr.size();
    let shape = [2u64, size.height as u64, size.width as u64];
    fd_kitti::atomic::write_atomic(path, |w| {
        let mut writer = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(&shape)
            .writer(w)
            .begin_nd()?;
        writer.extend(pdr.depth_div100.as_slice().iter().copied())?;
        writer.extend(pdr.confidence.as_slice().iter().copied())?;
        writer.finish()
    })?;
    Ok(())
}

/// Builds and writes the PDR of every split line.
pub fn run(args: PdrArgs) -> Result<()> {
    let (raw, split) = open_split(&args.split)?;
    let net_size = parse_size(&args.net_size)?;
    let mode = mode(&args);
    let window = PdrWindow::official_for(net_size);
    // Validate the mode once, up front, rather than once per frame.
    PdrBuilder::new(mode, window)?;
    let map_opts = LidarMapOptions {
        net_size,
        alignment: super::project::alignment(args.alignment),
        ..Default::default()
    };
    let frames: Vec<_> = split.frames().cloned().collect();
    for_each_parallel(&frames, "frames", super::frame_label, |i, frame| {
        let calib = raw.calibration(frame.drive.date())?;
        let image_from_velo = calib.image_from_velo(frame.camera)?;
        let native = calib.camera(frame.camera)?.size;
        let cloud = read_lidar(&raw, frame, &args.lidar_folder)?;
        let sparse = lidar_map(&cloud, &image_from_velo, native, &map_opts, args.flip)?;
        let pdr = PdrBuilder::new(mode, window)?.build(&sparse.to_depth_map_div100());
        write_pdr_npy(&indexed_path(&args.out, i, "npy"), &pdr)?;
        write_colormap_png(
            &args.out.join(format!("{i:06}_pdr.png")),
            &pdr.depth_div100,
            &ColorizeOptions::default(),
        )?;
        Ok(())
    })?;
    println!("wrote {} PDRs to {}", frames.len(), args.out.display());
    Ok(())
}
