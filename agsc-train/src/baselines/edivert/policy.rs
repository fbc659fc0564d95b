//! How e-Divert's actors act, in the environment (CPU side) and in the update (dfdx side).
//!
//! * **UAV** (continuous, 2 dims: heading and speed fractions): the actor outputs
//!   `[μ₁, μ₂, ℓ₁, ℓ₂]`, a diagonal Gaussian in pre-squash space as the MADDPG code's
//!   `DiagGaussianPd` (`ℓ` = log σ, clamped to [−5, 2]); the action is `sigmoid(μ + σ·ε)`,
//!   ε ~ N(0, 1), which lies in (0, 1)². Deterministic rule: `sigmoid(μ)`.
//! * **UGV** (one of n road candidates): the actor outputs n logits; masked candidates get
//!   the logit −1e9 before anything else, so they have probability exactly 0. Sampling is
//!   the Gumbel-softmax of the MADDPG code's `SoftCategoricalPd` (temperature 1):
//!   `y = softmax(logits + mask + g)`, g = −ln(−ln U). The environment takes `argmax y`, a
//!   sample of the masked softmax (Gumbel-max); the critic sees its one-hot. In the actor
//!   update the one-hot is passed straight through (forward: one-hot, backward: the gradient
//!   of the soft `y`), so the critic is never asked about actions it was not trained on.
//!   Deterministic rule: the masked argmax of the logits.

use dfdx::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::tensor::{fan, Batch};

/// Lower clamp of the UAV log-standard deviation.
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper clamp of the UAV log-standard deviation.
pub const LOG_STD_MAX: f32 = 2.0;
/// Logit given to masked UGV candidates.
pub const MASKED_LOGIT: f32 = -1e9;

/// Vehicle type of an agent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Kind {
    /// UAV: 2 continuous actions.
    Uav,
    /// UGV: a candidate index.
    Ugv,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// A standard Gumbel draw `−ln(−ln U)`, U uniform in the open interval (0, 1).
pub fn gumbel(rng: &mut ChaCha8Rng) -> f32 {
    let mut u: f64 = rng.gen();
    while u <= 0.0 {
        u = rng.gen();
    }
    (-(-u.ln()).ln()) as f32
}

/// Standard normal noise for one UAV action.
pub fn uav_noise(rng: &mut ChaCha8Rng) -> [f32; 2] {
    [StandardNormal.sample(rng), StandardNormal.sample(rng)]
}

/// A UAV action from the actor output row `[μ₁, μ₂, ℓ₁, ℓ₂]`: `sigmoid(μ + σ·ε)` with noise
/// `eps`, or `sigmoid(μ)` without.
pub fn uav_action(row: &[f32], eps: Option<[f32; 2]>) -> [f32; 2] {
    let mut a = [0.0; 2];
    for (j, aj) in a.iter_mut().enumerate() {
        let u = match eps {
            Some(e) => row[j] + row[2 + j].clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * e[j],
            None => row[j],
        };
        *aj = sigmoid(u);
    }
    a
}

/// A UGV candidate from its logits: the argmax over **unmasked** candidates of `logit + g_j`
/// (Gumbel-max, i.e. a sample of the masked softmax) with Gumbel noise `g`, or of the logits
/// alone without. `None` if every candidate is masked.
pub fn ugv_choice(logits: &[f32], mask: &[bool], g: Option<&[f32]>) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (j, (&l, &ok)) in logits.iter().zip(mask).enumerate() {
        if !ok {
            continue;
        }
        let v = l + g.map_or(0.0, |g| g[j]);
        if best.is_none_or(|(_, b)| v > b) {
            best = Some((j, v));
        }
    }
    best.map(|(j, _)| j)
}

/// Draws a UGV choice with `rng` (n Gumbel draws, in candidate order, masked ones included so
/// the stream position does not depend on the mask).
pub fn sample_ugv(logits: &[f32], mask: &[bool], rng: &mut ChaCha8Rng) -> Option<usize> {
    let g: Vec<f32> = logits.iter().map(|_| gumbel(rng)).collect();
    ugv_choice(logits, mask, Some(&g))
}

/// The additive mask of a batch of UGV rows: 0 where selectable, [`MASKED_LOGIT`] elsewhere.
pub fn mask_bias(masks: &[bool]) -> Vec<f32> {
    masks
        .iter()
        .map(|&m| if m { 0.0 } else { MASKED_LOGIT })
        .collect()
}

/// The squashed Gaussian UAV action on the tape (reparameterised).
///
/// # Shapes
/// `out`: `[B, 4]` (`μ₁, μ₂, ℓ₁, ℓ₂`), `eps`: `[B, 2]` → `[B, 2]`.
pub fn uav_action_tensor<T: Tape<f32, Cpu>>(out: Batch<T>, eps: &Batch) -> Batch<T> {
    let (o, plain) = fan(out);
    let mu: Batch<T> = o.slice((.., 0..2));
    let ls: Batch<T> = plain.retaped::<T>().slice((.., 2..4));
    let sd = ls.clamp(LOG_STD_MIN, LOG_STD_MAX).exp();
    (mu + sd * eps.clone()).sigmoid()
}

/// The masked Gumbel-softmax on the tape, straight-through: the value is the one-hot of
/// `argmax(logits + mask + g)`, the gradient that of `softmax(logits + mask + g)`. Returns the
/// tensor and the chosen candidates.
///
/// # Shapes
/// `logits`, `bias` (from [`mask_bias`]), `g`: `[B, n]` → `[B, n]`.
pub fn ugv_action_tensor<T: Tape<f32, Cpu>>(
    logits: Batch<T>,
    bias: &Batch,
    g: &Batch,
) -> (Batch<T>, Vec<usize>) {
    let (b, n) = *logits.shape();
    let soft = (logits + bias.clone() + g.clone()).softmax::<Axis<1>>();
    let sv = soft.as_vec();
    let mut shift = vec![0.0f32; b * n];
    let mut picks = Vec::with_capacity(b);
    for r in 0..b {
        let row = &sv[r * n..(r + 1) * n];
        let mut best = 0;
        for j in 1..n {
            if row[j] > row[best] {
                best = j;
            }
        }
        picks.push(best);
        for j in 0..n {
            let hard = if j == best { 1.0 } else { 0.0 };
            shift[r * n + j] = hard - row[j];
        }
    }
    let dev = soft.device().clone();
    (soft + dev.tensor_from_vec(shift, (b, n)), picks)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn ugv_choices_respect_the_mask_and_follow_the_masked_softmax() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let logits = [0.5f32, 3.0, -1.0, 1.0, 0.0];
        let mask = [true, false, true, true, false];
        // The deterministic rule ignores the larger masked logit.
        assert_eq!(ugv_choice(&logits, &mask, None), Some(3));
        assert_eq!(ugv_choice(&logits, &[false; 5], None), None);
        let z: f64 = [0.5f64, -1.0, 1.0].iter().map(|l| l.exp()).sum();
        let p = [0.5f64.exp() / z, (-1.0f64).exp() / z, 1.0f64.exp() / z];
        let mut count = [0usize; 5];
        let n = 30_000;
        for _ in 0..n {
            count[sample_ugv(&logits, &mask, &mut rng).unwrap()] += 1;
        }
        assert_eq!(count[1] + count[4], 0, "a masked candidate was drawn");
        let chi2: f64 = [0, 2, 3]
            .iter()
            .zip(p)
            .map(|(&j, p)| (count[j] as f64 - n as f64 * p).powi(2) / (n as f64 * p))
            .sum();
        // 2 degrees of freedom: P(χ² > 13.8) = 0.001.
        assert!(chi2 < 13.8, "{count:?}");
    }

    #[test]
    fn straight_through_gumbel_softmax_is_one_hot_and_masked_logits_get_no_gradient() {
        let dev = Cpu::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (b, n) = (64, 4);
        let masks: Vec<bool> = (0..b * n).map(|i| i % n != (i / n) % n).collect();
        let logits: Batch = dev.tensor_from_vec(
            (0..b * n).map(|_| rng.gen_range(-2.0..2.0)).collect(),
            (b, n),
        );
        let g: Vec<f32> = (0..b * n).map(|_| gumbel(&mut rng)).collect();
        let bias = dev.tensor_from_vec(mask_bias(&masks), (b, n));
        let gt = dev.tensor_from_vec(g.clone(), (b, n));
        let grads = Gradients::leaky();
        let x = logits.clone().traced(grads);
        let (y, picks) = ugv_action_tensor(x, &bias, &gt);
        let yv = y.as_vec();
        let lv = logits.as_vec();
        for r in 0..b {
            let row = &masks[r * n..(r + 1) * n];
            assert!(row[picks[r]], "row {r}: masked pick");
            let want = ugv_choice(&lv[r * n..(r + 1) * n], row, Some(&g[r * n..(r + 1) * n]));
            assert_eq!(Some(picks[r]), want, "row {r}: Gumbel-max of the CPU rule");
            for j in 0..n {
                let v = yv[r * n + j];
                let hard = if j == picks[r] { 1.0 } else { 0.0 };
                assert!((v - hard).abs() < 1e-6, "row {r}: not one-hot: {v}");
            }
        }
        // Weighted sum so the gradient is not trivially zero (Σ softmax = 1).
        let w: Vec<f32> = (0..b * n).map(|i| (i % 7) as f32).collect();
        let loss = (y * dev.tensor_from_vec(w, (b, n))).sum::<(), _>();
        let gr = loss.backward().get(&logits).as_vec();
        assert!(gr.iter().any(|&v| v.abs() > 1e-4));
        for (i, (&m, &gv)) in masks.iter().zip(&gr).enumerate() {
            if !m {
                assert_eq!(gv, 0.0, "masked logit {i} got a gradient");
            }
        }
    }

    #[test]
    fn uav_actions_are_squashed_and_match_on_both_sides() {
        let dev = Cpu::default();
        let row = [0.3f32, -20.0, 9.0, -0.5];
        let a = uav_action(&row, None);
        assert!((a[0] - 1.0 / (1.0 + (-0.3f32).exp())).abs() < 1e-7);
        assert!(a[1] > 0.0 && a[1] < 1e-8);
        let eps = [1.5f32, -0.25];
        let s = uav_action(&row, Some(eps));
        // ℓ₁ = 9 is clamped to 2.
        let want0 = 1.0 / (1.0 + (-(0.3 + 2.0f32.exp() * 1.5)).exp());
        assert!((s[0] - want0).abs() < 1e-6);
        let t = uav_action_tensor(
            dev.tensor_from_vec(row.to_vec(), (1, 4)),
            &dev.tensor_from_vec(eps.to_vec(), (1, 2)),
        )
        .as_vec();
        assert!((t[0] - s[0]).abs() < 1e-6 && (t[1] - s[1]).abs() < 1e-6);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let x = uav_action(&[0.0, 0.0, 2.0, 2.0], Some(uav_noise(&mut rng)));
            assert!(x.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }
}
