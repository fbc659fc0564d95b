//! Generalised advantage estimation over a rollout fragment (docs/algorithms.md §5.2) and advantage
//! normalisation (§5.3).
//!
//! # Layout
//! A fragment holds `T` vectorised steps of `E` envs, stored time-major row-major: element
//! `(t, e)` is at `t·E + e`. This is also the flattened sample order N = T·E of §5.1 step 8, so
//! every per-sample stream (obs, actions, log-probs, each reward stream's advantages and
//! targets) shares one index and stays aligned when permuted together.
//!
//! # Recursion (code semantics, §5.2)
//! * `δ_t = r_t + γ·V(o'_t) − V(o_t)`: the bootstrap has **no** `(1 − done)` factor, because the
//!   only episode end is the 100-step time limit (non-terminal, `env_with_Dead = False`).
//! * `A_t = δ_t + γλ·(1 − done_t)·A_{t+1}`, with `A = 0` beyond the end of the fragment, so a
//!   done flag inside the fragment cuts the recursion and the last transition is bootstrapped
//!   only through `V(o'_t)` in δ. Fragments straddle episode boundaries (§2).
//! * `R_t = A_t + V(o_t)` (λ-return, the critic target).
//!
//! # Decisions on docs/algorithms.md §11.A that touch this module
//! * §11.A.4 (shared-layer targets broadcast to `[T, E, E]`): not reproduced. Values and
//!   advantages are always `[T, E]`, so `R = A + V` is elementwise.
//! * §11.A.3 (LCF-phase index misalignment): not reproduced. All streams use the layout above;
//!   the caller permutes every stream with the same permutation.
//! * §11.A.5 (shaped EOI advantage left un-normalised without CoPO): not reproduced by default;
//!   the caller normalises the actor advantage in every mode with [`normalize`].
//! * §11.A.2 (LCF normaliser uses the mean as "std"): [`normalize`] returns the true (unbiased)
//!   standard deviation, which [`lcf`](super::lcf) uses as `s = max(1e-4, std)`.
//!
//! Sums are accumulated in f64 and stored as f32.

use super::{check_len, LearnError};

/// Added to the standard deviation in [`normalize`] (§5.3).
pub const NORM_EPS: f64 = 1e-4;

/// Discount and GAE parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaeParams {
    /// Discount γ (0.99).
    pub gamma: f32,
    /// GAE λ (0.95).
    pub lambda: f32,
}

impl Default for GaeParams {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            lambda: 0.95,
        }
    }
}

/// GAE advantages and λ-return targets of one reward stream of one agent.
///
/// # Shapes
/// `rewards`, `values` (= V(o_t)), `next_values` (= V(o'_t)), `dones`, `adv_out`, `ret_out`:
/// `[T, E]` time-major, `t_len·n_envs` values each.
///
/// # Errors
/// [`LearnError::Shape`] if a buffer does not hold `t_len·n_envs` values.
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    dones: &[bool],
    t_len: usize,
    n_envs: usize,
    p: GaeParams,
    adv_out: &mut [f32],
    ret_out: &mut [f32],
) -> Result<(), LearnError> {
    let n = t_len * n_envs;
    check_len("rewards", n, rewards.len())?;
    check_len("values", n, values.len())?;
    check_len("next_values", n, next_values.len())?;
    check_len("dones", n, dones.len())?;
    check_len("adv_out", n, adv_out.len())?;
    check_len("ret_out", n, ret_out.len())?;
    let (gamma, gl) = (p.gamma as f64, p.gamma as f64 * p.lambda as f64);
    for e in 0..n_envs {
        let mut next_adv = 0.0f64;
        for t in (0..t_len).rev() {
            let i = t * n_envs + e;
            let v = values[i] as f64;
            let delta = rewards[i] as f64 + gamma * next_values[i] as f64 - v;
            let keep = if dones[i] { 0.0 } else { 1.0 };
            let a = delta + gl * keep * next_adv;
            adv_out[i] = a as f32;
            ret_out[i] = (a + v) as f32;
            next_adv = a;
        }
    }
    Ok(())
}

/// Mean and unbiased standard deviation of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moments {
    /// Arithmetic mean.
    pub mean: f64,
    /// Unbiased (N − 1) standard deviation; 0 for fewer than two values.
    pub std: f64,
}

/// Mean and unbiased standard deviation (two-pass, f64).
pub fn moments(x: &[f32]) -> Moments {
    let n = x.len();
    if n == 0 {
        return Moments {
            mean: 0.0,
            std: 0.0,
        };
    }
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let std = if n < 2 {
        0.0
    } else {
        let ss: f64 = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum();
        (ss / (n - 1) as f64).sqrt()
    };
    Moments { mean, std }
}

/// Normalises in place: `x ← (x − mean) / (std + 1e-4)` with the unbiased std (§5.3), and
/// returns the raw moments.
///
/// # Shapes
/// `x`: `[N]` (one agent, all samples of the update).
pub fn normalize(x: &mut [f32]) -> Moments {
    let m = moments(x);
    let inv = 1.0 / (m.std + NORM_EPS);
    for v in x.iter_mut() {
        *v = ((*v as f64 - m.mean) * inv) as f32;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hand computation with γ = 0.5, λ = 0.5 (γλ = 0.25), T = 3, E = 2:
    /// env 0: r = [1, 0, 2], V = [0.5, 1, 0], V' = [1, 2, 4], no done:
    ///   δ = [1 + 0.5 − 0.5, 0 + 1 − 1, 2 + 2 − 0] = [1, 0, 4],
    ///   A2 = 4, A1 = 0 + 0.25·4 = 1, A0 = 1 + 0.25·1 = 1.25; R = A + V = [1.75, 2, 4].
    /// env 1: r = [0, 1, −1], V = [1, 0, 2], V' = [2, 3, 1], done at t = 1:
    ///   δ = [0 + 1 − 1, 1 + 1.5 − 0, −1 + 0.5 − 2] = [0, 2.5, −2.5] (δ1 still bootstraps V'),
    ///   A2 = −2.5, A1 = 2.5 (cut), A0 = 0 + 0.25·2.5 = 0.625; R = [1.625, 2.5, −0.5].
    #[test]
    fn gae_hand_example_with_done_cut() {
        let rewards = [1.0, 0.0, 0.0, 1.0, 2.0, -1.0];
        let values = [0.5, 1.0, 1.0, 0.0, 0.0, 2.0];
        let next = [1.0, 2.0, 2.0, 3.0, 4.0, 1.0];
        let dones = [false, false, false, true, false, false];
        let (mut adv, mut ret) = ([0.0; 6], [0.0; 6]);
        let p = GaeParams {
            gamma: 0.5,
            lambda: 0.5,
        };
        gae(
            &rewards, &values, &next, &dones, 3, 2, p, &mut adv, &mut ret,
        )
        .unwrap();
        assert_eq!(adv, [1.25, 0.625, 1.0, 2.5, 4.0, -2.5]);
        assert_eq!(ret, [1.75, 1.625, 2.0, 2.5, 4.0, -0.5]);
    }

    /// Defaults γ = 0.99, λ = 0.95 (γλ = 0.9405), one env, r = 1, V = V' = 0:
    /// A = [1 + 0.9405·(1 + 0.9405), 1 + 0.9405, 1] = [2.82504025, 1.9405, 1]; a done at the last
    /// step changes nothing (A = 0 beyond the fragment anyway); a done at t = 0 cuts A0 to 1.
    #[test]
    fn gae_defaults_and_fragment_end() {
        let z = [0.0; 3];
        let (mut adv, mut ret) = ([0.0; 3], [0.0; 3]);
        let p = GaeParams::default();
        gae(&[1.0; 3], &z, &z, &[false; 3], 3, 1, p, &mut adv, &mut ret).unwrap();
        let want = [2.825_040_25, 1.9405, 1.0];
        for (a, w) in adv.iter().zip(want) {
            assert!((*a as f64 - w).abs() < 1e-6, "{a} vs {w}");
        }
        assert_eq!(adv, ret);
        let mut adv2 = [0.0; 3];
        gae(
            &[1.0; 3],
            &z,
            &z,
            &[false, false, true],
            3,
            1,
            p,
            &mut adv2,
            &mut ret,
        )
        .unwrap();
        assert_eq!(adv, adv2);
        gae(
            &[1.0; 3],
            &z,
            &z,
            &[true, false, false],
            3,
            1,
            p,
            &mut adv2,
            &mut ret,
        )
        .unwrap();
        assert_eq!(adv2[0], 1.0);
        assert!((adv2[1] - 1.9405).abs() < 1e-6);
    }

    #[test]
    fn gae_rejects_bad_lengths() {
        let (mut adv, mut ret) = ([0.0; 4], [0.0; 4]);
        let r = gae(
            &[0.0; 4],
            &[0.0; 3],
            &[0.0; 4],
            &[false; 4],
            2,
            2,
            GaeParams::default(),
            &mut adv,
            &mut ret,
        );
        assert_eq!(
            r,
            Err(LearnError::Shape {
                what: "values",
                expected: 4,
                got: 3
            })
        );
    }

    /// x = [1, 2, 3, 4]: mean 2.5, unbiased variance (2.25 + 0.25 + 0.25 + 2.25)/3 = 5/3,
    /// std = 1.2909944487; (x − 2.5)/(std + 1e-4) = ±1.5/1.2910944487, ±0.5/1.2910944487.
    #[test]
    fn normalize_uses_unbiased_std() {
        let mut x = [1.0f32, 2.0, 3.0, 4.0];
        let m = normalize(&mut x);
        assert!((m.mean - 2.5).abs() < 1e-12);
        assert!((m.std - 1.290_994_448_7).abs() < 1e-9);
        let d = 1.291_094_448_7;
        let want = [-1.5 / d, -0.5 / d, 0.5 / d, 1.5 / d];
        for (g, w) in x.iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-6, "{g} vs {w}");
        }
        // A constant sample maps to 0 (std 0, divided by 1e-4), a single value too.
        let mut c = [3.0f32; 5];
        assert_eq!(normalize(&mut c).std, 0.0);
        assert_eq!(c, [0.0; 5]);
        let mut one = [7.0f32];
        normalize(&mut one);
        assert_eq!(one, [0.0]);
    }
}
