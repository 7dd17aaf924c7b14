//! The encoder's products on any GPU a user has, through wgpu (Vulkan, Metal, DX12; WebGPU in a
//! browser), behind the `wgpu` feature. Without the feature this crate holds only its error type,
//! so that the workspace builds without a GPU stack.
//!
//! Built so far: the device ([`Gpu::new`], the first adapter wgpu offers, a software one such as
//! Mesa's lavapipe included), the product every layer of the encoder is made of,
//! [`Gpu::linear`] (`x · wᵀ + b`, the candle `Linear` convention; [`Gpu::linear_relu`] with the
//! feed-forward's ReLU), the post-norm residual [`Gpu::add_layer_norm`] and multi-head
//! self-attention [`Gpu::attention`]: an encoder layer's operations, as WGSL compute shaders
//! tested against the same arithmetic in f64 on the machine's adapter. The prediction pass that
//! chains them (tokens, the layers, the head and the base curve) is still the CPU's.
//!
//! **Invariant:** no training, no candle; the caller's slices in, a `Vec<f32>` out.

#[cfg(feature = "wgpu")]
mod device;

#[cfg(feature = "wgpu")]
pub use device::Gpu;

/// What can go wrong on the GPU path.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No adapter: no GPU, or no driver for one (on Linux without a GPU, Mesa's lavapipe is
    /// Debian's `mesa-vulkan-drivers`).
    #[error("no GPU adapter ({0}); on Linux without a GPU, install Mesa's lavapipe (Debian: mesa-vulkan-drivers)")]
    NoAdapter(String),
    /// The adapter would not open a device, or the device failed while working.
    #[error("the GPU device: {0}")]
    Device(String),
    /// Operands whose sizes do not fit the product asked for.
    #[error("{0}")]
    Shape(String),
}
