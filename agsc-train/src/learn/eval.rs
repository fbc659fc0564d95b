//! Evaluation of a trained run (docs/algorithms.md §9): one deterministic episode (Beta mean,
//! masked argmax; §4 eval mode) whose actions can be saved as an action file that
//! `agsc replay` reproduces exactly, plus N stochastic episodes (§4 run mode) on a separate
//! RNG stream (decision on §11.A.7: evaluation never touches the training streams).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::agent::{mix_seed, Agent};
use super::rollout::{actor_outputs, choose, EnvActions};
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::{Env, StepError};
use agsc_infer::ActionRule;

/// What `agsc eval --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Campus name.
    pub campus: &'static str,
    /// The headline episode's sample seed (`agsc eval --sample-seed`); null: deterministic.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sample_seed: Option<u64>,
    /// ψ of the headline episode (the deterministic one unless `sample_seed`).
    pub psi: f64,
    /// σ.
    pub sigma: f64,
    /// ξ.
    pub xi: f64,
    /// κ.
    pub kappa: f64,
    /// λ.
    pub lambda: f64,
    /// Per-agent extrinsic returns of the deterministic episode.
    pub returns: Vec<f64>,
    /// Number of stochastic episodes.
    pub episodes: usize,
    /// Mean λ over the stochastic episodes (null if none).
    pub lambda_mean: Option<f64>,
    /// Unbiased standard deviation of λ over the stochastic episodes (null if fewer than 2).
    pub lambda_std: Option<f64>,
}

/// Runs one episode from a reset with `seed`; stochastic if `rng` is given. Returns the actions.
///
/// # Errors
/// A refused action (cannot happen for policy actions, which respect the masks).
pub fn episode(
    agents: &[Agent],
    env: &mut Env,
    seed: u64,
    mut rng: Option<&mut ChaCha8Rng>,
) -> Result<ActionFile, StepError> {
    env.reset(seed);
    let sc = *env.scenario();
    let mut rows = Vec::with_capacity(sc.num_slots);
    let mut a = EnvActions::default();
    loop {
        let ys = actor_outputs(agents, std::slice::from_ref(env));
        choose(agents, &ys, env, 0, rng.as_deref_mut(), &mut a);
        rows.push(ActionRow {
            uav: a.uav.clone(),
            ugv: a.ugv.clone(),
        });
        if env.step(&a.uav, &a.ugv)? {
            break;
        }
    }
    Ok(ActionFile {
        num_uav: sc.num_uav,
        num_ugv: sc.num_ugv,
        rows,
    })
}

/// Most stochastic episodes one evaluation runs (about 1.5 h of episodes on one core).
pub const MAX_EVAL_EPISODES: usize = 100_000;

/// The deterministic episode plus `n` stochastic ones (seeded from `seed`).
///
/// # Errors
/// [`TrainError::Config`](super::train::TrainError::Config) for `n` above [`MAX_EVAL_EPISODES`] (checked before anything is
/// allocated), or a refused step as in [`episode`].
pub fn evaluate(
    agents: &[Agent],
    template: &Env,
    n: usize,
    seed: u64,
) -> Result<(EvalReport, ActionFile), super::train::TrainError> {
    check_episodes(n)?;
    let mut env = template.clone();
    let file = episode(agents, &mut env, 0, None)?;
    let m = env.metrics();
    let returns = env.returns().to_vec();
    // Grows with the episodes actually run; `n` only bounds it.
    let mut lambdas = Vec::new();
    for ep in 0..n {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, 2022));
        rng.set_stream(ep as u64);
        episode(agents, &mut env, ep as u64 + 1, Some(&mut rng))?;
        lambdas.push(env.metrics().lambda);
    }
    let (lambda_mean, lambda_std) = mean_std(&lambdas);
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
            lambda_mean,
            lambda_std,
        },
        file,
    ))
}

/// Runs `agsc eval` on a run directory: loads the actors `which` (module
/// [`policy`](super::policy)), evaluates, and optionally writes the deterministic episode as an
/// action file.
///
/// # Errors
/// A missing or corrupt policy file or checkpoint (naming the file), or an unwritable action
/// file.
pub fn eval_run_dir(
    dir: &std::path::Path,
    which: super::policy::Which,
    episodes: usize,
    save_actions: Option<&std::path::Path>,
) -> Result<EvalReport, super::train::TrainError> {
    eval_run_dir_with(dir, which, episodes, save_actions, &Default::default())
}

/// [`eval_run_dir`] in a scenario changed by `overrides` on top of the run's own (e.g. another
/// SINR threshold or UAV height). The numbers of UAVs and UGVs must stay those the run was
/// trained for: they fix the observation size.
///
/// # Errors
/// As [`eval_run_dir`], or [`TrainError::Mismatch`](super::train::TrainError::Mismatch) when
/// the overrides change the vehicle counts.
pub fn eval_run_dir_with(
    dir: &std::path::Path,
    which: super::policy::Which,
    episodes: usize,
    save_actions: Option<&std::path::Path>,
    overrides: &crate::scenario::ScenarioOverrides,
) -> Result<EvalReport, super::train::TrainError> {
    use super::train::TrainError;
    let run = super::policy::load(dir, which)?;
    let trained = run.cfg.scenario()?;
    let mut cfg = run.cfg.clone();
    cfg.scenario = cfg.scenario.merged(overrides);
    let sc = cfg.scenario()?;
    if (sc.num_uav, sc.num_ugv) != (trained.num_uav, trained.num_ugv) {
        return Err(TrainError::Mismatch(format!(
            "{}: the policy was trained for {} UAVs and {} UGVs; --num-uav / --num-ugv cannot change that",
            dir.display(),
            trained.num_uav,
            trained.num_ugv
        )));
    }
    let env = super::train::template_env(&cfg)?;
    let (report, file) = evaluate(&run.agents, &env, episodes, run.cfg.seed)?;
    if let Some(p) = save_actions {
        write_actions(p, &file)?;
    }
    Ok(report)
}

/// Which implementation flies the actors in `agsc eval`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Runtime {
    /// The trainer's networks; stochastic episodes drawn with the trainer's samplers.
    Trainer,
    /// The onboard runtime (`agsc-infer`) on f32 policy blobs, as `agsc export --format f32`;
    /// stochastic episodes drawn by the onboard sampler with seeds 0, 1, … (what the vehicles
    /// fly with `--sample-seed`).
    F32,
    /// The onboard runtime on int8 policy blobs, as `agsc export --format int8`.
    Int8,
}

/// The episodes the vehicles fly, flown by the onboard runtime on the blobs `agsc export` would
/// write for the actors `which` of the run in `dir` ([`crate::onboard::evaluate`]): the
/// deterministic episode, and `episodes` sampled ones with seeds `0..episodes` — episode `s` is
/// what the vehicles fly with `--sample-seed s`. The report's headline episode (ψ … λ, returns,
/// the actions written to `save_actions`) is the deterministic one, or with `sample_seed` the
/// episode sampled with that seed.
///
/// # Errors
/// As [`eval_run_dir`], or an export failure.
pub fn eval_onboard(
    dir: &std::path::Path,
    which: super::policy::Which,
    precision: agsc_core::blob::Precision,
    episodes: usize,
    sample_seed: Option<u64>,
    save_actions: Option<&std::path::Path>,
) -> Result<EvalReport, super::train::TrainError> {
    use super::train::TrainError;
    check_episodes(episodes)?;
    let blobs = crate::export::export_run(dir, which, None, precision)?;
    let run = super::policy::load(dir, which)?;
    let mut env = super::train::template_env(&run.cfg)?;
    let bytes: Vec<Vec<u8>> = blobs.into_iter().map(|b| b.bytes).collect();
    let mismatch = |e| TrainError::Mismatch(format!("{}: {e}", run.path.display()));
    let mut e = crate::onboard::evaluate(&mut env, &bytes, episodes).map_err(mismatch)?;
    if let Some(seed) = sample_seed {
        let policies = crate::onboard::load_policies(&env, &bytes).map_err(mismatch)?;
        e.deterministic = crate::onboard::fly(&mut env, &policies, ActionRule::Sampled { seed })
            .map_err(mismatch)?;
    }
    if let Some(p) = save_actions {
        write_actions(p, &e.deterministic.actions)?;
    }
    let lambdas: Vec<f64> = e.sampled.iter().map(|m| m.lambda).collect();
    let (lambda_mean, lambda_std) = mean_std(&lambdas);
    let m = e.deterministic.metrics;
    Ok(EvalReport {
        campus: env.scenario().campus.name(),
        sample_seed,
        psi: m.psi,
        sigma: m.sigma,
        xi: m.xi,
        kappa: m.kappa,
        lambda: m.lambda,
        returns: e.deterministic.returns,
        episodes,
        lambda_mean,
        lambda_std,
    })
}

/// Mean and unbiased standard deviation (`None` for fewer than 1 / 2 values).
fn mean_std(xs: &[f64]) -> (Option<f64>, Option<f64>) {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
    let var = xs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
    ((n > 0).then_some(mean), (n > 1).then_some(var.sqrt()))
}

fn check_episodes(n: usize) -> Result<(), super::train::TrainError> {
    if n > MAX_EVAL_EPISODES {
        return Err(super::config::ConfigError::Invalid(format!(
            "--episodes {n} is above the limit of {MAX_EVAL_EPISODES} stochastic episodes"
        ))
        .into());
    }
    Ok(())
}

fn write_actions(p: &std::path::Path, file: &ActionFile) -> Result<(), super::train::TrainError> {
    std::fs::write(p, crate::sim::replay::format_action_file(file)).map_err(|source| {
        super::train::TrainError::Io {
            path: p.to_path_buf(),
            source,
        }
    })
}
