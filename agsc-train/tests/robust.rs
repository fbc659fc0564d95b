//! Issue 9: the trainer refuses bad input loudly and loses nothing (run-directory lock,
//! non-finite runs, resume budgets, bounded counts, file kinds in messages).

use std::path::{Path, PathBuf};

use agsc_core::{Campus, Profile};
use agsc_train::learn::checkpoint::CHECKPOINT_FILE;
use agsc_train::learn::config::{Algo, TrainConfig};
use agsc_train::learn::eval::{eval_run_dir, evaluate};
use agsc_train::learn::train::{train_command, TrainError, TrainRequest, Trainer};
use agsc_train::run::snapshot::{self, Snapshot};
use agsc_train::run::{prepare_run_dir, RunError, RunLock, Which};
use agsc_train::scenario::load_env;

fn small() -> TrainConfig {
    TrainConfig {
        algo: Algo::Ippo,
        envs: 2,
        t_horizon: 2 * 16,
        steps: 2 * 16 * 2,
        width: 16,
        k_epochs: 1,
        minibatch: 16,
        w_epochs: 1,
        eoi_width: 8,
        eoi_minibatch: 16,
        checkpoint_every: 1,
        ..TrainConfig::default()
    }
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-robust-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn config_file(dir: &Path, cfg: &TrainConfig) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("in.toml");
    std::fs::write(&p, cfg.to_toml()).unwrap();
    p
}

fn request(out: &Path, config: &Path) -> TrainRequest {
    TrainRequest {
        out: Some(out.to_path_buf()),
        config: Some(config.to_path_buf()),
        ..TrainRequest::default()
    }
}

/// Item 2: a second trainer on a run directory held by another is refused, naming the holder,
/// and the directory is left as the first one has it.
#[test]
fn a_second_trainer_on_a_locked_run_directory_is_refused() {
    let base = tmp_dir("lock");
    let out = base.join("run");
    let cfg = config_file(&base, &small());
    std::fs::create_dir_all(&out).unwrap();
    let held = RunLock::acquire(&out).unwrap();
    let err = train_command(&request(&out, &cfg)).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, TrainError::Run(RunError::Locked(_))),
        "{err:?}"
    );
    assert!(
        msg.contains(&format!("pid {}", std::process::id())) && msg.contains("in use"),
        "{msg}"
    );
    assert!(!out.join("config.toml").exists() && !out.join("log.jsonl").exists());
    // Resuming is refused the same way.
    let err = train_command(&TrainRequest {
        resume: Some(out.clone()),
        ..TrainRequest::default()
    })
    .unwrap_err();
    assert!(
        matches!(err, TrainError::Run(RunError::Locked(_))),
        "{err:?}"
    );
    drop(held);
    train_command(&request(&out, &cfg)).unwrap();
    assert!(out.join(CHECKPOINT_FILE).exists());
    std::fs::remove_dir_all(&base).unwrap();
}

/// Item 3: a run whose parameters become non-finite stops with a clear error before writing
/// anything of that update; the last good checkpoint and log stay as they were.
#[test]
fn a_run_that_turns_non_finite_stops_and_keeps_the_last_good_checkpoint() {
    let template = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let dir = tmp_dir("nan");
    let mut t = Trainer::new(small(), &template).unwrap();
    prepare_run_dir(&dir, &t.cfg).unwrap();
    t.run(Some(&dir), false).unwrap();
    let ckpt = std::fs::read(dir.join(CHECKPOINT_FILE)).unwrap();
    let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 2);
    // Diverge: an infinite learning rate makes the next update's parameters non-finite (set in
    // the configuration too, which a learning-rate schedule reads at every update).
    t.cfg.steps *= 2;
    t.cfg.actor_lr = f32::INFINITY;
    t.cfg.critic_lr = f32::INFINITY;
    for a in &mut t.agents {
        a.actor_opt.lr = f32::INFINITY;
        a.critic_opt.lr = f32::INFINITY;
    }
    let err = t.run(Some(&dir), false).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            TrainError::NonFinite {
                update: 3,
                kept: 2,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(
        msg.contains("not finite") && msg.contains("update 2"),
        "{msg}"
    );
    assert_eq!(std::fs::read(dir.join(CHECKPOINT_FILE)).unwrap(), ckpt);
    assert_eq!(std::fs::read_to_string(dir.join("log.jsonl")).unwrap(), log);
    // A run that already holds a non-finite parameter does not start.
    let err = t.run(Some(&dir), false).unwrap_err();
    assert!(matches!(err, TrainError::NonFinite { .. }), "{err:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 3: a policy file with a non-finite weight is refused by `eval` (it used to panic in
/// the rollout's Beta sampler); item 16: its errors name a policy file, not a checkpoint.
#[test]
fn a_policy_with_non_finite_weights_is_refused_and_named() {
    let template = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let dir = tmp_dir("nanpolicy");
    let cfg = small();
    let mut t = Trainer::new(cfg.clone(), &template).unwrap();
    prepare_run_dir(&dir, &cfg).unwrap();
    t.agents[0].actor.params[3] = f32::NAN;
    let snap = Snapshot::of(&t.agents, 0, 0, 0, None, None);
    let path = dir.join(Which::Final.file_name());
    snapshot::write(&path, &cfg, &snap).unwrap();
    let e = eval_run_dir(&dir, Which::Final, 1, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("non-finite weight") && e.contains("actor 0"),
        "{e}"
    );
    // Truncated: "corrupt policy file".
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = eval_run_dir(&dir, Which::Final, 1, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("corrupt policy file"), "{e}");
    assert!(!e.contains("checkpoint"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Item 6: `--resume R --steps N` below the run's budget is refused and the run is untouched
/// (it used to exit 0 and rewrite `config.toml` to the lower budget).
#[test]
fn resume_with_a_lower_budget_is_refused_and_changes_nothing() {
    let base = tmp_dir("resume");
    let out = base.join("run");
    let cfg = config_file(&base, &small());
    train_command(&request(&out, &cfg)).unwrap();
    let before: Vec<Vec<u8>> = ["config.toml", "log.jsonl", CHECKPOINT_FILE]
        .iter()
        .map(|f| std::fs::read(out.join(f)).unwrap())
        .collect();
    let err = train_command(&TrainRequest {
        resume: Some(out.clone()),
        steps: Some(16),
        ..TrainRequest::default()
    })
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("--steps 16") && err.contains("untouched"),
        "{err}"
    );
    let after: Vec<Vec<u8>> = ["config.toml", "log.jsonl", CHECKPOINT_FILE]
        .iter()
        .map(|f| std::fs::read(out.join(f)).unwrap())
        .collect();
    assert_eq!(before, after);
    std::fs::remove_dir_all(&base).unwrap();
}

/// Item 9: an absurd episode count is a clear error before anything is allocated (it used to
/// panic with a capacity overflow or abort allocating terabytes).
#[test]
fn absurd_episode_counts_are_refused_before_allocating() {
    let template = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let t = Trainer::new(small(), &template).unwrap();
    for n in [usize::MAX, 1_000_000_000_000] {
        let e = evaluate(&t.agents, &template, n, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--episodes") && e.contains("limit"), "{e}");
    }
}
