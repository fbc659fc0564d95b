//! The e-Divert trainer: Ape-X actor workers filling per-agent prioritized buffers, and the
//! MADDPG learner, readable top to bottom:
//!
//! ```text
//! repeat until the transition budget is spent (one iteration):
//!     W workers act worker_steps times with the current actors (own env, own seeded stream;
//!         batched in one forward pass per agent, sampled per worker in worker order)
//!         every step: frames into the episode, n-step transitions into the K buffers
//!                     (workers merged in worker order); at an episode end: log, reset
//!     once the buffers hold learning_starts transitions, updates_per_round times:
//!         phase 1, per agent k (parallel, read-only): sample 32 slots by k's priorities,
//!             target y = R + γ^m·Q'_k(o_{t+m}, a'_{t+m}) with every agent's target actor
//!         phase 2, per agent k (parallel, own networks only): critic step on
//!             w_IS·(Q_k − y)², priorities |y − Q_k| + ε; actor step on −Q_k(o, a_k(θ), a_−k)
//!             + 1e-3·mean(actor output²); soft target updates (τ = 0.01)
//!     log a line when the workers' episodes end; checkpoint every checkpoint_every iterations
//! ```
//!
//! # Determinism
//! Every random draw comes from a ChaCha8 stream keyed by the master seed: one per worker
//! (actions), one per agent (replay sampling, target and actor noise). Parallel sections
//! (agents, workers) only read shared data and write their own, and results are merged in a
//! fixed order, so the thread count does not change a bit. A run stops at an iteration
//! boundary and the checkpoint holds everything else (networks, Adam moments, priorities,
//! stream positions, the n-step windows, the actions of every stored episode, from which the
//! episodes' observations are rebuilt), so `--resume` continues bit-identically.

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use dfdx::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{EDivertConfig, EDivertConfigError};
use super::nets::{clip_by_norm, FlatAdam, NetData, NetShape, RecNet, MAX_BLOCKS};
use super::nstep::{End, NStepBuilder, Step};
use super::policy::{self, Kind};
use super::replay::PrioritizedReplay;
use super::store::{EpisodeRecord, Slot, Store};
use super::tensor::{fan, Batch};
use crate::learn::agent::mix_seed;
use crate::learn::checkpoint::{self, CheckpointError};
use crate::learn::rollout::RngState;
use crate::learn::train::{process_cpu_seconds, EpisodeLog, ResumedRun, TrainBench, TrainRequest};
use crate::run::{claim_existing, claim_new, default_dir, remove_orphan_log, RunError, LOG_FILE};
use crate::sim::replay::ActionRow;
use crate::sim::{Env, SimError, StepError};

const CKPT_MAGIC: &[u8; 8] = b"AGSCEDCK";
const POLICY_MAGIC: &[u8; 8] = b"AGSCEDPL";
const VERSION: u32 = 1;

/// Checkpoint file of a run directory (the learners' name, [`crate::run`]).
pub use crate::run::CHECKPOINT_FILE;
/// Best-episode and final policy files (the learners' names, [`crate::run`]).
pub use crate::run::{BEST_POLICY_FILE, FINAL_POLICY_FILE};

/// Why e-Divert training failed. What concerns the run directory, its files and the
/// environment they describe is a [`RunError`], as for the learners.
#[derive(Debug, thiserror::Error)]
pub enum EDivertError {
    /// A configuration problem.
    #[error(transparent)]
    Config(#[from] EDivertConfigError),
    /// The environment refused an action.
    #[error(transparent)]
    Step(#[from] StepError),
    /// The run directory: a file that cannot be read, written or does not fit (checkpoint,
    /// policy, log), the environment of its configuration, its lock.
    #[error(transparent)]
    Run(#[from] RunError),
}

impl From<SimError> for EDivertError {
    fn from(e: SimError) -> Self {
        EDivertError::Run(RunError::Sim(e))
    }
}

impl From<CheckpointError> for EDivertError {
    fn from(e: CheckpointError) -> Self {
        EDivertError::Run(RunError::Checkpoint(e))
    }
}

impl From<crate::run::LockError> for EDivertError {
    fn from(e: crate::run::LockError) -> Self {
        EDivertError::Run(RunError::Locked(e))
    }
}

/// One agent's networks and optimisers.
#[derive(Debug, Clone)]
pub struct Learner {
    /// Vehicle type.
    pub kind: Kind,
    /// Actor μ.
    pub actor: RecNet,
    /// Centralised critic Q.
    pub critic: RecNet,
    /// Target actor μ'.
    pub actor_t: RecNet,
    /// Target critic Q'.
    pub critic_t: RecNet,
    /// Actor Adam.
    pub opt_actor: FlatAdam,
    /// Critic Adam.
    pub opt_critic: FlatAdam,
}

/// A learner as plain data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerData {
    /// Vehicle type.
    pub kind: Kind,
    /// Actor.
    pub actor: NetData,
    /// Critic.
    pub critic: NetData,
    /// Target actor.
    pub actor_t: NetData,
    /// Target critic.
    pub critic_t: NetData,
    /// Actor Adam.
    pub opt_actor: FlatAdam,
    /// Critic Adam.
    pub opt_critic: FlatAdam,
}

impl Learner {
    fn data(&self) -> LearnerData {
        LearnerData {
            kind: self.kind,
            actor: NetData::of(&self.actor),
            critic: NetData::of(&self.critic),
            actor_t: NetData::of(&self.actor_t),
            critic_t: NetData::of(&self.critic_t),
            opt_actor: self.opt_actor.clone(),
            opt_critic: self.opt_critic.clone(),
        }
    }

    fn from_data(dev: &Cpu, d: &LearnerData) -> Result<Self, String> {
        Ok(Learner {
            kind: d.kind,
            actor: d.actor.build(dev)?,
            critic: d.critic.build(dev)?,
            actor_t: d.actor_t.build(dev)?,
            critic_t: d.critic_t.build(dev)?,
            opt_actor: d.opt_actor.clone(),
            opt_critic: d.opt_critic.clone(),
        })
    }
}

/// One actor worker.
#[derive(Debug, Clone)]
pub struct Worker {
    /// Its environment.
    pub env: Env,
    /// Its action stream.
    pub rng: ChaCha8Rng,
    /// Id of the episode it is playing.
    pub episode: u64,
    /// Per agent: the n-step window.
    pub builders: Vec<NStepBuilder<u32, ()>>,
}

/// A worker as plain data (its environment is rebuilt from the episode's actions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerData {
    /// Stream position.
    pub rng: RngState,
    /// Current episode.
    pub episode: u64,
    /// n-step windows.
    pub builders: Vec<NStepBuilder<u32, ()>>,
}

/// Everything that evolves during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EDivertState {
    /// Transitions collected.
    pub total_steps: u64,
    /// Iterations done.
    pub iterations: u64,
    /// Learner updates done.
    pub updates: u64,
    /// Episode rounds finished (one episode per worker).
    pub rounds: u64,
    /// Next episode id.
    pub next_episode: u64,
    /// Best round's best extrinsic return so far.
    pub best_return: f64,
    /// Best episode λ so far.
    pub best_lambda: f64,
    /// Learners.
    pub learners: Vec<LearnerData>,
    /// Per agent: priorities and returns.
    pub per: Vec<PrioritizedReplay<f64>>,
    /// Shared slots.
    pub slots: Vec<Slot>,
    /// Next slot.
    pub next_slot: usize,
    /// Stored episodes (actions only).
    pub episodes: Vec<EpisodeRecord>,
    /// Workers.
    pub workers: Vec<WorkerData>,
    /// Per agent: update stream.
    pub update_rngs: Vec<RngState>,
    /// Updates summed into the diagnostics of the next log line, and their sums.
    pub diagnostics: (u64, Vec<AgentLog>),
}

/// One agent's diagnostics, averaged over the updates since the previous log line.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct AgentLog {
    /// Importance-weighted critic loss `mean w·(Q − y)²`.
    pub critic_loss: f64,
    /// Actor objective `−mean Q` (without the regulariser).
    pub actor_loss: f64,
    /// Mean Q on the sampled batch.
    pub q_mean: f64,
    /// Mean |y − Q| (the new priorities' errors).
    pub td_abs: f64,
    /// Largest per-tensor critic gradient norm before clipping.
    pub critic_grad_norm: f64,
    /// Largest per-tensor actor gradient norm before clipping.
    pub actor_grad_norm: f64,
}

/// One JSON line of an e-Divert `log.jsonl` (one per episode round).
#[derive(Debug, Clone, Serialize)]
pub struct EDivertLog {
    /// Always `"e-divert"`.
    pub algo: &'static str,
    /// Iterations done.
    pub iteration: u64,
    /// Learner updates done.
    pub update: u64,
    /// Transitions collected.
    pub total_steps: u64,
    /// Transitions in the buffers.
    pub buffer: usize,
    /// Per-agent diagnostics since the previous line (zero before learning starts).
    pub agents: Vec<AgentLog>,
    /// The round that finished (metrics over the workers' episodes, as the learners log).
    pub episode: Option<EpisodeLog>,
    /// Best episode λ so far.
    pub best_lambda: f64,
    /// Wall-clock seconds acting since the previous line.
    pub rollout_s: f64,
    /// Wall-clock seconds learning since the previous line.
    pub update_s: f64,
    /// Transitions per second since the previous line.
    pub transitions_per_s: f64,
    /// CPU seconds of the process (all threads) since the previous line.
    pub cpu_s: Option<f64>,
}

/// Actors of a run without critics or optimisers (`best-policy.bin`, `final-policy.bin`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EDivertSnapshot {
    /// Transitions collected when taken.
    pub total_steps: u64,
    /// Iterations done.
    pub iterations: u64,
    /// Rounds finished.
    pub rounds: u64,
    /// Return of the round's best episode (best policy only).
    pub episode_return: Option<f64>,
    /// λ of that episode.
    pub episode_lambda: Option<f64>,
    /// Actors in agent order.
    pub actors: Vec<(Kind, NetData)>,
}

#[derive(Serialize, Deserialize)]
struct CkptPayload {
    config_toml: String,
    state: EDivertState,
}

#[derive(Serialize, Deserialize)]
struct PolicyPayload {
    config_toml: String,
    snapshot: EDivertSnapshot,
}

/// Writes an e-Divert checkpoint atomically.
///
/// # Errors
/// [`CheckpointError::Io`] naming the file.
pub fn write_checkpoint(
    path: &Path,
    cfg: &EDivertConfig,
    state: &EDivertState,
) -> Result<(), CheckpointError> {
    let payload = checkpoint::encode(
        path,
        &CkptPayload {
            config_toml: cfg.to_toml(),
            state: state.clone(),
        },
    )?;
    checkpoint::write_envelope(path, CKPT_MAGIC, VERSION, &payload)
}

fn parse_cfg(path: &Path, text: &str) -> Result<EDivertConfig, CheckpointError> {
    EDivertConfig::from_toml_str(text, path).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("embedded configuration: {e}"),
    })
}

/// Reads an e-Divert checkpoint.
///
/// # Errors
/// A missing, corrupt or foreign file, naming it.
pub fn read_checkpoint(path: &Path) -> Result<(EDivertConfig, EDivertState), CheckpointError> {
    let payload = checkpoint::read_envelope(path, CKPT_MAGIC, VERSION, "e-divert checkpoint")?;
    let p: CkptPayload = checkpoint::decode(path, &payload)?;
    Ok((parse_cfg(path, &p.config_toml)?, p.state))
}

/// Writes a policy file atomically.
///
/// # Errors
/// [`CheckpointError::Io`] naming the file.
pub fn write_policy(
    path: &Path,
    cfg: &EDivertConfig,
    snap: &EDivertSnapshot,
) -> Result<(), CheckpointError> {
    let payload = checkpoint::encode(
        path,
        &PolicyPayload {
            config_toml: cfg.to_toml(),
            snapshot: snap.clone(),
        },
    )?;
    checkpoint::write_envelope(path, POLICY_MAGIC, VERSION, &payload)
}

/// Reads a policy file.
///
/// # Errors
/// A missing, corrupt or foreign file, naming it.
pub fn read_policy(path: &Path) -> Result<(EDivertConfig, EDivertSnapshot), CheckpointError> {
    let payload = checkpoint::read_envelope(path, POLICY_MAGIC, VERSION, "e-divert policy file")?;
    let p: PolicyPayload = checkpoint::decode(path, &payload)?;
    Ok((parse_cfg(path, &p.config_toml)?, p.snapshot))
}

/// The network sizes of agent `k`'s actor and critic.
pub fn shapes(cfg: &EDivertConfig, store: &Store, kind: Kind) -> (NetShape, NetShape) {
    let mut extra = [0usize; MAX_BLOCKS];
    let blocks = store.layout.widths.len().min(MAX_BLOCKS);
    extra[..blocks].copy_from_slice(&store.layout.widths[..blocks]);
    let actor = NetShape {
        frame: store.obs_dim,
        enc: cfg.encoder_width,
        lstm: cfg.lstm_units,
        hidden: cfg.hidden,
        extra: [0; MAX_BLOCKS],
        blocks: 0,
        out: match kind {
            Kind::Uav => 4,
            Kind::Ugv => store.n_actions,
        },
    };
    let critic = NetShape {
        frame: store.agents * store.obs_dim,
        enc: cfg.encoder_width,
        lstm: cfg.lstm_units,
        hidden: cfg.hidden,
        extra,
        blocks,
        out: 1,
    };
    (actor, critic)
}

/// The kind of agent `k` of `env`'s scenario.
pub fn kind_of(env: &Env, k: usize) -> Kind {
    if k < env.scenario().num_uav {
        Kind::Uav
    } else {
        Kind::Ugv
    }
}

/// Runs `net` without a tape on `frames` (`[H][B·frame]`).
pub fn forward_plain(dev: &Cpu, net: &RecNet, frames: Vec<Vec<f32>>, b: usize) -> Vec<f32> {
    let w = net.shape.frame;
    let xs: Vec<Batch> = frames
        .into_iter()
        .map(|f| dev.tensor_from_vec(f, (b, w)))
        .collect();
    super::nets::fast_vec(&net.forward(xs, Vec::new()))
}

/// Chooses the joint action of one env from the actor outputs `outs[k]` (row `r` of each):
/// stochastic with `rng` (agents in order: UAV Gaussian noise, UGV Gumbel draws), else the
/// deterministic rule. UGV `g` reads its mask from `masks` (`[G·n]`).
pub fn choose(
    kinds: &[Kind],
    outs: &[Vec<f32>],
    r: usize,
    masks: &[bool],
    n: usize,
    mut rng: Option<&mut ChaCha8Rng>,
) -> ActionRow {
    let mut row = ActionRow {
        uav: Vec::new(),
        ugv: Vec::new(),
    };
    for (k, kind) in kinds.iter().enumerate() {
        match kind {
            Kind::Uav => {
                let o = &outs[k][r * 4..(r + 1) * 4];
                let eps = rng.as_deref_mut().map(policy::uav_noise);
                let a = policy::uav_action(o, eps);
                row.uav.push([a[0] as f64, a[1] as f64]);
            }
            Kind::Ugv => {
                let g = row.ugv.len();
                let o = &outs[k][r * n..(r + 1) * n];
                let m = &masks[g * n..(g + 1) * n];
                let c = match rng.as_deref_mut() {
                    Some(rng) => policy::sample_ugv(o, m, rng),
                    None => policy::ugv_choice(o, m, None),
                };
                // No unmasked candidate: send 0 and let the simulator name the refusal.
                row.ugv.push(c.unwrap_or(0));
            }
        }
    }
    row
}

/// The data of one agent's minibatch, drawn in phase 1.
struct Prepared {
    idx: Vec<usize>,
    weights: Vec<f32>,
    joint: Vec<Vec<f32>>,
    own: Vec<Vec<f32>>,
    actions: Vec<f32>,
    own_mask: Vec<bool>,
    y: Vec<f32>,
    noise: Vec<f32>,
}

/// Sums of the diagnostics between two log lines.
#[derive(Debug, Clone, Default)]
struct Acc {
    n: u64,
    sums: Vec<AgentLog>,
    rollout_s: f64,
    update_s: f64,
    steps: u64,
    cpu0: Option<f64>,
}

/// An e-Divert run in memory.
pub struct EDivert {
    /// Configuration.
    pub cfg: EDivertConfig,
    /// Per-agent networks.
    pub learners: Vec<Learner>,
    /// Actor workers.
    pub workers: Vec<Worker>,
    /// Replay memory.
    pub store: Store,
    dev: Cpu,
    update_rngs: Vec<ChaCha8Rng>,
    total_steps: u64,
    iterations: u64,
    updates: u64,
    rounds: u64,
    next_episode: u64,
    best_return: f64,
    best_lambda: f64,
    acc: Acc,
    /// Wall-clock seconds acting and learning over the life of this object (not reset by
    /// log lines; for benchmarks).
    seconds: (f64, f64),
    pending_log: Option<EDivertLog>,
    new_best: Option<EDivertSnapshot>,
    pool: std::sync::Arc<rayon::ThreadPool>,
}

fn reset_seed(cfg: &EDivertConfig, episode: u64) -> u64 {
    mix_seed(cfg.seed, 1_000_000 + episode)
}

impl EDivert {
    /// A fresh run of `cfg` on copies of `template` (its campus must be `cfg`'s).
    ///
    /// # Errors
    /// An invalid configuration or another campus.
    pub fn new(cfg: EDivertConfig, template: &Env) -> Result<Self, EDivertError> {
        cfg.validate()?;
        if template.scenario().campus != cfg.campus()? {
            return Err(RunError::Mismatch(format!(
                "configuration is for {}, environment is {}",
                cfg.campus,
                template.scenario().campus.name()
            ))
            .into());
        }
        let dev = Cpu::default();
        let mut store = Store::new(template, cfg.buffer, cfg.per_alpha, cfg.per_eps);
        let k_n = store.agents;
        let learners = (0..k_n)
            .map(|k| {
                let kind = kind_of(template, k);
                let (sa, sc) = shapes(&cfg, &store, kind);
                let actor = RecNet::new(&dev, sa, mix_seed(cfg.seed, 100 + k as u64));
                let critic = RecNet::new(&dev, sc, mix_seed(cfg.seed, 200 + k as u64));
                // Targets start as copies (fresh tensors, so their ids never meet the live ones).
                let actor_t = NetData::of(&actor)
                    .build(&dev)
                    .map_err(RunError::Mismatch)?;
                let critic_t = NetData::of(&critic)
                    .build(&dev)
                    .map_err(RunError::Mismatch)?;
                Ok(Learner {
                    kind,
                    opt_actor: FlatAdam::new(&actor, cfg.lr),
                    opt_critic: FlatAdam::new(&critic, cfg.lr),
                    actor,
                    critic,
                    actor_t,
                    critic_t,
                })
            })
            .collect::<Result<Vec<_>, EDivertError>>()?;
        let mut workers = Vec::with_capacity(cfg.workers);
        for w in 0..cfg.workers {
            let mut env = template.clone();
            let id = w as u64;
            env.reset(reset_seed(&cfg, id));
            store.begin(id, reset_seed(&cfg, id), &env);
            workers.push(Worker {
                env,
                rng: ChaCha8Rng::seed_from_u64(mix_seed(cfg.seed, 700 + w as u64)),
                episode: id,
                builders: (0..k_n)
                    .map(|_| NStepBuilder::new(cfg.n_step, cfg.gamma))
                    .collect(),
            });
        }
        let pool = {
            let mut b = rayon::ThreadPoolBuilder::new();
            if cfg.threads > 0 {
                b = b.num_threads(cfg.threads);
            }
            // Building a pool only fails if threads cannot be spawned at all.
            std::sync::Arc::new(b.build().expect("rayon thread pool"))
        };
        Ok(EDivert {
            update_rngs: (0..k_n)
                .map(|k| ChaCha8Rng::seed_from_u64(mix_seed(cfg.seed, 800 + k as u64)))
                .collect(),
            next_episode: cfg.workers as u64,
            acc: Acc {
                sums: vec![AgentLog::default(); k_n],
                ..Acc::default()
            },
            cfg,
            learners,
            workers,
            store,
            dev,
            total_steps: 0,
            iterations: 0,
            updates: 0,
            rounds: 0,
            best_return: f64::NEG_INFINITY,
            best_lambda: f64::NEG_INFINITY,
            seconds: (0.0, 0.0),
            pending_log: None,
            new_best: None,
            pool,
        })
    }

    /// Restores a run from a checkpoint (`cfg` may differ from the stored one in `steps`,
    /// `checkpoint_every` and `threads` only; the caller decides).
    ///
    /// # Errors
    /// A checkpoint that does not fit the scenario, or a recorded action the env refuses.
    pub fn restore(
        cfg: EDivertConfig,
        state: EDivertState,
        template: &Env,
    ) -> Result<Self, EDivertError> {
        let mut t = Self::new(cfg, template)?;
        let bad = |m: &str| RunError::Mismatch(format!("checkpoint does not fit: {m}"));
        if state.learners.len() != t.learners.len()
            || state.per.len() != t.learners.len()
            || state.workers.len() != t.workers.len()
            || state.update_rngs.len() != t.learners.len()
        {
            return Err(bad("agent or worker count").into());
        }
        for (d, l) in state.learners.iter().zip(&t.learners) {
            if d.actor.shape != l.actor.shape || d.critic.shape != l.critic.shape {
                return Err(bad("network sizes").into());
            }
        }
        t.learners = state
            .learners
            .iter()
            .map(|d| Learner::from_data(&t.dev, d))
            .collect::<Result<_, _>>()
            .map_err(|e| bad(&e))?;
        t.store.per = state.per;
        t.store.slots = state.slots;
        t.store.next = state.next_slot;
        t.store.episodes.clear();
        let mut scratch = template.clone();
        for rec in &state.episodes {
            match state.workers.iter().position(|w| w.episode == rec.id) {
                Some(w) => t.store.rebuild(rec, &mut t.workers[w].env)?,
                None => t.store.rebuild(rec, &mut scratch)?,
            }
        }
        for (w, d) in t.workers.iter_mut().zip(&state.workers) {
            if !t.store.episodes.contains_key(&d.episode) {
                return Err(bad("a worker's episode is missing").into());
            }
            w.rng = d.rng.restore();
            w.episode = d.episode;
            w.builders = d.builders.clone();
        }
        t.update_rngs = state.update_rngs.iter().map(RngState::restore).collect();
        t.total_steps = state.total_steps;
        t.iterations = state.iterations;
        t.updates = state.updates;
        t.rounds = state.rounds;
        t.next_episode = state.next_episode;
        t.best_return = state.best_return;
        t.best_lambda = state.best_lambda;
        if state.diagnostics.1.len() != t.learners.len() {
            return Err(bad("diagnostics").into());
        }
        t.acc.n = state.diagnostics.0;
        t.acc.sums = state.diagnostics.1;
        Ok(t)
    }

    /// The resumable state.
    pub fn state(&self) -> EDivertState {
        EDivertState {
            total_steps: self.total_steps,
            iterations: self.iterations,
            updates: self.updates,
            rounds: self.rounds,
            next_episode: self.next_episode,
            best_return: self.best_return,
            best_lambda: self.best_lambda,
            learners: self.learners.iter().map(Learner::data).collect(),
            per: self.store.per.clone(),
            slots: self.store.slots.clone(),
            next_slot: self.store.next,
            episodes: self.store.records(),
            workers: self
                .workers
                .iter()
                .map(|w| WorkerData {
                    rng: RngState::of(&w.rng),
                    episode: w.episode,
                    builders: w.builders.clone(),
                })
                .collect(),
            update_rngs: self.update_rngs.iter().map(RngState::of).collect(),
            diagnostics: (self.acc.n, self.acc.sums.clone()),
        }
    }

    /// Transitions collected so far.
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// Learner updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Iterations so far.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }

    /// Best training-episode λ so far.
    pub fn best_lambda(&self) -> f64 {
        self.best_lambda
    }

    fn kinds(&self) -> Vec<Kind> {
        self.learners.iter().map(|l| l.kind).collect()
    }

    /// The current actors as a snapshot.
    pub fn snapshot(&self, ret: Option<f64>, lambda: Option<f64>) -> EDivertSnapshot {
        EDivertSnapshot {
            total_steps: self.total_steps,
            iterations: self.iterations,
            rounds: self.rounds,
            episode_return: ret,
            episode_lambda: lambda,
            actors: self
                .learners
                .iter()
                .map(|l| (l.kind, NetData::of(&l.actor)))
                .collect(),
        }
    }

    /// One step of every worker.
    fn act(&mut self) -> Result<(), EDivertError> {
        let h = self.cfg.history;
        let nw = self.workers.len();
        let k_n = self.learners.len();
        let n = self.store.n_actions;
        let (store, workers, learners, dev) =
            (&self.store, &self.workers, &self.learners, &self.dev);
        let outs: Vec<Vec<f32>> = (0..k_n)
            .into_par_iter()
            .map(|k| {
                let mut win = vec![Vec::with_capacity(nw * store.obs_dim); h];
                for w in workers {
                    store.window_into(w.episode, w.env.t(), Some(k), &mut win);
                }
                forward_plain(dev, &learners[k].actor, win, nw)
            })
            .collect();
        let kinds = self.kinds();
        let rows: Vec<ActionRow> = self
            .workers
            .iter_mut()
            .enumerate()
            .map(|(r, w)| choose(&kinds, &outs, r, w.env.masks(), n, Some(&mut w.rng)))
            .collect();
        let dones: Vec<bool> = self
            .workers
            .par_iter_mut()
            .zip(&rows)
            .map(|(w, row)| w.env.step(&row.uav, &row.ugv))
            .collect::<Result<_, _>>()?;
        let mut finished: Vec<(f64, agsc_core::metrics::Metrics, Vec<f64>)> = Vec::new();
        let mut out: Vec<Vec<super::nstep::NStep<u32, ()>>> = vec![Vec::new(); k_n];
        for (w, (row, &done)) in self.workers.iter_mut().zip(rows.iter().zip(&dones)) {
            let t = w.env.t() as u32;
            self.store.record(w.episode, row, &w.env);
            let end = if done { End::Truncated } else { End::No };
            for (k, b) in w.builders.iter_mut().enumerate() {
                out[k].clear();
                b.push(
                    Step {
                        obs: t - 1,
                        action: (),
                        reward: w.env.rewards()[k],
                        next_obs: t,
                        end,
                    },
                    &mut out[k],
                );
            }
            for i in 0..out[0].len() {
                let slot = Slot {
                    episode: w.episode,
                    t: out[0][i].obs,
                    m: out[0][i].steps as u32,
                    bootstrap: out[0][i].bootstrap,
                };
                let rets: Vec<f64> = out.iter().map(|o| o[i].ret).collect();
                self.store.push(slot, &rets);
            }
            if done {
                let ret: f64 = w.env.returns().iter().sum();
                finished.push((ret, w.env.metrics(), w.env.returns().to_vec()));
                self.store.finish(w.episode);
                let id = self.next_episode;
                self.next_episode += 1;
                let seed = reset_seed(&self.cfg, id);
                w.env.reset(seed);
                self.store.begin(id, seed, &w.env);
                w.episode = id;
            }
        }
        self.total_steps += nw as u64;
        if !finished.is_empty() {
            self.end_round(&finished);
        }
        Ok(())
    }

    fn end_round(&mut self, finished: &[(f64, agsc_core::metrics::Metrics, Vec<f64>)]) {
        self.rounds += 1;
        let n = finished.len() as f64;
        let mut best = 0;
        for (i, f) in finished.iter().enumerate() {
            self.best_lambda = self.best_lambda.max(f.1.lambda);
            if f.0 > finished[best].0 {
                best = i;
            }
        }
        let (r, m, _) = &finished[best];
        let mut returns_mean = vec![0.0; self.learners.len()];
        for f in finished {
            for (a, x) in returns_mean.iter_mut().zip(&f.2) {
                *a += x / n;
            }
        }
        if *r > self.best_return {
            self.new_best = Some(self.snapshot(Some(*r), Some(m.lambda)));
        }
        self.best_return = self.best_return.max(*r);
        let ep = EpisodeLog {
            round: self.rounds,
            best_return: *r,
            psi: m.psi,
            sigma: m.sigma,
            xi: m.xi,
            kappa: m.kappa,
            lambda: m.lambda,
            lambda_mean: finished.iter().map(|f| f.1.lambda).sum::<f64>() / n,
            xi_mean: finished.iter().map(|f| f.1.xi).sum::<f64>() / n,
            returns_mean,
        };
        self.pending_log = Some(self.take_log(Some(ep)));
    }

    fn take_log(&mut self, episode: Option<EpisodeLog>) -> EDivertLog {
        let a = std::mem::take(&mut self.acc);
        let n = a.n.max(1) as f64;
        let agents = a
            .sums
            .iter()
            .map(|s| AgentLog {
                critic_loss: s.critic_loss / n,
                actor_loss: s.actor_loss / n,
                q_mean: s.q_mean / n,
                td_abs: s.td_abs / n,
                critic_grad_norm: s.critic_grad_norm / n,
                actor_grad_norm: s.actor_grad_norm / n,
            })
            .collect();
        let cpu = process_cpu_seconds();
        self.acc = Acc {
            sums: vec![AgentLog::default(); self.learners.len()],
            cpu0: cpu,
            ..Acc::default()
        };
        let secs = a.rollout_s + a.update_s;
        EDivertLog {
            algo: super::config::ALGO_NAME,
            iteration: self.iterations,
            update: self.updates,
            total_steps: self.total_steps,
            buffer: self.store.len(),
            agents,
            episode,
            best_lambda: self.best_lambda,
            rollout_s: a.rollout_s,
            update_s: a.update_s,
            transitions_per_s: if secs > 0.0 {
                a.steps as f64 / secs
            } else {
                0.0
            },
            cpu_s: a.cpu0.zip(cpu).map(|(x, y)| y - x),
        }
    }

    /// Phase 1 for agent `k`: the minibatch and its targets.
    fn prepare(&self, k: usize, rng: &mut ChaCha8Rng) -> Prepared {
        let cfg = &self.cfg;
        let st = &self.store;
        let (h, b, d) = (cfg.history, cfg.batch, st.obs_dim);
        let k_n = st.agents;
        let a_w = st.layout.total();
        let n = st.n_actions;
        let g_n = st.num_ugv;
        let per = &st.per[k];
        let samples = per.sample(b, rng);
        let len = per.len() as f64;
        let raw: Vec<f64> = samples
            .iter()
            .map(|s| {
                if cfg.per_beta > 0.0 {
                    (len * s.probability).powf(-cfg.per_beta)
                } else {
                    1.0
                }
            })
            .collect();
        let wmax = raw
            .iter()
            .cloned()
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        let weights: Vec<f32> = raw.iter().map(|w| (w / wmax) as f32).collect();
        let mut joint = vec![Vec::with_capacity(b * k_n * d); h];
        let mut next_joint = vec![Vec::with_capacity(b * k_n * d); h];
        let mut own = vec![Vec::with_capacity(b * d); h];
        let mut next_own: Vec<Vec<Vec<f32>>> = vec![vec![Vec::with_capacity(b * d); h]; k_n];
        let mut actions = Vec::with_capacity(b * a_w);
        let mut own_mask = Vec::new();
        let mut next_masks = Vec::with_capacity(b * g_n * n);
        let mut ret = Vec::with_capacity(b);
        let mut disc = Vec::with_capacity(b);
        for s in &samples {
            let slot = st.slots[s.index];
            let (t, m) = (slot.t as usize, slot.m as usize);
            let ep = &st.episodes[&slot.episode];
            st.window_into(slot.episode, t, None, &mut joint);
            st.window_into(slot.episode, t + m, None, &mut next_joint);
            st.window_into(slot.episode, t, Some(k), &mut own);
            for (j, no) in next_own.iter_mut().enumerate() {
                st.window_into(slot.episode, t + m, Some(j), no);
            }
            actions.extend_from_slice(&ep.actions[t * a_w..(t + 1) * a_w]);
            if self.learners[k].kind == Kind::Ugv {
                let g = k - st.layout.num_uav;
                let base = t * g_n * n + g * n;
                own_mask.extend_from_slice(&ep.masks[base..base + n]);
            }
            next_masks.extend_from_slice(&ep.masks[(t + m) * g_n * n..(t + m + 1) * g_n * n]);
            ret.push(per.get(s.index).copied().unwrap_or(0.0));
            disc.push(if slot.bootstrap {
                cfg.gamma.powi(m as i32)
            } else {
                0.0
            });
        }
        // Target actions of every agent at t + m, sampled from the target policies.
        let kinds = self.kinds();
        let outs: Vec<Vec<f32>> = next_own
            .into_iter()
            .enumerate()
            .map(|(j, f)| forward_plain(&self.dev, &self.learners[j].actor_t, f, b))
            .collect();
        let mut blocks: Vec<Vec<f32>> = st
            .layout
            .widths
            .iter()
            .map(|w| Vec::with_capacity(b * w))
            .collect();
        for r in 0..b {
            let row = choose(
                &kinds,
                &outs,
                r,
                &next_masks[r * g_n * n..(r + 1) * g_n * n],
                n,
                Some(&mut *rng),
            );
            let mut enc = vec![0.0f32; a_w];
            st.layout.encode(&row, &mut enc);
            for (j, blk) in blocks.iter_mut().enumerate() {
                let o = st.layout.offsets[j];
                blk.extend_from_slice(&enc[o..o + st.layout.widths[j]]);
            }
        }
        let frames: Vec<Batch> = next_joint
            .into_iter()
            .map(|f| self.dev.tensor_from_vec(f, (b, k_n * d)))
            .collect();
        let extra: Vec<Batch> = blocks
            .into_iter()
            .zip(&st.layout.widths)
            .map(|(v, &w)| self.dev.tensor_from_vec(v, (b, w)))
            .collect();
        let q_next = super::nets::fast_vec(&self.learners[k].critic_t.forward(frames, extra));
        let y: Vec<f32> = (0..b)
            .map(|i| (ret[i] + disc[i] * q_next[i] as f64) as f32)
            .collect();
        // Noise of the actor step.
        let noise: Vec<f32> = match self.learners[k].kind {
            Kind::Uav => (0..b).flat_map(|_| policy::uav_noise(rng)).collect(),
            Kind::Ugv => (0..b * n).map(|_| policy::gumbel(rng)).collect(),
        };
        Prepared {
            idx: samples.iter().map(|s| s.index).collect(),
            weights,
            joint,
            own,
            actions,
            own_mask,
            y,
            noise,
        }
    }

    /// One learner update of every agent (phase 1, then phase 2).
    fn learn(&mut self) {
        let prepared: Vec<Prepared> = {
            let mut rngs = std::mem::take(&mut self.update_rngs);
            let this = &*self;
            let p = rngs
                .par_iter_mut()
                .enumerate()
                .map(|(k, rng)| this.prepare(k, rng))
                .collect();
            self.update_rngs = rngs;
            p
        };
        let cfg = &self.cfg;
        let dev = &self.dev;
        let layout = &self.store.layout;
        let k_n = self.learners.len();
        let stats: Vec<AgentLog> = self
            .learners
            .par_iter_mut()
            .zip(self.store.per.par_iter_mut())
            .zip(prepared.into_par_iter())
            .enumerate()
            .map(|(k, ((l, per), p))| update_agent(cfg, dev, layout, k, k_n, l, per, p))
            .collect();
        for (s, x) in self.acc.sums.iter_mut().zip(stats) {
            s.critic_loss += x.critic_loss;
            s.actor_loss += x.actor_loss;
            s.q_mean += x.q_mean;
            s.td_abs += x.td_abs;
            s.critic_grad_norm += x.critic_grad_norm;
            s.actor_grad_norm += x.actor_grad_norm;
        }
        self.acc.n += 1;
        self.updates += 1;
    }

    /// One iteration: `worker_steps` steps of every worker, then the updates (once the
    /// buffers hold `learning_starts` transitions). Returns the log line of a round that
    /// ended during it.
    ///
    /// # Errors
    /// A refused action.
    pub fn iterate(&mut self) -> Result<Option<EDivertLog>, EDivertError> {
        let pool = self.pool.clone();
        pool.install(|| {
            crate::learn::kernels::flush_denormals();
            let t0 = Instant::now();
            for _ in 0..self.cfg.worker_steps {
                self.act()?;
            }
            let t1 = Instant::now();
            if self.store.len() as u64 >= self.cfg.learning_starts {
                for _ in 0..self.cfg.updates_per_round {
                    self.learn();
                }
            }
            let t2 = Instant::now();
            self.iterations += 1;
            self.acc.rollout_s += (t1 - t0).as_secs_f64();
            self.acc.update_s += (t2 - t1).as_secs_f64();
            self.seconds.0 += (t1 - t0).as_secs_f64();
            self.seconds.1 += (t2 - t1).as_secs_f64();
            self.acc.steps += self.cfg.round_transitions();
            Ok(self.pending_log.take())
        })
    }

    /// Writes the checkpoint into `dir`.
    ///
    /// # Errors
    /// [`CheckpointError`] naming the file.
    pub fn save(&self, dir: &Path) -> Result<(), EDivertError> {
        write_checkpoint(&dir.join(CHECKPOINT_FILE), &self.cfg, &self.state())?;
        Ok(())
    }

    /// Trains until the budget is spent, logging to `dir/log.jsonl` and checkpointing into
    /// `dir` (if given); `progress` draws a bar on stderr.
    ///
    /// # Errors
    /// Any training or I/O error.
    pub fn run(&mut self, dir: Option<&Path>, progress: bool) -> Result<(), EDivertError> {
        let total = self.cfg.total_rounds();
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
        let per_it = self.cfg.round_transitions();
        let bar = progress.then(|| {
            let b = indicatif::ProgressBar::new(total * per_it);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {human_pos}/{human_len} transitions, {msg}, eta {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b.set_position(self.iterations * per_it);
            b
        });
        self.acc.cpu0 = process_cpu_seconds();
        while self.iterations < total {
            let line = self.iterate()?;
            if let (Some(line), Some((p, f))) = (&line, &mut log) {
                let s = serde_json::to_string(line).unwrap_or_default();
                writeln!(f, "{s}").map_err(RunError::io(&*p))?;
            }
            if let (Some(b), Some(line)) = (&bar, &line) {
                b.set_message(format!(
                    "{:.0} transitions/s, best λ {:.3}",
                    line.transitions_per_s, self.best_lambda
                ));
            }
            if let Some(b) = &bar {
                b.set_position(self.iterations * per_it);
            }
            if let Some(d) = dir {
                if let Some(snap) = self.new_best.take() {
                    write_policy(&d.join(BEST_POLICY_FILE), &self.cfg, &snap)?;
                }
                if self.iterations.is_multiple_of(self.cfg.checkpoint_every)
                    || self.iterations == total
                {
                    self.save(d)?;
                }
                if self.iterations == total {
                    write_policy(
                        &d.join(FINAL_POLICY_FILE),
                        &self.cfg,
                        &self.snapshot(None, None),
                    )?;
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

/// Phase 2 for one agent: critic step, priorities, actor step, soft target updates.
#[allow(clippy::too_many_arguments)]
fn update_agent(
    cfg: &EDivertConfig,
    dev: &Cpu,
    layout: &super::store::ActionLayout,
    k: usize,
    k_n: usize,
    l: &mut Learner,
    per: &mut PrioritizedReplay<f64>,
    p: Prepared,
) -> AgentLog {
    let b = p.y.len();
    if b == 0 {
        return AgentLog::default();
    }
    let jw = l.critic.shape.frame;
    let dw = l.actor.shape.frame;
    let blocks = |acts: &[f32]| -> Vec<Vec<f32>> {
        layout
            .widths
            .iter()
            .zip(&layout.offsets)
            .map(|(&w, &o)| {
                (0..b)
                    .flat_map(|r| {
                        let a_w = layout.total();
                        acts[r * a_w + o..r * a_w + o + w].iter().copied()
                    })
                    .collect()
            })
            .collect()
    };
    let act_blocks = blocks(&p.actions);
    let joint: Vec<Batch> = p
        .joint
        .into_iter()
        .map(|f| dev.tensor_from_vec(f, (b, jw)))
        .collect();
    let y = dev.tensor_from_vec(p.y.clone(), (b, 1));
    let w = dev.tensor_from_vec(p.weights.clone(), (b, 1));

    // Critic.
    let grads = l.critic.alloc_grads();
    let frames: Vec<Batch<OwnedTape<f32, Cpu>>> = joint
        .iter()
        .enumerate()
        .map(|(i, f)| {
            if i == 0 {
                f.clone().traced(grads.clone())
            } else {
                f.clone().retaped()
            }
        })
        .collect();
    let extra: Vec<Batch<OwnedTape<f32, Cpu>>> = act_blocks
        .iter()
        .zip(&layout.widths)
        .map(|(v, &wd)| dev.tensor_from_vec(v.clone(), (b, wd)).retaped())
        .collect();
    let q = l.critic.forward(frames, extra);
    let (q, qv) = fan(q);
    let qv = qv.as_vec();
    let loss = ((q - y).square() * w).mean();
    let critic_loss = loss.array() as f64;
    let mut gc = l.critic.read_grads(loss.backward());
    let critic_grad_norm = clip_by_norm(&mut gc, cfg.grad_clip);
    l.opt_critic.step(&mut l.critic, &gc);
    let mut td_abs = 0.0;
    for (i, (&idx, &qi)) in p.idx.iter().zip(&qv).enumerate() {
        let td = p.y[i] as f64 - qi as f64;
        td_abs += td.abs();
        per.update(idx, td);
    }

    // Actor, through the updated critic.
    let feats = l.critic.features(joint);
    let ga = l.actor.alloc_grads();
    let own: Vec<Batch<OwnedTape<f32, Cpu>>> = p
        .own
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let t = dev.tensor_from_vec(f, (b, dw));
            if i == 0 {
                t.traced(ga.clone())
            } else {
                t.retaped()
            }
        })
        .collect();
    let out = l.actor.forward(own, Vec::new());
    let (out, plain) = fan(out);
    let reg = plain.retaped::<OwnedTape<f32, Cpu>>().square().mean() * cfg.actor_reg;
    let mine = match l.kind {
        Kind::Uav => {
            let eps = dev.tensor_from_vec(p.noise, (b, 2));
            policy::uav_action_tensor(out, &eps)
        }
        Kind::Ugv => {
            let n = layout.widths[k];
            let bias = dev.tensor_from_vec(policy::mask_bias(&p.own_mask), (b, n));
            let g = dev.tensor_from_vec(p.noise, (b, n));
            policy::ugv_action_tensor(out, &bias, &g).0
        }
    };
    let mut mine = Some(mine);
    let extra: Vec<Batch<OwnedTape<f32, Cpu>>> = (0..k_n)
        .map(|j| {
            if j == k {
                mine.take()
                    .unwrap_or_else(|| unreachable!("own block once"))
            } else {
                dev.tensor_from_vec(act_blocks[j].clone(), (b, layout.widths[j]))
                    .retaped()
            }
        })
        .collect();
    let q_pi = l.critic.head(feats.retaped(), extra);
    let pg = q_pi.mean().negate();
    let actor_loss = pg.array() as f64;
    let loss = pg + reg;
    let mut gac = l.actor.read_grads(loss.backward());
    let actor_grad_norm = clip_by_norm(&mut gac, cfg.grad_clip);
    l.opt_actor.step(&mut l.actor, &gac);
    l.actor_t.soft_update_from(&l.actor, cfg.tau);
    l.critic_t.soft_update_from(&l.critic, cfg.tau);
    AgentLog {
        critic_loss,
        actor_loss,
        q_mean: qv.iter().map(|&x| x as f64).sum::<f64>() / b as f64,
        td_abs: td_abs / b as f64,
        critic_grad_norm,
        actor_grad_norm,
    }
}

/// Creates (if needed) a run directory and writes its `config.toml`.
///
/// # Errors
/// [`RunError::Io`] naming the path.
pub fn prepare_run_dir(dir: &Path, cfg: &EDivertConfig) -> Result<(), EDivertError> {
    Ok(crate::run::write_run_config(dir, &cfg.to_toml())?)
}

/// Drops the log lines written after the checkpoint a run resumes from (iteration greater
/// than `iterations`); atomic; a missing log is fine.
pub(crate) fn truncate_log(path: &Path, iterations: u64) -> Result<(), EDivertError> {
    Ok(crate::run::truncate_jsonl(path, "iteration", iterations).map_err(RunError::io(path))?)
}

/// The environment of a configuration's campus (reference profile, built-in data).
///
/// # Errors
/// An unknown campus or unloadable data.
pub fn template_env(cfg: &EDivertConfig) -> Result<Env, EDivertError> {
    use crate::scenario::LoadError;
    crate::scenario::load_env_with(
        cfg.campus()?,
        agsc_core::Profile::Reference,
        None,
        &cfg.scenario,
    )
    .map_err(|e| match e {
        LoadError::Override(o) => {
            EDivertError::Config(EDivertConfigError::Invalid(format!("[scenario] {o}")))
        }
        LoadError::Sim(s) => s.into(),
    })
}

/// Whether `dir` holds an e-Divert run (its `config.toml` says `algo = "e-divert"`).
///
/// # Errors
/// An unreadable or unparsable `config.toml`.
pub fn is_run_dir(dir: &Path) -> Result<bool, EDivertConfigError> {
    Ok(
        super::config::algo_of_file(&dir.join("config.toml"))?.as_deref()
            == Some(super::config::ALGO_NAME),
    )
}

/// Runs `agsc train --algo e-divert`: a fresh run into `out` (default
/// `runs/e-divert-<campus>-s<seed>`) or the continuation of `resume`. `--envs` sets the
/// number of workers. Returns the run directory.
///
/// # Errors
/// A bad configuration (naming the file and key), flags that contradict a resumed run, or any
/// training error.
pub fn train_command(req: &TrainRequest) -> Result<PathBuf, EDivertError> {
    if let Some(dir) = &req.resume {
        // Held until the run returns, as for the learners: two trainers never share a run.
        let _lock = claim_existing(dir)?;
        let (mut cfg, state) = read_checkpoint(&dir.join(CHECKPOINT_FILE))?;
        cfg.steps = req.resumed_budget(
            dir,
            &ResumedRun {
                campus: &cfg.campus,
                seed: cfg.seed,
                envs: cfg.workers,
                scenario: &cfg.scenario,
                steps: cfg.steps,
                done: state.total_steps,
            },
        )?;
        let env = template_env(&cfg)?;
        let mut t = EDivert::restore(cfg, state, &env)?;
        prepare_run_dir(dir, &t.cfg)?;
        truncate_log(&dir.join(LOG_FILE), t.iterations)?;
        t.run(Some(dir), req.progress)?;
        return Ok(dir.clone());
    }
    let mut cfg = match &req.config {
        Some(p) => EDivertConfig::from_toml_file(p)?,
        None => EDivertConfig::default(),
    };
    if let Some(c) = &req.campus {
        cfg.campus = c.clone();
    }
    if let Some(s) = req.steps {
        cfg.steps = s;
    }
    if let Some(s) = req.seed {
        cfg.seed = s;
    }
    if let Some(e) = req.envs {
        cfg.workers = e;
    }
    cfg.scenario = cfg.scenario.merged(&req.scenario);
    cfg.validate()?;
    let dir = req.out.clone().unwrap_or_else(|| {
        default_dir(
            super::config::ALGO_NAME,
            &cfg.campus,
            &cfg.scenario,
            cfg.seed,
        )
    });
    // Held until the run returns.
    let _lock = claim_new(&dir)?;
    let env = template_env(&cfg)?;
    let mut t = EDivert::new(cfg, &env)?;
    prepare_run_dir(&dir, &t.cfg)?;
    remove_orphan_log(&dir)?;
    t.run(Some(&dir), req.progress)?;
    Ok(dir)
}

/// `agsc bench train --algo e-divert`: fills the buffers to `learning_starts` (untimed), then
/// times `iterations` iterations (acting + learning).
///
/// # Errors
/// As [`EDivert::iterate`].
pub fn bench(
    cfg: EDivertConfig,
    template: &Env,
    iterations: u64,
) -> Result<TrainBench, EDivertError> {
    let mut t = EDivert::new(cfg, template)?;
    while (t.store.len() as u64) < t.cfg.learning_starts {
        t.iterate()?;
    }
    t.iterate()?;
    let s0 = t.seconds;
    let cpu0 = process_cpu_seconds();
    for _ in 0..iterations {
        t.iterate()?;
    }
    let transitions = iterations * t.cfg.round_transitions();
    let (r, u) = (t.seconds.0 - s0.0, t.seconds.1 - s0.1);
    let tps = transitions as f64 / (r + u);
    Ok(TrainBench {
        updates: iterations * t.cfg.updates_per_round as u64,
        transitions,
        rollout_s: r,
        update_s: u,
        transitions_per_s: tps,
        projected_1m_min: 1e6 / tps / 60.0,
        cpu_s: cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use agsc_core::{Campus, Profile};

    /// A small but complete configuration: two workers, updates from the start.
    pub(crate) fn small() -> EDivertConfig {
        EDivertConfig {
            workers: 2,
            worker_steps: 10,
            batch: 8,
            buffer: 500,
            learning_starts: 100,
            encoder_width: 16,
            lstm_units: 8,
            hidden: 32,
            steps: 600,
            ..EDivertConfig::default()
        }
    }

    #[test]
    fn critic_reads_every_vehicle_in_agent_order_and_actions_respect_masks() {
        let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
        let mut t = EDivert::new(small(), &env).unwrap();
        for _ in 0..8 {
            t.iterate().unwrap();
        }
        assert!(t.updates() > 0);
        let (k_n, d) = (t.store.agents, t.store.obs_dim);
        let a_w = t.store.layout.total();
        assert_eq!((k_n, a_w), (4, 24));
        // Every UGV action the workers took was selectable in its state.
        let (g_n, n) = (t.store.num_ugv, t.store.n_actions);
        let mut checked = 0;
        for ep in t.store.episodes.values() {
            for (s, row) in ep.rows.iter().enumerate() {
                for (g, &c) in row.ugv.iter().enumerate() {
                    assert!(ep.masks[s * g_n * n + g * n + c], "masked choice taken");
                    checked += 1;
                }
            }
        }
        assert!(checked > 100);
        let shapes = shapes(&t.cfg, &t.store, Kind::Ugv);
        assert_eq!(
            shapes.1.frame,
            k_n * d,
            "the critic frame is the joint observation"
        );
        assert_eq!(
            shapes.1.extra(),
            &[2, 2, 10, 10],
            "one action block per vehicle"
        );
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for k in [0, 3] {
            let mut r2 = rng.clone();
            let p = t.prepare(k, &mut rng);
            // The same draws locate the slots again.
            let samples = t.store.per[k].sample(t.cfg.batch, &mut r2);
            for (r, s) in samples.iter().enumerate() {
                let slot = t.store.slots[s.index];
                let ep = &t.store.episodes[&slot.episode];
                let tt = slot.t as usize;
                let h = t.cfg.history;
                // Last frame of the critic window: [o_1 | o_2 | o_3 | o_4] at frame t.
                let joint = &p.joint[h - 1][r * k_n * d..(r + 1) * k_n * d];
                assert_eq!(joint, &ep.frames[tt * k_n * d..(tt + 1) * k_n * d]);
                // The actor window is agent k's block of it.
                assert_eq!(
                    &p.own[h - 1][r * d..(r + 1) * d],
                    &joint[k * d..(k + 1) * d]
                );
                // Oldest frame: t − 2, clamped at 0.
                let f0 = tt.saturating_sub(h - 1);
                assert_eq!(
                    &p.joint[0][r * k_n * d..(r + 1) * k_n * d],
                    &ep.frames[f0 * k_n * d..(f0 + 1) * k_n * d]
                );
                // Joint action: [uav1 (2) | uav2 (2) | ugv1 one-hot (10) | ugv2 one-hot (10)].
                let a = &p.actions[r * a_w..(r + 1) * a_w];
                let row = &ep.rows[tt];
                assert_eq!(a[0] as f64, row.uav[0][0]);
                assert_eq!(a[3] as f64, row.uav[1][1]);
                assert_eq!(a[4 + row.ugv[0]], 1.0);
                assert_eq!(a[14 + row.ugv[1]], 1.0);
                assert_eq!(a[4..].iter().sum::<f32>(), 2.0);
                if k == 3 {
                    assert_eq!(
                        &p.own_mask[r * n..(r + 1) * n],
                        &ep.masks[tt * g_n * n + n..tt * g_n * n + 2 * n]
                    );
                }
                assert!(p.y[r].is_finite() && p.weights[r] > 0.0 && p.weights[r] <= 1.0);
            }
        }
        // The critic's output depends on every vehicle's observation and action block.
        let l = &t.learners[0];
        let dev = Cpu::default();
        let b = 1;
        let frames: Vec<Vec<f32>> = (0..3).map(|i| vec![0.1 * i as f32; k_n * d]).collect();
        let blocks: Vec<Vec<f32>> = vec![vec![0.5; 2], vec![0.5; 2], vec![0.1; 10], vec![0.1; 10]];
        let q = |fr: &[Vec<f32>], bl: &[Vec<f32>]| -> f32 {
            let f = fr
                .iter()
                .map(|v| dev.tensor_from_vec(v.clone(), (b, k_n * d)))
                .collect();
            let e = bl
                .iter()
                .map(|v| dev.tensor_from_vec(v.clone(), (b, v.len())))
                .collect();
            l.critic.forward(f, e).as_vec()[0]
        };
        let base = q(&frames, &blocks);
        for j in 0..k_n {
            let mut fr = frames.clone();
            for x in &mut fr[2][j * d..(j + 1) * d] {
                *x += 0.5;
            }
            assert_ne!(q(&fr, &blocks), base, "observation of vehicle {j} ignored");
            let mut bl = blocks.clone();
            bl[j][0] += 0.5;
            assert_ne!(q(&frames, &bl), base, "action of vehicle {j} ignored");
        }
    }
}
