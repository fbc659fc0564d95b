//! Resumable checkpoints: everything a run needs to continue bit-identically (network weights,
//! Adam states, LCFs, value normalisers, the EOI classifier, every RNG position, counters,
//! coefficients and the current episode's actions per env), in one binary file.
//!
//! # File format
//! `b"AGSCCKPT"`, format version (u32 LE), payload length (u64 LE), FNV-1a-64 checksum of the
//! payload (u64 LE), then the payload (postcard-encoded [`TrainState`] and the run's
//! configuration as TOML). A checkpoint is written to a temporary file in the same directory,
//! fsynced and renamed over the old one, so a crash leaves either the old or the new file.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::agent::Agent;
use super::config::TrainConfig;
use super::eoi::Eoi;
use super::rollout::RngState;

const MAGIC: &[u8; 8] = b"AGSCCKPT";
const VERSION: u32 = 1;

/// File name of the checkpoint inside a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.bin";

/// Why a checkpoint cannot be written or read; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// An I/O error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The file is not a checkpoint, is truncated, or fails its checksum.
    #[error("{path}: corrupt checkpoint: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// One env's resumable progress: the seed of its last reset and the actions since.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvProgress {
    /// Reset seed.
    pub reset_seed: u64,
    /// Actions of the current episode: `(uav actions, ugv choices)` per step.
    pub actions: Vec<(Vec<[f64; 2]>, Vec<usize>)>,
}

/// Everything that evolves during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Transitions collected (over envs).
    pub total_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Episodes finished per env (outer rounds).
    pub rounds: u64,
    /// Current entropy coefficient.
    pub entropy_coef: f64,
    /// Current ω_in.
    pub eoi_coef: f64,
    /// Per-agent learners.
    pub agents: Vec<Agent>,
    /// EOI classifier.
    pub eoi: Option<Eoi>,
    /// Sampling stream per env.
    pub env_rngs: Vec<RngState>,
    /// Stream for shuffles (EOI, PPO and LCF permutations).
    pub update_rng: RngState,
    /// Per-env episode progress.
    pub envs: Vec<EnvProgress>,
    /// Best training-episode extrinsic return so far (best env of a round).
    pub best_return: f64,
    /// Best training-episode efficiency λ so far (any env).
    pub best_lambda: f64,
}

#[derive(Serialize, Deserialize)]
struct Payload {
    config_toml: String,
    state: TrainState,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Writes `state` and `cfg` to `path` atomically (temp file in the same directory, fsync,
/// rename).
///
/// # Errors
/// [`CheckpointError::Io`] naming the file.
pub fn write(path: &Path, cfg: &TrainConfig, state: &TrainState) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let payload = postcard::to_stdvec(&Payload {
        config_toml: cfg.to_toml(),
        state: state.clone(),
    })
    .map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("cannot encode: {e}"),
    })?;
    let mut bytes = Vec::with_capacity(payload.len() + 28);
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&VERSION.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&fnv1a(&payload).to_le_bytes());
    bytes.extend_from_slice(&payload);
    let dir = path.parent().unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".{}.tmp",
        path.file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("checkpoint")
    ));
    {
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Ok(d) = std::fs::File::open(dir) {
        // Persist the rename; not every platform supports fsync on a directory.
        let _ = d.sync_all();
    }
    Ok(())
}

/// Reads a checkpoint written by [`write()`].
///
/// # Errors
/// [`CheckpointError::Io`] (e.g. missing file) or [`CheckpointError::Corrupt`], naming the file.
pub fn read(path: &Path) -> Result<(TrainConfig, TrainState), CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |reason: String| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < 28 || &bytes[..8] != MAGIC {
        return Err(corrupt("not an agsc checkpoint (bad magic)".into()));
    }
    let u64_at = |a: usize| u64::from_le_bytes(bytes[a..a + 8].try_into().expect("8 bytes"));
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(corrupt(format!(
            "format version {version}, expected {VERSION}"
        )));
    }
    let len = u64_at(12) as usize;
    let sum = u64_at(20);
    let payload = &bytes[28..];
    if payload.len() != len {
        return Err(corrupt(format!(
            "payload is {} bytes, header says {len} (truncated?)",
            payload.len()
        )));
    }
    if fnv1a(payload) != sum {
        return Err(corrupt("checksum mismatch".into()));
    }
    let p: Payload =
        postcard::from_bytes(payload).map_err(|e| corrupt(format!("cannot decode: {e}")))?;
    let cfg: TrainConfig = toml::from_str(&p.config_toml)
        .map_err(|e| corrupt(format!("embedded configuration: {e}")))?;
    Ok((cfg, p.state))
}
