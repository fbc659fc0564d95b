//! Table III's variants of the learners: shared parameters (`share_params`) and centralised
//! critics (`central_critic`). Shared learners stay identical across the vehicles of a type,
//! centralised critics read the union state, both train, evaluate, export one blob per vehicle
//! (the shared actor's one-hot id folded into the first layer) and are deterministic.

use std::path::PathBuf;

use agsc_core::blob::Precision;
use agsc_core::{Campus, Profile};
use agsc_infer::ActionRule;
use agsc_infer::{Action, Policy, Scratch};
use agsc_train::export::export_run;
use agsc_train::learn::checkpoint::digest;
use agsc_train::learn::config::{Algo, TrainConfig};
use agsc_train::learn::eval::{episode, eval_run_dir};
use agsc_train::learn::gae::{gae, GaeParams};
use agsc_train::learn::losses::explained_variance;
use agsc_train::learn::mlp::BankScratch;
use agsc_train::learn::rollout::{actor_outputs, choose, Decision, DetRule, EnvActions};
use agsc_train::learn::train::{critic_union_states, union_states, Trainer};
use agsc_train::onboard::fly_episode;
use agsc_train::run::{self, template_env, Which};
use agsc_train::scenario::load_env;

fn tiny(campus: Campus, algo: Algo) -> TrainConfig {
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
        seed: 3,
        threads: 2,
        ..TrainConfig::default()
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("agsc-variants-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// With `share_params`, every vehicle of a type holds the same learner (actor, critic bank,
/// optimiser states, LCF, value normaliser) after every update, its inputs are one one-hot id
/// wider than the observation, and the update moves the parameters.
#[test]
fn shared_learners_stay_identical_within_a_type() {
    let mut three_one = tiny(Campus::Purdue, Algo::Mappo);
    three_one.scenario.num_uav = Some(3);
    three_one.scenario.num_ugv = Some(1);
    for cfg in [
        TrainConfig {
            share_params: true,
            ..tiny(Campus::Purdue, Algo::HiMadrl)
        },
        TrainConfig {
            share_params: true,
            central_critic: true,
            ..tiny(Campus::Ncsu, Algo::IppoEoi)
        },
        TrainConfig {
            share_params: true,
            ..three_one
        },
    ] {
        let env = template_env(&cfg).unwrap();
        let sc = *env.scenario();
        let mut t = Trainer::new(cfg.clone(), &env).unwrap();
        let init = t.agents.clone();
        let groups = [0..sc.num_uav, sc.num_uav..sc.num_agents()];
        for _ in 0..3 {
            let log = t.iterate().unwrap();
            for (g, width) in groups.iter().zip([sc.num_uav, sc.num_ugv]) {
                let first = &t.agents[g.start];
                assert_eq!(first.actor.d, env.obs_dim() + width, "{:?}", cfg.algo);
                assert_eq!(first.critics.d, env.obs_dim() + width);
                for k in g.clone() {
                    assert_eq!(&t.agents[k], first, "{:?} agent {k}", cfg.algo);
                    assert_eq!(log.agents[k], log.agents[g.start]);
                }
                assert_ne!(first.actor.params, init[g.start].actor.params);
                assert_ne!(first.critics.params, init[g.start].critics.params);
            }
        }
    }
}

/// Without `share_params` the vehicles of a type learn apart (the control for the test above).
#[test]
fn separate_learners_differ() {
    let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let mut t = Trainer::new(tiny(Campus::Purdue, Algo::Ippo), &env).unwrap();
    t.iterate().unwrap();
    assert_ne!(t.agents[0].actor.params, t.agents[1].actor.params);
    assert_eq!(t.agents[0].actor.d, env.obs_dim());
}

/// The explained variance an update logs for agent k's V, recomputed here from the critics
/// before the update evaluated on `x` / `x_next` (IPPO: one reward stream, no EOI).
fn expected_ev(t: &Trainer, k: usize, x: &[f32], x_next: &[f32]) -> f64 {
    let buf = t.buffer();
    let n = buf.samples();
    let mut s = BankScratch::default();
    t.agents[k].critics.forward(x, n, &mut s);
    let v = s.y[..n].to_vec();
    t.agents[k].critics.forward(x_next, n, &mut s);
    let vn = s.y[..n].to_vec();
    let (mut adv, mut ret) = (vec![0.0; n], vec![0.0; n]);
    let cfg = &t.cfg;
    let p = GaeParams {
        gamma: cfg.gamma,
        lambda: cfg.gae_lambda,
    };
    gae(
        &buf.reward[k],
        &v,
        &vn,
        &buf.dones,
        buf.len,
        buf.n_envs,
        p,
        &mut adv,
        &mut ret,
    )
    .unwrap();
    explained_variance(&v, &ret).unwrap()
}

/// With `central_critic` the critics read the union state: the helper the update uses gives
/// the union of the agents' observations (MAPPO too, plain IPPO nothing), and the explained
/// variance each agent's update logs is the one of its critic on the union state, not on its
/// own observation.
#[test]
fn central_critics_read_the_union_state() {
    let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let cc = TrainConfig {
        central_critic: true,
        ..tiny(Campus::Purdue, Algo::Ippo)
    };
    let mut t = Trainer::new(cc.clone(), &env).unwrap();
    t.collect().unwrap();
    let buf = t.buffer().clone();
    let d = buf.obs_dim;
    let (u, un) = critic_union_states(&cc, &buf).unwrap();
    assert_eq!(u, union_states(&buf.obs, d));
    assert_eq!(un, union_states(&buf.next_obs, d));
    assert!(critic_union_states(&tiny(Campus::Purdue, Algo::Ippo), &buf).is_none());
    assert!(critic_union_states(&tiny(Campus::Purdue, Algo::Mappo), &buf).is_some());
    // The union differs from every agent's own observation.
    assert!((0..4).all(|k| buf.obs[k] != u));
    let want: Vec<f64> = (0..4).map(|k| expected_ev(&t, k, &u, &un)).collect();
    let local: Vec<f64> = (0..4)
        .map(|k| expected_ev(&t, k, &buf.obs[k], &buf.next_obs[k]))
        .collect();
    let (_, stats) = t.update().unwrap();
    for k in 0..4 {
        assert_eq!(stats[k].explained_variance, want[k], "agent {k}");
        assert_ne!(stats[k].explained_variance, local[k], "agent {k}");
    }
    // And the plain run logs the local one.
    let mut p = Trainer::new(tiny(Campus::Purdue, Algo::Ippo), &env).unwrap();
    p.collect().unwrap();
    assert_eq!(p.buffer().obs, buf.obs);
    let (_, stats) = p.update().unwrap();
    for k in 0..4 {
        assert_eq!(stats[k].explained_variance, local[k], "agent {k}");
    }
}

#[test]
fn central_critic_is_refused_where_it_does_not_apply() {
    let bad = TrainConfig {
        central_critic: true,
        ..tiny(Campus::Purdue, Algo::Mappo)
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("central_critic") && e.contains("mappo"), "{e}");
}

/// A tiny SP run, CC run and SP + CC run each train into a run directory, evaluate, and
/// export one blob per vehicle; the f32 blobs act like the trainer's deterministic policy on
/// the states of a stochastic episode (UAV actions within 1e-5, the same UGV choice), and fly
/// a whole deterministic episode through the onboard runtime.
#[test]
fn variants_train_evaluate_and_export() {
    for (name, sp, cc) in [
        ("sp", true, false),
        ("cc", false, true),
        ("spcc", true, true),
    ] {
        let dir = tmp(name);
        let cfg = TrainConfig {
            share_params: sp,
            central_critic: cc,
            steps: 4 * 16 * 2,
            ..tiny(Campus::Ncsu, Algo::HiMadrl)
        };
        let env = template_env(&cfg).unwrap();
        let mut t = Trainer::new(cfg.clone(), &env).unwrap();
        t.run(Some(&dir), false).unwrap();
        let r = eval_run_dir(&dir, Which::Final, 2, None).unwrap();
        assert_eq!(r.episodes, 2);
        assert!(r.lambda.is_finite() && r.lambda_mean.is_some());
        let run = run::load(&dir, Which::Final).unwrap();
        for precision in [Precision::F32, Precision::Int8] {
            let blobs = export_run(&run, None, precision).unwrap();
            assert_eq!(blobs.len(), 4, "{name}");
            let bytes: Vec<Vec<u8>> = blobs.into_iter().map(|b| b.bytes).collect();
            let mut fly = env.clone();
            let m = fly_episode(&mut fly, &bytes, ActionRule::Deterministic)
                .unwrap()
                .metrics;
            assert!(m.lambda.is_finite());
            if precision == Precision::Int8 {
                continue;
            }
            let policies: Vec<Policy> = bytes
                .iter()
                .map(|b| Policy::from_bytes(b).unwrap())
                .collect();
            let mut scratch: Scratch<1024> = Scratch::new();
            let mut e = env.clone();
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(7);
            // A stochastic episode, re-walked state by state, comparing at each one.
            let file = episode(&run.agents, &mut e, 0, Decision::Sample(&mut rng)).unwrap();
            e.reset(0);
            let sc = *e.scenario();
            let mut worst = 0.0f32;
            for row in &file.rows {
                let ys = actor_outputs(&run.agents, std::slice::from_ref(&e));
                let mut det = EnvActions::default();
                choose(
                    &run.agents,
                    &ys,
                    &e,
                    0,
                    Decision::Deterministic(DetRule::CircularMean),
                    &mut det,
                );
                for (k, p) in policies.iter().enumerate() {
                    let mask: &[bool] = if k < sc.num_uav {
                        &[]
                    } else {
                        e.mask(k - sc.num_uav)
                    };
                    match p.act(e.observation(k), mask, &mut scratch).unwrap() {
                        Action::Uav { heading, speed } => {
                            worst = worst.max((heading - det.act_u[2 * k]).abs());
                            worst = worst.max((speed - det.act_u[2 * k + 1]).abs());
                        }
                        Action::Ugv { choice } => {
                            assert_eq!(choice as usize, det.ugv[k - sc.num_uav], "{name}")
                        }
                    }
                }
                e.step(&row.uav, &row.ugv).unwrap();
            }
            assert!(worst < 1e-5, "{name}: f32 blob off by {worst}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// Same seed, same SP + CC run bit for bit (with 1 and 2 worker threads); another seed
/// another run.
#[test]
fn variants_are_deterministic() {
    let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let run = |seed: u64, threads: usize| {
        let cfg = TrainConfig {
            share_params: true,
            central_critic: true,
            seed,
            threads,
            ..tiny(Campus::Purdue, Algo::HiMadrl)
        };
        let mut t = Trainer::new(cfg, &env).unwrap();
        for _ in 0..2 {
            t.iterate().unwrap();
        }
        digest(&t.state())
    };
    let a = run(3, 2);
    assert_eq!(a, run(3, 1));
    assert_ne!(a, run(4, 2));
}

/// Table IV's linear schedule: the logged ω_in of updates 0, 1, 2 of a 3-update budget is
/// ω·(1, 2/3, 1/3); the default keeps ω constant (and the golden runs bit for bit).
#[test]
fn linear_eoi_schedule_falls_to_zero_over_the_budget() {
    use agsc_train::learn::config::EoiSchedule;
    let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
    let w = 0.003;
    for (schedule, want) in [
        (
            EoiSchedule::Linear,
            [w, w * (1.0 - 1.0 / 3.0), w * (1.0 - 2.0 / 3.0)],
        ),
        (EoiSchedule::Exponential, [w; 3]),
        (EoiSchedule::Constant, [w; 3]),
    ] {
        let cfg = TrainConfig {
            eoi_coef: w,
            eoi_coef_schedule: schedule,
            ..tiny(Campus::Purdue, Algo::IppoEoi)
        };
        let mut t = Trainer::new(cfg, &env).unwrap();
        for (u, want) in want.iter().enumerate() {
            let log = t.iterate().unwrap();
            assert_eq!(log.eoi_coef, Some(*want), "{schedule:?} update {u}");
        }
    }
}

/// `ugv_entropy_scale` weights only the UGVs' entropy term: from the same first rollout, one
/// update leaves every UAV learner bit-identical to the unscaled run and moves every UGV actor.
#[test]
fn the_ugv_entropy_scale_changes_only_the_ugvs_update() {
    let cfg = tiny(Campus::Purdue, Algo::HiMadrl);
    let env = template_env(&cfg).unwrap();
    let after_one_update = |scale: f64| {
        let mut t = Trainer::new(
            TrainConfig {
                ugv_entropy_scale: scale,
                ..cfg.clone()
            },
            &env,
        )
        .unwrap();
        t.iterate().unwrap();
        t.state().agents
    };
    let (a, b) = (after_one_update(1.0), after_one_update(50.0));
    let sc = env.scenario();
    for k in 0..sc.num_uav {
        assert!(a[k] == b[k], "uav {k} changed");
    }
    for k in sc.num_uav..sc.num_uav + sc.num_ugv {
        assert!(a[k] != b[k], "ugv {k} did not change");
    }
}
