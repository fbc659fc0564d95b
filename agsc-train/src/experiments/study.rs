//! Study files and the `agsc study` commands: plan, run one job, run all jobs locally, write
//! (and submit) a Slurm array, collect.
//!
//! # Study file
//! ```toml
//! name = "table6"
//! description = "Table VI: ablation and baselines"
//! campuses = ["purdue", "ncsu"]
//! seeds = [0, 1, 2]
//! steps = 1_000_000            # transitions per run
//!
//! [config]                     # training configuration for every run (any TrainConfig key
//! envs = 32                    # except campus, algo, seed, steps and scenario)
//!
//! [scenario]                   # scenario overrides for every run (optional)
//! num_subchannel = 3
//!
//! [sweep]                      # optional: one run set per value
//! parameter = "num_uv"         # num_uv (UAVs = UGVs), num_uav, num_ugv, num_subchannel,
//! values = [1, 2, 3]           # uav_height, sinr_threshold, nei_scale
//!
//! [eval]
//! episodes = 50                # stochastic test episodes (the paper's protocol)
//! policy = "final"             # or "validated" / "best"; the deterministic episode is always evaluated
//!
//! [[method]]
//! name = "hi-madrl"            # label in tables and directory names
//! algo = "hi-madrl"            # a trainer preset, a baseline or e-divert (resolve_method)
//! config = { hcopo_phi_deg = 30.0 }   # optional, on top of [config]
//! seeds = [0, 1, 2, 3, 4]      # optional: this method's seeds instead of the study's
//! ```
//! `algo = "random"` and `"shortest-path"` are the baselines: their jobs evaluate E + 1
//! episodes / GA seeds (no training; the method's `config` holds the GA parameters, the
//! study's `[config]` does not apply; see [`BaselineJob`] for how seeds pick the episodes).
//! Table III's variants and Table IV's linear decay are learner presets with configuration
//! keys (`share_params`, `central_critic`, `eoi_coef_schedule`). `algo = "e-divert"` trains
//! with e-Divert's own trainer; its method's `config` holds e-Divert keys and the study's
//! `[config]` does not apply. Any other `algo` is refused when the study is planned.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::{io_err, write_atomic, StudyError};
use crate::baselines::edivert::config::{EDivertConfig, ALGO_NAME as EDIVERT_ALGO};
use crate::baselines::edivert::{self};
use crate::baselines::ga::GaConfig;
use crate::baselines::Baseline;
use crate::learn::checkpoint::{self, CHECKPOINT_FILE};
use crate::learn::config::{Algo, TrainConfig};
use crate::learn::train::{self, Trainer};
use crate::run::{self as rundir, Which, FINAL_POLICY_FILE, VALIDATED_POLICY_FILE};
use crate::scenario::ScenarioOverrides;

/// File names inside a study directory.
pub const STUDY_FILE: &str = "study.toml";
/// The job list (JSON lines).
pub const JOBS_FILE: &str = "jobs.jsonl";
/// A job's evaluation, inside its run directory.
pub const EVAL_FILE: &str = "eval.json";
/// The deterministic evaluation episode as an action file, inside the run directory.
pub const ACTIONS_FILE: &str = "actions.csv";
/// The evaluation of the run's validated policy ([`evaluate_validated`]), inside its run
/// directory.
pub const VALIDATED_EVAL_FILE: &str = "eval-validated.json";
/// The validated policy's deterministic episode as an action file.
pub const VALIDATED_ACTIONS_FILE: &str = "actions-validated.csv";
const LOCK_FILE: &str = ".agsc-job.lock";

/// A study file (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyFile {
    /// Short name (directory- and job-name safe).
    pub name: String,
    /// What the study reproduces.
    #[serde(default)]
    pub description: String,
    /// Campuses (`purdue`, `ncsu`).
    pub campuses: Vec<String>,
    /// Master seeds; one run per seed and cell.
    pub seeds: Vec<u64>,
    /// Transition budget of every run.
    pub steps: u64,
    /// Training configuration shared by every run (a TrainConfig subset).
    #[serde(default)]
    pub config: toml::Table,
    /// Scenario overrides shared by every run.
    #[serde(default)]
    pub scenario: ScenarioOverrides,
    /// An optional one-parameter sweep.
    #[serde(default)]
    pub sweep: Option<Sweep>,
    /// The evaluation protocol.
    #[serde(default)]
    pub eval: EvalProtocol,
    /// The methods (`[[method]]` tables).
    #[serde(rename = "method")]
    pub methods: Vec<MethodSpec>,
}

/// A one-parameter sweep over scenario overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    /// `num_uv` (sets UAVs and UGVs alike, like the reference's `--num_uv`), `num_uav`,
    /// `num_ugv`, `num_subchannel`, `uav_height`, `sinr_threshold` or `nei_scale`.
    pub parameter: String,
    /// The values, in plot order.
    pub values: Vec<f64>,
}

/// How every run is evaluated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalProtocol {
    /// Stochastic test episodes (the paper tests each model 50 times). Default 50.
    pub episodes: usize,
    /// `final` (default) or `best` (the best training episode's actors).
    pub policy: String,
}

impl Default for EvalProtocol {
    fn default() -> Self {
        EvalProtocol {
            episodes: 50,
            policy: "final".into(),
        }
    }
}

impl EvalProtocol {
    fn which(&self) -> Result<Which, StudyError> {
        match self.policy.as_str() {
            "final" => Ok(Which::Final),
            "best" => Ok(Which::Best),
            "validated" => Ok(Which::Validated),
            other => Err(StudyError::Invalid(format!(
                "[eval] policy = \"{other}\": expected \"final\", \"validated\" or \"best\""
            ))),
        }
    }
}

/// One method of a study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MethodSpec {
    /// Label in tables, plots and directory names.
    pub name: String,
    /// Trainer preset (`hi-madrl`, `ippo`, …), baseline that does not train (`random`,
    /// `shortest-path`) or the e-Divert baseline (`e-divert`, which trains).
    pub algo: String,
    /// Training-configuration keys on top of the study's `[config]`.
    #[serde(default)]
    pub config: toml::Table,
    /// This method's seeds instead of the study's (e.g. 5 for the main method and 3 for a
    /// baseline whose seeds barely differ). Default: the study's `seeds`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Vec<u64>>,
    /// The paper's λ for this method per task (e.g. `paper = { purdue = 7.872 }`), shown beside
    /// the measured cells of `table.md`; never used in a computation.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub paper: BTreeMap<String, f64>,
}

impl MethodSpec {
    /// The seeds this method runs: its own, or the study's.
    pub fn seeds<'a>(&'a self, study: &'a StudyFile) -> &'a [u64] {
        self.seeds.as_deref().unwrap_or(&study.seeds)
    }
}

/// What a method name resolves to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MethodKind {
    /// A trainer preset.
    Train(Algo),
    /// A baseline that does not train (`random`, `shortest-path`): its job is an evaluation.
    Baseline(Baseline),
    /// The e-Divert baseline (MADDPG with LSTM encoders): trained by its own trainer.
    EDivert,
}

/// Resolves a method's `algo`.
///
/// # Errors
/// [`StudyError::Invalid`] for a name that is neither a preset nor a baseline.
pub fn resolve_method(algo: &str) -> Result<MethodKind, StudyError> {
    if let Ok(a) = toml::Value::String(algo.to_string()).try_into::<Algo>() {
        return Ok(MethodKind::Train(a));
    }
    match algo {
        "random" => return Ok(MethodKind::Baseline(Baseline::Random)),
        "shortest-path" => return Ok(MethodKind::Baseline(Baseline::ShortestPath)),
        EDIVERT_ALGO => return Ok(MethodKind::EDivert),
        _ => {}
    }
    let known: Vec<&str> = [
        "hi-madrl",
        "hi-madrl-copo",
        "ippo",
        "ippo-eoi",
        "ippo-hcopo",
        "mappo",
        "random",
        "shortest-path",
        EDIVERT_ALGO,
    ]
    .into_iter()
    .collect();
    Err(StudyError::Invalid(format!(
        "unknown method algo \"{algo}\" (known: {})",
        known.join(", ")
    )))
}

/// One run of a study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    /// Position in the job list (the Slurm array index).
    pub index: usize,
    /// Campus.
    pub campus: String,
    /// Method label.
    pub method: String,
    /// Master seed.
    pub seed: u64,
    /// Scenario overrides of this run (study `[scenario]` plus the sweep point).
    pub overrides: ScenarioOverrides,
    /// The swept value, if the study sweeps.
    pub sweep_value: Option<f64>,
    /// Run directory, relative to the study directory.
    pub run_dir: String,
    /// A baseline job: what it evaluates (absent for learners).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline: Option<BaselineJob>,
    /// The full training configuration of a learner (absent for the baselines).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<TrainConfig>,
    /// The full configuration of an e-Divert job (absent for every other method).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edivert: Option<EDivertConfig>,
}

/// What a baseline job evaluates.
///
/// # Seeds
/// A study seed `s` with `E` test episodes (`[eval] episodes`) owns the block of `E + 1`
/// episode numbers (Random) or GA seeds (Shortest Path) starting at `first = s·(E + 1)`:
/// `first` gives the deterministic episode (the one in `actions.csv`), `first + 1 ..= first + E`
/// the test episodes. Blocks of different seeds never overlap, so seeds give different and
/// reproducible results, and seed 0 is exactly `agsc eval --algo … --episodes E`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineJob {
    /// The baseline.
    pub algo: Baseline,
    /// First episode number / GA seed of the job's block.
    pub first: u64,
    /// Test episodes / GA seeds after the first.
    pub episodes: usize,
    /// GA parameters (Shortest Path; the method's `config`, defaults for missing keys).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ga: Option<GaConfig>,
}

impl Job {
    /// The task this run belongs to in the statistics: the campus, plus the scenario tag when
    /// overrides are set (e.g. `purdue/u3-g3`).
    pub fn task(&self) -> String {
        let tag = self.overrides.tag();
        if tag.is_empty() {
            self.campus.clone()
        } else {
            format!("{}/{tag}", self.campus)
        }
    }
}

/// A planned study.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The study file.
    pub study: StudyFile,
    /// Runs, in index order.
    pub jobs: Vec<Job>,
}

fn safe_name(what: &str, s: &str) -> Result<(), StudyError> {
    let ok = !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !s.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(StudyError::Invalid(format!(
            "{what} \"{s}\": use 1-64 letters, digits, '-', '_' or '.' (it names directories)"
        )))
    }
}

/// The overrides of one sweep point.
///
/// # Errors
/// [`StudyError::Invalid`] for an unknown parameter or a non-integer count.
pub fn sweep_point(parameter: &str, value: f64) -> Result<ScenarioOverrides, StudyError> {
    let count = || {
        if value >= 1.0 && value.fract() == 0.0 && value <= 100.0 {
            Ok(value as usize)
        } else {
            Err(StudyError::Invalid(format!(
                "[sweep] {parameter} = {value}: expected a whole number from 1 to 100"
            )))
        }
    };
    let mut o = ScenarioOverrides::default();
    match parameter {
        "num_uv" => {
            o.num_uav = Some(count()?);
            o.num_ugv = Some(count()?);
        }
        "num_uav" => o.num_uav = Some(count()?),
        "num_ugv" => o.num_ugv = Some(count()?),
        "num_subchannel" => o.num_subchannel = Some(count()?),
        "uav_height" => o.uav_height = Some(value),
        "sinr_threshold" => o.sinr_threshold = Some(value),
        "nei_scale" => o.nei_scale = Some(value),
        other => {
            return Err(StudyError::Invalid(format!(
                "[sweep] parameter \"{other}\": expected num_uv, num_uav, num_ugv, num_subchannel, uav_height, sinr_threshold or nei_scale"
            )))
        }
    }
    Ok(o)
}

/// Reads a study file.
///
/// # Errors
/// [`StudyError::Io`] / [`StudyError::Parse`] naming the file (with line and column).
pub fn read_study(path: &Path) -> Result<StudyFile, StudyError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    toml::from_str(&text).map_err(|e| StudyError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The training configuration of one run: defaults, then the study's `[config]`, then the
/// method's `config`, then the run's campus, algo, seed, budget and scenario.
fn run_config(
    study: &StudyFile,
    method: &MethodSpec,
    algo: Algo,
    campus: &str,
    seed: u64,
    overrides: &ScenarioOverrides,
) -> Result<TrainConfig, StudyError> {
    let mut table = toml::Table::new();
    for (origin, t) in [
        ("[config]", &study.config),
        (
            &*format!("method \"{}\" config", method.name),
            &method.config,
        ),
    ] {
        for (k, v) in t {
            if matches!(
                k.as_str(),
                "campus" | "algo" | "seed" | "steps" | "scenario"
            ) {
                return Err(StudyError::Invalid(format!(
                    "{origin}: `{k}` comes from the study itself (campuses, method algo, seeds, steps, [scenario] / [sweep])"
                )));
            }
            table.insert(k.clone(), v.clone());
        }
    }
    table.insert("campus".into(), toml::Value::String(campus.into()));
    table.insert("algo".into(), toml::Value::String(algo.name().into()));
    table.insert("seed".into(), toml::Value::Integer(seed as i64));
    table.insert("steps".into(), toml::Value::Integer(study.steps as i64));
    let sc = toml::Value::try_from(overrides)
        .map_err(|e| StudyError::Invalid(format!("scenario overrides: {e}")))?;
    table.insert("scenario".into(), sc);
    let cfg: TrainConfig = toml::Value::Table(table).try_into().map_err(|e| {
        StudyError::Invalid(format!("method \"{}\": configuration: {e}", method.name))
    })?;
    cfg.validate()
        .map_err(|e| StudyError::Invalid(format!("method \"{}\" on {campus}: {e}", method.name)))?;
    Ok(cfg)
}

/// The e-Divert configuration of one run: its defaults, then the method's `config` (e-Divert's
/// own keys; the study's `[config]` is the PPO learners' and does not apply), then the run's
/// campus, seed, budget and scenario.
fn edivert_config(
    study: &StudyFile,
    method: &MethodSpec,
    campus: &str,
    seed: u64,
    overrides: &ScenarioOverrides,
) -> Result<EDivertConfig, StudyError> {
    let origin = format!("method \"{}\" config", method.name);
    let mut table = method.config.clone();
    for k in table.keys() {
        if matches!(
            k.as_str(),
            "campus" | "algo" | "seed" | "steps" | "scenario"
        ) {
            return Err(StudyError::Invalid(format!(
                "{origin}: `{k}` comes from the study itself (campuses, method algo, seeds, steps, [scenario] / [sweep])"
            )));
        }
    }
    table.insert("campus".into(), toml::Value::String(campus.into()));
    table.insert("algo".into(), toml::Value::String(EDIVERT_ALGO.into()));
    table.insert("seed".into(), toml::Value::Integer(seed as i64));
    table.insert("steps".into(), toml::Value::Integer(study.steps as i64));
    let sc = toml::Value::try_from(overrides)
        .map_err(|e| StudyError::Invalid(format!("scenario overrides: {e}")))?;
    table.insert("scenario".into(), sc);
    let text =
        toml::to_string(&table).map_err(|e| StudyError::Invalid(format!("{origin}: {e}")))?;
    EDivertConfig::from_toml_str(&text, Path::new(&origin))
        .map_err(|e| StudyError::Invalid(format!("{e} (on {campus})")))
}

/// The baseline job of one run (see [`BaselineJob`] for the seed blocks). The study's
/// `[config]` is training configuration and does not apply; the method's `config` holds the GA
/// parameters of `shortest-path` and must be empty for `random`.
fn baseline_job(
    study: &StudyFile,
    method: &MethodSpec,
    campus: &str,
    seed: u64,
    overrides: &ScenarioOverrides,
) -> Result<BaselineJob, StudyError> {
    let MethodKind::Baseline(algo) = resolve_method(&method.algo)? else {
        return Err(StudyError::Invalid(format!(
            "method \"{}\" is not a baseline",
            method.name
        )));
    };
    let ga = match algo {
        Baseline::Random => {
            if let Some(k) = method.config.keys().next() {
                return Err(StudyError::Invalid(format!(
                    "method \"{}\" config: `{k}`: random has no parameters",
                    method.name
                )));
            }
            None
        }
        Baseline::ShortestPath => {
            let ga: GaConfig = toml::Value::Table(method.config.clone())
                .try_into()
                .map_err(|e| {
                    StudyError::Invalid(format!(
                        "method \"{}\" config: not a GA configuration for shortest-path: {e}",
                        method.name
                    ))
                })?;
            ga.validate().map_err(|e| {
                StudyError::Invalid(format!("method \"{}\" config: {e}", method.name))
            })?;
            Some(ga)
        }
    };
    // The scenario must load (the same checks as a training configuration's).
    let mut sc =
        agsc_core::Scenario::reference(agsc_core::Campus::from_name(campus).ok_or_else(|| {
            StudyError::Invalid(format!("campus \"{campus}\" (expected purdue or ncsu)"))
        })?);
    overrides.apply(&mut sc).map_err(|e| {
        StudyError::Invalid(format!(
            "method \"{}\" on {campus}: [scenario] {e}",
            method.name
        ))
    })?;
    let block = study.eval.episodes as u64 + 1;
    let first = seed.checked_mul(block).ok_or_else(|| {
        StudyError::Invalid(format!(
            "seed {seed}: its episode block starts at seed × {block}, beyond 2^64"
        ))
    })?;
    Ok(BaselineJob {
        algo,
        first,
        episodes: study.eval.episodes,
        ga,
    })
}

/// Expands a study file into its job list.
///
/// # Errors
/// [`StudyError::Invalid`] naming the problem (empty axes, unknown methods or campuses,
/// duplicate names, invalid configurations).
pub fn plan(study: StudyFile) -> Result<Plan, StudyError> {
    check_study(&study)?;
    let points = scenario_points(&study)?;
    let mut jobs = Vec::new();
    for m in &study.methods {
        let kind = resolve_method(&m.algo)?;
        for campus in &study.campuses {
            let campus = campus.to_ascii_lowercase();
            for (value, overrides) in &points {
                for &seed in m.seeds(&study) {
                    let (mut config, mut baseline, mut edivert) = (None, None, None);
                    match kind {
                        MethodKind::Train(a) => {
                            config = Some(run_config(&study, m, a, &campus, seed, overrides)?);
                        }
                        MethodKind::Baseline(_) => {
                            baseline = Some(baseline_job(&study, m, &campus, seed, overrides)?);
                        }
                        MethodKind::EDivert => {
                            edivert = Some(edivert_config(&study, m, &campus, seed, overrides)?);
                        }
                    }
                    let tag = overrides.tag();
                    let tag = if tag.is_empty() {
                        "default".into()
                    } else {
                        tag
                    };
                    jobs.push(Job {
                        index: jobs.len(),
                        campus: campus.clone(),
                        method: m.name.clone(),
                        seed,
                        overrides: overrides.clone(),
                        sweep_value: *value,
                        run_dir: format!("runs/{}/{campus}/{tag}/s{seed}", m.name),
                        baseline,
                        config,
                        edivert,
                    });
                }
            }
        }
    }
    Ok(Plan { study, jobs })
}

/// Refuses a study that cannot be planned: unsafe names, no campus, seed or method, no
/// transitions, an unknown campus or evaluation policy, a method name used twice.
fn check_study(study: &StudyFile) -> Result<(), StudyError> {
    safe_name("study name", &study.name)?;
    if study.campuses.is_empty() || study.seeds.is_empty() || study.methods.is_empty() {
        return Err(StudyError::Invalid(
            "a study needs at least one campus, one seed and one [[method]]".into(),
        ));
    }
    if study.steps == 0 {
        return Err(StudyError::Invalid("steps must be at least 1".into()));
    }
    study.eval.which()?;
    for c in &study.campuses {
        if agsc_core::Campus::from_name(c).is_none() {
            return Err(StudyError::Invalid(format!(
                "campus \"{c}\" (expected purdue or ncsu)"
            )));
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    for m in &study.methods {
        safe_name("method name", &m.name)?;
        if m.seeds.as_ref().is_some_and(|s| s.is_empty()) {
            return Err(StudyError::Invalid(format!(
                "method \"{}\": `seeds` is empty (leave it out to use the study's)",
                m.name
            )));
        }
        if !seen.insert(m.name.clone()) {
            return Err(StudyError::Invalid(format!(
                "method name \"{}\" appears twice",
                m.name
            )));
        }
        if m.name.ends_with(VALIDATED_SUFFIX) {
            return Err(StudyError::Invalid(format!(
                "method name \"{}\": names ending in \"{VALIDATED_SUFFIX}\" are the cells of \
                 the validated policies (`collect`)",
                m.name
            )));
        }
        for (task, v) in &m.paper {
            let campus = task.split('/').next().unwrap_or_default();
            if !study.campuses.iter().any(|c| c == campus) || !v.is_finite() {
                return Err(StudyError::Invalid(format!(
                    "method \"{}\": paper value {task} = {v} (the key must be a task of the \
                     study — one of its campuses, with the scenario tag if it has overrides — \
                     and the value a finite λ)",
                    m.name
                )));
            }
        }
    }
    Ok(())
}

/// The scenarios of the study: its `[scenario]` alone, or merged with each sweep value.
fn scenario_points(study: &StudyFile) -> Result<Vec<(Option<f64>, ScenarioOverrides)>, StudyError> {
    let Some(s) = &study.sweep else {
        return Ok(vec![(None, study.scenario.clone())]);
    };
    if s.values.is_empty() {
        return Err(StudyError::Invalid("[sweep] values is empty".into()));
    }
    s.values
        .iter()
        .map(|&v| {
            Ok((
                Some(v),
                study.scenario.merged(&sweep_point(&s.parameter, v)?),
            ))
        })
        .collect()
}

/// The job list as JSON lines.
pub fn jobs_jsonl(jobs: &[Job]) -> String {
    let mut s = String::new();
    for j in jobs {
        // A Job is plain data: serialisation cannot fail.
        s.push_str(&serde_json::to_string(j).unwrap_or_default());
        s.push('\n');
    }
    s
}

/// Writes `plan` into `dir` (`study.toml`, `jobs.jsonl`). Re-planning the same study into the
/// same directory is a no-op; a study grown by jobs after the planned ones (a `[[method]]`
/// appended to the file) adds them; any other change is refused so no run is orphaned.
///
/// # Errors
/// [`StudyError::Invalid`] when `dir` holds another plan, or an I/O error.
pub fn write_plan(plan: &Plan, dir: &Path) -> Result<(), StudyError> {
    let jobs = jobs_jsonl(&plan.jobs);
    let jobs_path = dir.join(JOBS_FILE);
    if let Ok(old) = std::fs::read_to_string(&jobs_path) {
        // A study may grow by jobs appended after the planned ones (a method added at the end
        // of the file): every planned job keeps its index and run directory. Jobs compare as
        // parsed, so a configuration key added to the trainer since (read back at its default)
        // does not make a plan different.
        let old: Result<Vec<Job>, _> = old.lines().map(serde_json::from_str::<Job>).collect();
        let same_prefix = old
            .as_ref()
            .is_ok_and(|o| o.len() <= plan.jobs.len() && plan.jobs[..o.len()] == o[..]);
        if !same_prefix {
            return Err(StudyError::Invalid(format!(
                "{} already holds a different plan (a study may only grow by jobs after its \
                 planned ones, e.g. a [[method]] added at the end); plan into a new directory \
                 (or delete it)",
                dir.display()
            )));
        }
    }
    let study = toml::to_string(&plan.study)
        .map_err(|e| StudyError::Invalid(format!("study file: {e}")))?;
    std::fs::create_dir_all(dir.join("logs")).map_err(io_err(dir))?;
    write_atomic(&dir.join(STUDY_FILE), study.as_bytes())?;
    write_atomic(&jobs_path, jobs.as_bytes())
}

/// Loads a planned study directory.
///
/// # Errors
/// A missing or corrupt `study.toml` / `jobs.jsonl`, naming the file and line.
pub fn load(dir: &Path) -> Result<(StudyFile, Vec<Job>), StudyError> {
    let study = read_study(&dir.join(STUDY_FILE))?;
    let path = dir.join(JOBS_FILE);
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let mut jobs = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let j: Job = serde_json::from_str(line).map_err(|e| StudyError::Parse {
            path: path.clone(),
            message: format!("line {}: {e}", n + 1),
        })?;
        if j.index != jobs.len() {
            return Err(StudyError::Parse {
                path: path.clone(),
                message: format!("line {}: index {} out of order", n + 1, j.index),
            });
        }
        jobs.push(j);
    }
    Ok((study, jobs))
}

/// Throughput of `agsc bench train` per algorithm and campus (transitions/s, rollout + update,
/// 2 UAVs + 2 UGVs, width 150, E = 32, 10 PPO epochs) with the CPU-independent kernels on the
/// 2-core AVX2 machine (AMD EPYC, `BENCHMARKS-train.md`, "Update overheads (session 8)", the
/// quieter batch: hi-madrl 9.1–9.6 min per 1M on Purdue, ippo 3.7 min; every preset with extra
/// critics or the EOI classifier is counted at hi-madrl's rate). NCSU is scaled by the NCSU /
/// Purdue ratio measured for hi-madrl in the same table. An AVX-512 machine is faster;
/// `plan --tps ALGO=X` replaces these figures.
pub fn default_tps(algo: Algo, campus: &str) -> f64 {
    let purdue = match algo {
        Algo::Ippo | Algo::Mappo => IPPO_TPS,
        _ => HI_MADRL_TPS,
    };
    if campus == "ncsu" {
        purdue * NCSU_OVER_PURDUE
    } else {
        purdue
    }
}

/// `agsc bench train --algo hi-madrl` on Purdue, AVX2 machine: 1M transitions in 9.5 min (see
/// [`default_tps`]).
pub const HI_MADRL_TPS: f64 = 1.0e6 / (9.5 * 60.0);
/// `agsc bench train --algo ippo` on Purdue, AVX2 machine: 1M in 3.7 min (see [`default_tps`]).
pub const IPPO_TPS: f64 = 1.0e6 / (3.7 * 60.0);
/// NCSU's throughput relative to Purdue's (denser observations: more nonzeros in the sparse
/// first layer): hi-madrl 10.4 against 13.4 min per 1M in the same benchmark batch.
pub const NCSU_OVER_PURDUE: f64 = 10.4 / 13.4;

/// e-Divert's `agsc bench train --algo e-divert` throughput (transitions/s, 5 workers, 2
/// threads) on the idle 2-core AMD EPYC development machine (docs/baselines.md).
/// `plan --tps e-divert=X` replaces it.
pub const EDIVERT_TPS: f64 = 654.0;

/// Projected compute of a plan.
#[derive(Debug, Clone, Serialize)]
pub struct Projection {
    /// Runs.
    pub runs: usize,
    /// Transitions over all runs.
    pub transitions: u64,
    /// Projected single-machine minutes of training (sequential), from the throughputs.
    pub minutes: f64,
    /// Projected minutes per method.
    pub per_method: BTreeMap<String, f64>,
}

/// How much longer (or shorter) a run takes with `k_epochs` PPO epochs than with the 10 the
/// throughputs were measured at: an update costs `c + k` epochs' worth, where the part that
/// does not repeat per epoch (rollout, GAE, the EOI classifier, the LCF step) is worth
/// c ≈ 3.4 epochs for the presets with the EOI classifier or extra critics and c ≈ 0.8 for
/// `ippo` / `mappo` (10 updates on Purdue, one thread, k = 1 / 5 / 10: hi-madrl 7.1 / 13.4 /
/// 21.9 CPU s, ippo 1.4 / 4.4 / 8.4).
fn epochs_factor(c: &TrainConfig) -> f64 {
    let fixed = match c.algo {
        Algo::Ippo | Algo::Mappo => 0.8,
        _ => 3.4,
    };
    (fixed + c.k_epochs as f64) / (fixed + 10.0)
}

/// Projects the compute of `jobs`: steps / throughput of the run's algorithm and campus, scaled
/// by agents / 4 (the update cost is per agent) and by (width / 150)² (the hidden layers
/// dominate the matmuls) and by the number of PPO epochs (`epochs_factor`). `tps` overrides
/// [`default_tps`] by algorithm name.
pub fn project(jobs: &[Job], tps: &BTreeMap<String, f64>) -> Projection {
    let mut per_method = BTreeMap::new();
    let mut total = 0.0;
    let mut transitions = 0;
    for j in jobs {
        if let Some(e) = &j.edivert {
            let base = tps.get(EDIVERT_ALGO).copied().unwrap_or(EDIVERT_TPS);
            let agents = j.overrides.num_uav.unwrap_or(2) + j.overrides.num_ugv.unwrap_or(2);
            let min = e.steps as f64 / base * (agents as f64 / 4.0) / 60.0;
            total += min;
            transitions += e.steps;
            *per_method.entry(j.method.clone()).or_insert(0.0) += min;
            continue;
        }
        let Some(c) = &j.config else {
            let min = baseline_minutes(j);
            total += min;
            *per_method.entry(j.method.clone()).or_insert(0.0) += min;
            continue;
        };
        let base = tps
            .get(c.algo.name())
            .copied()
            .unwrap_or_else(|| default_tps(c.algo, &j.campus));
        let agents = c.scenario().map(|s| s.num_agents()).unwrap_or(4) as f64;
        let width = (c.width as f64 / 150.0).powi(2).max(0.05);
        let min = c.steps as f64 / base * (agents / 4.0) * width * epochs_factor(c) / 60.0;
        total += min;
        transitions += c.steps;
        *per_method.entry(j.method.clone()).or_insert(0.0) += min;
    }
    Projection {
        runs: jobs.len(),
        transitions,
        minutes: total,
        per_method,
    }
}

/// Projected minutes of a baseline job: Random's episodes take well under a millisecond of
/// planning each (counted as 0.01 s per episode with its simulation); a Shortest Path plan
/// took 0.85-0.92 s per GA seed with the default GA on the 2-core development machine
/// (docs/baselines.md), scaled by vehicles / 4 and the GA's population × generations.
fn baseline_minutes(j: &Job) -> f64 {
    let Some(b) = &j.baseline else { return 0.0 };
    let agents = (j.overrides.num_uav.unwrap_or(2) + j.overrides.num_ugv.unwrap_or(2)) as f64;
    let per = match (&b.algo, &b.ga) {
        (Baseline::Random, _) => 0.01,
        (Baseline::ShortestPath, ga) => {
            let d = GaConfig::default();
            let g = ga.unwrap_or(d);
            0.9 * (agents / 4.0) * (g.population * g.max_generations) as f64
                / (d.population * d.max_generations) as f64
        }
    };
    per * (b.episodes + 1) as f64 / 60.0
}

/// The evaluation metrics of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricSet {
    /// Data collection ratio ψ.
    pub psi: f64,
    /// Data loss ratio σ.
    pub sigma: f64,
    /// Energy consumption ratio ξ.
    pub xi: f64,
    /// Fairness κ.
    pub kappa: f64,
    /// Efficiency λ.
    pub lambda: f64,
}

impl MetricSet {
    /// The metric names in table order.
    pub const NAMES: [&'static str; 5] = ["psi", "sigma", "xi", "kappa", "lambda"];

    /// A metric by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        Some(match name {
            "psi" => self.psi,
            "sigma" => self.sigma,
            "xi" => self.xi,
            "kappa" => self.kappa,
            "lambda" => self.lambda,
            _ => return None,
        })
    }

    /// The five metrics of an episode.
    pub fn of(m: &agsc_core::metrics::Metrics) -> Self {
        MetricSet {
            psi: m.psi,
            sigma: m.sigma,
            xi: m.xi,
            kappa: m.kappa,
            lambda: m.lambda,
        }
    }
}

/// A job's `eval.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobEval {
    /// Which actors were evaluated (`final` / `best`).
    pub policy: String,
    /// The deterministic episode (Beta mean, masked argmax; what flies).
    pub deterministic: MetricSet,
    /// Every stochastic test episode, in order.
    pub stochastic: Vec<MetricSet>,
}

/// Evaluates a trained run with the study's protocol, writes `eval.json` and the deterministic
/// episode's `actions.csv`. The episodes are those of `agsc eval --runtime f32`
/// ([`crate::onboard::evaluate`]): the exported f32 blobs flown by the onboard runtime,
/// deterministically and with sample seeds `0..episodes` — what the vehicles fly. When the
/// protocol evaluates the final policy and the run kept a validated one, that one is evaluated
/// the same way first ([`evaluate_validated`]).
///
/// # Errors
/// A missing or corrupt policy, or an unwritable file.
pub fn evaluate_run(run: &Path, protocol: &EvalProtocol) -> Result<JobEval, StudyError> {
    let mut which = protocol.which()?;
    if which == Which::Final && !run.join(FINAL_POLICY_FILE).exists() {
        // Killed between the last checkpoint and the final-policy file: the checkpoint holds
        // the same actors once it covers the whole budget.
        let (cfg, state) = checkpoint::read(&run.join(CHECKPOINT_FILE))?;
        if state.updates >= cfg.total_updates() {
            which = Which::Checkpoint;
        }
    }
    evaluate_validated(run, protocol)?;
    let out = evaluate_policy(run, which, &protocol.policy, protocol, ACTIONS_FILE)?;
    // eval.json last: it marks the job done.
    write_eval(&run.join(EVAL_FILE), &out)?;
    Ok(out)
}

/// The evaluation of a run's `validated-policy.bin` (the best-validated actors,
/// docs/algorithms.md §9) with the study's protocol: read from [`VALIDATED_EVAL_FILE`], or
/// computed and written there (its deterministic episode to [`VALIDATED_ACTIONS_FILE`]) when
/// the run has the policy and the protocol evaluates the final one. `None` for runs without a
/// validated policy (older runs, e-Divert, baselines) and for other protocols.
///
/// # Errors
/// A corrupt file or policy, or an unwritable file.
pub fn evaluate_validated(
    run: &Path,
    protocol: &EvalProtocol,
) -> Result<Option<JobEval>, StudyError> {
    if let Some(e) = read_eval_file(&run.join(VALIDATED_EVAL_FILE))? {
        return Ok(Some(e));
    }
    if protocol.which()? != Which::Final || !run.join(VALIDATED_POLICY_FILE).exists() {
        return Ok(None);
    }
    let out = evaluate_policy(
        run,
        Which::Validated,
        "validated",
        protocol,
        VALIDATED_ACTIONS_FILE,
    )?;
    write_eval(&run.join(VALIDATED_EVAL_FILE), &out)?;
    Ok(Some(out))
}

/// Flies the actors `which` of `run` with the protocol (module docs of [`evaluate_run`]),
/// labelled `policy` in the result, and writes the deterministic episode to `actions` in the
/// run directory.
fn evaluate_policy(
    run: &Path,
    which: Which,
    policy: &str,
    protocol: &EvalProtocol,
    actions: &str,
) -> Result<JobEval, StudyError> {
    // What the vehicles fly: the f32 blobs `agsc export` writes, flown by the onboard runtime;
    // stochastic episode s is the one drawn with sample seed s (`agsc fly --sample-seed s`).
    let rp = rundir::load(run, which)?;
    let mut env = rp.env.clone();
    let blobs: Vec<Vec<u8>> =
        crate::export::export_run(&rp, None, agsc_core::blob::Precision::F32)?
            .into_iter()
            .map(|b| b.bytes)
            .collect();
    let flown = crate::onboard::evaluate(&mut env, &blobs, protocol.episodes).map_err(|e| {
        StudyError::Train(crate::run::RunError::Mismatch(format!("{}: {e}", run.display())).into())
    })?;
    write_atomic(
        &run.join(actions),
        crate::sim::replay::format_action_file(&flown.deterministic.actions).as_bytes(),
    )?;
    Ok(JobEval {
        policy: policy.to_string(),
        deterministic: MetricSet::of(&flown.deterministic.metrics),
        stochastic: flown.sampled.iter().map(MetricSet::of).collect(),
    })
}

fn write_eval(path: &Path, e: &JobEval) -> Result<(), StudyError> {
    let json = serde_json::to_string_pretty(e)
        .map_err(|err| StudyError::Invalid(format!("{}: {err}", path.display())))?;
    write_atomic(path, json.as_bytes())
}

/// File with a baseline job's full report (GA parameters, plan times, tours), beside
/// `eval.json` in its run directory.
pub const BASELINE_REPORT_FILE: &str = "baseline.json";

/// Evaluates a baseline job ([`BaselineJob`]: its block of episodes / GA seeds) in the job's
/// scenario and writes the same files as [`evaluate_run`] does for a learner: `eval.json`
/// (deterministic = the block's first episode, stochastic = the other `E`) and `actions.csv`
/// (the first episode, replayable with `agsc replay` and the job's scenario flags), plus
/// [`BASELINE_REPORT_FILE`].
///
/// # Errors
/// Not a baseline job, a scenario that does not load, or an unwritable file.
pub fn evaluate_baseline_job(run: &Path, job: &Job) -> Result<JobEval, StudyError> {
    let b = job.baseline.as_ref().ok_or_else(|| StudyError::Job {
        index: job.index,
        message: "not a baseline job".into(),
    })?;
    let fail = |message: String| StudyError::Job {
        index: job.index,
        message,
    };
    let campus = agsc_core::Campus::from_name(&job.campus)
        .ok_or_else(|| fail(format!("campus \"{}\"", job.campus)))?;
    let env =
        crate::scenario::load_env_with(campus, agsc_core::Profile::Reference, None, &job.overrides)
            .map_err(|e| fail(e.to_string()))?;
    let (mut report, file) = match b.algo {
        Baseline::Random => crate::baselines::evaluate_random_from(&env, b.first, b.episodes)
            .map_err(|e| fail(e.to_string()))?,
        Baseline::ShortestPath => crate::baselines::evaluate_shortest_path_from(
            &env,
            &b.ga.unwrap_or_default(),
            b.first,
            b.episodes,
        )
        .map_err(|e| fail(e.to_string()))?,
    };
    report.scenario = job.overrides.clone();
    let out = JobEval {
        policy: b.algo.name().to_string(),
        deterministic: MetricSet {
            psi: report.eval.psi,
            sigma: report.eval.sigma,
            xi: report.eval.xi,
            kappa: report.eval.kappa,
            lambda: report.eval.lambda,
        },
        stochastic: report.episode_metrics.iter().map(MetricSet::of).collect(),
    };
    std::fs::create_dir_all(run).map_err(io_err(run))?;
    write_atomic(
        &run.join(ACTIONS_FILE),
        crate::sim::replay::format_action_file(&file).as_bytes(),
    )?;
    let full = serde_json::to_string_pretty(&report)
        .map_err(|e| StudyError::Invalid(format!("{BASELINE_REPORT_FILE}: {e}")))?;
    write_atomic(&run.join(BASELINE_REPORT_FILE), full.as_bytes())?;
    // eval.json last: it marks the job done.
    let json = serde_json::to_string_pretty(&out)
        .map_err(|e| StudyError::Invalid(format!("eval.json: {e}")))?;
    write_atomic(&run.join(EVAL_FILE), json.as_bytes())?;
    Ok(out)
}

/// Reads a job's `eval.json` if it exists.
///
/// # Errors
/// A corrupt file.
pub fn read_eval(run: &Path) -> Result<Option<JobEval>, StudyError> {
    read_eval_file(&run.join(EVAL_FILE))
}

fn read_eval_file(p: &Path) -> Result<Option<JobEval>, StudyError> {
    match std::fs::read_to_string(p) {
        Ok(t) => serde_json::from_str(&t)
            .map(Some)
            .map_err(|e| StudyError::Parse {
                path: p.to_path_buf(),
                message: e.to_string(),
            }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(StudyError::Io {
            path: p.to_path_buf(),
            source: e,
        }),
    }
}

/// Where a job stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobState {
    /// Nothing on disk yet.
    Fresh,
    /// A checkpoint exists; training is not finished (updates done so far).
    Partial(u64),
    /// Training finished; not evaluated.
    Trained,
    /// Evaluated.
    Done,
}

/// The state of `job` in study directory `dir`.
pub fn job_state(dir: &Path, job: &Job) -> JobState {
    let run = dir.join(&job.run_dir);
    if run.join(EVAL_FILE).exists() {
        return JobState::Done;
    }
    if let Some(e) = &job.edivert {
        return match edivert::trainer::read_checkpoint(&run.join(CHECKPOINT_FILE)) {
            Ok((_, st)) if st.iterations >= e.total_rounds() => JobState::Trained,
            Ok((_, st)) => JobState::Partial(st.iterations),
            Err(_) if run.join(FINAL_POLICY_FILE).exists() => JobState::Trained,
            Err(_) => JobState::Fresh,
        };
    }
    let Some(config) = &job.config else {
        // A baseline has nothing to train: it is done once evaluated.
        return JobState::Fresh;
    };
    // The job's budget decides, not the checkpoint's: a run started with a smaller budget
    // (or by hand with `agsc train`) is continued up to the study's.
    match checkpoint::read(&run.join(CHECKPOINT_FILE)) {
        Ok((_, st)) if st.updates >= config.total_updates() => JobState::Trained,
        Ok((_, st)) => JobState::Partial(st.updates),
        Err(_) if run.join(FINAL_POLICY_FILE).exists() => JobState::Trained,
        Err(_) => JobState::Fresh,
    }
}

/// A lock on a run directory while a process works on it. A lock left by a dead process on this
/// host is taken over; one held on another host (or by a live process) refuses the job.
struct JobLock(PathBuf);

fn hostname() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown-host".into())
}

impl JobLock {
    fn acquire(run: &Path, index: usize) -> Result<JobLock, StudyError> {
        std::fs::create_dir_all(run).map_err(io_err(run))?;
        let path = run.join(LOCK_FILE);
        let me = format!("{} {}", hostname(), std::process::id());
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    f.write_all(me.as_bytes()).map_err(io_err(&path))?;
                    return Ok(JobLock(path));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let held = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut it = held.split_whitespace();
                    let (host, pid) = (it.next().unwrap_or(""), it.next().unwrap_or(""));
                    let stale = host == hostname()
                        && !pid.is_empty()
                        && !Path::new("/proc").join(pid).exists();
                    if !stale {
                        return Err(StudyError::Job {
                            index,
                            message: format!(
                                "{} is held by `{held}` (another process runs this job; delete the file if none does)",
                                path.display()
                            ),
                        });
                    }
                    std::fs::remove_file(&path).map_err(io_err(&path))?;
                }
                Err(e) => return Err(StudyError::Io { path, source: e }),
            }
        }
        Err(StudyError::Job {
            index,
            message: format!("could not take {}", path.display()),
        })
    }
}

impl Drop for JobLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// What [`run_job`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobOutcome {
    /// Already evaluated: nothing to do.
    AlreadyDone,
    /// Trained from scratch and evaluated.
    Trained,
    /// Resumed from a checkpoint (at this many updates), finished and evaluated.
    Resumed(u64),
    /// Training was finished; evaluated.
    Evaluated,
    /// A baseline: planned / played and evaluated.
    Baseline,
}

/// Runs job `index` of the study in `dir`: trains (or resumes from the checkpoint), then
/// evaluates. `threads` sets the trainer's worker threads (0 = all cores) without changing the
/// stored configuration; results do not depend on it.
///
/// # Errors
/// An index out of range, a job locked by another process, or any training error.
pub fn run_job(
    dir: &Path,
    index: usize,
    threads: usize,
    progress: bool,
) -> Result<JobOutcome, StudyError> {
    let (study, jobs) = load(dir)?;
    let job = jobs.get(index).ok_or_else(|| StudyError::Job {
        index,
        message: format!(
            "no such job: the study has {} (0..{})",
            jobs.len(),
            jobs.len()
        ),
    })?;
    let run = dir.join(&job.run_dir);
    if checked_job_state(dir, job)? == JobState::Done {
        return Ok(JobOutcome::AlreadyDone);
    }
    let _lock = JobLock::acquire(&run, index)?;
    if let Some(cfg) = &job.edivert {
        let outcome = train_job::<edivert::trainer::EDivert>(dir, job, cfg, threads, progress)?;
        evaluate_edivert_run(&run, &study.eval)?;
        return Ok(outcome);
    }
    let Some(config) = &job.config else {
        if job_state(dir, job) == JobState::Done {
            return Ok(JobOutcome::AlreadyDone);
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| StudyError::Job {
                index,
                message: format!("thread pool: {e}"),
            })?;
        pool.install(|| evaluate_baseline_job(&run, job))?;
        return Ok(JobOutcome::Baseline);
    };
    let outcome = train_job::<Trainer>(dir, job, config, threads, progress)?;
    evaluate_run(&run, &study.eval)?;
    Ok(outcome)
}

/// What the study runner needs of a trainer to train or resume a job in its run directory;
/// the learners' [`Trainer`] and e-Divert's trainer provide it, so both resume the same way
/// ([`train_job`]).
trait JobTrainer: Sized {
    /// The job's configuration.
    type Config;
    /// The trainer of a fresh run with `threads` worker threads.
    fn fresh(config: &Self::Config, threads: usize) -> Result<Self, StudyError>;
    /// The trainer restored from the checkpoint in `run`, with the planned budget and `threads`
    /// worker threads; `None` when the checkpoint belongs to another configuration (up to what
    /// a resume may change: budget, checkpoint period, threads).
    fn resume(
        run: &Path,
        config: &Self::Config,
        threads: usize,
    ) -> Result<Option<Self>, StudyError>;
    /// Writes the run's `config.toml`.
    fn prepare(run: &Path, config: &Self::Config) -> Result<(), StudyError>;
    /// Drops the log lines after `done` (written after the checkpoint, about to be redone).
    fn truncate_log(log: &Path, done: u64) -> Result<(), StudyError>;
    /// Updates (learners) or iterations (e-Divert) done.
    fn done(&self) -> u64;
    /// Trains to the budget, checkpointing into `run`.
    fn train(&mut self, run: &Path, progress: bool) -> Result<(), StudyError>;
}

impl JobTrainer for Trainer {
    type Config = TrainConfig;
    fn fresh(config: &TrainConfig, threads: usize) -> Result<Self, StudyError> {
        let cfg = TrainConfig {
            threads,
            ..config.clone()
        };
        let env = rundir::template_env(&cfg)?;
        Ok(Trainer::new(cfg, &env)?)
    }
    fn resume(
        run: &Path,
        config: &TrainConfig,
        threads: usize,
    ) -> Result<Option<Self>, StudyError> {
        let (mut cfg, state) = checkpoint::read(&run.join(CHECKPOINT_FILE))?;
        if !same_run(&cfg, config) {
            return Ok(None);
        }
        cfg.threads = threads;
        cfg.steps = config.steps;
        let env = rundir::template_env(&cfg)?;
        Ok(Some(Trainer::restore(cfg, state, &env)?))
    }
    fn prepare(run: &Path, config: &TrainConfig) -> Result<(), StudyError> {
        Ok(rundir::prepare_run_dir(run, config)?)
    }
    fn truncate_log(log: &Path, done: u64) -> Result<(), StudyError> {
        Ok(rundir::truncate_log(log, done)?)
    }
    fn done(&self) -> u64 {
        self.updates()
    }
    fn train(&mut self, run: &Path, progress: bool) -> Result<(), StudyError> {
        Ok(self.run(Some(run), progress)?)
    }
}

impl JobTrainer for edivert::trainer::EDivert {
    type Config = EDivertConfig;
    fn fresh(config: &EDivertConfig, threads: usize) -> Result<Self, StudyError> {
        let cfg = EDivertConfig {
            threads,
            ..config.clone()
        };
        let env = edivert::trainer::template_env(&cfg)?;
        Ok(Self::new(cfg, &env)?)
    }
    fn resume(
        run: &Path,
        config: &EDivertConfig,
        threads: usize,
    ) -> Result<Option<Self>, StudyError> {
        use edivert::trainer as et;
        let (mut cfg, state) = et::read_checkpoint(&run.join(CHECKPOINT_FILE))?;
        if !same_run(&cfg, config) {
            return Ok(None);
        }
        cfg.threads = threads;
        cfg.steps = config.steps;
        let env = et::template_env(&cfg)?;
        Ok(Some(Self::restore(cfg, state, &env)?))
    }
    fn prepare(run: &Path, config: &EDivertConfig) -> Result<(), StudyError> {
        Ok(edivert::trainer::prepare_run_dir(run, config)?)
    }
    fn truncate_log(log: &Path, done: u64) -> Result<(), StudyError> {
        Ok(edivert::trainer::truncate_log(log, done)?)
    }
    fn done(&self) -> u64 {
        self.iterations()
    }
    fn train(&mut self, run: &Path, progress: bool) -> Result<(), StudyError> {
        Ok(self.run(Some(run), progress)?)
    }
}

/// Trains job `job` with `T`, resumes it from its checkpoint, or leaves it alone when the
/// training is finished.
fn train_job<T: JobTrainer>(
    dir: &Path,
    job: &Job,
    config: &T::Config,
    threads: usize,
    progress: bool,
) -> Result<JobOutcome, StudyError> {
    let run = dir.join(&job.run_dir);
    let log = run.join("log.jsonl");
    Ok(match job_state(dir, job) {
        JobState::Done => JobOutcome::AlreadyDone,
        JobState::Trained => JobOutcome::Evaluated,
        JobState::Partial(done) => {
            let Some(mut t) = T::resume(&run, config, threads)? else {
                return Err(StudyError::Job {
                    index: job.index,
                    message: format!(
                        "{} holds a checkpoint of another configuration; move it away",
                        run.display()
                    ),
                });
            };
            T::prepare(&run, config)?;
            T::truncate_log(&log, t.done())?;
            t.train(&run, progress)?;
            JobOutcome::Resumed(done)
        }
        JobState::Fresh => {
            let mut t = T::fresh(config, threads)?;
            T::prepare(&run, config)?;
            if log.exists() {
                std::fs::remove_file(&log).map_err(io_err(&log))?;
            }
            t.train(&run, progress)?;
            JobOutcome::Trained
        }
    })
}

/// [`evaluate_run`] for an e-Divert run: the same episodes, seeds and files.
///
/// # Errors
/// A missing or corrupt policy, or an unwritable file.
pub fn evaluate_edivert_run(run: &Path, protocol: &EvalProtocol) -> Result<JobEval, StudyError> {
    let mut which = protocol.which()?;
    if which == Which::Final && !run.join(FINAL_POLICY_FILE).exists() {
        let (cfg, state) = edivert::trainer::read_checkpoint(&run.join(CHECKPOINT_FILE))?;
        if state.iterations >= cfg.total_rounds() {
            which = Which::Checkpoint;
        }
    }
    let actors = edivert::eval::load(run, which)?;
    let env = edivert::trainer::template_env(&actors.cfg)?;
    let ep = actors
        .episodes(&env, protocol.episodes)
        .map_err(edivert::trainer::EDivertError::from)?;
    let out = JobEval {
        policy: protocol.policy.clone(),
        deterministic: MetricSet::of(&ep.deterministic),
        stochastic: ep.stochastic.iter().map(MetricSet::of).collect(),
    };
    write_atomic(
        &run.join(ACTIONS_FILE),
        crate::sim::replay::format_action_file(&ep.actions).as_bytes(),
    )?;
    let json = serde_json::to_string_pretty(&out)
        .map_err(|e| StudyError::Invalid(format!("eval.json: {e}")))?;
    write_atomic(&run.join(EVAL_FILE), json.as_bytes())?;
    Ok(out)
}

/// A run configuration the study runner compares with the one a job plans.
trait PlannedConfig: Serialize + Clone {
    /// The configuration with what a resume may change cleared: the budget, the checkpoint
    /// period and the worker thread count (as `agsc train --resume`), and for the learners the
    /// validation settings (validation reads the actors and never the training streams).
    fn resume_invariant(&self) -> Self;
}

impl PlannedConfig for TrainConfig {
    fn resume_invariant(&self) -> Self {
        TrainConfig {
            threads: 0,
            steps: 0,
            checkpoint_every: 1,
            validate_every: 0,
            validation_episodes: 0,
            ..self.clone()
        }
    }
}

impl PlannedConfig for EDivertConfig {
    fn resume_invariant(&self) -> Self {
        EDivertConfig {
            threads: 0,
            steps: 0,
            checkpoint_every: 0,
            ..self.clone()
        }
    }
}

/// The fields in which a run's configuration differs from the planned one beyond what a
/// resume may change, as `field = run's value (planned: value)`; empty when both describe the
/// same run.
fn config_differences<C: PlannedConfig>(run: &C, planned: &C) -> Vec<String> {
    let table = |c: &C| match toml::Value::try_from(c.resume_invariant()) {
        Ok(toml::Value::Table(t)) => t,
        // Every configuration is a struct of scalars and tables: serialisation cannot fail.
        _ => toml::Table::new(),
    };
    let (a, b) = (table(run), table(planned));
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    let show = |v: Option<&toml::Value>| v.map_or_else(|| "absent".to_owned(), |v| v.to_string());
    keys.into_iter()
        .filter(|k| a.get(*k) != b.get(*k))
        .map(|k| format!("{k} = {} (planned: {})", show(a.get(k)), show(b.get(k))))
        .collect()
}

/// Two configurations describe the same run up to what a resume may change.
fn same_run<C: PlannedConfig>(a: &C, b: &C) -> bool {
    config_differences(a, b).is_empty()
}

/// Checks that the finished run whose files are in `run` (a study's run directory, or a
/// committed copy of one) was trained with the configuration `job` plans, by its
/// `config.toml`. A run without one (baselines, or a run directory from before config files)
/// passes: there is nothing to compare.
///
/// # Errors
/// [`StudyError::Job`] listing the fields that differ, so that a run trained with other
/// settings (e.g. before a default changed) is never counted as the planned job; an unreadable
/// `config.toml`.
pub fn check_run_config(job: &Job, run: &Path) -> Result<(), StudyError> {
    let path = run.join(rundir::CONFIG_FILE);
    if !path.exists() {
        return Ok(());
    }
    let diffs = if let Some(planned) = &job.config {
        let cfg = TrainConfig::from_stored_file(&path).map_err(train::TrainError::from)?;
        config_differences(&cfg, planned)
    } else if let Some(planned) = &job.edivert {
        let cfg =
            EDivertConfig::from_toml_file(&path).map_err(edivert::trainer::EDivertError::from)?;
        config_differences(&cfg, planned)
    } else {
        return Ok(());
    };
    if diffs.is_empty() {
        return Ok(());
    }
    Err(StudyError::Job {
        index: job.index,
        message: format!(
            "{} was trained with another configuration than the study plans for {} {} seed {}: \
             {}; move the run directory away to train the planned run, or set these fields in \
             the study file",
            path.display(),
            job.method,
            job.campus,
            job.seed,
            diffs.join(", ")
        ),
    })
}

/// [`job_state`], and for a finished job (trained or evaluated) [`check_run_config`]: what
/// `study run` and `collect` take as a job's state, so that neither counts a run of another
/// configuration.
///
/// # Errors
/// Those of [`check_run_config`].
fn checked_job_state(dir: &Path, job: &Job) -> Result<JobState, StudyError> {
    let state = job_state(dir, job);
    if matches!(state, JobState::Done | JobState::Trained) {
        check_run_config(job, &dir.join(&job.run_dir))?;
    }
    Ok(state)
}

/// Counts of job states.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateCounts {
    /// Evaluated.
    pub done: usize,
    /// Trained, not evaluated.
    pub trained: usize,
    /// Interrupted (checkpoint).
    pub partial: usize,
    /// Not started.
    pub fresh: usize,
}

/// Counts the job states of a study.
pub fn counts(dir: &Path, jobs: &[Job]) -> StateCounts {
    let mut c = StateCounts::default();
    for j in jobs {
        match job_state(dir, j) {
            JobState::Done => c.done += 1,
            JobState::Trained => c.trained += 1,
            JobState::Partial(_) => c.partial += 1,
            JobState::Fresh => c.fresh += 1,
        }
    }
    c
}

/// The order in which [`run_local`] starts a study's jobs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum JobOrder {
    /// The plan's order (method, campus, scenario, seed).
    Index,
    /// Seed-major: the study's first seed of every method, campus and scenario, then its
    /// second, …, so every comparison has runs early.
    Seed,
}

/// Job indices in `order`.
pub fn job_order(study: &StudyFile, jobs: &[Job], order: JobOrder) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..jobs.len()).collect();
    if order == JobOrder::Seed {
        // The study's seeds in their order, then any seed only a method names, by value.
        let rank = |s: u64| {
            study
                .seeds
                .iter()
                .position(|&x| x == s)
                .map_or((1, s), |p| (0, p as u64))
        };
        // Stable: within a seed, the plan's order.
        idx.sort_by_key(|&i| rank(jobs[i].seed));
    }
    idx
}

/// Runs every unfinished job of the study on this machine, `parallel` at a time, each as a
/// child process `agsc study run DIR --index I` (`exe`) with its output in `DIR/logs/job-I.log`,
/// under a progress bar. Interrupted jobs resume from their checkpoints; rerunning after a crash
/// continues where it stopped.
///
/// # Errors
/// A study that cannot be loaded, or (after every job was tried) the failed jobs.
pub fn run_local(
    dir: &Path,
    exe: &Path,
    parallel: usize,
    order: JobOrder,
    progress: bool,
) -> Result<StateCounts, StudyError> {
    let (study, jobs) = load(dir)?;
    let parallel = parallel.max(1);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let threads = (cores / parallel).max(1);
    let pending: Vec<usize> = job_order(&study, &jobs, order)
        .into_iter()
        .filter(|&i| job_state(dir, &jobs[i]) != JobState::Done)
        .collect();
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(io_err(&logs))?;
    let bar = jobs_bar(jobs.len(), jobs.len() - pending.len(), progress);
    let mut queue = pending.into_iter();
    let mut running: Vec<(usize, Child)> = Vec::new();
    let mut failed: Vec<usize> = Vec::new();
    loop {
        while running.len() < parallel {
            let Some(i) = queue.next() else { break };
            running.push((i, spawn_job(exe, dir, i, threads, &logs)?));
        }
        if running.is_empty() {
            break;
        }
        let names: Vec<String> = running.iter().map(|(i, _)| i.to_string()).collect();
        bar.set_message(format!("running {}", names.join(", ")));
        std::thread::sleep(Duration::from_millis(200));
        reap_finished(&mut running, &mut failed, &bar, &logs)?;
    }
    bar.finish_with_message("finished");
    if !failed.is_empty() {
        failed.sort_unstable();
        return Err(StudyError::Invalid(format!(
            "{} job(s) failed: {:?} (logs in {}); rerun `agsc study local` to retry them",
            failed.len(),
            failed,
            logs.display()
        )));
    }
    Ok(counts(dir, &jobs))
}

/// The progress bar of `study local` over `total` jobs, `done` of them finished before; hidden
/// unless `progress`.
fn jobs_bar(total: usize, done: usize, progress: bool) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total as u64);
    if !progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} jobs, {msg}, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(done as u64);
    bar
}

/// Starts `exe study run DIR --index i --threads T`, its output appended to `logs/job-i.log`.
fn spawn_job(
    exe: &Path,
    dir: &Path,
    i: usize,
    threads: usize,
    logs: &Path,
) -> Result<Child, StudyError> {
    let log_path = logs.join(format!("job-{i}.log"));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(io_err(&log_path))?;
    let err = log.try_clone().map_err(io_err(&log_path))?;
    Command::new(exe)
        .args(["study", "run"])
        .arg(dir)
        .args(["--index", &i.to_string(), "--threads", &threads.to_string()])
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err)
        .spawn()
        .map_err(io_err(exe))
}

/// Takes the jobs that have exited out of `running`, counting them on `bar` and the failed
/// ones into `failed`.
fn reap_finished(
    running: &mut Vec<(usize, Child)>,
    failed: &mut Vec<usize>,
    bar: &indicatif::ProgressBar,
    logs: &Path,
) -> Result<(), StudyError> {
    let mut k = 0;
    while k < running.len() {
        match running[k].1.try_wait() {
            Ok(Some(status)) => {
                let (i, _) = running.swap_remove(k);
                if !status.success() {
                    failed.push(i);
                    bar.println(format!(
                        "job {i} failed ({status}); see {}",
                        logs.join(format!("job-{i}.log")).display()
                    ));
                }
                bar.inc(1);
            }
            Ok(None) => k += 1,
            Err(e) => {
                return Err(StudyError::Job {
                    index: running[k].0,
                    message: format!("waiting for the child process: {e}"),
                })
            }
        }
    }
    Ok(())
}

/// Options of `agsc study slurm`.
#[derive(Debug, Clone, Default)]
pub struct SlurmOptions {
    /// At most this many array tasks at once (`%P`).
    pub max_parallel: Option<usize>,
    /// Partition (`--partition`).
    pub partition: Option<String>,
    /// CPUs per task (`--cpus-per-task`), also the trainer's thread count.
    pub cpus_per_task: usize,
    /// Wall-clock limit per task (`--time`, Slurm syntax, e.g. `02:00:00`).
    pub time: Option<String>,
    /// Include finished jobs too (they exit at once); default: only unfinished ones.
    pub all: bool,
}

/// `0-3,5,7-9` from sorted indices.
pub fn compress_ranges(idx: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < idx.len() {
        let start = idx[i];
        let mut end = start;
        while i + 1 < idx.len() && idx[i + 1] == end + 1 {
            i += 1;
            end = idx[i];
        }
        parts.push(if start == end {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// Writes `DIR/slurm/array.sbatch` for the study's (unfinished) jobs and returns its path and
/// the number of array tasks; `None` when nothing is left to run.
///
/// # Errors
/// A study that cannot be loaded or an unwritable script.
pub fn write_slurm_script(
    dir: &Path,
    exe: &Path,
    opts: &SlurmOptions,
) -> Result<Option<(PathBuf, usize)>, StudyError> {
    let (study, jobs) = load(dir)?;
    let idx: Vec<usize> = jobs
        .iter()
        .filter(|j| opts.all || job_state(dir, j) != JobState::Done)
        .map(|j| j.index)
        .collect();
    if idx.is_empty() {
        return Ok(None);
    }
    let abs = std::fs::canonicalize(dir).map_err(io_err(dir))?;
    let exe = std::fs::canonicalize(exe).map_err(io_err(exe))?;
    let cpus = opts.cpus_per_task.max(1);
    let mut array = compress_ranges(&idx);
    if let Some(p) = opts.max_parallel {
        array.push_str(&format!("%{}", p.max(1)));
    }
    let mut s = String::new();
    s.push_str("#!/bin/bash\n");
    s.push_str(&format!("#SBATCH --job-name=agsc-{}\n", study.name));
    s.push_str(&format!("#SBATCH --array={array}\n"));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={cpus}\n"));
    s.push_str(&format!(
        "#SBATCH --output={}/logs/slurm-%A_%a.log\n",
        abs.display()
    ));
    if let Some(p) = &opts.partition {
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &opts.time {
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    s.push_str(&format!(
        "# {} runs of study {}; written by `agsc study slurm`. Each task runs one job\n\
         # (SLURM_ARRAY_TASK_ID), skips it if finished and resumes it from its checkpoint\n\
         # if interrupted, so the script can be resubmitted at any time.\n",
        idx.len(),
        study.name
    ));
    s.push_str("set -eu\n");
    s.push_str(&format!(
        "exec '{}' study run '{}' --threads \"${{SLURM_CPUS_PER_TASK:-{cpus}}}\"\n",
        exe.display(),
        abs.display()
    ));
    let path = dir.join("slurm").join("array.sbatch");
    write_atomic(&path, s.as_bytes())?;
    Ok(Some((path, idx.len())))
}

/// Submits a script with `sbatch --parsable` (and `--wait`); returns the Slurm job id.
///
/// # Errors
/// `sbatch` missing or refusing the script (its message is passed on).
pub fn submit(script: &Path, wait: bool) -> Result<String, StudyError> {
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable");
    if wait {
        cmd.arg("--wait");
    }
    let t0 = Instant::now();
    let out = cmd
        .arg(script)
        .output()
        .map_err(|e| StudyError::Invalid(format!("running sbatch: {e} (is Slurm installed?)")))?;
    let stdout = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if !out.status.success() {
        return Err(StudyError::Invalid(format!(
            "sbatch {} failed ({}) after {:.0} s: {}{}",
            script.display(),
            out.status,
            t0.elapsed().as_secs_f64(),
            String::from_utf8_lossy(&out.stderr).trim(),
            if stdout.is_empty() {
                String::new()
            } else {
                format!(" (stdout: {stdout})")
            }
        )));
    }
    Ok(stdout.split(';').next().unwrap_or("").to_string())
}

/// One evaluated run with its training curve, as the statistics read it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// Method label.
    pub method: String,
    /// Task (campus, plus scenario tag).
    pub task: String,
    /// Campus.
    pub campus: String,
    /// Swept value.
    pub sweep_value: Option<f64>,
    /// Seed.
    pub seed: u64,
    /// Evaluation.
    pub eval: JobEval,
    /// Training curve: (transitions, mean λ over the round's E episodes).
    pub curve: Vec<(u64, f64)>,
    /// λ of the best training episode (the reference's summary metric; `best_lambda` of the
    /// log's last line), for runs that log one.
    pub best_training_lambda: Option<f64>,
}

/// A run's training log as the statistics read it: the curve (one point per finished round)
/// and the best training episode's λ (the last line's `best_lambda`, when finite and positive).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainingLog {
    /// (transitions, mean λ over the round's E episodes).
    pub curve: Vec<(u64, f64)>,
    /// λ of the best training episode so far at the last line.
    pub best_lambda: Option<f64>,
}

/// Reads `log.jsonl` of a run ([`TrainingLog`]); a run without a log (a baseline) has an empty
/// one.
///
/// # Errors
/// An unreadable log or a line that is not JSON (naming the line).
pub fn read_training_log(run: &Path) -> Result<TrainingLog, StudyError> {
    let p = run.join("log.jsonl");
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(TrainingLog::default()),
        Err(e) => return Err(StudyError::Io { path: p, source: e }),
    };
    let mut out = TrainingLog::default();
    for (n, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| StudyError::Parse {
            path: p.clone(),
            message: format!("line {}: {e}", n + 1),
        })?;
        let steps = v.get("total_steps").and_then(|s| s.as_u64());
        let lam = v
            .get("episode")
            .and_then(|e| e.get("lambda_mean"))
            .and_then(|l| l.as_f64());
        if let (Some(s), Some(l)) = (steps, lam) {
            out.curve.push((s, l));
        }
        out.best_lambda = v
            .get("best_lambda")
            .and_then(|b| b.as_f64())
            .filter(|b| b.is_finite() && *b > 0.0);
    }
    Ok(out)
}

/// Appended to a method's name for the records of its validated policies.
pub const VALIDATED_SUFFIX: &str = "-validated";

/// What `collect` found.
#[derive(Debug, Clone, Default)]
pub struct Collected {
    /// Evaluated runs.
    pub records: Vec<RunRecord>,
    /// The job of each record (same order).
    pub record_jobs: Vec<Job>,
    /// The validated policies of the learner runs that kept one ([`evaluate_validated`]), as
    /// records of the method `<method>-validated` without a training curve.
    pub validated: Vec<RunRecord>,
    /// Runs evaluated by this call.
    pub evaluated_now: usize,
    /// Jobs not trained yet (index, run dir).
    pub missing: Vec<(usize, String)>,
}

/// Gathers every job's evaluation, evaluating trained runs that have none yet.
///
/// # Errors
/// A corrupt evaluation or log, or an evaluation failure.
pub fn gather(dir: &Path) -> Result<(StudyFile, Collected), StudyError> {
    let (study, jobs) = load(dir)?;
    let mut c = Collected::default();
    for j in &jobs {
        let run = dir.join(&j.run_dir);
        let eval = match checked_job_state(dir, j)? {
            JobState::Done => read_eval(&run)?,
            JobState::Trained if j.edivert.is_some() => {
                c.evaluated_now += 1;
                Some(evaluate_edivert_run(&run, &study.eval)?)
            }
            JobState::Trained => {
                c.evaluated_now += 1;
                Some(evaluate_run(&run, &study.eval)?)
            }
            // Baselines need no training: collect evaluates them (seconds each).
            JobState::Fresh if j.baseline.is_some() => {
                c.evaluated_now += 1;
                Some(evaluate_baseline_job(&run, j)?)
            }
            _ => None,
        };
        match eval {
            Some(eval) => {
                let log = read_training_log(&run)?;
                if j.config.is_some() {
                    if let Some(v) = evaluate_validated(&run, &study.eval)? {
                        c.validated.push(RunRecord {
                            method: format!("{}{VALIDATED_SUFFIX}", j.method),
                            task: j.task(),
                            campus: j.campus.clone(),
                            sweep_value: j.sweep_value,
                            seed: j.seed,
                            eval: v,
                            curve: Vec::new(),
                            best_training_lambda: None,
                        });
                    }
                }
                c.records.push(RunRecord {
                    method: j.method.clone(),
                    task: j.task(),
                    campus: j.campus.clone(),
                    sweep_value: j.sweep_value,
                    seed: j.seed,
                    eval,
                    curve: log.curve,
                    best_training_lambda: log.best_lambda,
                });
                c.record_jobs.push(j.clone());
            }
            None => c.missing.push((j.index, j.run_dir.clone())),
        }
    }
    Ok((study, c))
}

/// What [`collect`] wrote.
#[derive(Debug, Clone)]
pub struct CollectSummary {
    /// Evaluated runs aggregated.
    pub runs: usize,
    /// Runs evaluated by this call.
    pub evaluated_now: usize,
    /// Jobs still to run.
    pub missing: Vec<(usize, String)>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// `agsc study collect`: evaluates trained runs without an evaluation, aggregates every
/// evaluated run ([`super::stats`]) and writes `DIR/results/`: `summary.json` (marl-eval
/// layout), `stats.json` (every statistic), `cells.csv`, `curves.csv`, `improvements.csv`,
/// `table.md`, and the figures under `plots/` (learning curves, sweep panels, and per cell of a
/// study without a sweep the trajectory map and LCFs of its median and best seed: `cell_maps`).
///
/// # Errors
/// As [`gather`], or an unwritable output.
pub fn collect(dir: &Path, opt: &super::stats::StatsOptions) -> Result<CollectSummary, StudyError> {
    use super::stats;
    let (study, c) = gather(dir)?;
    let out = dir.join("results");
    // The validated policies are cells of their own beside the final ones (tables, intervals,
    // improvement pairs); maps and curves stay the final policies'.
    let all: Vec<RunRecord> = c.records.iter().chain(&c.validated).cloned().collect();
    let report = stats::aggregate(&all, opt);
    let mut files = Vec::new();
    let mut put = |name: &str, body: String| -> Result<(), StudyError> {
        let p = out.join(name);
        write_atomic(&p, body.as_bytes())?;
        files.push(p);
        Ok(())
    };
    put("summary.json", pretty(&stats::marl_eval_json(&all)))?;
    put(
        "stats.json",
        pretty(&serde_json::to_value(&report).unwrap_or_default()),
    )?;
    put("cells.csv", stats::cells_csv(&report.cells))?;
    put("curves.csv", stats::curves_csv(&report.curves))?;
    put(
        "improvements.csv",
        stats::improvements_csv(&report.improvements),
    )?;
    put(
        "table.md",
        stats::markdown(&study, &report, &all, c.missing.len(), opt),
    )?;
    let plots = out.join("plots");
    files.extend(super::plots::learning_curves(&report.curves, &plots)?);
    files.extend(super::plots::sweep_figures(&study, &report.cells, &plots)?);
    files.extend(cell_maps(dir, &c, &plots)?);
    Ok(CollectSummary {
        runs: c.records.len(),
        evaluated_now: c.evaluated_now,
        missing: c.missing,
        files,
    })
}

/// The runs that stand for a cell (task × method) of a study without a sweep: the seed whose
/// deterministic λ is the median of the cell's (the lower middle one for an even count) and,
/// when it is another run, the best. Returns (label, record index, the cell's number of runs),
/// cell by cell in the order the records come.
pub fn representative_runs(records: &[RunRecord]) -> Vec<(&'static str, usize, usize)> {
    let mut cells: Vec<(&str, &str, Vec<usize>)> = Vec::new();
    for (i, r) in records.iter().enumerate() {
        if r.sweep_value.is_some() {
            continue;
        }
        match cells
            .iter_mut()
            .find(|(t, m, _)| *t == r.task && *m == r.method)
        {
            Some(c) => c.2.push(i),
            None => cells.push((&r.task, &r.method, vec![i])),
        }
    }
    let mut out = Vec::new();
    for (_, _, mut idx) in cells {
        let det = |i: &usize| records[*i].eval.deterministic.lambda;
        idx.sort_by(|a, b| {
            det(a)
                .total_cmp(&det(b))
                .then(records[*a].seed.cmp(&records[*b].seed))
        });
        let median = idx[(idx.len() - 1) / 2];
        out.push(("median", median, idx.len()));
        let best = idx[idx.len() - 1];
        if best != median {
            out.push(("best", best, idx.len()));
        }
    }
    out
}

/// `collect`'s maps: for each run of [`representative_runs`] that has an `actions.csv`, the
/// trajectory map of its deterministic episode (`map-<task>-<method>-<label>.svg`) and, for a
/// method with coordination angles, its LCFs over training (`lcf-<task>-<method>-<label>.svg`,
/// Fig. 11(d)).
fn cell_maps(dir: &Path, c: &Collected, plots: &Path) -> Result<Vec<PathBuf>, StudyError> {
    use crate::learn::config::Coop;
    let mut files = Vec::new();
    for (label, i, n) in representative_runs(&c.records) {
        let (r, j) = (&c.records[i], &c.record_jobs[i]);
        let run = dir.join(&j.run_dir);
        let actions = run.join("actions.csv");
        if !actions.is_file() {
            continue;
        }
        let stem = format!("{}-{}-{label}", r.task.replace('/', "_"), r.method);
        let title = format!(
            "{} on {}, seed {} ({label} λ det. of {n}): λ = {:.3}, ψ = {:.3}",
            r.method, r.task, r.seed, r.eval.deterministic.lambda, r.eval.deterministic.psi
        );
        let map = plots.join(format!("map-{stem}.svg"));
        super::plots::trajectory_file(&j.campus, &j.overrides, &actions, &map, Some(title))?;
        files.push(map);
        if j.config
            .as_ref()
            .is_some_and(|cfg| cfg.algo.coop() != Coop::None)
        {
            let lcf = plots.join(format!("lcf-{stem}.svg"));
            super::plots::lcf_figure(&run, &lcf)?;
            files.push(lcf);
        }
    }
    Ok(files)
}

/// Pretty JSON text of a value with a final newline (serialising a `Value` cannot fail).
fn pretty(v: &serde_json::Value) -> String {
    let mut s = serde_json::to_string_pretty(v).unwrap_or_default();
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn study(text: &str) -> StudyFile {
        toml::from_str(text).unwrap()
    }

    const BASE: &str = r#"
name = "t"
campuses = ["purdue", "ncsu"]
seeds = [0, 1]
steps = 2048
[config]
envs = 4
[[method]]
name = "a"
algo = "ippo"
[[method]]
name = "b"
algo = "hi-madrl"
config = { hcopo_phi_deg = 10.0 }
[[method]]
name = "rnd"
algo = "random"
[[method]]
name = "ed"
algo = "e-divert"
"#;

    #[test]
    fn plan_expands_axes() {
        let p = plan(study(BASE)).unwrap();
        assert_eq!(p.jobs.len(), 4 * 2 * 2);
        // e-Divert jobs carry their own configuration, not the learners' `[config]`.
        let ed = &p.jobs[13];
        assert_eq!(
            (ed.method.as_str(), ed.campus.as_str(), ed.seed),
            ("ed", "purdue", 1)
        );
        assert!(ed.config.is_none() && ed.baseline.is_none());
        let e = ed.edivert.as_ref().unwrap();
        assert_eq!(
            (e.campus.as_str(), e.seed, e.steps, e.workers),
            ("purdue", 1, 2048, 5)
        );
        let j = &p.jobs[5];
        assert_eq!(
            (j.index, j.method.as_str(), j.campus.as_str(), j.seed),
            (5, "b", "purdue", 1)
        );
        assert_eq!(j.config.as_ref().unwrap().hcopo_phi_deg, 10.0);
        assert_eq!(j.config.as_ref().unwrap().envs, 4);
        assert_eq!(j.config.as_ref().unwrap().steps, 2048);
        assert_eq!(j.run_dir, "runs/b/purdue/default/s1");
        assert_eq!(p.jobs[0].config.as_ref().unwrap().hcopo_phi_deg, 30.0);
        // The job list round-trips.
        let text = jobs_jsonl(&p.jobs);
        let back: Vec<Job> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(back, p.jobs);
    }

    #[test]
    fn sweeps_set_scenarios() {
        let s = format!("{BASE}\n[sweep]\nparameter = \"num_uv\"\nvalues = [1, 3]\n");
        let p = plan(study(&s)).unwrap();
        assert_eq!(p.jobs.len(), 4 * 2 * 2 * 2);
        // e-Divert trains in the sweep's scenarios too.
        assert_eq!(
            p.jobs[26].edivert.as_ref().unwrap().scenario.num_uav,
            Some(3)
        );
        let j = &p.jobs[2];
        assert_eq!(j.sweep_value, Some(3.0));
        assert_eq!(j.config.as_ref().unwrap().scenario.num_uav, Some(3));
        assert_eq!(j.config.as_ref().unwrap().scenario.num_ugv, Some(3));
        assert_eq!(j.task(), "purdue/u3-g3");
        assert_eq!(j.run_dir, "runs/a/purdue/u3-g3/s0");
        let bad = format!("{BASE}\n[sweep]\nparameter = \"num_uv\"\nvalues = [1.5]\n");
        assert!(plan(study(&bad))
            .unwrap_err()
            .to_string()
            .contains("whole number"));
        let bad = format!("{BASE}\n[sweep]\nparameter = \"speed\"\nvalues = [1]\n");
        assert!(plan(study(&bad)).unwrap_err().to_string().contains("speed"));
    }

    #[test]
    fn bad_studies_are_refused_with_the_reason() {
        let e = plan(study(&BASE.replace("\"ippo\"", "\"ipo\""))).unwrap_err();
        assert!(e.to_string().contains("unknown method algo \"ipo\""), "{e}");
        let e = plan(study(&BASE.replace("envs = 4", "envs = 4\nseed = 3"))).unwrap_err();
        assert!(e.to_string().contains("`seed`"), "{e}");
        let e = plan(study(&BASE.replace("envs = 4", "envz = 4"))).unwrap_err();
        assert!(e.to_string().contains("envz"), "{e}");
        let e = plan(study(&BASE.replace("envs = 4", "envs = 3"))).unwrap_err();
        assert!(e.to_string().contains("t_horizon"), "{e}");
        let e = plan(study(&BASE.replace("name = \"b\"", "name = \"a\""))).unwrap_err();
        assert!(e.to_string().contains("twice"), "{e}");
        let e = plan(study(
            &BASE.replace("name = \"b\"", "name = \"b-validated\""),
        ))
        .unwrap_err();
        assert!(e.to_string().contains("validated policies"), "{e}");
        let e = plan(study(&BASE.replace("\"ncsu\"", "\"mit\""))).unwrap_err();
        assert!(e.to_string().contains("mit"), "{e}");
        assert!(toml::from_str::<StudyFile>(&format!("{BASE}\nbogus = 1\n")).is_err());
    }

    #[test]
    fn seed_major_order() {
        let p = plan(study(BASE)).unwrap();
        assert_eq!(
            job_order(&p.study, &p.jobs, JobOrder::Index),
            (0..16).collect::<Vec<_>>()
        );
        let o = job_order(&p.study, &p.jobs, JobOrder::Seed);
        // Seed 0 of every method and campus first, in the plan's order, then seed 1.
        assert_eq!(o, [0, 2, 4, 6, 8, 10, 12, 14, 1, 3, 5, 7, 9, 11, 13, 15]);
        assert!(o[..8].iter().all(|&i| p.jobs[i].seed == 0));
    }

    #[test]
    fn ranges_and_projection() {
        assert_eq!(compress_ranges(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(compress_ranges(&[4]), "4");
        let p = plan(study(BASE)).unwrap();
        let none = BTreeMap::new();
        let pr = project(&p.jobs, &none);
        assert_eq!(pr.runs, 16);
        assert_eq!(pr.transitions, 12 * 2048);
        // e-Divert: 2048 / 654 s for each of 4 jobs.
        assert!((pr.per_method["ed"] - 4.0 * 2048.0 / EDIVERT_TPS / 60.0).abs() < 1e-12);
        // Random: 0.01 s per episode, 51 episodes, 4 jobs.
        assert!((pr.per_method["rnd"] - 4.0 * 51.0 * 0.01 / 60.0).abs() < 1e-12);
        // ippo purdue: 2048 / IPPO_TPS s for each of 2 seeds.
        let ippo_purdue = 2.0 * 2048.0 / IPPO_TPS / 60.0;
        let ippo_ncsu = 2.0 * 2048.0 / (IPPO_TPS * NCSU_OVER_PURDUE) / 60.0;
        assert!((pr.per_method["a"] - ippo_purdue - ippo_ncsu).abs() < 1e-12);
        let mut fast = BTreeMap::new();
        fast.insert("ippo".to_string(), 2048.0);
        let pr = project(&p.jobs, &fast);
        assert!((pr.per_method["a"] - 4.0 / 60.0).abs() < 1e-12);
        // Half the PPO epochs: (0.8 + 5) / (0.8 + 10) of the time for ippo.
        let k5 = BASE.replace("envs = 4\n", "envs = 4\nk_epochs = 5\n");
        let pr = project(&plan(study(&k5)).unwrap().jobs, &fast);
        assert!((pr.per_method["a"] - 4.0 / 60.0 * 5.8 / 10.8).abs() < 1e-12);
    }

    #[test]
    fn baselines_get_seed_blocks_and_their_parameters() {
        let text = format!(
            "{}\n[[method]]\nname = \"sp\"\nalgo = \"shortest-path\"\nconfig = {{ population = 60, elites = 6 }}\n[eval]\nepisodes = 9\n",
            BASE
        );
        let p = plan(study(&text)).unwrap();
        let of = |m: &str| -> Vec<&Job> { p.jobs.iter().filter(|j| j.method == m).collect() };
        for j in of("rnd").into_iter().chain(of("sp")) {
            assert!(j.config.is_none(), "{j:?}");
            let b = j.baseline.as_ref().unwrap();
            assert_eq!((b.first, b.episodes), (j.seed * 10, 9), "{j:?}");
        }
        let sp = of("sp")[0].baseline.as_ref().unwrap();
        assert_eq!(sp.algo, Baseline::ShortestPath);
        let ga = sp.ga.unwrap();
        assert_eq!((ga.population, ga.elites, ga.mutation_rate), (60, 6, 0.01));
        assert!(of("a")[0].baseline.is_none());
        // Learner lines are unchanged by the new fields; baseline lines round-trip.
        let line = serde_json::to_string(of("a")[0]).unwrap();
        assert!(!line.contains("baseline"), "{line}");
        let back: Vec<Job> = jobs_jsonl(&p.jobs)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(back, p.jobs);
        // Parameters that do not apply are refused, naming the method and key.
        let bad = BASE.replace(
            "algo = \"random\"",
            "algo = \"random\"\nconfig = { population = 3 }",
        );
        let e = plan(study(&bad)).unwrap_err().to_string();
        assert!(e.contains("rnd") && e.contains("population"), "{e}");
        let bad = text.replace("population = 60", "populaton = 60");
        let e = plan(study(&bad)).unwrap_err().to_string();
        assert!(e.contains("sp") && e.contains("populaton"), "{e}");
        let bad = text.replace("elites = 6", "elites = 60");
        let e = plan(study(&bad)).unwrap_err().to_string();
        assert!(e.contains("sp") && e.contains("elites"), "{e}");
        let bad = BASE.replace("seeds = [0, 1]", "seeds = [0, 1000000000000000000]");
        let e = plan(study(&bad)).unwrap_err().to_string();
        assert!(e.contains("1000000000000000000"), "{e}");
        let bad = BASE.replace("name = \"a\"\n", "name = \"a\"\nseeds = []\n");
        let e = plan(study(&bad)).unwrap_err().to_string();
        assert!(e.contains("\"a\"") && e.contains("seeds"), "{e}");
    }

    #[test]
    fn a_method_may_run_its_own_seeds() {
        let text = BASE.replace("name = \"b\"\n", "name = \"b\"\nseeds = [0, 1, 7]\n");
        let p = plan(study(&text)).unwrap();
        assert_eq!(p.jobs.len(), 4 * 2 * 2 + 2);
        let b: Vec<(String, u64)> = p
            .jobs
            .iter()
            .filter(|j| j.method == "b")
            .map(|j| (j.campus.clone(), j.seed))
            .collect();
        let want: Vec<(String, u64)> = ["purdue", "ncsu"]
            .iter()
            .flat_map(|c| [0, 1, 7].map(|s| (c.to_string(), s)))
            .collect();
        assert_eq!(b, want);
        // Seed-major: seed 7, which only "b" has, comes after every study seed.
        let o = job_order(&p.study, &p.jobs, JobOrder::Seed);
        let seeds: Vec<u64> = o.iter().map(|&i| p.jobs[i].seed).collect();
        assert_eq!(seeds[seeds.len() - 2..], [7, 7]);
        assert!(seeds[..seeds.len() - 2].windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn paper_values_name_a_task_of_the_study() {
        let ok = BASE.replace(
            "name = \"b\"\n",
            "name = \"b\"\npaper = { purdue = 7.872, ncsu = 7.158 }\n",
        );
        let p = plan(study(&ok)).unwrap();
        let b = p.study.methods.iter().find(|m| m.name == "b").unwrap();
        assert_eq!(b.paper.get("ncsu"), Some(&7.158));
        // The values change no job.
        assert_eq!(p.jobs, plan(study(BASE)).unwrap().jobs);
        let typo = BASE.replace("name = \"b\"\n", "name = \"b\"\npaper = { pudue = 7.9 }\n");
        let e = plan(study(&typo)).unwrap_err().to_string();
        assert!(e.contains("\"b\"") && e.contains("pudue"), "{e}");
    }

    #[test]
    fn the_training_log_gives_the_curve_and_the_best_episode() {
        let d = std::env::temp_dir().join(format!("agsc-trlog-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(
            d.join("log.jsonl"),
            "{\"total_steps\":2048,\"episode\":null,\"best_lambda\":null}\n\
             {\"total_steps\":4096,\"episode\":{\"lambda_mean\":1.5},\"best_lambda\":2.5}\n",
        )
        .unwrap();
        let log = read_training_log(&d).unwrap();
        assert_eq!(log.curve, vec![(4096, 1.5)]);
        assert_eq!(log.best_lambda, Some(2.5));
        std::fs::write(d.join("log.jsonl"), "{\"total_steps\":1,\n").unwrap();
        let e = read_training_log(&d).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
        assert_eq!(read_training_log(&d).unwrap(), TrainingLog::default());
    }

    #[test]
    fn the_median_and_the_best_seed_stand_for_a_cell() {
        let rec = |method: &str, task: &str, seed: u64, det: f64, sweep: Option<f64>| {
            let m = MetricSet {
                psi: 0.5,
                sigma: 0.0,
                xi: 0.1,
                kappa: 0.5,
                lambda: det,
            };
            RunRecord {
                method: method.into(),
                task: task.into(),
                campus: task.into(),
                sweep_value: sweep,
                seed,
                eval: JobEval {
                    policy: "final".into(),
                    deterministic: m,
                    stochastic: vec![m],
                },
                curve: Vec::new(),
                best_training_lambda: None,
            }
        };
        let r = vec![
            rec("a", "purdue", 0, 5.0, None),
            rec("a", "purdue", 1, 7.0, None),
            rec("a", "purdue", 2, 2.0, None),
            rec("a", "purdue", 3, 6.0, None),
            rec("a", "ncsu", 0, 4.0, None),
            rec("b", "purdue", 0, 3.0, Some(1.0)),
        ];
        // purdue/a sorted by λ det.: 2 (s2), 5 (s0), 6 (s3), 7 (s1): the lower middle is s0.
        assert_eq!(
            representative_runs(&r),
            vec![("median", 0, 4), ("best", 1, 4), ("median", 4, 1)]
        );
    }
}
