//! The one training configuration ([`TrainConfig`]), its defaults (docs/algorithms.md §0) and the
//! algorithm presets of `agsc train --algo`.
//!
//! A TOML file may set any subset of the fields (missing ones keep their defaults; unknown
//! keys are an error), e.g.
//! ```toml
//! algo = "ippo"
//! envs = 16
//! k_epochs = 4
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The algorithm presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// h/i-MADRL: IPPO + i-EOI + h-CoPO (critics V, V_uav, V_car, V_global).
    HiMadrl,
    /// h/i-MADRL(CoPO): IPPO + i-EOI + CoPO (one neighbourhood, one angle; V, V_nei, V_global).
    HiMadrlCopo,
    /// Independent PPO with local critics.
    Ippo,
    /// IPPO + i-EOI.
    IppoEoi,
    /// IPPO + h-CoPO (no i-EOI).
    IppoHcopo,
    /// MAPPO: IPPO actors, centralised critic on the max-pooled state with value normalisation.
    Mappo,
}

/// Which coordination plug-in an algorithm uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coop {
    /// None: only the own critic V.
    None,
    /// CoPO (copo_kind 1): V, V_nei, V_global.
    Copo,
    /// h-CoPO (copo_kind 2): V, V_uav, V_car, V_global.
    Hcopo,
}

impl Algo {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Algo::HiMadrl => "hi-madrl",
            Algo::HiMadrlCopo => "hi-madrl-copo",
            Algo::Ippo => "ippo",
            Algo::IppoEoi => "ippo-eoi",
            Algo::IppoHcopo => "ippo-hcopo",
            Algo::Mappo => "mappo",
        }
    }

    /// Uses the i-EOI intrinsic reward.
    pub fn eoi(self) -> bool {
        matches!(self, Algo::HiMadrl | Algo::HiMadrlCopo | Algo::IppoEoi)
    }

    /// Coordination plug-in.
    pub fn coop(self) -> Coop {
        match self {
            Algo::HiMadrl | Algo::IppoHcopo => Coop::Hcopo,
            Algo::HiMadrlCopo => Coop::Copo,
            _ => Coop::None,
        }
    }

    /// Critics read the max-pooled union state and V is value-normalised (MAPPO).
    pub fn centralised(self) -> bool {
        self == Algo::Mappo
    }

    /// Number of critics per agent.
    pub fn num_critics(self) -> usize {
        match self.coop() {
            Coop::None => 1,
            Coop::Copo => 3,
            Coop::Hcopo => 4,
        }
    }
}

/// How the i-EOI classifier's logits become the intrinsic reward `r_in^k` (docs/algorithms.md §6,
/// §11.A.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EoiReward {
    /// The intended posterior p(k | o^k): softmax over the K agents.
    Agents,
    /// The reference code's signal: agent k's logit softmaxed over the E parallel environments
    /// at the same time step (mean exactly 1/E), kept to measure the method as it was run.
    Envs,
}

/// How ω_in changes over training (Table IV).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EoiSchedule {
    /// The reference's: ω_in is multiplied by `eoi_coef_decay` at the start of every update
    /// (constant with the default decay 1).
    Exponential,
    /// ω_in stays `eoi_coef` (refuses an `eoi_coef_decay` other than 1).
    Constant,
    /// ω_in falls linearly from `eoi_coef` at the first update to 0 after the last: update
    /// u = 0, 1, …, U−1 of the budget's U uses `eoi_coef·(1 − u/U)` (refuses an
    /// `eoi_coef_decay` other than 1).
    Linear,
}

/// How the actor and critic learning rates change over training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LrSchedule {
    /// `actor_lr` and `critic_lr` throughout (the reference's).
    Constant,
    /// Linear annealing to 0 over the budget: update u = 0, 1, …, U−1 of the budget's U uses
    /// `lr·(1 − u/U)` (as CleanRL's `anneal_lr`).
    Linear,
}

/// Fields whose default changed after runs without them had been written, with the value those
/// runs were trained with (string-valued TOML): what [`TrainConfig::from_stored_toml`] fills in
/// when a stored configuration lacks one. Every other field added over time defaults to the
/// behaviour from before it existed, so it needs no entry. A default change of a field that
/// older run files lack adds its entry here.
pub const STORED_FIELD_ORIGINS: &[(&str, &str)] = &[
    // Added 2026-12-17 with "constant" as default; "linear" is the default since 2026-12-22.
    ("lr_schedule", "constant"),
];

/// Every knob of a training run. Defaults are the reference code's (docs/algorithms.md §0) unless
/// noted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Campus dataset, `"purdue"` or `"ncsu"`. Default `"purdue"`.
    pub campus: String,
    /// Algorithm preset. Default `hi-madrl`.
    pub algo: Algo,
    /// Master seed of every random stream (network init, action sampling, shuffles). Default 0.
    pub seed: u64,
    /// Parallel environments E (`n_rollout_threads`). Default 32.
    pub envs: usize,
    /// Transition budget (over envs, not agents); training runs `ceil(steps / t_horizon)`
    /// updates. Default 1,000,000 (489 updates at the default horizon).
    pub steps: u64,
    /// Transitions per update, summed over envs (`T_horizon`); must be a multiple of `envs`.
    /// Default 2048.
    pub t_horizon: usize,
    /// Discount γ. Default 0.99.
    pub gamma: f32,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f32,
    /// PPO clip ε (`clip_rate`). Default 0.2.
    pub clip: f64,
    /// PPO epochs per update (`K_epochs`). Default 10.
    pub k_epochs: usize,
    /// Minibatch size for actors, critics and LCFs (`batch_size`). Default 64.
    pub minibatch: usize,
    /// Hidden width of actors and critics (`net_width`). Default 150.
    pub width: usize,
    /// Actor Adam learning rate (`a_lr`) at the first update. Default 4e-4, annealed by
    /// `lr_schedule` (the reference: 2e-4, constant; docs/algorithms.md §15).
    pub actor_lr: f32,
    /// Critic Adam learning rate (`c_lr`) at the first update. Default 4e-4, annealed as
    /// `actor_lr` (the reference: 2e-4, constant).
    pub critic_lr: f32,
    /// Schedule of `actor_lr` and `critic_lr`: `"constant"` (the reference's) or `"linear"`
    /// (annealed to 0 over the budget, so the mean rate of a run is half the initial one). The
    /// EOI and LCF rates stay constant. Default `"linear"` (docs/algorithms.md §15).
    pub lr_schedule: LrSchedule,
    /// L2 coefficient on critic weight matrices (the reference's `l2_reg` = 1e-3). Default 0:
    /// on this environment's reward scale (≈ 1e-3 per agent and step) the reference's penalty
    /// outweighs the value MSE and collapses every critic to a constant (explained variance 0);
    /// see docs/algorithms.md and `RESULTS.md`.
    pub critic_l2: f32,
    /// Initial entropy coefficient. Default 1e-3.
    pub entropy_coef: f64,
    /// Multiplicative entropy decay applied at the start of every update. Default 1 (a
    /// constant bonus; the reference decays it × 0.99 per update to ≈ 7e-6 at 1M, which lost
    /// to the constant one over 5 seeds per campus, docs/algorithms.md §15).
    pub entropy_decay: f64,
    /// Multiplier of the entropy coefficient in the UGVs' actor loss (their categorical over
    /// the road candidates); the UAVs' Beta policies keep `entropy_coef`. Default 1 (the
    /// reference's one coefficient for every agent).
    pub ugv_entropy_scale: f64,
    /// Actor gradient clip (global L2 norm). Default 40.
    pub actor_grad_clip: f64,
    /// Use the action mask in the UGV update (ratio, entropy, meta-gradient) as in the rollout
    /// (decision on §11.A.6). `false` reproduces the reference's unmasked update. Default true.
    pub mask_in_update: bool,
    /// Intrinsic-reward weight ω_in. Default 0.003 / 32 = 9.375e-5: the reference's `eoi3_coef`
    /// = 0.003 was tuned with its over-envs softmax (§11.A.1), whose mean is 1/E = 1/32; with
    /// the intended p(k | o) (≈ 1 once the classifier is confident) 0.003 makes the intrinsic
    /// term ≈ 2.4× the extrinsic reward per step and training collapses (`RESULTS.md`).
    pub eoi_coef: f64,
    /// Multiplicative decay of ω_in per update (`eoi_coef_decay`). Default 1.0.
    pub eoi_coef_decay: f64,
    /// How ω_in changes over training: `"exponential"` (by `eoi_coef_decay`, the reference's),
    /// `"constant"` or `"linear"` (to 0 over the budget). Default `"exponential"`.
    pub eoi_coef_schedule: EoiSchedule,
    /// Which normalisation of the classifier gives r_in: `"agents"` (p(k | o), the intended
    /// one) or `"envs"` (the reference code's). Default `"agents"`.
    pub eoi_reward: EoiReward,
    /// Weight ε of the EOI entropy regulariser. Default 0.1.
    pub eoi_entropy: f64,
    /// EOI classifier minibatch. Default 256.
    pub eoi_minibatch: usize,
    /// EOI classifier hidden width. Default 128.
    pub eoi_width: usize,
    /// EOI classifier learning rate (the reference uses its `a_lr`, 2e-4), constant. Default 2e-4.
    pub eoi_lr: f32,
    /// LCF meta-gradient epochs per update (`W_epochs`). Default 5.
    pub w_epochs: usize,
    /// LCF Adam learning rate (`svo_lr`). Default 1e-4.
    pub lcf_lr: f64,
    /// Initial h-CoPO φ in degrees: 0 or 90 (the reference's lookup, φ ≈ 0.03° / 89.97°) or any
    /// angle in (0, 90) (exact inverse of the mapping). Default 30: from the reference's 0 the
    /// LCF meta-gradient never moves φ (sin φ ≈ 5e-4, so the neighbours' advantages never enter
    /// the actor's) and h-CoPO is inert (docs/algorithms.md §15, `RESULTS.md`).
    pub hcopo_phi_deg: f64,
    /// Initial h-CoPO θ (χ) in degrees: 45, 135, 315 (the reference's lookup) or any angle in
    /// (0, 360). Default 45.
    pub hcopo_theta_deg: f64,
    /// The √2 factor on the UAV-neighbour term of A_CO (`hcopo_sqrt2_scale`). Default true.
    pub hcopo_sqrt2_scale: bool,
    /// Skip the LCF meta-gradient (`svo_frozen`). Default false.
    pub lcf_frozen: bool,
    /// MAPPO ValueNorm decay β (running mean / mean-square with debiasing). Default 0.99999.
    pub value_norm_beta: f64,
    /// Write a checkpoint every this many updates (and always at the end). Default 10.
    pub checkpoint_every: u64,
    /// Validate the actors every this many updates (0: never; only when training into a run
    /// directory): one deterministic episode and `validation_episodes` sampled ones, on sampling
    /// streams of their own (the training streams are untouched, so training is the same with
    /// or without it). The actors with the best score, min(deterministic λ, mean sampled λ), are
    /// kept as `validated-policy.bin` (docs/algorithms.md §9). Default 10.
    pub validate_every: u64,
    /// Sampled episodes per validation (at most [`MAX_VALIDATION_EPISODES`]; 0: the
    /// deterministic episode alone decides). Default 10.
    pub validation_episodes: usize,
    /// Worker threads (0 = all cores). Default 0. More than the machine's cores is refused
    /// unless `allow_threads_above_cores` is set; never more than [`MAX_THREADS`].
    pub threads: usize,
    /// Accept `threads` above the number of cores (oversubscription). Default false.
    pub allow_threads_above_cores: bool,
    /// Shared parameters (Table III "w/ SP"): the vehicles of one type share one actor and one
    /// critic bank (and LCF, optimiser states, value normaliser), trained on all their samples
    /// together; every network input gets the agent's one-hot id among the vehicles of its
    /// type appended. Default false (one learner per vehicle).
    pub share_params: bool,
    /// Centralised critics (Table III "w/ CC"): every critic reads the global state — the
    /// element-wise maximum of the agents' observations that MAPPO's critic reads — instead of
    /// the agent's own observation. Default false. Refused with `mappo`, whose critic already
    /// reads it.
    pub central_critic: bool,
    /// Scenario overrides (the `[scenario]` table: numbers of UAVs / UGVs, subchannels, UAV
    /// height, SINR threshold, neighbour range). Default: none, the campus's reference scenario.
    /// Kept last: TOML writes tables after plain values.
    pub scenario: crate::scenario::ScenarioOverrides,
}

/// Most parallel environments a configuration may ask for.
pub const MAX_ENVS: usize = 1024;
/// Largest `t_horizon` (transitions per update; the rollout buffer grows with it).
pub const MAX_T_HORIZON: usize = 65_536;
/// Widest hidden layer (`width`, `eoi_width`): parameters grow with its square.
pub const MAX_WIDTH: usize = 2048;
/// Most epochs per update (`k_epochs`, `w_epochs`).
pub const MAX_EPOCHS: usize = 1000;
/// Most sampled episodes per validation (`validation_episodes`).
pub const MAX_VALIDATION_EPISODES: usize = 1000;
/// Most worker threads, even with `allow_threads_above_cores`.
pub const MAX_THREADS: usize = 256;

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            campus: "purdue".into(),
            algo: Algo::HiMadrl,
            seed: 0,
            envs: 32,
            steps: 1_000_000,
            t_horizon: 2048,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            k_epochs: 10,
            minibatch: 64,
            width: 150,
            actor_lr: 4e-4,
            critic_lr: 4e-4,
            lr_schedule: LrSchedule::Linear,
            critic_l2: 0.0,
            entropy_coef: 1e-3,
            entropy_decay: 1.0,
            ugv_entropy_scale: 1.0,
            actor_grad_clip: 40.0,
            mask_in_update: true,
            eoi_coef: 0.003 / 32.0,
            eoi_coef_decay: 1.0,
            eoi_coef_schedule: EoiSchedule::Exponential,
            eoi_reward: EoiReward::Agents,
            eoi_entropy: 0.1,
            eoi_minibatch: 256,
            eoi_width: 128,
            eoi_lr: 2e-4,
            w_epochs: 5,
            lcf_lr: 1e-4,
            hcopo_phi_deg: 30.0,
            hcopo_theta_deg: 45.0,
            hcopo_sqrt2_scale: true,
            lcf_frozen: false,
            value_norm_beta: 0.99999,
            checkpoint_every: 10,
            validate_every: 10,
            validation_episodes: 10,
            threads: 0,
            allow_threads_above_cores: false,
            share_params: false,
            central_critic: false,
            scenario: Default::default(),
        }
    }
}

/// A configuration that cannot be read or is inconsistent.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for [`TrainConfig`].
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Parser message (with line and column).
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

impl TrainConfig {
    /// Reads a TOML file (a subset of the fields; the rest keep their defaults).
    ///
    /// # Errors
    /// [`ConfigError::Io`] / [`ConfigError::Parse`] naming the file, or
    /// [`ConfigError::Invalid`] from [`Self::validate`].
    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        Self::parse_file(path, toml::from_str)
    }

    /// Reads `path` and parses it with `parse`, naming the file in either error.
    fn parse_file(
        path: &Path,
        parse: impl FnOnce(&str) -> Result<Self, toml::de::Error>,
    ) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        parse(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Reads a configuration a run stored (its `config.toml`, or the copy inside a checkpoint
    /// or an actor snapshot). Unlike a configuration a user writes, a field missing here means
    /// the run was written before the field existed, so it gets the value every run had then
    /// ([`STORED_FIELD_ORIGINS`]), not today's default: a run trained at a constant learning
    /// rate before `lr_schedule` existed must not resume, or be checked against a study, as
    /// an annealed one.
    ///
    /// # Errors
    /// The TOML parser's message: malformed text or a value of the wrong type.
    pub fn from_stored_toml(text: &str) -> Result<Self, toml::de::Error> {
        let mut table: toml::Table = toml::from_str(text)?;
        for (key, value) in STORED_FIELD_ORIGINS {
            if !table.contains_key(*key) {
                table.insert(
                    (*key).to_string(),
                    toml::Value::String((*value).to_string()),
                );
            }
        }
        toml::Value::Table(table).try_into()
    }

    /// [`Self::from_stored_toml`] on a file.
    ///
    /// # Errors
    /// [`ConfigError::Io`] / [`ConfigError::Parse`] naming the file.
    pub fn from_stored_file(path: &Path) -> Result<Self, ConfigError> {
        Self::parse_file(path, Self::from_stored_toml)
    }

    /// The configuration as TOML (what a run directory's `config.toml` holds).
    pub fn to_toml(&self) -> String {
        // Every field is a plain scalar or string: serialisation cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// Number of updates the budget buys: `ceil(steps / t_horizon)`.
    pub fn total_updates(&self) -> u64 {
        self.steps.div_ceil(self.t_horizon as u64)
    }

    /// Vectorised steps per update, `t_horizon / envs`.
    pub fn steps_per_update(&self) -> usize {
        self.t_horizon / self.envs
    }

    /// The campus.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an unknown name.
    pub fn campus(&self) -> Result<agsc_core::Campus, ConfigError> {
        agsc_core::Campus::from_name(&self.campus).ok_or_else(|| {
            ConfigError::Invalid(format!(
                "campus `{}` (expected purdue or ncsu)",
                self.campus
            ))
        })
    }

    /// The scenario this configuration trains on: the campus's reference scenario with the
    /// `[scenario]` overrides applied.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for an unknown campus or an out-of-range override.
    pub fn scenario(&self) -> Result<agsc_core::Scenario, ConfigError> {
        let mut sc = agsc_core::Scenario::reference(self.campus()?);
        self.scenario
            .apply(&mut sc)
            .map_err(|e| ConfigError::Invalid(format!("[scenario] {e}")))?;
        Ok(sc)
    }

    /// ω_in for the update after `updates` updates, from the one used in the previous update
    /// (`prev`; `eoi_coef` before the first).
    pub fn next_eoi_coef(&self, prev: f64, updates: u64) -> f64 {
        match self.eoi_coef_schedule {
            EoiSchedule::Exponential => prev * self.eoi_coef_decay,
            EoiSchedule::Constant => self.eoi_coef,
            EoiSchedule::Linear => {
                let total = self.total_updates().max(1);
                self.eoi_coef * (1.0 - updates.min(total) as f64 / total as f64)
            }
        }
    }

    /// The entropy coefficient of an agent of `kind` when the (decayed) coefficient is `coef`:
    /// `coef` for a UAV, `coef · ugv_entropy_scale` for a UGV.
    pub fn entropy_coef_of(&self, kind: super::agent::AgentKind, coef: f64) -> f64 {
        match kind {
            super::agent::AgentKind::Uav => coef,
            super::agent::AgentKind::Ugv => coef * self.ugv_entropy_scale,
        }
    }

    /// Factor on `actor_lr` and `critic_lr` for the update after `updates` updates.
    pub fn lr_factor(&self, updates: u64) -> f32 {
        match self.lr_schedule {
            LrSchedule::Constant => 1.0,
            LrSchedule::Linear => {
                let total = self.total_updates().max(1);
                (1.0 - updates.min(total) as f64 / total as f64) as f32
            }
        }
    }

    /// Critics read the union state: MAPPO always, any other preset with `central_critic`.
    pub fn critics_read_union_state(&self) -> bool {
        self.algo.centralised() || self.central_critic
    }

    /// Checks ranges and consistency: every float finite and in its documented range, every
    /// count and size within the bounds above (checked before anything is allocated).
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the offending field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        self.scenario()?;
        self.validate_floats()?;
        self.validate_sizes()?;
        if self.envs == 0 {
            return bad("envs must be at least 1".into());
        }
        if self.t_horizon == 0 || !self.t_horizon.is_multiple_of(self.envs) {
            return bad(format!(
                "t_horizon ({}) must be a positive multiple of envs ({})",
                self.t_horizon, self.envs
            ));
        }
        if self.minibatch == 0 || self.eoi_minibatch == 0 {
            return bad("minibatch sizes must be at least 1".into());
        }
        if self.width == 0 || self.eoi_width == 0 {
            return bad("network widths must be at least 1".into());
        }
        if !(self.clip > 0.0 && self.clip < 1.0) {
            return bad(format!("clip ({}) must be in (0, 1)", self.clip));
        }
        if !(self.gamma > 0.0
            && self.gamma <= 1.0
            && self.gae_lambda >= 0.0
            && self.gae_lambda <= 1.0)
        {
            return bad("gamma must be in (0, 1] and gae_lambda in [0, 1]".into());
        }
        if self.central_critic && self.algo.centralised() {
            return bad(format!(
                "central_critic = true does not apply to {}: its critic already reads the global (union) state",
                self.algo.name()
            ));
        }
        if self.eoi_coef_schedule != EoiSchedule::Exponential {
            if !self.algo.eoi() {
                return bad(format!(
                    "eoi_coef_schedule applies to presets with i-EOI, not to {}",
                    self.algo.name()
                ));
            }
            if self.eoi_coef_decay != 1.0 {
                return bad(format!(
                    "eoi_coef_decay = {} is the exponential schedule's; it does not combine with eoi_coef_schedule = \"{}\"",
                    self.eoi_coef_decay,
                    if self.eoi_coef_schedule == EoiSchedule::Linear { "linear" } else { "constant" }
                ));
            }
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every must be at least 1".into());
        }
        if self.validation_episodes > MAX_VALIDATION_EPISODES {
            return bad(format!(
                "validation_episodes = {} is above the limit of {MAX_VALIDATION_EPISODES}",
                self.validation_episodes
            ));
        }
        if self.algo.coop() == Coop::Hcopo {
            crate::learn::lcf::Lcf::hcopo(
                self.hcopo_phi_deg,
                self.hcopo_theta_deg,
                self.hcopo_sqrt2_scale,
            )
            .map_err(|e| ConfigError::Invalid(format!("hcopo_phi_deg / hcopo_theta_deg: {e}")))?;
        }
        Ok(())
    }

    fn validate_floats(&self) -> Result<(), ConfigError> {
        // (name, value, lowest, lowest included, highest)
        let checks: [(&str, f64, f64, bool, f64); 16] = [
            ("actor_lr", f64::from(self.actor_lr), 0.0, false, 1.0),
            ("critic_lr", f64::from(self.critic_lr), 0.0, false, 1.0),
            ("eoi_lr", f64::from(self.eoi_lr), 0.0, false, 1.0),
            ("lcf_lr", self.lcf_lr, 0.0, false, 1.0),
            ("critic_l2", f64::from(self.critic_l2), 0.0, true, 1.0e3),
            ("entropy_coef", self.entropy_coef, 0.0, true, 1.0e3),
            ("entropy_decay", self.entropy_decay, 0.0, false, 1.0),
            (
                "ugv_entropy_scale",
                self.ugv_entropy_scale,
                0.0,
                true,
                1.0e6,
            ),
            ("actor_grad_clip", self.actor_grad_clip, 0.0, false, 1.0e9),
            ("eoi_coef", self.eoi_coef, 0.0, true, 1.0e3),
            ("eoi_coef_decay", self.eoi_coef_decay, 0.0, false, 1.0),
            ("eoi_entropy", self.eoi_entropy, 0.0, true, 1.0e3),
            ("value_norm_beta", self.value_norm_beta, 0.0, false, 1.0),
            ("hcopo_phi_deg", self.hcopo_phi_deg, 0.0, true, 90.0),
            ("hcopo_theta_deg", self.hcopo_theta_deg, 0.0, true, 360.0),
            ("gamma", f64::from(self.gamma), 0.0, false, 1.0),
        ];
        for (name, v, lo, lo_in, hi) in checks {
            let above = if lo_in { v >= lo } else { v > lo };
            if !(v.is_finite() && above && v <= hi) {
                let open = if lo_in { '[' } else { '(' };
                return Err(ConfigError::Invalid(format!(
                    "{name} = {v} must be a finite number in {open}{lo}, {hi}]"
                )));
            }
        }
        Ok(())
    }

    fn validate_sizes(&self) -> Result<(), ConfigError> {
        let counts: [(&str, usize, usize); 7] = [
            ("envs", self.envs, MAX_ENVS),
            ("t_horizon", self.t_horizon, MAX_T_HORIZON),
            ("width", self.width, MAX_WIDTH),
            ("eoi_width", self.eoi_width, MAX_WIDTH),
            ("k_epochs", self.k_epochs, MAX_EPOCHS),
            ("w_epochs", self.w_epochs, MAX_EPOCHS),
            (
                "minibatch",
                self.minibatch.max(self.eoi_minibatch),
                MAX_T_HORIZON,
            ),
        ];
        for (name, v, max) in counts {
            if v > max {
                return Err(ConfigError::Invalid(format!(
                    "{name} = {v} is above the limit of {max}"
                )));
            }
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if self.threads > MAX_THREADS {
            return Err(ConfigError::Invalid(format!(
                "threads = {} is above the limit of {MAX_THREADS}",
                self.threads
            )));
        }
        if self.threads > cores && !self.allow_threads_above_cores {
            return Err(ConfigError::Invalid(format!(
                "threads = {} is more than this machine's {cores} cores; set \
                 allow_threads_above_cores = true to oversubscribe",
                self.threads
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lr_schedules() {
        let mut c = TrainConfig {
            steps: 10 * 2048,
            lr_schedule: LrSchedule::Constant,
            ..TrainConfig::default()
        };
        assert_eq!(TrainConfig::default().lr_schedule, LrSchedule::Linear);
        assert_eq!(c.total_updates(), 10);
        assert_eq!(c.lr_factor(0), 1.0);
        assert_eq!(c.lr_factor(9), 1.0);
        c.lr_schedule = LrSchedule::Linear;
        assert_eq!(c.lr_factor(0), 1.0);
        assert!((c.lr_factor(5) - 0.5).abs() < 1e-7);
        assert!((c.lr_factor(9) - 0.1).abs() < 1e-7);
        assert_eq!(c.lr_factor(10), 0.0);
        assert_eq!(c.lr_factor(99), 0.0);
        let p: TrainConfig = toml::from_str("lr_schedule = \"linear\"\n").unwrap();
        assert_eq!(p.lr_schedule, LrSchedule::Linear);
        assert!(toml::from_str::<TrainConfig>("lr_schedule = \"cosine\"\n").is_err());
    }

    /// A run stored before `lr_schedule` existed was trained at constant rates: read back, it
    /// must say so (and resume so), while a user's file without the key gets today's default.
    #[test]
    fn stored_configurations_keep_the_values_of_their_time() {
        let old = "algo = \"hi-madrl\"\nactor_lr = 2e-4\n";
        let stored = TrainConfig::from_stored_toml(old).unwrap();
        assert_eq!(stored.lr_schedule, LrSchedule::Constant);
        let user: TrainConfig = toml::from_str(old).unwrap();
        assert_eq!(user.lr_schedule, LrSchedule::Linear);
        // A stored value wins over the filler, and today's full files read back unchanged.
        let lin = TrainConfig::from_stored_toml("lr_schedule = \"linear\"\n").unwrap();
        assert_eq!(lin.lr_schedule, LrSchedule::Linear);
        let d = TrainConfig::default();
        assert_eq!(TrainConfig::from_stored_toml(&d.to_toml()).unwrap(), d);
        // Every filler names a real field and parses.
        for (key, _) in STORED_FIELD_ORIGINS {
            assert!(d.to_toml().contains(&format!("{key} = ")), "{key}");
        }
        assert!(TrainConfig::from_stored_toml("lr_schedule = 3\n").is_err());
        assert!(TrainConfig::from_stored_toml("bogus = 1\n").is_err());
    }

    #[test]
    fn defaults_round_trip_and_partial_files() {
        let d = TrainConfig::default();
        assert_eq!(d.total_updates(), 489);
        assert_eq!(d.steps_per_update(), 64);
        let back: TrainConfig = toml::from_str(&d.to_toml()).unwrap();
        assert_eq!(back, d);
        let p: TrainConfig = toml::from_str("algo = \"mappo\"\nenvs = 8\n").unwrap();
        assert_eq!(p.algo, Algo::Mappo);
        assert_eq!(p.envs, 8);
        assert_eq!(p.k_epochs, 10);
        assert!(toml::from_str::<TrainConfig>("nonsense = 1\n").is_err());
        let e: TrainConfig =
            toml::from_str("eoi_reward = \"envs\"\nhcopo_phi_deg = 30.0\n").unwrap();
        assert_eq!(e.eoi_reward, EoiReward::Envs);
        e.validate().unwrap();
        assert!(toml::from_str::<TrainConfig>("eoi_reward = \"batch\"\n").is_err());
        let s: TrainConfig =
            toml::from_str("envs = 4\n[scenario]\nnum_uav = 3\nnum_ugv = 1\nuav_height = 70.0\n")
                .unwrap();
        assert_eq!(s.scenario.num_uav, Some(3));
        let sc = s.scenario().unwrap();
        assert_eq!((sc.num_uav, sc.num_ugv, sc.uav_height()), (3, 1, 70.0));
        assert_eq!(sc.obs_dim(), 4 * 3 + 4 + 3 * 100);
        let back: TrainConfig = toml::from_str(&s.to_toml()).unwrap();
        assert_eq!(back, s);
        assert!(toml::from_str::<TrainConfig>("[scenario]\nuavs = 3\n").is_err());
        let zero: TrainConfig = toml::from_str("[scenario]\nnum_ugv = 0\n").unwrap();
        let e = zero.validate().unwrap_err().to_string();
        assert!(e.contains("num_ugv"), "{e}");
        let high: TrainConfig = toml::from_str("[scenario]\nuav_height = 150.0\n").unwrap();
        assert_eq!(high.scenario().unwrap().uav_height(), 150.0);
        let neg: TrainConfig = toml::from_str("[scenario]\nsinr_threshold = -1.0\n").unwrap();
        assert!(neg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("sinr_threshold"));
        d.validate().unwrap();
        let bad = TrainConfig {
            envs: 30,
            ..d.clone()
        };
        assert!(matches!(bad.validate(), Err(ConfigError::Invalid(_))));
        let bad = TrainConfig {
            hcopo_phi_deg: 95.0,
            ..d
        };
        assert!(bad.validate().is_err());
    }

    /// Issue 9 item 3: every float of the configuration is validated (`actor_lr = inf` used to
    /// train to the end with null losses).
    #[test]
    fn non_finite_and_out_of_range_floats_are_refused() {
        for (text, field) in [
            ("actor_lr = inf", "actor_lr"),
            ("critic_lr = nan", "critic_lr"),
            ("actor_lr = -1e-3", "actor_lr"),
            ("lcf_lr = 0.0", "lcf_lr"),
            ("entropy_coef = -inf", "entropy_coef"),
            ("entropy_decay = 1.5", "entropy_decay"),
            ("actor_grad_clip = 0.0", "actor_grad_clip"),
            ("eoi_coef = nan", "eoi_coef"),
            ("value_norm_beta = 1.5", "value_norm_beta"),
            ("critic_l2 = inf", "critic_l2"),
            ("eoi_lr = inf", "eoi_lr"),
            ("hcopo_phi_deg = nan", "hcopo_phi_deg"),
            ("ugv_entropy_scale = -1.0", "ugv_entropy_scale"),
        ] {
            let c: TrainConfig = toml::from_str(text).unwrap();
            let e = c.validate().unwrap_err().to_string();
            assert!(
                e.contains(field) && e.contains("finite number"),
                "{text}: {e}"
            );
        }
    }

    /// Issue 9 item 9: sizes and counts are bounded before anything is allocated
    /// (`width = 100000` used to abort allocating 40 GB, `threads = 100000` to spawn threads
    /// until the process died).
    #[test]
    fn sizes_and_thread_counts_are_bounded() {
        for (text, field) in [
            ("width = 100000", "width"),
            ("eoi_width = 100000", "eoi_width"),
            ("envs = 1048576\nt_horizon = 1048576", "envs"),
            ("k_epochs = 1000000", "k_epochs"),
            ("threads = 100000", "threads"),
            ("validation_episodes = 1000000", "validation_episodes"),
            (
                "threads = 100000\nallow_threads_above_cores = true",
                "threads",
            ),
        ] {
            let c: TrainConfig = toml::from_str(text).unwrap();
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("limit"), "{text}: {e}");
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let c = TrainConfig {
            threads: cores + 1,
            ..TrainConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("allow_threads_above_cores"), "{e}");
        TrainConfig {
            allow_threads_above_cores: true,
            ..c
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn eoi_schedules() {
        let c = TrainConfig {
            steps: 4 * 2048,
            eoi_coef: 0.04,
            ..TrainConfig::default()
        };
        assert_eq!(c.eoi_coef_schedule, EoiSchedule::Exponential);
        let decay = TrainConfig {
            eoi_coef_decay: 0.5,
            ..c.clone()
        };
        assert_eq!(decay.next_eoi_coef(0.04, 0), 0.02);
        assert_eq!(decay.next_eoi_coef(0.02, 1), 0.01);
        let lin = TrainConfig {
            eoi_coef_schedule: EoiSchedule::Linear,
            ..c.clone()
        };
        lin.validate().unwrap();
        let got: Vec<f64> = (0..5).map(|u| lin.next_eoi_coef(-1.0, u)).collect();
        assert_eq!(got, [0.04, 0.03, 0.02, 0.01, 0.0]);
        let constant = TrainConfig {
            eoi_coef_schedule: EoiSchedule::Constant,
            ..c.clone()
        };
        assert_eq!(constant.next_eoi_coef(0.5, 3), 0.04);
        let p: TrainConfig = toml::from_str("eoi_coef_schedule = \"linear\"\n").unwrap();
        assert_eq!(p.eoi_coef_schedule, EoiSchedule::Linear);
        assert!(toml::from_str::<TrainConfig>("eoi_coef_schedule = \"cosine\"\n").is_err());
        let e = TrainConfig {
            eoi_coef_decay: 0.99,
            ..lin.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("eoi_coef_decay") && e.contains("linear"), "{e}");
        let e = TrainConfig {
            algo: Algo::Ippo,
            ..lin
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("eoi_coef_schedule") && e.contains("ippo"), "{e}");
    }

    #[test]
    fn presets() {
        assert_eq!(Algo::HiMadrl.num_critics(), 4);
        assert!(Algo::HiMadrl.eoi() && !Algo::IppoHcopo.eoi());
        assert_eq!(Algo::HiMadrlCopo.coop(), Coop::Copo);
        assert!(Algo::Mappo.centralised() && Algo::Mappo.num_critics() == 1);
    }
}
