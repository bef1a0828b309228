//! The generator's settings.

use crate::SynthError;
use fd_geom::ImageSize;
use serde::{Deserialize, Serialize};

/// Settings of a synthetic drive. `Default` is a KITTI-sized drive (1242×375, 100 frames).
/// Missing keys in a JSON file take their default values; unknown keys are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Number of frames (10 Hz).
    pub frames: usize,
    /// Seed of everything random: the scene layout, its textures and the LiDAR noise.
    pub seed: u64,
    /// Image width in pixels; intrinsics scale with `width / 1242`.
    pub width: usize,
    /// Image height in pixels; intrinsics scale with `height / 375`.
    pub height: usize,
    /// KITTI date folder name, `YYYY_MM_DD`.
    pub date: String,
    /// Drive number (the `NNNN` of `<date>_drive_NNNN_sync`).
    pub drive: u32,
    /// Mean distance driven per frame, metres (KITTI: about 1 m at 36 km/h).
    pub speed_m_per_frame: f64,
    /// Colour samples per pixel along each axis (1 = one ray through the pixel centre; n > 1
    /// averages an n×n grid over the pixel, as a camera integrates its pixel, which also smooths
    /// object outlines; texture detail is band-limited to the sample footprint either way).
    /// Depth always comes from the centre ray.
    pub supersample: usize,
    /// LiDAR azimuth step, degrees (HDL-64E at 10 Hz: about 0.17°).
    pub lidar_azimuth_step_deg: f64,
    /// Standard deviation of the Gaussian LiDAR range noise, metres.
    pub lidar_range_noise_m: f64,
    /// Longest LiDAR return, metres.
    pub lidar_max_range_m: f64,
    /// Fraction of the usable frames in the validation split.
    pub val_fraction: f64,
    /// Fraction of the usable frames in the test split.
    pub test_fraction: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            frames: 100,
            seed: 2021,
            width: 1242,
            height: 375,
            date: "2011_09_26".into(),
            drive: 1,
            speed_m_per_frame: 1.0,
            supersample: 1,
            lidar_azimuth_step_deg: 0.18,
            lidar_range_noise_m: 0.015,
            lidar_max_range_m: 120.0,
            val_fraction: 0.1,
            test_fraction: 0.2,
        }
    }
}

/// The fewest frames that still give a train, a val and a test frame with both neighbours.
pub const MIN_FRAMES: usize = 8;

impl SynthConfig {
    /// The image size.
    pub fn size(&self) -> ImageSize {
        ImageSize::new(self.width, self.height)
    }

    /// The drive folder name, e.g. `2011_09_26_drive_0001_sync`.
    pub fn drive_folder(&self) -> String {
        format!("{}_drive_{:04}_sync", self.date, self.drive)
    }

    /// Reads settings from a JSON file (missing keys take defaults) and checks them.
    pub fn from_json_file(path: &std::path::Path) -> Result<Self, SynthError> {
        let text = std::fs::read_to_string(path).map_err(|e| SynthError::io(path, e))?;
        let cfg: Self = serde_json::from_str(&text).map_err(|e| {
            SynthError::Config(format!("{}: not a synth config: {e}", path.display()))
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |what: String| Err(SynthError::Config(what));
        if !(MIN_FRAMES..=100_000).contains(&self.frames) {
            return bad(format!(
                "frames = {} (need {MIN_FRAMES}..=100000: a train, val and test frame with both neighbours)",
                self.frames
            ));
        }
        if !(16..=8192).contains(&self.width) || !(16..=8192).contains(&self.height) {
            return bad(format!(
                "image size {}x{} (each side must be 16..=8192)",
                self.width, self.height
            ));
        }
        let d = self.date.as_bytes();
        let date_ok = d.len() == 10
            && d[4] == b'_'
            && d[7] == b'_'
            && d.iter()
                .enumerate()
                .all(|(i, b)| i == 4 || i == 7 || b.is_ascii_digit());
        if !date_ok {
            return bad(format!("date `{}` (expected YYYY_MM_DD)", self.date));
        }
        let month: u32 = self.date[5..7].parse().unwrap_or(0);
        let day: u32 = self.date[8..10].parse().unwrap_or(0);
        if !(1..=12).contains(&month) || !(1..=28).contains(&day) {
            return bad(format!(
                "date `{}` (month 01..12, day 01..28 so every frame stays on that day)",
                self.date
            ));
        }
        if self.drive > 9999 {
            return bad(format!("drive = {} (at most 9999)", self.drive));
        }
        let in_range = |x: f64, lo: f64, hi: f64| x.is_finite() && x >= lo && x <= hi;
        if !in_range(self.speed_m_per_frame, 0.05, 5.0) {
            return bad(format!(
                "speed_m_per_frame = {} (0.05..=5)",
                self.speed_m_per_frame
            ));
        }
        if !(1..=4).contains(&self.supersample) {
            return bad(format!("supersample = {} (1..=4)", self.supersample));
        }
        if !in_range(self.lidar_azimuth_step_deg, 0.05, 2.0) {
            return bad(format!(
                "lidar_azimuth_step_deg = {} (0.05..=2)",
                self.lidar_azimuth_step_deg
            ));
        }
        if !in_range(self.lidar_range_noise_m, 0.0, 1.0) {
            return bad(format!(
                "lidar_range_noise_m = {} (0..=1)",
                self.lidar_range_noise_m
            ));
        }
        if !in_range(self.lidar_max_range_m, 1.0, 1000.0) {
            return bad(format!(
                "lidar_max_range_m = {} (1..=1000)",
                self.lidar_max_range_m
            ));
        }
        if !in_range(self.val_fraction, 0.0, 0.45)
            || !in_range(self.test_fraction, 0.0, 0.45)
            || self.val_fraction + self.test_fraction > 0.6
        {
            return bad(format!(
                "val_fraction = {}, test_fraction = {} (each 0..=0.45, together at most 0.6)",
                self.val_fraction, self.test_fraction
            ));
        }
        Ok(())
    }
}

/// Which frames go to which split (frame indices, all with both neighbours in the drive).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitFrames {
    /// Training frames.
    pub train: Vec<usize>,
    /// Validation frames.
    pub val: Vec<usize>,
    /// Test frames.
    pub test: Vec<usize>,
}

impl SplitFrames {
    /// Contiguous blocks `train | gap | val | gap | test` over frames `1..frames-1`; the one-frame
    /// gaps keep every neighbour (t ± 1) of a training frame out of the val and test frames.
    /// Needs `frames >= MIN_FRAMES`; val and test get at least one frame each.
    pub fn for_drive(frames: usize, val_fraction: f64, test_fraction: f64) -> Self {
        let usable = frames.saturating_sub(2);
        let n_test = ((usable as f64 * test_fraction).round() as usize).max(1);
        let mut n_test = n_test;
        let mut n_val = ((usable as f64 * val_fraction).round() as usize).max(1);
        // Leave at least one training frame and the two gap frames.
        while n_val + n_test + 3 > usable && n_val + n_test > 2 {
            if n_val >= n_test {
                n_val -= 1;
            } else {
                n_test -= 1;
            }
        }
        let last = frames - 2;
        let test_start = last + 1 - n_test;
        let val_end = test_start - 2;
        let val_start = val_end + 1 - n_val;
        let train_end = val_start - 2;
        Self {
            train: (1..=train_end).collect(),
            val: (val_start..=val_end).collect(),
            test: (test_start..=last).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_bad_values_are_named() {
        SynthConfig::default().validate().unwrap();
        let e = SynthConfig {
            frames: 3,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("frames = 3"), "{e}");
        let e = SynthConfig {
            date: "2011-09-26".into(),
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("YYYY_MM_DD"), "{e}");
        let e = SynthConfig {
            lidar_range_noise_m: f64::NAN,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("lidar_range_noise_m"), "{e}");
    }

    #[test]
    fn json_keeps_defaults_and_rejects_unknown_keys() {
        let c: SynthConfig = serde_json::from_str(r#"{"frames": 12, "width": 320}"#).unwrap();
        assert_eq!(c.frames, 12);
        assert_eq!(c.height, 375);
        assert!(serde_json::from_str::<SynthConfig>(r#"{"frame": 12}"#).is_err());
    }

    #[test]
    fn splits_are_disjoint_and_keep_neighbours_apart() {
        for (frames, fv, ft) in (MIN_FRAMES..200)
            .map(|f| (f, 0.1, 0.2))
            .chain((MIN_FRAMES..40).map(|f| (f, 0.45, 0.15)))
            .chain((MIN_FRAMES..40).map(|f| (f, 0.0, 0.45)))
        {
            let s = SplitFrames::for_drive(frames, fv, ft);
            assert!(!s.train.is_empty() && !s.val.is_empty() && !s.test.is_empty());
            let all: Vec<usize> = s
                .train
                .iter()
                .chain(&s.val)
                .chain(&s.test)
                .copied()
                .collect();
            assert!(all.iter().all(|&f| f >= 1 && f + 1 < frames), "{frames}");
            let held_out: Vec<usize> = s.val.iter().chain(&s.test).copied().collect();
            for &t in &s.train {
                for n in [t - 1, t, t + 1] {
                    assert!(!held_out.contains(&n), "frames {frames}: train {t}");
                }
            }
            for &v in &s.val {
                assert!(!s.test.contains(&v));
            }
        }
    }
}
