//! How the dense layers' weight matrices are stored: [`Precision`] (f32 or f16) and the
//! [`DenseWeight`] storage types the dense kernels are generic over.

/// How [`PolicyNet::forward`](super::PolicyNet::forward) stores the dense layers'
/// weights. The convolutions, the biases and all arithmetic stay f32 in both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// The weights as the file holds them (exact).
    #[default]
    F32,
    /// The dense layers' weight matrices rounded to IEEE half precision (round to
    /// nearest even) at load time and widened back to f32 inside the dense layers, with
    /// f32 accumulation: half the bytes a forward pass streams. Refused for weights
    /// beyond f16's range (|x| > 65504).
    F16,
}

impl Precision {
    /// Its name in reports and configs: "f32" or "f16".
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
        }
    }
}

/// A type the dense layers' weights are stored in (f32 or f16), widened exactly to f32
/// inside the dense kernels: all products and sums are f32.
pub(super) trait DenseWeight: Copy {
    /// The value as f32 (exact).
    fn to_f32(self) -> f32;

    /// 16 consecutive values as f32 (exact), as the portable kernel's inner loop reads
    /// them.
    fn widen16(chunk: &[Self; 16]) -> [f32; 16];

    /// A dense output from its bias, the sum of its 16 lane accumulators and the sum of
    /// its tail (the columns past the last full 16), in the order of additions that
    /// gives this storage's results in the portable kernel.
    fn add_bias(bias: f32, lanes: f32, tail: f32) -> f32;
}

impl DenseWeight for f32 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }

    #[inline(always)]
    fn widen16(chunk: &[f32; 16]) -> [f32; 16] {
        *chunk
    }

    /// The bias plus the dot product.
    #[inline(always)]
    fn add_bias(bias: f32, lanes: f32, tail: f32) -> f32 {
        bias + (lanes + tail)
    }
}

impl DenseWeight for half::f16 {
    #[inline(always)]
    fn to_f32(self) -> f32 {
        half::f16::to_f32(self)
    }

    #[inline(always)]
    fn widen16(chunk: &[half::f16; 16]) -> [f32; 16] {
        use half::slice::HalfFloatSliceExt;
        let mut wide = [0.0f32; 16];
        chunk.convert_to_f32_slice(&mut wide);
        wide
    }

    /// The bias plus the lanes' sum, then the tail.
    #[inline(always)]
    fn add_bias(bias: f32, lanes: f32, tail: f32) -> f32 {
        bias + lanes + tail
    }
}
