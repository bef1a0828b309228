//! [`Intrinsics`] (normalised pinhole intrinsics, from the torch-free `fd-data`) as the tensors
//! the networks take.

use tch::{Device, Tensor};

pub use fd_data::Intrinsics;

use crate::PerScale;

/// `K⁻¹` tensors of [`Intrinsics`].
pub trait IntrinsicsTensors {
    /// `K⁻¹` per scale as `[1,4,4]` tensors on `device`, for one frame.
    fn inv_k_per_scale(&self, input_hw: [usize; 2], device: Device) -> PerScale<Tensor>;
}

impl IntrinsicsTensors for Intrinsics {
    fn inv_k_per_scale(&self, input_hw: [usize; 2], device: Device) -> PerScale<Tensor> {
        std::array::from_fn(|s| {
            let (_, inv) = self.pixel_matrices(input_hw, s);
            Tensor::from_slice(&inv).view([1, 4, 4]).to_device(device)
        })
    }
}
