//! The kernels a forward pass can run ([`Kernel`]) and which of them this CPU runs.

/// The kernels of [`PolicyNet::forward`](super::PolicyNet::forward); both compute the
/// same network (equal within float rounding: 1e-6 on the shipped policies).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kernel {
    /// Portable Rust, auto-vectorised for the build target (SSE2 on a default x86-64
    /// build): channel-first convolutions, then pooling, then dot products.
    Portable,
    /// x86-64 AVX2 + FMA intrinsics, chosen at run time where the CPU has both and F16C
    /// (every AVX2 CPU so far): conv1 vectorised over its 8 filters with ReLU and
    /// pooling fused per pair of rows, an HWC conv2, and dense layers that stream 4
    /// weight rows at once (f16 weights widened with F16C).
    #[serde(rename = "avx2+fma")]
    Avx2Fma,
    /// [`Kernel::Avx2Fma`] with conv1 in AVX-512F, chosen at run time where the CPU has
    /// AVX-512F as well: 16 output pixels of a filter per register, 8 filters x 32
    /// pixels in 16 accumulators, each input row segment loaded once per tap and each
    /// weight broadcast once for both pixel registers.
    #[serde(rename = "avx512f")]
    Avx512,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    pub fn best() -> Kernel {
        [Kernel::Avx512, Kernel::Avx2Fma]
            .into_iter()
            .find(|k| k.available())
            .unwrap_or(Kernel::Portable)
    }

    /// Whether this CPU can run the kernel.
    pub fn available(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                    && std::arch::is_x86_feature_detected!("f16c")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                Kernel::Avx2Fma.available() && std::arch::is_x86_feature_detected!("avx512f")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => false,
        }
    }

    /// Its name in reports: "portable", "avx2+fma" or "avx512f".
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2Fma => "avx2+fma",
            Kernel::Avx512 => "avx512f",
        }
    }
}
