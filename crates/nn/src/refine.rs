//! The 6-channel per-scale maps FusionDepth's RefineNet decoder takes besides the encoder
//! features (`Refiner.process_batch` with the default options: `refine_a0`, `catxy`).

use tch::{Kind, Tensor};

use crate::geometry::{backproject, depth_from_disp, lower_median};
use crate::layers::{max_pool2x_times, resize_bilinear};
use crate::{NnError, PerScale};

/// Rows/cols (half-open) of the LiDAR-ratio window. The reference hard-codes the 192×640 Garg
/// crop and uses it unchanged at other resolutions; [`RatioWindow::for_input`] scales it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RatioWindow {
    /// `[start, end)` rows.
    pub rows: (i64, i64),
    /// `[start, end)` columns.
    pub cols: (i64, i64),
}

impl RatioWindow {
    /// `[:, :, 78:190, 23:617]`, as in the reference.
    pub const GARG_192X640: RatioWindow = RatioWindow {
        rows: (78, 190),
        cols: (23, 617),
    };

    /// [`Self::GARG_192X640`] scaled to an `input_hw` input (integer division; exact at 192×640),
    /// so that the ratio is taken over the same part of the scene at every network resolution.
    pub fn for_input(input_hw: [usize; 2]) -> RatioWindow {
        let [h, w] = input_hw.map(|d| d as i64);
        let g = Self::GARG_192X640;
        RatioWindow {
            rows: (g.rows.0 * h / 192, g.rows.1 * h / 192),
            cols: (g.cols.0 * w / 640, g.cols.1 * w / 640),
        }
    }
}

/// The refine maps and the LiDAR ratios they used.
#[derive(Debug)]
pub struct RefineMaps {
    /// `maps[s]`: `[B,6,H/2^s,W/2^s]` = (scaled disparity, x/30, y/2, (z−40)/40, PDR depth, PDR confidence).
    pub maps: PerScale<Tensor>,
    /// ρ_s = lower-median(LiDAR m) / lower-median(depth) over the window, pooled over the batch.
    pub lidar_ratio: [f32; 4],
    /// Number of LiDAR pixels in the window (whole batch).
    pub lidar_count: i64,
}

/// Builds the refine maps from the stage-1 scale-0 disparity `disp0` `[B,1,H,W]` (image-only
/// decoder by default), the frame-0 LiDAR map `lidar_div100` `[B,1,H,W]` (0 = no return),
/// the frame-0 PDR `[B,2,H,W]` and `inv_k[s]` (`[B,4,4]` or `[4,4]`, intrinsics at scale s).
pub fn refine_maps(
    disp0: &Tensor,
    lidar_div100: &Tensor,
    pdr: &Tensor,
    inv_k: &PerScale<Tensor>,
    window: RatioWindow,
) -> Result<RefineMaps, NnError> {
    let s0 = disp0.size();
    if s0.len() != 4 || s0[1] != 1 {
        return Err(NnError::InvalidInput(format!(
            "disp0 has shape {s0:?}, expected [B,1,H,W]"
        )));
    }
    let (b, h, w) = (s0[0], s0[2], s0[3]);
    if lidar_div100.size() != [b, 1, h, w] {
        return Err(NnError::InvalidInput(format!(
            "LiDAR map has shape {:?}, expected {:?}",
            lidar_div100.size(),
            [b, 1, h, w]
        )));
    }
    if pdr.size() != [b, 2, h, w] {
        return Err(NnError::InvalidInput(format!(
            "PDR has shape {:?}, expected {:?}",
            pdr.size(),
            [b, 2, h, w]
        )));
    }
    let (r0, r1) = (window.rows.0.min(h), window.rows.1.min(h));
    let (c0, c1) = (window.cols.0.min(w), window.cols.1.min(w));
    let in_window = Tensor::zeros([b, 1, h, w], (Kind::Bool, disp0.device()));
    if r1 > r0 && c1 > c0 {
        let _ = in_window
            .narrow(2, r0, r1 - r0)
            .narrow(3, c0, c1 - c0)
            .fill_(1);
    }
    let mask = lidar_div100.gt(0.0).logical_and(&in_window);
    let lidar_count = mask.sum(Kind::Int64).int64_value(&[]);
    if lidar_count == 0 {
        return Err(NnError::InvalidInput(format!(
            "no LiDAR pixel inside rows {r0}..{r1}, cols {c0}..{c1}: the refiner's median ratio is undefined"
        )));
    }
    let lidar_m_median = lower_median(&(lidar_div100.masked_select(&mask) * 100.0))?;

    let mut maps: Vec<Tensor> = Vec::with_capacity(4);
    let mut ratios = [0f32; 4];
    // Pooled once per level from the previous one: the same values as pooling s times.
    let mut disp_s = disp0.shallow_clone();
    let mut pdr_s = pdr.shallow_clone();
    for s in 0..4 {
        if s > 0 {
            disp_s = max_pool2x_times(&disp_s, 1);
            pdr_s = max_pool2x_times(&pdr_s, 1);
        }
        let (hs, ws) = (disp_s.size()[2], disp_s.size()[3]);
        let depth = depth_from_disp(&resize_bilinear(&disp_s, h, w));
        let ratio = lidar_m_median / lower_median(&depth.masked_select(&mask))?;
        ratios[s] = ratio;
        let depth = depth * f64::from(ratio);
        let disp_ch = (resize_bilinear(&depth.reciprocal(), hs, ws) - 0.01) / 9.9;
        let xyz = backproject(&max_pool2x_times(&depth, s), &inv_k[s]);
        let xyz_n = Tensor::cat(
            &[
                xyz.narrow(1, 0, 1) / 30.0,
                xyz.narrow(1, 1, 1) / 2.0,
                (xyz.narrow(1, 2, 1) - 40.0) / 40.0,
            ],
            1,
        );
        maps.push(Tensor::cat(&[disp_ch, xyz_n, pdr_s.shallow_clone()], 1));
    }
    let maps: PerScale<Tensor> = match maps.try_into() {
        Ok(m) => m,
        Err(_) => unreachable!("four scales"),
    };
    Ok(RefineMaps {
        maps,
        lidar_ratio: ratios,
        lidar_count,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratio_window_is_the_reference_one_at_192x640_and_scales() {
        assert_eq!(
            RatioWindow::for_input([192, 640]),
            RatioWindow::GARG_192X640
        );
        let w = RatioWindow::for_input([64, 192]);
        assert_eq!(w.rows, (26, 63));
        assert_eq!(w.cols, (6, 185));
    }
}
