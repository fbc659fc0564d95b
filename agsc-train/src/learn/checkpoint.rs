//! Resumable checkpoints: everything a run needs to continue bit-identically (network weights,
//! Adam states, LCFs, value normalisers, the EOI classifier, every RNG position, counters,
//! coefficients and the current episode's actions per env), in one binary file.
//!
//! # File format
//! `b"AGSCCKPT"`, format version (u32 LE), payload length (u64 LE), FNV-1a-64 checksum of the
//! payload (u64 LE), then the payload (postcard-encoded [`TrainState`] and the run's
//! configuration as TOML). A checkpoint is written to a temporary file in the same directory,
//! fsynced and renamed over the old one, so a crash leaves either the old or the new file.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::agent::Learner;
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
    #[error("{}: corrupt {}: {reason}", .path.display(), file_kind(.path))]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// What a file read by this module is, for messages: the run's checkpoint or a policy file
/// (`best-policy.bin`, `final-policy.bin`), which share the envelope format.
fn file_kind(path: &Path) -> &'static str {
    if path.file_name().and_then(|n| n.to_str()) == Some(CHECKPOINT_FILE) {
        "checkpoint"
    } else {
        "policy file"
    }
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
    pub agents: Vec<Learner>,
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

/// FNV-1a-64 of `bytes` (the checkpoint checksum).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// FNV-1a-64 of the postcard encoding of `state`: every weight, optimiser moment, LCF, RNG
/// position and counter of a run in one number (two runs with equal digests continue
/// identically).
pub fn digest(state: &TrainState) -> u64 {
    // Encoding plain data into a Vec cannot fail.
    fnv1a(&postcard::to_allocvec(state).expect("postcard encoding of a TrainState"))
}

/// Writes `state` and `cfg` to `path` atomically (temp file in the same directory, fsync,
/// rename).
///
/// # Errors
/// [`CheckpointError::Io`] naming the file.
pub fn write(path: &Path, cfg: &TrainConfig, state: &TrainState) -> Result<(), CheckpointError> {
    let payload = encode(
        path,
        &Payload {
            config_toml: cfg.to_toml(),
            state: state.clone(),
        },
    )?;
    write_envelope(path, MAGIC, VERSION, &payload)
}

/// Reads a checkpoint written by [`write()`].
///
/// # Errors
/// [`CheckpointError::Io`] (e.g. missing file) or [`CheckpointError::Corrupt`], naming the file.
pub fn read(path: &Path) -> Result<(TrainConfig, TrainState), CheckpointError> {
    let payload = read_envelope(path, MAGIC, VERSION, "agsc checkpoint")?;
    let p: Payload = decode(path, &payload)?;
    Ok((parse_config(path, &p.config_toml)?, p.state))
}

/// postcard-encodes `value` (an error names `path`).
pub(crate) fn encode<T: Serialize>(path: &Path, value: &T) -> Result<Vec<u8>, CheckpointError> {
    postcard::to_stdvec(value).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("cannot encode: {e}"),
    })
}

/// postcard-decodes a payload read from `path`.
pub(crate) fn decode<'a, T: Deserialize<'a>>(
    path: &Path,
    payload: &'a [u8],
) -> Result<T, CheckpointError> {
    postcard::from_bytes(payload).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("cannot decode: {e}"),
    })
}

/// Parses the configuration embedded in a file read from `path` (a stored configuration:
/// [`TrainConfig::from_stored_toml`]).
pub(crate) fn parse_config(path: &Path, toml_text: &str) -> Result<TrainConfig, CheckpointError> {
    TrainConfig::from_stored_toml(toml_text).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason: format!("embedded configuration: {e}"),
    })
}

/// Writes `magic`, `version`, the payload length, its FNV-1a-64 and the payload to `path`
/// atomically: a temporary file in the same directory, fsynced, renamed over `path`.
pub(crate) fn write_envelope(
    path: &Path,
    magic: &[u8; 8],
    version: u32,
    payload: &[u8],
) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = Vec::with_capacity(payload.len() + 28);
    bytes.extend_from_slice(magic);
    bytes.extend_from_slice(&version.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&fnv1a(payload).to_le_bytes());
    bytes.extend_from_slice(payload);
    crate::atomic::write(path, &bytes).map_err(io)
}

/// Reads a file written by [`write_envelope`] and returns its verified payload. `what` names
/// the expected kind of file in the bad-magic error.
pub(crate) fn read_envelope(
    path: &Path,
    magic: &[u8; 8],
    version: u32,
    what: &str,
) -> Result<Vec<u8>, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |reason: String| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < 28 || &bytes[..8] != magic {
        return Err(corrupt(format!("not an {what} (bad magic)")));
    }
    let u64_at = |a: usize| u64::from_le_bytes(bytes[a..a + 8].try_into().expect("8 bytes"));
    let found = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if found != version {
        return Err(corrupt(format!(
            "format version {found}, expected {version}"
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
    Ok(payload.to_vec())
}
