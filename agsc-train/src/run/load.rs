//! Loading a trained run: its configuration, the environment of its scenario (the campus data
//! parsed once) and the actors of one of its files, checked against each other.

use std::path::{Path, PathBuf};

use super::snapshot::{self, Which};
use super::{template_env, RunError};
use crate::learn::agent::{id_width, AgentKind, Learner};
use crate::learn::checkpoint::{self, CHECKPOINT_FILE};
use crate::learn::config::TrainConfig;
use crate::sim::Env;

/// A run's actors with the configuration and environment they belong to, ready for
/// evaluation or export. Everything a command needs of a run is here, so it reads the run's
/// files and parses its campus data once.
pub struct TrainedRun {
    /// The run directory, as given to [`load()`].
    pub dir: PathBuf,
    /// The file the actors came from.
    pub path: PathBuf,
    /// The run's configuration.
    pub cfg: TrainConfig,
    /// The environment of the run's scenario ([`template_env`] of `cfg`); clone it to step it.
    /// Its campus data ([`Env::campus`]) is shared with environments built on it by
    /// [`super::env_on`].
    pub env: Env,
    /// One agent per vehicle. Only `kind` and `actor` are meaningful when loaded from a
    /// policy file: critics and optimisers are freshly initialised and unused.
    pub agents: Vec<Learner>,
}

/// Loads the actors `which` of the run in `dir` and checks them against its scenario.
///
/// # Errors
/// A missing or corrupt file (naming it, and `--policy checkpoint` for runs without policy
/// files), or networks that do not fit the scenario.
pub fn load(dir: &Path, which: Which) -> Result<TrainedRun, RunError> {
    let path = dir.join(which.file_name());
    if which != Which::Checkpoint && !path.exists() && dir.join(CHECKPOINT_FILE).exists() {
        return Err(RunError::Mismatch(format!(
            "{}: no such file (the run has not written it yet, or predates policy files or \
             validation); use --policy checkpoint for the actors of its checkpoint",
            path.display()
        )));
    }
    let (cfg, env, agents) = match which {
        Which::Checkpoint => {
            let (cfg, state) = checkpoint::read(&path)?;
            let env = template_env(&cfg)?;
            (cfg, env, state.agents)
        }
        Which::Best | Which::Validated | Which::Final => {
            let (cfg, snap) = snapshot::read(&path)?;
            let env = template_env(&cfg)?;
            let sc = env.scenario();
            let mut agents = Vec::with_capacity(snap.actors.len());
            for (k, a) in snap.actors.into_iter().enumerate() {
                let width = env.obs_dim() + id_width(&cfg, sc, a.kind);
                let mut agent = Learner::new(&cfg, k, a.kind, width, sc.ugv_actions)?;
                if agent.actor.num_params() != a.actor.num_params() {
                    return Err(RunError::Mismatch(format!(
                        "{}: actor {k} has {} parameters, the configuration gives {}",
                        path.display(),
                        a.actor.num_params(),
                        agent.actor.num_params()
                    )));
                }
                agent.actor = a.actor;
                agents.push(agent);
            }
            (cfg, env, agents)
        }
    };
    let sc = env.scenario();
    let kinds_fit = agents.iter().enumerate().all(|(k, a)| {
        a.kind
            == if k < sc.num_uav {
                AgentKind::Uav
            } else {
                AgentKind::Ugv
            }
    });
    if agents.len() != sc.num_agents()
        || !kinds_fit
        || agents
            .iter()
            .any(|a| a.actor.d != env.obs_dim() + id_width(&cfg, sc, a.kind))
    {
        return Err(RunError::Mismatch(format!(
            "{}: networks do not fit the {} scenario",
            path.display(),
            sc.campus.name()
        )));
    }
    if let Some((k, i)) = agents.iter().enumerate().find_map(|(k, a)| {
        a.actor
            .params
            .iter()
            .position(|v| !v.is_finite())
            .map(|i| (k, i))
    }) {
        return Err(RunError::Mismatch(format!(
            "{}: actor {k} has a non-finite weight (parameter {i}): the run diverged; \
             refusing to evaluate or export it",
            path.display()
        )));
    }
    Ok(TrainedRun {
        dir: dir.to_path_buf(),
        path,
        cfg,
        env,
        agents,
    })
}
