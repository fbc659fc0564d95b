//! i-EOI (ALGORITHMS.md §6): the identity classifier p_μ(k | o) shared by all agents, its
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

use super::bank::{BankScratch, FlatAdam, Hidden, MlpBank};
use super::heads::{eoi_loss, softmax_row};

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
    pub opt: FlatAdam,
}

impl Eoi {
    /// A fresh classifier for `k` agents.
    pub fn new(obs_dim: usize, width: usize, k: usize, lr: f32, seed: u64) -> Self {
        let net = MlpBank::new(1, obs_dim, width, k, Hidden::Relu, seed);
        Self {
            opt: FlatAdam::new(net.num_params(), lr),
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

    /// Intrinsic rewards `r_in^k[i] = p(k | o^k_i)` (softmax over agents) for every agent k.
    ///
    /// # Shapes
    /// `obs[k]`: `[N][obs]` → `[K][N]`.
    pub fn intrinsic(&self, obs: &[Vec<f32>]) -> Vec<Vec<f32>> {
        let d = self.net.d;
        let kn = self.net.out;
        let mut s = BankScratch::default();
        let mut p = vec![0.0f64; kn];
        obs.iter()
            .enumerate()
            .map(|(k, o)| {
                let n = o.len() / d;
                let mut r = Vec::with_capacity(n);
                for start in (0..n).step_by(512) {
                    let b = (n - start).min(512);
                    self.net.forward(&o[start * d..(start + b) * d], b, &mut s);
                    for row in s.y.chunks(kn) {
                        softmax_row(row, &mut p);
                        r.push(p[k] as f32);
                    }
                }
                r
            })
            .collect()
    }

    /// The full posterior `p(· | o)` over agents for each row of `obs` (`[N][obs]` →
    /// `[N][K]`), e.g. for checking that it sums to 1.
    pub fn posterior(&self, obs: &[f32]) -> Vec<f64> {
        let d = self.net.d;
        let n = obs.len() / d;
        let mut s = BankScratch::default();
        self.net.forward(obs, n, &mut s);
        let kn = self.net.out;
        let mut out = vec![0.0; n * kn];
        for (row, o) in s.y.chunks(kn).zip(out.chunks_mut(kn)) {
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
        let r = eoi.intrinsic(&obs);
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
}
