//! The action distributions of docs/algorithms.md §3.1, §4 as differentiable dfdx tensor ops,
//! for the gradient oracle (the learners' `f64` versions are [`crate::learn::dist`]): the Beta
//! policy of the UAVs and the masked categorical policy of the UGVs.
//!
//! # Beta
//! Parameters `α = softplus(h_α) + 1`, `β = softplus(h_β) + 1` ([`beta_params`]), so α, β ≥ 1 and
//! the lnΓ / ψ tensor ops of [`special`](super::special) are inside their tested domain.
//! Samples are drawn outside the graph, by the one sampler the trainer, the evaluation and the
//! vehicles share (`agsc_infer::sample`, called from `rollout::choose`), clamped to
//! `[BETA_SAMPLE_EPS, 1 − BETA_SAMPLE_EPS]` (decision on docs/algorithms.md §11.A.8: the
//! reference clamps to [0, 1], where a sample at exactly 0 or 1 scores −∞).
//!
//! # Masked categorical
//! The reference multiplies the softmax probabilities by the 0/1 mask and renormalises. This is
//! the same distribution as a softmax over the valid logits only, which is what
//! [`CategoricalMask::log_probs`] computes: masked logits are replaced by [`MASKED_LOGIT`]
//! (−1e30) before `log_softmax`, so masked entries get probability exactly 0 (their log-prob is
//! ≈ −1e30, a finite stand-in for −∞ that keeps `0·log 0 = 0` in the entropy and all gradients
//! finite). Scoring a masked action through [`CategoricalMask::log_prob_of`] is an error
//! ([`LearnError::MaskedAction`]), as is a mask row without any valid action.
//!
//! Decision on docs/algorithms.md §11.A.6: the mask is meant to be used consistently (rollout and
//! update). The reference behaviour (unmasked ratio and entropy in the update) is available by
//! scoring with [`CategoricalMask::all_valid`].

use dfdx::prelude::*;

use super::special::{digamma, ln_gamma, softplus};
use crate::baselines::edivert::tensor::{fan, Tn};
use crate::learn::{check_len, LearnError};

/// The logit given to masked categorical entries (exp underflows to exactly 0 in f32).
pub const MASKED_LOGIT: f32 = -1e30;

/// Beta parameter from an unconstrained head output: `softplus(h) + 1` (≥ 1).
///
/// # Shapes
/// Elementwise: any shape `S` → `S`, typically `[B, 2]` (batch × action dimension).
pub fn beta_params<S: Shape, T: Tape<f32, Cpu>>(h: Tn<S, T>) -> Tn<S, T> {
    softplus(h) + 1.0
}

/// Elementwise Beta log-density
/// `(α−1)·ln x + (β−1)·ln(1−x) − [lnΓ(α) + lnΓ(β) − lnΓ(α+β)]`, differentiable in α and β.
///
/// `x` must lie in (0, 1) (use samples from [`sample_beta`]); α, β ≥ 1.
///
/// # Shapes
/// `alpha`, `beta`, `x`: the same shape `S` (e.g. `[B, 2]`); output `S`. Sum over the action
/// dimension for the joint log-probability of a UAV action.
pub fn beta_log_prob<S: Shape, T: Tape<f32, Cpu>>(
    alpha: Tn<S, T>,
    beta: Tn<S, T>,
    x: &Tn<S>,
) -> Tn<S, T> {
    let (a, ap) = fan(alpha);
    let (b, bp) = fan(beta);
    let ln_x = x.clone().ln();
    let ln_1mx = (x.clone().negate() + 1.0).ln();
    let kernel = (a - 1.0) * ln_x + (b - 1.0) * ln_1mx;
    let ln_beta_fn = ln_gamma(ap.retaped::<T>()) + ln_gamma(bp.retaped::<T>())
        - ln_gamma(ap.retaped::<T>() + bp.retaped::<T>());
    kernel - ln_beta_fn
}

/// Elementwise Beta entropy
/// `lnB(α,β) − (α−1)ψ(α) − (β−1)ψ(β) + (α+β−2)ψ(α+β)`, differentiable in α and β.
///
/// # Shapes
/// `alpha`, `beta`: shape `S`; output `S`.
pub fn beta_entropy<S: Shape, T: Tape<f32, Cpu>>(alpha: Tn<S, T>, beta: Tn<S, T>) -> Tn<S, T> {
    let (a, ap) = fan(alpha);
    let (b, bp) = fan(beta);
    let (s, sp) = fan(a + b);
    let ln_beta_fn =
        ln_gamma(ap.retaped::<T>()) + ln_gamma(bp.retaped::<T>()) - ln_gamma(sp.retaped::<T>());
    let term_a = (ap.retaped::<T>() - 1.0) * digamma(ap.retaped::<T>());
    let term_b = (bp.retaped::<T>() - 1.0) * digamma(bp.retaped::<T>());
    let term_s = (s - 2.0) * digamma(sp.retaped::<T>());
    ln_beta_fn - term_a - term_b + term_s
}

/// Elementwise Beta mean `α / (α + β)` (the deterministic UAV action of eval mode, §4).
///
/// # Shapes
/// `alpha`, `beta`: shape `S`; output `S`.
pub fn beta_mean<S: Shape, T: Tape<f32, Cpu>>(alpha: Tn<S, T>, beta: Tn<S, T>) -> Tn<S, T> {
    let (a, ap) = fan(alpha);
    a / (ap.retaped::<T>() + beta)
}

/// A batch of UGV action masks (1 = the option is reachable), validated so that every row has
/// at least one valid action.
#[derive(Debug, Clone)]
pub struct CategoricalMask {
    rows: usize,
    n: usize,
    valid: Vec<bool>,
    bias: Tn<(usize, usize)>,
}

impl CategoricalMask {
    /// Builds a mask from 0/1 values (any value > 0.5 counts as valid).
    ///
    /// # Shapes
    /// `mask`: `[rows, n]` row-major.
    ///
    /// # Errors
    /// [`LearnError::Shape`] if `mask.len() != rows·n`, [`LearnError::EmptyMask`] if a row has no
    /// valid action.
    pub fn new(dev: &Cpu, mask: &[f32], rows: usize, n: usize) -> Result<Self, LearnError> {
        check_len("mask", rows * n, mask.len())?;
        let valid: Vec<bool> = mask.iter().map(|&m| m > 0.5).collect();
        if n > 0 {
            if let Some(row) = valid.chunks(n).position(|r| !r.iter().any(|&v| v)) {
                return Err(LearnError::EmptyMask { row });
            }
        } else if rows > 0 {
            return Err(LearnError::EmptyMask { row: 0 });
        }
        let bias: Vec<f32> = valid
            .iter()
            .map(|&v| if v { 0.0 } else { MASKED_LOGIT })
            .collect();
        let bias = dev.tensor_from_vec(bias, (rows, n));
        Ok(Self {
            rows,
            n,
            valid,
            bias,
        })
    }

    /// A mask with every action valid (the unmasked categorical of the reference update).
    ///
    /// # Shapes
    /// `[rows, n]`.
    pub fn all_valid(dev: &Cpu, rows: usize, n: usize) -> Self {
        Self {
            rows,
            n,
            valid: vec![true; rows * n],
            bias: dev.zeros_like(&(rows, n)),
        }
    }

    /// Number of rows (samples).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of actions per row.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Whether action `a` of row `row` is valid.
    pub fn is_valid(&self, row: usize, a: usize) -> bool {
        a < self.n && row < self.rows && self.valid[row * self.n + a]
    }

    /// Masked log-probabilities `log_softmax(logits + bias)`; masked entries are ≈ −1e30 and
    /// their probability is exactly 0.
    ///
    /// # Shapes
    /// `logits`: `[rows, n]` → `[rows, n]`. Panics (dfdx shape check) on another shape.
    pub fn log_probs<T: Tape<f32, Cpu>>(
        &self,
        logits: Tn<(usize, usize), T>,
    ) -> Tn<(usize, usize), T> {
        (logits + self.bias.clone()).log_softmax::<Axis<1>>()
    }

    /// Log-probability of one action per row, from the output of [`Self::log_probs`].
    ///
    /// # Shapes
    /// `log_probs`: `[rows, n]`, `actions`: `[rows]` → `[rows]`.
    ///
    /// # Errors
    /// [`LearnError::Shape`], [`LearnError::ActionOutOfRange`], or [`LearnError::MaskedAction`]
    /// for an action this mask forbids.
    pub fn log_prob_of<T: Tape<f32, Cpu>>(
        &self,
        log_probs: Tn<(usize, usize), T>,
        actions: &[usize],
    ) -> Result<Tn<(usize,), T>, LearnError> {
        check_len("actions", self.rows, actions.len())?;
        for (row, &action) in actions.iter().enumerate() {
            if action >= self.n {
                return Err(LearnError::ActionOutOfRange {
                    row,
                    action,
                    n: self.n,
                });
            }
            if !self.valid[row * self.n + action] {
                return Err(LearnError::MaskedAction { row, action });
            }
        }
        let idx = log_probs
            .device()
            .tensor_from_vec(actions.to_vec(), (self.rows,));
        Ok(log_probs.select(idx))
    }
}

/// Categorical entropy `−Σ_a p_a·ln p_a` per row from log-probabilities; masked entries
/// (p = 0) contribute exactly 0, so the sum runs over the valid entries only.
///
/// # Shapes
/// `log_probs`: `[rows, n]` → `[rows]`.
pub fn categorical_entropy<T: Tape<f32, Cpu>>(log_probs: Tn<(usize, usize), T>) -> Tn<(usize,), T> {
    let (lp, lpp) = fan(log_probs);
    (lp.exp() * lpp.retaped::<T>())
        .sum::<(usize,), Axis<1>>()
        .negate()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::dist::{beta_entropy_f64, beta_log_prob_f64};
    use crate::learn::special::{digamma_f64, EULER_GAMMA};

    fn t1(dev: &Cpu, v: &[f32]) -> Tn<(usize,)> {
        dev.tensor_from_vec(v.to_vec(), (v.len(),))
    }

    fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
        assert!(
            (got - want).abs() <= tol * want.abs().max(1.0),
            "{what}: got {got}, want {want}"
        );
    }

    /// Closed forms, all from Γ at integers and half-integers and ψ(n) = H_{n−1} − γ,
    /// ψ(½) = −γ − 2 ln 2:
    /// * Beta(1,1): density 1 everywhere, entropy 0.
    /// * Beta(2,3) at 0.3: 12·0.3·0.7² = 1.764.
    /// * Beta(2,2): entropy = −ln 6 − 2ψ(2) + 2ψ(4) = 5/3 − ln 6.
    /// * Beta(3,1.5): B = Γ(3)Γ(3/2)/Γ(9/2) = 16/105; density at 0.5 = 0.25·√0.5 / B.
    #[test]
    fn beta_log_prob_and_entropy_closed_forms() {
        let dev = Cpu::default();
        let alpha = t1(&dev, &[1.0, 2.0, 2.0, 3.0, 1.0]);
        let beta = t1(&dev, &[1.0, 3.0, 2.0, 1.5, 1.0]);
        let x = t1(&dev, &[0.3, 0.3, 0.5, 0.5, 0.9]);
        let lp = beta_log_prob(alpha.clone(), beta.clone(), &x).as_vec();
        let want_lp = [
            0.0,
            1.764f64.ln(),
            1.5f64.ln(),
            (0.25 * 0.5f64.sqrt() * 105.0 / 16.0).ln(),
            0.0,
        ];
        // Three f32 lnΓ terms, each within ≈ 2e-6 at these arguments (see `special`).
        for (g, w) in lp.iter().zip(want_lp) {
            assert_close(*g as f64, w, 5e-6, "log-density");
        }
        let h = beta_entropy(alpha.clone(), beta.clone()).as_vec();
        let psi_half = -EULER_GAMMA - 2.0 * 2f64.ln();
        let psi_3 = 1.5 - EULER_GAMMA;
        let psi_1_5 = psi_half + 2.0;
        let psi_4_5 = psi_half + 2.0 + 2.0 / 3.0 + 0.4 + 2.0 / 7.0;
        let h_3_15 = (16.0f64 / 105.0).ln() - 2.0 * psi_3 - 0.5 * psi_1_5 + 2.5 * psi_4_5;
        // Beta(2,3): lnB = ln(1/12); ψ(2) = 1−γ, ψ(3) = 1.5−γ, ψ(5) = 25/12−γ.
        let h_2_3 = (1.0f64 / 12.0).ln() - (1.0 - EULER_GAMMA) - 2.0 * (1.5 - EULER_GAMMA)
            + 3.0 * (25.0 / 12.0 - EULER_GAMMA);
        let want_h = [0.0, h_2_3, 5.0 / 3.0 - 6f64.ln(), h_3_15, 0.0];
        for (g, w) in h.iter().zip(want_h) {
            assert_close(*g as f64, w, 5e-6, "entropy");
        }
        assert_close(h[2] as f64, -0.125_092_803_030_9, 2e-6, "Beta(2,2) entropy");
        let m = beta_mean(alpha, beta).as_vec();
        for (g, w) in m.iter().zip([0.5, 0.4, 0.5, 2.0 / 3.0, 0.5]) {
            assert_close(*g as f64, w, 1e-6, "mean");
        }
    }

    /// ∂/∂α ln p = ln x − ψ(α) + ψ(α+β); ∂/∂β ln p = ln(1−x) − ψ(β) + ψ(α+β).
    #[test]
    fn beta_log_prob_gradients_analytic_and_finite_difference() {
        let dev = Cpu::default();
        let (a_v, b_v, x_v) = (
            [1.0f32, 2.5, 4.0, 1.2],
            [1.7f32, 1.0, 6.0, 9.0],
            [0.2f32, 0.6, 0.45, 0.05],
        );
        let alpha = t1(&dev, &a_v);
        let beta = t1(&dev, &b_v);
        let x = t1(&dev, &x_v);
        let grads = Gradients::leaky();
        let a_t = alpha.clone().traced(grads);
        let b_t = beta.retaped::<OwnedTape<f32, Cpu>>();
        let g = beta_log_prob(a_t, b_t, &x).sum().backward();
        let ga = g.get(&alpha).as_vec();
        let gb = g.get(&beta).as_vec();
        for i in 0..4 {
            let (a, b, xx) = (a_v[i] as f64, b_v[i] as f64, x_v[i] as f64);
            let want_a = xx.ln() - digamma_f64(a) + digamma_f64(a + b);
            let want_b = (1.0 - xx).ln() - digamma_f64(b) + digamma_f64(a + b);
            assert_close(ga[i] as f64, want_a, 1e-5, "dlp/dα");
            assert_close(gb[i] as f64, want_b, 1e-5, "dlp/dβ");
            let h = 1e-6;
            let fd_a =
                (beta_log_prob_f64(a + h, b, xx) - beta_log_prob_f64(a - h, b, xx)) / (2.0 * h);
            let fd_b =
                (beta_log_prob_f64(a, b + h, xx) - beta_log_prob_f64(a, b - h, xx)) / (2.0 * h);
            assert_close(ga[i] as f64, fd_a, 1e-5, "dlp/dα FD");
            assert_close(gb[i] as f64, fd_b, 1e-5, "dlp/dβ FD");
        }
    }

    #[test]
    fn beta_entropy_gradients_finite_difference() {
        let dev = Cpu::default();
        let (a_v, b_v) = ([1.0f32, 2.5, 4.0, 1.2, 30.0], [1.7f32, 1.0, 6.0, 9.0, 2.0]);
        let alpha = t1(&dev, &a_v);
        let beta = t1(&dev, &b_v);
        let a_t = alpha.clone().traced(Gradients::leaky());
        let b_t = beta.retaped::<OwnedTape<f32, Cpu>>();
        let g = beta_entropy(a_t, b_t).sum().backward();
        let ga = g.get(&alpha).as_vec();
        let gb = g.get(&beta).as_vec();
        for i in 0..a_v.len() {
            let (a, b) = (a_v[i] as f64, b_v[i] as f64);
            let h = 1e-5;
            let fd_a = (beta_entropy_f64(a + h, b) - beta_entropy_f64(a - h, b)) / (2.0 * h);
            let fd_b = (beta_entropy_f64(a, b + h) - beta_entropy_f64(a, b - h)) / (2.0 * h);
            assert_close(ga[i] as f64, fd_a, 1e-4, "dH/dα");
            assert_close(gb[i] as f64, fd_b, 1e-4, "dH/dβ");
        }
    }

    #[test]
    fn beta_params_are_softplus_plus_one_with_sigmoid_gradient() {
        let dev = Cpu::default();
        let h = t1(&dev, &[-2.0, 0.0, 3.0]);
        let g = beta_params(h.leaky_trace()).sum().backward();
        let v = beta_params(h.clone()).as_vec();
        let gh = g.get(&h).as_vec();
        for (i, x) in [-2.0f64, 0.0, 3.0].iter().enumerate() {
            assert_close(v[i] as f64, 1.0 + (1.0 + x.exp()).ln(), 1e-6, "α");
            assert_close(gh[i] as f64, 1.0 / (1.0 + (-x).exp()), 1e-6, "dα/dh");
        }
    }

    fn logits(dev: &Cpu, v: &[f32], rows: usize, n: usize) -> Tn<(usize, usize)> {
        dev.tensor_from_vec(v.to_vec(), (rows, n))
    }

    /// Row 0: logits [0, 5, ln 3, 2], mask [1, 0, 1, 0] → p = [1/4, 0, 3/4, 0],
    /// H = −(¼ ln ¼ + ¾ ln ¾). Row 1: uniform logits, all valid → p = ¼, H = ln 4.
    #[test]
    fn masked_categorical_probabilities_and_entropy() {
        let dev = Cpu::default();
        let mask = CategoricalMask::new(&dev, &[1., 0., 1., 0., 1., 1., 1., 1.], 2, 4).unwrap();
        let lg = logits(&dev, &[0.0, 5.0, 3f32.ln(), 2.0, 0.3, 0.3, 0.3, 0.3], 2, 4);
        let lp = mask.log_probs(lg);
        let p = lp.clone().exp().as_vec();
        let want = [0.25, 0.0, 0.75, 0.0, 0.25, 0.25, 0.25, 0.25];
        for (g, w) in p.iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-6, "p {g} vs {w}");
        }
        assert_eq!(p[1], 0.0);
        assert_eq!(p[3], 0.0);
        let h = categorical_entropy(lp.clone()).as_vec();
        let h0 = -(0.25 * 0.25f64.ln() + 0.75 * 0.75f64.ln());
        assert_close(h[0] as f64, h0, 1e-6, "masked entropy");
        assert_close(h[1] as f64, 4f64.ln(), 1e-6, "uniform entropy");
        let chosen = mask.log_prob_of(lp.clone(), &[2, 1]).unwrap().as_vec();
        assert_close(chosen[0] as f64, 0.75f64.ln(), 1e-6, "log p");
        assert_close(chosen[1] as f64, 0.25f64.ln(), 1e-6, "log p");
        assert_eq!(
            mask.log_prob_of(lp.clone(), &[1, 0]).unwrap_err(),
            LearnError::MaskedAction { row: 0, action: 1 }
        );
        assert!(matches!(
            mask.log_prob_of(lp, &[0, 4]),
            Err(LearnError::ActionOutOfRange {
                row: 1,
                action: 4,
                n: 4
            })
        ));
    }

    #[test]
    fn masked_logits_get_no_gradient_and_gradients_stay_finite() {
        let dev = Cpu::default();
        let mask = CategoricalMask::new(&dev, &[1., 0., 1.], 1, 3).unwrap();
        let lg = logits(&dev, &[0.5, 9.0, -0.5], 1, 3);
        let lp = mask.log_probs(lg.leaky_trace());
        let (lp, lpp) = fan(lp);
        let ent = categorical_entropy(lpp.retaped::<OwnedTape<f32, Cpu>>()).sum::<(), _>();
        let obj = mask.log_prob_of(lp, &[0]).unwrap().sum::<(), _>() + ent;
        let g = obj.backward().get(&lg).as_vec();
        assert!(g.iter().all(|x| x.is_finite()), "{g:?}");
        assert_eq!(g[1], 0.0);
        // d log p0 / d logits over the valid pair = [1 − p0, −p2], p0 = σ(1).
        let p0 = 1.0 / (1.0 + (-1.0f64).exp());
        let dh = |pi: f64, h: f64| -pi * (pi.ln() + h);
        let h = -(p0 * p0.ln() + (1.0 - p0) * (1.0 - p0).ln());
        assert_close(g[0] as f64, 1.0 - p0 + dh(p0, h), 1e-5, "dlogit0");
        assert_close(g[2] as f64, -(1.0 - p0) + dh(1.0 - p0, h), 1e-5, "dlogit2");
    }

    #[test]
    fn empty_mask_rows_are_rejected() {
        let dev = Cpu::default();
        assert_eq!(
            CategoricalMask::new(&dev, &[1., 0., 0., 0.], 2, 2).unwrap_err(),
            LearnError::EmptyMask { row: 1 }
        );
        assert!(matches!(
            CategoricalMask::new(&dev, &[1., 0., 0.], 2, 2),
            Err(LearnError::Shape { .. })
        ));
    }

    #[test]
    fn all_valid_mask_is_the_plain_softmax() {
        let dev = Cpu::default();
        let mask = CategoricalMask::all_valid(&dev, 1, 3);
        let p = mask
            .log_probs(logits(&dev, &[0.0, 1f32.ln() + 2f32.ln(), 0.0], 1, 3))
            .exp()
            .as_vec();
        for (g, w) in p.iter().zip([0.25, 0.5, 0.25]) {
            assert!((*g as f64 - w).abs() < 1e-6);
        }
    }
}
