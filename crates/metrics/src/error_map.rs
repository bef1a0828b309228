//! Per-pixel error maps for visualisation (colouring happens elsewhere).

use fd_geom::DepthMap;
use serde::{Deserialize, Serialize};

use crate::eigen::check_same_size;
use crate::MetricsError;

/// Which per-pixel error to map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// |pred − gt|, metres.
    AbsDiff,
    /// |pred − gt| / gt, unitless.
    AbsRel,
}

/// The error of `pred_m` against `gt_m` at every pixel with `min_depth < gt < max_depth`, 0
/// elsewhere. Pass the prediction as evaluated (scaled and clamped) to see what the metrics see.
pub fn error_map(
    pred_m: &DepthMap,
    gt_m: &DepthMap,
    kind: ErrorKind,
    min_depth: f32,
    max_depth: f32,
) -> Result<DepthMap, MetricsError> {
    check_same_size("prediction", gt_m, pred_m)?;
    let mut out = DepthMap::zeros(gt_m.size());
    for ((o, &g), &p) in out
        .as_mut_slice()
        .iter_mut()
        .zip(gt_m.as_slice())
        .zip(pred_m.as_slice())
    {
        if g > min_depth && g < max_depth {
            let abs = (p - g).abs();
            *o = match kind {
                ErrorKind::AbsDiff => abs,
                ErrorKind::AbsRel => abs / g,
            };
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fd_geom::ImageSize;

    #[test]
    fn errors_only_where_gt_is_valid() {
        let size = ImageSize::new(3, 1);
        let gt = DepthMap::from_vec(size, vec![0.0, 2.0, 100.0]).unwrap();
        let pred = DepthMap::from_vec(size, vec![5.0, 3.0, 1.0]).unwrap();
        let abs = error_map(&pred, &gt, ErrorKind::AbsDiff, 1e-3, 80.0).unwrap();
        assert_eq!(abs.as_slice(), &[0.0, 1.0, 0.0]);
        let rel = error_map(&pred, &gt, ErrorKind::AbsRel, 1e-3, 80.0).unwrap();
        assert_eq!(rel.as_slice(), &[0.0, 0.5, 0.0]);
        let wrong = DepthMap::zeros(ImageSize::new(2, 1));
        assert!(error_map(&wrong, &gt, ErrorKind::AbsDiff, 1e-3, 80.0).is_err());
    }
}
