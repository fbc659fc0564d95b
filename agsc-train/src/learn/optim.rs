//! The optimiser of every learner: Adam, global-norm gradient clipping and the L2 penalty on
//! weight matrices (docs/algorithms.md §3.1, §5.4, §7.4).
//!
//! One Adam rule serves all of them: the networks of h/i-MADRL ([`Adam<f32>`](Adam) over an
//! [`MlpBank`](super::mlp::MlpBank)'s flat parameters, on the SIMD kernel of
//! [`kernels::adam`]), the LCF angles ([`Adam<f64>`](Adam), one state per parameter), and
//! e-Divert (`baselines::edivert::nets::FlatAdam`, which keeps its own per-tensor state and
//! steps it with [`AdamStep::tensorflow`]). Per element, with the step constants of
//! [`AdamStep`]:
//!
//! ```text
//! m ← β₁·m + (1 − β₁)·g
//! v ← β₂·v + (1 − β₂)·g·g
//! p ← p − step·m / (√v / divisor + ε)
//! ```
//!
//! PyTorch's semantics (no weight decay) take `step = lr/(1 − β₁ᵗ)` and
//! `divisor = √(1 − β₂ᵗ)` ([`AdamStep::torch`]); TensorFlow's, as the authors' MADDPG code of
//! e-Divert uses, `step = lr·√(1 − β₂ᵗ)/(1 − β₁ᵗ)` and `divisor = 1` ([`AdamStep::tensorflow`]:
//! ε is added to the uncorrected √v). Adam is elementwise, so one state over the C fused
//! networks of a bank equals C separate optimisers stepped together.

use std::fmt::Debug;
use std::ops::{Add, Div, Mul, Range, Sub, SubAssign};

use serde::{Deserialize, Serialize};

use super::kernels;

/// A float type Adam runs in: `f32` (networks; the update is the SIMD kernel
/// [`kernels::adam`]) or `f64` (the LCF angles; the update is [`adam_rule`]).
pub trait Real:
    Copy
    + Debug
    + PartialEq
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + SubAssign
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// The default β₁, 0.9.
    const BETA1: Self;
    /// The default β₂, 0.999.
    const BETA2: Self;
    /// The default ε, 1e-8.
    const EPS: Self;
    /// `self^n`.
    fn powi(self, n: i32) -> Self;
    /// `√self`.
    fn sqrt(self) -> Self;
    /// [`adam_rule`] on slices of this type (the same arithmetic, vectorised where there is a
    /// kernel for it).
    fn adam_update(p: &mut [Self], g: &[Self], m: &mut [Self], v: &mut [Self], k: AdamStep<Self>);
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const BETA1: Self = 0.9;
    const BETA2: Self = 0.999;
    const EPS: Self = 1e-8;
    fn powi(self, n: i32) -> Self {
        f32::powi(self, n)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn adam_update(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: AdamStep<f32>) {
        kernels::adam(p, g, m, v, k.kernel_constants());
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const BETA1: Self = 0.9;
    const BETA2: Self = 0.999;
    const EPS: Self = 1e-8;
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn adam_update(p: &mut [f64], g: &[f64], m: &mut [f64], v: &mut [f64], k: AdamStep<f64>) {
        adam_rule(p, g, m, v, k);
    }
}

/// The constants of one Adam step (module docs for the rule).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamStep<F> {
    /// First-moment decay β₁.
    pub beta1: F,
    /// Second-moment decay β₂.
    pub beta2: F,
    /// Denominator ε.
    pub eps: F,
    /// Step size.
    pub step: F,
    /// Divisor of √v (the second moment's bias correction, or 1).
    pub divisor: F,
}

impl<F: Real> AdamStep<F> {
    /// PyTorch's step `t` (1-based): `step = lr/(1 − β₁ᵗ)`, `divisor = √(1 − β₂ᵗ)`.
    pub fn torch(lr: F, beta1: F, beta2: F, eps: F, t: i32) -> Self {
        Self {
            beta1,
            beta2,
            eps,
            step: lr / (F::ONE - beta1.powi(t)),
            divisor: (F::ONE - beta2.powi(t)).sqrt(),
        }
    }

    /// TensorFlow's step `t` (1-based): `step = lr·√(1 − β₂ᵗ)/(1 − β₁ᵗ)`, `divisor = 1`.
    pub fn tensorflow(lr: F, beta1: F, beta2: F, eps: F, t: i32) -> Self {
        Self {
            beta1,
            beta2,
            eps,
            step: lr * (F::ONE - beta2.powi(t)).sqrt() / (F::ONE - beta1.powi(t)),
            divisor: F::ONE,
        }
    }

    /// Applies the step to parameters `p` with gradient `g` and moments `m`, `v` (elementwise;
    /// the slices have one length).
    pub fn apply(self, p: &mut [F], g: &[F], m: &mut [F], v: &mut [F]) {
        F::adam_update(p, g, m, v, self);
    }

    /// `[β₁, β₂, ε, step, divisor]`, the constants of [`kernels::adam`].
    fn kernel_constants(self) -> [F; 5] {
        [self.beta1, self.beta2, self.eps, self.step, self.divisor]
    }
}

/// The Adam rule of the module docs, element by element: the definition that
/// [`kernels::adam`] vectorises for `f32` (a test checks the two agree bit for bit).
pub fn adam_rule<F: Real>(p: &mut [F], g: &[F], m: &mut [F], v: &mut [F], k: AdamStep<F>) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = k.beta1 * *m + (F::ONE - k.beta1) * g;
        *v = k.beta2 * *v + (F::ONE - k.beta2) * g * g;
        *p -= k.step * *m / (v.sqrt() / k.divisor + k.eps);
    }
}

/// Adam with PyTorch's semantics (no weight decay) over a flat parameter vector: one state per
/// [`MlpBank`](super::mlp::MlpBank) (`f32`), or per LCF parameter (`f64`, length 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Adam<F = f32> {
    /// Learning rate.
    pub lr: F,
    /// β₁.
    pub beta1: F,
    /// β₂.
    pub beta2: F,
    /// Denominator epsilon.
    pub eps: F,
    /// Steps taken.
    pub t: i32,
    m: Vec<F>,
    v: Vec<F>,
}

impl<F: Real> Adam<F> {
    /// Fresh state for `n` parameters (betas 0.9 / 0.999, eps 1e-8).
    pub fn new(n: usize, lr: F) -> Self {
        let zeros = vec![F::ZERO; n];
        Self::from_parts(lr, F::BETA1, F::BETA2, F::EPS, 0, zeros.clone(), zeros)
    }

    /// A state from its hyper-parameters, step count and moments (e.g. a stored layout).
    ///
    /// Panics if the moments differ in length.
    pub fn from_parts(lr: F, beta1: F, beta2: F, eps: F, t: i32, m: Vec<F>, v: Vec<F>) -> Self {
        assert_eq!(m.len(), v.len(), "adam moments");
        Self {
            lr,
            beta1,
            beta2,
            eps,
            t,
            m,
            v,
        }
    }

    /// The first and second moments.
    pub fn moments(&self) -> (&[F], &[F]) {
        (&self.m, &self.v)
    }

    /// Counts one more step and returns its constants.
    fn next_step(&mut self) -> AdamStep<F> {
        self.t += 1;
        AdamStep::torch(self.lr, self.beta1, self.beta2, self.eps, self.t)
    }

    /// One step `p ← p − lr·m̂ / (√v̂ + eps)`.
    ///
    /// Panics if the lengths differ from the state's.
    pub fn step(&mut self, params: &mut [F], grad: &[F]) {
        assert_eq!(params.len(), self.m.len(), "adam parameters");
        assert_eq!(grad.len(), self.m.len(), "adam gradient");
        let k = self.next_step();
        k.apply(params, grad, &mut self.m, &mut self.v);
    }
}

impl Adam<f32> {
    /// One step of [`Self::step`] on the gradient of `loss + l2·Σ_W ‖W‖²` over the weight
    /// blocks `weights` of `params` (sorted, disjoint; everything else, the biases, is not
    /// penalised), i.e. [`add_l2`] and the step fused in one pass.
    ///
    /// Panics if the lengths differ from the state's.
    pub fn step_with_l2(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        weights: &[Range<usize>],
        l2: f32,
    ) {
        self.step_l2(params, grad, weights, l2, &[]);
    }

    /// [`Self::step_with_l2`], and the global L2 norm of `other` (another network's gradient)
    /// computed in the shadow of the step: the value of [`grad_norm`]`(other)` bit for bit.
    /// The norm alone is a chain of dependent additions at the adder's latency; woven into the
    /// memory-bound step ([`kernels::adam_l2_sum_sq`]) it costs almost nothing.
    ///
    /// Panics if the lengths differ from the state's.
    pub fn step_with_l2_and_norm(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        weights: &[Range<usize>],
        l2: f32,
        other: &[f32],
    ) -> f64 {
        self.step_l2(params, grad, weights, l2, other)
    }

    /// The step of [`Self::step_with_l2`]; returns the global norm of `other`, whose sum of
    /// squares runs in order through the weight blocks, a share proportional to each.
    fn step_l2(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        weights: &[Range<usize>],
        l2: f32,
        other: &[f32],
    ) -> f64 {
        assert_eq!(params.len(), self.m.len(), "adam parameters");
        assert_eq!(grad.len(), self.m.len(), "adam gradient");
        let k = self.next_step().kernel_constants();
        let kl2 = [k[0], k[1], k[2], k[3], k[4], l2];
        let n = params.len();
        let total: usize = weights.iter().map(|r| r.len()).sum();
        let (mut start, mut covered, mut side) = (0, 0, 0);
        // −0 as `Iterator::sum` starts, so an empty `other` has `grad_norm`'s norm, −0, too.
        let mut sum_sq = -0.0;
        for (i, r) in weights
            .iter()
            .cloned()
            .chain(std::iter::once(n..n))
            .enumerate()
        {
            // The unpenalised block before this weight block, then the weight block.
            let (p, g) = (&mut params[start..r.start], &grad[start..r.start]);
            let (m, v) = (&mut self.m[start..r.start], &mut self.v[start..r.start]);
            kernels::adam(p, g, m, v, k);
            let (p, g) = (&mut params[r.clone()], &grad[r.clone()]);
            let (m, v) = (&mut self.m[r.clone()], &mut self.v[r.clone()]);
            if other.is_empty() {
                kernels::adam_l2(p, g, m, v, kl2);
            } else {
                covered += r.len();
                let end = if i == weights.len() {
                    other.len()
                } else {
                    other.len() * covered / total.max(1)
                };
                kernels::adam_l2_sum_sq(p, g, m, v, kl2, &other[side..end], &mut sum_sq);
                side = end;
            }
            start = r.end;
        }
        sum_sq.sqrt()
    }
}

/// Adds `2·l2·W` to the entries of `grad` in the weight blocks `weights` of `params` (the
/// gradient of `l2·Σ_W ‖W‖²`, biases excluded, docs/algorithms.md §5.4).
pub fn add_l2(params: &[f32], weights: &[Range<usize>], grad: &mut [f32], l2: f32) {
    for r in weights {
        for (g, &w) in grad[r.clone()].iter_mut().zip(&params[r.clone()]) {
            *g += 2.0 * l2 * w;
        }
    }
}

/// Global L2 norm of a flat gradient (f64 accumulation).
pub fn grad_norm(grad: &[f32]) -> f64 {
    grad.iter()
        .map(|&g| g as f64 * g as f64)
        .sum::<f64>()
        .sqrt()
}

/// Scales `grad` to global norm `max` if it is larger; returns the norm before clipping. Above
/// the limit the result has norm `max` (up to f32 rounding; unlike PyTorch's `clip_grad_norm_`
/// no 1e-6 is added to the denominator); at or below it, or for a non-finite norm, nothing
/// changes.
pub fn clip_norm(grad: &mut [f32], max: f64) -> f64 {
    let n = grad_norm(grad);
    clip_to(grad, n, max);
    n
}

/// The scaling of [`clip_norm`] for a gradient whose global norm `norm` is known (e.g. from
/// [`Adam::step_with_l2_and_norm`]).
pub fn clip_to(grad: &mut [f32], norm: f64, max: f64) {
    if norm > max && norm.is_finite() {
        let s = (max / norm) as f32;
        grad.iter_mut().for_each(|g| *g *= s);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The norm computed inside the step is `grad_norm`'s bit for bit, and the step is
    /// `step_with_l2`'s, for sides longer and shorter than the step and across block shares.
    #[test]
    fn step_with_norm_equals_the_separate_passes() {
        let val = |n: usize, seed: u32| -> Vec<f32> {
            (0..n)
                .map(|i| ((i as u32).wrapping_mul(2_654_435_761) ^ seed) as f32 / 4.0e9 - 0.5)
                .collect()
        };
        let n = 1000;
        let weights = [0..300, 310..900, 905..990];
        for side_len in [0, 1, 7, 333, 5000] {
            let side = val(side_len, 3);
            let (mut p1, g) = (val(n, 1), val(n, 2));
            let mut p2 = p1.clone();
            let (mut a1, mut a2) = (Adam::new(n, 1e-3), Adam::new(n, 1e-3));
            for _ in 0..2 {
                a1.step_with_l2(&mut p1, &g, &weights, 1e-3);
                let norm = a2.step_with_l2_and_norm(&mut p2, &g, &weights, 1e-3, &side);
                assert_eq!(
                    norm.to_bits(),
                    grad_norm(&side).to_bits(),
                    "side {side_len}"
                );
            }
            assert_eq!(p1, p2);
            assert_eq!(a1, a2);
        }
    }
    use crate::learn::losses::mse;
    use crate::learn::mlp::{BankScratch, Hidden, MlpBank};
    use crate::learn::oracle::nets::{
        critic, Activation, Batch, Dense, HeadNet, NetGrads, Network, Trunk,
    };
    use crate::learn::oracle::ppo::{critic_loss, value_mse};
    use dfdx::prelude::*;

    /// A 1-1-1-1 network's parameters `[w0, b0, w1, b1, w2, b2]` = `[1, 0, −2, 0.5, 3, 0]`,
    /// stepped with gradients `[x, −x, 0, 0, 2x, 0]`.
    #[test]
    fn two_adam_steps_match_hand_computation() {
        let mut p = vec![1.0f32, 0.0, -2.0, 0.5, 3.0, 0.0];
        let g = |x: f32| vec![x, -x, 0.0, 0.0, 2.0 * x, 0.0];
        let mut opt = Adam::new(p.len(), 0.01);
        opt.step(&mut p, &g(1.0));
        // Step 1: m̂ = g, v̂ = g², so every parameter with g ≠ 0 moves by −lr·sign(g).
        assert!((p[0] - 0.99).abs() < 1e-7);
        assert!((p[1] - 0.01).abs() < 1e-7);
        assert_eq!(p[2], -2.0);
        assert!((p[4] - 2.99).abs() < 1e-6);
        opt.step(&mut p, &g(0.5));
        // Step 2 for w0 (g = 1 then 0.5): m = 0.14, v = 0.001249,
        // m̂ = 0.14/0.19 = 0.7368421, v̂ = 0.001249/0.001999 = 0.6248124, √v̂ = 0.7904507,
        // step = 0.01·0.7368421/0.7904507 = 0.00932180.
        assert!((p[0] - (0.99 - 0.009_321_8)).abs() < 1e-6, "{}", p[0]);
        assert!((p[1] - (0.01 + 0.009_321_8)).abs() < 1e-6);
        assert_eq!(opt.t, 2);
    }

    /// g = 1 then 0.5 with lr 0.01: step 1 moves by exactly lr·g/(|g| + 1e-8); step 2 by
    /// 0.01·(0.14/0.19)/√(0.001249/0.001999) = 0.0093218 (same numbers as the network Adam).
    #[test]
    fn scalar_adam_matches_hand_computation() {
        let mut a = Adam::<f64>::new(1, 0.01);
        let mut p = [1.0];
        a.step(&mut p, &[1.0]);
        assert!((p[0] - (1.0 - 0.01 / (1.0 + 1e-8))).abs() < 1e-12);
        a.step(&mut p, &[0.5]);
        assert!((p[0] - (0.99 - 0.009_321_8)).abs() < 1e-7, "{}", p[0]);
    }

    #[test]
    fn adam_descends_a_regression_loss() {
        let mut net = MlpBank::new(1, 3, 8, 1, Hidden::Tanh, 5);
        let mut opt = Adam::new(net.num_params(), 1e-2);
        let x = [0.1f32, 0.2, 0.3, -0.5, 0.4, 0.0];
        let y = [1.0f32, -1.0];
        let mut s = BankScratch::default();
        let (mut dy, mut grad) = (vec![0.0; 2], vec![0.0; net.num_params()]);
        let loss_of = |net: &MlpBank, s: &mut BankScratch, dy: &mut [f32]| {
            net.forward(&x, 2, s);
            mse(&s.y, &y, dy)
        };
        let first = loss_of(&net, &mut s, &mut dy);
        for _ in 0..200 {
            loss_of(&net, &mut s, &mut dy);
            net.backward(&x, &dy, &mut s, &mut grad);
            opt.step(&mut net.params, &grad);
        }
        let last = loss_of(&net, &mut s, &mut dy);
        assert!(last < 0.01 * first, "{first} → {last}");
    }

    #[test]
    fn fused_l2_step_equals_add_l2_then_step() {
        let mut a = MlpBank::new(2, 5, 4, 3, Hidden::Tanh, 3);
        let mut b = a.clone();
        let w = a.weight_ranges();
        let g: Vec<f32> = (0..a.num_params())
            .map(|i| ((i * 13 % 7) as f32 - 3.0) * 0.1)
            .collect();
        let (mut oa, mut ob) = (
            Adam::new(a.num_params(), 0.01),
            Adam::new(b.num_params(), 0.01),
        );
        for _ in 0..3 {
            let mut g2 = g.clone();
            add_l2(&a.params, &w, &mut g2, 0.05);
            oa.step(&mut a.params, &g2);
            ob.step_with_l2(&mut b.params, &g, &w, 0.05);
        }
        assert_eq!(a.params, b.params);
        assert_eq!(oa, ob);
    }

    #[test]
    fn adam_l2_and_clip() {
        let bank = MlpBank::new(2, 3, 4, 1, Hidden::Tanh, 1);
        let n = bank.num_params();
        assert_eq!(n, 3 * 8 + 8 + 2 * 16 + 8 + 2 * 4 + 2);
        let mut g = vec![0.0; n];
        add_l2(&bank.params, &bank.weight_ranges(), &mut g, 0.5);
        for r in bank.weight_ranges() {
            for i in r {
                assert_eq!(g[i], bank.params[i]);
            }
        }
        assert!(
            g[3 * 8..3 * 8 + 8].iter().all(|&v| v == 0.0),
            "biases untouched"
        );
        let mut v = vec![3.0f32, 4.0];
        assert_eq!(clip_norm(&mut v, 1.0), 5.0);
        assert!((v[0] - 0.6).abs() < 1e-6 && (v[1] - 0.8).abs() < 1e-6);
        // First Adam step moves every parameter by lr against the gradient sign.
        let mut p = vec![1.0f32, 1.0];
        let mut opt = Adam::new(2, 0.01);
        opt.step(&mut p, &[2.0, -0.5]);
        assert!((p[0] - 0.99).abs() < 1e-6 && (p[1] - 1.01).abs() < 1e-6);
    }

    #[test]
    fn grad_clipping_scales_to_exactly_the_limit() {
        let mut g = vec![30.0f32, 0.0, -40.0, 0.0, 0.0];
        let before = clip_norm(&mut g, 40.0);
        assert!((before - 50.0).abs() < 1e-9);
        assert!((grad_norm(&g) - 40.0).abs() < 1e-5, "{}", grad_norm(&g));
        assert_eq!(g, [24.0, 0.0, -32.0, 0.0, 0.0]);
        let mut small = vec![3.0f32, 4.0];
        assert!((clip_norm(&mut small, 40.0) - 5.0).abs() < 1e-9);
        assert_eq!(small, [3.0, 4.0]);
        // A real network gradient far above the limit lands on 40.
        let net = MlpBank::new(1, 8, 16, 1, Hidden::Tanh, 3);
        let x = vec![1.0f32; 16];
        let mut s = BankScratch::default();
        net.forward(&x, 2, &mut s);
        let mut g = vec![0.0; net.num_params()];
        net.backward(&x, &[1e4, 1e4], &mut s, &mut g);
        assert!(clip_norm(&mut g, 40.0) > 40.0);
        assert!((grad_norm(&g) / 40.0 - 1.0).abs() < 1e-6);
    }

    /// The flat gradient, in bank layout, of dfdx gradients of a critic.
    fn bank_layout(bank: &MlpBank, g: &NetGrads) -> Vec<f32> {
        let dev = Cpu::default();
        let layer = |(w, b): &(Vec<f32>, Vec<f32>)| {
            Dense::from_row_major(&dev, w.len() / b.len(), b.len(), w, b).unwrap()
        };
        let as_net = HeadNet {
            trunk: Trunk {
                l0: layer(&g.layers[0]),
                l1: layer(&g.layers[1]),
                activation: Activation::Tanh,
            },
            head: layer(&g.layers[2]),
        };
        let mut out = bank.clone();
        out.import_headnet(0, &as_net).unwrap();
        out.params
    }

    /// The fused L2 penalty's gradient ([`add_l2`] on the bank layout) plus the dfdx MSE equals
    /// dfdx autodiff through the in-graph penalty of `critic_loss`.
    #[test]
    fn analytic_l2_path_equals_in_graph_critic_loss() {
        let dev = Cpu::default();
        let net = critic(&dev, 6, 5, 4);
        let mut bank = MlpBank::new(1, 6, 5, 1, Hidden::Tanh, 0);
        bank.import_headnet(0, &net).unwrap();
        let w = bank.weight_ranges();
        let x: Batch =
            dev.tensor_from_vec((0..18).map(|i| (i as f32 * 0.37).sin()).collect(), (3, 6));
        let r = dev.tensor_from_vec(vec![0.5, -1.0, 2.0], (3,));
        let full = critic_loss(net.forward_flat(x.trace(net.alloc_grads())), &r, &net, 0.01);
        let full_v = full.array() as f64;
        let g_full = bank_layout(&bank, &NetGrads::collect(&net, &full.backward()));
        let mse = value_mse(net.forward_flat(x.trace(net.alloc_grads())), &r);
        let mse_v = mse.array() as f64;
        let g_mse = bank_layout(&bank, &NetGrads::collect(&net, &mse.backward()));
        let mut g = g_mse.clone();
        add_l2(&bank.params, &w, &mut g, 0.01);
        let penalty: f64 = w
            .iter()
            .flat_map(|r| &bank.params[r.clone()])
            .map(|&v| 0.01 * v as f64 * v as f64)
            .sum();
        assert!((mse_v + penalty - full_v).abs() < 1e-5);
        for (a, b) in g.iter().zip(&g_full) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
        // The penalty touches weights only: bias gradients are the plain MSE ones.
        let mut g0 = g.clone();
        add_l2(&bank.params, &w, &mut g0, -0.01);
        let head_w = w.last().unwrap().clone();
        let head_b = head_w.end..bank.num_params();
        assert_eq!(g0[head_b.clone()], g[head_b]);
        assert_ne!(g0[head_w.clone()], g[head_w]);
    }

    /// [`adam_rule`] is what the f32 kernel computes, bit for bit, in both placements of ε.
    #[test]
    fn adam_rule_is_the_kernel() {
        let n = 37;
        let g: Vec<f32> = (0..n)
            .map(|i| ((i * 7919 % 23) as f32 - 11.0) * 0.013)
            .collect();
        for t in [1, 2, 10, 1000] {
            for k in [
                AdamStep::torch(3e-4, 0.9, 0.999, 1e-8, t),
                AdamStep::tensorflow(5e-4, 0.9, 0.999, 1e-8, t),
            ] {
                let p0: Vec<f32> = (0..n).map(|i| (i as f32 * 0.31).sin()).collect();
                let m0: Vec<f32> = (0..n).map(|i| (i as f32 * 0.17).cos() * 1e-3).collect();
                let v0: Vec<f32> = (0..n)
                    .map(|i| (i as f32 * 0.11).sin().abs() * 1e-5)
                    .collect();
                let (mut p1, mut m1, mut v1) = (p0.clone(), m0.clone(), v0.clone());
                let (mut p2, mut m2, mut v2) = (p0, m0, v0);
                adam_rule(&mut p1, &g, &mut m1, &mut v1, k);
                k.apply(&mut p2, &g, &mut m2, &mut v2);
                assert_eq!((p1, m1, v1), (p2, m2, v2), "t = {t}");
            }
        }
    }

    /// TensorFlow's placement is e-Divert's Adam as it was written before it shared this
    /// rule: `lr_t·m/(√v + ε)` with `lr_t = lr·√(1−β₂ᵗ)/(1−β₁ᵗ)`.
    #[test]
    fn tensorflow_step_is_edivert_adam() {
        const B1: f32 = 0.9;
        const B2: f32 = 0.999;
        const EPS: f32 = 1e-8;
        let lr = 5e-4f32;
        let (mut p1, mut m1, mut v1) = (vec![0.3f32, -1.2, 2.0], vec![0.0; 3], vec![0.0; 3]);
        let (mut p2, mut m2, mut v2) = (p1.clone(), m1.clone(), v1.clone());
        for t in 1..=50 {
            let g: Vec<f32> = (0..3).map(|i| ((t * 3 + i) as f32 * 0.7).sin()).collect();
            let lr_t = lr * (1.0 - B2.powi(t)).sqrt() / (1.0 - B1.powi(t));
            for (((p, &g), m), v) in p1.iter_mut().zip(&g).zip(&mut m1).zip(&mut v1) {
                *m = B1 * *m + (1.0 - B1) * g;
                *v = B2 * *v + (1.0 - B2) * g * g;
                *p -= lr_t * *m / (v.sqrt() + EPS);
            }
            AdamStep::tensorflow(lr, B1, B2, EPS, t).apply(&mut p2, &g, &mut m2, &mut v2);
        }
        assert_eq!((p1, m1, v1), (p2, m2, v2));
    }
}
