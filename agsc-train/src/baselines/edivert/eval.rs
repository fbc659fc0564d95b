//! `agsc eval --run DIR` on an e-Divert run directory: the same protocol and report as the
//! learners' ([`crate::learn::eval`]): one deterministic episode (UAV `sigmoid(μ)`, UGV masked
//! argmax; reset seed 0), replayable as an action file, plus N stochastic episodes (reset seed
//! `1 + i`, stream `i` of a generator keyed by the run's seed, never a training stream).

use std::path::{Path, PathBuf};

use dfdx::prelude::Cpu;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::config::EDivertConfig;
use super::nets::RecNet;
use super::policy::Kind;
use super::store::Store;
use super::trainer::{
    choose, forward_plain, kind_of, read_checkpoint, read_policy, template_env, EDivertError,
};
use crate::learn::agent::mix_seed;
use crate::learn::eval::EvalReport;
use crate::run::{RunError, Which};
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::{Env, StepError};
use agsc_core::metrics::Metrics;

/// The episodes of one evaluation ([`Actors::episodes`]).
#[derive(Debug, Clone)]
pub struct EpisodeSet {
    /// The deterministic episode's actions.
    pub actions: ActionFile,
    /// Its metrics.
    pub deterministic: Metrics,
    /// Its per-agent extrinsic returns.
    pub returns: Vec<f64>,
    /// Metrics of every stochastic episode, in order.
    pub stochastic: Vec<Metrics>,
}

/// A run's actors, ready to act.
pub struct Actors {
    /// The file they came from.
    pub path: PathBuf,
    /// The run's configuration.
    pub cfg: EDivertConfig,
    /// Vehicle type and actor per agent.
    pub actors: Vec<(Kind, RecNet)>,
    dev: Cpu,
}

/// Loads the actors `which` of the e-Divert run in `dir` and checks them against its scenario.
///
/// # Errors
/// A missing or corrupt file (naming it), or actors that do not fit the scenario.
pub fn load(dir: &Path, which: Which) -> Result<Actors, EDivertError> {
    let path = dir.join(which.file_name());
    if which == Which::Validated {
        return Err(RunError::Mismatch(format!(
            "{}: e-Divert runs are not validated during training; use --policy final, best or \
             checkpoint",
            dir.display()
        ))
        .into());
    }
    if which != Which::Checkpoint
        && !path.exists()
        && dir.join(Which::Checkpoint.file_name()).exists()
    {
        return Err(RunError::Mismatch(format!(
            "{}: no such file (the run has not written it yet); use --policy checkpoint for the \
             actors of its checkpoint",
            path.display()
        ))
        .into());
    }
    let dev = Cpu::default();
    let (cfg, data) = match which {
        Which::Checkpoint => {
            let (cfg, st) = read_checkpoint(&path)?;
            let a = st.learners.into_iter().map(|l| (l.kind, l.actor)).collect();
            (cfg, a)
        }
        Which::Best | Which::Validated | Which::Final => {
            let (cfg, snap) = read_policy(&path)?;
            (cfg, snap.actors)
        }
    };
    let env = template_env(&cfg)?;
    let bad =
        |m: String| EDivertError::from(RunError::Mismatch(format!("{}: {m}", path.display())));
    if data.len() != env.scenario().num_agents() {
        return Err(bad(format!(
            "{} actors for {} vehicles",
            data.len(),
            env.scenario().num_agents()
        )));
    }
    let mut actors = Vec::with_capacity(data.len());
    for (k, (kind, d)) in data.into_iter().enumerate() {
        let want_out = match kind {
            Kind::Uav => 4,
            Kind::Ugv => env.scenario().ugv_actions,
        };
        if kind != kind_of(&env, k) || d.shape.frame != env.obs_dim() || d.shape.out != want_out {
            return Err(bad(format!("actor {k} does not fit the scenario")));
        }
        actors.push((
            kind,
            d.build(&dev).map_err(|e| bad(format!("actor {k}: {e}")))?,
        ));
    }
    Ok(Actors {
        path,
        cfg,
        actors,
        dev,
    })
}

impl Actors {
    /// Plays one episode from a reset with `seed`; stochastic if `rng` is given. Returns the
    /// actions.
    ///
    /// # Errors
    /// A refused action (policy actions respect the masks, so only on a broken scenario).
    pub fn episode(
        &self,
        env: &mut Env,
        seed: u64,
        mut rng: Option<&mut ChaCha8Rng>,
    ) -> Result<ActionFile, StepError> {
        env.reset(seed);
        let sc = *env.scenario();
        let h = self.cfg.history;
        let kinds: Vec<Kind> = self.actors.iter().map(|a| a.0).collect();
        let mut store = Store::new(env, 1, 1.0, 1.0);
        store.begin(0, seed, env);
        let mut rows = Vec::with_capacity(sc.num_slots);
        loop {
            let outs: Vec<Vec<f32>> = self
                .actors
                .iter()
                .enumerate()
                .map(|(k, (_, net))| {
                    let mut win = vec![Vec::with_capacity(env.obs_dim()); h];
                    store.window_into(0, env.t(), Some(k), &mut win);
                    forward_plain(&self.dev, net, win, 1)
                })
                .collect();
            let row: ActionRow = choose(
                &kinds,
                &outs,
                0,
                env.masks(),
                sc.ugv_actions,
                rng.as_deref_mut(),
            );
            let done = env.step(&row.uav, &row.ugv)?;
            store.record(0, &row, env);
            rows.push(row);
            if done {
                break;
            }
        }
        Ok(ActionFile {
            num_uav: sc.num_uav,
            num_ugv: sc.num_ugv,
            rows,
        })
    }

    /// The deterministic episode (reset seed 0) and `n` stochastic ones (episode `i` from reset
    /// seed `i + 1` on stream `i` of the evaluation RNG, as the learners' `agsc eval`).
    ///
    /// # Errors
    /// As [`Self::episode`].
    pub fn episodes(&self, template: &Env, n: usize) -> Result<EpisodeSet, StepError> {
        let mut env = template.clone();
        let actions = self.episode(&mut env, 0, None)?;
        let deterministic = env.metrics();
        let returns = env.returns().to_vec();
        let mut stochastic = Vec::with_capacity(n);
        for ep in 0..n {
            let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(self.cfg.seed, 2022));
            rng.set_stream(ep as u64);
            self.episode(&mut env, ep as u64 + 1, Some(&mut rng))?;
            stochastic.push(env.metrics());
        }
        Ok(EpisodeSet {
            actions,
            deterministic,
            returns,
            stochastic,
        })
    }

    /// The deterministic episode plus `n` stochastic ones ([`Self::episodes`]) as the report
    /// `agsc eval` prints.
    ///
    /// # Errors
    /// As [`Self::episode`].
    pub fn evaluate(
        &self,
        template: &Env,
        n: usize,
    ) -> Result<(EvalReport, ActionFile), StepError> {
        let set = self.episodes(template, n)?;
        let m = set.deterministic;
        let returns = set.returns;
        let lambdas: Vec<f64> = set.stochastic.iter().map(|s| s.lambda).collect();
        let file = set.actions;
        let mean = lambdas.iter().sum::<f64>() / n.max(1) as f64;
        let var = lambdas.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
        Ok((
            EvalReport {
                campus: template.scenario().campus.name(),
                sample_seed: None,
                psi: m.psi,
                sigma: m.sigma,
                xi: m.xi,
                kappa: m.kappa,
                lambda: m.lambda,
                returns,
                episodes: n,
                lambda_mean: (n > 0).then_some(mean),
                lambda_std: (n > 1).then_some(var.sqrt()),
                uniform_heading_slots: None,
            },
            file,
        ))
    }
}

/// Runs `agsc eval --run DIR` on an e-Divert run: loads the actors `which`, evaluates, and
/// optionally writes the deterministic episode as an action file (atomically).
///
/// # Errors
/// A missing or corrupt policy file or checkpoint (naming it), or an unwritable action file.
pub fn eval_run_dir(
    dir: &Path,
    which: Which,
    episodes: usize,
    save_actions: Option<&Path>,
) -> Result<EvalReport, EDivertError> {
    let actors = load(dir, which)?;
    let env = template_env(&actors.cfg)?;
    let (report, file) = actors.evaluate(&env, episodes)?;
    if let Some(p) = save_actions {
        crate::sim::replay::save_action_file(p, &file).map_err(RunError::io(p))?;
    }
    Ok(report)
}
