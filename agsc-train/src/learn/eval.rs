//! Evaluation of a trained run (docs/algorithms.md §9): one deterministic episode (Beta mean,
//! masked argmax; §4 eval mode) whose actions can be saved as an action file that
//! `agsc replay` reproduces exactly, plus N stochastic episodes (§4 run mode) on a separate
//! RNG stream (decision on §11.A.7: evaluation never touches the training streams).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::agent::{mix_seed, Learner};
use super::dist::uav_alpha_beta;
use super::rollout::{actor_outputs, choose, Decision, DetRule, EnvActions};
use super::train::TrainError;
use crate::run::{RunError, TrainedRun, Which};
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::{Env, StepError};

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
    /// Trainer runtime only: per UAV, the slots of the deterministic episode in which its
    /// heading distribution has no preferred direction (resultant length below
    /// `agsc_infer::mlp::CIRCULAR_MIN_RESULTANT`, e.g. Beta(1, 1)). Sampling flies a random
    /// walk there; any deterministic rule has to pick one direction (RESULTS.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub uniform_heading_slots: Option<Vec<usize>>,
}

/// Runs one episode from a reset with `seed`, its actions decided by `rule` (sampled from the
/// policy on `rng`, or deterministic). Returns the actions.
///
/// # Errors
/// A refused action (cannot happen for policy actions, which respect the masks).
pub fn episode(
    agents: &[Learner],
    env: &mut Env,
    seed: u64,
    rule: Decision<'_>,
) -> Result<ActionFile, StepError> {
    episode_with(agents, env, seed, rule, |_| {})
}

/// [`episode`], showing `on_step` every slot's actor outputs (one row per agent, before the
/// actions are chosen).
///
/// # Errors
/// As [`episode`].
pub fn episode_with(
    agents: &[Learner],
    env: &mut Env,
    seed: u64,
    mut rule: Decision<'_>,
    mut on_step: impl FnMut(&[Vec<f32>]),
) -> Result<ActionFile, StepError> {
    env.reset(seed);
    let sc = *env.scenario();
    let mut rows = Vec::with_capacity(sc.num_slots);
    let mut a = EnvActions::default();
    loop {
        let ys = actor_outputs(agents, std::slice::from_ref(env));
        on_step(&ys);
        choose(agents, &ys, env, 0, rule.reborrow(), &mut a);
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
/// [`TrainError::Config`] for `n` above [`MAX_EVAL_EPISODES`] (checked before anything is
/// allocated), or a refused step as in [`episode`].
pub fn evaluate(
    agents: &[Learner],
    template: &Env,
    n: usize,
    seed: u64,
) -> Result<(EvalReport, ActionFile), TrainError> {
    evaluate_with(agents, template, n, seed, DetRule::default())
}

/// [`evaluate`] with the deterministic episode decided by `rule` instead of the flown rule.
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_with(
    agents: &[Learner],
    template: &Env,
    n: usize,
    seed: u64,
    rule: DetRule,
) -> Result<(EvalReport, ActionFile), TrainError> {
    check_episodes(n)?;
    let mut env = template.clone();
    let num_uav = template.scenario().num_uav;
    let mut uniform = vec![0usize; num_uav];
    let file = episode_with(agents, &mut env, 0, Decision::Deterministic(rule), |ys| {
        for (k, count) in uniform.iter_mut().enumerate() {
            let (al, be) = uav_alpha_beta(&ys[k], 0);
            let (_, r) = agsc_infer::mlp::circular_mean_and_resultant(al as f32, be as f32);
            *count += usize::from(r < agsc_infer::mlp::CIRCULAR_MIN_RESULTANT);
        }
    })?;
    let m = env.metrics();
    let returns = env.returns().to_vec();
    // Grows with the episodes actually run; `n` only bounds it.
    let mut lambdas = Vec::new();
    for ep in 0..n {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, 2022));
        rng.set_stream(ep as u64);
        episode(agents, &mut env, ep as u64 + 1, Decision::Sample(&mut rng))?;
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
            uniform_heading_slots: Some(uniform),
        },
        file,
    ))
}

/// Runs `agsc eval` on a run directory: loads the actors `which` ([`crate::run::load()`]),
/// evaluates, and optionally writes the deterministic episode as an action file.
///
/// # Errors
/// A missing or corrupt policy file or checkpoint (naming the file), or an unwritable action
/// file.
pub fn eval_run_dir(
    dir: &std::path::Path,
    which: Which,
    episodes: usize,
    save_actions: Option<&std::path::Path>,
) -> Result<EvalReport, TrainError> {
    eval_run_dir_with(
        dir,
        which,
        episodes,
        save_actions,
        &Default::default(),
        DetRule::default(),
    )
}

/// [`eval_run_dir`] in a scenario changed by `overrides` on top of the run's own (e.g. another
/// SINR threshold or UAV height), the deterministic episode decided by `rule`. The numbers of
/// UAVs and UGVs must stay those the run was trained for: they fix the observation size.
///
/// # Errors
/// As [`eval_run_dir`], or [`RunError::Mismatch`] when the overrides change the vehicle
/// counts.
pub fn eval_run_dir_with(
    dir: &std::path::Path,
    which: Which,
    episodes: usize,
    save_actions: Option<&std::path::Path>,
    overrides: &crate::scenario::ScenarioOverrides,
    rule: DetRule,
) -> Result<EvalReport, TrainError> {
    let run = crate::run::load(dir, which)?;
    eval_run_with(&run, episodes, save_actions, overrides, rule)
}

/// [`eval_run_dir_with`] on a run already loaded: the environment of the changed scenario is
/// built on the campus data of `run`'s.
///
/// # Errors
/// As [`eval_run_dir_with`], less the loading.
pub fn eval_run_with(
    run: &TrainedRun,
    episodes: usize,
    save_actions: Option<&std::path::Path>,
    overrides: &crate::scenario::ScenarioOverrides,
    rule: DetRule,
) -> Result<EvalReport, TrainError> {
    let trained = run.cfg.scenario()?;
    let mut cfg = run.cfg.clone();
    cfg.scenario = cfg.scenario.merged(overrides);
    let sc = cfg.scenario()?;
    if (sc.num_uav, sc.num_ugv) != (trained.num_uav, trained.num_ugv) {
        return Err(RunError::Mismatch(format!(
            "{}: the policy was trained for {} UAVs and {} UGVs; --num-uav / --num-ugv cannot change that",
            run.dir.display(),
            trained.num_uav,
            trained.num_ugv
        ))
        .into());
    }
    let env = crate::run::env_on(&cfg, run.env.campus())?;
    let (report, file) = evaluate_with(&run.agents, &env, episodes, run.cfg.seed, rule)?;
    if let Some(p) = save_actions {
        write_actions(p, &file)?;
    }
    Ok(report)
}

/// Mean and unbiased standard deviation (`None` for fewer than 1 / 2 values).
pub(crate) fn mean_std(xs: &[f64]) -> (Option<f64>, Option<f64>) {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
    let var = xs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
    ((n > 0).then_some(mean), (n > 1).then_some(var.sqrt()))
}

/// Refuses more than [`MAX_EVAL_EPISODES`] stochastic episodes.
pub(crate) fn check_episodes(n: usize) -> Result<(), TrainError> {
    if n > MAX_EVAL_EPISODES {
        return Err(super::config::ConfigError::Invalid(format!(
            "--episodes {n} is above the limit of {MAX_EVAL_EPISODES} stochastic episodes"
        ))
        .into());
    }
    Ok(())
}

/// Writes an episode's actions as an action file.
pub(crate) fn write_actions(p: &std::path::Path, file: &ActionFile) -> Result<(), TrainError> {
    Ok(crate::sim::replay::save_action_file(p, file).map_err(RunError::io(p))?)
}
