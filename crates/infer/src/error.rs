//! The crate's error type: every variant names the file or frame and the problem.

use std::path::PathBuf;

use fd_geom::ImageSize;

/// What can go wrong while loading a model, preparing a frame, predicting or writing.
// A cause that the message prints is a plain field, not a `#[source]`: an error-chain printer
// (`{:#}`) would otherwise say it twice.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InferError {
    /// The checkpoint folder could not be loaded: unreadable `checkpoint.json`, missing or
    /// unreadable weights, or weights of a different architecture (missing/unexpected keys,
    /// shape mismatches).
    #[error("checkpoint {}: {cause}", .dir.display())]
    Checkpoint {
        /// The checkpoint folder.
        dir: PathBuf,
        /// The cause (names the file inside the folder).
        cause: Box<fd_nn::NnError>,
    },
    /// The checkpoint loaded but cannot be used for inference as described.
    #[error("checkpoint {}: {reason}", .dir.display())]
    Unsupported {
        /// The checkpoint folder.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
    /// A KITTI file could not be read or written (the error names the file).
    #[error(transparent)]
    Kitti(#[from] fd_kitti::KittiError),
    /// Scoring predictions failed (GT unreadable, sizes differ, metrics undefined).
    #[error(transparent)]
    Eval(#[from] fd_eval::EvalError),
    /// The image does not have the size its calibration describes.
    #[error("{image}: image is {found} but the calibration {calib} says {expected}")]
    ImageSizeMismatch {
        /// The image (path or frame name).
        image: String,
        /// Its size.
        found: ImageSize,
        /// The size the calibration gives (e.g. `S_rect_02`).
        expected: ImageSize,
        /// The calibration and the key (e.g. `…/calib_cam_to_cam.txt (S_rect_02)`).
        calib: String,
    },
    /// The calibration's principal point is not inside the image.
    #[error("{image}: principal point ({cx:.1}, {cy:.1}) of the calibration {calib} is outside the {size} image")]
    PrincipalPointOutside {
        /// The image (path or frame name).
        image: String,
        /// Principal point column (px).
        cx: f64,
        /// Principal point row (px).
        cy: f64,
        /// The image size.
        size: ImageSize,
        /// The calibration.
        calib: String,
    },
    /// A calibration that cannot be used (singular, non-finite, …).
    #[error("calibration {calib}: {reason}")]
    BadCalibration {
        /// The calibration.
        calib: String,
        /// What is wrong.
        reason: String,
    },
    /// A LiDAR scan that gives the network nothing to work with.
    #[error("{scan}: {reason}")]
    EmptyScan {
        /// The scan (path or frame name).
        scan: String,
        /// What is wrong (no points, none in front of the camera, …).
        reason: String,
    },
    /// A projected sparse depth map whose size differs from its image's.
    #[error("{sparse}: sparse depth map is {sparse_size} but the image {image} is {image_size}")]
    SparseSizeMismatch {
        /// The sparse map (path or frame name).
        sparse: String,
        /// Its size.
        sparse_size: ImageSize,
        /// The image (path or frame name).
        image: String,
        /// The image's size.
        image_size: ImageSize,
    },
    /// A projected sparse depth map holding values that are not depths (NaN, ±∞, negative).
    #[error("{sparse}: {reason}")]
    BadSparseMap {
        /// The sparse map (path or frame name).
        sparse: String,
        /// What is wrong.
        reason: String,
    },
    /// A geometric step failed (sizes, parameters).
    #[error("{frame}: {cause}")]
    Geom {
        /// The frame.
        frame: String,
        /// The cause.
        cause: fd_geom::GeomError,
    },
    /// The network failed on a frame.
    #[error("{frame}: network: {cause}")]
    Network {
        /// The frame.
        frame: String,
        /// The cause.
        cause: Box<fd_nn::NnError>,
    },
    /// GDC failed on a frame.
    #[error("{frame}: GDC: {cause}")]
    Gdc {
        /// The frame.
        frame: String,
        /// The cause.
        cause: fd_gdc::GdcError,
    },
    /// Another per-frame failure.
    #[error("{frame}: {reason}")]
    Frame {
        /// The frame.
        frame: String,
        /// What went wrong.
        reason: String,
    },
    /// A libtorch error.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
    /// Invalid options.
    #[error("invalid inference options: {0}")]
    Config(String),
    /// The loader thread could not be started or died.
    #[error("frame loader: {0}")]
    Loader(String),
}

impl InferError {
    pub(crate) fn geom(frame: &str, source: fd_geom::GeomError) -> Self {
        Self::Geom {
            frame: frame.to_owned(),
            cause: source,
        }
    }

    pub(crate) fn network(frame: &str, source: fd_nn::NnError) -> Self {
        Self::Network {
            frame: frame.to_owned(),
            cause: Box::new(source),
        }
    }
}
