//! Learner building blocks for h/i-MADRL (IPPO / MAPPO-style critics, i-EOI, CoPO / h-CoPO) on
//! dfdx 0.13, following `shared/spec/ALGORITHMS.md`.
//!
//! Everything runs in f32 on dfdx's [`Cpu`](dfdx::tensor::Cpu) device.

pub mod special;

use dfdx::tensor::{Cpu, NoneTape, Tensor};

/// The tensor type used throughout the learner: f32 on the CPU, with tape `T`
/// ([`NoneTape`] by default, `OwnedTape<f32, Cpu>` while recording gradients).
pub type Tn<S, T = NoneTape> = Tensor<S, f32, Cpu, T>;
