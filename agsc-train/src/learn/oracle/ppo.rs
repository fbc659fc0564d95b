//! The PPO losses of docs/algorithms.md §5.4 on dfdx autodiff, for the gradient oracle (the
//! learners' hand-differentiated versions are [`crate::learn::losses`]): clipped surrogate with
//! entropy bonus and its diagnostics (approx-KL, clip fraction), critic loss with the L2 penalty
//! on the weight matrices in the graph, and the batched policy evaluation of both actor kinds.

use dfdx::prelude::*;

use super::dist::{beta_entropy, beta_log_prob, categorical_entropy, CategoricalMask};
use super::nets::{Batch, HeadNet, Network, UavActor};
use crate::baselines::edivert::tensor::{fan, Tn};
use crate::learn::LearnError;

/// PPO clip range ε (`clip_rate`, 0.2).
pub const CLIP_EPS: f32 = 0.2;

/// L2 coefficient on critic weight matrices (`l2_reg`, 1e-3).
pub const CRITIC_L2: f32 = 1e-3;

/// Diagnostics of one actor minibatch, computed from the values (no gradient).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurrogateStats {
    /// `mean((ρ − 1) − ln ρ)`, the low-variance KL(old‖new) estimator.
    pub approx_kl: f64,
    /// Fraction of samples with `|ρ − 1| > ε`.
    pub clip_frac: f64,
}

/// Clipped surrogate loss `mean_b[−min(ρ·Â, clip(ρ, 1−ε, 1+ε)·Â)]` with
/// `ρ = exp(logp_new − logp_old)`, plus its diagnostics.
///
/// The gradient flows through `logp_new` only; outside the clip range the clipped branch has
/// zero gradient (as `torch.clamp`).
///
/// # Shapes
/// `logp_new`: `[B]` (joint log-prob of the action: summed over the UAV action dims),
/// `logp_old`, `adv`: `[B]` → loss `[]`.
pub fn clipped_surrogate<T: Tape<f32, Cpu>>(
    logp_new: Tn<(usize,), T>,
    logp_old: &Tn<(usize,)>,
    adv: &Tn<(usize,)>,
    eps: f32,
) -> (Tn<(), T>, SurrogateStats) {
    let (ratio, rp) = fan((logp_new - logp_old.clone()).exp());
    let stats = surrogate_stats(&rp.as_vec(), eps);
    let unclipped = ratio * adv.clone();
    let clipped = rp.retaped::<T>().clamp(1.0 - eps, 1.0 + eps) * adv.clone();
    (unclipped.minimum(clipped).negate().mean(), stats)
}

fn surrogate_stats(ratio: &[f32], eps: f32) -> SurrogateStats {
    let n = ratio.len().max(1) as f64;
    let kl = ratio
        .iter()
        .map(|&r| (r as f64 - 1.0) - (r as f64).ln())
        .sum::<f64>();
    let clipped = ratio.iter().filter(|&&r| (r - 1.0).abs() > eps).count();
    SurrogateStats {
        approx_kl: kl / n,
        clip_frac: clipped as f64 / n,
    }
}

/// Actor loss `mean_b[−min(ρÂ, clip(ρ)Â) − c_ent·H]` (§5.4).
///
/// # Shapes
/// `logp_new`, `entropy`: `[B]` with the same tape lineage (from one forward pass);
/// `logp_old`, `adv`: `[B]` → `[]`.
pub fn actor_loss<T: Tape<f32, Cpu>>(
    logp_new: Tn<(usize,), T>,
    entropy: Tn<(usize,), T>,
    logp_old: &Tn<(usize,)>,
    adv: &Tn<(usize,)>,
    eps: f32,
    entropy_coef: f32,
) -> (Tn<(), T>, SurrogateStats) {
    let (surr, stats) = clipped_surrogate(logp_new, logp_old, adv, eps);
    (surr - (entropy * entropy_coef).mean(), stats)
}

/// Critic loss `mean_b (V − R)² + l2·Σ_W ‖W‖²` over the critic's weight matrices (biases
/// excluded; no value clipping), §5.4.
///
/// # Shapes
/// `values`: `[B]` (from `critic.forward_flat`), `targets`: `[B]` → `[]`.
pub fn critic_loss<T: Tape<f32, Cpu>>(
    values: Tn<(usize,), T>,
    targets: &Tn<(usize,)>,
    critic: &HeadNet,
    l2: f32,
) -> Tn<(), T> {
    let mut loss = (values - targets.clone()).square().mean();
    if l2 != 0.0 {
        for l in critic.layers() {
            loss = loss + l.w.retaped::<T>().square().sum::<(), _>() * l2;
        }
    }
    loss
}

/// Mean squared error `mean_b (V − R)²` alone (the learners add the L2 term's analytic
/// gradient, `optim::add_l2`; a test there checks the sum against [`critic_loss`]).
///
/// # Shapes
/// `values`, `targets`: `[B]` → `[]`.
pub fn value_mse<T: Tape<f32, Cpu>>(values: Tn<(usize,), T>, targets: &Tn<(usize,)>) -> Tn<(), T> {
    (values - targets.clone()).square().mean()
}

/// Per-sample log-probabilities and entropies `([B], [B])` from one forward pass.
pub type LogProbEntropy<T> = (Tn<(usize,), T>, Tn<(usize,), T>);

/// UAV policy evaluation: joint log-prob `Σ_d ln Beta(a_d; α_d, β_d)` and entropy
/// `Σ_d H(Beta_d)` per sample, from one forward pass.
///
/// # Shapes
/// `obs`: `[B, obs]`, `actions`: `[B, A]` (values in (0, 1)) → (`[B]`, `[B]`).
pub fn uav_log_prob_entropy<T: Tape<f32, Cpu>>(
    actor: &UavActor,
    obs: Batch<T>,
    actions: &Batch,
) -> LogProbEntropy<T> {
    let (a, b) = actor.forward(obs);
    let (a, ap) = fan(a);
    let (b, bp) = fan(b);
    let logp = beta_log_prob(a, b, actions).sum::<(usize,), Axis<1>>();
    let ent = beta_entropy(ap.retaped::<T>(), bp.retaped::<T>()).sum::<(usize,), Axis<1>>();
    (logp, ent)
}

/// UGV policy evaluation under `mask`: log-prob of the taken actions and entropy per sample.
/// Pass [`CategoricalMask::all_valid`] for the reference's unmasked update (§11.A.6).
///
/// # Shapes
/// `obs`: `[B, obs]`, `actions`: `[B]` → (`[B]`, `[B]`).
///
/// # Errors
/// As [`CategoricalMask::log_prob_of`] (e.g. an action the mask forbids).
pub fn ugv_log_prob_entropy<T: Tape<f32, Cpu>>(
    actor: &HeadNet,
    obs: Batch<T>,
    actions: &[usize],
    mask: &CategoricalMask,
) -> Result<LogProbEntropy<T>, LearnError> {
    let (lp, lpp) = fan(mask.log_probs(actor.forward(obs)));
    let logp = mask.log_prob_of(lp, actions)?;
    Ok((logp, categorical_entropy(lpp.retaped::<T>())))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::oracle::nets::{ugv_actor, Activation, Dense, NetGrads, Trunk};

    fn t1(dev: &Cpu, v: &[f32]) -> Tn<(usize,)> {
        dev.tensor_from_vec(v.to_vec(), (v.len(),))
    }

    /// ε = 0.2, logp_old = 0, logp_new = ln ρ:
    /// | ρ   | Â  | ρÂ   | clip(ρ)Â | min  | term | d term / d logp_new (÷5)      |
    /// | 1.1 | 2  | 2.2  | 2.2      | 2.2  | −2.2 | −ρÂ = −2.2 → −0.44 (inside)   |
    /// | 1.5 | 1  | 1.5  | 1.2      | 1.2  | −1.2 | 0 (clipped, above, Â > 0)     |
    /// | 0.5 | −1 | −0.5 | −0.8     | −0.8 | 0.8  | 0 (clipped, below, Â < 0)     |
    /// | 1.5 | −2 | −3   | −2.4     | −3   | 3    | −ρÂ = 3 → 0.6 (unclipped wins)|
    /// | 0.5 | 3  | 1.5  | 2.4      | 1.5  | −1.5 | −ρÂ = −1.5 → −0.3             |
    /// loss = (−2.2 − 1.2 + 0.8 + 3 − 1.5)/5 = −0.22; clip fraction 4/5;
    /// approx-KL = mean(ρ − 1 − ln ρ) = (0.0046898 + 2·0.0945349 + 2·0.1931472)/5 = 0.1160108.
    #[test]
    fn clipped_surrogate_hand_example() {
        let dev = Cpu::default();
        let ratios = [1.1f32, 1.5, 0.5, 1.5, 0.5];
        let lp_new = t1(&dev, &ratios.map(f32::ln));
        let lp_old = t1(&dev, &[0.0; 5]);
        let adv = t1(&dev, &[2.0, 1.0, -1.0, -2.0, 3.0]);
        let (loss, stats) = clipped_surrogate(lp_new.leaky_trace(), &lp_old, &adv, CLIP_EPS);
        assert!((loss.array() - -0.22).abs() < 1e-6, "{}", loss.array());
        let g = loss.backward().get(&lp_new).as_vec();
        let want = [-0.44, 0.0, 0.0, 0.6, -0.3];
        for (a, b) in g.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{g:?}");
        }
        assert!((stats.clip_frac - 0.8).abs() < 1e-12);
        assert!(
            (stats.approx_kl - 0.116_010_8).abs() < 1e-6,
            "{}",
            stats.approx_kl
        );
    }

    /// Entropy bonus: H = [1, 2, 3, 4, 5], c = 0.01 → loss = −0.22 − 0.01·3 = −0.25, and
    /// d loss / d H_i = −0.01/5 = −0.002.
    #[test]
    fn actor_loss_adds_entropy_bonus() {
        let dev = Cpu::default();
        let ratios = [1.1f32, 1.5, 0.5, 1.5, 0.5];
        let lp_new = t1(&dev, &ratios.map(f32::ln));
        let ent = t1(&dev, &[1.0, 2.0, 3.0, 4.0, 5.0]);
        let lp_old = t1(&dev, &[0.0; 5]);
        let adv = t1(&dev, &[2.0, 1.0, -1.0, -2.0, 3.0]);
        let lp_t = lp_new.leaky_trace();
        let ent_t = ent.retaped::<OwnedTape<f32, Cpu>>();
        let (loss, _) = actor_loss(lp_t, ent_t, &lp_old, &adv, CLIP_EPS, 0.01);
        assert!((loss.array() - -0.25).abs() < 1e-6);
        let g = loss.backward().get(&ent).as_vec();
        assert!(g.iter().all(|x| (x + 0.002).abs() < 1e-7), "{g:?}");
    }

    /// V(x) = 3·tanh(2·tanh(1·x)) + 0.5, so V(0) = 0.5; target 1.5 → (V − R)² = 1;
    /// L2 = 1e-3·(1² + 2² + 3²) = 0.014 → loss 1.014. dL/d b_head = 2(V − R) = −2 (no L2 on
    /// biases); dL/d w_head = 2(V − R)·tanh(0) + 2·1e-3·3 = 0.006.
    #[test]
    fn critic_loss_hand_example() {
        let dev = Cpu::default();
        let d = |w: f32, b: f32| Dense::from_row_major(&dev, 1, 1, &[w], &[b]).unwrap();
        let net = HeadNet {
            trunk: Trunk {
                l0: d(1.0, 0.0),
                l1: d(2.0, 0.0),
                activation: Activation::Tanh,
            },
            head: d(3.0, 0.5),
        };
        let x: Batch = dev.tensor_from_vec(vec![0.0], (1, 1));
        let v = net.forward_flat(x.trace(net.alloc_grads()));
        let loss = critic_loss(v, &t1(&dev, &[1.5]), &net, CRITIC_L2);
        assert!((loss.array() - 1.014).abs() < 1e-6, "{}", loss.array());
        let g = NetGrads::collect(&net, &loss.backward());
        assert!((g.layers[2].1[0] - -2.0).abs() < 1e-6);
        assert!((g.layers[2].0[0] - 0.006).abs() < 1e-6);
        // l0.w: dV/dw0 = 3·(1 − tanh²(0))·2·(1 − tanh²(0))·x = 0 at x = 0, plus 2·1e-3·1.
        assert!((g.layers[0].0[0] - 0.002).abs() < 1e-7);
    }

    /// UAV joint log-prob and entropy are the per-dimension sums of the Beta quantities
    /// (closed form at α = β = 1: log-density 0 and entropy 0, checked through a zero network).
    #[test]
    fn policy_evaluation_sums_over_action_dims() {
        let dev = Cpu::default();
        let actor = UavActor::new(&dev, 3, 4, 2, 1);
        let obs: Batch = dev.tensor_from_vec(vec![0.2, -0.1, 0.4, 1.0, 0.0, -1.0], (2, 3));
        let act: Batch = dev.tensor_from_vec(vec![0.3, 0.8, 0.5, 0.1], (2, 2));
        let (lp, ent) = uav_log_prob_entropy(&actor, obs.clone(), &act);
        let (a, b) = actor.forward(obs.clone());
        let (a, b) = (a.as_vec(), b.as_vec());
        let (lp, ent) = (lp.as_vec(), ent.as_vec());
        let av = act.as_vec();
        for r in 0..2 {
            let mut wl = 0.0;
            let mut we = 0.0;
            for d in 0..2 {
                let i = r * 2 + d;
                wl += crate::learn::dist::beta_log_prob_f64(a[i] as f64, b[i] as f64, av[i] as f64);
                we += crate::learn::dist::beta_entropy_f64(a[i] as f64, b[i] as f64);
            }
            assert!((lp[r] as f64 - wl).abs() < 1e-5 && (ent[r] as f64 - we).abs() < 1e-5);
        }
        let ugv = ugv_actor(&dev, 3, 4, 3, 2);
        let mask = CategoricalMask::new(&dev, &[1., 1., 0., 1., 0., 1.], 2, 3).unwrap();
        assert!(ugv_log_prob_entropy(&ugv, obs.clone(), &[2, 0], &mask).is_err());
        let (lp, ent) = ugv_log_prob_entropy(&ugv, obs, &[1, 2], &mask).unwrap();
        assert!(lp.as_vec().iter().all(|&v| v < 0.0));
        assert!(ent
            .as_vec()
            .iter()
            .all(|&h| h > 0.0 && h <= 2f32.ln() + 1e-6));
    }
}
