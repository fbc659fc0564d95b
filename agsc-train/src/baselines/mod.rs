//! The paper's baselines: Random and Shortest Path do not learn and are evaluated like a
//! trained run (`agsc eval --algo …`); e-Divert trains (`agsc train --algo e-divert`).
//!
//! * [`random`] — Random: uniform UAV actions, uniform unmasked UGV candidates.
//! * [`ga`] — the genetic algorithm for closed tours (population, elites, roulette selection
//!   on 1/length, order crossover, swap mutation, early stop).
//! * [`shortest_path`] — Shortest Path: one GA tour per vehicle through its strip of PoIs,
//!   flown slot by slot.
//! * [`edivert`] — e-Divert: MADDPG with LSTM encoders, prioritized n-step replay and Ape-X
//!   workers (`agsc train --algo e-divert`; evaluated from its run directory like a learner).
//!
//! Random and Shortest Path write the same report as `agsc eval --run` ([`EvalReport`]: one
//! deterministic episode plus statistics over N more) and an ordinary action file of the
//! deterministic episode, which `agsc replay` reproduces. Their deterministic episode is episode / GA seed 0; the
//! statistics are over episodes / GA seeds `1..=N`. They run on the reference profile, as
//! `agsc eval` does for the learners. docs/baselines.md describes the choices.

pub mod edivert;
pub mod ga;
pub mod random;
pub mod shortest_path;

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use agsc_core::{Campus, Profile};

use crate::learn::eval::EvalReport;
use crate::scenario::{LoadError, ScenarioOverrides};
use crate::sim::replay::{save_action_file, ActionFile};
use crate::sim::{Env, SimError, StepError};
use ga::{GaConfig, GaConfigError};
use shortest_path::{Plan, Tour, TourProgress};

/// A baseline of `agsc eval --algo`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Baseline {
    /// Random actions.
    Random,
    /// GA tours (the paper's "Shortest Path").
    ShortestPath,
}

impl Baseline {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Baseline::Random => "random",
            Baseline::ShortestPath => "shortest-path",
        }
    }
}

/// Why a baseline evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// Building the environment failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A scenario override is out of range.
    #[error(transparent)]
    Override(#[from] crate::scenario::OverrideError),
    /// The simulator refused an action.
    #[error(transparent)]
    Step(#[from] StepError),
    /// A GA parameter is out of range.
    #[error("{path}: {problem}")]
    Ga {
        /// Where the parameters came from (the `--config` file).
        path: PathBuf,
        /// The parameter (not a `source`: the message already says it once).
        problem: GaConfigError,
    },
    /// The configuration file is unreadable or not valid for the baseline.
    #[error("{path}: {message}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong (the TOML parser's message names line, column and key).
        message: String,
    },
    /// The baseline takes no configuration file.
    #[error("--config {path}: `{algo}` has no parameters (only shortest-path reads a configuration: the GA's)")]
    NoConfig {
        /// The file given.
        path: PathBuf,
        /// The baseline.
        algo: &'static str,
    },
    /// Writing the action file failed.
    #[error("{path}: {problem}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error (not a `source`: the message already says it once).
        problem: std::io::Error,
    },
}

/// What `agsc eval --algo <baseline> --json` prints: the learners' report plus the baseline's
/// own facts.
#[derive(Debug, Clone, Serialize)]
pub struct BaselineReport {
    /// The baseline.
    pub algo: Baseline,
    /// The same fields as a trained run's evaluation.
    #[serde(flatten)]
    pub eval: EvalReport,
    /// The scenario overrides the baseline ran under (omitted when none).
    #[serde(skip_serializing_if = "ScenarioOverrides::is_empty")]
    pub scenario: ScenarioOverrides,
    /// Shortest Path only: the GA parameters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ga: Option<GaConfig>,
    /// Shortest Path only: seconds to plan the deterministic episode's tours (GA seed 0).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan_seconds: Option<f64>,
    /// Shortest Path only: mean planning seconds over every seed planned (0..=N).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plan_seconds_mean: Option<f64>,
    /// Shortest Path only: the deterministic plan's tours with their progress in the horizon.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub tours: Vec<TourReport>,
    /// The metrics of every statistics episode / GA seed, in order (not printed: the studies
    /// store them in their `eval.json`).
    #[serde(skip)]
    pub episode_metrics: Vec<agsc_core::metrics::Metrics>,
}

/// One tour of the deterministic plan, as reported.
#[derive(Debug, Clone, Serialize)]
pub struct TourReport {
    /// The planned tour.
    #[serde(flatten)]
    pub tour: Tour,
    /// How far the vehicle got in the horizon.
    #[serde(flatten)]
    pub progress: TourProgress,
}

/// Reads the GA parameters from a TOML file (any subset of [`GaConfig`]'s keys; unknown keys
/// are refused) and checks their ranges.
///
/// # Errors
/// [`BaselineError::Config`] for an unreadable file, bad TOML or a key that is not a GA
/// parameter; [`BaselineError::Ga`] for a value out of range. Both name the file.
pub fn read_ga_config(path: &Path) -> Result<GaConfig, BaselineError> {
    let text = std::fs::read_to_string(path).map_err(|e| BaselineError::Config {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let cfg: GaConfig = toml::from_str(&text).map_err(|e| BaselineError::Config {
        path: path.to_path_buf(),
        message: format!("not a GA configuration for shortest-path: {e}"),
    })?;
    cfg.validate().map_err(|problem| BaselineError::Ga {
        path: path.to_path_buf(),
        problem,
    })?;
    Ok(cfg)
}

/// What `agsc eval --algo` asks for.
#[derive(Debug, Clone)]
pub struct BaselineRequest {
    /// The baseline.
    pub algo: Baseline,
    /// The campus.
    pub campus: Campus,
    /// Episodes (Random) or GA seeds (Shortest Path) for the statistics, besides the
    /// deterministic one.
    pub episodes: usize,
    /// GA parameters file (Shortest Path only).
    pub config: Option<PathBuf>,
    /// Where to write the deterministic episode's action file.
    pub save_actions: Option<PathBuf>,
    /// Scenario overrides (numbers of vehicles, subchannels, height, SINR threshold,
    /// neighbour range), as for `agsc eval --run`.
    pub scenario: ScenarioOverrides,
}

/// Mean and unbiased standard deviation as [`crate::learn::eval::evaluate`] reports them.
fn stats(lambdas: &[f64]) -> (Option<f64>, Option<f64>) {
    let n = lambdas.len();
    let mean = lambdas.iter().sum::<f64>() / n.max(1) as f64;
    let var = lambdas.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
    ((n > 0).then_some(mean), (n > 1).then_some(var.sqrt()))
}

fn report(env: &Env, lambdas: &[f64]) -> EvalReport {
    let m = env.metrics();
    let (lambda_mean, lambda_std) = stats(lambdas);
    EvalReport {
        campus: env.scenario().campus.name(),
        sample_seed: None,
        psi: m.psi,
        sigma: m.sigma,
        xi: m.xi,
        kappa: m.kappa,
        lambda: m.lambda,
        returns: env.returns().to_vec(),
        episodes: lambdas.len(),
        lambda_mean,
        lambda_std,
        uniform_heading_slots: None,
    }
}

/// Random: episode 0 is the deterministic one, episodes `1..=n` give the statistics.
///
/// # Errors
/// As [`random::episode`].
pub fn evaluate_random(
    template: &Env,
    n: usize,
) -> Result<(BaselineReport, ActionFile), StepError> {
    evaluate_random_from(template, 0, n)
}

/// Random on the episode block starting at `first`: episode `first` is the deterministic one,
/// episodes `first + 1 ..= first + n` give the statistics (their metrics are in
/// [`BaselineReport::episode_metrics`]). `first = 0` is [`evaluate_random`].
///
/// # Errors
/// As [`random::episode`].
pub fn evaluate_random_from(
    template: &Env,
    first: u64,
    n: usize,
) -> Result<(BaselineReport, ActionFile), StepError> {
    let mut env = template.clone();
    let mut metrics = Vec::with_capacity(n);
    for ep in 1..=n as u64 {
        random::episode(&mut env, first + ep)?;
        metrics.push(env.metrics());
    }
    let lambdas: Vec<f64> = metrics.iter().map(|m| m.lambda).collect();
    let file = random::episode(&mut env, first)?;
    Ok((
        BaselineReport {
            algo: Baseline::Random,
            eval: report(&env, &lambdas),
            scenario: ScenarioOverrides::default(),
            ga: None,
            plan_seconds: None,
            plan_seconds_mean: None,
            tours: Vec::new(),
            episode_metrics: metrics,
        },
        file,
    ))
}

/// Shortest Path: GA seed 0 is the deterministic plan, seeds `1..=n` give the statistics.
/// Seeds are planned in parallel (rayon); every seed's plan depends only on that seed, so the
/// result is the same for any number of threads.
///
/// # Errors
/// `cfg` out of range, or a refused action.
pub fn evaluate_shortest_path(
    template: &Env,
    cfg: &GaConfig,
    n: usize,
) -> Result<(BaselineReport, ActionFile), BaselineError> {
    evaluate_shortest_path_from(template, cfg, 0, n)
}

/// Shortest Path on the GA-seed block starting at `first`: seed `first` plans the
/// deterministic episode, seeds `first + 1 ..= first + n` give the statistics (their metrics
/// are in [`BaselineReport::episode_metrics`]). `first = 0` is [`evaluate_shortest_path`].
///
/// # Errors
/// `cfg` out of range, or a refused action.
pub fn evaluate_shortest_path_from(
    template: &Env,
    cfg: &GaConfig,
    first: u64,
    n: usize,
) -> Result<(BaselineReport, ActionFile), BaselineError> {
    cfg.validate().map_err(|problem| BaselineError::Ga {
        path: PathBuf::from("GA parameters"),
        problem,
    })?;
    type Outcome = (Plan, ActionFile, Vec<TourProgress>, Env);
    let run = |seed: u64| -> Result<Outcome, BaselineError> {
        let mut env = template.clone();
        let plan = shortest_path::plan(&env, cfg, seed).map_err(|problem| BaselineError::Ga {
            path: PathBuf::from("GA parameters"),
            problem,
        })?;
        let (file, progress) = shortest_path::execute(&mut env, &plan)?;
        Ok((plan, file, progress, env))
    };
    let outcomes: Vec<Outcome> = (0..=n as u64)
        .into_par_iter()
        .map(|i| run(first + i))
        .collect::<Result<_, _>>()?;
    let metrics: Vec<_> = outcomes[1..].iter().map(|o| o.3.metrics()).collect();
    let lambdas: Vec<f64> = metrics.iter().map(|m| m.lambda).collect();
    let plan_mean = outcomes.iter().map(|o| o.0.plan_seconds).sum::<f64>() / outcomes.len() as f64;
    let mut outcomes = outcomes.into_iter();
    // `0..=n` is never empty.
    let Some((plan, file, progress, env)) = outcomes.next() else {
        unreachable!("seed 0 is always planned")
    };
    let tours = plan
        .tours
        .iter()
        .cloned()
        .zip(progress)
        .map(|(tour, progress)| TourReport { tour, progress })
        .collect();
    Ok((
        BaselineReport {
            algo: Baseline::ShortestPath,
            eval: report(&env, &lambdas),
            scenario: ScenarioOverrides::default(),
            ga: Some(*cfg),
            plan_seconds: Some(plan.plan_seconds),
            plan_seconds_mean: Some(plan_mean),
            tours,
            episode_metrics: metrics,
        },
        file,
    ))
}

/// Runs `agsc eval --algo <baseline>`: evaluates and optionally writes the deterministic
/// episode's action file (atomically: a temporary file, then a rename).
///
/// # Errors
/// See [`BaselineError`].
pub fn eval_baseline(req: &BaselineRequest) -> Result<BaselineReport, BaselineError> {
    let env = crate::scenario::load_env_with(req.campus, Profile::Reference, None, &req.scenario)
        .map_err(|e| match e {
        LoadError::Override(o) => BaselineError::Override(o),
        LoadError::Sim(s) => BaselineError::Sim(s),
    })?;
    let (mut report, file) = match req.algo {
        Baseline::Random => {
            if let Some(path) = &req.config {
                return Err(BaselineError::NoConfig {
                    path: path.clone(),
                    algo: req.algo.name(),
                });
            }
            evaluate_random(&env, req.episodes)?
        }
        Baseline::ShortestPath => {
            let cfg = match &req.config {
                Some(p) => read_ga_config(p)?,
                None => GaConfig::default(),
            };
            evaluate_shortest_path(&env, &cfg, req.episodes)?
        }
    };
    report.scenario = req.scenario.clone();
    if let Some(p) = &req.save_actions {
        save_action_file(p, &file).map_err(|problem| BaselineError::Io {
            path: p.clone(),
            problem,
        })?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use crate::sim::replay::replay;

    #[test]
    fn random_report_matches_its_action_file() {
        let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
        let (r, file) = evaluate_random(&env, 3).unwrap();
        assert_eq!(r.eval.episodes, 3);
        assert!(r.eval.lambda_mean.is_some() && r.eval.lambda_std.is_some());
        let mut fresh = env.clone();
        let out = replay(&mut fresh, &file, Path::new("random.csv")).unwrap();
        assert_eq!(out.metrics.lambda, r.eval.lambda);
        assert_eq!(out.metrics.psi, r.eval.psi);
        assert_eq!(out.returns, r.eval.returns);
        let (again, file2) = evaluate_random(&env, 3).unwrap();
        assert_eq!(file, file2);
        assert_eq!(again.eval.lambda_mean, r.eval.lambda_mean);
    }

    #[test]
    fn shortest_path_is_deterministic_across_thread_counts() {
        let env = load_env(Campus::Ncsu, Profile::Reference, None).unwrap();
        let cfg = GaConfig {
            population: 40,
            elites: 8,
            max_generations: 60,
            ..GaConfig::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| evaluate_shortest_path(&env, &cfg, 3).unwrap());
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| evaluate_shortest_path(&env, &cfg, 3).unwrap());
        assert_eq!(one.1, two.1);
        assert_eq!(one.0.eval.lambda_mean, two.0.eval.lambda_mean);
        assert_eq!(one.0.eval.lambda_std, two.0.eval.lambda_std);
        let mut fresh = env.clone();
        let out = replay(&mut fresh, &one.1, Path::new("sp.csv")).unwrap();
        assert_eq!(out.metrics.lambda, one.0.eval.lambda);
        assert_eq!(out.returns, one.0.eval.returns);
    }

    #[test]
    fn configuration_errors_name_the_file_and_key() {
        let dir = std::env::temp_dir().join(format!("agsc-baselines-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |name: &str, text: &str| {
            let p = dir.join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let p = write("ok.toml", "population = 100\nelites = 10\n");
        let cfg = read_ga_config(&p).unwrap();
        assert_eq!((cfg.population, cfg.elites, cfg.patience), (100, 10, 50));
        let p = write("foreign.toml", "k_epochs = 4\n");
        let e = read_ga_config(&p).unwrap_err().to_string();
        assert!(e.contains("foreign.toml") && e.contains("k_epochs"), "{e}");
        let p = write("range.toml", "mutation_rate = 2.0\n");
        let e = read_ga_config(&p).unwrap_err().to_string();
        assert!(
            e.contains("range.toml") && e.contains("mutation_rate"),
            "{e}"
        );
        let e = read_ga_config(&dir.join("missing.toml")).unwrap_err();
        assert!(e.to_string().contains("missing.toml"), "{e}");
        let req = BaselineRequest {
            algo: Baseline::Random,
            campus: Campus::Purdue,
            episodes: 1,
            config: Some(p.clone()),
            save_actions: None,
            scenario: ScenarioOverrides::default(),
        };
        let e = eval_baseline(&req).unwrap_err().to_string();
        assert!(e.contains("random") && e.contains("range.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
