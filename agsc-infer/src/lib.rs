//! Onboard policy runtime for agsc vehicles.
//!
//! `agsc-infer` turns a policy blob (see [`agsc_core::blob`] and `docs/policy-format.md`) into
//! actions without an allocator and without copying the weights:
//!
//! * [`Policy::from_bytes`] decodes and validates the blob (magic, version, CRC, every dimension),
//!   borrowing the weights in place. It never panics.
//! * [`Scratch`] holds the activations; its capacity is a const generic so it can live on the
//!   stack or in a `static`. [`Scratch::for_policy`] checks it against [`Policy::required_width`].
//! * [`Policy::act`] runs the actor ([`mlp`]: f32 or int8 dense layers, tanh / ReLU) and the head's
//!   deterministic rule: for a UAV the heading's circular mean (or Beta mean, per blob head) and
//!   the speed's Beta mean `α/(α+β)`, for a UGV the masked argmax of the logits.
//! * [`Policy::sample`] draws the action from the same distributions instead, with a seeded
//!   per-vehicle stream ([`sample`]; the same bits on every target), so a vehicle can fly the
//!   trained distribution reproducibly. [`ActionRule`] picks one of the two.
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use agsc_infer::{host::BlobSpec, Action, Policy, Scratch};
//! use agsc_core::blob::{AgentKind, Precision};
//!
//! // On the host: a synthetic 316 → 150 → 150 → (2 + 2) UAV actor, quantised to int8.
//! let bytes = BlobSpec::example(AgentKind::Uav, 7).encode(Precision::Int8)?;
//!
//! // On the vehicle: borrow the blob, keep the scratch buffers wherever suits.
//! let policy = Policy::from_bytes(&bytes)?;
//! let mut scratch = Scratch::<316>::for_policy(&policy)?;
//! let obs = [0.25f32; 316];
//! match policy.act(&obs, &[], &mut scratch)? {
//!     Action::Uav { heading, speed } => assert!((0.0..=1.0).contains(&heading) && speed <= 1.0),
//!     Action::Ugv { .. } => unreachable!(),
//! }
//! # Ok(())
//! # }
//! ```
//!
//! Decoding checks a CRC over the whole blob (byte-wise table: ≈ 6 instructions per byte on a
//! Cortex-M4, so ≈ 0.4M instructions for a 74 KB int8 blob, ≈ 3M for a 284 KB f32 one): do it once
//! at start-up and keep the [`Policy`].
//!
//! # Non-finite observations
//!
//! [`Policy::act`] rejects an observation that contains NaN or ±∞ with
//! [`InferError::NonFiniteObservation`] instead of producing an arbitrary action, so the caller
//! can fall back to its safe action (hover / stay). Likewise a non-finite head output (only
//! possible through `f32` overflow with extreme weights) is [`InferError::NonFiniteOutput`].
//!
//! # Features
//!
//! None is on by default; a vehicle build needs at most `embedded`, and the crate is then
//! `no_std` and alloc-free.
//!
//! * `host`: the `host` module — helpers that build blobs from plain `f32` weights, int8
//!   quantisation. Pulls in std (not MAVLink); for build scripts and host tools that only make
//!   blobs.
//! * `test-support`: `host` plus synthetic content for tests, benchmarks and examples — a seeded
//!   generator, randomly initialised actors, `host::BlobSpec::example` (used below).
//! * `std`: `host` plus the onboard agent on std (mavlink's std reader / writer, the UDP and TCP
//!   companion mode).
//! * `embedded`: the onboard agent on `no_std`, over mavlink's allocation-free `embedded` reader
//!   and `embedded-io`. It cannot be combined with `std` (mavlink's readers exclude each other;
//!   the build refuses the combination).

#![cfg_attr(not(any(test, feature = "std", feature = "host")), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

use core::fmt;

pub use agsc_core::blob::{AgentKind, BlobError, Precision};
use agsc_core::blob::{Head, Layer, PolicyBlob, Weights};

#[cfg(all(feature = "std", feature = "embedded"))]
compile_error!(
    "features `std` and `embedded` cannot be enabled together (mavlink's readers exclude each other)"
);

#[cfg(any(feature = "std", feature = "embedded"))]
pub mod agent;
#[cfg(feature = "host")]
pub mod host;
pub mod mlp;
pub mod sample;

pub use sample::ActionRule;

/// A deterministic action, before conversion to a vehicle command (`agsc-core`'s action codec).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    /// UAV action, both components in `[0, 1]`: heading angle `heading·2π`, speed `speed·v_max`.
    Uav {
        /// Normalised heading (Beta mean of action component 0).
        heading: f32,
        /// Normalised speed (Beta mean of action component 1).
        speed: f32,
    },
    /// UGV action: index into the current road-grid node's candidate list (0 = stay).
    Ugv {
        /// Chosen candidate.
        choice: u8,
    },
}

/// Why [`Policy::act`] produced no action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum InferError {
    /// `obs.len()` differs from the policy's `obs_dim`.
    ObsLength {
        /// `obs_dim`.
        expected: usize,
        /// `obs.len()`.
        found: usize,
    },
    /// `mask.len()` differs from the number of UGV actions (or is not 0 for a UAV policy).
    MaskLength {
        /// Required mask length.
        expected: usize,
        /// `mask.len()`.
        found: usize,
    },
    /// `obs[index]` is NaN or infinite.
    NonFiniteObservation {
        /// First offending index.
        index: usize,
    },
    /// The scratch capacity is below [`Policy::required_width`].
    ScratchTooSmall {
        /// Required capacity.
        required: usize,
        /// Capacity of the scratch.
        capacity: usize,
    },
    /// A head output was not finite (arithmetic overflow).
    NonFiniteOutput,
}

impl fmt::Display for InferError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InferError::ObsLength { expected, found } => {
                write!(
                    f,
                    "observation has {found} values, policy expects {expected}"
                )
            }
            InferError::MaskLength { expected, found } => {
                write!(
                    f,
                    "action mask has {found} entries, policy expects {expected}"
                )
            }
            InferError::NonFiniteObservation { index } => {
                write!(f, "observation value {index} is not finite")
            }
            InferError::ScratchTooSmall { required, capacity } => write!(
                f,
                "scratch capacity {capacity} below the policy's widest layer {required}"
            ),
            InferError::NonFiniteOutput => f.write_str("policy output is not finite"),
        }
    }
}

impl core::error::Error for InferError {}

/// Caller-owned activation buffers with capacity `W` (values per buffer).
///
/// Two `f32` ping-pong buffers and one `i16` buffer for the quantised inputs of int8 layers
/// ([`mlp::QInput`]): `W·10` bytes in all (3,160 B for `W = 316`). `W` must be at least
/// [`Policy::required_width`] — 316 for the default 2 + 2 agent, 100 PoI actors.
// `repr(C)`: `q` follows the two `f32` arrays, so it is 4-byte aligned, as the Arm `smlad`
// kernels' `ldrd` loads need (they fall back to portable code otherwise).
#[derive(Clone, Debug)]
#[repr(C)]
pub struct Scratch<const W: usize> {
    a: [f32; W],
    b: [f32; W],
    q: [i16; W],
}

impl<const W: usize> Scratch<W> {
    /// Zeroed buffers (usable in a `static`).
    pub const fn new() -> Self {
        Scratch {
            a: [0.0; W],
            b: [0.0; W],
            q: [0; W],
        }
    }

    /// Capacity per buffer.
    pub const fn capacity(&self) -> usize {
        W
    }

    /// Zeroed buffers, or [`InferError::ScratchTooSmall`] if `W` cannot hold `policy`.
    pub fn for_policy(policy: &Policy<'_>) -> Result<Self, InferError> {
        policy.check_scratch::<W>()?;
        Ok(Self::new())
    }
}

impl<const W: usize> Default for Scratch<W> {
    fn default() -> Self {
        Self::new()
    }
}

/// A validated policy borrowing its weights from the blob bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy<'a> {
    blob: PolicyBlob<'a>,
    width: usize,
}

impl<'a> Policy<'a> {
    /// Decodes and validates a blob ([`PolicyBlob::from_bytes`]); zero-copy, never panics.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        Self::from_blob(PolicyBlob::from_bytes(bytes)?)
    }

    /// Wraps an already decoded blob after validating it.
    pub fn from_blob(blob: PolicyBlob<'a>) -> Result<Self, BlobError> {
        blob.validate()?;
        let mut width = usize::from(blob.dims.obs_dim);
        for layer in blob.actor.layers() {
            width = width.max(layer.in_len()).max(layer.out_len());
        }
        if let Some((action_dim, ..)) = blob.actor.head.beta() {
            width = width.max(2 * usize::from(action_dim));
        }
        Ok(Policy { blob, width })
    }

    /// The decoded blob (scenario, dims, frame, PoIs, road grid, layers).
    pub fn blob(&self) -> &PolicyBlob<'a> {
        &self.blob
    }

    /// Vehicle kind of the agent.
    pub fn kind(&self) -> AgentKind {
        self.blob.agent.kind
    }

    /// Required observation length.
    pub fn obs_dim(&self) -> usize {
        usize::from(self.blob.dims.obs_dim)
    }

    /// Required mask length: the number of UGV actions, 0 for a UAV.
    pub fn mask_len(&self) -> usize {
        match self.blob.actor.head {
            Head::BetaMean { .. } | Head::BetaCircularMean { .. } => 0,
            Head::MaskedArgmax { n, .. } => usize::from(n),
        }
    }

    /// Number of raw head outputs ([`Policy::head_outputs`]).
    pub fn head_len(&self) -> usize {
        match self.blob.actor.head {
            Head::BetaMean { action_dim, .. } | Head::BetaCircularMean { action_dim, .. } => {
                2 * usize::from(action_dim)
            }
            Head::MaskedArgmax { n, .. } => usize::from(n),
        }
    }

    /// Smallest [`Scratch`] capacity that can run this policy: the widest of `obs_dim`, every
    /// layer's input and output, and the concatenated α/β outputs.
    pub fn required_width(&self) -> usize {
        self.width
    }

    /// Numeric format of the layers, `None` if mixed.
    pub fn precision(&self) -> Option<Precision> {
        self.blob.precision()
    }

    fn check_scratch<const W: usize>(&self) -> Result<(), InferError> {
        if W < self.width {
            return Err(InferError::ScratchTooSmall {
                required: self.width,
                capacity: W,
            });
        }
        Ok(())
    }

    /// Runs the network and returns the raw head outputs: `[h_α(0..d), h_β(0..d)]` (before
    /// softplus) for a UAV, the `n` logits for a UGV. The slice lives in `scratch`.
    pub fn head_outputs<'s, const W: usize>(
        &self,
        obs: &[f32],
        scratch: &'s mut Scratch<W>,
    ) -> Result<&'s [f32], InferError> {
        self.check_scratch::<W>()?;
        if obs.len() != self.obs_dim() {
            return Err(InferError::ObsLength {
                expected: self.obs_dim(),
                found: obs.len(),
            });
        }
        if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
            return Err(InferError::NonFiniteObservation { index });
        }
        let Scratch { a, b, q } = scratch;
        let (mut cur, mut next): (&mut [f32], &mut [f32]) = (&mut a[..], &mut b[..]);
        let mut width = obs.len();
        let mut from_obs = true;
        for layer in &self.blob.actor.trunk {
            let input: &[f32] = if from_obs { obs } else { &cur[..width] };
            let out = layer.out_len();
            run_layer(layer, input, q, &mut next[..out]);
            core::mem::swap(&mut cur, &mut next);
            from_obs = false;
            width = out;
        }
        let hidden: &[f32] = if from_obs { obs } else { &cur[..width] };
        let len = match &self.blob.actor.head {
            Head::BetaMean {
                action_dim,
                alpha,
                beta,
            }
            | Head::BetaCircularMean {
                action_dim,
                alpha,
                beta,
            } => {
                let d = usize::from(*action_dim);
                let (ya, rest) = next.split_at_mut(d);
                let yb = &mut rest[..d];
                match (alpha.weights, beta.weights) {
                    // Both heads read `hidden`: quantise it once.
                    (
                        Weights::Int8 {
                            weights: wa,
                            scales: sa,
                            bias: ba,
                        },
                        Weights::Int8 {
                            weights: wb,
                            scales: sb,
                            bias: bb,
                        },
                    ) => {
                        let input = mlp::quantize_input(hidden, q);
                        mlp::dense_i8_quantized(wa, sa, ba, &input, ya);
                        mlp::dense_i8_quantized(wb, sb, bb, &input, yb);
                        mlp::activate_fast(alpha.activation, ya);
                        mlp::activate_fast(beta.activation, yb);
                    }
                    _ => {
                        run_layer(alpha, hidden, q, ya);
                        run_layer(beta, hidden, q, yb);
                    }
                }
                2 * d
            }
            Head::MaskedArgmax { n, logits } => {
                let n = usize::from(*n);
                run_layer(logits, hidden, q, &mut next[..n]);
                n
            }
        };
        Ok(&next[..len])
    }

    /// The mask-length check shared by [`Policy::act`] and [`Policy::sample`], then
    /// [`Policy::head_outputs`].
    fn checked_outputs<'s, const W: usize>(
        &self,
        obs: &[f32],
        mask: &[bool],
        scratch: &'s mut Scratch<W>,
    ) -> Result<&'s [f32], InferError> {
        if mask.len() != self.mask_len() {
            return Err(InferError::MaskLength {
                expected: self.mask_len(),
                found: mask.len(),
            });
        }
        self.head_outputs(obs, scratch)
    }

    /// Computes the deterministic action for `obs`.
    ///
    /// * `obs`: `obs_dim` finite values, built by `agsc-core`'s observation builder.
    /// * `mask`: UGV: `n` entries, `true` = candidate reachable (see
    ///   [`agsc_core::blob::RoadGrid::fill_mask`]); UAV: empty.
    ///
    /// UAV: `speed` is the Beta mean `α/(α+β)` of action component 1; `heading` (component 0)
    /// is its Beta mean too for a [`Head::BetaMean`] blob and its circular mean
    /// ([`mlp::beta_circular_mean`]) for a [`Head::BetaCircularMean`] blob (what `agsc export`
    /// writes since blob version 3).
    /// UGV: the argmax of the logits over unmasked candidates, ties to the lowest index, and
    /// `choice = 0` (stay) when every candidate is masked.
    pub fn act<const W: usize>(
        &self,
        obs: &[f32],
        mask: &[bool],
        scratch: &mut Scratch<W>,
    ) -> Result<Action, InferError> {
        let out = self.checked_outputs(obs, mask, scratch)?;
        match self.blob.actor.head {
            Head::BetaMean { action_dim, .. } | Head::BetaCircularMean { action_dim, .. } => {
                let d = usize::from(action_dim);
                let (ha, hb) = out.split_at(d);
                let mean = |k: usize| mlp::beta_mean(ha[k], hb[k]);
                let heading = match self.blob.actor.head {
                    Head::BetaCircularMean { .. } => mlp::beta_circular_mean(ha[0], hb[0]),
                    _ => mean(0),
                };
                let speed = mean(1);
                if !heading.is_finite() || !speed.is_finite() {
                    return Err(InferError::NonFiniteOutput);
                }
                Ok(Action::Uav { heading, speed })
            }
            Head::MaskedArgmax { .. } => ugv_action(mlp::masked_argmax(out, mask)),
        }
    }

    /// Draws an action from the policy's distributions ([`sample`]): UAV — heading and speed
    /// from their Betas (heading first); UGV — a masked-softmax candidate, `choice = 0` (stay)
    /// when every candidate is masked. `rng` advances only when an action is returned.
    /// Arguments and errors as [`Policy::act`].
    pub fn sample<R: rand_core::RngCore, const W: usize>(
        &self,
        obs: &[f32],
        mask: &[bool],
        scratch: &mut Scratch<W>,
        rng: &mut R,
    ) -> Result<Action, InferError> {
        let out = self.checked_outputs(obs, mask, scratch)?;
        match self.blob.actor.head {
            Head::BetaMean { action_dim, .. } | Head::BetaCircularMean { action_dim, .. } => {
                let d = usize::from(action_dim);
                let (ha, hb) = out.split_at(d);
                if ha[..2].iter().chain(&hb[..2]).any(|v| !v.is_finite()) {
                    return Err(InferError::NonFiniteOutput);
                }
                let mut draw = |k: usize| {
                    sample::beta_from_head(ha[k], hb[k], rng).ok_or(InferError::NonFiniteOutput)
                };
                let heading = draw(0)?;
                let speed = draw(1)?;
                Ok(Action::Uav { heading, speed })
            }
            Head::MaskedArgmax { .. } => ugv_action(sample::masked_categorical(out, mask, rng)),
        }
    }

    /// [`Policy::act`] when `rng` is `None`, [`Policy::sample`] with it otherwise.
    pub fn decide<R: rand_core::RngCore, const W: usize>(
        &self,
        obs: &[f32],
        mask: &[bool],
        scratch: &mut Scratch<W>,
        rng: Option<&mut R>,
    ) -> Result<Action, InferError> {
        match rng {
            Some(r) => self.sample(obs, mask, scratch, r),
            None => self.act(obs, mask, scratch),
        }
    }
}

/// A UGV action from a chosen candidate index (`None`: a non-finite logit).
fn ugv_action(choice: Option<usize>) -> Result<Action, InferError> {
    let choice = choice.ok_or(InferError::NonFiniteOutput)?;
    Ok(Action::Ugv {
        choice: u8::try_from(choice).map_err(|_| InferError::NonFiniteOutput)?,
    })
}

/// One dense layer plus activation; `y.len()` is the layer's output width. f32 layers use
/// `libm::tanhf` (they match the trainer to ≤ 1e-5), int8 layers [`mlp::tanh_fast`].
fn run_layer(layer: &Layer<'_>, x: &[f32], q: &mut [i16], y: &mut [f32]) {
    match layer.weights {
        Weights::F32 { weights, bias } => {
            mlp::dense_f32(weights, bias, x, y);
            mlp::activate(layer.activation, y);
        }
        Weights::Int8 {
            weights,
            scales,
            bias,
        } => {
            mlp::dense_i8(weights, scales, bias, x, q, y);
            mlp::activate_fast(layer.activation, y);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Scratch;

    #[test]
    fn scratch_quantised_inputs_are_word_aligned() {
        // The Arm `smlad` kernels load input pairs with `ldrd`, which needs 4-byte alignment.
        assert_eq!(core::mem::offset_of!(Scratch<316>, q) % 4, 0);
        assert_eq!(core::mem::offset_of!(Scratch<17>, q) % 4, 0);
        assert_eq!(core::mem::align_of::<Scratch<1>>() % 4, 0);
        assert_eq!(core::mem::size_of::<Scratch<316>>(), 316 * 10);
        let s = Scratch::<5>::new();
        assert_eq!(s.q.as_ptr() as usize % 4, 0);
    }
}
