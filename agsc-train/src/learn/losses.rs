//! The losses of the learners on the outputs of their [`MlpBank`](super::mlp::MlpBank)s, with
//! hand-derived gradients w.r.t. those outputs (the bank then back-propagates them), and the
//! logged critic diagnostic.
//!
//! | head | bank output per row | loss |
//! |---|---|---|
//! | UAV actor | `[h_α1, …, h_αA, h_β1, …, h_βA]` | PPO surrogate and entropy bonus through independent Betas ([`dist`](super::dist)) |
//! | UGV actor | `n` logits | the same through the categorical, masked unless `mask_in_update = false` (§11.A.6) |
//! | critic | `1` value | `mean_b (V − R)²` ([`mse`]; the L2 penalty is [`optim`](super::optim)'s) |
//! | EOI classifier | `K` logits | `(CE(one-hot, p) + ε·H(p)) / K` (docs/algorithms.md §6) |
//!
//! Gradients of the Beta terms (α, β ≥ 1):
//! `∂ln p/∂α = ln x − ψ(α) + ψ(α+β)`, `∂ln p/∂β = ln(1−x) − ψ(β) + ψ(α+β)`,
//! `∂H/∂α = −(α−1)ψ′(α) + (α+β−2)ψ′(α+β)`, `∂H/∂β = −(β−1)ψ′(β) + (α+β−2)ψ′(α+β)`,
//! and `∂α/∂h_α = σ(h_α)`. Categorical: `∂ln p_a/∂l_j = 1[j=a] − p_j`,
//! `∂H/∂l_j = −p_j·(ln p_j + H)`. All of it is computed in f64; the tests check it against the
//! dfdx autodiff of the gradient oracle (docs/algorithms.md §13).
//!
//! The PPO loss of a minibatch is `mean_b[−min(ρÂ, clip(ρ, 1−ε, 1+ε)Â)] − c_ent·mean_b H`
//! (docs/algorithms.md §5.4); [`ppo_coefficients`] turns it into one coefficient per sample on
//! `ln π(a_b)`, and the `*_backprop` functions take those coefficients.

use super::dist::{entropy_of, log_softmax_row, uav_alpha_beta};
use super::gae::moments;
use super::special::{digamma_f64, sigmoid_f64, trigamma_f64};
use super::{check_len, LearnError};

/// Diagnostics of one actor minibatch.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActorStats {
    /// Clipped-surrogate loss (without the entropy term).
    pub surrogate: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// `mean((ρ − 1) − ln ρ)`.
    pub approx_kl: f64,
    /// Fraction of samples with `|ρ − 1| > ε`.
    pub clip_frac: f64,
}

/// Per-sample coefficients of the PPO loss on the new log-probabilities:
/// `coef[b] = ∂L/∂ln π_new(a_b) = −ρ_b·Â_b / B` where the unclipped branch is the minimum,
/// else 0. Returns the diagnostics (entropy left at 0).
///
/// # Shapes
/// `logp_new`, `logp_old`, `adv`, `coef`: `[B]`.
pub fn ppo_coefficients(
    logp_new: &[f64],
    logp_old: &[f32],
    adv: &[f32],
    eps: f64,
    coef: &mut [f64],
) -> ActorStats {
    let b = logp_new.len();
    assert!(logp_old.len() == b && adv.len() == b && coef.len() == b);
    let inv = 1.0 / b as f64;
    let mut st = ActorStats::default();
    for i in 0..b {
        let ratio = (logp_new[i] - logp_old[i] as f64).exp();
        let a = adv[i] as f64;
        let clipped = ratio.clamp(1.0 - eps, 1.0 + eps);
        let (un, cl) = (ratio * a, clipped * a);
        st.surrogate -= un.min(cl) * inv;
        // The unclipped branch carries the gradient unless the clipped one is strictly smaller.
        coef[i] = if un <= cl { -un * inv } else { 0.0 };
        st.approx_kl += ((ratio - 1.0) - ratio.ln()) * inv;
        if (ratio - 1.0).abs() > eps {
            st.clip_frac += inv;
        }
    }
    st
}

/// Gradient w.r.t. the bank outputs of `Σ_b c_logp[b]·ln π(a_b) + c_ent·Σ_b H_b` (UAV).
///
/// # Shapes
/// `y`, `dy`: `[B][2A]`, `actions`: `[B][A]`, `c_logp`: `[B]`.
pub fn uav_backprop(y: &[f32], actions: &[f32], c_logp: &[f64], c_ent: f64, dy: &mut [f32]) {
    let b = c_logp.len();
    let a = actions.len() / b.max(1);
    for r in 0..b {
        let row = &y[r * 2 * a..(r + 1) * 2 * a];
        for j in 0..a {
            let (al, be) = uav_alpha_beta(row, j);
            let x = actions[r * a + j] as f64;
            let (pa, pb, ps) = (digamma_f64(al), digamma_f64(be), digamma_f64(al + be));
            let ts = trigamma_f64(al + be);
            let dlp_a = x.ln() - pa + ps;
            let dlp_b = (-x).ln_1p() - pb + ps;
            let dh_a = -(al - 1.0) * trigamma_f64(al) + (al + be - 2.0) * ts;
            let dh_b = -(be - 1.0) * trigamma_f64(be) + (al + be - 2.0) * ts;
            let ga = c_logp[r] * dlp_a + c_ent * dh_a;
            let gb = c_logp[r] * dlp_b + c_ent * dh_b;
            dy[r * 2 * a + j] = (ga * sigmoid_f64(row[j] as f64)) as f32;
            dy[r * 2 * a + a + j] = (gb * sigmoid_f64(row[a + j] as f64)) as f32;
        }
    }
}

/// Gradient w.r.t. the logits of `Σ_b c_logp[b]·ln π(a_b) + c_ent·Σ_b H_b` (UGV).
///
/// # Shapes
/// `y`, `mask`, `dy`: `[B][n]`, `actions`, `c_logp`: `[B]`.
pub fn ugv_backprop(
    y: &[f32],
    mask: Option<&[bool]>,
    actions: &[u8],
    c_logp: &[f64],
    c_ent: f64,
    dy: &mut [f32],
) {
    let b = c_logp.len();
    let n = y.len() / b.max(1);
    let mut lp = vec![0.0; n];
    for r in 0..b {
        log_softmax_row(
            &y[r * n..(r + 1) * n],
            mask.map(|m| &m[r * n..(r + 1) * n]),
            &mut lp,
        );
        let h = entropy_of(&lp);
        for j in 0..n {
            let g = if lp[j].is_finite() {
                let p = lp[j].exp();
                let onehot = if j == actions[r] as usize { 1.0 } else { 0.0 };
                c_logp[r] * (onehot - p) + c_ent * (-p * (lp[j] + h))
            } else {
                0.0
            };
            dy[r * n + j] = g as f32;
        }
    }
}

/// Critic loss `mean_b (v − R)²` and its gradient `2(v − R)/B` w.r.t. `v`.
///
/// # Shapes
/// `v`, `targets`, `dy`: `[B]`.
pub fn mse(v: &[f32], targets: &[f32], dy: &mut [f32]) -> f64 {
    let b = v.len() as f64;
    let mut loss = 0.0;
    for ((g, &v), &t) in dy.iter_mut().zip(v).zip(targets) {
        let e = v as f64 - t as f64;
        loss += e * e / b;
        *g = (2.0 * e / b) as f32;
    }
    loss
}

/// EOI classifier loss `(1/(B·K)) Σ_b [−ln p_b(y_b) + ε·H(p_b)]` (docs/algorithms.md §6) and its
/// gradient w.r.t. the logits; returns `(loss, accuracy)`.
///
/// # Shapes
/// `logits`, `dy`: `[B][K]`, `labels`: `[B]`.
pub fn eoi_loss(logits: &[f32], labels: &[usize], eps: f64, dy: &mut [f32]) -> (f64, f64) {
    let b = labels.len();
    let k = logits.len() / b.max(1);
    let scale = 1.0 / (b * k) as f64;
    let mut lp = vec![0.0; k];
    let (mut loss, mut correct) = (0.0, 0usize);
    for r in 0..b {
        log_softmax_row(&logits[r * k..(r + 1) * k], None, &mut lp);
        let h = entropy_of(&lp);
        loss += (-lp[labels[r]] + eps * h) * scale;
        let best = (0..k)
            .max_by(|&i, &j| lp[i].total_cmp(&lp[j]).then(j.cmp(&i)))
            .unwrap_or(0);
        if best == labels[r] {
            correct += 1;
        }
        for j in 0..k {
            let p = lp[j].exp();
            let onehot = if j == labels[r] { 1.0 } else { 0.0 };
            dy[r * k + j] = (scale * ((p - onehot) + eps * (-p * (lp[j] + h)))) as f32;
        }
    }
    (loss, correct as f64 / b.max(1) as f64)
}

/// Explained variance `1 − Var(R − V) / Var(R)`; NaN if the targets are constant.
///
/// # Shapes
/// `values`, `targets`: `[N]`.
///
/// # Errors
/// [`LearnError::Shape`] if the lengths differ.
pub fn explained_variance(values: &[f32], targets: &[f32]) -> Result<f64, LearnError> {
    check_len("values", targets.len(), values.len())?;
    let var_t = moments(targets).std.powi(2);
    if var_t == 0.0 {
        return Ok(f64::NAN);
    }
    let resid: Vec<f32> = targets.iter().zip(values).map(|(t, v)| t - v).collect();
    Ok(1.0 - moments(&resid).std.powi(2) / var_t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::dist::{uav_logp_entropy, ugv_logp_entropy};
    use crate::learn::mlp::{BankScratch, Hidden, MlpBank};
    use crate::learn::oracle::dist::CategoricalMask;
    use crate::learn::oracle::nets::{ugv_actor, NetGrads, Network, UavActor};
    use crate::learn::oracle::ppo::{actor_loss, uav_log_prob_entropy, ugv_log_prob_entropy};
    use dfdx::prelude::*;

    fn obs(b: usize, d: usize) -> Vec<f32> {
        (0..b * d)
            .map(|i| (((i * 104_729) % 31) as f32 - 15.0) / 12.0)
            .collect()
    }

    fn assert_grads_match(bank: &MlpBank, grad: &[f32], want: &NetGrads, heads_split: bool) {
        let mut g = bank.clone();
        g.params = grad.to_vec();
        let got = g.export_layers(0);
        let mut want_layers = want.layers.clone();
        if heads_split {
            // dfdx UAV actor: separate α and β heads; the bank has them stacked in one head.
            let beta = want_layers.pop().unwrap();
            let alpha = want_layers.pop().unwrap();
            want_layers.push((
                alpha.0.iter().chain(&beta.0).copied().collect(),
                alpha.1.iter().chain(&beta.1).copied().collect(),
            ));
        }
        for (li, (w, b)) in want_layers.iter().enumerate() {
            let scale = w.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
            for (i, (a, e)) in got[li].weight.iter().zip(w).enumerate() {
                assert!((a - e).abs() < 2e-3 * scale, "layer {li} w{i}: {a} vs {e}");
            }
            for (a, e) in got[li].bias.iter().zip(b) {
                assert!((a - e).abs() < 2e-3 * scale, "layer {li} b: {a} vs {e}");
            }
        }
    }

    /// The hand-derived UAV actor-loss gradient equals dfdx autodiff through the Beta
    /// log-density, entropy and clipped surrogate.
    #[test]
    fn uav_actor_gradient_matches_dfdx() {
        let dev = Cpu::default();
        let (b, d, h) = (6, 9, 8);
        let net = UavActor::new(&dev, d, h, 2, 3);
        let mut bank = MlpBank::new(1, d, h, 4, Hidden::Tanh, 0);
        bank.import_uav_actor(&net).unwrap();
        let x = obs(b, d);
        let actions: Vec<f32> = (0..2 * b)
            .map(|i| 0.05 + 0.9 * ((i * 37 % 17) as f32 / 16.0))
            .collect();
        let adv: Vec<f32> = (0..b).map(|i| i as f32 * 0.5 - 1.2).collect();
        let old: Vec<f32> = (0..b).map(|i| -0.4 + 0.3 * (i % 3) as f32).collect();
        let (eps, c_ent) = (0.2, 0.05);
        // Bank path.
        let mut s = BankScratch::default();
        bank.forward(&x, b, &mut s);
        let (mut lp, mut ent) = (vec![0.0; b], vec![0.0; b]);
        uav_logp_entropy(&s.y, &actions, &mut lp, &mut ent);
        let mut coef = vec![0.0; b];
        let st = ppo_coefficients(&lp, &old, &adv, eps, &mut coef);
        let mut dy = vec![0.0; b * 4];
        uav_backprop(&s.y, &actions, &coef, -c_ent / b as f64, &mut dy);
        let mut grad = vec![0.0; bank.num_params()];
        let y = s.y.clone();
        bank.backward(&x, &dy, &mut s, &mut grad);
        // dfdx path.
        let xt = dev.tensor_from_vec(x, (b, d));
        let at = dev.tensor_from_vec(actions, (b, 2));
        let (lpn, en) = uav_log_prob_entropy(&net, xt.trace(net.alloc_grads()), &at);
        for (i, v) in lpn.as_vec().iter().enumerate() {
            assert!((*v as f64 - lp[i]).abs() < 1e-4, "logp {i}");
        }
        for (i, v) in en.as_vec().iter().enumerate() {
            assert!((*v as f64 - ent[i]).abs() < 1e-4, "entropy {i}");
        }
        let oldt = dev.tensor_from_vec(old, (b,));
        let advt = dev.tensor_from_vec(adv, (b,));
        let (loss, stats) = actor_loss(lpn, en, &oldt, &advt, eps as f32, c_ent as f32);
        let mean_ent = ent.iter().sum::<f64>() / b as f64;
        assert!((loss.array() as f64 - (st.surrogate - c_ent * mean_ent)).abs() < 1e-4);
        assert!((stats.clip_frac - st.clip_frac).abs() < 1e-9);
        assert!(y.iter().any(|v| v.abs() > 0.05));
        let want = NetGrads::collect(&net, &loss.backward());
        assert_grads_match(&bank, &grad, &want, true);
    }

    /// Same for the UGV categorical actor, under a mask with forbidden actions.
    #[test]
    fn ugv_actor_gradient_matches_dfdx() {
        let dev = Cpu::default();
        let (b, d, h, n) = (5, 7, 6, 4);
        let net = ugv_actor(&dev, d, h, n, 5);
        let mut bank = MlpBank::new(1, d, h, n, Hidden::Tanh, 0);
        bank.import_headnet(0, &net).unwrap();
        let x = obs(b, d);
        let mask: Vec<bool> = (0..b * n).map(|i| i % n == 0 || (i * 7) % 3 != 0).collect();
        let actions: Vec<u8> = (0..b)
            .map(|r| (0..n).rev().find(|&j| mask[r * n + j]).unwrap() as u8)
            .collect();
        let adv: Vec<f32> = (0..b).map(|i| 1.0 - i as f32 * 0.6).collect();
        let old: Vec<f32> = (0..b).map(|i| -1.5 + 0.2 * i as f32).collect();
        let (eps, c_ent) = (0.2, 0.1);
        let mut s = BankScratch::default();
        bank.forward(&x, b, &mut s);
        let (mut lp, mut ent) = (vec![0.0; b], vec![0.0; b]);
        ugv_logp_entropy(&s.y, Some(&mask), &actions, &mut lp, &mut ent);
        let mut coef = vec![0.0; b];
        let st = ppo_coefficients(&lp, &old, &adv, eps, &mut coef);
        let mut dy = vec![0.0; b * n];
        ugv_backprop(
            &s.y,
            Some(&mask),
            &actions,
            &coef,
            -c_ent / b as f64,
            &mut dy,
        );
        let mut grad = vec![0.0; bank.num_params()];
        bank.backward(&x, &dy, &mut s, &mut grad);
        let maskf: Vec<f32> = mask.iter().map(|&m| m as u8 as f32).collect();
        let cm = CategoricalMask::new(&dev, &maskf, b, n).unwrap();
        let xt = dev.tensor_from_vec(x, (b, d));
        let acts: Vec<usize> = actions.iter().map(|&a| a as usize).collect();
        let (lpn, en) =
            ugv_log_prob_entropy(&net, xt.trace(net.alloc_grads()), &acts, &cm).unwrap();
        for (i, v) in lpn.as_vec().iter().enumerate() {
            assert!((*v as f64 - lp[i]).abs() < 1e-5, "logp {i}");
        }
        let oldt = dev.tensor_from_vec(old, (b,));
        let advt = dev.tensor_from_vec(adv, (b,));
        let (loss, _) = actor_loss(lpn, en, &oldt, &advt, eps as f32, c_ent as f32);
        let mean_ent = ent.iter().sum::<f64>() / b as f64;
        assert!((loss.array() as f64 - (st.surrogate - c_ent * mean_ent)).abs() < 1e-5);
        let want = NetGrads::collect(&net, &loss.backward());
        assert_grads_match(&bank, &grad, &want, false);
    }

    /// EOI loss gradient by central differences on the logits.
    #[test]
    fn eoi_loss_gradient_by_finite_differences() {
        let logits = vec![0.3f32, -1.0, 2.0, 0.1, 0.0, 0.5, -0.2, 1.1];
        let labels = [2usize, 1];
        let mut dy = vec![0.0; 8];
        let (loss, acc) = eoi_loss(&logits, &labels, 0.1, &mut dy);
        assert!(loss > 0.0 && acc == 0.5);
        for j in 0..8 {
            let mut p = logits.clone();
            p[j] += 1e-3;
            let mut m = logits.clone();
            m[j] -= 1e-3;
            let mut scratch = vec![0.0; 8];
            let fd = (eoi_loss(&p, &labels, 0.1, &mut scratch).0
                - eoi_loss(&m, &labels, 0.1, &mut scratch).0)
                / 2e-3;
            assert!((fd - dy[j] as f64).abs() < 1e-4, "{j}: {fd} vs {}", dy[j]);
        }
    }

    #[test]
    fn ppo_coefficients_follow_the_clip() {
        let lp_new = [1.1f64.ln(), 1.5f64.ln(), 0.5f64.ln(), 1.5f64.ln()];
        let old = [0.0f32; 4];
        let adv = [2.0f32, 1.0, -1.0, -2.0];
        let mut c = [0.0; 4];
        let st = ppo_coefficients(&lp_new, &old, &adv, 0.2, &mut c);
        assert!((c[0] - -1.1 * 2.0 / 4.0).abs() < 1e-12);
        assert_eq!(c[1], 0.0);
        assert_eq!(c[2], 0.0);
        assert!((c[3] - 1.5 * 2.0 / 4.0).abs() < 1e-12);
        assert!((st.clip_frac - 0.75).abs() < 1e-12);
        // −(2.2 + 1.2 − 0.8 − 3)/4.
        assert!((st.surrogate - 0.1).abs() < 1e-12);
    }

    /// V = [1, 2, 3], R = [1, 2, 4]: Var(R) = 7/3, Var(R − V) = Var([0, 0, 1]) = 1/3 (unbiased
    /// both), EV = 1 − 1/7 = 6/7.
    #[test]
    fn explained_variance_hand_example() {
        let ev = explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 4.0]).unwrap();
        assert!((ev - 6.0 / 7.0).abs() < 1e-9);
        assert!(explained_variance(&[1.0, 2.0], &[3.0, 3.0])
            .unwrap()
            .is_nan());
        assert!(explained_variance(&[1.0], &[3.0, 3.0]).is_err());
    }
}
