//! One agent's learner: actor, fused critics, optimisers, LCF and (MAPPO) value normaliser,
//! and its part of an update (docs/algorithms.md §5.1 steps 5–12): GAE per reward stream, advantage
//! combination and normalisation, K PPO epochs (actor, then the critic bank, per minibatch),
//! and W LCF meta-gradient epochs.
//!
//! Agents share nothing inside an update except the (pre-drawn) permutations, so the trainer
//! runs them in parallel and the result does not depend on thread scheduling.

use serde::{Deserialize, Serialize};

use super::config::{Coop, TrainConfig};
use super::dist::{uav_logp_entropy, ugv_logp_entropy};
use super::gae::{gae, moments, normalize, GaeParams};
use super::lcf::{lcf_scale, CoStreams, Lcf, LcfKind};
use super::losses::{
    explained_variance, mse, ppo_coefficients, uav_backprop, ugv_backprop, ActorStats,
};
use super::mlp::{BankScratch, Hidden, MlpBank, NzIndex};
use super::optim::{clip_to, Adam};
use super::LearnError;

/// Vehicle type of an agent: the policy blob's (UAV: Beta actor over heading and speed; UGV:
/// masked categorical actor over the candidate nodes). One type, so a learner's agents and their
/// exported blobs cannot disagree; its serde form (variant index / name) is what checkpoints held
/// when the trainer had a copy of its own.
pub use agsc_core::blob::AgentKind;

/// The vehicle type of agent `k` (agent order `uav1..uavU, ugv1..ugvG`) and its index among
/// the vehicles of that type.
pub fn kind_of(sc: &agsc_core::Scenario, k: usize) -> (AgentKind, usize) {
    if k < sc.num_uav {
        (AgentKind::Uav, k)
    } else {
        (AgentKind::Ugv, k - sc.num_uav)
    }
}

/// Width of the one-hot id appended to the network inputs of an agent of `kind`: the number of
/// vehicles of that type with `share_params`, else 0.
pub fn id_width(cfg: &TrainConfig, sc: &agsc_core::Scenario, kind: AgentKind) -> usize {
    match (cfg.share_params, kind) {
        (false, _) => 0,
        (true, AgentKind::Uav) => sc.num_uav,
        (true, AgentKind::Ugv) => sc.num_ugv,
    }
}

/// Appends the one-hot id `index` of width `width` to `x` (nothing when `width` is 0).
pub fn push_one_hot(x: &mut Vec<f32>, index: usize, width: usize) {
    x.extend((0..width).map(|j| if j == index { 1.0 } else { 0.0 }));
}

/// MAPPO's value normaliser (`ValueNorm` of Yu et al., "The Surprising Effectiveness of PPO in
/// Cooperative Multi-Agent Games", 2022): running mean and mean-square of the value targets with
/// decay β and a debiasing term; the critic regresses normalised targets and its outputs are
/// de-normalised before GAE. Here it is updated once per PPO update with all N λ-returns
/// (the MAPPO code updates it per minibatch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    /// Decay β (0.99999).
    pub beta: f64,
    running_mean: f64,
    running_mean_sq: f64,
    debias: f64,
}

impl ValueNorm {
    /// Fresh normaliser (mean 0, variance clamped to ≥ 1e-2 until data arrives).
    pub fn new(beta: f64) -> Self {
        Self {
            beta,
            running_mean: 0.0,
            running_mean_sq: 0.0,
            debias: 0.0,
        }
    }

    /// Debiased `(mean, variance)`; variance clamped to ≥ 1e-2 as in MAPPO.
    pub fn mean_var(&self) -> (f64, f64) {
        let d = self.debias.max(1e-5);
        let mean = self.running_mean / d;
        let var = (self.running_mean_sq / d - mean * mean).max(1e-2);
        (mean, var)
    }

    /// Folds a batch of targets into the running moments.
    pub fn update(&mut self, x: &[f32]) {
        let n = x.len().max(1) as f64;
        let m = x.iter().map(|&v| v as f64).sum::<f64>() / n;
        let sq = x.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n;
        let b = self.beta;
        self.running_mean = b * self.running_mean + (1.0 - b) * m;
        self.running_mean_sq = b * self.running_mean_sq + (1.0 - b) * sq;
        self.debias = b * self.debias + (1.0 - b);
    }

    /// `(x − mean)/std` in place.
    pub fn normalize(&self, x: &mut [f32]) {
        let (m, v) = self.mean_var();
        let s = v.sqrt();
        x.iter_mut().for_each(|y| *y = ((*y as f64 - m) / s) as f32);
    }

    /// `x·std + mean` in place.
    pub fn denormalize(&self, x: &mut [f32]) {
        let (m, v) = self.mean_var();
        let s = v.sqrt();
        x.iter_mut().for_each(|y| *y = (*y as f64 * s + m) as f32);
    }
}

/// An agent's networks and optimiser states (everything a checkpoint stores for it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Learner {
    /// Vehicle type.
    pub kind: AgentKind,
    /// Actor bank (one network; UAV head `[α…, β…]`, UGV head = logits).
    pub actor: MlpBank,
    /// Actor Adam.
    pub actor_opt: Adam,
    /// Critic bank in stream order: `[V]`, `[V, V_nei, V_global]` or `[V, V_uav, V_car, V_global]`.
    pub critics: MlpBank,
    /// Critic Adam.
    pub critic_opt: Adam,
    /// LCF (CoPO / h-CoPO).
    pub lcf: Option<Lcf>,
    /// Value normaliser of V (MAPPO).
    pub value_norm: Option<ValueNorm>,
}

/// A 64-bit mix (splitmix64) for deriving independent seeds from the master seed.
pub fn mix_seed(seed: u64, tag: u64) -> u64 {
    let mut z = seed ^ tag.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Learner {
    /// A fresh agent `k` of `kind` for network inputs of width `obs_dim` (the observation, plus
    /// the one-hot id of [`id_width`] with `share_params`) and `n_actions` UGV options.
    ///
    /// # Errors
    /// [`LearnError::Domain`] for unsupported initial h-CoPO angles.
    pub fn new(
        cfg: &TrainConfig,
        k: usize,
        kind: AgentKind,
        obs_dim: usize,
        n_actions: usize,
    ) -> Result<Self, LearnError> {
        let out = match kind {
            AgentKind::Uav => 4,
            AgentKind::Ugv => n_actions,
        };
        let w = cfg.width;
        let actor = MlpBank::new(
            1,
            obs_dim,
            w,
            out,
            Hidden::Tanh,
            mix_seed(cfg.seed, 100 + k as u64),
        );
        let c = cfg.algo.num_critics();
        let critics = MlpBank::new(
            c,
            obs_dim,
            w,
            1,
            Hidden::Tanh,
            mix_seed(cfg.seed, 200 + k as u64),
        );
        let mut lcf = match cfg.algo.coop() {
            Coop::None => None,
            Coop::Copo => Some(Lcf::copo()),
            Coop::Hcopo => Some(Lcf::hcopo(
                cfg.hcopo_phi_deg,
                cfg.hcopo_theta_deg,
                cfg.hcopo_sqrt2_scale,
            )?),
        };
        if let Some(l) = &mut lcf {
            l.set_lr(cfg.lcf_lr);
        }
        Ok(Self {
            kind,
            actor_opt: Adam::new(actor.num_params(), cfg.actor_lr),
            critic_opt: Adam::new(critics.num_params(), cfg.critic_lr),
            actor,
            critics,
            lcf,
            value_norm: cfg
                .algo
                .centralised()
                .then(|| ValueNorm::new(cfg.value_norm_beta)),
        })
    }
}

/// What one agent's update reads (all per-sample arrays are `[N]`-major, sample `i = t·E + e`).
#[derive(Debug, Clone, Copy)]
pub struct UpdateInputs<'a> {
    /// Fragment length T (vectorised steps).
    pub t_len: usize,
    /// Number of envs E.
    pub n_envs: usize,
    /// Actor input `[N][obs]`.
    pub obs: &'a [f32],
    /// Critic input at o `[N][obs]` (local obs or the union state).
    pub critic_x: &'a [f32],
    /// Critic input at o′ `[N][obs]`.
    pub critic_x_next: &'a [f32],
    /// UAV actions `[N][2]` (empty for a UGV).
    pub act_u: &'a [f32],
    /// UGV actions `[N]` (empty for a UAV).
    pub act_g: &'a [u8],
    /// UGV masks `[N][n]` of the state the action was taken in (empty for a UAV).
    pub masks: &'a [bool],
    /// Behaviour log-probs `[N]`.
    pub logp_old: &'a [f32],
    /// Reward streams in critic order (the first one already EOI-shaped).
    pub rewards: &'a [Vec<f32>],
    /// Done flags `[N]`.
    pub dones: &'a [bool],
    /// One permutation of `0..N` per PPO epoch (shared by all agents).
    pub perms: &'a [Vec<u32>],
    /// One permutation per LCF epoch.
    pub meta_perms: &'a [Vec<u32>],
    /// Entropy coefficient of this update.
    pub entropy_coef: f64,
}

/// Logged quantities of one agent's update (means over minibatches).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AgentStats {
    /// Clipped surrogate loss.
    pub actor_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL(old‖new).
    pub approx_kl: f64,
    /// Clip fraction.
    pub clip_frac: f64,
    /// Actor gradient norm before clipping.
    pub actor_grad_norm: f64,
    /// Critic MSE per critic (stream order), without the L2 term.
    pub critic_loss: Vec<f64>,
    /// Explained variance of V on its targets (before the update).
    pub explained_variance: f64,
    /// Mean raw own advantage.
    pub adv_mean: f64,
    /// φ after the update (degrees), if an LCF is trained.
    pub phi_deg: Option<f64>,
    /// θ (χ) after the update (degrees), h-CoPO only.
    pub theta_deg: Option<f64>,
    /// Mean meta-gradient dot product c = ⟨g1, g2⟩.
    pub meta_c: Option<f64>,
}

/// The actor's advantage of one update ([`Learner::actor_advantage`]).
struct ActorAdvantage {
    /// Normalised advantage the actor's surrogate uses.
    adv: Vec<f32>,
    /// Normalised global advantage (empty without an LCF).
    global: Vec<f32>,
    /// Scale of the LCF combination before normalisation (1 without an LCF).
    lcf_scale: f64,
}

/// Reusable minibatch buffers.
#[derive(Default)]
struct Mb {
    /// Nonzero index of all the update's observations (`UpdateInputs::obs`), built once; the
    /// minibatches' indexes are gathered from it.
    all_ix: NzIndex,
    obs: Vec<f32>,
    /// Nonzero index of `obs` (every actor pass of the minibatch, and the critics when they
    /// read the observations).
    ix: NzIndex,
    cx: Vec<f32>,
    /// Nonzero index of `cx`.
    cix: NzIndex,
    act_u: Vec<f32>,
    act_g: Vec<u8>,
    masks: Vec<bool>,
    logp_old: Vec<f32>,
    adv: Vec<f32>,
    adv_g: Vec<f32>,
    targets: Vec<f32>,
    logp: Vec<f64>,
    ent: Vec<f64>,
    coef: Vec<f64>,
    dy: Vec<f32>,
}

fn gather<T: Copy>(src: &[T], width: usize, idx: &[u32], out: &mut Vec<T>) {
    out.clear();
    for &i in idx {
        let i = i as usize;
        out.extend_from_slice(&src[i * width..(i + 1) * width]);
    }
}

impl Learner {
    /// Gathers the minibatch `idx` of what every policy evaluation needs: observations (and
    /// their nonzero index), stored log-probs and the actions (UGVs: with their masks).
    fn gather_policy_batch(
        &self,
        inp: &UpdateInputs,
        d: usize,
        n_act: usize,
        idx: &[u32],
        mb: &mut Mb,
    ) {
        gather(inp.obs, d, idx, &mut mb.obs);
        mb.ix.gather(&mb.all_ix, idx);
        gather(inp.logp_old, 1, idx, &mut mb.logp_old);
        match self.kind {
            AgentKind::Uav => gather(inp.act_u, 2, idx, &mut mb.act_u),
            AgentKind::Ugv => {
                gather(inp.act_g, 1, idx, &mut mb.act_g);
                gather(inp.masks, n_act, idx, &mut mb.masks);
            }
        }
    }

    /// Log-probs and entropies of the actor on a minibatch (fills `mb.logp`, `mb.ent`).
    fn policy_eval(&self, bank: &MlpBank, mb: &mut Mb, masked: bool, s: &mut BankScratch) {
        let b = mb.logp_old.len();
        bank.forward_indexed(&mb.obs, b, &mb.ix, s);
        mb.logp.resize(b, 0.0);
        mb.ent.resize(b, 0.0);
        match self.kind {
            AgentKind::Uav => uav_logp_entropy(&s.y, &mb.act_u, &mut mb.logp, &mut mb.ent),
            AgentKind::Ugv => ugv_logp_entropy(
                &s.y,
                masked.then_some(&mb.masks[..]),
                &mb.act_g,
                &mut mb.logp,
                &mut mb.ent,
            ),
        }
    }

    /// Gradient of `Σ coef·ln π + c_ent·Σ H` w.r.t. the bank's parameters (after
    /// [`Self::policy_eval`] with the same bank).
    fn policy_backprop(
        &self,
        bank: &MlpBank,
        mb: &mut Mb,
        masked: bool,
        c_ent: f64,
        s: &mut BankScratch,
        grad: &mut [f32],
    ) {
        mb.dy.resize(s.y.len(), 0.0);
        match self.kind {
            AgentKind::Uav => uav_backprop(&s.y, &mb.act_u, &mb.coef, c_ent, &mut mb.dy),
            AgentKind::Ugv => ugv_backprop(
                &s.y,
                masked.then_some(&mb.masks[..]),
                &mb.act_g,
                &mb.coef,
                c_ent,
                &mut mb.dy,
            ),
        }
        bank.backward_indexed(&mb.obs, &mb.dy, &mb.ix, s, grad);
    }

    /// This agent's part of one update (§5.1 steps 5–12), top to bottom: value targets and
    /// advantages of every reward stream, the actor's advantage, the PPO epochs, then the LCF
    /// meta-gradient.
    ///
    /// # Errors
    /// [`LearnError::Shape`] on inconsistent inputs.
    pub fn update(
        &mut self,
        cfg: &TrainConfig,
        inp: &UpdateInputs,
    ) -> Result<AgentStats, LearnError> {
        super::mlp::flush_denormals();
        let n = inp.t_len * inp.n_envs;
        let c = self.critics.c;
        super::check_len("reward streams", c, inp.rewards.len())?;
        super::check_len("obs", n * self.actor.d, inp.obs.len())?;
        super::check_len("critic input", n * self.critics.d, inp.critic_x.len())?;
        let mut s = BankScratch::default();
        let (adv, mut ret, mut stats) = self.stream_advantages(cfg, inp, &mut s)?;
        let actor = self.actor_advantage(cfg, &adv)?;
        if let Some(vn) = &mut self.value_norm {
            vn.update(&ret[0]);
            vn.normalize(&mut ret[0]);
        }
        let theta_old = (self.lcf.is_some() && !cfg.lcf_frozen).then(|| self.actor.clone());
        let mut mb = Mb::default();
        mb.all_ix.build(inp.obs, n, self.actor.d);
        self.ppo_epochs(cfg, inp, &actor.adv, &ret, &mut mb, &mut s, &mut stats);
        if let Some(old) = theta_old {
            stats.meta_c = self.lcf_meta_gradient(cfg, inp, &adv, &actor, &old, &mut mb, &mut s)?;
        }
        if let Some(l) = &self.lcf {
            stats.phi_deg = Some(l.phi_deg());
            if matches!(l.kind, LcfKind::Hcopo { .. }) {
                stats.theta_deg = Some(l.theta_deg());
            }
        }
        Ok(stats)
    }

    /// Values of o and o′ before the update (de-normalised for MAPPO) and GAE of every reward
    /// stream (§5.2): the raw advantages and returns per critic, and the statistics that need
    /// them (explained variance and mean advantage of the first critic).
    #[allow(clippy::type_complexity)]
    fn stream_advantages(
        &self,
        cfg: &TrainConfig,
        inp: &UpdateInputs,
        s: &mut BankScratch,
    ) -> Result<(Vec<Vec<f32>>, Vec<Vec<f32>>, AgentStats), LearnError> {
        let n = inp.t_len * inp.n_envs;
        let c = self.critics.c;
        let mut values = vec![vec![0.0f32; n]; c];
        let mut next_values = vec![vec![0.0f32; n]; c];
        for (x, out) in [
            (inp.critic_x, &mut values),
            (inp.critic_x_next, &mut next_values),
        ] {
            self.critics.forward(x, n, s);
            for (k, v) in out.iter_mut().enumerate() {
                v.copy_from_slice(&s.y[k * n..(k + 1) * n]);
            }
            if let Some(vn) = &self.value_norm {
                vn.denormalize(&mut out[0]);
            }
        }
        let gp = GaeParams {
            gamma: cfg.gamma,
            lambda: cfg.gae_lambda,
        };
        let mut adv = vec![vec![0.0f32; n]; c];
        let mut ret = vec![vec![0.0f32; n]; c];
        for k in 0..c {
            gae(
                &inp.rewards[k],
                &values[k],
                &next_values[k],
                inp.dones,
                inp.t_len,
                inp.n_envs,
                gp,
                &mut adv[k],
                &mut ret[k],
            )?;
        }
        let stats = AgentStats {
            explained_variance: explained_variance(&values[0], &ret[0])?,
            adv_mean: moments(&adv[0]).mean,
            ..AgentStats::default()
        };
        Ok((adv, ret, stats))
    }

    /// The actor's advantage (§5.3, §7.3): the RAW stream advantages combined by the LCF
    /// (CoPO / h-CoPO) or the agent's own, then normalised; with an LCF also the normalised
    /// global advantage and the scale of the combination (for the meta-gradient).
    fn actor_advantage(
        &self,
        cfg: &TrainConfig,
        adv: &[Vec<f32>],
    ) -> Result<ActorAdvantage, LearnError> {
        let n = adv[0].len();
        let mut out = ActorAdvantage {
            adv: vec![0.0f32; n],
            global: Vec::new(),
            lcf_scale: 1.0,
        };
        let global_stream = match (&self.lcf, cfg.algo.coop()) {
            (Some(lcf), Coop::Copo) => {
                lcf.co_advantage(
                    &CoStreams::Copo {
                        own: &adv[0],
                        nei: &adv[1],
                    },
                    &mut out.adv,
                )?;
                Some(2)
            }
            (Some(lcf), Coop::Hcopo) => {
                lcf.co_advantage(
                    &CoStreams::Hcopo {
                        own: &adv[0],
                        uav: &adv[1],
                        ugv: &adv[2],
                    },
                    &mut out.adv,
                )?;
                Some(3)
            }
            _ => {
                out.adv.copy_from_slice(&adv[0]);
                None
            }
        };
        let m = normalize(&mut out.adv);
        if let Some(g) = global_stream {
            out.lcf_scale = lcf_scale(m);
            out.global = adv[g].clone();
            normalize(&mut out.global);
        }
        Ok(out)
    }

    /// K epochs of minibatches (§5.4): per minibatch one actor step (clipped surrogate plus
    /// entropy bonus, grad-norm clip, Adam) and one step of the whole critic bank (MSE on the
    /// returns, optional L2); the critics step first, with the actor's gradient norm woven in.
    /// Fills the actor and critic statistics.
    #[allow(clippy::too_many_arguments)]
    fn ppo_epochs(
        &mut self,
        cfg: &TrainConfig,
        inp: &UpdateInputs,
        actor_adv: &[f32],
        ret: &[Vec<f32>],
        mb: &mut Mb,
        s: &mut BankScratch,
        stats: &mut AgentStats,
    ) {
        let (d, dc, c) = (self.actor.d, self.critics.d, self.critics.c);
        let (masked, n_act) = (cfg.mask_in_update, self.actor.out);
        let mut agrad = vec![0.0f32; self.actor.num_params()];
        let mut cgrad = vec![0.0f32; self.critics.num_params()];
        let weights = self.critics.weight_ranges();
        let mut closs = vec![0.0f64; c];
        let mut cdy = Vec::new();
        // The critics' scratch of their own: sharing the actor's, every critic pass grew (and
        // zeroed) the narrower actor's buffers again.
        let mut cs = BankScratch::default();
        // Without a central state the critics read the actor's input: one gather and one
        // nonzero index serve both.
        let shared_input = std::ptr::eq(inp.critic_x, inp.obs) && dc == d;
        let mut steps = 0usize;
        let mut acc = ActorStats::default();
        let mut gnorm = 0.0;
        for perm in inp.perms {
            for idx in perm.chunks(cfg.minibatch) {
                let b = idx.len();
                self.gather_policy_batch(inp, d, n_act, idx, mb);
                gather(actor_adv, 1, idx, &mut mb.adv);
                // Actor step.
                self.policy_eval(&self.actor, mb, masked, s);
                mb.coef.resize(b, 0.0);
                let st = ppo_coefficients(&mb.logp, &mb.logp_old, &mb.adv, cfg.clip, &mut mb.coef);
                let c_ent = -inp.entropy_coef / b as f64;
                self.policy_backprop(&self.actor, mb, masked, c_ent, s, &mut agrad);
                acc.surrogate += st.surrogate;
                acc.approx_kl += st.approx_kl;
                acc.clip_frac += st.clip_frac;
                acc.entropy += mb.ent.iter().sum::<f64>() / b as f64;
                // Critic bank step: all critics of the agent at once.
                let (cx, cix) = if shared_input {
                    (&mb.obs, &mb.ix)
                } else {
                    gather(inp.critic_x, dc, idx, &mut mb.cx);
                    mb.cix.build(&mb.cx, b, dc);
                    (&mb.cx, &mb.cix)
                };
                self.critics.forward_indexed(cx, b, cix, &mut cs);
                cdy.resize(c * b, 0.0);
                for k in 0..c {
                    gather(&ret[k], 1, idx, &mut mb.targets);
                    closs[k] += mse(
                        &cs.y[k * b..(k + 1) * b],
                        &mb.targets,
                        &mut cdy[k * b..(k + 1) * b],
                    );
                }
                self.critics
                    .backward_indexed(cx, &cdy, cix, &mut cs, &mut cgrad);
                // The actor's gradient norm is computed inside the critics' step (the two steps
                // are independent, so their order does not matter); then the actor's clip and
                // step.
                let norm = self.critic_opt.step_with_l2_and_norm(
                    &mut self.critics.params,
                    &cgrad,
                    &weights,
                    cfg.critic_l2,
                    &agrad,
                );
                gnorm += norm;
                clip_to(&mut agrad, norm, cfg.actor_grad_clip);
                self.actor_opt.step(&mut self.actor.params, &agrad);
                steps += 1;
            }
        }
        let inv = 1.0 / steps.max(1) as f64;
        stats.actor_loss = acc.surrogate * inv;
        stats.entropy = acc.entropy * inv;
        stats.approx_kl = acc.approx_kl * inv;
        stats.clip_frac = acc.clip_frac * inv;
        stats.actor_grad_norm = gnorm * inv;
        stats.critic_loss = closs.iter().map(|l| l * inv).collect();
    }

    /// W epochs of LCF meta-gradient steps (§7.4): per minibatch, the dot product of the
    /// global surrogate's gradient at θ_new with the gradient of ln π_old at θ_old, times the
    /// LCF gradient of the cooperative advantage. Returns the mean dot product (`None` without
    /// an LCF).
    #[allow(clippy::too_many_arguments)]
    fn lcf_meta_gradient(
        &mut self,
        cfg: &TrainConfig,
        inp: &UpdateInputs,
        adv: &[Vec<f32>],
        actor: &ActorAdvantage,
        old: &MlpBank,
        mb: &mut Mb,
        s: &mut BankScratch,
    ) -> Result<Option<f64>, LearnError> {
        let Some(mut lcf) = self.lcf.clone() else {
            return Ok(None);
        };
        let (d, masked, n_act) = (self.actor.d, cfg.mask_in_update, self.actor.out);
        let mut g1 = vec![0.0f32; self.actor.num_params()];
        let mut g2 = vec![0.0f32; self.actor.num_params()];
        let streams = match lcf.kind {
            LcfKind::Copo => CoStreams::Copo {
                own: &adv[0],
                nei: &adv[1],
            },
            LcfKind::Hcopo { .. } => CoStreams::Hcopo {
                own: &adv[0],
                uav: &adv[1],
                ugv: &adv[2],
            },
        };
        let (mut c_sum, mut count) = (0.0, 0usize);
        let mut idx_us = Vec::new();
        for perm in inp.meta_perms {
            for idx in perm.chunks(cfg.minibatch) {
                let b = idx.len();
                self.gather_policy_batch(inp, d, n_act, idx, mb);
                gather(&actor.global, 1, idx, &mut mb.adv_g);
                // g1: gradient of the global surrogate objective at θ_new. The loss gradient
                // of ppo_coefficients is −g1.
                self.policy_eval(&self.actor, mb, masked, s);
                mb.coef.resize(b, 0.0);
                ppo_coefficients(&mb.logp, &mb.logp_old, &mb.adv_g, cfg.clip, &mut mb.coef);
                self.policy_backprop(&self.actor, mb, masked, 0.0, s, &mut g1);
                // g2: gradient of mean_b ln π_old(a_b | o_b) at θ_old (joint log-prob).
                self.policy_eval(old, mb, masked, s);
                mb.coef.iter_mut().for_each(|v| *v = 1.0 / b as f64);
                self.policy_backprop(old, mb, masked, 0.0, s, &mut g2);
                let cdot = -g1
                    .iter()
                    .zip(&g2)
                    .map(|(&a, &b)| a as f64 * b as f64)
                    .sum::<f64>();
                idx_us.clear();
                idx_us.extend(idx.iter().map(|&i| i as usize));
                let g = lcf.l3_grad(&streams, &idx_us, actor.lcf_scale)?;
                lcf.meta_step(cdot, g);
                c_sum += cdot;
                count += 1;
            }
        }
        self.lcf = Some(lcf);
        Ok(Some(c_sum / count.max(1) as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// After one batch the debiased moments are the batch moments; normalise and
    /// de-normalise are inverse; the variance floor applies to constant targets.
    #[test]
    fn value_norm_tracks_and_inverts() {
        let mut vn = ValueNorm::new(0.99999);
        let x: Vec<f32> = (0..1000)
            .map(|i| 5.0 + 2.0 * ((i % 10) as f32 - 4.5))
            .collect();
        vn.update(&x);
        let (m, v) = vn.mean_var();
        let want_var = (0..10)
            .map(|j| (2.0 * (j as f64 - 4.5)).powi(2))
            .sum::<f64>()
            / 10.0;
        assert!((m - 5.0).abs() < 1e-6, "{m}");
        assert!((v - want_var).abs() < 1e-4 * want_var, "{v}");
        let mut y = x.clone();
        vn.normalize(&mut y);
        let mean: f64 = y.iter().map(|&v| v as f64).sum::<f64>() / 1000.0;
        let var: f64 = y.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / 1000.0;
        assert!(mean.abs() < 1e-5 && (var - 1.0).abs() < 1e-4);
        vn.denormalize(&mut y);
        assert!(y.iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-4));
        // A second batch with another mean moves the running mean only slightly (β ≈ 1) but
        // the debiasing keeps it an average of the batches seen.
        vn.update(&vec![15.0; 1000]);
        let (m2, _) = vn.mean_var();
        assert!((m2 - 10.0).abs() < 1e-3, "{m2}");
        let mut c = ValueNorm::new(0.99999);
        c.update(&[3.0; 10]);
        assert!((c.mean_var().1 - 1e-2).abs() < 1e-12);
    }

    #[test]
    fn seeds_are_mixed() {
        assert_ne!(mix_seed(0, 1), mix_seed(0, 2));
        assert_ne!(mix_seed(1, 1), mix_seed(0, 1));
        assert_eq!(mix_seed(5, 9), mix_seed(5, 9));
    }
}
