//! The configuration of an e-Divert run ([`EDivertConfig`]): its own keys, with the published
//! values as defaults. A TOML file may set any subset; a key that is not e-Divert's — in
//! particular a PPO learner's (`k_epochs`, `clip`, …) — is refused with the file and the key
//! named.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The value of the `algo` key of an e-Divert configuration.
pub const ALGO_NAME: &str = "e-divert";

/// Every knob of an e-Divert run. Defaults are the published ones (Liu et al., TMC 2021, and the
/// MADDPG code it forks) where those exist; the others are marked as our choice and explained in
/// docs/baselines.md.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EDivertConfig {
    /// Always `"e-divert"` (what marks a run directory as e-Divert's).
    pub algo: String,
    /// Campus dataset, `"purdue"` or `"ncsu"`. Default `"purdue"`.
    pub campus: String,
    /// Master seed of every stream (initialisation, workers, replay sampling). Default 0.
    pub seed: u64,
    /// Transition budget (joint environment steps over all workers). Default 1,000,000.
    pub steps: u64,
    /// Actor workers (Ape-X), each with its own environment and random stream. Default 5.
    pub workers: usize,
    /// Steps each worker takes between two parameter syncs (one round); a round adds
    /// `workers · worker_steps` transitions. Our choice: 20 (100 transitions per round, the
    /// update interval of the MADDPG code).
    pub worker_steps: usize,
    /// Learner updates (one minibatch per agent each) per round. Default 1.
    pub updates_per_round: usize,
    /// Minibatch per agent. Default 32.
    pub batch: usize,
    /// Adam learning rate of actors and critics. Default 5e-4.
    pub lr: f32,
    /// Per-tensor gradient norm clip (`clip_by_norm`). Default 0.5.
    pub grad_clip: f64,
    /// Soft target update rate τ. Default 0.01.
    pub tau: f32,
    /// Discount γ. Default 0.99 (the paper's setting).
    pub gamma: f64,
    /// n of the n-step returns. Default 5.
    pub n_step: usize,
    /// Replay capacity per agent (transitions). Default 200,000.
    pub buffer: usize,
    /// Priority exponent α. Default 0.5.
    pub per_alpha: f64,
    /// Priority offset ε in `(|δ| + ε)^α`. Our choice: 1e-6.
    pub per_eps: f64,
    /// Importance-sampling exponent β on the critic loss (0 turns the weights off). Our choice:
    /// 0.4 (Ape-X).
    pub per_beta: f64,
    /// Transitions stored before the first update. Default 3200 (batch · episode length, as the
    /// MADDPG code).
    pub learning_starts: u64,
    /// Observations the LSTM reads (the current one and the ones before). Default 3.
    pub history: usize,
    /// Encoder width (one Dense + ReLU layer per frame). Our choice: 64.
    pub encoder_width: usize,
    /// LSTM units. Default 64.
    pub lstm_units: usize,
    /// Width of the two hidden head layers. Default 600.
    pub hidden: usize,
    /// Weight of the actor-output regulariser `mean(flat²)` (MADDPG code: 1e-3).
    pub actor_reg: f32,
    /// Write a checkpoint every this many rounds (and at the end). Default 1000.
    pub checkpoint_every: u64,
    /// Worker threads (0 = all cores). Default 0.
    pub threads: usize,
    /// Scenario overrides (the `[scenario]` table, as the learners': numbers of UAVs / UGVs,
    /// subchannels, UAV height, SINR threshold, neighbour range). Default: none. Kept last: TOML
    /// writes tables after plain values.
    pub scenario: crate::scenario::ScenarioOverrides,
}

impl Default for EDivertConfig {
    fn default() -> Self {
        EDivertConfig {
            algo: ALGO_NAME.into(),
            campus: "purdue".into(),
            seed: 0,
            steps: 1_000_000,
            workers: 5,
            worker_steps: 20,
            updates_per_round: 1,
            batch: 32,
            lr: 5e-4,
            grad_clip: 0.5,
            tau: 0.01,
            gamma: 0.99,
            n_step: 5,
            buffer: 200_000,
            per_alpha: 0.5,
            per_eps: 1e-6,
            per_beta: 0.4,
            learning_starts: 3200,
            history: 3,
            encoder_width: 64,
            lstm_units: 64,
            hidden: 600,
            actor_reg: 1e-3,
            checkpoint_every: 1000,
            threads: 0,
            scenario: Default::default(),
        }
    }
}

/// A configuration that cannot be read or is out of range; every variant names its source.
#[derive(Debug, thiserror::Error)]
pub enum EDivertConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not TOML, or a value of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message (line, column, key).
        message: String,
    },
    /// A key that e-Divert does not have.
    #[error("{path}: key `{key}` does not apply to e-divert{hint}")]
    ForeignKey {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// Where the key belongs, if it is a learner's.
        hint: String,
    },
    /// The file names another algorithm.
    #[error("{path}: algo = \"{found}\", expected \"e-divert\"")]
    WrongAlgo {
        /// The file.
        path: PathBuf,
        /// The algorithm named.
        found: String,
    },
    /// A value out of range.
    #[error("invalid e-divert configuration: {0}")]
    Invalid(String),
}

impl EDivertConfig {
    /// The keys of the configuration.
    pub fn keys() -> Vec<String> {
        toml_keys(&EDivertConfig::default().to_toml())
    }

    /// Reads a TOML file (any subset of the keys).
    ///
    /// # Errors
    /// An unreadable file, bad TOML, a key that is not e-Divert's (naming whether it is a
    /// PPO learner's), `algo` other than `"e-divert"`, or a value out of range.
    pub fn from_toml_file(path: &Path) -> Result<Self, EDivertConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| EDivertConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// [`Self::from_toml_file`] on text read from `path`.
    ///
    /// # Errors
    /// As [`Self::from_toml_file`].
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, EDivertConfigError> {
        let parse = |e: toml::de::Error| EDivertConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let table: toml::Table = toml::from_str(text).map_err(parse)?;
        let mine = Self::keys();
        let learner = toml_keys(&crate::learn::config::TrainConfig::default().to_toml());
        for key in table.keys() {
            if !mine.contains(key) {
                let hint = if learner.contains(key) {
                    " (it is a key of the PPO learners: ippo, mappo, hi-madrl, …)".to_string()
                } else {
                    format!("; its keys are {}", mine.join(", "))
                };
                return Err(EDivertConfigError::ForeignKey {
                    path: path.to_path_buf(),
                    key: key.clone(),
                    hint,
                });
            }
        }
        let cfg: EDivertConfig = toml::from_str(text).map_err(parse)?;
        if cfg.algo != ALGO_NAME {
            return Err(EDivertConfigError::WrongAlgo {
                path: path.to_path_buf(),
                found: cfg.algo,
            });
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration as TOML (a run directory's `config.toml`).
    pub fn to_toml(&self) -> String {
        // Plain scalars and strings, then the `[scenario]` table of optional numbers:
        // serialisation cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// The campus.
    ///
    /// # Errors
    /// [`EDivertConfigError::Invalid`] for an unknown name.
    pub fn campus(&self) -> Result<agsc_core::Campus, EDivertConfigError> {
        agsc_core::Campus::from_name(&self.campus).ok_or_else(|| {
            EDivertConfigError::Invalid(format!(
                "campus `{}` (expected purdue or ncsu)",
                self.campus
            ))
        })
    }

    /// Transitions per round.
    pub fn round_transitions(&self) -> u64 {
        (self.workers * self.worker_steps) as u64
    }

    /// Rounds the budget buys: `ceil(steps / round_transitions)`.
    pub fn total_rounds(&self) -> u64 {
        self.steps.div_ceil(self.round_transitions().max(1))
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`EDivertConfigError::Invalid`] naming the key.
    pub fn validate(&self) -> Result<(), EDivertConfigError> {
        let bad = |m: String| Err(EDivertConfigError::Invalid(m));
        if self.algo != ALGO_NAME {
            return bad(format!("algo = \"{}\", expected \"e-divert\"", self.algo));
        }
        self.campus()?;
        let mut sc = agsc_core::Scenario::reference(self.campus()?);
        self.scenario
            .apply(&mut sc)
            .map_err(|e| EDivertConfigError::Invalid(format!("[scenario] {e}")))?;
        for (k, v) in [
            ("workers", self.workers),
            ("worker_steps", self.worker_steps),
            ("batch", self.batch),
            ("n_step", self.n_step),
            ("buffer", self.buffer),
            ("history", self.history),
            ("encoder_width", self.encoder_width),
            ("lstm_units", self.lstm_units),
            ("hidden", self.hidden),
        ] {
            if v == 0 {
                return bad(format!("{k} must be at least 1"));
            }
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every must be at least 1".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad(format!("lr ({}) must be positive", self.lr));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return bad(format!("tau ({}) must be in (0, 1]", self.tau));
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad(format!("gamma ({}) must be in (0, 1]", self.gamma));
        }
        if !(self.per_alpha >= 0.0 && self.per_alpha.is_finite()) {
            return bad(format!("per_alpha ({}) must be ≥ 0", self.per_alpha));
        }
        if !(self.per_eps > 0.0 && self.per_eps.is_finite()) {
            return bad(format!("per_eps ({}) must be positive", self.per_eps));
        }
        if !(0.0..=1.0).contains(&self.per_beta) {
            return bad(format!("per_beta ({}) must be in [0, 1]", self.per_beta));
        }
        if !(self.grad_clip >= 0.0 && self.grad_clip.is_finite()) {
            return bad(format!(
                "grad_clip ({}) must be ≥ 0 (0 = off)",
                self.grad_clip
            ));
        }
        if !(self.actor_reg >= 0.0 && self.actor_reg.is_finite()) {
            return bad(format!("actor_reg ({}) must be ≥ 0", self.actor_reg));
        }
        if (self.batch as u64) > self.learning_starts.max(1) {
            return bad(format!(
                "learning_starts ({}) must be at least batch ({})",
                self.learning_starts, self.batch
            ));
        }
        if self.learning_starts > self.buffer as u64 {
            return bad(format!(
                "learning_starts ({}) exceeds the buffer ({})",
                self.learning_starts, self.buffer
            ));
        }
        Ok(())
    }
}

/// The top-level keys of a TOML document (empty if it does not parse).
fn toml_keys(text: &str) -> Vec<String> {
    toml::from_str::<toml::Table>(text)
        .map(|t| t.keys().cloned().collect())
        .unwrap_or_default()
}

/// The `algo` key of the TOML file at `path`, if the file exists and has one.
///
/// # Errors
/// An unreadable (but existing) file, or bad TOML.
pub fn algo_of_file(path: &Path) -> Result<Option<String>, EDivertConfigError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(EDivertConfigError::Io {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    let table: toml::Table = toml::from_str(&text).map_err(|e| EDivertConfigError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(table
        .get("algo")
        .and_then(|v| v.as_str())
        .map(str::to_string))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_and_foreign_keys_are_named() {
        let d = EDivertConfig::default();
        d.validate().unwrap();
        assert_eq!(d.total_rounds(), 10_000);
        let p = Path::new("ed.toml");
        assert_eq!(EDivertConfig::from_toml_str(&d.to_toml(), p).unwrap(), d);
        let c = EDivertConfig::from_toml_str("batch = 64\nworkers = 2\n", p).unwrap();
        assert_eq!((c.batch, c.workers, c.n_step), (64, 2, 5));
        let e = EDivertConfig::from_toml_str("k_epochs = 4\n", p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("ed.toml") && e.contains("k_epochs") && e.contains("PPO learners"),
            "{e}"
        );
        let e = EDivertConfig::from_toml_str("tua = 0.1\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tua") && e.contains("tau"), "{e}");
        let e = EDivertConfig::from_toml_str("algo = \"ippo\"\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ippo") && e.contains("e-divert"), "{e}");
        let e = EDivertConfig::from_toml_str("tau = 2.0\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tau"), "{e}");
        let e = EDivertConfig::from_toml_str("batch = \"big\"\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("ed.toml") && e.contains("batch"), "{e}");
        assert!(EDivertConfig::from_toml_str("batch = 0\n", p).is_err());
        assert!(EDivertConfig::from_toml_str("campus = \"mars\"\n", p).is_err());
    }
}
