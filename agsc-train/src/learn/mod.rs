//! Learner building blocks for h/i-MADRL (IPPO / MAPPO-style critics, i-EOI, CoPO / h-CoPO) on
//! dfdx 0.13, following `shared/spec/ALGORITHMS.md`.
//!
//! Everything runs in f32 on dfdx's [`Cpu`](dfdx::tensor::Cpu) device.

pub mod dist;
pub mod gae;
pub mod lcf;
pub mod nets;
pub mod optim;
pub mod ppo;
pub mod special;

use dfdx::tensor::{Cpu, NoneTape, Tensor};

/// The tensor type used throughout the learner: f32 on the CPU, with tape `T`
/// ([`NoneTape`] by default, `OwnedTape<f32, Cpu>` while recording gradients).
pub type Tn<S, T = NoneTape> = Tensor<S, f32, Cpu, T>;

/// Errors raised by the learner building blocks.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum LearnError {
    /// A row of an action mask has no valid entry.
    #[error("action mask row {row} has no valid action")]
    EmptyMask {
        /// Row (sample) index.
        row: usize,
    },
    /// An action was scored or requested that the mask forbids.
    #[error("action {action} of row {row} is masked out")]
    MaskedAction {
        /// Row (sample) index.
        row: usize,
        /// The offending action.
        action: usize,
    },
    /// An action index is not below the number of actions.
    #[error("action {action} of row {row} is out of range (n = {n})")]
    ActionOutOfRange {
        /// Row (sample) index.
        row: usize,
        /// The offending action.
        action: usize,
        /// Number of actions.
        n: usize,
    },
    /// A buffer does not have the length its shape implies.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// A distribution parameter is outside its domain.
    #[error("{what} = {value} is outside its domain")]
    Domain {
        /// Which parameter.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
}

/// Checks that a buffer has `expected` elements.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), LearnError> {
    if expected == got {
        Ok(())
    } else {
        Err(LearnError::Shape {
            what,
            expected,
            got,
        })
    }
}
