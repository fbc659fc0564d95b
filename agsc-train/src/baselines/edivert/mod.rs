//! Building blocks of the e-Divert baseline (Liu et al., IEEE TMC 2021: MADDPG with an LSTM
//! encoder, prioritized replay and n-step returns). **Not a trainer yet**: `agsc train --algo
//! e-divert` does not exist; these are the pieces it will be made of, each tested on its own.
//!
//! * [`replay`] — sum tree and prioritized replay (α = 0.5, new transitions at max priority,
//!   `|δ| + ε` after each update).
//! * [`nstep`] — n-step returns (n = 5) that never cross an episode end, with terminal and
//!   time-limit cuts.
//! * [`lstm`] — the layer-normalised LSTM cell on dfdx autodiff, gradient-checked.

pub mod lstm;
pub mod nstep;
pub mod replay;
