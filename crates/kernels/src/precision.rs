//! The precision of the encoder's matrix products, chosen once per process.

use std::sync::atomic::{AtomicU8, Ordering};

/// The precision of the matrix products (every other operation stays in fp32, and training keeps
/// fp32 master weights and Adam moments).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// fp32 products (gemm): the reference, and the default.
    #[default]
    Fp32,
    /// bf16 inputs with fp32 accumulation on the CPU's matrix units (AMX), where it has them.
    Bf16,
}

impl Precision {
    /// The command-line name (`fp32`, `bf16`).
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

static PRECISION: AtomicU8 = AtomicU8::new(0);

/// Sets the precision of this process's matrix products and returns the one in effect: bf16 needs
/// AMX bf16 (CPUID, the OS's tile state and Linux's permission for it), and falls back to fp32
/// where it is missing.
pub fn set_precision(precision: Precision) -> Precision {
    let effective = match precision {
        Precision::Bf16 if crate::ops::amx::available() => Precision::Bf16,
        _ => Precision::Fp32,
    };
    PRECISION.store(effective as u8, Ordering::Relaxed);
    effective
}

/// The precision of this process's matrix products.
pub fn precision() -> Precision {
    if PRECISION.load(Ordering::Relaxed) == Precision::Bf16 as u8 {
        Precision::Bf16
    } else {
        Precision::Fp32
    }
}

/// Whether this machine can run the bf16 products (AMX bf16, permitted by the OS).
pub fn bf16_available() -> bool {
    crate::ops::amx::available()
}
