//! Golden runs: one seed gives one run — the same log lines and the same final state, bit for
//! bit — on every CPU and with every kernel set it supports (`learn::kernels`). The constants
//! below were produced on an AMD EPYC (AVX2 + FMA, no AVX-512) and must hold on every x86-64
//! machine with AVX2, whichever kernels run; a build with `-C target-cpu=native` must give
//! them too (`scripts/test` runs this file that way as well).
//!
//! If a deliberate change to the learner changes these numbers, the new constants go in with
//! the change and its commit says why.

use agsc_core::{Campus, Profile};
use agsc_train::learn::checkpoint::{digest, fnv1a};
use agsc_train::learn::config::{Algo, LrSchedule, TrainConfig};
use agsc_train::learn::kernels::{self, KernelSet};
use agsc_train::learn::train::Trainer;
use agsc_train::scenario::load_env;

/// A few updates of a small run with every plug-in of the algorithm.
fn config(campus: Campus, algo: Algo) -> TrainConfig {
    TrainConfig {
        campus: campus.name().to_string(),
        algo,
        envs: 4,
        t_horizon: 4 * 16,
        steps: 4 * 16 * 3,
        width: 24,
        k_epochs: 2,
        minibatch: 16,
        w_epochs: 1,
        eoi_width: 16,
        eoi_minibatch: 64,
        seed: 5,
        threads: 2,
        // The schedule these constants were produced with (the default until 2026-12-22);
        // it touches no kernel, and keeping it keeps the constants comparable across sessions.
        entropy_decay: 0.99,
        // Likewise the learning rates (2e-4 constant until 2026-12-22).
        actor_lr: 2e-4,
        critic_lr: 2e-4,
        lr_schedule: LrSchedule::Constant,
        ..TrainConfig::default()
    }
}

/// `(digest of the log lines without wall-clock fields and kernel name, digest of the final
/// state)` of one run.
fn golden_run(campus: Campus, algo: Algo) -> (u64, u64) {
    let template = load_env(campus, Profile::Reference, None).unwrap();
    let mut t = Trainer::new(config(campus, algo), &template).unwrap();
    let mut lines = String::new();
    for _ in 0..3 {
        let log = t.iterate().unwrap();
        let mut v = serde_json::to_value(&log).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in ["rollout_s", "update_s", "transitions_per_s", "kernels"] {
            assert!(o.remove(k).is_some(), "{k}");
        }
        lines.push_str(&v.to_string());
        lines.push('\n');
    }
    (fnv1a(lines.as_bytes()), digest(&t.state()))
}

/// The expected digests, `(campus, algo, log, state)`.
const GOLDEN: [(Campus, Algo, u64, u64); 3] = [
    (
        Campus::Purdue,
        Algo::HiMadrl,
        0x9450_82a6_7e19_c40a,
        0x6609_ea65_8977_70db,
    ),
    (
        Campus::Ncsu,
        Algo::HiMadrl,
        0xb7c6_6b6a_0b2c_fffe,
        0xb6d5_0889_53ee_f615,
    ),
    (
        Campus::Purdue,
        Algo::Mappo,
        0xdb98_c80c_b678_720b,
        0xfa38_8ec2_a5f8_6018,
    ),
];

#[test]
fn golden_runs_are_identical_on_every_kernel_set() {
    let sets = KernelSet::all_supported();
    eprintln!(
        "kernel sets on this CPU: {:?}",
        sets.iter().map(|s| s.name()).collect::<Vec<_>>()
    );
    let mut failures = Vec::new();
    for (campus, algo, want_log, want_state) in GOLDEN {
        for &set in &sets {
            kernels::force(set).unwrap();
            let (log, state) = golden_run(campus, algo);
            eprintln!(
                "{} {} {}: log {log:#018x} state {state:#018x}",
                campus.name(),
                algo.name(),
                set.name()
            );
            if (log, state) != (want_log, want_state) {
                failures.push(format!(
                    "{} {} on {}: log {log:#018x} state {state:#018x}, want {want_log:#018x} {want_state:#018x}",
                    campus.name(),
                    algo.name(),
                    set.name()
                ));
            }
        }
    }
    kernels::force(KernelSet::best()).unwrap();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
