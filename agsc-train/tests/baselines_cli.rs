//! `agsc eval --algo random|shortest-path`: the report, the replayable action file, and the
//! refusals of names and parameters that do not apply.

use std::path::PathBuf;
use std::process::{Command, Output};

fn agsc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args(args)
        .output()
        .expect("run agsc")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("agsc-baselines-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 1, "{out}");
    serde_json::from_str(&out).unwrap()
}

/// Evaluates, then replays the saved action file and compares every replay key.
fn eval_and_replay(campus: &str, args: &[&str], file: &str) -> serde_json::Value {
    let actions = tmp(file);
    let mut all = vec!["eval", "--campus", campus, "--json", "--save-actions"];
    all.push(actions.to_str().unwrap());
    all.extend_from_slice(args);
    let report = json(&agsc(&all));
    let replayed = json(&agsc(&[
        "replay",
        "--campus",
        campus,
        "--actions",
        actions.to_str().unwrap(),
        "--json",
    ]));
    for key in ["campus", "psi", "sigma", "xi", "kappa", "lambda", "returns"] {
        assert_eq!(report[key], replayed[key], "{key}");
    }
    for key in ["episodes", "lambda_mean", "lambda_std", "algo"] {
        assert!(report.get(key).is_some(), "missing {key}: {report}");
    }
    report
}

#[test]
fn random_report_replays_and_is_seeded() {
    let a = eval_and_replay("ncsu", &["--algo", "random", "--episodes", "4"], "r1.csv");
    assert_eq!(
        (a["algo"].as_str(), a["episodes"].as_u64()),
        (Some("random"), Some(4))
    );
    let b = eval_and_replay("ncsu", &["--algo", "random", "--episodes", "4"], "r2.csv");
    assert_eq!(a, b);
    assert_eq!(
        std::fs::read_to_string(tmp("r1.csv")).unwrap(),
        std::fs::read_to_string(tmp("r2.csv")).unwrap()
    );
}

#[test]
fn shortest_path_report_replays_and_reports_the_plan() {
    let cfg = tmp("ga.toml");
    std::fs::write(&cfg, "population = 40\nelites = 5\nmax_generations = 50\n").unwrap();
    let r = eval_and_replay(
        "purdue",
        &[
            "--algo",
            "shortest-path",
            "--episodes",
            "2",
            "--config",
            cfg.to_str().unwrap(),
        ],
        "sp.csv",
    );
    assert_eq!(r["algo"], "shortest-path");
    assert_eq!(r["ga"]["population"], 40);
    assert!(r["plan_seconds"].as_f64().unwrap() >= 0.0);
    let tours = r["tours"].as_array().unwrap();
    assert_eq!(tours.len(), 4);
    assert!(tours.iter().all(|t| t["length_m"].as_f64().unwrap() > 0.0));
}

#[test]
fn names_and_parameters_that_do_not_apply_are_refused() {
    for algo in ["random", "shortest-path"] {
        let o = agsc(&[
            "train", "--algo", algo, "--campus", "purdue", "--steps", "1",
        ]);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(e.contains(algo) && e.contains("agsc eval --algo"), "{e}");
    }
    let o = agsc(&["eval", "--algo", "ippo", "--campus", "purdue"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--run"), "{}", stderr(&o));
    let o = agsc(&["eval", "--algo", "random"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--campus"), "{}", stderr(&o));

    let bad_key = tmp("bad-key.toml");
    std::fs::write(&bad_key, "k_epochs = 4\n").unwrap();
    let bad_range = tmp("bad-range.toml");
    std::fs::write(&bad_range, "elites = 300\n").unwrap();
    for (file, key) in [(&bad_key, "k_epochs"), (&bad_range, "elites")] {
        let o = agsc(&[
            "eval",
            "--algo",
            "shortest-path",
            "--campus",
            "ncsu",
            "--config",
            file.to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(e.contains(file.to_str().unwrap()) && e.contains(key), "{e}");
    }
    let o = agsc(&[
        "eval",
        "--algo",
        "random",
        "--campus",
        "ncsu",
        "--config",
        bad_range.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no parameters"), "{}", stderr(&o));
}

/// `agsc eval --algo` takes the scenario flags of `agsc eval --run`: the baselines plan and fly
/// in the changed scenario (here 3 UAVs, 1 UGV, 2 subchannels, SINR threshold 0.6), the report
/// records the overrides, and the action file replays under the same flags.
#[test]
fn baselines_run_in_overridden_scenarios() {
    let cfg = tmp("ga-small.toml");
    std::fs::write(&cfg, "population = 30\nelites = 4\nmax_generations = 30\n").unwrap();
    let flags = [
        "--num-uav",
        "3",
        "--num-ugv",
        "1",
        "--num-subchannel",
        "2",
        "--sinr-threshold",
        "0.6",
    ];
    for (algo, extra) in [
        ("random", vec![]),
        ("shortest-path", vec!["--config", cfg.to_str().unwrap()]),
    ] {
        let actions = tmp(&format!("{algo}-u3g1.csv"));
        let mut args = vec![
            "eval",
            "--algo",
            algo,
            "--campus",
            "purdue",
            "--episodes",
            "2",
            "--json",
            "--save-actions",
            actions.to_str().unwrap(),
        ];
        args.extend_from_slice(&extra);
        args.extend_from_slice(&flags);
        let r = json(&agsc(&args));
        assert_eq!(r["returns"].as_array().unwrap().len(), 4, "{r}");
        assert_eq!(r["scenario"]["num_uav"], 3, "{r}");
        assert_eq!(r["scenario"]["sinr_threshold"], 0.6, "{r}");
        if algo == "shortest-path" {
            assert_eq!(r["tours"].as_array().unwrap().len(), 4);
        }
        let header = std::fs::read_to_string(&actions).unwrap();
        let header = header.lines().next().unwrap().to_string();
        assert!(
            header.contains("uav3_heading") && header.contains("ugv1_choice"),
            "{header}"
        );
        assert!(!header.contains("ugv2"), "{header}");
        let mut replay = vec![
            "replay",
            "--campus",
            "purdue",
            "--actions",
            actions.to_str().unwrap(),
            "--json",
        ];
        replay.extend_from_slice(&flags);
        let back = json(&agsc(&replay));
        for key in ["psi", "sigma", "xi", "kappa", "lambda", "returns"] {
            assert_eq!(r[key], back[key], "{algo} {key}");
        }
        // The default scenario gives another episode (and refuses this file's width).
        let plain = agsc(&[
            "replay",
            "--campus",
            "purdue",
            "--actions",
            actions.to_str().unwrap(),
        ]);
        assert!(!plain.status.success(), "{algo}");
    }
    // Only the SINR threshold changed: the same Random actions, other metrics.
    let a = json(&agsc(&[
        "eval",
        "--algo",
        "random",
        "--campus",
        "ncsu",
        "--episodes",
        "0",
        "--json",
    ]));
    let b = json(&agsc(&[
        "eval",
        "--algo",
        "random",
        "--campus",
        "ncsu",
        "--episodes",
        "0",
        "--json",
        "--sinr-threshold",
        "5",
    ]));
    assert!(a.get("scenario").is_none(), "{a}");
    assert_ne!(a["lambda"], b["lambda"]);
    let o = agsc(&[
        "eval",
        "--algo",
        "random",
        "--campus",
        "ncsu",
        "--num-uav",
        "0",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("num_uav"), "{}", stderr(&o));
}
