//! Vectorised rollouts (docs/algorithms.md §2, §4): E environments in lock-step, batched actor
//! forward passes per agent, per-env seeded action sampling, and the fragment buffer the
//! update reads.
//!
//! # Determinism
//! Every env has its own ChaCha8 stream (derived from the master seed and the env index), and
//! the draws of one env happen in a fixed order (agents in index order), so the parallel
//! schedule (rayon over agents for the forward passes, over envs for sampling and stepping)
//! cannot change a single bit.
//!
//! # Buffer layout
//! Sample `i = t·E + e` (time-major, [`gae`](super::gae) layout). Per agent k: `obs[k]` and
//! `next_obs[k]` `[N][obs]`, `logp[k]` `[N]`, UAV actions `act_u[k]` `[N][2]`, UGV actions
//! `act_g[k]` `[N]` and masks `masks[k]` `[N][n]`, reward streams `reward`, `nei`, `uav`, `ugv`
//! `[N]`; shared: `global` and `dones` `[N]`. `next_obs` of a done transition is the terminal
//! observation (the reset happens afterwards, explicitly).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::agent::{AgentKind, Learner};
use super::dist::{masked_probs, uav_alpha_beta, BETA_SAMPLE_EPS};
use super::mlp::BankScratch;
use crate::sim::replay::ActionRow;
use crate::sim::{Env, StepError};

/// A ChaCha8 generator's full position, for checkpoints.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    seed: [u8; 32],
    stream: u64,
    word_pos: [u64; 2],
}

impl RngState {
    /// Captures `rng`.
    pub fn of(rng: &ChaCha8Rng) -> Self {
        let w = rng.get_word_pos();
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: [w as u64, (w >> 64) as u64],
        }
    }

    /// Rebuilds the generator at the captured position.
    pub fn restore(&self) -> ChaCha8Rng {
        let mut r = ChaCha8Rng::from_seed(self.seed);
        r.set_stream(self.stream);
        r.set_word_pos(self.word_pos[0] as u128 | (self.word_pos[1] as u128) << 64);
        r
    }
}

/// The actions of one env for one step, with what the buffer keeps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EnvActions {
    /// UAV actions as given to the env.
    pub uav: Vec<[f64; 2]>,
    /// UGV candidate indices.
    pub ugv: Vec<usize>,
    /// UAV actions as stored (f32, exactly the values given to the env).
    pub act_u: Vec<f32>,
    /// Log-prob of each agent's action under the behaviour policy.
    pub logp: Vec<f32>,
}

/// Runs each agent's actor on its observations in every env: `ys[k]` is `[E][out]`. An actor
/// wider than the observation (shared parameters) gets the agent's one-hot id among the
/// vehicles of its type appended.
pub fn actor_outputs(agents: &[Learner], envs: &[Env]) -> Vec<Vec<f32>> {
    agents
        .par_iter()
        .enumerate()
        .map(|(k, a)| {
            let (obs_d, index) = envs.first().map_or((a.actor.d, 0), |e| {
                (e.obs_dim(), super::agent::kind_of(e.scenario(), k).1)
            });
            let id_w = a.actor.d.saturating_sub(obs_d);
            let mut x: Vec<f32> = Vec::with_capacity(envs.len() * a.actor.d);
            for e in envs {
                x.extend_from_slice(e.observation(k));
                super::agent::push_one_hot(&mut x, index, id_w);
            }
            let mut s = BankScratch::default();
            a.actor.forward(&x, envs.len(), &mut s);
            s.y
        })
        .collect()
}

/// How [`choose`] decides: draw from the policy, or summarise it deterministically.
#[derive(Debug)]
pub enum Decision<'a> {
    /// Beta samples clamped to `[1e-6, 1 − 1e-6]` and masked categorical samples, from `rng`.
    Sample(&'a mut ChaCha8Rng),
    /// A deterministic rule; the UGVs take the masked argmax under every rule.
    Deterministic(DetRule),
}

impl Decision<'_> {
    /// The same decision for one more step (a shorter borrow of the generator).
    pub fn reborrow(&mut self) -> Decision<'_> {
        match self {
            Decision::Sample(r) => Decision::Sample(r),
            Decision::Deterministic(d) => Decision::Deterministic(*d),
        }
    }
}

/// A deterministic summary of a UAV's two Beta distributions (heading `a₀`, speed `a₁`).
/// [`DetRule::CircularMean`] is what the exported blobs, the firmware and `agsc fly` compute;
/// the others exist so that `agsc eval --det-rule` can compare rules on trained runs
/// (RESULTS.md, "The flown action rule").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum DetRule {
    /// Heading: the circular mean of its Beta (`agsc_infer::mlp::beta_circular_mean`); speed:
    /// the Beta mean α/(α+β). The flown rule: what the blobs, the firmware and `agsc fly`
    /// compute (blob head `BetaCircularMean`).
    #[default]
    CircularMean,
    /// Both components: the Beta mean (blob head `BetaMean`, blob versions ≤ 2), which
    /// ignores that heading 0 and heading 1 are the same direction.
    Mean,
    /// Both components: the Beta mode (α−1)/(α+β−2), the most likely value — on the circle as
    /// on the interval, since a₀ ↦ 2π·a₀ is linear (`dist::beta_mode_f64`).
    Mode,
}

/// Chooses env `e`'s actions from the actor outputs ([`Decision`]); the log-probs are those
/// of the chosen actions under the policy, whichever way they were chosen.
pub fn choose(
    agents: &[Learner],
    ys: &[Vec<f32>],
    env: &Env,
    e: usize,
    mut decision: Decision<'_>,
    out: &mut EnvActions,
) {
    super::mlp::flush_denormals();
    let sc = env.scenario();
    out.uav.clear();
    out.ugv.clear();
    out.act_u.clear();
    out.logp.clear();
    let mut probs = Vec::new();
    for (k, a) in agents.iter().enumerate() {
        let w = a.actor.out;
        let row = &ys[k][e * w..(e + 1) * w];
        match a.kind {
            AgentKind::Uav => {
                let mut lp = 0.0;
                let mut act = [0.0f64; 2];
                for (j, aj) in act.iter_mut().enumerate() {
                    let (al, be) = uav_alpha_beta(row, j);
                    let x = match &mut decision {
                        // The onboard runtime's sampler (`agsc_infer::sample`): one
                        // implementation of the Beta draw for training, evaluation and flight;
                        // it clamps to [SAMPLE_EPS, 1 − SAMPLE_EPS] = the BETA_SAMPLE_EPS range.
                        Decision::Sample(r) => agsc_infer::sample::beta(al as f32, be as f32, r),
                        // The rule the exported blobs fly (`Head::BetaCircularMean`): the
                        // heading's circular mean, the speed's Beta mean; one implementation.
                        Decision::Deterministic(DetRule::CircularMean) if j == 0 => {
                            let a = row.len() / 2;
                            agsc_infer::mlp::beta_circular_mean(row[0], row[a])
                        }
                        Decision::Deterministic(DetRule::Mode) => {
                            super::dist::beta_mode_f64(al, be) as f32
                        }
                        Decision::Deterministic(_) => ((al / (al + be)) as f32).clamp(0.0, 1.0),
                    };
                    out.act_u.push(x);
                    *aj = x as f64;
                    let xs = (x as f64).clamp(BETA_SAMPLE_EPS as f64, 1.0 - BETA_SAMPLE_EPS as f64);
                    lp += super::dist::beta_log_prob_f64(al, be, xs);
                }
                out.uav.push(act);
                out.logp.push(lp as f32);
            }
            AgentKind::Ugv => {
                let g = k - sc.num_uav;
                let mask = env.mask(g);
                probs.resize(w, 0.0f32);
                masked_probs(row, mask, &mut probs);
                let choice = match &mut decision {
                    // The onboard runtime's masked categorical (one uniform against the
                    // cumulative softmax weights); a non-finite logit (a diverged actor) stays.
                    Decision::Sample(r) => {
                        agsc_infer::sample::masked_categorical(row, mask, r).unwrap_or(0)
                    }
                    Decision::Deterministic(_) => {
                        let mut best = None::<(usize, f32)>;
                        for (j, (&p, &ok)) in probs.iter().zip(mask).enumerate() {
                            if ok && best.is_none_or(|(_, bp)| p > bp) {
                                best = Some((j, p));
                            }
                        }
                        best.map_or(0, |(j, _)| j)
                    }
                };
                out.ugv.push(choice);
                out.logp.push((probs[choice] as f64).ln() as f32);
            }
        }
    }
}

/// The rollout fragment (module docs for the layout).
#[derive(Debug, Clone, Default)]
pub struct Rollout {
    /// Vectorised steps stored so far.
    pub len: usize,
    /// Number of envs E.
    pub n_envs: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Per agent: observations.
    pub obs: Vec<Vec<f32>>,
    /// Per agent: next observations.
    pub next_obs: Vec<Vec<f32>>,
    /// Per agent: UAV actions (empty for UGVs).
    pub act_u: Vec<Vec<f32>>,
    /// Per agent: UGV actions (empty for UAVs).
    pub act_g: Vec<Vec<u8>>,
    /// Per agent: UGV masks (empty for UAVs).
    pub masks: Vec<Vec<bool>>,
    /// Per agent: behaviour log-probs.
    pub logp: Vec<Vec<f32>>,
    /// Per agent: extrinsic rewards.
    pub reward: Vec<Vec<f32>>,
    /// Per agent: mean neighbour reward.
    pub nei: Vec<Vec<f32>>,
    /// Per agent: mean UAV-neighbour reward.
    pub uav: Vec<Vec<f32>>,
    /// Per agent: mean UGV-neighbour reward.
    pub ugv: Vec<Vec<f32>>,
    /// Mean reward over agents.
    pub global: Vec<f32>,
    /// Episode-end flags.
    pub dones: Vec<bool>,
}

impl Rollout {
    /// An empty buffer for `k` agents.
    pub fn new(k: usize, n_envs: usize, obs_dim: usize) -> Self {
        Self {
            len: 0,
            n_envs,
            obs_dim,
            obs: vec![Vec::new(); k],
            next_obs: vec![Vec::new(); k],
            act_u: vec![Vec::new(); k],
            act_g: vec![Vec::new(); k],
            masks: vec![Vec::new(); k],
            logp: vec![Vec::new(); k],
            reward: vec![Vec::new(); k],
            nei: vec![Vec::new(); k],
            uav: vec![Vec::new(); k],
            ugv: vec![Vec::new(); k],
            global: Vec::new(),
            dones: Vec::new(),
        }
    }

    /// Samples stored, `len·E`.
    pub fn samples(&self) -> usize {
        self.len * self.n_envs
    }

    /// Empties the buffer (keeps the allocations).
    pub fn clear(&mut self) {
        self.len = 0;
        for v in [
            &mut self.obs,
            &mut self.next_obs,
            &mut self.act_u,
            &mut self.logp,
            &mut self.reward,
            &mut self.nei,
            &mut self.uav,
            &mut self.ugv,
        ] {
            v.iter_mut().for_each(Vec::clear);
        }
        self.act_g.iter_mut().for_each(Vec::clear);
        self.masks.iter_mut().for_each(Vec::clear);
        self.global.clear();
        self.dones.clear();
    }
}

/// The E training environments with their sampling streams and the per-episode action history
/// (which makes the rollout state resumable: reset + replay reproduces every env exactly).
#[derive(Debug, Clone)]
pub struct VecEnv {
    /// The environments.
    pub envs: Vec<Env>,
    /// One sampling stream per env.
    pub rngs: Vec<ChaCha8Rng>,
    /// Seed each env was last reset with.
    pub reset_seeds: Vec<u64>,
    /// Actions of the current episode, per env.
    pub history: Vec<Vec<ActionRow>>,
    /// Extrinsic return of the current episode, summed over agents, per env.
    pub ep_return: Vec<f64>,
}

impl VecEnv {
    /// `n` copies of `template` with sampling streams derived from `seed`.
    pub fn new(template: &Env, n: usize, seed: u64) -> Self {
        Self {
            envs: vec![template.clone(); n],
            rngs: (0..n)
                .map(|e| {
                    let mut r = ChaCha8Rng::seed_from_u64(super::agent::mix_seed(seed, 300));
                    r.set_stream(e as u64);
                    r
                })
                .collect(),
            reset_seeds: vec![0; n],
            history: vec![Vec::new(); n],
            ep_return: vec![0.0; n],
        }
    }

    /// Resets env `e` with `seed` and forgets its episode.
    pub fn reset(&mut self, e: usize, seed: u64) {
        self.envs[e].reset(seed);
        self.reset_seeds[e] = seed;
        self.history[e].clear();
        self.ep_return[e] = 0.0;
    }

    /// One stochastic vectorised step: actions for all agents in all envs, step, and append
    /// the transition to `buf`. Returns whether the envs are done (they run in lock-step).
    ///
    /// # Errors
    /// A [`StepError`] from an environment.
    pub fn step(&mut self, agents: &[Learner], buf: &mut Rollout) -> Result<bool, StepError> {
        let ys = actor_outputs(agents, &self.envs);
        let n_e = self.envs.len();
        let sc = *self.envs[0].scenario();
        let k_n = agents.len();
        // Observations and masks before the step.
        for k in 0..k_n {
            for env in &self.envs {
                buf.obs[k].extend_from_slice(env.observation(k));
            }
        }
        for g in 0..sc.num_ugv {
            for env in &self.envs {
                buf.masks[sc.num_uav + g].extend_from_slice(env.mask(g));
            }
        }
        let mut acts = vec![EnvActions::default(); n_e];
        let done: Vec<Result<bool, StepError>> = self
            .envs
            .par_iter_mut()
            .zip(self.rngs.par_iter_mut())
            .zip(acts.par_iter_mut())
            .enumerate()
            .map(|(e, ((env, rng), out))| {
                choose(agents, &ys, env, e, Decision::Sample(rng), out);
                env.step(&out.uav, &out.ugv)
            })
            .collect();
        let mut all_done = true;
        for d in done {
            all_done &= d?;
        }
        for (e, (env, a)) in self.envs.iter().zip(&acts).enumerate() {
            self.history[e].push(ActionRow {
                uav: a.uav.clone(),
                ugv: a.ugv.clone(),
            });
            self.ep_return[e] += env.rewards().iter().sum::<f64>();
        }
        for k in 0..k_n {
            for (env, a) in self.envs.iter().zip(&acts) {
                buf.next_obs[k].extend_from_slice(env.observation(k));
                buf.logp[k].push(a.logp[k]);
                buf.reward[k].push(env.rewards()[k] as f32);
                let aux = env.aux_rewards();
                buf.nei[k].push(aux.nei[k] as f32);
                buf.uav[k].push(aux.uav[k] as f32);
                buf.ugv[k].push(aux.ugv[k] as f32);
                if k < sc.num_uav {
                    buf.act_u[k].extend_from_slice(&a.act_u[2 * k..2 * k + 2]);
                } else {
                    buf.act_g[k].push(a.ugv[k - sc.num_uav] as u8);
                }
            }
        }
        for env in &self.envs {
            buf.global.push(env.aux_rewards().global as f32);
            buf.dones.push(env.done());
        }
        buf.len += 1;
        debug_assert_eq!(buf.dones.len(), buf.len * n_e);
        Ok(all_done)
    }

    /// Replays the stored histories after a restore: reset every env with its seed and step the
    /// recorded actions.
    ///
    /// # Errors
    /// A [`StepError`] if a recorded action is refused (a corrupt checkpoint).
    pub fn replay_histories(&mut self) -> Result<(), StepError> {
        for e in 0..self.envs.len() {
            self.envs[e].reset(self.reset_seeds[e]);
            let mut ret = 0.0;
            for row in &self.history[e] {
                self.envs[e].step(&row.uav, &row.ugv)?;
                ret += self.envs[e].rewards().iter().sum::<f64>();
            }
            self.ep_return[e] = ret;
        }
        Ok(())
    }
}
