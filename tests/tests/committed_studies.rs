//! The committed runs of every study still belong to the study file that produced them.
//!
//! `scripts/study EXPERIMENT.toml RESULTS_DIR` restores the runs committed under
//! `results/<experiment>/<campus>/<method>-seed<N>/` into a fresh study directory, and the
//! study runner then counts them as done. If a default or a study file changed after a run was
//! trained (the entropy schedule did on 2026-12-22), the restored run would silently stand for
//! a configuration it was not trained with; the runner refuses such a run
//! (`check_run_config`), and this test keeps the committed tree in a state it accepts: every
//! committed `config.toml` equals the configuration its study file plans today, up to what a
//! resume may change (budget, checkpoint period, threads, validation settings).

use std::path::{Path, PathBuf};

use agsc_train::experiments::study::{check_run_config, plan, read_study, Job};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The committed directory of a job, named as `scripts/study` names it: the method, the sweep
/// variant when there is one, the seed.
fn committed_dir(results: &Path, job: &Job) -> PathBuf {
    let variant = job.run_dir.split('/').nth(3).unwrap_or("default");
    let name = if variant == "default" {
        job.method.clone()
    } else {
        format!("{}-{variant}", job.method)
    };
    results
        .join(&job.campus)
        .join(format!("{name}-seed{}", job.seed))
}

#[test]
fn committed_runs_match_their_study_files() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("experiments"))
        .expect("experiments/")
        .map(|e| e.expect("directory entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 8, "study files found: {files:?}");
    let mut checked = 0;
    let mut failures = Vec::new();
    for file in &files {
        // Every study file plans, whether or not it has results.
        let study = read_study(file).unwrap_or_else(|e| panic!("{e}"));
        let jobs = plan(study)
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
            .jobs;
        let stem = file
            .file_stem()
            .and_then(|s| s.to_str())
            .expect("file name");
        let results = root().join("results").join(stem);
        if !results.is_dir() {
            continue;
        }
        for job in &jobs {
            let dir = committed_dir(&results, job);
            let trained = job.config.is_some() || job.edivert.is_some();
            if !trained || !dir.join("config.toml").exists() {
                continue;
            }
            checked += 1;
            if let Err(e) = check_run_config(job, &dir) {
                failures.push(e.to_string());
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // The committed learner and e-Divert runs of table6, entropy, budget and learning-quality
    // (so that a renamed directory or a broken naming rule cannot pass by checking nothing).
    assert!(checked >= 40, "only {checked} committed runs checked");
}

/// The check itself fails on a run trained with another configuration, naming the field.
#[test]
fn a_committed_run_of_another_configuration_is_refused() {
    let file = root().join("experiments/entropy.toml");
    let jobs = plan(read_study(&file).expect("entropy.toml"))
        .expect("plan")
        .jobs;
    let results = root().join("results/entropy");
    let decay = jobs
        .iter()
        .find(|j| j.method == "hi-madrl-ent-decay" && j.campus == "purdue" && j.seed == 0)
        .expect("the decaying schedule's Purdue seed 0");
    let constant = jobs
        .iter()
        .find(|j| j.method == "hi-madrl-ent-const" && j.campus == "purdue" && j.seed == 0)
        .expect("the constant bonus's Purdue seed 0");
    let dir = committed_dir(&results, decay);
    check_run_config(decay, &dir).expect("the run matches its own job");
    let err = check_run_config(constant, &dir)
        .expect_err("a run of the decaying schedule is not the constant bonus's job")
        .to_string();
    assert!(err.contains("entropy_decay = 0.99"), "{err}");
    assert!(err.contains("config.toml"), "{err}");
}
