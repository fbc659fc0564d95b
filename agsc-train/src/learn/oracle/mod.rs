//! The gradient oracle: the networks, distributions and losses of the learners written a
//! second time on dfdx 0.13 autodiff, so that every hand-derived output and gradient of the
//! production path ([`mlp`](super::mlp), [`dist`](super::dist), [`losses`](super::losses)) is
//! checked against automatic differentiation (docs/algorithms.md §13). Test support only:
//! compiled for this crate's unit tests and, for integration tests in other crates, behind the
//! non-default cargo feature `oracle`; nothing in a training run or an export calls it.
//!
//! | module | contents |
//! |---|---|
//! | [`nets`] | the UAV Beta actor, UGV actor, critic and i-EOI classifier as dfdx layers (§3); flat gradient read-out |
//! | [`dist`] | Beta log-density, entropy and mean, masked categorical, as tensor ops (§4) |
//! | [`ppo`] | clipped surrogate with entropy bonus, critic loss with in-graph L2 (§5.4), batched policy evaluation |
//! | [`special`] | softplus, lnΓ and ψ as tensor ops built from dfdx primitives |
//!
//! # Conventions
//! * Parameters are plain runtime-shaped tensors (dfdx's `Linear` and optimisers want
//!   compile-time shapes), the layers of e-Divert's [`Dense`](crate::baselines::edivert::tensor::Dense).
//!   A gradient check traces the input batch with
//!   [`Network::alloc_grads`](nets::Network::alloc_grads), builds the loss, calls `backward` and
//!   reads the gradients into a [`NetGrads`](nets::NetGrads).
//! * A tensor used in several places is split with
//!   [`fan`](crate::baselines::edivert::tensor::fan) (tape on one use, `retaped` copies
//!   elsewhere). Never combine a tensor with itself in one binary op (`x * x` panics in
//!   backward): use `square()`.
//! * The dfdx path records a tape and allocates per op; at batch 64, obs 316 and width 150 that
//!   bookkeeping costs more than the matrix products, which is why training runs on the fused
//!   MLP instead.

pub mod dist;
pub mod nets;
pub mod ppo;
pub mod special;
