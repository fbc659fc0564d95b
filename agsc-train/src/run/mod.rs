//! Run directories: what `agsc train` writes and `agsc eval`, `agsc export` and the studies
//! read. This layer sits between the learners ([`crate::learn`], whose checkpoint format and
//! agents it stores) and the commands (training loop, evaluation, export), and depends on none
//! of the latter.
//!
//! # Layout
//!
//! | file | written | what |
//! |---|---|---|
//! | [`CONFIG_FILE`] `config.toml` | at the start of a run ([`prepare_run_dir`]) | the run's configuration |
//! | [`LOG_FILE`] `log.jsonl` | one line per update (e-Divert: per iteration) | diagnostics; cut back to the checkpoint on `--resume` ([`truncate_log`]) |
//! | [`CHECKPOINT_FILE`] `checkpoint.bin` | every `checkpoint_every` updates | everything, for `--resume` ([`crate::learn::checkpoint`]) |
//! | [`BEST_POLICY_FILE`] `best-policy.bin` | whenever a round's best training episode beats every earlier one | the reference's `model/train/best_model` (docs/algorithms.md §9): actors at the end of the round whose best stochastic episode had the highest extrinsic return ([`snapshot`]) |
//! | [`VALIDATED_POLICY_FILE`] `validated-policy.bin` | whenever a validation (every `validate_every` updates) scores above every earlier one | the actors after that update; score min(deterministic λ, mean sampled λ) on sampling streams of their own (docs/algorithms.md §9, [`snapshot`]) |
//! | [`FINAL_POLICY_FILE`] `final-policy.bin` | at the end of training | the actors after the last update ([`snapshot`]) |
//! | [`LOCK_FILE`] `.lock` | while a trainer runs | the advisory lock and its holder ([`lock`]) |
//!
//! e-Divert runs (`crate::baselines::edivert`) use the same names with their own file formats;
//! a study adds its evaluation files (`crate::experiments::study`).
//!
//! # Modules
//! * [`snapshot`] — the policy files: [`Snapshot`](snapshot::Snapshot), [`Which`].
//! * [`load()`] — a run's configuration, environment and actors ([`TrainedRun`]), read once.
//! * [`lock`] — one trainer per directory ([`RunLock`]).
//!
//! The environment of a run's configuration is [`template_env`]; a command that needs several
//! environments of one campus builds the later ones with [`env_on`] on the campus data it has
//! already parsed.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::learn::config::{ConfigError, TrainConfig};
use crate::learn::LearnError;
use crate::sim::{CampusData, Env, SimError};

pub mod load;
pub mod lock;
pub mod snapshot;

pub use crate::learn::checkpoint::{CheckpointError, CHECKPOINT_FILE};
pub use load::{load, TrainedRun};
pub use lock::{LockError, RunLock, LOCK_FILE};
pub use snapshot::{Which, BEST_POLICY_FILE, FINAL_POLICY_FILE, VALIDATED_POLICY_FILE};

/// File name of the run's configuration inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";
/// File name of the training log (JSON lines) inside a run directory.
pub const LOG_FILE: &str = "log.jsonl";

/// Why a run directory cannot be prepared or a run loaded; every variant that concerns a file
/// names it.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The run's configuration is unusable (unknown campus, bad `[scenario]`).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A checkpoint or policy file cannot be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The campus data or the environment could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// An agent could not be built for the stored actors.
    #[error(transparent)]
    Learn(#[from] LearnError),
    /// A file or directory of the run cannot be written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The run's files do not fit each other or the scenario (or a request does not fit the
    /// run, e.g. an agent it does not have).
    #[error("{0}")]
    Mismatch(String),
}

/// The campus data of a configuration's scenario: the built-in copy of its campus, with the
/// scenario's number of UGV candidates per node.
///
/// # Errors
/// [`RunError::Config`] for an unknown campus or a bad override, [`RunError::Sim`] if the
/// data fail to load.
pub fn load_campus(cfg: &TrainConfig) -> Result<Arc<CampusData>, RunError> {
    let sc = cfg.scenario()?;
    Ok(Arc::new(crate::scenario::load_campus(
        sc.campus,
        sc.ugv_actions,
        None,
    )?))
}

/// The environment of a configuration's scenario (reference profile, `[scenario]` overrides)
/// on campus data already loaded (by [`load_campus`], or taken from another environment of the
/// same campus with [`Env::campus`]).
///
/// # Errors
/// [`RunError::Config`] for an unknown campus or a bad override, [`RunError::Sim`] if the
/// data do not fit the scenario.
pub fn env_on(cfg: &TrainConfig, campus: &Arc<CampusData>) -> Result<Env, RunError> {
    Ok(Env::new(cfg.scenario()?, Arc::clone(campus))?)
}

/// Loads the environment of a configuration's campus (reference profile, built-in data) with
/// the configuration's `[scenario]` overrides: [`load_campus`], then [`env_on`].
///
/// # Errors
/// As [`load_campus`] and [`env_on`].
pub fn template_env(cfg: &TrainConfig) -> Result<Env, RunError> {
    env_on(cfg, &load_campus(cfg)?)
}

/// Creates (if needed) a run directory and writes its `config.toml`.
///
/// # Errors
/// [`RunError::Io`] naming the path.
pub fn prepare_run_dir(dir: &Path, cfg: &TrainConfig) -> Result<(), RunError> {
    write_run_config(dir, &cfg.to_toml())
}

/// Creates (if needed) a run directory and writes `config.toml` with the given text: the one
/// writer of run configurations, for the learners ([`prepare_run_dir`]) and e-Divert.
///
/// # Errors
/// [`RunError::Io`] naming the path.
pub fn write_run_config(dir: &Path, toml: &str) -> Result<(), RunError> {
    std::fs::create_dir_all(dir).map_err(|source| RunError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let p = dir.join(CONFIG_FILE);
    std::fs::write(&p, toml).map_err(|source| RunError::Io { path: p, source })
}

/// Drops the lines of `log.jsonl` written after the checkpoint a run resumes from (updates
/// `> updates`, logged before an interruption and about to be redone), so the resumed log reads
/// like an uninterrupted one. A missing log is fine; the rewrite is atomic.
///
/// # Errors
/// [`RunError::Io`] naming the log.
pub fn truncate_log(path: &Path, updates: u64) -> Result<(), RunError> {
    truncate_jsonl(path, "update", updates).map_err(|source| RunError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Drops the lines of a JSON-lines log whose counter `key` is above `last` (written after the
/// checkpoint a run resumes from, about to be redone), so a resumed log reads like an
/// uninterrupted one; lines without the counter go too. A missing file is fine; the rewrite is
/// atomic (temporary file, then rename). Shared by the learners (`update`) and e-Divert
/// (`iteration`).
///
/// # Errors
/// An unreadable or unwritable file.
pub fn truncate_jsonl(path: &Path, key: &str, last: u64) -> std::io::Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(e),
    };
    let keep: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get(key).and_then(|u| u.as_u64()))
                .is_some_and(|u| u <= last)
        })
        .collect();
    if keep.len() == text.lines().count() {
        return Ok(());
    }
    let tmp = path.with_extension("jsonl.tmp");
    let mut body = keep.join("\n");
    if !body.is_empty() {
        body.push('\n');
    }
    std::fs::write(&tmp, body)?;
    std::fs::rename(&tmp, path)
}
