//! The `agsc` command line: output contracts and error messages.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn agsc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args(args)
        .output()
        .expect("run agsc")
}

fn episode(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/episodes")
        .join(name)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("agsc-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn replay_json_is_one_object_with_exactly_the_keys() {
    let f = episode("ncsu-pretrained-best.csv");
    let o = agsc(&[
        "replay",
        "--campus",
        "ncsu",
        "--actions",
        f.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(out.lines().count(), 1, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        ["campus", "kappa", "lambda", "psi", "returns", "sigma", "xi"]
    );
    assert_eq!(obj["campus"], "ncsu");
    assert!((obj["lambda"].as_f64().unwrap() - 6.293764107417348).abs() < 1e-9);
    assert_eq!(obj["returns"].as_array().unwrap().len(), 4);
}

#[test]
fn replay_text_names_the_metrics() {
    let f = episode("purdue-scripted-a.csv");
    let o = agsc(&[
        "replay",
        "--campus",
        "purdue",
        "--actions",
        f.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.contains("lambda  0.7220175707"), "{out}");
}

fn replay_err(text: &str, name: &str) -> String {
    let p = tmp_file(name, text);
    let o = agsc(&[
        "replay",
        "--campus",
        "purdue",
        "--actions",
        p.to_str().unwrap(),
        "--json",
    ]);
    assert!(!o.status.success());
    assert!(o.stdout.is_empty(), "nothing on stdout on error");
    stderr(&o)
}

#[test]
fn replay_errors_name_row_and_column() {
    let good = std::fs::read_to_string(episode("purdue-scripted-b.csv")).unwrap();
    let lines: Vec<&str> = good.lines().collect();

    let e = replay_err(
        &good.replacen("t,uav1_heading", "t,uav_heading", 1),
        "hdr.csv",
    );
    assert!(e.contains("line 1") && e.contains("header"), "{e}");

    let mut bad = lines.clone();
    let row5 = bad[5].replacen(",1,", ",x1,", 1);
    bad[5] = &row5;
    let e = replay_err(&bad.join("\n"), "num.csv");
    assert!(
        e.contains("line 6") && e.contains("uav1_speed") && e.contains("x1"),
        "{e}"
    );

    let e = replay_err(&lines[..60].join("\n"), "short.csv");
    assert!(
        e.contains("expected 100 action rows") && e.contains("found 59"),
        "{e}"
    );

    // ugv1 sits in the sink node 5030761238 from slot 2 on: only "stay" (0) is valid.
    let mut bad = lines.clone();
    let fields: Vec<&str> = bad[3].split(',').collect();
    assert_eq!(fields[5], "0");
    let row = format!("{},3,{}", fields[..5].join(","), fields[6]);
    bad[3] = &row;
    let e = replay_err(&bad.join("\n"), "masked.csv");
    assert!(
        e.contains("line 4") && e.contains("ugv1_choice") && e.contains("masked"),
        "{e}"
    );

    let mut bad = lines.clone();
    let fields: Vec<&str> = bad[10].split(',').collect();
    let row = format!("{},{},12", fields[..5].join(","), fields[5]);
    bad[10] = &row;
    let e = replay_err(&bad.join("\n"), "range.csv");
    assert!(
        e.contains("line 11") && e.contains("ugv2_choice") && e.contains("out of range"),
        "{e}"
    );

    let o = agsc(&[
        "replay",
        "--campus",
        "purdue",
        "--actions",
        "/nonexistent/a.csv",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/a.csv"));
}

#[test]
fn bad_flags_are_clear_errors() {
    let o = agsc(&["replay", "--campus", "mars", "--actions", "x.csv"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("mars") && e.contains("purdue"), "{e}");
    let o = agsc(&["info", "--profile", "fast"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("fast"));
}

#[test]
fn info_reports_the_scenario() {
    let o = agsc(&["info", "--campus", "ncsu", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["max_x"], 2718.0);
    assert_eq!(v["max_y"], 3255.0);
    assert_eq!(v["obs_range"], 679.5);
    assert_eq!(v["ugv_start_node"], 195574308u64);
    assert_eq!(v["obs_dim"], 316);
    assert_eq!(v["grid_nodes"], 148);
    let o = agsc(&["info", "--campus", "purdue"]);
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("4764229184") && text.contains("1221"),
        "{text}"
    );
}

#[test]
fn data_dir_errors_name_the_file() {
    let dir = std::env::temp_dir().join(format!("agsc-cli-data-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/purdue");
    for f in ["map.graphml", "pair_dis_dict_grid200.json"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    std::fs::write(
        dir.join("human.csv"),
        "id,t,px,py,pz,theta\n0.0,0.0,1.0,oops,0.0,0.0\n",
    )
    .unwrap();
    let o = agsc(&["info", "--data-dir", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("human.csv") && e.contains("line 2"), "{e}");
    std::fs::remove_file(dir.join("human.csv")).unwrap();
    let o = agsc(&["info", "--data-dir", dir.to_str().unwrap()]);
    assert!(stderr(&o).contains("human.csv"), "{}", stderr(&o));
}

fn tmp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A tiny but complete h/i-MADRL configuration (3 updates of 4 envs × 40 steps).
/// A tiny run. Constant learning rates: the resume test continues a run to a larger budget,
/// which equals a straight run only when no schedule depends on the budget (the default
/// `linear` one does; `a_linear_schedule_continued_to_a_larger_budget_is_announced`).
const SMALL: &str = "envs = 4\nt_horizon = 160\nsteps = 480\nwidth = 24\nk_epochs = 2\nminibatch = 32\nw_epochs = 1\neoi_width = 16\ncheckpoint_every = 1\nlr_schedule = \"constant\"\n";

/// A log line without its wall-clock fields.
fn log_without_timing(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let o = v.as_object_mut().unwrap();
            for k in ["rollout_s", "update_s", "transitions_per_s"] {
                o.remove(k).unwrap();
            }
            v
        })
        .collect()
}

/// The default learning-rate schedule anneals over the budget, so continuing a finished run to a
/// larger `--steps` gives another run than training at that budget from the start: `train`
/// says so on stderr and goes on; with constant rates it stays silent.
#[test]
fn a_linear_schedule_continued_to_a_larger_budget_is_announced() {
    for (schedule, announced) in [("linear", true), ("constant", false)] {
        let text = SMALL.replace(
            "lr_schedule = \"constant\"",
            &format!("lr_schedule = \"{schedule}\""),
        );
        let cfg = tmp_file(&format!("small-{schedule}.toml"), &text);
        let dir = tmp_dir(&format!("extend-{schedule}"));
        let o = agsc(&[
            "train",
            "--config",
            cfg.to_str().unwrap(),
            "--steps",
            "160",
            "--out",
            dir.to_str().unwrap(),
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = agsc(&[
            "train",
            "--resume",
            dir.to_str().unwrap(),
            "--steps",
            "320",
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let e = stderr(&o);
        assert_eq!(
            e.contains("will differ from one trained with --steps 320"),
            announced,
            "{e}"
        );
        assert_eq!(log_without_timing(&dir).len(), 2);
    }
}

#[test]
fn train_resume_eval_and_saved_actions_replay_exactly() {
    let cfg = tmp_file("small.toml", SMALL);
    let cfg = cfg.to_str().unwrap();
    // Straight run of 3 updates.
    let a = tmp_dir("straight");
    let o = agsc(&[
        "train",
        "--config",
        cfg,
        "--out",
        a.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(a.join("config.toml").exists() && a.join("checkpoint.bin").exists());
    // 2 updates, then resume to 3.
    let b = tmp_dir("resumed");
    let o = agsc(&[
        "train",
        "--config",
        cfg,
        "--steps",
        "320",
        "--out",
        b.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(log_without_timing(&b).len(), 2);
    // As if the process died after logging update 3 but before its checkpoint: the resumed run
    // redoes update 3 and its log must not hold it twice.
    let log = std::fs::read_to_string(b.join("log.jsonl")).unwrap();
    let stale = log
        .lines()
        .last()
        .unwrap()
        .replacen("\"update\":2", "\"update\":3", 1);
    std::fs::write(b.join("log.jsonl"), format!("{log}{stale}\n")).unwrap();
    let o = agsc(&[
        "train",
        "--resume",
        b.to_str().unwrap(),
        "--steps",
        "480",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (la, lb) = (log_without_timing(&a), log_without_timing(&b));
    assert_eq!(la.len(), 3);
    assert_eq!(la, lb);
    let (_, sa) = agsc_train::learn::checkpoint::read(&a.join("checkpoint.bin")).unwrap();
    let (_, sb) = agsc_train::learn::checkpoint::read(&b.join("checkpoint.bin")).unwrap();
    assert!(sa == sb, "final states differ");
    // The policy files of the interrupted run are byte-identical too.
    for f in ["best-policy.bin", "final-policy.bin"] {
        let (pa, pb) = (std::fs::read(a.join(f)), std::fs::read(b.join(f)));
        assert!(
            pa.is_ok() && pa.as_ref().ok() == pb.as_ref().ok(),
            "{f} differs"
        );
    }
    let (_, fin) = agsc_train::run::snapshot::read(&a.join("final-policy.bin")).unwrap();
    assert_eq!(fin.updates, 3);
    let actors: Vec<_> = sa.agents.iter().map(|g| &g.actor).collect();
    assert!(
        fin.actors.iter().map(|s| &s.actor).eq(actors),
        "final policy ≠ checkpoint actors"
    );
    let (_, best) = agsc_train::run::snapshot::read(&a.join("best-policy.bin")).unwrap();
    assert!(best.episode_return.is_some_and(|r| r.is_finite()) && best.updates <= 3);
    // Resuming with a contradicting flag is refused.
    let o = agsc(&[
        "train",
        "--resume",
        b.to_str().unwrap(),
        "--algo",
        "ippo",
        "--quiet",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--algo"), "{}", stderr(&o));
    // A second fresh run into the same directory is refused.
    let o = agsc(&[
        "train",
        "--config",
        cfg,
        "--out",
        a.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("--resume"),
        "{}",
        stderr(&o)
    );

    // Eval: JSON contract, and the saved deterministic episode replays to the same numbers.
    let actions = a.join("det.csv");
    let o = agsc(&[
        "eval",
        "--run",
        a.to_str().unwrap(),
        "--episodes",
        "3",
        "--json",
        "--save-actions",
        actions.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(out.lines().count(), 1);
    let ev: serde_json::Value = serde_json::from_str(&out).unwrap();
    let mut keys: Vec<&str> = ev.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "campus",
            "episodes",
            "kappa",
            "lambda",
            "lambda_mean",
            "lambda_std",
            "psi",
            "returns",
            "sigma",
            "uniform_heading_slots",
            "xi"
        ]
    );
    assert_eq!(ev["episodes"], 3);
    // One count per UAV, each at most the episode's 100 slots.
    let uniform = ev["uniform_heading_slots"].as_array().unwrap();
    assert_eq!(uniform.len(), 2);
    assert!(uniform.iter().all(|c| c.as_u64().is_some_and(|c| c <= 100)));
    let o = agsc(&[
        "replay",
        "--campus",
        "purdue",
        "--actions",
        actions.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rp: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in ["campus", "psi", "sigma", "xi", "kappa", "lambda", "returns"] {
        assert_eq!(ev[k], rp[k], "{k}");
    }
    // The final policy file holds the checkpoint's actors: both evaluate identically.
    let ev_of = |policy: &str| {
        let o = agsc(&[
            "eval",
            "--run",
            a.to_str().unwrap(),
            "--policy",
            policy,
            "--episodes",
            "2",
            "--json",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    assert_eq!(ev_of("final"), ev_of("checkpoint"));
    // --det-rule: the default is the flown rule; another rule flies other actions, which the
    // saved action file records (it replays to the reported numbers); the onboard runtime
    // refuses it (a blob states its own rule).
    let det_with = |rule: &str, save: &Path| {
        let o = agsc(&[
            "eval",
            "--run",
            a.to_str().unwrap(),
            "--det-rule",
            rule,
            "--episodes",
            "0",
            "--json",
            "--save-actions",
            save.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let flown = det_with("circular-mean", &a.join("cm.csv"));
    assert_eq!(flown["lambda"], ev["lambda"]);
    assert_eq!(
        std::fs::read(a.join("cm.csv")).unwrap(),
        std::fs::read(&actions).unwrap()
    );
    let mode = det_with("mode", &a.join("mode.csv"));
    assert_ne!(
        std::fs::read(a.join("mode.csv")).unwrap(),
        std::fs::read(&actions).unwrap(),
        "the Beta mode flew the circular mean's actions"
    );
    let o = agsc(&[
        "replay",
        "--campus",
        "purdue",
        "--actions",
        a.join("mode.csv").to_str().unwrap(),
        "--json",
    ]);
    let rp: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(rp["lambda"], mode["lambda"]);
    let o = agsc(&[
        "eval",
        "--run",
        a.to_str().unwrap(),
        "--det-rule",
        "mean",
        "--runtime",
        "f32",
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("--det-rule"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

/// Without `--policy`, `eval` and `export` take the validated actors when the run has them
/// (and say so on stderr), else the final ones: what a user evaluates by default is what they
/// flash by default.
#[test]
fn eval_and_export_default_to_the_validated_actors() {
    let cfg = tmp_file(
        "validated.toml",
        &format!("{SMALL}validate_every = 1\nvalidation_episodes = 1\n"),
    );
    let run = tmp_dir("validated");
    let r = run.to_str().unwrap();
    let o = agsc(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        r,
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run.join("validated-policy.bin").is_file());
    let eval = |policy: Option<&str>| {
        let mut args = vec!["eval", "--run", r, "--episodes", "1", "--json"];
        if let Some(p) = policy {
            args.extend(["--policy", p]);
        }
        let o = agsc(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let note = stderr(&o);
        (String::from_utf8(o.stdout).unwrap(), note)
    };
    let export = |policy: Option<&str>, out: &str| {
        let dir = run.join(out);
        let mut args = vec!["export", "--run", r, "--format", "f32", "--out"];
        args.push(dir.to_str().unwrap());
        if let Some(p) = policy {
            args.extend(["--policy", p]);
        }
        let o = agsc(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        (
            std::fs::read(dir.join("uav1.f32.blob")).unwrap(),
            stderr(&o),
        )
    };
    let (default, note) = eval(None);
    assert_eq!(default, eval(Some("validated")).0);
    assert!(note.contains("validated-policy.bin"), "{note}");
    let (blob, note) = export(None, "default");
    assert_eq!(blob, export(Some("validated"), "validated").0);
    assert!(note.contains("validated-policy.bin"), "{note}");
    // An explicit choice is not announced.
    assert!(!eval(Some("final")).1.contains("actors:"));
    // A run without validated actors (trained without validation, or before it existed).
    std::fs::remove_file(run.join("validated-policy.bin")).unwrap();
    let (default, note) = eval(None);
    assert_eq!(default, eval(Some("final")).0);
    assert!(note.contains("final-policy.bin"), "{note}");
    let (blob, _) = export(None, "default-final");
    assert_eq!(blob, export(Some("final"), "final").0);
}

#[test]
fn train_and_eval_errors_name_the_file() {
    let bad = tmp_file("bad.toml", "envs = 4\nnot_a_key = 1\n");
    let o = agsc(&["train", "--config", bad.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("bad.toml") && e.contains("not_a_key"), "{e}");
    let o = agsc(&["train", "--config", "/nonexistent/x.toml", "--quiet"]);
    assert!(!o.status.success() && stderr(&o).contains("/nonexistent/x.toml"));
    let inconsistent = tmp_file("odd.toml", "envs = 3\n");
    let o = agsc(&[
        "train",
        "--config",
        inconsistent.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("t_horizon"),
        "{}",
        stderr(&o)
    );
    let o = agsc(&["train", "--algo", "nope"]);
    assert!(!o.status.success() && stderr(&o).contains("nope"));
    let empty = tmp_dir("empty");
    std::fs::create_dir_all(&empty).unwrap();
    // The default is the final policy.
    let o = agsc(&["eval", "--run", empty.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("final-policy.bin"), "{}", stderr(&o));
    let o = agsc(&["eval", "--run", empty.to_str().unwrap(), "--policy", "best"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("best-policy.bin"), "{}", stderr(&o));
    let o = agsc(&[
        "eval",
        "--run",
        empty.to_str().unwrap(),
        "--policy",
        "best-ish",
    ]);
    assert!(!o.status.success() && stderr(&o).contains("best-ish"));
    std::fs::write(empty.join("checkpoint.bin"), b"AGSCCKPT garbage").unwrap();
    // A run with only a checkpoint is pointed at `--policy checkpoint` …
    let o = agsc(&["eval", "--run", empty.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("final-policy.bin") && e.contains("--policy checkpoint"),
        "{e}"
    );
    // … which reports the corrupt file.
    let o = agsc(&[
        "eval",
        "--run",
        empty.to_str().unwrap(),
        "--policy",
        "checkpoint",
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("checkpoint.bin") && e.contains("corrupt"), "{e}");
    std::fs::write(
        empty.join("final-policy.bin"),
        b"AGSCPLCY\x01\0\0\0 truncated",
    )
    .unwrap();
    let o = agsc(&["eval", "--run", empty.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("final-policy.bin") && e.contains("corrupt"),
        "{e}"
    );
    let o = agsc(&["train", "--resume", empty.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success() && stderr(&o).contains("checkpoint.bin"));
    std::fs::remove_dir_all(&empty).unwrap();
}

// ---- issue 9 item 16: error messages ------------------------------------------------------

/// Each cause is printed once ("Is a directory" used to appear twice, "UGV choice … is out of
/// range" three times).
#[test]
fn errors_print_each_cause_once() {
    let dir = std::env::temp_dir();
    let o = agsc(&["replay", "--actions", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert_eq!(e.matches("Is a directory").count(), 1, "{e}");
    let good = std::fs::read_to_string(episode("purdue-scripted-a.csv")).unwrap();
    let mut lines: Vec<String> = good.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[3].split(',').map(String::from).collect();
    let last = cells.len() - 1;
    cells[last] = "10".into();
    lines[3] = cells.join(",");
    let e = replay_err(&(lines.join("\n") + "\n"), "choice10.csv");
    assert_eq!(e.matches("out of range").count(), 1, "{e}");
}

/// A huge one-line file is quoted as a short excerpt, not whole.
#[test]
fn errors_quote_excerpts_of_huge_lines() {
    let line = "x".repeat(1 << 20);
    let e = replay_err(&line, "huge.csv");
    assert!(e.len() < 2000, "{} bytes of stderr", e.len());
    assert!(
        e.contains("1048576 characters"),
        "{}",
        &e[..e.len().min(400)]
    );
}

/// An action file with a UTF-8 byte-order mark is accepted, like `human.csv`.
#[test]
fn action_files_with_a_bom_are_accepted() {
    let good = std::fs::read_to_string(episode("purdue-scripted-a.csv")).unwrap();
    let p = tmp_file("bom.csv", &format!("\u{feff}{good}"));
    let o = agsc(&["replay", "--actions", p.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let plain = agsc(&[
        "replay",
        "--actions",
        episode("purdue-scripted-a.csv").to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(o.stdout, plain.stdout);
}

/// An endless input is refused after a bounded read (`--actions /dev/zero` used to grow to
/// gigabytes before failing).
#[test]
fn endless_inputs_are_refused_after_a_bounded_read() {
    if !Path::new("/dev/zero").exists() {
        return;
    }
    let t = std::time::Instant::now();
    let o = agsc(&["replay", "--actions", "/dev/zero"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("/dev/zero") && e.contains("larger than"), "{e}");
    assert!(t.elapsed() < std::time::Duration::from_secs(20));
}

/// Issue 9 item 7: `agsc fly --slots 0` flies nothing and returns at once (it used to decide
/// once and then wait forever), and with no server `fly` gives up after `--timeout`.
#[test]
fn fly_with_zero_slots_or_no_server_returns() {
    let run = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/ncsu/hi-madrl-example");
    let blob = std::env::temp_dir().join(format!("agsc-cli-fly-{}.blob", std::process::id()));
    let o = agsc(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--agent",
        "0",
        "--format",
        "f32",
        "--out",
        blob.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Nobody listens on this port: nothing must be needed from it.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = format!("udpout:{}", silent.local_addr().unwrap());
    let t = std::time::Instant::now();
    let o = agsc(&[
        "fly",
        "--policy",
        blob.to_str().unwrap(),
        "--connect",
        &to,
        "--slots",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing to fly"), "{}", stderr(&o));
    let mut buf = [0u8; 512];
    silent.set_nonblocking(true).unwrap();
    assert!(silent.recv(&mut buf).is_err(), "--slots 0 sent something");
    let o = agsc(&[
        "fly",
        "--policy",
        blob.to_str().unwrap(),
        "--connect",
        &to,
        "--timeout",
        "0.5",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no MAVLink message"), "{}", stderr(&o));
    assert!(t.elapsed() < std::time::Duration::from_secs(20));
    let _ = std::fs::remove_file(&blob);
}

/// Issue 9 item 15: `agsc sitl --help` and docs/mavlink.md number the vehicles the same way
/// (0-based k, uav1 on udp-base), the MAVLink 1 remark is the measured one, and the heading
/// convention the yaw sentence relies on is stated.
#[test]
fn sitl_help_and_the_contract_agree() {
    let o = agsc(&["sitl", "--help"]);
    let help = String::from_utf8_lossy(&o.stdout).into_owned();
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/mavlink.md"))
            .unwrap();
    assert!(
        help.contains("udp-base + k)") && help.contains("k = 0 for uav1"),
        "{help}"
    );
    assert!(!help.contains("k - 1"), "{help}");
    assert!(doc.contains("(udp_base + k)") && doc.contains("k = 0 for uav1"));
    assert!(!doc.contains("pymavlink without `MAVLINK20=1`"));
    assert!(doc.contains("UNKNOWN_350") && doc.contains("switches itself to MAVLink 2"));
    assert!(doc.contains("h = (−θ) mod 2π"));
}

/// Issue 9 item 5: an ncsu blob flown against a purdue `agsc sitl` is refused by `agsc fly`
/// (it used to fly without a word), before any setpoint.
#[test]
fn fly_refuses_a_blob_of_another_campus_than_the_servers() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let run = Path::new(env!("CARGO_MANIFEST_DIR")).join("../results/ncsu/hi-madrl-example");
    let blob = std::env::temp_dir().join(format!("agsc-cli-ncsu-{}.blob", std::process::id()));
    let o = agsc(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--agent",
        "0",
        "--format",
        "f32",
        "--out",
        blob.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut sitl = Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args([
            "sitl",
            "--campus",
            "purdue",
            "--udp-base",
            "0",
            "--offboard-base",
            "0",
            "--gcs-port",
            "0",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(sitl.stderr.take().unwrap());
    let mut line = String::new();
    let addr = loop {
        line.clear();
        assert!(err.read_line(&mut line).unwrap() > 0, "agsc sitl exited");
        if let Some(a) = line.trim().split("udp ").nth(1) {
            break a.to_string();
        }
    };
    std::thread::spawn(move || {
        let mut rest = String::new();
        let _ = std::io::Read::read_to_string(&mut err, &mut rest);
    });
    let o = agsc(&[
        "fly",
        "--policy",
        blob.to_str().unwrap(),
        "--connect",
        &format!("udpout:{addr}"),
        "--timeout",
        "10",
    ]);
    let _ = sitl.kill();
    let _ = sitl.wait();
    let _ = std::fs::remove_file(&blob);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("mission differs") && e.contains("campus"), "{e}");
    // No decision was made (each is printed as "slot … ms: …").
    assert!(!e.contains(" ms: "), "{e}");
}
