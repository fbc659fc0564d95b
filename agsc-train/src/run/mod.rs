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
//! * [`lock`] — one trainer per directory ([`RunLock`]); every trainer claims its directory
//!   with [`claim_new`] (a fresh run, in [`default_dir`] without `--out`) or [`claim_existing`]
//!   (`--resume`).
//!
//! The environment of a run's configuration is [`template_env`]; a command that needs several
//! environments of one campus builds the later ones with [`env_on`] on the campus data it has
//! already parsed.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::learn::config::{ConfigError, TrainConfig};
use crate::learn::LearnError;
use crate::scenario::ScenarioOverrides;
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
    /// Another trainer holds the run directory.
    #[error(transparent)]
    Locked(#[from] LockError),
}

impl RunError {
    /// The error of a failed file operation on `path`, for `map_err`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> RunError {
        let path = path.into();
        move |source| RunError::Io { path, source }
    }
}

/// Where `agsc train` puts a run given no `--out`: `runs/<algo>-<campus>[-<scenario tag>]-s<seed>`,
/// the scenario tag naming the overrides (none for the paper's scenario), so that runs of one
/// seed in different scenarios never share a directory.
pub fn default_dir(algo: &str, campus: &str, scenario: &ScenarioOverrides, seed: u64) -> PathBuf {
    let tag = scenario.tag();
    let tag = if tag.is_empty() {
        tag
    } else {
        format!("-{tag}")
    };
    PathBuf::from(format!("runs/{algo}-{campus}{tag}-s{seed}"))
}

/// Claims `dir` for a new run, for every trainer: creates it, locks it (the lock lives as long
/// as the returned guard) and refuses a directory that already holds a run (a checkpoint), so a
/// fresh start never overwrites one.
///
/// # Errors
/// [`RunError::Io`] naming the directory, [`RunError::Locked`] naming the holder, or
/// [`RunError::Config`] for a directory that holds a run.
pub fn claim_new(dir: &Path) -> Result<RunLock, RunError> {
    std::fs::create_dir_all(dir).map_err(RunError::io(dir))?;
    // Taken before the directory is inspected.
    let lock = RunLock::acquire(dir)?;
    if dir.join(CHECKPOINT_FILE).exists() {
        return Err(RunError::Config(ConfigError::Invalid(format!(
            "{} already holds a run; use --resume {} or another --out",
            dir.display(),
            dir.display()
        ))));
    }
    Ok(lock)
}

/// Claims the existing run directory `dir` for `--resume`, for every trainer: locks it (the
/// lock lives as long as the returned guard); a missing directory is an error, not created.
///
/// # Errors
/// [`RunError::Io`] for a missing directory, [`RunError::Locked`] naming the holder.
pub fn claim_existing(dir: &Path) -> Result<RunLock, RunError> {
    if !dir.is_dir() {
        return Err(RunError::Io {
            path: dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such run directory"),
        });
    }
    Ok(RunLock::acquire(dir)?)
}

/// Removes the log of an earlier start in `dir` that never wrote a checkpoint (it belongs to no
/// run); called by a fresh run once [`claim_new`] has found no checkpoint.
///
/// # Errors
/// [`RunError::Io`] naming the log.
pub fn remove_orphan_log(dir: &Path) -> Result<(), RunError> {
    let log = dir.join(LOG_FILE);
    match std::fs::remove_file(&log) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(RunError::io(log)(e)),
        _ => Ok(()),
    }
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
    std::fs::create_dir_all(dir).map_err(RunError::io(dir))?;
    let p = dir.join(CONFIG_FILE);
    std::fs::write(&p, toml).map_err(RunError::io(p))
}

/// Drops the lines of `log.jsonl` written after the checkpoint a run resumes from (updates
/// `> updates`, logged before an interruption and about to be redone), so the resumed log reads
/// like an uninterrupted one. A missing log is fine; the rewrite is atomic.
///
/// # Errors
/// [`RunError::Io`] naming the log.
pub fn truncate_log(path: &Path, updates: u64) -> Result<(), RunError> {
    truncate_jsonl(path, "update", updates).map_err(RunError::io(path))
}

/// Drops the lines of a JSON-lines log whose counter `key` is above `last` (written after the
/// checkpoint a run resumes from, about to be redone), so a resumed log reads like an
/// uninterrupted one; lines without the counter go too. A missing file is fine; the rewrite is
/// atomic ([`crate::atomic::write`]). Shared by the learners (`update`) and e-Divert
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
    let mut body = keep.join("\n");
    if !body.is_empty() {
        body.push('\n');
    }
    crate::atomic::write(path, body.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("agsc-run-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn the_default_directory_names_algo_campus_scenario_and_seed() {
        let paper = ScenarioOverrides::default();
        assert_eq!(
            default_dir("e-divert", "ncsu", &paper, 3),
            PathBuf::from("runs/e-divert-ncsu-s3")
        );
        let three = ScenarioOverrides {
            num_uav: Some(3),
            ..ScenarioOverrides::default()
        };
        assert_eq!(
            default_dir("hi-madrl", "purdue", &three, 0),
            PathBuf::from("runs/hi-madrl-purdue-u3-s0")
        );
    }

    #[test]
    fn a_new_run_never_takes_a_directory_that_holds_one() {
        let d = tmp("claim");
        {
            let _lock = claim_new(&d).unwrap();
            // Held: a second claim is refused while the first lives.
            assert!(matches!(claim_new(&d), Err(RunError::Locked(_))));
        }
        std::fs::write(d.join(CHECKPOINT_FILE), b"a run").unwrap();
        std::fs::write(d.join(LOG_FILE), b"{}\n").unwrap();
        let e = claim_new(&d).unwrap_err().to_string();
        assert!(
            e.contains("already holds a run") && e.contains("--resume"),
            "{e}"
        );
        assert_eq!(std::fs::read(d.join(CHECKPOINT_FILE)).unwrap(), b"a run");
        assert!(d.join(LOG_FILE).exists());
        // Resuming it is fine; an orphan log goes only when asked.
        drop(claim_existing(&d).unwrap());
        remove_orphan_log(&d).unwrap();
        assert!(!d.join(LOG_FILE).exists());
        remove_orphan_log(&d).unwrap();
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn resuming_a_missing_directory_names_it_and_creates_nothing() {
        let d = tmp("missing");
        let e = claim_existing(&d).unwrap_err().to_string();
        assert!(
            e.contains(&d.display().to_string()) && e.contains("no such run directory"),
            "{e}"
        );
        assert!(!d.exists());
    }
}
