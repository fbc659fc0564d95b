//! Learner building blocks for h/i-MADRL (IPPO / MAPPO-style critics, i-EOI, CoPO / h-CoPO) on
//! dfdx 0.13, following `shared/spec/ALGORITHMS.md`. None of it needs the simulator.
//!
//! Everything runs in f32 on dfdx's [`Cpu`] device.
//!
//! | module | contents (ALGORITHMS.md section) |
//! |---|---|
//! | [`special`] | softplus, lnΓ, ψ as differentiable tensor ops (built from dfdx primitives) and f64 scalars (§13) |
//! | [`dist`] | Beta log-density / entropy / mean / sampling; masked categorical (§3.1, §4) |
//! | [`nets`] | runtime-shaped UAV actor, UGV actor, critic, EOI classifier; seeded init; export (§3) |
//! | [`optim`] | Adam on flat gradients (§0) |
//! | [`gae`] | GAE(γ, λ) over `[T, E]` fragments with done cuts; normalisation (§5.2, §5.3) |
//! | [`ppo`] | clipped surrogate, entropy bonus, critic loss + L2, grad-norm clipping, diagnostics (§5.4) |
//! | [`lcf`] | LCF parameterisation, A_CO, analytic meta-gradient of L3, scalar Adam (§7.2–§7.4) |
//! | [`bank`] | the training hot path: fused hand-differentiated MLP banks, flat Adam |
//! | [`kernels`] | CPU-independent matmul, sparse-layer, tanh and Adam kernels (AVX-512 / AVX2 / portable, same bits) |
//! | [`heads`] | losses on bank outputs (PPO surrogate, Beta / categorical, MSE, EOI) with analytic gradients |
//! | [`config`] | [`TrainConfig`](config::TrainConfig) with documented defaults, `--algo` presets |
//! | [`rollout`] | vectorised lock-step rollouts, seeded per-env sampling, the fragment buffer (§2, §4) |
//! | [`eoi`] | i-EOI classifier training and intrinsic reward (§6) |
//! | [`agent`] | one agent's update: GAE, A / A_CO, PPO epochs, critic bank, LCF meta-gradient (§5, §7) |
//! | [`train`] | the loop, one update, JSON-lines log, progress bar, `agsc train`, `agsc bench train` |
//! | [`checkpoint`] | atomic, checksummed, resumable checkpoints |
//! | [`policy`] | actor-only snapshots: the best training episode's and the final policy |
//! | [`eval`] | deterministic + stochastic evaluation, replayable action files (§9) |
//!
//! The dfdx networks of [`nets`] (with [`dist`], [`ppo`], [`optim`]) are the readable reference
//! implementation; the trainer runs the same functions through [`bank`] and [`heads`], whose
//! tests check every output and gradient against them.
//!
//! # Using dfdx here
//! * Parameters are plain runtime-shaped tensors (dfdx's `Linear` and optimisers want
//!   compile-time shapes). A training step traces the input batch with
//!   [`Network::alloc_grads`](nets::Network::alloc_grads), builds the loss, calls `backward`,
//!   reads the gradients into a reusable [`NetGrads`](nets::NetGrads), optionally clips, and
//!   steps [`NetAdam`](optim::NetAdam).
//! * A tensor used in several places is split with a private `fan` helper (tape on one use,
//!   `retaped` copies elsewhere; gradients meet through the tensor id). Never combine a tensor
//!   with itself in one binary op (`x * x` panics in backward): use `square()`.
//!
//! # Measured cost of the dfdx path (notes, not assertions)
//! `cargo test --release -p agsc-train learn::ppo::tests::timing -- --ignored --nocapture`,
//! `RAYON_NUM_THREADS=1`, one core of the 2-core dev machine (shared with other jobs, so the
//! minimum over 100 iterations is reported), default sizes (obs 316, width 150), one 64-sample
//! minibatch, forward + backward + gradient read-out + clip + Adam:
//!
//! | step | time |
//! |---|---|
//! | UAV Beta actor (log-prob + entropy of 2 Beta dims) | ≈ 0.87 ms |
//! | UGV categorical actor (10 actions) | ≈ 0.66 ms |
//! | critic (MSE + analytic L2) | ≈ 0.68 ms |
//! | UAV actor forward only, no tape | ≈ 0.20 ms |
//!
//! Where the time goes (critic step, µs): forward 190, backward 280, gradient read-out 18,
//! Adam 65, L2 20. The matmuls run at ≈ 80 GFLOP/s (the 64×316×150 product takes ≈ 85 µs);
//! the rest is elementwise work and per-op allocation. dfdx's `tanh` (libm, ≈ 11 ns/element)
//! was the largest single cost and is replaced by `2σ(2x) − 1`
//! ([`fast_tanh`](nets::fast_tanh)); the in-graph L2 penalty (≈ 115 µs) has the analytic
//! alternative [`ppo::add_l2_grad`]. The Beta terms (≈ 250 small lnΓ / ψ ops per pass) add
//! ≈ 0.2 ms to the UAV actor.
//!
//! Budget at these numbers (h-CoPO, per update and agent: 320 actor steps, 4 × 320 critic
//! steps, 160 LCF steps with 2 actor backward passes each): ≈ 1.4 s per UAV and ≈ 1.3 s per
//! UGV, ≈ 5.4 s per update for 2 + 2 agents, ≈ 44 min single-threaded for 489 updates
//! (1M transitions), ≈ 22 min with the agents spread over 2 cores, before rollouts and EOI.
//! The critics are ≈ 65 % of it, so fusing the 4 critics of an agent (one batched matmul per
//! layer) is the next lever toward the 20-minute target. That is what [`bank`] does (plus a
//! row-sparse first layer and hand-written backward passes); its measured throughput is in
//! `BENCHMARKS-train.md`.

pub mod agent;
pub mod bank;
pub mod checkpoint;
pub mod config;
pub mod dist;
pub mod eoi;
pub mod eval;
pub mod gae;
pub mod heads;
/// The CPU-independent training kernels (the `agsc-kernels` crate).
pub use agsc_kernels as kernels;
pub mod lcf;
pub mod nets;
pub mod optim;
pub mod policy;
pub mod ppo;
pub mod rollout;
pub mod rundir;
pub mod special;
pub mod train;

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
