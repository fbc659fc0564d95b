//! Scenario overrides end to end: a run at 3 UAVs / 1 UGV with another SINR threshold trains,
//! evaluates, replays, exports blobs that record the scenario, and flies them onboard.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn agsc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args(args)
        .output()
        .expect("run agsc")
}

fn ok(o: Output) -> String {
    assert!(
        o.status.success(),
        "agsc failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-sc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SMALL: &str = "envs = 4\nt_horizon = 160\nsteps = 320\nwidth = 16\nk_epochs = 1\nminibatch = 32\nw_epochs = 1\neoi_width = 16\n";

#[test]
fn three_uavs_one_ugv_train_eval_replay_export() {
    let d = tmp("u3g1");
    let cfg = d.join("small.toml");
    std::fs::write(&cfg, format!("{SMALL}[scenario]\nsinr_threshold = 0.6\n")).unwrap();
    let run = d.join("run");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    ok(agsc(&[
        "train",
        "--config",
        &s(&cfg),
        "--num-uav",
        "3",
        "--num-ugv",
        "1",
        "--out",
        &s(&run),
        "--quiet",
    ]));
    // The run directory records the scenario.
    let stored = std::fs::read_to_string(run.join("config.toml")).unwrap();
    let parsed: toml::Table = toml::from_str(&stored).unwrap();
    let sc = parsed["scenario"].as_table().unwrap();
    assert_eq!(sc["num_uav"].as_integer(), Some(3));
    assert_eq!(sc["num_ugv"].as_integer(), Some(1));
    assert_eq!(sc["sinr_threshold"].as_float(), Some(0.6));

    let actions = d.join("det.csv");
    let out = ok(agsc(&[
        "eval",
        "--run",
        &s(&run),
        "--episodes",
        "2",
        "--json",
        "--save-actions",
        &s(&actions),
    ]));
    let ev: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(ev["returns"].as_array().unwrap().len(), 4, "3 UAVs + 1 UGV");
    let header = std::fs::read_to_string(&actions).unwrap();
    let header = header.lines().next().unwrap();
    assert!(header.contains("uav3_heading") && header.contains("ugv1_choice"));
    assert!(!header.contains("ugv2_choice"));

    // The same episode replays exactly in the same scenario given as flags, and differs (or at
    // least is accepted) only when the scenario matches: 2 UGVs refuse the file.
    let rep = ok(agsc(&[
        "replay",
        "--actions",
        &s(&actions),
        "--num-uav",
        "3",
        "--num-ugv",
        "1",
        "--sinr-threshold",
        "0.6",
        "--json",
    ]));
    let rep: serde_json::Value = serde_json::from_str(&rep).unwrap();
    assert_eq!(rep["lambda"], ev["lambda"]);
    assert_eq!(rep["returns"], ev["returns"]);
    let wrong = agsc(&["replay", "--actions", &s(&actions), "--num-uav", "3"]);
    assert!(!wrong.status.success());

    // Evaluating at other vehicle counts is refused with the reason; another threshold is fine.
    let e = agsc(&[
        "eval",
        "--run",
        &s(&run),
        "--episodes",
        "0",
        "--num-ugv",
        "2",
    ]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("trained for 3 UAVs and 1 UGVs"));
    ok(agsc(&[
        "eval",
        "--run",
        &s(&run),
        "--episodes",
        "0",
        "--sinr-threshold",
        "2",
    ]));

    // Export: four blobs whose dims and conditions are the run's scenario.
    let blobs = d.join("blobs");
    ok(agsc(&[
        "export",
        "--run",
        &s(&run),
        "--format",
        "f32",
        "--out",
        &s(&blobs),
    ]));
    for (name, index) in [("uav1", 0u16), ("uav3", 2), ("ugv1", 3)] {
        let bytes = std::fs::read(blobs.join(format!("{name}.f32.blob"))).unwrap();
        let p = agsc_infer::Policy::from_bytes(&bytes).unwrap();
        let b = p.blob();
        assert_eq!((b.dims.num_uav, b.dims.num_ugv), (3, 1));
        assert_eq!(b.dims.obs_dim, 4 * 3 + 4 + 3 * 100);
        assert_eq!(b.agent.index, index);
        let c = b.conditions.expect("version-2 blobs record the conditions");
        assert_eq!(c.sinr_threshold, 0.6);
        assert_eq!(c.nei_range, 305.25);
        assert_eq!(b.obs.uav_height, 50.0);
    }
    assert!(!blobs.join("ugv2.f32.blob").exists());

    // The onboard runtime flies the deterministic episode on the f32 blobs like the trainer.
    let onboard = ok(agsc(&[
        "eval",
        "--run",
        &s(&run),
        "--runtime",
        "f32",
        "--json",
    ]));
    let onboard: serde_json::Value = serde_json::from_str(&onboard).unwrap();
    let (a, b) = (
        onboard["lambda"].as_f64().unwrap(),
        ev["lambda"].as_f64().unwrap(),
    );
    assert!(
        (a - b).abs() < 1e-3 * b.abs().max(1.0),
        "onboard {a} vs trainer {b}"
    );
    // A bad override names the field.
    let e = agsc(&[
        "train",
        "--config",
        &s(&cfg),
        "--num-ugv",
        "0",
        "--out",
        &s(&d.join("x")),
    ]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("num_ugv"));
}
