//! FusionDepth networks on tch (libtorch).
#![warn(missing_docs)]
