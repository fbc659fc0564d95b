//! Flying exported policy blobs in-process, exactly as the vehicles do: the onboard runtime
//! (`agsc-infer`) decides every agent's action from its own observation (and a UGV's mask) in
//! the simulator, with the deterministic rule or the seeded sampled one
//! ([`agsc_infer::sample`]). `agsc eval --runtime f32|int8` and the study runner's evaluation
//! use this, so what they report is what `agsc fly`, the firmware and a lockstep `agsc sitl`
//! flight with the same rule and seed fly.

use std::path::Path;

use agsc_core::blob::Precision;
use agsc_core::metrics::Metrics;
use agsc_infer::sample::{vehicle_rng, Pcg32};
use agsc_infer::{Action, ActionRule, Policy, Scratch};

use crate::export::ExportError;
use crate::learn::eval::{check_episodes, mean_std, write_actions, EvalReport};
use crate::learn::train::TrainError;
use crate::run::{RunError, TrainedRun, Which};
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::Env;

/// Scratch wide enough for every actor of the default and swept scenarios (obs dim ≤ 1024).
pub type PolicyScratch = Scratch<1024>;

/// The environment action of a policy output.
fn to_env(a: Action) -> ([f64; 2], usize) {
    match a {
        Action::Uav { heading, speed } => ([heading as f64, speed as f64], 0),
        Action::Ugv { choice } => ([0.0; 2], choice as usize),
    }
}

/// Loads one blob per agent (agent order) and checks each against `env`'s agent of that index.
///
/// # Errors
/// [`ExportError::Load`] for a blob that does not decode, [`ExportError::Mismatch`] for the
/// wrong number of blobs or a blob of another agent or observation size.
pub fn load_policies<'b>(env: &Env, blobs: &'b [Vec<u8>]) -> Result<Vec<Policy<'b>>, ExportError> {
    let agents = env.scenario().num_agents();
    if blobs.len() != agents {
        return Err(ExportError::Mismatch(format!(
            "{} policies for {agents} agents",
            blobs.len()
        )));
    }
    let policies = blobs
        .iter()
        .enumerate()
        .map(|(k, b)| {
            Policy::from_bytes(b).map_err(|source| ExportError::Load { agent: k, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    for (k, p) in policies.iter().enumerate() {
        if p.obs_dim() != env.obs_dim() || p.blob().agent.index as usize != k {
            return Err(ExportError::Mismatch(format!(
                "blob {k} is for agent {} with obs dim {}, the environment's agent {k} has obs dim {}",
                p.blob().agent.index,
                p.obs_dim(),
                env.obs_dim()
            )));
        }
    }
    Ok(policies)
}

/// One step's decisions: every agent acts with its blob policy on its own observation (and UGVs
/// on their mask), exactly as onboard — deterministically, or drawing from `rngs[k]` (one stream
/// per agent, [`vehicle_rng`]). Fills `uav`/`ugv` with the chosen actions.
///
/// # Errors
/// [`ExportError::Infer`] when a policy refuses (e.g. a non-finite output).
pub fn policy_actions(
    env: &Env,
    policies: &[Policy<'_>],
    scratch: &mut PolicyScratch,
    mut rngs: Option<&mut [Pcg32]>,
    uav: &mut [[f64; 2]],
    ugv: &mut [usize],
) -> Result<(), ExportError> {
    let nu = env.scenario().num_uav;
    for (k, p) in policies.iter().enumerate() {
        let mask: &[bool] = if k < nu { &[] } else { env.mask(k - nu) };
        let rng = rngs.as_deref_mut().and_then(|r| r.get_mut(k));
        let a = p
            .decide(env.observation(k), mask, scratch, rng)
            .map_err(|source| ExportError::Infer { agent: k, source })?;
        let (ua, gc) = to_env(a);
        if k < nu {
            uav[k] = ua;
        } else {
            ugv[k - nu] = gc;
        }
    }
    Ok(())
}

/// One flown episode.
#[derive(Debug, Clone)]
pub struct Flown {
    /// Final metrics.
    pub metrics: Metrics,
    /// Per-agent extrinsic returns.
    pub returns: Vec<f64>,
    /// The actions, one row per slot (`agsc replay` reproduces the episode from them).
    pub actions: ActionFile,
}

/// Flies one episode of `env` from a reset with `policies` (checked by [`load_policies`]) under
/// `rule`: [`ActionRule::Sampled`] gives agent `k` the stream [`vehicle_rng`]`(seed, k)`, as a
/// vehicle flying with that seed has.
///
/// # Errors
/// As [`policy_actions`], or a refused step.
pub fn fly(env: &mut Env, policies: &[Policy<'_>], rule: ActionRule) -> Result<Flown, ExportError> {
    let sc = *env.scenario();
    let mut rngs: Option<Vec<Pcg32>> = match rule {
        ActionRule::Deterministic => None,
        ActionRule::Sampled { seed } => {
            Some((0..policies.len()).map(|k| vehicle_rng(seed, k)).collect())
        }
    };
    let mut scratch = PolicyScratch::new();
    let (mut uav, mut ugv) = (vec![[0.0; 2]; sc.num_uav], vec![0usize; sc.num_ugv]);
    let mut rows = Vec::with_capacity(sc.num_slots);
    env.reset(0);
    while !env.done() {
        policy_actions(
            env,
            policies,
            &mut scratch,
            rngs.as_deref_mut(),
            &mut uav,
            &mut ugv,
        )?;
        rows.push(ActionRow {
            uav: uav.clone(),
            ugv: ugv.clone(),
        });
        env.step(&uav, &ugv)?;
    }
    Ok(Flown {
        metrics: env.metrics(),
        returns: env.returns().to_vec(),
        actions: ActionFile {
            num_uav: sc.num_uav,
            num_ugv: sc.num_ugv,
            rows,
        },
    })
}

/// [`fly`] with one blob per agent, in agent order.
///
/// # Errors
/// As [`load_policies`] and [`fly`].
pub fn fly_episode(
    env: &mut Env,
    blobs: &[Vec<u8>],
    rule: ActionRule,
) -> Result<Flown, ExportError> {
    let policies = load_policies(env, blobs)?;
    fly(env, &policies, rule)
}

/// The onboard evaluation protocol: the deterministic episode and the sampled episodes with
/// seeds `0..episodes` — sampled episode `s` is what the vehicles fly with sample seed `s`.
#[derive(Debug, Clone)]
pub struct OnboardEval {
    /// The deterministic episode.
    pub deterministic: Flown,
    /// Metrics of the sampled episodes, seed order.
    pub sampled: Vec<Metrics>,
}

/// Evaluates `blobs` on `env` with [`OnboardEval`]'s protocol.
///
/// # Errors
/// As [`fly_episode`].
pub fn evaluate(
    env: &mut Env,
    blobs: &[Vec<u8>],
    episodes: usize,
) -> Result<OnboardEval, ExportError> {
    let policies = load_policies(env, blobs)?;
    let deterministic = fly(env, &policies, ActionRule::Deterministic)?;
    let sampled = (0..episodes as u64)
        .map(|seed| fly(env, &policies, ActionRule::Sampled { seed }).map(|f| f.metrics))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(OnboardEval {
        deterministic,
        sampled,
    })
}

/// How chaotic a deterministic episode is: [`fly`]'s deterministic episode with every UAV action
/// component moved by ±`delta` (signs from an xorshift sequence seeded by `seq`) and clamped to
/// `[0, 1]`. Returns the final metrics.
///
/// # Errors
/// As [`fly`].
pub fn nudged_episode(
    env: &mut Env,
    policies: &[Policy<'_>],
    delta: f64,
    seq: u64,
) -> Result<Metrics, ExportError> {
    let sc = *env.scenario();
    let mut state = 0x2545_F491_4F6C_DD1Du64 ^ (seq + 1);
    let mut nudge = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        if state & 1 == 0 {
            delta
        } else {
            -delta
        }
    };
    let mut scratch = PolicyScratch::new();
    let (mut uav, mut ugv) = (vec![[0.0; 2]; sc.num_uav], vec![0usize; sc.num_ugv]);
    env.reset(0);
    while !env.done() {
        policy_actions(env, policies, &mut scratch, None, &mut uav, &mut ugv)?;
        for a in uav.iter_mut().flatten() {
            *a = (*a + nudge()).clamp(0.0, 1.0);
        }
        env.step(&uav, &ugv)?;
    }
    Ok(env.metrics())
}

/// The episodes the vehicles fly, for the actors `which` of the run in `dir`: loads the run
/// once ([`crate::run::load()`]) and evaluates it with [`eval_run`].
///
/// # Errors
/// [`TrainError::Config`] for more than [`MAX_EVAL_EPISODES`](crate::learn::eval::MAX_EVAL_EPISODES)
/// episodes (checked before the run is read), a missing or corrupt policy file or checkpoint
/// (naming the file), or as [`eval_run`].
pub fn eval_onboard(
    dir: &Path,
    which: Which,
    precision: Precision,
    episodes: usize,
    sample_seed: Option<u64>,
    save_actions: Option<&Path>,
) -> Result<EvalReport, TrainError> {
    check_episodes(episodes)?;
    let run = crate::run::load(dir, which)?;
    eval_run(&run, precision, episodes, sample_seed, save_actions)
}

/// `agsc eval --runtime f32|int8`: the episodes the vehicles fly, flown by the onboard runtime
/// on the blobs `agsc export` would write for `run`'s actors ([`crate::export::export_run`],
/// [`evaluate`]): the deterministic episode, and `episodes` sampled ones with seeds
/// `0..episodes` — episode `s` is what the vehicles fly with `--sample-seed s`. The report's
/// headline episode (ψ … λ, returns, the actions written to `save_actions`) is the
/// deterministic one, or with `sample_seed` the episode sampled with that seed.
///
/// # Errors
/// [`TrainError::Config`] for too many episodes, an export failure or a blob that does not fly
/// (naming the run's file), or an unwritable action file.
pub fn eval_run(
    run: &TrainedRun,
    precision: Precision,
    episodes: usize,
    sample_seed: Option<u64>,
    save_actions: Option<&Path>,
) -> Result<EvalReport, TrainError> {
    check_episodes(episodes)?;
    let blobs = crate::export::export_run(run, None, precision)?;
    let mut env = run.env.clone();
    let bytes: Vec<Vec<u8>> = blobs.into_iter().map(|b| b.bytes).collect();
    let mismatch = |e| RunError::Mismatch(format!("{}: {e}", run.path.display()));
    let mut e = evaluate(&mut env, &bytes, episodes).map_err(mismatch)?;
    if let Some(seed) = sample_seed {
        let policies = load_policies(&env, &bytes).map_err(mismatch)?;
        e.deterministic =
            fly(&mut env, &policies, ActionRule::Sampled { seed }).map_err(mismatch)?;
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
        uniform_heading_slots: None,
    })
}
