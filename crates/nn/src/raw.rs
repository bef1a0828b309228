//! Framework-free tensors as read from checkpoint files: a dtype, a shape and contiguous
//! little-endian bytes. The `.pth` and safetensors readers produce these; [`crate::checkpoint`]
//! turns them into tch tensors.

use std::fmt;

/// Element types found in PyTorch checkpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DType {
    /// IEEE half precision.
    F16,
    /// bfloat16.
    BF16,
    /// IEEE single precision.
    F32,
    /// IEEE double precision.
    F64,
    /// Signed 8-bit integer.
    I8,
    /// Signed 16-bit integer.
    I16,
    /// Signed 32-bit integer.
    I32,
    /// Signed 64-bit integer.
    I64,
    /// Unsigned 8-bit integer.
    U8,
    /// Boolean, one byte per element.
    Bool,
}

impl DType {
    /// Bytes per element.
    pub fn size_bytes(self) -> usize {
        match self {
            DType::I8 | DType::U8 | DType::Bool => 1,
            DType::F16 | DType::BF16 | DType::I16 => 2,
            DType::F32 | DType::I32 => 4,
            DType::F64 | DType::I64 => 8,
        }
    }

    /// True for the floating-point types.
    pub fn is_float(self) -> bool {
        matches!(self, DType::F16 | DType::BF16 | DType::F32 | DType::F64)
    }

    /// The dtype of a PyTorch legacy storage class name (`FloatStorage`, `HalfStorage`, …).
    pub fn from_torch_storage(name: &str) -> Option<DType> {
        Some(match name {
            "HalfStorage" => DType::F16,
            "BFloat16Storage" => DType::BF16,
            "FloatStorage" => DType::F32,
            "DoubleStorage" => DType::F64,
            "CharStorage" => DType::I8,
            "ShortStorage" => DType::I16,
            "IntStorage" => DType::I32,
            "LongStorage" => DType::I64,
            "ByteStorage" => DType::U8,
            "BoolStorage" => DType::Bool,
            _ => return None,
        })
    }

    /// The dtype of a safetensors element type, when it is one we read.
    pub fn from_safetensors(dtype: safetensors::Dtype) -> Option<DType> {
        use safetensors::Dtype as S;
        Some(match dtype {
            S::F16 => DType::F16,
            S::BF16 => DType::BF16,
            S::F32 => DType::F32,
            S::F64 => DType::F64,
            S::I8 => DType::I8,
            S::I16 => DType::I16,
            S::I32 => DType::I32,
            S::I64 => DType::I64,
            S::U8 => DType::U8,
            S::BOOL => DType::Bool,
            _ => return None,
        })
    }

    /// The matching tch kind.
    pub fn kind(self) -> tch::Kind {
        match self {
            DType::F16 => tch::Kind::Half,
            DType::BF16 => tch::Kind::BFloat16,
            DType::F32 => tch::Kind::Float,
            DType::F64 => tch::Kind::Double,
            DType::I8 => tch::Kind::Int8,
            DType::I16 => tch::Kind::Int16,
            DType::I32 => tch::Kind::Int,
            DType::I64 => tch::Kind::Int64,
            DType::U8 => tch::Kind::Uint8,
            DType::Bool => tch::Kind::Bool,
        }
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

/// A dense row-major tensor with little-endian element bytes.
#[derive(Clone, PartialEq)]
pub struct RawTensor {
    /// Element type.
    pub dtype: DType,
    /// Shape, outermost first (empty for a scalar).
    pub shape: Vec<usize>,
    /// `numel · dtype.size_bytes()` bytes.
    pub data: Vec<u8>,
}

impl fmt::Debug for RawTensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "RawTensor({} {:?}, {} B)",
            self.dtype,
            self.shape,
            self.data.len()
        )
    }
}

impl RawTensor {
    /// Number of elements (1 for a scalar).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Values widened to `f64` when the dtype is floating point or integer (exact for f16/bf16/f32
    /// and integers up to 2^53).
    pub fn to_f64_vec(&self) -> Vec<f64> {
        let d = &self.data;
        match self.dtype {
            DType::F16 => d
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f64())
                .collect(),
            DType::BF16 => d
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f64())
                .collect(),
            DType::F32 => d
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            DType::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            DType::I8 => d.iter().map(|&b| f64::from(b as i8)).collect(),
            DType::U8 | DType::Bool => d.iter().map(|&b| f64::from(b)).collect(),
            DType::I16 => d
                .chunks_exact(2)
                .map(|c| f64::from(i16::from_le_bytes([c[0], c[1]])))
                .collect(),
            DType::I32 => d
                .chunks_exact(4)
                .map(|c| f64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            DType::I64 => d
                .chunks_exact(8)
                .map(|c| {
                    i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f64
                })
                .collect(),
        }
    }

    /// A CPU tch tensor of the same dtype and shape.
    pub fn to_tch(&self) -> Result<tch::Tensor, tch::TchError> {
        let shape: Vec<i64> = self.shape.iter().map(|&d| d as i64).collect();
        tch::Tensor::f_from_data_size(&self.data, &shape, self.dtype.kind())
    }
}

/// Gathers a strided view (PyTorch `as_strided` semantics, strides and offset in elements) of a
/// storage into contiguous bytes. Returns `None` when the view reaches outside the storage.
pub fn gather_strided(
    storage: &[u8],
    elem_bytes: usize,
    offset: usize,
    shape: &[usize],
    stride: &[usize],
) -> Option<Vec<u8>> {
    debug_assert_eq!(shape.len(), stride.len());
    let numel: usize = shape.iter().product();
    if numel == 0 {
        return Some(Vec::new());
    }
    // The largest element index the view touches must lie inside the storage.
    let mut last = offset;
    for (&n, &s) in shape.iter().zip(stride) {
        last = last.checked_add((n - 1).checked_mul(s)?)?;
    }
    if (last + 1).checked_mul(elem_bytes)? > storage.len() {
        return None;
    }
    // Contiguous views (the usual case for state_dicts) are one slice copy.
    let mut expected = 1usize;
    let contiguous = shape.iter().zip(stride).rev().all(|(&n, &s)| {
        let ok = n == 1 || s == expected;
        expected *= n;
        ok
    });
    if contiguous {
        return Some(storage[offset * elem_bytes..(offset + numel) * elem_bytes].to_vec());
    }
    let mut out = Vec::with_capacity(numel * elem_bytes);
    let mut index = vec![0usize; shape.len()];
    loop {
        let elem = offset + index.iter().zip(stride).map(|(i, s)| i * s).sum::<usize>();
        out.extend_from_slice(&storage[elem * elem_bytes..(elem + 1) * elem_bytes]);
        // Odometer increment over the shape, innermost dimension fastest.
        let mut d = shape.len();
        loop {
            if d == 0 {
                return Some(out);
            }
            d -= 1;
            index[d] += 1;
            if index[d] < shape[d] {
                break;
            }
            index[d] = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_contiguous_and_transposed_views() {
        // Storage 0..6 as u8; a 2×3 contiguous view and its transpose (3×2, strides 1,3).
        let storage: Vec<u8> = (0..6).collect();
        assert_eq!(
            gather_strided(&storage, 1, 0, &[2, 3], &[3, 1]).unwrap(),
            vec![0, 1, 2, 3, 4, 5]
        );
        assert_eq!(
            gather_strided(&storage, 1, 0, &[3, 2], &[1, 3]).unwrap(),
            vec![0, 3, 1, 4, 2, 5]
        );
        // Offset view of the last row, and a scalar.
        assert_eq!(
            gather_strided(&storage, 1, 3, &[3], &[1]).unwrap(),
            vec![3, 4, 5]
        );
        assert_eq!(gather_strided(&storage, 1, 5, &[], &[]).unwrap(), vec![5]);
        // Multi-byte elements keep their bytes together.
        let wide: Vec<u8> = (0..8).collect();
        assert_eq!(
            gather_strided(&wide, 2, 0, &[2, 2], &[1, 2]).unwrap(),
            vec![0, 1, 4, 5, 2, 3, 6, 7]
        );
    }

    #[test]
    fn gather_rejects_out_of_bounds_views() {
        let storage = [0u8; 6];
        assert!(gather_strided(&storage, 1, 1, &[2, 3], &[3, 1]).is_none());
        assert!(gather_strided(&storage, 2, 0, &[4], &[1]).is_none());
        assert_eq!(
            gather_strided(&storage, 1, 99, &[0, 3], &[3, 1]),
            Some(vec![])
        );
    }

    #[test]
    fn widening_is_exact() {
        let t = RawTensor {
            dtype: DType::F16,
            shape: vec![2],
            data: [half::f16::from_f32(0.333_251_95), half::f16::from_f32(-2.0)]
                .iter()
                .flat_map(|h| h.to_le_bytes())
                .collect(),
        };
        assert_eq!(t.to_f64_vec(), vec![0.333_251_953_125, -2.0]);
        assert_eq!(DType::from_torch_storage("LongStorage"), Some(DType::I64));
        assert_eq!(DType::from_torch_storage("Storage"), None);
    }
}
