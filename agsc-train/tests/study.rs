//! `agsc study` end to end on a tiny study: plan, local run, idempotence, resuming an
//! interrupted job to exactly the uninterrupted result, collect (bit-identical aggregates),
//! the Slurm script, and the errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use agsc_train::experiments::study::Job;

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
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The one JSON object a successful command printed on stdout.
fn json_stdout(o: Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-study-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

// Constant learning rates: study b below fakes an interruption with a checkpoint of a smaller
// budget, which equals a real interruption only when no schedule depends on the budget (the
// default linear one does; a real interruption resumes bit-identically under it, train.rs).
const STUDY: &str = r#"
name = "t"
campuses = ["purdue"]
seeds = [0, 1]
steps = 800
[config]
lr_schedule = "constant"
envs = 4
t_horizon = 160
width = 16
eoi_width = 16
k_epochs = 1
minibatch = 32
w_epochs = 1
checkpoint_every = 1
validate_every = 2
validation_episodes = 2
[eval]
episodes = 2
[[method]]
name = "ippo"
algo = "ippo"
[[method]]
name = "hi-madrl"
algo = "hi-madrl"
[[method]]
name = "random"
algo = "random"
"#;

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn jobs(dir: &Path) -> Vec<Job> {
    std::fs::read_to_string(dir.join("jobs.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

const RESULTS: [&str; 6] = [
    "results/summary.json",
    "results/stats.json",
    "results/cells.csv",
    "results/curves.csv",
    "results/improvements.csv",
    "results/table.md",
];

#[test]
fn plan_local_resume_collect_slurm() {
    let d = tmp("main");
    let file = d.join("t.toml");
    std::fs::write(&file, STUDY).unwrap();
    let a = d.join("a");
    let out = ok(agsc(&["study", "plan", &s(&file), "--out", &s(&a)]));
    assert!(out.contains("6 runs"), "{out}");
    // Planning the same study again is a no-op; another study is refused.
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&a)]));
    let other = d.join("other.toml");
    std::fs::write(&other, STUDY.replace("seeds = [0, 1]", "seeds = [5]")).unwrap();
    let e = agsc(&["study", "plan", &s(&other), "--out", &s(&a)]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("different plan"));
    // A method appended at the end grows the study; the planned jobs keep index and directory.
    let grown = d.join("grown.toml");
    let extra = "[[method]]\nname = \"ippo-k1\"\nalgo = \"ippo\"\nconfig = { k_epochs = 1 }\n";
    std::fs::write(&grown, format!("{STUDY}{extra}")).unwrap();
    let g = d.join("g");
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&g)]));
    // A plan written before a configuration key existed (here: without ugv_entropy_scale)
    // is the same plan once the key reads back at its default.
    let path = g.join("jobs.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"ugv_entropy_scale\":1.0,"));
    std::fs::write(&path, text.replace("\"ugv_entropy_scale\":1.0,", "")).unwrap();
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&g)]));
    let before = jobs(&g);
    let out = ok(agsc(&["study", "plan", &s(&grown), "--out", &s(&g)]));
    assert!(out.contains("8 runs"), "{out}");
    let after = jobs(&g);
    assert_eq!(after[..before.len()], before[..]);
    assert!(after[before.len()..].iter().all(|j| j.method == "ippo-k1"));
    // Going back to the smaller study would orphan runs: refused.
    let e = agsc(&["study", "plan", &s(&file), "--out", &s(&g)]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("different plan"));

    ok(agsc(&["study", "local", &s(&a), "--jobs", "2"]));
    let status = ok(agsc(&["study", "status", &s(&a)]));
    assert!(status.contains("6 done"), "{status}");
    // A finished job is skipped.
    let again = ok(agsc(&["study", "run", &s(&a), "--index", "0"]));
    assert!(again.contains("AlreadyDone"), "{again}");
    let e = agsc(&["study", "run", &s(&a), "--index", "9"]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("no such job"));
    ok(agsc(&["study", "collect", &s(&a), "--bootstrap", "200"]));
    let table = std::fs::read_to_string(a.join("results/table.md")).unwrap();
    assert!(
        table.contains("| ippo | 2 |") && table.contains("| hi-madrl | 2 |"),
        "{table}"
    );
    assert!(table.contains("| random | 2 |"), "{table}");
    // The learners' validated policies are cells of their own; baselines have none.
    assert!(
        table.contains("| ippo-validated | 2 |") && table.contains("| hi-madrl-validated | 2 |"),
        "{table}"
    );
    assert!(!table.contains("random-validated"), "{table}");
    let png = std::fs::read(a.join("results/plots/curve-purdue.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let svg = std::fs::read_to_string(a.join("results/plots/curve-purdue.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("transitions"));
    // Per cell, the map of the median seed's deterministic episode; LCFs only for h-CoPO.
    for m in ["ippo", "hi-madrl", "random"] {
        let map = a.join(format!("results/plots/map-purdue-{m}-median.svg"));
        let svg = std::fs::read_to_string(&map).unwrap_or_else(|e| panic!("{map:?}: {e}"));
        assert!(svg.contains("(median λ det. of 2)"), "{m}");
    }
    assert!(a
        .join("results/plots/lcf-purdue-hi-madrl-median.svg")
        .is_file());
    assert!(!a.join("results/plots/lcf-purdue-ippo-median.svg").exists());

    // Study b: job 3 is interrupted after 3 of its 5 updates (a checkpoint from a run with
    // a smaller budget), the others have not started. `study local` resumes it; every
    // evaluation and aggregate equals study a's byte for byte.
    let b = d.join("b");
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&b)]));
    let j = &jobs(&b)[3];
    let half = d.join("half.toml");
    let mut cfg = j.config.clone().unwrap();
    cfg.steps = 480;
    std::fs::write(&half, cfg.to_toml()).unwrap();
    ok(agsc(&[
        "train",
        "--config",
        &s(&half),
        "--out",
        &s(&b.join(&j.run_dir)),
        "--quiet",
    ]));
    let status = ok(agsc(&["study", "status", &s(&b)]));
    assert!(status.contains("Partial(3)"), "{status}");
    ok(agsc(&["study", "local", &s(&b)]));
    ok(agsc(&["study", "collect", &s(&b), "--bootstrap", "200"]));
    for j in jobs(&a) {
        let validated = ["eval-validated.json", "actions-validated.csv"];
        for f in ["eval.json", "actions.csv"].iter().chain(&validated) {
            if j.method == "random" && validated.contains(f) {
                assert!(!a.join(&j.run_dir).join(f).exists());
                continue;
            }
            let p = Path::new(&j.run_dir).join(f);
            assert_eq!(
                std::fs::read(a.join(&p)).unwrap(),
                std::fs::read(b.join(&p)).unwrap(),
                "{}",
                p.display()
            );
        }
    }
    for f in RESULTS
        .iter()
        .chain(&["results/plots/map-purdue-hi-madrl-median.svg"])
    {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    // The Slurm script: nothing left to run, unless --all.
    let none = ok(agsc(&["study", "slurm", &s(&a)]));
    assert!(none.contains("nothing to submit"), "{none}");
    ok(agsc(&[
        "study",
        "slurm",
        &s(&a),
        "--all",
        "--max-parallel",
        "2",
        "--partition",
        "gpu",
        "--time",
        "01:00:00",
    ]));
    let script = std::fs::read_to_string(a.join("slurm/array.sbatch")).unwrap();
    for line in [
        "#SBATCH --array=0-5%2",
        "#SBATCH --cpus-per-task=2",
        "#SBATCH --partition=gpu",
        "#SBATCH --time=01:00:00",
    ] {
        assert!(script.contains(line), "{line} missing in\n{script}");
    }
    assert!(script.contains("study run") && script.contains("SLURM_CPUS_PER_TASK"));
    // SLURM_ARRAY_TASK_ID stands in for --index.
    let o = Command::new(env!("CARGO_BIN_EXE_agsc"))
        .args(["study", "run", &s(&a)])
        .env("SLURM_ARRAY_TASK_ID", "2")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("job 2: AlreadyDone"));

    // A finished run trained with another configuration than its job (here: job 0's
    // config.toml says another entropy coefficient, as a run restored from before a default
    // changed would) is not counted as the job: `run` and `collect` refuse it, naming the file
    // and the field.
    let j0 = &jobs(&a)[0];
    let cfg_path = a.join(&j0.run_dir).join("config.toml");
    let text = std::fs::read_to_string(&cfg_path).unwrap();
    assert!(text.contains("entropy_coef = 0.001\n"), "{text}");
    std::fs::write(
        &cfg_path,
        text.replace("entropy_coef = 0.001\n", "entropy_coef = 0.01\n"),
    )
    .unwrap();
    for args in [
        vec!["study", "run", &s(&a), "--index", "0"],
        vec!["study", "collect", &s(&a), "--bootstrap", "200"],
    ] {
        let e = agsc(&args);
        assert!(!e.status.success(), "{args:?} accepted a mismatched run");
        let msg = String::from_utf8_lossy(&e.stderr);
        assert!(
            msg.contains("entropy_coef = 0.01 (planned: 0.001)") && msg.contains("config.toml"),
            "{args:?}: {msg}"
        );
    }
}

#[test]
fn plots_from_the_command_line() {
    let d = tmp("plots");
    let actions = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/episodes");
    let file = std::fs::read_dir(&actions)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            p.extension().is_some_and(|x| x == "csv") && p.to_string_lossy().contains("purdue")
        });
    let Some(file) = file else {
        panic!("no purdue action file in {}", actions.display());
    };
    for ext in ["svg", "png"] {
        let out = d.join(format!("map.{ext}"));
        ok(agsc(&[
            "plot",
            "trajectory",
            "--campus",
            "purdue",
            "--actions",
            &s(&file),
            "--out",
            &s(&out),
        ]));
        let bytes = std::fs::read(&out).unwrap();
        assert!(bytes.len() > 1000);
    }
    let svg = std::fs::read_to_string(d.join("map.svg")).unwrap();
    assert!(svg.contains("east (m)") && svg.contains("UGV 2 (on roads)"));
    let e = agsc(&[
        "plot",
        "trajectory",
        "--campus",
        "purdue",
        "--actions",
        &s(&file),
        "--out",
        &s(&d.join("map.gif")),
    ]);
    assert!(String::from_utf8_lossy(&e.stderr).contains(".svg or .png"));
}

/// A learner and both baselines in one study, in a changed scenario: plan, `study local`,
/// collect. The baselines write the learners' run-directory layout (`eval.json`,
/// `actions.csv`), study seed s evaluates the episode block starting at s·(E + 1) (seed 0 is
/// `agsc eval --algo … --episodes E`), the saved episodes replay exactly, and a second
/// `study local` / `collect` changes nothing.
#[test]
fn baselines_run_inside_studies() {
    let d = tmp("baselines");
    let file = d.join("b.toml");
    std::fs::write(
        &file,
        r#"
name = "b"
campuses = ["purdue"]
seeds = [0, 1]
steps = 320
[config]
envs = 4
t_horizon = 160
width = 16
k_epochs = 1
minibatch = 32
[scenario]
sinr_threshold = 0.6
[eval]
episodes = 3
[[method]]
name = "ippo"
algo = "ippo"
[[method]]
name = "random"
algo = "random"
[[method]]
name = "sp"
algo = "shortest-path"
config = { population = 30, elites = 4, max_generations = 40 }
"#,
    )
    .unwrap();
    let a = d.join("a");
    let out = ok(agsc(&["study", "plan", &s(&file), "--out", &s(&a)]));
    assert!(out.contains("6 runs"), "{out}");
    assert!(!out.contains("notice"), "{out}");
    let js = jobs(&a);
    ok(agsc(&["study", "local", &s(&a), "--jobs", "2"]));
    let status = ok(agsc(&["study", "status", &s(&a)]));
    assert!(status.contains("6 done"), "{status}");
    let eval = |j: &Job| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(a.join(&j.run_dir).join("eval.json")).unwrap())
            .unwrap()
    };
    let cfg = d.join("ga.toml");
    std::fs::write(&cfg, "population = 30\nelites = 4\nmax_generations = 40\n").unwrap();
    for (method, extra) in [
        ("random", vec![]),
        ("sp", vec!["--config".to_string(), s(&cfg)]),
    ] {
        let mine: Vec<&Job> = js.iter().filter(|j| j.method == method).collect();
        assert_eq!(mine.len(), 2);
        let (e0, e1) = (eval(mine[0]), eval(mine[1]));
        assert_eq!(e0["stochastic"].as_array().unwrap().len(), 3);
        assert_ne!(e0, e1, "{method}: seeds 0 and 1 gave the same evaluation");
        // Seed 0 is the command-line evaluation of the same scenario.
        let algo = if method == "sp" {
            "shortest-path"
        } else {
            "random"
        };
        let mut args: Vec<String> = [
            "eval",
            "--algo",
            algo,
            "--campus",
            "purdue",
            "--episodes",
            "3",
            "--json",
            "--sinr-threshold",
            "0.6",
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        args.extend(extra.iter().cloned());
        let refs: Vec<&str> = args.iter().map(|x| x.as_str()).collect();
        let cli = json_stdout(agsc(&refs));
        assert_eq!(cli["lambda"], e0["deterministic"]["lambda"], "{method}");
        let lams: Vec<f64> = e0["stochastic"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["lambda"].as_f64().unwrap())
            .collect();
        let mean = lams.iter().sum::<f64>() / lams.len() as f64;
        assert!(
            (cli["lambda_mean"].as_f64().unwrap() - mean).abs() < 1e-12,
            "{method}"
        );
        // Every saved episode replays to its deterministic metrics under the job's scenario.
        for j in &mine {
            let r = json_stdout(agsc(&[
                "replay",
                "--campus",
                "purdue",
                "--sinr-threshold",
                "0.6",
                "--json",
                "--actions",
                &s(&a.join(&j.run_dir).join("actions.csv")),
            ]));
            for m in ["psi", "sigma", "xi", "kappa", "lambda"] {
                assert_eq!(r[m], eval(j)["deterministic"][m], "{method} {m}");
            }
            assert!(a.join(&j.run_dir).join("baseline.json").exists());
        }
    }
    ok(agsc(&["study", "collect", &s(&a), "--bootstrap", "200"]));
    let table = std::fs::read_to_string(a.join("results/table.md")).unwrap();
    for row in ["| ippo | 2 |", "| random | 2 |", "| sp | 2 |"] {
        assert!(table.contains(row), "{row} missing in\n{table}");
    }
    let summary = std::fs::read_to_string(a.join("results/summary.json")).unwrap();
    assert!(summary.contains("\"sp\"") && summary.contains("\"random\""));
    let snapshot = |dir: &Path| -> Vec<Vec<u8>> {
        let mut files: Vec<Vec<u8>> = RESULTS
            .iter()
            .map(|f| std::fs::read(dir.join(f)).unwrap())
            .collect();
        for j in &js {
            for f in ["eval.json", "actions.csv"] {
                files.push(std::fs::read(dir.join(&j.run_dir).join(f)).unwrap());
            }
        }
        files
    };
    let before = snapshot(&a);
    let again = ok(agsc(&["study", "local", &s(&a)]));
    assert!(again.contains("6 jobs done"), "{again}");
    let one = ok(agsc(&["study", "run", &s(&a), "--index", "3"]));
    assert!(one.contains("AlreadyDone"), "{one}");
    let c = ok(agsc(&["study", "collect", &s(&a), "--bootstrap", "200"]));
    assert!(c.contains("0 evaluated now"), "{c}");
    assert_eq!(snapshot(&a), before);

    // `collect` alone evaluates baseline jobs that never ran (they need no training).
    let b = d.join("b");
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&b)]));
    let c = ok(agsc(&["study", "collect", &s(&b), "--bootstrap", "200"]));
    assert!(
        c.contains("4 runs aggregated (4 evaluated now), 2 not finished"),
        "{c}"
    );
    for j in js.iter().filter(|j| j.baseline.is_some()) {
        assert_eq!(
            std::fs::read(a.join(&j.run_dir).join("eval.json")).unwrap(),
            std::fs::read(b.join(&j.run_dir).join("eval.json")).unwrap()
        );
    }
}

/// `agsc study compare` takes one method of each of two studies: the point probability of
/// improvement is the one `collect` writes for the same pair within a study, identical runs
/// on both sides give exactly ½, and the errors name what is wrong.
#[test]
fn compare_pits_methods_of_two_studies_against_each_other() {
    let d = tmp("compare");
    let body = |name: &str| {
        format!(
            r#"
name = "{name}"
campuses = ["purdue", "ncsu"]
seeds = [0, 1, 2]
steps = 320
[eval]
episodes = 2
[[method]]
name = "random"
algo = "random"
[[method]]
name = "sp"
algo = "shortest-path"
config = {{ population = 20, elites = 4, max_generations = 10 }}
"#
        )
    };
    let (a, b) = (d.join("a"), d.join("b"));
    for (name, dir) in [("first", &a), ("second", &b)] {
        let file = d.join(format!("{name}.toml"));
        std::fs::write(&file, body(name)).unwrap();
        ok(agsc(&["study", "plan", &s(&file), "--out", &s(dir)]));
        ok(agsc(&["study", "collect", &s(dir), "--bootstrap", "200"]));
    }
    let side = |dir: &Path, m: &str| format!("{}:{m}", s(dir));
    let c = json_stdout(agsc(&[
        "study",
        "compare",
        &side(&a, "sp"),
        &side(&a, "random"),
        "--bootstrap",
        "200",
        "--json",
    ]));
    assert_eq!(c["x"], "first/sp");
    assert_eq!(c["y"], "first/random");
    // 2 campuses x 2 methods x 2 protocols; pooled and per campus on both protocols.
    assert_eq!(c["cells"].as_array().unwrap().len(), 8);
    let imp = c["improvements"].as_array().unwrap();
    assert_eq!(imp.len(), 6);
    let pooled = imp
        .iter()
        .find(|i| i["protocol"] == "stochastic" && i["task"].is_null())
        .unwrap();
    let csv = std::fs::read_to_string(a.join("results/improvements.csv")).unwrap();
    let row = csv
        .lines()
        .find(|l| l.starts_with("sp,random,lambda,stochastic,all,"))
        .unwrap();
    let p: f64 = row.split(',').nth(6).unwrap().parse().unwrap();
    assert_eq!(pooled["p"].as_f64().unwrap(), p, "{row}");
    // The same runs in two studies: exactly one half, on every scope.
    let same = json_stdout(agsc(&[
        "study",
        "compare",
        &side(&a, "random"),
        &side(&b, "random"),
        "--json",
    ]));
    for i in same["improvements"].as_array().unwrap() {
        assert_eq!(i["p"].as_f64().unwrap(), 0.5, "{i}");
    }
    let md = ok(agsc(&[
        "study",
        "compare",
        &side(&a, "sp"),
        &side(&b, "random"),
    ]));
    assert!(md.contains("P(first/sp > second/random)"), "{md}");
    // Errors: a method without runs (naming the finished ones), the same side twice, no colon.
    let o = agsc(&["study", "compare", &side(&a, "ippo"), &side(&b, "random")]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("`ippo`") && e.contains("random, sp"),
        "{e}"
    );
    let o = agsc(&["study", "compare", &side(&a, "sp"), &side(&a, "sp")]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("both sides"), "{e}");
    let o = agsc(&["study", "compare", &s(&a), &side(&b, "sp")]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("STUDY_DIR:METHOD"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// e-Divert jobs train with their own configuration (the method's keys; the learners'
/// `[config]` does not apply), under the study's `[scenario]`, evaluate with the learners'
/// protocol, resume after an interruption to the uninterrupted result, and aggregate beside the
/// learners; a PPO key in an e-Divert method is refused at planning time.
#[test]
fn edivert_runs_inside_studies() {
    let d = tmp("edivert");
    let file = d.join("e.toml");
    let study = r#"
name = "e"
campuses = ["ncsu"]
seeds = [0, 1]
steps = 400
[config]
envs = 4
t_horizon = 160
width = 16
k_epochs = 1
minibatch = 32
[scenario]
sinr_threshold = 0.6
[eval]
episodes = 2
[[method]]
name = "ippo"
algo = "ippo"
[[method]]
name = "ed"
algo = "e-divert"
config = { workers = 2, worker_steps = 10, batch = 8, buffer = 500, learning_starts = 100, encoder_width = 16, lstm_units = 8, hidden = 32, checkpoint_every = 5 }
"#;
    std::fs::write(&file, study).unwrap();
    let a = d.join("a");
    let out = ok(agsc(&["study", "plan", &s(&file), "--out", &s(&a)]));
    assert!(out.contains("4 runs"), "{out}");
    let js = jobs(&a);
    let ed: Vec<&Job> = js.iter().filter(|j| j.method == "ed").collect();
    assert_eq!(ed.len(), 2);
    let cfg = ed[1].edivert.as_ref().unwrap();
    assert_eq!((cfg.seed, cfg.steps, cfg.workers), (1, 400, 2));
    assert_eq!(cfg.scenario.sinr_threshold, Some(0.6));
    ok(agsc(&["study", "local", &s(&a), "--jobs", "2"]));
    let status = ok(agsc(&["study", "status", &s(&a)]));
    assert!(status.contains("4 done"), "{status}");
    let read = |dir: &Path, j: &Job, f: &str| std::fs::read(dir.join(&j.run_dir).join(f)).unwrap();
    for j in &ed {
        let e: serde_json::Value = serde_json::from_slice(&read(&a, j, "eval.json")).unwrap();
        assert_eq!(e["stochastic"].as_array().unwrap().len(), 2);
        // The saved deterministic episode replays under the job's scenario.
        let r = json_stdout(agsc(&[
            "replay",
            "--campus",
            "ncsu",
            "--sinr-threshold",
            "0.6",
            "--json",
            "--actions",
            &s(&a.join(&j.run_dir).join("actions.csv")),
        ]));
        assert_eq!(r["lambda"], e["deterministic"]["lambda"]);
        // It is the command-line evaluation of the run.
        let cli = json_stdout(agsc(&[
            "eval",
            "--run",
            &s(&a.join(&j.run_dir)),
            "--episodes",
            "2",
            "--json",
        ]));
        assert_eq!(cli["lambda"], e["deterministic"]["lambda"]);
    }
    // An interrupted job (a checkpoint in the middle of the budget, nothing after it) resumes
    // to the uninterrupted result.
    let b = d.join("b");
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&b)]));
    let j = ed[0];
    let half = b.join(&j.run_dir);
    let mut c = j.edivert.clone().unwrap();
    c.steps = 200;
    let cfg_file = d.join("half.toml");
    std::fs::write(&cfg_file, c.to_toml()).unwrap();
    ok(agsc(&[
        "train",
        "--config",
        &s(&cfg_file),
        "--out",
        &s(&half),
        "--quiet",
    ]));
    std::fs::remove_file(half.join("final-policy.bin")).unwrap();
    let status = ok(agsc(&["study", "status", &s(&b)]));
    assert!(status.contains("Partial(10)"), "{status}");
    let run = ok(agsc(&[
        "study",
        "run",
        &s(&b),
        "--index",
        &j.index.to_string(),
    ]));
    assert!(run.contains("Resumed(10)"), "{run}");
    for f in ["eval.json", "actions.csv"] {
        assert!(
            read(&a, j, f) == read(&b, j, f),
            "{f} differs after resuming"
        );
    }
    // The same actors (the embedded configurations differ only in the worker threads).
    let actors = |dir: &Path| {
        agsc_train::baselines::edivert::trainer::read_policy(
            &dir.join(&j.run_dir).join("final-policy.bin"),
        )
        .unwrap()
        .1
    };
    assert!(
        actors(&a) == actors(&b),
        "final actors differ after resuming"
    );
    ok(agsc(&["study", "collect", &s(&a), "--bootstrap", "200"]));
    let table = std::fs::read_to_string(a.join("results/table.md")).unwrap();
    for row in ["| ippo | 2 |", "| ed | 2 |"] {
        assert!(table.contains(row), "{row} missing in\n{table}");
    }
    // A learner's key in an e-Divert method is refused, naming it.
    let bad = d.join("bad.toml");
    std::fs::write(&bad, study.replace("checkpoint_every = 5", "k_epochs = 4")).unwrap();
    let o = agsc(&["study", "plan", &s(&bad), "--out", &s(&d.join("c"))]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("k_epochs") && err.contains("PPO"), "{err}");
}

/// `scripts/study`, the committed-results workflow: a first machine trains the study and copies
/// each run's small files and the aggregate into RESULTS_DIR; a second machine with a fresh
/// study directory restores those runs (nothing trains again) and writes the same aggregate.
#[test]
fn scripts_study_restores_committed_runs_and_writes_the_aggregate() {
    let d = tmp("script");
    let file = d.join("t.toml");
    let study = STUDY
        .replace("seeds = [0, 1]", "seeds = [0]")
        .replace("[[method]]\nname = \"hi-madrl\"\nalgo = \"hi-madrl\"\n", "");
    std::fs::write(&file, &study).unwrap();
    let results = d.join("results");
    let first = run_script(&file, &results, &d.join("machine-a"));
    assert!(first.contains("0 committed runs restored"), "{first}");
    for m in ["ippo", "random"] {
        let r = results.join(format!("purdue/{m}-seed0"));
        assert!(
            r.join("eval.json").is_file() && r.join("actions.csv").is_file(),
            "{m}"
        );
    }
    assert!(results.join("purdue/ippo-seed0/log.jsonl.gz").is_file());
    let table = std::fs::read_to_string(results.join("aggregate/table.md")).unwrap();
    assert!(table.contains("| ippo | 1 |"), "{table}");
    assert!(results
        .join("aggregate/plots/map-purdue-ippo-median.svg")
        .is_file());
    let before = snapshot(&results);
    let second = run_script(&file, &results, &d.join("machine-b"));
    assert!(second.contains("2 committed runs restored"), "{second}");
    assert!(!d
        .join("machine-b/runs/ippo/purdue/default/s0/checkpoint.bin")
        .exists());
    assert_eq!(snapshot(&results), before);
}

/// Runs `scripts/study FILE RESULTS STUDY_DIR` with this build's binary; returns its stdout.
fn run_script(file: &Path, results: &Path, study_dir: &Path) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/study");
    let o = Command::new(&script)
        .args([s(file), s(results), s(study_dir)])
        .env("AGSC", env!("CARGO_BIN_EXE_agsc"))
        .output()
        .expect("run scripts/study");
    assert!(
        o.status.success(),
        "scripts/study failed: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Every file under `root` with its bytes, sorted by path.
fn snapshot(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(root).unwrap().display().to_string();
                files.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

#[test]
fn scripts_study_keeps_the_values_of_a_sweep_apart() {
    // Each value of a sweep is its own committed directory; restoring puts each back into its
    // own job, so no value is marked done with another's result.
    let d = tmp("script-sweep");
    let file = d.join("sweep.toml");
    std::fs::write(
        &file,
        r#"
name = "sweep"
campuses = ["purdue"]
seeds = [0]
steps = 800
[eval]
episodes = 2
[sweep]
parameter = "num_uv"
values = [1, 2]
[[method]]
name = "random"
algo = "random"
"#,
    )
    .unwrap();
    let results = d.join("results");
    let first = run_script(&file, &results, &d.join("machine-a"));
    assert!(first.contains("2 finished runs"), "{first}");
    let eval = |label: &str| {
        std::fs::read_to_string(results.join(format!("purdue/random-{label}-seed0/eval.json")))
            .unwrap_or_else(|e| panic!("{label}: {e}"))
    };
    assert_ne!(eval("u1-g1"), eval("u2-g2"));
    assert!(!results.join("purdue/random-seed0").exists());
    let before = snapshot(&results);
    let second = run_script(&file, &results, &d.join("machine-b"));
    assert!(second.contains("2 committed runs restored"), "{second}");
    for (label, n) in [("u1-g1", 1), ("u2-g2", 2)] {
        let restored = std::fs::read_to_string(
            d.join(format!("machine-b/runs/random/purdue/{label}/s0/eval.json")),
        )
        .unwrap();
        assert_eq!(restored, eval(label), "{label}");
        let actions = std::fs::read_to_string(d.join(format!(
            "machine-b/runs/random/purdue/{label}/s0/actions.csv"
        )))
        .unwrap();
        // One UAV column pair per UAV: the restored file is the one of its own value.
        let header = actions.lines().next().unwrap();
        assert_eq!(header.matches("uav").count(), 2 * n, "{label}: {header}");
    }
    assert_eq!(snapshot(&results), before);
}
