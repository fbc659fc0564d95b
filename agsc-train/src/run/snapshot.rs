//! Policy snapshots (`best-policy.bin`, `validated-policy.bin`, `final-policy.bin`): the actors of a run without
//! critics, optimiser states or rollout state, small enough to keep beside results (≈ 1.1 MB
//! for 2 UAVs + 2 UGVs at width 150, against ≈ 18 MB for a resumable checkpoint). Which file
//! holds which actors, and when it is written, is the table of [`crate::run`]; [`Which`] picks
//! one of them.
//!
//! `agsc eval` and `agsc export` take `--policy final|validated|best|checkpoint`; without it
//! they take [`Which::preferred`]: `validated` (the actors that validated best during
//! training) when the run has them, else `final` (the actors after the last update, the
//! paper's protocol). The best-episode selection of the reference rewards one lucky stochastic
//! episode; in our 1M runs the final actors evaluate as well or better (`RESULTS.md`).
//!
//! # File format
//! The checkpoint envelope (module [`checkpoint`]) with magic `b"AGSCPLCY"`:
//! header, FNV-1a-64 checksum, then a postcard [`Snapshot`] whose configuration is TOML.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::learn::agent::{AgentKind, Learner};
use crate::learn::checkpoint::{self, CheckpointError, CHECKPOINT_FILE};
use crate::learn::config::TrainConfig;
use crate::learn::lcf::LcfKind;
use crate::learn::mlp::MlpBank;

const MAGIC: &[u8; 8] = b"AGSCPLCY";
const VERSION: u32 = 1;

/// File name of the best-episode policy inside a run directory.
pub const BEST_POLICY_FILE: &str = "best-policy.bin";
/// File name of the best-validated policy inside a run directory.
pub const VALIDATED_POLICY_FILE: &str = "validated-policy.bin";
/// File name of the end-of-training policy inside a run directory.
pub const FINAL_POLICY_FILE: &str = "final-policy.bin";

/// Which actors of a run to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Which {
    /// `best-policy.bin`: the actors of the best training episode (the reference's best model).
    Best,
    /// `final-policy.bin`: the actors after the last update.
    Final,
    /// `validated-policy.bin`: the actors with the best validation score during training
    /// (`validate_every`, docs/algorithms.md §9).
    Validated,
    /// `checkpoint.bin`: the actors of the latest checkpoint (also of an unfinished run).
    Checkpoint,
}

impl Which {
    /// The actors `agsc eval` and `agsc export` use when `--policy` is not given: the validated
    /// ones if the run directory `dir` has them (on most runs they fly better than the final
    /// ones, out of sample: `RESULTS.md`), else the final ones.
    pub fn preferred(dir: &Path) -> Self {
        if dir.join(VALIDATED_POLICY_FILE).is_file() {
            Self::Validated
        } else {
            Self::Final
        }
    }

    /// The file this choice reads inside a run directory.
    pub fn file_name(self) -> &'static str {
        match self {
            Self::Best => BEST_POLICY_FILE,
            Self::Final => FINAL_POLICY_FILE,
            Self::Validated => VALIDATED_POLICY_FILE,
            Self::Checkpoint => CHECKPOINT_FILE,
        }
    }
}

/// One agent's actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorSnapshot {
    /// Vehicle type.
    pub kind: AgentKind,
    /// The actor network.
    pub actor: MlpBank,
    /// φ in degrees at snapshot time (CoPO / h-CoPO), for the record.
    pub phi_deg: Option<f64>,
    /// θ (χ) in degrees at snapshot time (h-CoPO), for the record.
    pub theta_deg: Option<f64>,
}

/// What a policy file holds besides the configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Transitions collected when the snapshot was taken.
    pub total_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Outer rounds finished.
    pub rounds: u64,
    /// Extrinsic return of the episode that triggered a best snapshot (`None` for the final
    /// and the validated policy).
    pub episode_return: Option<f64>,
    /// λ of that episode; for the validated policy its validation score, min(deterministic λ,
    /// mean sampled λ) (`None` for the final policy).
    pub episode_lambda: Option<f64>,
    /// Actors in agent order.
    pub actors: Vec<ActorSnapshot>,
}

impl Snapshot {
    /// The actors of `agents` at the given counters.
    pub fn of(
        agents: &[Learner],
        total_steps: u64,
        updates: u64,
        rounds: u64,
        episode_return: Option<f64>,
        episode_lambda: Option<f64>,
    ) -> Self {
        Self {
            total_steps,
            updates,
            rounds,
            episode_return,
            episode_lambda,
            actors: agents
                .iter()
                .map(|a| ActorSnapshot {
                    kind: a.kind,
                    actor: a.actor.clone(),
                    phi_deg: a.lcf.as_ref().map(|l| l.phi_deg()),
                    theta_deg: a
                        .lcf
                        .as_ref()
                        .filter(|l| matches!(l.kind, LcfKind::Hcopo { .. }))
                        .map(|l| l.theta_deg()),
                })
                .collect(),
        }
    }
}

#[derive(Serialize, Deserialize)]
struct Payload {
    config_toml: String,
    snapshot: Snapshot,
}

/// Writes a policy file atomically.
///
/// # Errors
/// [`CheckpointError::Io`] naming the file.
pub fn write(path: &Path, cfg: &TrainConfig, snapshot: &Snapshot) -> Result<(), CheckpointError> {
    let payload = checkpoint::encode(
        path,
        &Payload {
            config_toml: cfg.to_toml(),
            snapshot: snapshot.clone(),
        },
    )?;
    checkpoint::write_envelope(path, MAGIC, VERSION, &payload)
}

/// Reads a policy file written by [`write()`].
///
/// # Errors
/// [`CheckpointError::Io`] (e.g. missing file) or [`CheckpointError::Corrupt`], naming the file.
pub fn read(path: &Path) -> Result<(TrainConfig, Snapshot), CheckpointError> {
    let payload = checkpoint::read_envelope(path, MAGIC, VERSION, "agsc policy file")?;
    let p: Payload = checkpoint::decode(path, &payload)?;
    Ok((checkpoint::parse_config(path, &p.config_toml)?, p.snapshot))
}
