//! Every committed result replays: for each `results/<campus>/<run>.actions.csv` (the
//! deterministic episode of a trained policy, written by `agsc eval --save-actions`), replaying
//! it through the simulator gives exactly the ψ, σ, ξ, κ, λ and returns recorded in
//! `results/<campus>/<run>/eval.json` by the same `agsc eval`. Guards RESULTS.md's claim that
//! anyone can reproduce the table's deterministic columns with `agsc replay`.

use std::path::{Path, PathBuf};

use agsc_core::metrics::Metrics;
use agsc_core::{Campus, Profile};
use agsc_train::baselines::edivert::config::EDivertConfig;
use agsc_train::learn::config::TrainConfig;
use agsc_train::scenario::{load_env, load_env_with, ScenarioOverrides};
use agsc_train::sim::replay::{read_action_file, replay};

/// ψ σ ξ κ λ of a replayed episode equal, bit for bit, the recorded ones in `want` (an
/// evaluation's object with those keys), for the action file `path`.
fn assert_metrics(m: &Metrics, want: &serde_json::Value, path: &Path) {
    for (key, got) in [
        ("psi", m.psi),
        ("sigma", m.sigma),
        ("xi", m.xi),
        ("kappa", m.kappa),
        ("lambda", m.lambda),
    ] {
        assert_eq!(
            got,
            want[key].as_f64().unwrap(),
            "{}: {key}",
            path.display()
        );
    }
}

fn results_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../results")
}

#[test]
fn committed_action_files_reproduce_their_evaluations() {
    let mut checked = 0;
    for (campus, name) in [(Campus::Purdue, "purdue"), (Campus::Ncsu, "ncsu")] {
        let mut env = load_env(campus, Profile::Reference, None).unwrap();
        let sc = *env.scenario();
        let dir = results_dir().join(name);
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().ends_with(".actions.csv"))
            .collect();
        files.sort();
        assert!(!files.is_empty(), "no action files in {}", dir.display());
        for path in files {
            let run = path
                .to_string_lossy()
                .trim_end_matches(".actions.csv")
                .to_string();
            let eval_path = Path::new(&run).join("eval.json");
            let text = std::fs::read_to_string(&eval_path)
                .unwrap_or_else(|e| panic!("{}: {e}", eval_path.display()));
            let eval: serde_json::Value = serde_json::from_str(&text).unwrap();
            let file = read_action_file(&path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();
            let out = replay(&mut env, &file, &path).unwrap();
            assert_metrics(&out.metrics, &eval, &path);
            let want: Vec<f64> = eval["returns"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert_eq!(out.returns, want, "{}: returns", path.display());
            checked += 1;
        }
    }
    // Table VI: six algorithms on two campuses, hi-madrl with two seeds; plus the Random and
    // Shortest Path baselines on both campuses.
    assert!(checked >= 18, "only {checked} results replayed");
}

/// The finished runs of the studies committed by `scripts/study`
/// (`results/<study>/<campus>/<method>-seed<N>/`: the learning-quality screening, the entropy
/// study and Table VI)
/// replay their deterministic episode to its `eval.json`.
#[test]
fn committed_study_runs_reproduce_their_evaluations() {
    for (study, at_least) in [
        ("learning-quality", 10),
        ("entropy", 56),
        // Baselines, and 11 learner runs with their validated episodes (2 files each).
        ("table6", 64),
        ("fig-uv", 84),
        ("budget", 12),
    ] {
        let checked = replay_study_runs(&results_dir().join(study));
        assert!(
            checked >= at_least,
            "only {checked} runs of results/{study} replayed"
        );
    }
}

/// Replays every run under `root` (`<campus>/<run>/`), each in its own scenario (a baseline's
/// `baseline.json` and a learner's `config.toml` record the overrides it ran with; a sweep
/// value is one); returns how many.
fn replay_study_runs(root: &std::path::Path) -> usize {
    let mut checked = 0;
    for (campus, name) in [(Campus::Purdue, "purdue"), (Campus::Ncsu, "ncsu")] {
        let dir = root.join(name);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let mut runs: Vec<PathBuf> = entries.map(|e| e.unwrap().path()).collect();
        runs.sort();
        for run in runs {
            let of_baseline = std::fs::read_to_string(run.join("baseline.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|b| b.get("scenario").cloned())
                .map(|s| serde_json::from_value::<ScenarioOverrides>(s).unwrap());
            let of_learner = || {
                let cfg = run.join("config.toml");
                cfg.is_file()
                    .then(|| match TrainConfig::from_toml_file(&cfg) {
                        Ok(c) => c.scenario,
                        Err(_) => {
                            EDivertConfig::from_toml_file(&cfg)
                                .unwrap_or_else(|e| panic!("{}: {e}", cfg.display()))
                                .scenario
                        }
                    })
            };
            let overrides = of_baseline.or_else(of_learner).unwrap_or_default();
            let mut env = load_env_with(campus, Profile::Reference, None, &overrides).unwrap();
            let sc = *env.scenario();
            // The final (or baseline) policy's episode, and the validated policy's where the
            // run kept one.
            let pairs = [
                ("actions.csv", "eval.json"),
                ("actions-validated.csv", "eval-validated.json"),
            ];
            for (i, (actions, eval_file)) in pairs.into_iter().enumerate() {
                let path = run.join(actions);
                if i > 0 && !run.join(eval_file).exists() {
                    continue;
                }
                let text = std::fs::read_to_string(run.join(eval_file))
                    .unwrap_or_else(|e| panic!("{}: {e}", run.display()));
                let eval: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert_eq!(eval["stochastic"].as_array().map(Vec::len), Some(50));
                let file = read_action_file(&path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();
                let m = replay(&mut env, &file, &path).unwrap().metrics;
                assert_metrics(&m, &eval["deterministic"], &path);
                checked += 1;
            }
        }
    }
    checked
}
