//! The training loop (docs/algorithms.md §2) and one update (§5.1), readable top to bottom:
//!
//! ```text
//! repeat until the update budget is spent:
//!     64 vectorised steps (E = 32) of stochastic actions      -> fragment of 2048 transitions
//!         (at an episode end: bookkeeping, explicit reset of all envs)
//!     update:
//!         entropy_coef *= entropy_decay (1 by default; the reference 0.99);  ω_in by its schedule
//!         [i-EOI]  train p_μ on o′, r̃ = r + ω_in·p_μ(k | o^k)
//!         [MAPPO]  critic input = union (max-pooled) state
//!         per agent, in parallel: GAE per stream, A / A_CO, K PPO epochs, W LCF epochs
//!     log one JSON line, checkpoint every `checkpoint_every` updates and at the end
//! ```
//!
//! The budget is `ceil(steps / t_horizon)` updates; training stops right after the last update
//! (the reference finishes the outer round and discards the rest of the buffer, §2 step 3, which
//! does not change what is learned). Stopping at an update boundary is what makes `--resume`
//! exact: the checkpoint holds no partial fragment.

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use super::agent::{
    id_width, kind_of, mix_seed, push_one_hot, AgentKind, AgentStats, Learner, UpdateInputs,
};
use super::checkpoint::{self, CheckpointError, EnvProgress, TrainState, CHECKPOINT_FILE};
use super::config::{ConfigError, Coop, TrainConfig};
use super::eoi::{Eoi, EoiStats};
use super::rollout::{RngState, Rollout, VecEnv};
use super::LearnError;
use crate::run::snapshot::{self, Snapshot};
use crate::run::{
    claim_existing, claim_new, default_dir, prepare_run_dir, remove_orphan_log, template_env,
    truncate_log, LockError, RunError, BEST_POLICY_FILE, CONFIG_FILE, FINAL_POLICY_FILE, LOG_FILE,
    VALIDATED_POLICY_FILE,
};
use crate::sim::replay::ActionRow;
use crate::sim::{Env, SimError, StepError};

/// Errors of training, evaluation and checkpoint handling. What concerns the run directory,
/// its files and the environment they describe is a [`RunError`] (one type for every trainer,
/// e-Divert's too); this adds what only the learners can fail at.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Configuration problem.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An environment refused an action.
    #[error(transparent)]
    Step(#[from] StepError),
    /// A learner building block failed.
    #[error(transparent)]
    Learn(#[from] LearnError),
    /// The run directory: a file that cannot be read, written or does not fit (checkpoint,
    /// policy, log), the environment of its configuration, its lock.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A loss or a parameter became NaN or infinite: the run stopped before writing anything
    /// of that update, so the run directory keeps its last good checkpoint.
    #[error(
        "update {update}: {what} is not finite; training stopped, the run directory keeps the \
         checkpoint of update {kept} (lower the learning rates or check the configuration)"
    )]
    NonFinite {
        /// The update that produced it (1-based).
        update: u64,
        /// Which quantity.
        what: String,
        /// Update of the last checkpoint written (0: none).
        kept: u64,
    },
}

impl From<SimError> for TrainError {
    fn from(e: SimError) -> Self {
        TrainError::Run(RunError::Sim(e))
    }
}

impl From<CheckpointError> for TrainError {
    fn from(e: CheckpointError) -> Self {
        TrainError::Run(RunError::Checkpoint(e))
    }
}

impl From<LockError> for TrainError {
    fn from(e: LockError) -> Self {
        TrainError::Run(RunError::Locked(e))
    }
}

/// Metrics of a finished training episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeLog {
    /// Outer round (1-based).
    pub round: u64,
    /// Extrinsic return (sum over agents) of the best env of the round.
    pub best_return: f64,
    /// ψ of that episode.
    pub psi: f64,
    /// σ.
    pub sigma: f64,
    /// ξ.
    pub xi: f64,
    /// κ.
    pub kappa: f64,
    /// λ.
    pub lambda: f64,
    /// Mean λ over the E episodes of the round.
    pub lambda_mean: f64,
    /// Mean ξ over the E episodes of the round.
    pub xi_mean: f64,
    /// Mean extrinsic return of each agent over the E episodes of the round.
    pub returns_mean: Vec<f64>,
}

/// One JSON line of `log.jsonl`.
#[derive(Debug, Clone, Serialize)]
pub struct UpdateLog {
    /// Update number (1-based).
    pub update: u64,
    /// Transitions collected so far.
    pub total_steps: u64,
    /// Entropy coefficient used in this update.
    pub entropy_coef: f64,
    /// ω_in used in this update (null without i-EOI).
    pub eoi_coef: Option<f64>,
    /// EOI classifier diagnostics.
    pub eoi: Option<EoiStats>,
    /// Per-agent diagnostics (agent order uav1.., ugv1..).
    pub agents: Vec<AgentStats>,
    /// The last round that finished during this update's rollout.
    pub episode: Option<EpisodeLog>,
    /// Best training-episode λ so far.
    pub best_lambda: f64,
    /// Wall-clock seconds of this update's rollout.
    pub rollout_s: f64,
    /// Wall-clock seconds of the update itself.
    pub update_s: f64,
    /// Transitions per second over rollout + update.
    pub transitions_per_s: f64,
    /// The validation after this update (every `validate_every` updates of a run written to
    /// a directory; absent otherwise).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationLog>,
    /// The kernel set that computed this update ([`super::kernels`]; every set gives the same
    /// numbers, so like the timings this says where the run went, not what it computed).
    pub kernels: &'static str,
}

/// One validation of the actors (`validate_every`, docs/algorithms.md §9).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationLog {
    /// λ of the deterministic episode (the flown rule).
    pub lambda_det: f64,
    /// Mean λ of the sampled validation episodes (null if `validation_episodes = 0`).
    pub lambda_mean: Option<f64>,
    /// min(`lambda_det`, `lambda_mean`): what selects `validated-policy.bin`.
    pub score: f64,
    /// Whether this validation beat every earlier one (and its actors were kept).
    pub kept: bool,
}

/// Stream key of the validation episodes' sampling (`mix_seed(seed, VALIDATION_STREAM)`): apart
/// from the training streams and from `agsc eval`'s test episodes, and the same at every
/// validation, so checkpoints are compared on the same draws.
pub const VALIDATION_STREAM: u64 = 0x7661_6c69_6461_7465;

/// A training run in memory.
pub struct Trainer {
    /// Configuration.
    pub cfg: TrainConfig,
    /// Learners, counters, coefficients.
    pub agents: Vec<Learner>,
    /// EOI classifier.
    pub eoi: Option<Eoi>,
    venv: VecEnv,
    update_rng: ChaCha8Rng,
    buf: Rollout,
    total_steps: u64,
    updates: u64,
    rounds: u64,
    entropy_coef: f64,
    eoi_coef: f64,
    best_return: f64,
    best_lambda: f64,
    last_episode: Option<EpisodeLog>,
    /// Actors of a round that set a new best return, not yet written by [`Self::run`].
    new_best: Option<Snapshot>,
    /// Best validation score so far (of `validated-policy.bin`; −∞ before the first).
    best_validation: f64,
    pool: std::sync::Arc<rayon::ThreadPool>,
}

fn pool(threads: usize) -> rayon::ThreadPool {
    let mut b = rayon::ThreadPoolBuilder::new();
    if threads > 0 {
        b = b.num_threads(threads);
    }
    // Building a pool only fails if threads cannot be spawned at all.
    b.build().expect("rayon thread pool")
}

impl Trainer {
    /// A fresh run of `cfg` on copies of `template` (which must be `cfg`'s campus).
    ///
    /// # Errors
    /// An invalid configuration or campus mismatch.
    pub fn new(cfg: TrainConfig, template: &Env) -> Result<Self, TrainError> {
        cfg.validate()?;
        let sc = *template.scenario();
        if sc.campus != cfg.campus()? {
            return Err(RunError::Mismatch(format!(
                "configuration is for {}, environment is {}",
                cfg.campus,
                sc.campus.name()
            ))
            .into());
        }
        let d = template.obs_dim();
        let mut agents: Vec<Learner> = Vec::new();
        for k in 0..sc.num_agents() {
            let (kind, index) = kind_of(&sc, k);
            if cfg.share_params && index > 0 {
                // Shared parameters: every vehicle of a type starts as (and stays) a copy of
                // the type's first learner.
                let first = agents[k - index].clone();
                agents.push(first);
                continue;
            }
            let width = d + id_width(&cfg, &sc, kind);
            agents.push(Learner::new(&cfg, k, kind, width, sc.ugv_actions)?);
        }
        let eoi = cfg.algo.eoi().then(|| {
            Eoi::new(
                d,
                cfg.eoi_width,
                sc.num_agents(),
                cfg.eoi_lr,
                mix_seed(cfg.seed, 400),
            )
        });
        let mut venv = VecEnv::new(template, cfg.envs, cfg.seed);
        for e in 0..cfg.envs {
            venv.reset(e, Self::reset_seed(&cfg, 0, e));
        }
        Ok(Self {
            buf: Rollout::new(sc.num_agents(), cfg.envs, d),
            update_rng: ChaCha8Rng::seed_from_u64(mix_seed(cfg.seed, 500)),
            entropy_coef: cfg.entropy_coef,
            eoi_coef: cfg.eoi_coef,
            pool: std::sync::Arc::new(pool(cfg.threads)),
            cfg,
            agents,
            eoi,
            venv,
            total_steps: 0,
            updates: 0,
            rounds: 0,
            best_return: f64::NEG_INFINITY,
            best_lambda: f64::NEG_INFINITY,
            last_episode: None,
            new_best: None,
            best_validation: f64::NEG_INFINITY,
        })
    }

    /// Restores a run from a checkpoint (`cfg` may differ from the stored one in `steps`,
    /// `checkpoint_every` and `threads` only; the caller decides).
    ///
    /// # Errors
    /// A mismatch between checkpoint and environment, or a recorded action the env refuses.
    pub fn restore(
        cfg: TrainConfig,
        state: TrainState,
        template: &Env,
    ) -> Result<Self, TrainError> {
        let mut t = Self::new(cfg, template)?;
        let bad = |m: &str| RunError::Mismatch(format!("checkpoint does not fit: {m}"));
        if state.agents.len() != t.agents.len() || state.envs.len() != t.cfg.envs {
            return Err(bad("agent or env count").into());
        }
        for (a, b) in state.agents.iter().zip(&t.agents) {
            if a.actor.num_params() != b.actor.num_params()
                || a.critics.num_params() != b.critics.num_params()
            {
                return Err(bad("network sizes").into());
            }
        }
        t.agents = state.agents;
        t.eoi = state.eoi;
        t.venv.rngs = state.env_rngs.iter().map(RngState::restore).collect();
        t.update_rng = state.update_rng.restore();
        for (e, p) in state.envs.iter().enumerate() {
            t.venv.reset_seeds[e] = p.reset_seed;
            t.venv.history[e] = p
                .actions
                .iter()
                .map(|(u, g)| ActionRow {
                    uav: u.clone(),
                    ugv: g.clone(),
                })
                .collect();
        }
        t.venv.replay_histories()?;
        t.total_steps = state.total_steps;
        t.updates = state.updates;
        t.rounds = state.rounds;
        t.entropy_coef = state.entropy_coef;
        t.eoi_coef = state.eoi_coef;
        t.best_return = state.best_return;
        t.best_lambda = state.best_lambda;
        Ok(t)
    }

    fn reset_seed(cfg: &TrainConfig, round: u64, e: usize) -> u64 {
        mix_seed(cfg.seed, 1_000_000 + round * cfg.envs as u64 + e as u64)
    }

    /// The resumable state.
    pub fn state(&self) -> TrainState {
        TrainState {
            total_steps: self.total_steps,
            updates: self.updates,
            rounds: self.rounds,
            entropy_coef: self.entropy_coef,
            eoi_coef: self.eoi_coef,
            agents: self.agents.clone(),
            eoi: self.eoi.clone(),
            env_rngs: self.venv.rngs.iter().map(RngState::of).collect(),
            update_rng: RngState::of(&self.update_rng),
            envs: (0..self.cfg.envs)
                .map(|e| EnvProgress {
                    reset_seed: self.venv.reset_seeds[e],
                    actions: self.venv.history[e]
                        .iter()
                        .map(|r| (r.uav.clone(), r.ugv.clone()))
                        .collect(),
                })
                .collect(),
            best_return: self.best_return,
            best_lambda: self.best_lambda,
        }
    }

    /// The fragment collected by the last [`Self::collect`].
    pub fn buffer(&self) -> &Rollout {
        &self.buf
    }

    /// Env `e`'s actions since its last reset.
    pub fn history(&self, e: usize) -> &[ActionRow] {
        &self.venv.history[e]
    }

    /// Seed env `e` was last reset with.
    pub fn reset_seed_of(&self, e: usize) -> u64 {
        self.venv.reset_seeds[e]
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Transitions collected so far.
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// Best training-episode λ so far.
    pub fn best_lambda(&self) -> f64 {
        self.best_lambda
    }

    /// The first network parameter (actor or critic) that is NaN or infinite, named.
    pub fn non_finite_parameter(&self) -> Option<String> {
        for (k, a) in self.agents.iter().enumerate() {
            if let Some(i) = a.actor.params.iter().position(|v| !v.is_finite()) {
                return Some(format!("actor parameter {i} of agent {k}"));
            }
            if let Some(i) = a.critics.params.iter().position(|v| !v.is_finite()) {
                return Some(format!("critic parameter {i} of agent {k}"));
            }
        }
        None
    }

    fn end_round(&mut self) {
        self.rounds += 1;
        let n = self.venv.envs.len();
        let mut best = 0;
        let mut lam_sum = 0.0;
        let mut xi_sum = 0.0;
        let mut returns_mean = vec![0.0; self.agents.len()];
        for e in 0..n {
            let m = self.venv.envs[e].metrics();
            lam_sum += m.lambda;
            xi_sum += m.xi;
            for (acc, r) in returns_mean.iter_mut().zip(self.venv.envs[e].returns()) {
                *acc += r / n as f64;
            }
            self.best_lambda = self.best_lambda.max(m.lambda);
            if self.venv.ep_return[e] > self.venv.ep_return[best] {
                best = e;
            }
        }
        let m = self.venv.envs[best].metrics();
        let r = self.venv.ep_return[best];
        if r > self.best_return {
            // §9: the reference saves its best model when a round's best episode beats the
            // best return so far; the actors are those at the end of that round.
            self.new_best = Some(Snapshot::of(
                &self.agents,
                self.total_steps,
                self.updates,
                self.rounds,
                Some(r),
                Some(m.lambda),
            ));
        }
        self.best_return = self.best_return.max(r);
        self.last_episode = Some(EpisodeLog {
            round: self.rounds,
            best_return: r,
            psi: m.psi,
            sigma: m.sigma,
            xi: m.xi,
            kappa: m.kappa,
            lambda: m.lambda,
            lambda_mean: lam_sum / n as f64,
            xi_mean: xi_sum / n as f64,
            returns_mean,
        });
        for e in 0..n {
            let s = Self::reset_seed(&self.cfg, self.rounds, e);
            self.venv.reset(e, s);
        }
    }

    /// Collects one fragment (`t_horizon / envs` vectorised steps).
    ///
    /// # Errors
    /// A refused action.
    pub fn collect(&mut self) -> Result<(), TrainError> {
        self.buf.clear();
        for _ in 0..self.cfg.steps_per_update() {
            let done = self.venv.step(&self.agents, &mut self.buf)?;
            self.total_steps += self.cfg.envs as u64;
            if done {
                self.end_round();
            }
        }
        Ok(())
    }

    /// One update on the collected fragment (§5.1).
    ///
    /// # Errors
    /// Inconsistent buffers (a bug) surface as [`LearnError`].
    pub fn update(&mut self) -> Result<(Option<EoiStats>, Vec<AgentStats>), TrainError> {
        super::mlp::flush_denormals();
        let cfg = &self.cfg;
        self.entropy_coef *= cfg.entropy_decay;
        if cfg.lr_schedule != super::config::LrSchedule::Constant {
            let f = cfg.lr_factor(self.updates);
            for a in &mut self.agents {
                a.actor_opt.lr = cfg.actor_lr * f;
                a.critic_opt.lr = cfg.critic_lr * f;
            }
        }
        if self.eoi.is_some() {
            self.eoi_coef = cfg.next_eoi_coef(self.eoi_coef, self.updates);
        }
        let buf = &self.buf;
        let n = buf.samples();
        let k_n = self.agents.len();
        // Centralised critic input (MAPPO, or `central_critic`): the max-pooled union of the
        // agents' observations.
        let central = critic_union_states(cfg, buf);
        // i-EOI: train the classifier on o′, then the intrinsic reward on o.
        let mut eoi_stats = None;
        let mut intrinsic = None;
        if let Some(eoi) = &mut self.eoi {
            let mut st = eoi.train(
                &buf.next_obs,
                cfg.eoi_entropy,
                cfg.eoi_minibatch,
                &mut self.update_rng,
            );
            let r = eoi.intrinsic(&buf.obs, buf.n_envs, cfg.eoi_reward);
            st.intrinsic_mean =
                r.iter().flatten().map(|&v| v as f64).sum::<f64>() / (n * k_n).max(1) as f64;
            eoi_stats = Some(st);
            intrinsic = Some(r);
        }
        let streams = reward_streams(cfg, buf, intrinsic.as_deref(), self.eoi_coef);
        if cfg.share_params {
            let stats = shared_update(
                cfg,
                buf,
                &mut self.agents,
                &mut self.update_rng,
                &self.pool,
                &streams,
                central.as_ref(),
                self.entropy_coef,
            )?;
            self.updates += 1;
            return Ok((eoi_stats, stats));
        }
        // Permutations shared by all agents (§5.4), drawn in a fixed order.
        let perm = |rng: &mut ChaCha8Rng| {
            let mut p: Vec<u32> = (0..n as u32).collect();
            p.shuffle(rng);
            p
        };
        let perms: Vec<Vec<u32>> = (0..cfg.k_epochs)
            .map(|_| perm(&mut self.update_rng))
            .collect();
        let meta = cfg.algo.coop() != Coop::None && !cfg.lcf_frozen;
        let meta_perms: Vec<Vec<u32>> = if meta {
            (0..cfg.w_epochs)
                .map(|_| perm(&mut self.update_rng))
                .collect()
        } else {
            Vec::new()
        };
        let t_len = buf.len;
        let n_envs = buf.n_envs;
        let entropy_coef = self.entropy_coef;
        let agents = &mut self.agents;
        let stats: Result<Vec<AgentStats>, LearnError> = self.pool.install(|| {
            agents
                .par_iter_mut()
                .enumerate()
                .map(|(k, a)| {
                    let (cx, cxn) = match &central {
                        Some((u, un)) => (&u[..], &un[..]),
                        None => (&buf.obs[k][..], &buf.next_obs[k][..]),
                    };
                    let inp = UpdateInputs {
                        t_len,
                        n_envs,
                        obs: &buf.obs[k],
                        critic_x: cx,
                        critic_x_next: cxn,
                        act_u: &buf.act_u[k],
                        act_g: &buf.act_g[k],
                        masks: &buf.masks[k],
                        logp_old: &buf.logp[k],
                        rewards: &streams[k],
                        dones: &buf.dones,
                        perms: &perms,
                        meta_perms: &meta_perms,
                        entropy_coef: cfg.entropy_coef_of(a.kind, entropy_coef),
                    };
                    a.update(cfg, &inp)
                })
                .collect()
        });
        self.updates += 1;
        Ok((eoi_stats, stats?))
    }

    /// One fragment plus one update, timed; returns the log line.
    ///
    /// # Errors
    /// As [`Self::collect`] and [`Self::update`].
    pub fn iterate(&mut self) -> Result<UpdateLog, TrainError> {
        let t0 = Instant::now();
        self.last_episode = None;
        let pool = self.pool.clone();
        pool.install(|| self.collect())?;
        let t1 = Instant::now();
        let (eoi, agents) = self.update()?;
        // The ω_in this update used.
        let eoi_coef = self.eoi_coef;
        let t2 = Instant::now();
        let rollout_s = (t1 - t0).as_secs_f64();
        let update_s = (t2 - t1).as_secs_f64();
        Ok(UpdateLog {
            update: self.updates,
            total_steps: self.total_steps,
            entropy_coef: self.entropy_coef,
            eoi_coef: self.eoi.is_some().then_some(eoi_coef),
            eoi,
            agents,
            episode: self.last_episode.take(),
            best_lambda: self.best_lambda,
            rollout_s,
            update_s,
            transitions_per_s: self.cfg.t_horizon as f64 / (rollout_s + update_s),
            validation: None,
            kernels: super::kernels::active().name(),
        })
    }

    /// Validates the current actors: the deterministic episode and `validation_episodes`
    /// sampled ones ([`VALIDATION_STREAM`]), through the same evaluation as `agsc eval`.
    /// `kept` is left false; [`Self::run`] decides it.
    ///
    /// # Errors
    /// A refused step (cannot happen for policy actions).
    pub fn validate(&self) -> Result<ValidationLog, TrainError> {
        let seed = mix_seed(self.cfg.seed, VALIDATION_STREAM);
        let (report, _) = super::eval::evaluate(
            &self.agents,
            &self.venv.envs[0],
            self.cfg.validation_episodes,
            seed,
        )?;
        let score = report
            .lambda_mean
            .map_or(report.lambda, |m| m.min(report.lambda));
        Ok(ValidationLog {
            lambda_det: report.lambda,
            lambda_mean: report.lambda_mean,
            score,
            kept: false,
        })
    }

    /// [`Self::validate`], and if the score beats every earlier one, records it and returns
    /// the actors to keep as `validated-policy.bin` (`kept` set accordingly).
    fn validate_and_select(&mut self) -> Result<(ValidationLog, Option<Snapshot>), TrainError> {
        let mut v = self.validate()?;
        v.kept = v.score > self.best_validation;
        let keep = v.kept.then(|| {
            self.best_validation = v.score;
            Snapshot::of(
                &self.agents,
                self.total_steps,
                self.updates,
                self.rounds,
                None,
                Some(v.score),
            )
        });
        Ok((v, keep))
    }

    /// Writes the checkpoint into `dir`.
    ///
    /// # Errors
    /// [`CheckpointError`] naming the file.
    pub fn save(&self, dir: &Path) -> Result<(), TrainError> {
        checkpoint::write(&dir.join(CHECKPOINT_FILE), &self.cfg, &self.state())?;
        Ok(())
    }

    /// Trains until the update budget is spent, logging to `dir/log.jsonl` and checkpointing
    /// into `dir` (if given). `progress` draws an indicatif bar on stderr.
    ///
    /// # Errors
    /// Any training or I/O error.
    pub fn run(&mut self, dir: Option<&Path>, progress: bool) -> Result<(), TrainError> {
        let total = self.cfg.total_updates();
        let mut log = match dir {
            Some(d) => {
                let p = d.join(LOG_FILE);
                let f = OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&p)
                    .map_err(RunError::io(&p))?;
                Some((p, f))
            }
            None => None,
        };
        let bar = progress.then(|| {
            let b = indicatif::ProgressBar::new(total * self.cfg.t_horizon as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} transitions, {msg}, eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.set_position(self.updates * self.cfg.t_horizon as u64);
            b
        });
        if let Some(d) = dir {
            // A resumed run continues the selection from the policy it kept. If that file is
            // newer than the checkpoint (a crash in between), the replayed validations up to it
            // score no higher than it, so the run ends with the file an uninterrupted run would.
            let p = d.join(VALIDATED_POLICY_FILE);
            if p.exists() {
                let (_, snap) = snapshot::read(&p)?;
                self.best_validation = snap.episode_lambda.unwrap_or(f64::NEG_INFINITY);
            }
        }
        let mut kept = self.updates;
        if let Some(what) = self.non_finite_parameter() {
            return Err(TrainError::NonFinite {
                update: self.updates,
                what,
                kept,
            });
        }
        while self.updates < total {
            let mut line = self.iterate()?;
            // Nothing of an update with a non-finite loss or parameter reaches the disk.
            let bad_stats = line.agents.iter().enumerate().find_map(|(k, a)| {
                let finite = a.actor_loss.is_finite()
                    && a.entropy.is_finite()
                    && a.actor_grad_norm.is_finite()
                    && a.critic_loss.iter().all(|c| c.is_finite());
                (!finite).then(|| format!("the loss of agent {k}"))
            });
            if let Some(what) = bad_stats.or_else(|| self.non_finite_parameter()) {
                return Err(TrainError::NonFinite {
                    update: self.updates,
                    what,
                    kept,
                });
            }
            let due =
                self.cfg.validate_every > 0 && self.updates.is_multiple_of(self.cfg.validate_every);
            let validated = if dir.is_some() && due {
                let (v, keep) = self.validate_and_select()?;
                line.validation = Some(v);
                keep
            } else {
                None
            };
            if let Some((p, f)) = &mut log {
                let s = serde_json::to_string(&line).unwrap_or_default();
                writeln!(f, "{s}").map_err(RunError::io(&*p))?;
            }
            if let Some(b) = &bar {
                b.set_position(self.updates * self.cfg.t_horizon as u64);
                b.set_message(format!(
                    "{:.0} transitions/s, best λ {:.3}",
                    line.transitions_per_s, self.best_lambda
                ));
            }
            if let Some(d) = dir {
                // The best policy goes to disk before the checkpoint that records its return:
                // a resumed run never skips writing a best it has already counted.
                if let Some(snap) = self.new_best.take() {
                    snapshot::write(&d.join(BEST_POLICY_FILE), &self.cfg, &snap)?;
                }
                if let Some(snap) = validated {
                    snapshot::write(&d.join(VALIDATED_POLICY_FILE), &self.cfg, &snap)?;
                }
                if self.updates.is_multiple_of(self.cfg.checkpoint_every) || self.updates == total {
                    self.save(d)?;
                    kept = self.updates;
                }
                if self.updates == total {
                    let snap = Snapshot::of(
                        &self.agents,
                        self.total_steps,
                        self.updates,
                        self.rounds,
                        None,
                        None,
                    );
                    snapshot::write(&d.join(FINAL_POLICY_FILE), &self.cfg, &snap)?;
                }
            } else {
                self.new_best = None;
            }
        }
        if let Some(b) = bar {
            b.finish();
        }
        Ok(())
    }
}

/// The critics' input when they read the global state ([`TrainConfig::critics_read_union_state`]):
/// the union states at o and o′ of every sample; `None` when critics read local observations.
///
/// # Shapes
/// `[N][obs]` each.
pub fn critic_union_states(cfg: &TrainConfig, buf: &Rollout) -> Option<(Vec<f32>, Vec<f32>)> {
    let d = buf.obs_dim;
    cfg.critics_read_union_state()
        .then(|| (union_states(&buf.obs, d), union_states(&buf.next_obs, d)))
}

/// The samples of a group of vehicles that share parameters, laid out as one agent's update
/// input with `E·n` environment columns: sample `t·(E·n) + m·E + e` is member m's sample
/// `t·E + e`, so GAE runs along each member's own time axis. Every network input carries the
/// member's one-hot id (width n).
struct GroupBatch {
    members: Vec<usize>,
    obs: Vec<f32>,
    cx: Vec<f32>,
    cxn: Vec<f32>,
    act_u: Vec<f32>,
    act_g: Vec<u8>,
    masks: Vec<bool>,
    logp: Vec<f32>,
    rewards: Vec<Vec<f32>>,
    dones: Vec<bool>,
    perms: Vec<Vec<u32>>,
    meta_perms: Vec<Vec<u32>>,
}

impl GroupBatch {
    fn new(
        buf: &Rollout,
        members: Vec<usize>,
        kind: AgentKind,
        n_act: usize,
        streams: &[Vec<Vec<f32>>],
        central: Option<&(Vec<f32>, Vec<f32>)>,
    ) -> Self {
        let (t_len, e_n, d) = (buf.len, buf.n_envs, buf.obs_dim);
        let n_g = members.len();
        let total = t_len * e_n * n_g;
        let c = streams[members[0]].len();
        let mut g = GroupBatch {
            obs: Vec::with_capacity(total * (d + n_g)),
            cx: Vec::with_capacity(total * (d + n_g)),
            cxn: Vec::with_capacity(total * (d + n_g)),
            act_u: Vec::new(),
            act_g: Vec::new(),
            masks: Vec::new(),
            logp: Vec::with_capacity(total),
            rewards: vec![Vec::with_capacity(total); c],
            dones: Vec::with_capacity(total),
            perms: Vec::new(),
            meta_perms: Vec::new(),
            members,
        };
        for t in 0..t_len {
            for (m, &k) in g.members.iter().enumerate() {
                for e in 0..e_n {
                    let i = t * e_n + e;
                    let row = i * d..(i + 1) * d;
                    g.obs.extend_from_slice(&buf.obs[k][row.clone()]);
                    push_one_hot(&mut g.obs, m, n_g);
                    let (x, xn) = match central {
                        Some((u, un)) => (&u[row.clone()], &un[row]),
                        None => (&buf.obs[k][row.clone()], &buf.next_obs[k][row]),
                    };
                    g.cx.extend_from_slice(x);
                    push_one_hot(&mut g.cx, m, n_g);
                    g.cxn.extend_from_slice(xn);
                    push_one_hot(&mut g.cxn, m, n_g);
                    match kind {
                        AgentKind::Uav => {
                            g.act_u.extend_from_slice(&buf.act_u[k][2 * i..2 * i + 2])
                        }
                        AgentKind::Ugv => {
                            g.act_g.push(buf.act_g[k][i]);
                            g.masks
                                .extend_from_slice(&buf.masks[k][i * n_act..(i + 1) * n_act]);
                        }
                    }
                    g.logp.push(buf.logp[k][i]);
                    for (r, src) in g.rewards.iter_mut().zip(&streams[k]) {
                        r.push(src[i]);
                    }
                    g.dones.push(buf.dones[i]);
                }
            }
        }
        g
    }
}

/// One update with shared parameters (`share_params`): per vehicle type, the type's learner is
/// updated once on the samples of all its vehicles ([`GroupBatch`]; its own permutations, drawn
/// UAVs first, from the update stream) and copied back to every vehicle of the type. Each
/// vehicle's log entry is its group's statistics.
#[allow(clippy::too_many_arguments)]
fn shared_update(
    cfg: &TrainConfig,
    buf: &Rollout,
    agents: &mut [Learner],
    rng: &mut ChaCha8Rng,
    pool: &rayon::ThreadPool,
    streams: &[Vec<Vec<f32>>],
    central: Option<&(Vec<f32>, Vec<f32>)>,
    entropy_coef: f64,
) -> Result<Vec<AgentStats>, LearnError> {
    let num_uav = agents
        .iter()
        .take_while(|a| a.kind == AgentKind::Uav)
        .count();
    let groups: Vec<Vec<usize>> = [
        (0..num_uav).collect::<Vec<_>>(),
        (num_uav..agents.len()).collect(),
    ]
    .into_iter()
    .filter(|g| !g.is_empty())
    .collect();
    let meta = cfg.algo.coop() != Coop::None && !cfg.lcf_frozen;
    let mut batches = Vec::with_capacity(groups.len());
    for members in groups {
        let lead = &agents[members[0]];
        let n_act = if lead.kind == AgentKind::Ugv {
            lead.actor.out
        } else {
            0
        };
        let mut g = GroupBatch::new(buf, members, lead.kind, n_act, streams, central);
        let n = g.logp.len() as u32;
        let mut perm = || {
            let mut p: Vec<u32> = (0..n).collect();
            p.shuffle(rng);
            p
        };
        g.perms = (0..cfg.k_epochs).map(|_| perm()).collect();
        if meta {
            g.meta_perms = (0..cfg.w_epochs).map(|_| perm()).collect();
        }
        batches.push(g);
    }
    let leads: Vec<Learner> = batches
        .iter()
        .map(|g| agents[g.members[0]].clone())
        .collect();
    let results: Vec<Result<(Learner, AgentStats), LearnError>> = pool.install(|| {
        batches
            .par_iter()
            .zip(leads)
            .map(|(g, mut a)| {
                let inp = UpdateInputs {
                    t_len: buf.len,
                    n_envs: buf.n_envs * g.members.len(),
                    obs: &g.obs,
                    critic_x: &g.cx,
                    critic_x_next: &g.cxn,
                    act_u: &g.act_u,
                    act_g: &g.act_g,
                    masks: &g.masks,
                    logp_old: &g.logp,
                    rewards: &g.rewards,
                    dones: &g.dones,
                    perms: &g.perms,
                    meta_perms: &g.meta_perms,
                    entropy_coef: cfg.entropy_coef_of(a.kind, entropy_coef),
                };
                let st = a.update(cfg, &inp)?;
                Ok((a, st))
            })
            .collect()
    });
    let mut stats = vec![AgentStats::default(); agents.len()];
    for (g, r) in batches.iter().zip(results) {
        let (a, st) = r?;
        for &k in &g.members {
            agents[k] = a.clone();
            stats[k] = st.clone();
        }
    }
    Ok(stats)
}

/// The centralised critic input of MAPPO: per sample, the element-wise maximum of the K
/// agents' observations (`agsc_core::obs::union_state`).
///
/// # Shapes
/// `per_agent[k]`: `[N][obs]` → `[N][obs]`.
pub fn union_states(per_agent: &[Vec<f32>], d: usize) -> Vec<f32> {
    let k_n = per_agent.len();
    let n = per_agent.first().map_or(0, |v| v.len() / d);
    let mut out = vec![0.0f32; n * d];
    let mut all = vec![0.0f32; k_n * d];
    for i in 0..n {
        for (k, src) in per_agent.iter().enumerate() {
            all[k * d..(k + 1) * d].copy_from_slice(&src[i * d..(i + 1) * d]);
        }
        // Buffer sizes match by construction.
        agsc_core::obs::union_state(&all, &mut out[i * d..(i + 1) * d])
            .expect("union state buffer sizes");
    }
    out
}

/// The reward streams of every agent in critic order (§5.1 steps 5–7): `[r̃]`,
/// `[r̃, nei_r, global_r]` (CoPO) or `[r̃, uav_r, car_r, global_r]` (h-CoPO), where
/// `r̃ = r + ω_in·r_in` with i-EOI (only the own stream is shaped) and `r` otherwise.
///
/// # Shapes
/// `intrinsic`: `[K][N]`; result `[K][C][N]`.
pub fn reward_streams(
    cfg: &TrainConfig,
    buf: &Rollout,
    intrinsic: Option<&[Vec<f32>]>,
    eoi_coef: f64,
) -> Vec<Vec<Vec<f32>>> {
    (0..buf.reward.len())
        .map(|k| {
            let mut own = buf.reward[k].clone();
            if let Some(r) = intrinsic {
                let w = eoi_coef as f32;
                own.iter_mut().zip(&r[k]).for_each(|(o, &ri)| *o += w * ri);
            }
            match cfg.algo.coop() {
                Coop::None => vec![own],
                Coop::Copo => vec![own, buf.nei[k].clone(), buf.global.clone()],
                Coop::Hcopo => vec![
                    own,
                    buf.uav[k].clone(),
                    buf.ugv[k].clone(),
                    buf.global.clone(),
                ],
            }
        })
        .collect()
}

/// Result of `agsc bench train`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TrainBench {
    /// Updates timed.
    pub updates: u64,
    /// Transitions collected.
    pub transitions: u64,
    /// Seconds in rollouts.
    pub rollout_s: f64,
    /// Seconds in updates.
    pub update_s: f64,
    /// Transitions per second, rollout + update.
    pub transitions_per_s: f64,
    /// Projected wall-clock minutes for 1,000,000 transitions (489 updates at 2048).
    pub projected_1m_min: f64,
    /// Process CPU seconds (all threads) over the timed updates; with other jobs on the
    /// machine this is steadier than wall-clock time.
    pub cpu_s: Option<f64>,
}

/// CPU seconds (user + system, all threads) of this process so far, from `/proc/self/stat`
/// (Linux; `None` elsewhere).
pub fn process_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux configuration in use.
    Some(ticks / 100.0)
}

/// Times `updates` iterations (rollout + update) of `cfg` after one warm-up iteration.
///
/// # Errors
/// As [`Trainer::iterate`].
pub fn bench_train(
    cfg: TrainConfig,
    template: &Env,
    updates: u64,
) -> Result<TrainBench, TrainError> {
    let mut t = Trainer::new(cfg, template)?;
    t.iterate()?;
    let cpu0 = process_cpu_seconds();
    let (mut r, mut u) = (0.0, 0.0);
    for _ in 0..updates {
        let l = t.iterate()?;
        r += l.rollout_s;
        u += l.update_s;
    }
    let transitions = updates * t.cfg.t_horizon as u64;
    let tps = transitions as f64 / (r + u);
    let full = TrainConfig {
        steps: 1_000_000,
        ..t.cfg.clone()
    };
    Ok(TrainBench {
        updates,
        transitions,
        rollout_s: r,
        update_s: u,
        transitions_per_s: tps,
        projected_1m_min: (full.total_updates() * t.cfg.t_horizon as u64) as f64 / tps / 60.0,
        cpu_s: cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a),
    })
}

/// What `agsc train` asks for; `None` fields keep the configuration file's (or default) value.
#[derive(Debug, Clone, Default)]
pub struct TrainRequest {
    /// Campus name.
    pub campus: Option<String>,
    /// Algorithm.
    pub algo: Option<super::config::Algo>,
    /// Transition budget.
    pub steps: Option<u64>,
    /// Master seed.
    pub seed: Option<u64>,
    /// Number of envs.
    pub envs: Option<usize>,
    /// Run directory.
    pub out: Option<PathBuf>,
    /// TOML configuration file.
    pub config: Option<PathBuf>,
    /// Run directory to resume.
    pub resume: Option<PathBuf>,
    /// Scenario overrides from the command line (on top of the file's `[scenario]`).
    pub scenario: crate::scenario::ScenarioOverrides,
    /// Draw a progress bar.
    pub progress: bool,
}

/// Runs `agsc train`: a fresh run into `out` (default `runs/<algo>-<campus>-s<seed>`), or the
/// continuation of the run in `resume` (whose stored configuration is kept; only `steps` may be
/// raised). Returns the run directory.
///
/// # Errors
/// Unreadable configuration or checkpoint (naming the file), flags that contradict a resumed
/// run, or any training error.
pub fn train_command(req: &TrainRequest) -> Result<PathBuf, TrainError> {
    if let Some(dir) = &req.resume {
        // Held until the run returns: a second trainer on this directory is refused.
        let _lock = claim_existing(dir)?;
        let (mut cfg, state) = checkpoint::read(&dir.join(CHECKPOINT_FILE))?;
        if req.algo.is_some_and(|a| a != cfg.algo) {
            return Err(resume_clash(dir, "algo").into());
        }
        let steps = req.resumed_budget(
            dir,
            &ResumedRun {
                campus: &cfg.campus,
                seed: cfg.seed,
                envs: cfg.envs,
                scenario: &cfg.scenario,
                steps: cfg.steps,
                done: state.total_steps,
            },
        )?;
        if steps > cfg.steps && cfg.lr_schedule == super::config::LrSchedule::Linear {
            // Not an error: continuing a run is legitimate, but the annealed rates follow
            // the new budget, so the run is not the one trained at it from the start.
            eprintln!(
                "note: lr_schedule = \"linear\" anneals to 0 over the budget: from update \
                 {} the rates follow --steps {steps} (they were {:.0} % of the initial ones at \
                 the old budget's end), so this run will differ from one trained with \
                 --steps {steps} from the start",
                state.updates,
                100.0 * cfg.lr_factor(state.updates),
            );
        }
        cfg.steps = steps;
        let env = template_env(&cfg)?;
        let mut t = Trainer::restore(cfg, state, &env)?;
        prepare_run_dir(dir, &t.cfg)?;
        truncate_log(&dir.join(LOG_FILE), t.updates)?;
        t.run(Some(dir), req.progress)?;
        return Ok(dir.clone());
    }
    let mut cfg = match &req.config {
        Some(p) => TrainConfig::from_toml_file(p)?,
        None => TrainConfig::default(),
    };
    if let Some(c) = &req.campus {
        cfg.campus = c.clone();
    }
    if let Some(a) = req.algo {
        cfg.algo = a;
    }
    if let Some(s) = req.steps {
        cfg.steps = s;
    }
    if let Some(s) = req.seed {
        cfg.seed = s;
    }
    if let Some(e) = req.envs {
        cfg.envs = e;
    }
    cfg.scenario = cfg.scenario.merged(&req.scenario);
    cfg.validate()?;
    let dir = req
        .out
        .clone()
        .unwrap_or_else(|| default_dir(cfg.algo.name(), &cfg.campus, &cfg.scenario, cfg.seed));
    // Held until the run returns.
    let _lock = claim_new(&dir)?;
    let env = template_env(&cfg)?;
    let mut t = Trainer::new(cfg, &env)?;
    prepare_run_dir(&dir, &t.cfg)?;
    remove_orphan_log(&dir)?;
    t.run(Some(&dir), req.progress)?;
    Ok(dir)
}

/// The settings of a run being resumed that the flags of `agsc train --resume` may repeat but
/// not change, and its budget, which `--steps` may only raise; for every trainer.
pub(crate) struct ResumedRun<'a> {
    /// Campus name.
    pub campus: &'a str,
    /// Master seed.
    pub seed: u64,
    /// Number of envs (e-Divert: workers).
    pub envs: usize,
    /// Scenario overrides.
    pub scenario: &'a crate::scenario::ScenarioOverrides,
    /// Transition budget.
    pub steps: u64,
    /// Transitions trained so far.
    pub done: u64,
}

/// The refusal of a `--resume` flag that contradicts the stored configuration.
pub(crate) fn resume_clash(dir: &Path, flag: &str) -> RunError {
    RunError::Mismatch(format!(
        "--{flag} differs from the resumed run's configuration ({})",
        dir.join(CONFIG_FILE).display()
    ))
}

impl TrainRequest {
    /// Checks the flags given with `--resume dir` against the run (each must repeat its stored
    /// setting; `--steps` may only raise the budget, since a lower one would end a run that
    /// has trained past it) and returns the budget to train to. The run is left untouched when
    /// a flag is refused.
    ///
    /// # Errors
    /// [`RunError::Mismatch`] naming the flag.
    pub(crate) fn resumed_budget(&self, dir: &Path, run: &ResumedRun<'_>) -> Result<u64, RunError> {
        if self.campus.as_deref().is_some_and(|c| c != run.campus) {
            return Err(resume_clash(dir, "campus"));
        }
        if self.seed.is_some_and(|s| s != run.seed) {
            return Err(resume_clash(dir, "seed"));
        }
        if self.envs.is_some_and(|e| e != run.envs) {
            return Err(resume_clash(dir, "envs"));
        }
        if run.scenario.merged(&self.scenario) != *run.scenario {
            return Err(resume_clash(
                dir,
                "num-uav/--num-ugv/--num-subchannel/--uav-height/--sinr-threshold/--nei-scale \
                 (the scenario)",
            ));
        }
        match self.steps {
            Some(s) if s < run.steps => Err(RunError::Mismatch(format!(
                "--steps {s} is below the resumed run's budget of {} ({} transitions done); \
                 --steps may only raise it; the run is left untouched",
                run.steps, run.done
            ))),
            Some(s) => Ok(s),
            None => Ok(run.steps),
        }
    }
}
