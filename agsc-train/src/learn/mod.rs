//! The learners of h/i-MADRL: IPPO and MAPPO with Beta (UAV) and masked categorical (UGV)
//! actors, GAE, i-EOI, CoPO / h-CoPO with the LCF meta-gradient, and the training loop that runs
//! them on the simulator ([`crate::sim`]). What each piece implements, and where it follows the
//! authors' code rather than the paper, is `docs/algorithms.md` (section numbers § below). What
//! a run leaves on disk (policy snapshots, the directory lock, loading a trained run) is
//! [`crate::run`].
//!
//! Training runs in f32 through one implementation of each piece, every one of them written by
//! hand on the CPU-independent kernels of [`kernels`]: the networks are the fused MLP banks of
//! [`mlp`] (forward and backward), their action distributions are [`dist`], the losses and
//! their gradients w.r.t. the network outputs are [`losses`], and [`optim`] steps them (Adam,
//! gradient clipping, L2). The same networks, distributions and losses written on dfdx autodiff
//! are test support (`oracle`), the gradient oracle every hand-derived gradient is checked
//! against (docs/algorithms.md §13).
//!
//! | module | contents (docs/algorithms.md section) |
//! |---|---|
//! | [`config`] | [`TrainConfig`](config::TrainConfig) with documented defaults, `--algo` presets (§0, §8) |
//! | [`train`] | the loop, one update, JSON-lines log, progress bar, `agsc train`, `agsc bench train` (§2, §5.1) |
//! | [`rollout`] | vectorised lock-step rollouts, seeded per-env sampling, the fragment buffer (§2, §4) |
//! | [`agent`] | one agent's update: GAE, A / A_CO, PPO epochs, critic bank, LCF meta-gradient; MAPPO's value normaliser (§5, §7, §14) |
//! | [`gae`] | GAE(γ, λ) over `[T, E]` fragments with done cuts; normalisation (§5.2, §5.3) |
//! | [`eoi`] | i-EOI classifier training and intrinsic reward (§6) |
//! | [`lcf`] | LCF parameterisation, A_CO, analytic meta-gradient of L3 (§7.2–§7.4) |
//! | [`mlp`] | the networks: fused, hand-differentiated MLP banks (1–4 hidden layers), their layers for export (§3, §13) |
//! | [`dist`] | Beta and masked categorical distributions in f64: parameters, log-probs, entropies, sampling probabilities (§4, §13) |
//! | [`losses`] | PPO surrogate, actor-loss gradients through the Beta / categorical, MSE, explained variance, EOI loss (§5.4, §6, §13) |
//! | [`optim`] | Adam (networks, LCFs, e-Divert), global-norm gradient clipping, L2 penalty (§5.4, §7.4) |
//! | [`special`] | lnΓ, ψ, ψ′, softplus, σ in f64 |
//! | [`kernels`] | CPU-independent matmul, sparse-layer, tanh and Adam kernels (AVX-512 / AVX2 / portable, same bits) |
//! | [`checkpoint`] | atomic, checksummed, resumable checkpoints (§11.A.10) |
//! | [`eval`] | deterministic + stochastic evaluation, replayable action files (§9) |
//! | `oracle` | test support (unit tests; feature `oracle` for other crates' tests): the networks, distributions and losses on dfdx autodiff, the gradient oracle (§13) |

pub mod agent;
pub mod checkpoint;
pub mod config;
pub mod dist;
pub mod eoi;
pub mod eval;
pub mod gae;
/// The CPU-independent training kernels (the `agsc-kernels` crate).
pub use agsc_kernels as kernels;
pub mod lcf;
pub mod losses;
pub mod mlp;
pub mod optim;
#[cfg(any(test, feature = "oracle"))]
pub mod oracle;
pub mod rollout;
pub mod special;
pub mod train;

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
