//! The action distributions of the actors (docs/algorithms.md §3.1, §4) on the outputs of
//! their [`MlpBank`](super::mlp::MlpBank)s, in `f64`: the Beta policy of the UAVs and the
//! masked categorical policy of the UGVs — parameters, log-probabilities, entropies and
//! sampling probabilities. The gradients of these quantities that the PPO loss needs are in
//! [`losses`](super::losses).
//!
//! # Beta
//! A UAV actor's output row is `[h_α1, …, h_αA, h_β1, …, h_βA]`; dimension j has
//! `α = softplus(h_αj) + 1`, `β = softplus(h_βj) + 1` ([`uav_alpha_beta`]), so α, β ≥ 1
//! (unimodal). Log-density `(α−1)ln x + (β−1)ln(1−x) − lnB(α, β)`, entropy
//! `lnB(α, β) − (α−1)ψ(α) − (β−1)ψ(β) + (α+β−2)ψ(α+β)`. Rollout samples are clamped to
//! `[BETA_SAMPLE_EPS, 1 − BETA_SAMPLE_EPS]` (decision on docs/algorithms.md §11.A.8: the
//! reference clamps to [0, 1], where a sample at exactly 0 or 1 scores −∞).
//!
//! # Masked categorical
//! The reference multiplies the softmax probabilities by the 0/1 mask and renormalises. This is
//! the same distribution as a softmax over the valid logits only, which is what
//! [`log_softmax_row`] computes (masked entries get `−∞`, probability exactly 0). Decision on
//! docs/algorithms.md §11.A.6: the mask is used in the rollout and in the update; the
//! reference's unmasked update is `mask = None` (`mask_in_update = false`).

use super::special::{ln_gamma_f64, softplus_f64};

/// Beta samples are clamped to `[BETA_SAMPLE_EPS, 1 − BETA_SAMPLE_EPS]` (§11.A.8): the onboard
/// sampler's constant, which draws them (`agsc_infer::sample::beta`).
pub const BETA_SAMPLE_EPS: f32 = agsc_infer::sample::SAMPLE_EPS;

/// `(α, β)` of UAV action dim `j` from a bank output row (`2A` values).
#[inline]
pub fn uav_alpha_beta(row: &[f32], j: usize) -> (f64, f64) {
    let a = row.len() / 2;
    (
        softplus_f64(row[j] as f64) + 1.0,
        softplus_f64(row[a + j] as f64) + 1.0,
    )
}

/// UAV joint log-probabilities `Σ_d ln Beta(x_d; α_d, β_d)` and entropies `Σ_d H_d` per row.
///
/// # Shapes
/// `y`: `[B][2A]`, `actions`: `[B][A]` in (0, 1), `logp`, `ent`: `[B]`.
pub fn uav_logp_entropy(y: &[f32], actions: &[f32], logp: &mut [f64], ent: &mut [f64]) {
    let b = logp.len();
    let a = actions.len() / b.max(1);
    for r in 0..b {
        let row = &y[r * 2 * a..(r + 1) * 2 * a];
        let (mut lp, mut h) = (0.0, 0.0);
        for j in 0..a {
            let (al, be) = uav_alpha_beta(row, j);
            lp += beta_log_prob_f64(al, be, actions[r * a + j] as f64);
            h += beta_entropy_f64(al, be);
        }
        logp[r] = lp;
        ent[r] = h;
    }
}

/// The mode `(α−1)/(α+β−2)` of a Beta(α, β) with α, β ≥ 1 (what [`uav_alpha_beta`] gives),
/// clamped to [0, 1]; 0.5 for the uniform Beta(1, 1), which has no single mode.
pub fn beta_mode_f64(alpha: f64, beta: f64) -> f64 {
    let d = alpha + beta - 2.0;
    if d <= 1e-12 {
        0.5
    } else {
        ((alpha - 1.0) / d).clamp(0.0, 1.0)
    }
}

/// Scalar Beta log-density (f64), for x in (0, 1) and α, β > 0.
pub fn beta_log_prob_f64(alpha: f64, beta: f64, x: f64) -> f64 {
    (alpha - 1.0) * x.ln() + (beta - 1.0) * (-x).ln_1p() - ln_beta_f64(alpha, beta)
}

/// Scalar Beta entropy (f64), for α, β > 0.
pub fn beta_entropy_f64(alpha: f64, beta: f64) -> f64 {
    use super::special::digamma_f64 as psi;
    ln_beta_f64(alpha, beta) - (alpha - 1.0) * psi(alpha) - (beta - 1.0) * psi(beta)
        + (alpha + beta - 2.0) * psi(alpha + beta)
}

fn ln_beta_f64(alpha: f64, beta: f64) -> f64 {
    ln_gamma_f64(alpha) + ln_gamma_f64(beta) - ln_gamma_f64(alpha + beta)
}

/// Masked log-softmax of one row into `lp` (masked entries get `−∞`, probability 0).
/// `mask = None` means every action is valid.
pub fn log_softmax_row(logits: &[f32], mask: Option<&[bool]>, lp: &mut [f64]) {
    let valid = |j: usize| mask.is_none_or(|m| m[j]);
    let mut mx = f64::NEG_INFINITY;
    for (j, &l) in logits.iter().enumerate() {
        if valid(j) {
            mx = mx.max(l as f64);
        }
    }
    let mut s = 0.0;
    for (j, &l) in logits.iter().enumerate() {
        if valid(j) {
            s += (l as f64 - mx).exp();
        }
    }
    let lse = mx + s.ln();
    for (j, (o, &l)) in lp.iter_mut().zip(logits).enumerate() {
        *o = if valid(j) {
            l as f64 - lse
        } else {
            f64::NEG_INFINITY
        };
    }
}

/// Entropy `−Σ p ln p` of a log-softmax row (masked entries contribute 0).
pub fn entropy_of(lp: &[f64]) -> f64 {
    lp.iter()
        .filter(|v| v.is_finite())
        .map(|&v| -v.exp() * v)
        .sum()
}

/// Masked categorical probabilities of one row (for sampling / argmax at rollout time).
///
/// # Shapes
/// `logits`, `mask`, `probs`: `[n]`.
pub fn masked_probs(logits: &[f32], mask: &[bool], probs: &mut [f32]) {
    let mut lp = [0.0f64; 64];
    let n = logits.len();
    assert!(n <= lp.len(), "at most 64 categorical actions");
    log_softmax_row(logits, Some(mask), &mut lp[..n]);
    for (p, v) in probs.iter_mut().zip(&lp[..n]) {
        *p = v.exp() as f32;
    }
}

/// UGV log-probabilities of the taken actions and entropies per row, under the mask
/// (`mask = None`: unmasked, the reference's update, §11.A.6).
///
/// # Shapes
/// `y`, `mask`: `[B][n]`, `actions`, `logp`, `ent`: `[B]`.
pub fn ugv_logp_entropy(
    y: &[f32],
    mask: Option<&[bool]>,
    actions: &[u8],
    logp: &mut [f64],
    ent: &mut [f64],
) {
    let b = logp.len();
    let n = y.len() / b.max(1);
    let mut lp = vec![0.0; n];
    for r in 0..b {
        log_softmax_row(
            &y[r * n..(r + 1) * n],
            mask.map(|m| &m[r * n..(r + 1) * n]),
            &mut lp,
        );
        logp[r] = lp[actions[r] as usize];
        ent[r] = entropy_of(&lp);
    }
}

/// Softmax over the `K` logits of one row (the EOI posterior `p(· | o)` over agents).
pub fn softmax_row(logits: &[f32], out: &mut [f64]) {
    log_softmax_row(logits, None, out);
    out.iter_mut().for_each(|v| *v = v.exp());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
        assert!(
            (got - want).abs() <= tol * want.abs().max(1.0),
            "{what}: got {got}, want {want}"
        );
    }

    #[test]
    fn the_beta_mode_is_where_the_density_peaks() {
        for &(a, b) in &[(1.5, 4.0), (7.0, 2.0), (1.0, 3.0), (3.0, 3.0), (1.02, 1.01)] {
            let m = beta_mode_f64(a, b);
            // The density on a fine grid never exceeds the density at the mode.
            let peak = beta_log_prob_f64(a, b, m.clamp(1e-9, 1.0 - 1e-9));
            for i in 1..10_000 {
                let x = i as f64 / 10_000.0;
                assert!(
                    beta_log_prob_f64(a, b, x) <= peak + 1e-12,
                    "({a}, {b}) at {x}"
                );
            }
        }
        assert_eq!(beta_mode_f64(1.0, 1.0), 0.5);
        assert_eq!(beta_mode_f64(1.0, 3.0), 0.0);
    }

    #[test]
    fn scalar_beta_matches_closed_forms() {
        assert_close(beta_log_prob_f64(2.0, 3.0, 0.3), 1.764f64.ln(), 1e-12, "lp");
        assert_close(
            beta_entropy_f64(2.0, 2.0),
            5.0 / 3.0 - 6f64.ln(),
            1e-12,
            "H",
        );
        assert_close(beta_entropy_f64(1.0, 1.0), 0.0, 1e-12, "H");
    }
}
