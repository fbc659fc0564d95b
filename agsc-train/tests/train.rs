//! The learner end to end on the real environment: rollout buffer contents, reward streams,
//! determinism across thread counts, exact resume, EOI shapes, and a short run that beats the
//! random policy.

use agsc_core::{Campus, Profile};
use agsc_train::bench::ActionRng;
use agsc_train::learn::checkpoint;
use agsc_train::learn::config::{Algo, EoiReward, TrainConfig};
use agsc_train::learn::eval::evaluate;
use agsc_train::learn::train::{reward_streams, Trainer, UpdateLog};
use agsc_train::scenario::load_env;
use agsc_train::sim::Env;

fn env() -> Env {
    load_env(Campus::Purdue, Profile::Reference, None).unwrap()
}

/// A small but complete configuration (every plug-in runs, sizes shrunk for speed).
fn small(algo: Algo) -> TrainConfig {
    TrainConfig {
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
        ..TrainConfig::default()
    }
}

/// A log line without its wall-clock fields.
fn strip(l: &UpdateLog) -> serde_json::Value {
    let mut v = serde_json::to_value(l).unwrap();
    let o = v.as_object_mut().unwrap();
    for k in ["rollout_s", "update_s", "transitions_per_s"] {
        assert!(o.remove(k).is_some(), "{k}");
    }
    v
}

#[test]
fn buffer_shapes_done_flags_and_explicit_resets() {
    let template = env();
    let d = template.obs_dim();
    let cfg = TrainConfig {
        envs: 2,
        t_horizon: 2 * 60,
        ..small(Algo::Ippo)
    };
    let mut t = Trainer::new(cfg, &template).unwrap();
    t.collect().unwrap();
    // Fragment 1 = steps 1..60 of episode 1: no done, buffer matches a replay of env 0.
    let b = t.buffer();
    let (n_e, n) = (2, 120);
    assert_eq!(b.len, 60);
    assert_eq!(b.samples(), n);
    for k in 0..4 {
        assert_eq!(b.obs[k].len(), n * d);
        assert_eq!(b.next_obs[k].len(), n * d);
        assert_eq!(b.logp[k].len(), n);
        assert!(b.logp[k].iter().all(|v| v.is_finite()));
        assert_eq!(b.reward[k].len(), n);
    }
    assert_eq!(b.act_u[0].len(), 2 * n);
    assert!(b.act_u[0].iter().all(|&a| a > 0.0 && a < 1.0));
    assert!(b.act_u[2].is_empty());
    assert_eq!(b.act_g[2].len(), n);
    assert_eq!(b.masks[3].len(), n * 10);
    assert!(b.dones.iter().all(|&x| !x));
    let mut replay = template.clone();
    replay.reset(t.reset_seed_of(0));
    for (s, row) in t.history(0).iter().enumerate() {
        let i = s * n_e;
        assert_eq!(&b.obs[0][i * d..(i + 1) * d], replay.observation(0));
        for g in 0..2 {
            assert_eq!(&b.masks[2 + g][i * 10..(i + 1) * 10], replay.mask(g));
            assert!(replay.mask(g)[b.act_g[2 + g][i] as usize]);
        }
        replay.step(&row.uav, &row.ugv).unwrap();
        assert_eq!(
            row.uav[1],
            [b.act_u[1][2 * i] as f64, b.act_u[1][2 * i + 1] as f64]
        );
        let aux = replay.aux_rewards();
        for k in 0..4 {
            assert_eq!(b.reward[k][i], replay.rewards()[k] as f32);
            assert_eq!(b.nei[k][i], aux.nei[k] as f32);
            assert_eq!(b.uav[k][i], aux.uav[k] as f32);
            assert_eq!(b.ugv[k][i], aux.ugv[k] as f32);
            assert_eq!(&b.next_obs[k][i * d..(i + 1) * d], replay.observation(k));
        }
        assert_eq!(b.global[i], aux.global as f32);
    }
    // Fragment 2 = steps 61..120: the episode ends at step 100 (t = 39) in every env, the
    // stored next observation is the terminal one, and the next step starts from a reset.
    t.collect().unwrap();
    let b = t.buffer();
    let fresh = template.clone();
    for tt in 0..60 {
        for e in 0..n_e {
            assert_eq!(b.dones[tt * n_e + e], tt == 39, "t {tt} env {e}");
        }
    }
    let (i_done, i_next) = (39 * n_e, 40 * n_e);
    for k in 0..4 {
        assert_eq!(
            &b.obs[k][i_next * d..(i_next + 1) * d],
            fresh.observation(k)
        );
        assert_ne!(
            &b.next_obs[k][i_done * d..(i_done + 1) * d],
            &b.obs[k][i_next * d..(i_next + 1) * d]
        );
    }
    assert_eq!(t.history(0).len(), 20);
    assert_eq!(t.total_steps(), 240);
}

#[test]
#[allow(clippy::needless_range_loop)]
fn hcopo_streams_feed_the_right_critics() {
    let template = env();
    for algo in [Algo::IppoHcopo, Algo::HiMadrlCopo, Algo::HiMadrl] {
        let cfg = small(algo);
        let mut t = Trainer::new(cfg.clone(), &template).unwrap();
        assert_eq!(t.agents[0].critics.c, algo.num_critics());
        t.collect().unwrap();
        let b = t.buffer();
        let n = b.samples();
        let r_in: Vec<Vec<f32>> = (0..4).map(|k| vec![0.25 * k as f32; n]).collect();
        let s = reward_streams(&cfg, b, algo.eoi().then_some(&r_in[..]), 0.5);
        for k in 0..4 {
            let shaped: Vec<f32> = b.reward[k]
                .iter()
                .map(|&r| {
                    if algo.eoi() {
                        r + 0.5 * 0.25 * k as f32
                    } else {
                        r
                    }
                })
                .collect();
            assert_eq!(s[k][0], shaped, "own stream of agent {k} ({algo:?})");
            match algo {
                Algo::HiMadrlCopo => {
                    assert_eq!(s[k][1], b.nei[k]);
                    assert_eq!(s[k][2], b.global);
                }
                _ => {
                    assert_eq!(s[k][1], b.uav[k]);
                    assert_eq!(s[k][2], b.ugv[k]);
                    assert_eq!(s[k][3], b.global);
                }
            }
        }
        // The streams differ from each other in this rollout (otherwise the test is vacuous).
        assert!(b.uav[0] != b.ugv[0] && b.ugv[0] != b.reward[0]);
    }
}

#[test]
fn same_seed_same_run_regardless_of_threads() {
    let template = env();
    let run = |threads: usize, seed: u64| {
        let cfg = TrainConfig {
            threads,
            seed,
            ..small(Algo::HiMadrl)
        };
        let mut t = Trainer::new(cfg, &template).unwrap();
        let logs: Vec<_> = (0..2).map(|_| strip(&t.iterate().unwrap())).collect();
        (logs, t.state())
    };
    let a = run(1, 7);
    let b = run(2, 7);
    assert_eq!(a.0, b.0);
    assert!(a.1 == b.1, "states differ");
    let c = run(2, 8);
    assert_ne!(a.0, c.0);
    // The LCFs moved (the meta-gradient ran) and the log names them.
    let phi = a.0[1]["agents"][0]["phi_deg"].as_f64().unwrap();
    assert!(
        phi.is_finite()
            && phi
                != Trainer::new(small(Algo::HiMadrl), &template)
                    .unwrap()
                    .agents[0]
                    .lcf
                    .as_ref()
                    .unwrap()
                    .phi_deg()
    );
    assert!(a.0[1]["eoi"]["accuracy"].as_f64().unwrap() > 0.0);
}

#[test]
fn resume_from_a_checkpoint_is_bit_identical() {
    let template = env();
    for algo in [Algo::HiMadrl, Algo::Mappo] {
        // A budget of exactly the 4 updates run, so the default linear learning-rate schedule
        // is mid-way at the checkpoint (factor 1/2) and still above 0 at the last update.
        let cfg = TrainConfig {
            t_horizon: 4 * 40,
            steps: 4 * 4 * 40,
            ..small(algo)
        };
        assert_eq!(
            cfg.lr_schedule,
            agsc_train::learn::config::LrSchedule::Linear
        );
        let mut straight = Trainer::new(cfg.clone(), &template).unwrap();
        let logs: Vec<_> = (0..4)
            .map(|_| strip(&straight.iterate().unwrap()))
            .collect();
        let dir = std::env::temp_dir().join(format!("agsc-resume-{}-{algo:?}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("checkpoint.bin");
        let mut first = Trainer::new(cfg.clone(), &template).unwrap();
        let mut resumed_logs: Vec<_> = (0..2).map(|_| strip(&first.iterate().unwrap())).collect();
        first.save(&dir).unwrap();
        drop(first);
        let (cfg2, state) = checkpoint::read(&path).unwrap();
        assert_eq!(cfg2, cfg);
        // The checkpoint is mid-episode (80 of 100 steps): the env histories are replayed.
        assert_eq!(state.envs[0].actions.len(), 80);
        let mut second = Trainer::restore(cfg2, state, &template).unwrap();
        resumed_logs.extend((0..2).map(|_| strip(&second.iterate().unwrap())));
        assert_eq!(logs, resumed_logs, "{algo:?}");
        assert!(straight.state() == second.state(), "{algo:?} states differ");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// The validations of a run's log lines, in order: (update, score, kept).
fn validations(dir: &std::path::Path) -> Vec<(u64, f64, bool)> {
    std::fs::read_to_string(dir.join("log.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let val = v.get("validation")?;
            Some((
                v["update"].as_u64().unwrap(),
                val["score"].as_f64().unwrap(),
                val["kept"].as_bool().unwrap(),
            ))
        })
        .collect()
}

/// `validated-policy.bin` holds the actors of the first validation with the highest score, its
/// deterministic λ is what `agsc eval` measures on it, and a run resumed from a checkpoint —
/// also one whose validated policy was written after that checkpoint — ends with the same file.
#[test]
fn validation_keeps_the_best_checkpoint_and_resumes_exactly() {
    use agsc_train::run::snapshot;
    let template = env();
    // Constant learning rates: the interruption below is faked by a run of half the budget,
    // which a budget-dependent schedule (the default linear one) would train differently.
    let cfg = TrainConfig {
        steps: 4 * 16 * 6,
        validate_every: 1,
        validation_episodes: 2,
        checkpoint_every: 2,
        lr_schedule: agsc_train::learn::config::LrSchedule::Constant,
        ..small(Algo::Ippo)
    };
    let base = std::env::temp_dir().join(format!("agsc-validate-{}", std::process::id()));
    let (a, b) = (base.join("a"), base.join("b"));
    for d in [&a, &b] {
        std::fs::create_dir_all(d).unwrap();
    }
    Trainer::new(cfg.clone(), &template)
        .unwrap()
        .run(Some(&a), false)
        .unwrap();
    let vals = validations(&a);
    assert_eq!(vals.len(), 6);
    let mut best = f64::NEG_INFINITY;
    let mut kept_at = 0;
    for &(u, score, kept) in &vals {
        assert!(score.is_finite());
        assert_eq!(kept, score > best, "update {u}");
        if kept {
            best = score;
            kept_at = u;
        }
    }
    let file = a.join("validated-policy.bin");
    let (_, snap) = snapshot::read(&file).unwrap();
    assert_eq!((snap.updates, snap.episode_lambda), (kept_at, Some(best)));
    let line = std::fs::read_to_string(a.join("log.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|v| v["update"].as_u64() == Some(kept_at))
        .unwrap();
    let run = agsc_train::run::load(&a, agsc_train::run::Which::Validated).unwrap();
    let (report, _) = evaluate(&run.agents, &template, 0, 0).unwrap();
    assert_eq!(
        report.lambda,
        line["validation"]["lambda_det"].as_f64().unwrap()
    );
    // Half the budget, then a resume to the full one with the finished run's validated policy
    // planted (a crash after writing it and before the checkpoint that follows).
    let half = TrainConfig {
        steps: 4 * 16 * 3,
        ..cfg.clone()
    };
    Trainer::new(half, &template)
        .unwrap()
        .run(Some(&b), false)
        .unwrap();
    for planted in [false, true] {
        let c = base.join(format!("c{planted}"));
        std::fs::create_dir_all(&c).unwrap();
        for f in ["checkpoint.bin", "log.jsonl", "validated-policy.bin"] {
            std::fs::copy(b.join(f), c.join(f)).unwrap();
        }
        if planted {
            std::fs::copy(&file, c.join("validated-policy.bin")).unwrap();
        }
        let (_, state) = checkpoint::read(&c.join("checkpoint.bin")).unwrap();
        let mut t = Trainer::restore(cfg.clone(), state, &template).unwrap();
        t.run(Some(&c), false).unwrap();
        // The same actors, validation and update; the embedded configuration may differ in
        // the budget only: when the best validation falls in the first half, the file is the
        // half run's, written under its smaller `steps` (a real interruption has one budget).
        let (cfg_c, snap_c) = snapshot::read(&c.join("validated-policy.bin")).unwrap();
        let (cfg_a, snap_a) = snapshot::read(&file).unwrap();
        assert!(snap_c == snap_a, "planted {planted}");
        assert_eq!(
            cfg_c,
            TrainConfig {
                steps: cfg_c.steps,
                ..cfg_a
            },
            "planted {planted}"
        );
        if !planted {
            assert_eq!(validations(&c), vals);
        }
    }
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn corrupt_or_truncated_checkpoints_are_rejected() {
    let template = env();
    let t = Trainer::new(small(Algo::Ippo), &template).unwrap();
    let dir = std::env::temp_dir().join(format!("agsc-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    t.save(&dir).unwrap();
    let path = dir.join("checkpoint.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&path, &bytes).unwrap();
    let e = checkpoint::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("checkpoint.bin") && e.contains("checksum"),
        "{e}"
    );
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = checkpoint::read(&path).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    std::fs::write(&path, b"hello").unwrap();
    assert!(checkpoint::read(&path)
        .unwrap_err()
        .to_string()
        .contains("magic"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// λ of the random policy (uniform UAV actions, uniform valid UGV choices), mean of 8 episodes.
fn random_lambda(template: &Env) -> f64 {
    let mut e = template.clone();
    let mut rng = ActionRng::new(11);
    let mut uav = vec![[0.0; 2]; 2];
    let mut ugv = vec![0; 2];
    let mut sum = 0.0;
    for ep in 0..8 {
        e.reset(ep);
        loop {
            rng.actions(&e, &mut uav, &mut ugv);
            if e.step(&uav, &ugv).unwrap() {
                break;
            }
        }
        sum += e.metrics().lambda;
    }
    sum / 8.0
}

/// Three seeds of a 20k-transition IPPO run all learn, by margins chosen from six seeds
/// (0–5, measured with the CPU-independent kernels: deterministic λ 4.86, 2.90, 3.38, 1.78,
/// 3.32, 5.13; 8-episode stochastic λ 4.98, 3.71, 5.38, 2.78, 3.67, 6.07; random 1.91) so that
/// any three of them pass: every seed's stochastic policy beats random by ≥ 30 %, and the
/// median deterministic policy (Beta mean, masked argmax) by ≥ 25 %. A single seed's
/// deterministic policy can still be worse than random this early (seed 3), so it is not
/// asserted per seed.
#[test]
fn a_short_run_beats_the_random_policy() {
    let template = env();
    let random = random_lambda(&template);
    let mut deterministic = Vec::new();
    for seed in 0..3 {
        let cfg = TrainConfig {
            algo: Algo::Ippo,
            envs: 16,
            t_horizon: 512,
            steps: 512 * 40,
            width: 64,
            k_epochs: 4,
            // A larger step size than the paper's 2e-4 so that 20k transitions show learning.
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            // The schedule the margins above were measured with (the default until
            // 2026-12-22; 40 updates decay it to 0.67 × its start).
            entropy_decay: 0.99,
            seed,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(cfg, &template).unwrap();
        t.run(None, false).unwrap();
        let (report, _) = evaluate(&t.agents, &template, 8, 3).unwrap();
        let stochastic = report.lambda_mean.unwrap();
        eprintln!(
            "seed {seed}: random λ {random:.3}, trained λ deterministic {:.3}, stochastic {stochastic:.3}",
            report.lambda
        );
        assert!(
            stochastic > 1.3 * random,
            "seed {seed}: stochastic λ {stochastic} vs random λ {random}"
        );
        deterministic.push(report.lambda);
    }
    deterministic.sort_by(f64::total_cmp);
    let median = deterministic[1];
    assert!(
        median > 1.25 * random,
        "median deterministic λ {median} vs random λ {random}"
    );
}

#[test]
fn mappo_critics_read_the_union_state_and_normalise_values() {
    use agsc_train::learn::train::union_states;
    let template = env();
    let d = template.obs_dim();
    let mut t = Trainer::new(small(Algo::Mappo), &template).unwrap();
    assert!(t
        .agents
        .iter()
        .all(|a| a.value_norm.is_some() && a.critics.c == 1));
    let before = t.agents[0].value_norm.clone().unwrap().mean_var();
    t.iterate().unwrap();
    let b = t.buffer();
    let u = union_states(&b.obs, d);
    assert_eq!(u.len(), b.samples() * d);
    for i in 0..b.samples() {
        for j in 0..d {
            let m = (0..4).map(|k| b.obs[k][i * d + j]).fold(f32::MIN, f32::max);
            assert_eq!(u[i * d + j], m);
        }
    }
    // The union sees more than any single agent (partial observability).
    let nz = |v: &[f32]| v.iter().filter(|&&x| x != 0.0).count();
    assert!(nz(&u) > nz(&b.obs[0]));
    // One update moved the normaliser to the scale of the λ-returns.
    let after = t.agents[0].value_norm.clone().unwrap().mean_var();
    assert_ne!(before, after);
    assert!(after.0.is_finite() && after.1 >= 1e-2);
}

/// The two i-EOI reward normalisations on the real environment: the intended posterior over
/// agents lies in (0, 1) and is not pinned to 1/E; the reference's softmax over the E envs
/// averages exactly 1/E. A finished round logs one mean return per agent, consistent with the
/// best env's return.
#[test]
fn eoi_reward_normalisations_and_round_returns() {
    let template = env();
    for mode in [EoiReward::Agents, EoiReward::Envs] {
        let cfg = TrainConfig {
            envs: 5,
            t_horizon: 5 * 100,
            steps: 5 * 100,
            eoi_reward: mode,
            ..small(Algo::IppoEoi)
        };
        let mut t = Trainer::new(cfg, &template).unwrap();
        let log = t.iterate().unwrap();
        let r_in = log.eoi.unwrap().intrinsic_mean;
        match mode {
            EoiReward::Agents => assert!(r_in > 0.0 && r_in < 1.0 && (r_in - 0.2).abs() > 1e-3),
            EoiReward::Envs => assert!((r_in - 0.2).abs() < 1e-5, "{r_in}"),
        }
        let ep = log.episode.expect("one round of 100 steps ended");
        assert_eq!(ep.returns_mean.len(), 4);
        let mean_total: f64 = ep.returns_mean.iter().sum();
        assert!(mean_total.is_finite() && ep.best_return >= mean_total - 1e-9);
        assert!(ep.xi_mean > 0.0);
    }
}
