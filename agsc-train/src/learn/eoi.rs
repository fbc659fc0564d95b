//! i-EOI (docs/algorithms.md §6): the identity classifier p_μ(k | o) shared by all agents, its
//! per-update training on next observations, and the intrinsic reward.
//!
//! * Training: the next observations `o′^k` of every agent k in the fragment (N·K samples)
//!   labelled k; one shuffled pass with minibatch 256; loss `(CE + ε·H(p)) / K` with ε = 0.1.
//! * Intrinsic reward (after the classifier update, on the current observation):
//!   `r_in^k = p_μ(k | o^k)` with the softmax over the **K agents** (decision on §11.A.1: the
//!   reference normalises over the E environments instead, which makes r_in average 1/E).

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::EoiReward;
use super::dist::softmax_row;
use super::losses::eoi_loss;
use super::mlp::{BankScratch, Hidden, MlpBank};
use super::optim::Adam;

/// Logged EOI quantities of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct EoiStats {
    /// Mean minibatch loss.
    pub loss: f64,
    /// Mean minibatch accuracy (argmax = true agent).
    pub accuracy: f64,
    /// Mean intrinsic reward over agents and samples.
    pub intrinsic_mean: f64,
}

/// The classifier and its optimiser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Eoi {
    /// `obs → w ReLU → w ReLU → K` logits.
    pub net: MlpBank,
    /// Its Adam.
    pub opt: Adam,
}

impl Eoi {
    /// A fresh classifier for `k` agents.
    pub fn new(obs_dim: usize, width: usize, k: usize, lr: f32, seed: u64) -> Self {
        let net = MlpBank::new(1, obs_dim, width, k, Hidden::Relu, seed);
        Self {
            opt: Adam::new(net.num_params(), lr),
            net,
        }
    }

    /// One epoch on the next observations (`next_obs[k]` is `[N][obs]`).
    pub fn train(
        &mut self,
        next_obs: &[Vec<f32>],
        eps: f64,
        minibatch: usize,
        rng: &mut ChaCha8Rng,
    ) -> EoiStats {
        let d = self.net.d;
        let n = next_obs.first().map_or(0, |v| v.len() / d);
        let mut order: Vec<u32> = (0..(n * next_obs.len()) as u32).collect();
        order.shuffle(rng);
        let mut s = BankScratch::default();
        let mut x = Vec::new();
        let mut labels = Vec::new();
        let mut dy = Vec::new();
        let mut grad = vec![0.0f32; self.net.num_params()];
        let (mut loss, mut acc, mut count) = (0.0, 0.0, 0usize);
        for chunk in order.chunks(minibatch) {
            x.clear();
            labels.clear();
            for &j in chunk {
                let (k, i) = (j as usize / n, j as usize % n);
                x.extend_from_slice(&next_obs[k][i * d..(i + 1) * d]);
                labels.push(k);
            }
            self.net.forward(&x, chunk.len(), &mut s);
            dy.resize(s.y.len(), 0.0);
            let (l, a) = eoi_loss(&s.y, &labels, eps, &mut dy);
            self.net.backward(&x, &dy, &mut s, &mut grad);
            self.opt.step(&mut self.net.params, &grad);
            loss += l;
            acc += a;
            count += 1;
        }
        let c = count.max(1) as f64;
        EoiStats {
            loss: loss / c,
            accuracy: acc / c,
            intrinsic_mean: 0.0,
        }
    }

    /// Intrinsic rewards of every agent k on its observations, `[K][N]`.
    ///
    /// * [`EoiReward::Agents`]: `r_in^k[i] = p(k | o^k_i)`, the softmax over agents.
    /// * [`EoiReward::Envs`]: the reference's `exp z_k(o^k_{t,e}) / Σ_{e'} exp z_k(o^k_{t,e'})`,
    ///   agent k's logit softmaxed over the `n_envs` environments of the same time step
    ///   (samples are time-major, `i = t·E + e`).
    ///
    /// # Shapes
    /// `obs[k]`: `[N][obs]` with `N` a multiple of `n_envs` → `[K][N]`.
    pub fn intrinsic(&self, obs: &[Vec<f32>], n_envs: usize, mode: EoiReward) -> Vec<Vec<f32>> {
        let kn = self.net.out;
        let mut p = vec![0.0f64; kn.max(n_envs)];
        obs.iter()
            .enumerate()
            .map(|(k, o)| {
                let logits = self.logits(o);
                match mode {
                    EoiReward::Agents => logits
                        .chunks(kn)
                        .map(|row| {
                            softmax_row(row, &mut p[..kn]);
                            p[k] as f32
                        })
                        .collect(),
                    EoiReward::Envs => {
                        let mut zk = vec![0.0f32; n_envs];
                        let mut r = Vec::with_capacity(logits.len() / kn);
                        for step in logits.chunks(kn * n_envs) {
                            let e = step.len() / kn;
                            for (z, row) in zk.iter_mut().zip(step.chunks(kn)) {
                                *z = row[k];
                            }
                            softmax_row(&zk[..e], &mut p[..e]);
                            r.extend(p[..e].iter().map(|&v| v as f32));
                        }
                        r
                    }
                }
            })
            .collect()
    }

    /// Classifier logits `[N][K]` of the rows of `obs` (`[N][obs]`), in blocks of 512.
    fn logits(&self, obs: &[f32]) -> Vec<f32> {
        let d = self.net.d;
        let n = obs.len() / d;
        let mut s = BankScratch::default();
        let mut out = Vec::with_capacity(n * self.net.out);
        for start in (0..n).step_by(512) {
            let b = (n - start).min(512);
            self.net
                .forward(&obs[start * d..(start + b) * d], b, &mut s);
            out.extend_from_slice(&s.y);
        }
        out
    }

    /// The full posterior `p(· | o)` over agents for each row of `obs` (`[N][obs]` →
    /// `[N][K]`), e.g. for checking that it sums to 1.
    pub fn posterior(&self, obs: &[f32]) -> Vec<f64> {
        let kn = self.net.out;
        let logits = self.logits(obs);
        let mut out = vec![0.0; logits.len()];
        for (row, o) in logits.chunks(kn).zip(out.chunks_mut(kn)) {
            softmax_row(row, o);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Agent k's observations carry a k-dependent feature: after a few epochs the classifier
    /// tells the agents apart; the posterior over agents sums to 1 per row; the intrinsic
    /// reward is [K][N] and equals the posterior's entry for the observing agent.
    #[test]
    fn classifier_learns_identities_and_rewards_are_posteriors() {
        let (k, n, d) = (3, 64, 5);
        let obs: Vec<Vec<f32>> = (0..k)
            .map(|a| {
                (0..n * d)
                    .map(|i| {
                        if i % d == a {
                            1.0
                        } else {
                            ((i * 31 % 17) as f32) / 17.0
                        }
                    })
                    .collect()
            })
            .collect();
        let mut eoi = Eoi::new(d, 16, k, 1e-2, 1);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let first = eoi.train(&obs, 0.1, 32, &mut rng);
        let mut last = first;
        for _ in 0..30 {
            last = eoi.train(&obs, 0.1, 32, &mut rng);
        }
        assert!(last.loss < first.loss, "{first:?} → {last:?}");
        assert!(last.accuracy > 0.95, "{last:?}");
        let r = eoi.intrinsic(&obs, 1, EoiReward::Agents);
        assert_eq!(r.len(), k);
        for (a, ra) in r.iter().enumerate() {
            assert_eq!(ra.len(), n);
            let post = eoi.posterior(&obs[a]);
            for (i, row) in post.chunks(k).enumerate() {
                assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-9);
                assert!((row[a] as f32 - ra[i]).abs() < 1e-6);
            }
            assert!(ra.iter().all(|&p| p > 0.5), "agent {a} recognised");
        }
    }

    /// The reference's normalisation: per agent and time step the rewards over the E envs are
    /// the softmax of that agent's logits over those envs (checked against the logits), so
    /// they sum to 1 per step and average 1/E.
    #[test]
    fn envs_normalisation_sums_to_one_per_step() {
        let (k, e, t, d) = (2, 4, 3, 3);
        let n = t * e;
        let obs: Vec<Vec<f32>> = (0..k)
            .map(|a| {
                (0..n * d)
                    .map(|i| ((i * 7 + a * 5) % 11) as f32 / 11.0)
                    .collect()
            })
            .collect();
        let eoi = Eoi::new(d, 8, k, 1e-2, 3);
        let r = eoi.intrinsic(&obs, e, EoiReward::Envs);
        for (a, ra) in r.iter().enumerate() {
            assert_eq!(ra.len(), n);
            for step in 0..t {
                let row = &ra[step * e..(step + 1) * e];
                let sum: f32 = row.iter().sum();
                assert!((sum - 1.0).abs() < 1e-5, "agent {a} step {step}: {sum}");
                // Direct check against the logits of this step.
                let z: Vec<f32> = (0..e)
                    .map(|j| eoi.logits(&obs[a][(step * e + j) * d..(step * e + j + 1) * d])[a])
                    .collect();
                let zmax = z.iter().cloned().fold(f32::MIN, f32::max);
                let den: f32 = z.iter().map(|v| (v - zmax).exp()).sum();
                for (j, &v) in row.iter().enumerate() {
                    assert!(((z[j] - zmax).exp() / den - v).abs() < 1e-5);
                }
            }
        }
    }
}
