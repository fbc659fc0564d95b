//! e-Divert end to end: determinism (threads, seeds), bit-identical resume, the command line
//! (train → eval → replay, resume, refusals) and that a short run beats Random.

use std::path::PathBuf;
use std::process::{Command, Output};

use agsc_core::{Campus, Profile};
use agsc_train::baselines::edivert::config::EDivertConfig;
use agsc_train::baselines::edivert::trainer::{read_checkpoint, EDivert, EDivertLog};
use agsc_train::scenario::load_env;
use agsc_train::sim::Env;

fn env() -> Env {
    load_env(Campus::Purdue, Profile::Reference, None).unwrap()
}

/// Small networks, two workers, updates from the start; 20 transitions per iteration.
fn small() -> EDivertConfig {
    EDivertConfig {
        workers: 2,
        worker_steps: 10,
        batch: 8,
        buffer: 500,
        learning_starts: 100,
        encoder_width: 16,
        lstm_units: 8,
        hidden: 32,
        steps: 600,
        ..EDivertConfig::default()
    }
}

/// A log line without its timings.
fn strip(l: &EDivertLog) -> serde_json::Value {
    let mut v = serde_json::to_value(l).unwrap();
    for k in ["rollout_s", "update_s", "transitions_per_s", "cpu_s"] {
        v.as_object_mut().unwrap().remove(k);
    }
    v
}

fn run(t: &mut EDivert, iterations: usize) -> Vec<serde_json::Value> {
    (0..iterations)
        .filter_map(|_| t.iterate().unwrap())
        .map(|l| strip(&l))
        .collect()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("agsc-edivert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn same_seed_same_run_regardless_of_threads() {
    let template = env();
    let go = |threads: usize, seed: u64| {
        let mut t = EDivert::new(
            EDivertConfig {
                threads,
                seed,
                ..small()
            },
            &template,
        )
        .unwrap();
        let logs = run(&mut t, 12);
        (logs, t.state())
    };
    let a = go(1, 4);
    let b = go(2, 4);
    assert!(!a.0.is_empty() && a.1.updates > 0);
    assert_eq!(a.0, b.0);
    assert!(a.1 == b.1, "states differ between 1 and 2 threads");
    let c = go(2, 5);
    assert_ne!(a.0, c.0, "another seed gives another run");
}

#[test]
fn resume_from_a_checkpoint_is_bit_identical() {
    let template = env();
    let cfg = small();
    // 30 iterations = 300 steps per worker: three episodes each, so the 500-slot buffers wrap
    // and episodes are dropped; the checkpoint after 15 is in the middle of an episode.
    let mut straight = EDivert::new(cfg.clone(), &template).unwrap();
    let logs = run(&mut straight, 30);
    let dir = tmp("resume");
    std::fs::create_dir_all(&dir).unwrap();
    let mut first = EDivert::new(cfg.clone(), &template).unwrap();
    let mut resumed = run(&mut first, 15);
    first.save(&dir).unwrap();
    let before = first.state();
    drop(first);
    let (cfg2, state) = read_checkpoint(&dir.join("checkpoint.bin")).unwrap();
    assert_eq!(cfg2, cfg);
    assert!(state == before, "the checkpoint holds the state");
    assert!(
        state.workers.iter().all(|w| w.builders[0].pending() == 4),
        "mid-episode: the n-step windows are pending"
    );
    let mut second = EDivert::restore(cfg2, state, &template).unwrap();
    assert!(second.state() == before, "restored state differs");
    resumed.extend(run(&mut second, 15));
    assert_eq!(logs, resumed);
    assert!(
        straight.state() == second.state(),
        "states differ after resuming"
    );
    assert!(straight.store.len() == 500 && straight.updates() > 0);
    // A corrupt checkpoint is refused, naming the file.
    let p = dir.join("checkpoint.bin");
    let mut bytes = std::fs::read(&p).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&p, &bytes).unwrap();
    let e = read_checkpoint(&p).unwrap_err().to_string();
    assert!(
        e.contains("checkpoint.bin") && e.contains("checksum"),
        "{e}"
    );
}

fn agsc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args(args)
        .output()
        .expect("run agsc")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_str(&String::from_utf8_lossy(&o.stdout)).unwrap()
}

#[test]
fn train_eval_replay_and_resume_on_the_command_line() {
    let cfg = tmp("small.toml");
    let mut text = small().to_toml();
    text = text.replace("steps = 600\n", "steps = 400\n");
    std::fs::write(&cfg, text).unwrap();
    let dir = tmp("run");
    let _ = std::fs::remove_dir_all(&dir);
    let o = agsc(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--campus",
        "ncsu",
        "--out",
        dir.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in [
        "config.toml",
        "log.jsonl",
        "checkpoint.bin",
        "final-policy.bin",
    ] {
        assert!(dir.join(f).exists(), "missing {f}");
    }
    let lines = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    let last: serde_json::Value = serde_json::from_str(lines.lines().last().unwrap()).unwrap();
    assert_eq!(last["algo"], "e-divert");
    assert!(last["episode"]["lambda"].as_f64().is_some());
    // Eval through the learners' command, and the action file replays exactly.
    let actions = tmp("det.csv");
    let r = json(&agsc(&[
        "eval",
        "--run",
        dir.to_str().unwrap(),
        "--episodes",
        "2",
        "--json",
        "--save-actions",
        actions.to_str().unwrap(),
    ]));
    assert_eq!(r["campus"], "ncsu");
    assert_eq!(r["episodes"], 2);
    let p = json(&agsc(&[
        "replay",
        "--campus",
        "ncsu",
        "--actions",
        actions.to_str().unwrap(),
        "--json",
    ]));
    for key in ["psi", "sigma", "xi", "kappa", "lambda", "returns"] {
        assert_eq!(r[key], p[key], "{key}");
    }
    // The same evaluation again gives the same numbers; the checkpoint's actors are the final.
    let again = json(&agsc(&[
        "eval",
        "--run",
        dir.to_str().unwrap(),
        "--episodes",
        "2",
        "--json",
        "--policy",
        "checkpoint",
    ]));
    assert_eq!(r, again);
    // Resume with a larger budget continues the same run.
    let o = agsc(&[
        "train",
        "--resume",
        dir.to_str().unwrap(),
        "--steps",
        "600",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let n = std::fs::read_to_string(dir.join("log.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert!(n > lines.lines().count());
    // A lower budget is refused, as for the learners, and leaves the run as it was (it used to
    // be accepted and rewrite `config.toml` to the lower budget).
    let kept: Vec<Vec<u8>> = ["config.toml", "log.jsonl", "checkpoint.bin"]
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap())
        .collect();
    let o = agsc(&[
        "train",
        "--resume",
        dir.to_str().unwrap(),
        "--steps",
        "200",
        "--quiet",
    ]);
    assert!(
        !o.status.success()
            && stderr(&o).contains("--steps 200")
            && stderr(&o).contains("untouched"),
        "{}",
        stderr(&o)
    );
    let now: Vec<Vec<u8>> = ["config.toml", "log.jsonl", "checkpoint.bin"]
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap())
        .collect();
    assert!(kept == now, "a refused resume changed the run");
    let o = agsc(&["train", "--resume", dir.to_str().unwrap(), "--seed", "9"]);
    assert!(
        !o.status.success() && stderr(&o).contains("--seed"),
        "{}",
        stderr(&o)
    );
    let o = agsc(&["train", "--resume", dir.to_str().unwrap(), "--num-uav", "3"]);
    assert!(
        !o.status.success() && stderr(&o).contains("scenario"),
        "{}",
        stderr(&o)
    );
    // Scenario flags reach the configuration (and so the environment) of a fresh run.
    let three = tmp("three-uavs");
    let _ = std::fs::remove_dir_all(&three);
    let o = agsc(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "100",
        "--num-uav",
        "3",
        "--out",
        three.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let written = std::fs::read_to_string(three.join("config.toml")).unwrap();
    assert!(written.contains("[scenario]\nnum_uav = 3"), "{written}");
    let r = json(&agsc(&[
        "eval",
        "--run",
        three.to_str().unwrap(),
        "--episodes",
        "0",
        "--json",
    ]));
    assert_eq!(r["returns"].as_array().unwrap().len(), 5, "3 UAVs + 2 UGVs");
    // Refusals: onboard runtime and export (the LSTM has no blob form), eval --algo e-divert.
    let o = agsc(&["eval", "--run", dir.to_str().unwrap(), "--runtime", "int8"]);
    assert!(
        !o.status.success() && stderr(&o).contains("LSTM"),
        "{}",
        stderr(&o)
    );
    let out = tmp("blobs");
    let o = agsc(&[
        "export",
        "--run",
        dir.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("e-Divert"),
        "{}",
        stderr(&o)
    );
    let o = agsc(&["eval", "--algo", "e-divert", "--campus", "purdue"]);
    assert!(
        !o.status.success() && stderr(&o).contains("--run"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn configuration_keys_that_do_not_apply_are_refused() {
    let write = |name: &str, text: &str| {
        let p = tmp(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let out = tmp("never");
    let run = |cfg: &PathBuf, algo: Option<&str>| {
        let mut a = vec!["train", "--config", cfg.to_str().unwrap()];
        if let Some(x) = algo {
            a.extend(["--algo", x]);
        }
        a.extend(["--out", out.to_str().unwrap(), "--quiet", "--steps", "10"]);
        agsc(&a)
    };
    // A PPO learner's key in an e-Divert configuration.
    let p = write("learner-key.toml", "k_epochs = 4\n");
    let o = run(&p, Some("e-divert"));
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("learner-key.toml") && e.contains("k_epochs"),
        "{e}"
    );
    // A typo, with the file naming e-divert.
    let p = write("typo.toml", "algo = \"e-divert\"\ntua = 0.1\n");
    let o = run(&p, None);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("tua") && e.contains("typo.toml"),
        "{e}"
    );
    // An e-Divert key in a learner's configuration.
    let p = write("ed-key.toml", "n_step = 3\n");
    let o = run(&p, Some("ippo"));
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("n_step"), "{e}");
    // --algo contradicting the file.
    let p = write("contra.toml", "algo = \"e-divert\"\n");
    let o = run(&p, Some("mappo"));
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("contra.toml"), "{e}");
    // Out of range.
    let p = write("range.toml", "per_alpha = -1.0\n");
    let o = run(&p, Some("e-divert"));
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("per_alpha"), "{e}");
    assert!(!out.join("checkpoint.bin").exists());
}

/// A 20k-transition run (published settings except the head width, 128 instead of 600, to fit
/// the time budget: ≈ 26 CPU-seconds in release) beats Random. The trained policy is
/// MADDPG's stochastic one, so its 10-episode stochastic λ is asserted against the committed
/// Random mean (results/purdue/random/eval.json, 1.59) with a 30 % margin; measured for seeds
/// 0 / 1: 2.71 / 2.41 (deterministic episode 1.12 / 2.17, printed, not asserted: this early
/// the mean action of one seed can still be worse than random).
#[test]
fn a_short_run_beats_random() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/purdue/random/eval.json");
    let random: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let random = random["lambda_mean"].as_f64().unwrap();
    let template = env();
    let cfg = EDivertConfig {
        hidden: 128,
        steps: 20_000,
        ..EDivertConfig::default()
    };
    let mut t = EDivert::new(cfg.clone(), &template).unwrap();
    t.run(None, false).unwrap();
    assert_eq!(t.total_steps(), 20_000);
    let dir = tmp("short");
    std::fs::create_dir_all(&dir).unwrap();
    agsc_train::baselines::edivert::trainer::write_policy(
        &dir.join("final-policy.bin"),
        &cfg,
        &t.snapshot(None, None),
    )
    .unwrap();
    std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
    let r = agsc_train::baselines::edivert::eval::eval_run_dir(
        &dir,
        agsc_train::run::Which::Final,
        10,
        None,
    )
    .unwrap();
    // e-Divert keeps no validated policy: asking for one names the choices it has.
    let e = agsc_train::baselines::edivert::eval::eval_run_dir(
        &dir,
        agsc_train::run::Which::Validated,
        0,
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("not validated") && e.contains("--policy final"),
        "{e}"
    );
    let stochastic = r.lambda_mean.unwrap();
    eprintln!(
        "random λ {random:.3}; e-Divert after 20k transitions: deterministic {:.3}, \
         stochastic {stochastic:.3} ± {:.3}",
        r.lambda,
        r.lambda_std.unwrap()
    );
    assert!(
        stochastic > 1.3 * random,
        "stochastic λ {stochastic} vs random {random}"
    );
}
