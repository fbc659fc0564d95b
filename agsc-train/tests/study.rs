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

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-study-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const STUDY: &str = r#"
name = "t"
campuses = ["purdue"]
seeds = [0, 1]
steps = 800
[config]
envs = 4
t_horizon = 160
width = 16
eoi_width = 16
k_epochs = 1
minibatch = 32
w_epochs = 1
checkpoint_every = 1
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
    assert!(out.contains("4 runs"), "{out}");
    assert!(out.contains("notice: method random"), "{out}");
    // Planning the same study again is a no-op; another study is refused.
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&a)]));
    let other = d.join("other.toml");
    std::fs::write(&other, STUDY.replace("seeds = [0, 1]", "seeds = [5]")).unwrap();
    let e = agsc(&["study", "plan", &s(&other), "--out", &s(&a)]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("different plan"));

    ok(agsc(&["study", "local", &s(&a), "--jobs", "2"]));
    let status = ok(agsc(&["study", "status", &s(&a)]));
    assert!(status.contains("4 done"), "{status}");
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
    assert!(table.contains("random (`random`, 2 runs)"));
    let png = std::fs::read(a.join("results/plots/curve-purdue.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let svg = std::fs::read_to_string(a.join("results/plots/curve-purdue.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("transitions"));

    // Study b: job 3 is interrupted after 3 of its 5 updates (a checkpoint from a run with
    // a smaller budget), the others have not started. `study local` resumes it; every
    // evaluation and aggregate equals study a's byte for byte.
    let b = d.join("b");
    ok(agsc(&["study", "plan", &s(&file), "--out", &s(&b)]));
    let j = &jobs(&b)[3];
    let half = d.join("half.toml");
    let mut cfg = j.config.clone();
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
        for f in ["eval.json", "actions.csv"] {
            let p = Path::new(&j.run_dir).join(f);
            assert_eq!(
                std::fs::read(a.join(&p)).unwrap(),
                std::fs::read(b.join(&p)).unwrap(),
                "{}",
                p.display()
            );
        }
    }
    for f in RESULTS {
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
        "#SBATCH --array=0-3%2",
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
