//! Trainer ↔ vehicle parity: the dfdx actors of `agsc-train` exported as policy blobs and run by
//! the no_std runtime of `agsc-infer` compute what the trainer computes, on simulator observations.

use std::sync::Arc;

use agsc_core::blob::Precision;
use agsc_core::{Campus, Scenario};
use agsc_infer::ActionRule;
use agsc_infer::{Action, Policy, Scratch};
use agsc_train::bench::ActionRng;
use agsc_train::export::policy_blob;
use agsc_train::learn::oracle::nets::{ugv_actor, HeadNet, Network, UavActor};
use agsc_train::onboard::fly_episode;
use agsc_train::scenario::load_campus;
use agsc_train::sim::{CampusData, Env};
use dfdx::prelude::*;

struct Setup {
    sc: Scenario,
    data: Arc<CampusData>,
    uav: UavActor,
    ugv: HeadNet,
}

fn setup(campus: Campus, seed: u64) -> Setup {
    let sc = Scenario::reference(campus);
    let data = Arc::new(load_campus(campus, sc.ugv_actions, None).unwrap());
    let dev = Cpu::default();
    Setup {
        uav: UavActor::new(&dev, sc.obs_dim(), 150, 2, seed),
        ugv: ugv_actor(&dev, sc.obs_dim(), 150, sc.ugv_actions, seed + 1),
        sc,
        data,
    }
}

/// Observations (and, for UGV rows, masks) from random episodes: `episodes × 100 × K` rows.
fn observations(s: &Setup, episodes: u64) -> Vec<(usize, Vec<f32>, Vec<bool>)> {
    let mut env = Env::new(s.sc, s.data.clone()).unwrap();
    let mut rng = ActionRng::new(11);
    let (mut uav, mut ugv) = ([[0.0; 2]; 2], [0usize; 2]);
    let mut rows = Vec::new();
    for e in 0..episodes {
        env.reset(e);
        while !env.done() {
            for k in 0..4 {
                let mask = if k < 2 {
                    vec![]
                } else {
                    env.mask(k - 2).to_vec()
                };
                rows.push((k, env.observation(k).to_vec(), mask));
            }
            rng.actions(&env, &mut uav, &mut ugv);
            env.step(&uav, &ugv).unwrap();
        }
    }
    rows
}

fn blobs(s: &Setup, precision: Precision) -> Vec<Vec<u8>> {
    (0..4)
        .map(|k| {
            let layers = if k < 2 {
                s.uav.export()
            } else {
                s.ugv.export()
            };
            policy_blob(&s.sc, &s.data, k, &layers, precision).unwrap()
        })
        .collect()
}

/// The trainer's deterministic outputs for a batch: UAV heading (circular mean of its Beta,
/// the rule of the exported `BetaCircularMean` head) and speed (Beta mean), UGV logits.
fn trainer_outputs(s: &Setup, rows: &[Vec<f32>], uav: bool) -> Vec<Vec<f32>> {
    let dev = Cpu::default();
    let dim = s.sc.obs_dim();
    let flat: Vec<f32> = rows.iter().flatten().copied().collect();
    let x: Tensor<(usize, usize), f32, Cpu> = dev.tensor_from_vec(flat, (rows.len(), dim));
    if uav {
        let (a, b) = s.uav.forward(x);
        let (a, b) = (a.as_vec(), b.as_vec());
        a.chunks(2)
            .zip(b.chunks(2))
            .map(|(a, b)| {
                vec![
                    agsc_infer::mlp::circular_mean_of_beta(a[0], b[0]),
                    a[1] / (a[1] + b[1]),
                ]
            })
            .collect()
    } else {
        let n = s.sc.ugv_actions;
        s.ugv
            .forward(x)
            .as_vec()
            .chunks(n)
            .map(|c| c.to_vec())
            .collect()
    }
}

fn masked_argmax(logits: &[f32], mask: &[bool]) -> usize {
    let mut best = None::<(usize, f32)>;
    for (i, (&l, &m)) in logits.iter().zip(mask).enumerate() {
        if m && best.is_none_or(|(_, b)| l > b) {
            best = Some((i, l));
        }
    }
    best.map(|b| b.0).unwrap_or(0)
}

#[test]
fn f32_runtime_matches_dfdx_and_int8_stays_close() {
    for campus in Campus::ALL {
        let s = setup(campus, 3);
        let rows = observations(&s, 3);
        assert!(rows.len() >= 1000);
        let f32_blobs = blobs(&s, Precision::F32);
        let int8_blobs = blobs(&s, Precision::Int8);
        let pf: Vec<Policy> = f32_blobs
            .iter()
            .map(|b| Policy::from_bytes(b).unwrap())
            .collect();
        let pq: Vec<Policy> = int8_blobs
            .iter()
            .map(|b| Policy::from_bytes(b).unwrap())
            .collect();
        let mut scratch = Scratch::<1024>::new();
        let (mut uav_rows, mut ugv_rows) = (Vec::new(), Vec::new());
        for (k, o, m) in &rows {
            if *k < 2 {
                uav_rows.push((*k, o.clone()));
            } else {
                ugv_rows.push((*k, o.clone(), m.clone()));
            }
        }
        // UAVs: circular-mean heading, Beta-mean speed.
        let obs: Vec<Vec<f32>> = uav_rows.iter().map(|r| r.1.clone()).collect();
        let want = trainer_outputs(&s, &obs, true);
        let (mut worst_f32, mut worst_i8) = (0.0f32, 0.0f32);
        for ((k, o), w) in uav_rows.iter().zip(&want) {
            for (p, worst) in [(&pf[*k], &mut worst_f32), (&pq[*k], &mut worst_i8)] {
                let Action::Uav { heading, speed } = p.act(o, &[], &mut scratch).unwrap() else {
                    panic!("UAV blob gave a UGV action");
                };
                // The heading is an angle: compare on the circle (1 ≡ 0).
                let dh = (heading - w[0]).abs();
                *worst = worst.max(dh.min(1.0 - dh)).max((speed - w[1]).abs());
            }
        }
        assert!(
            worst_f32 <= 1e-5,
            "{campus:?}: f32 UAV actions differ by {worst_f32}"
        );
        // Measured with int16 layer inputs: 9.8e-5 (Purdue), 1.5e-4 (NCSU); with int8 inputs
        // 2.1e-4 and 3.3e-4, when the bound was 0.02.
        assert!(
            worst_i8 <= 0.002,
            "{campus:?}: int8 UAV actions differ by {worst_i8}"
        );
        // UGVs: logits and masked argmax.
        let obs: Vec<Vec<f32>> = ugv_rows.iter().map(|r| r.1.clone()).collect();
        let want = trainer_outputs(&s, &obs, false);
        let (mut worst_logit, mut same_f32, mut same_i8) = (0.0f32, 0usize, 0usize);
        for ((k, o, m), w) in ugv_rows.iter().zip(&want) {
            let got = pf[*k].head_outputs(o, &mut scratch).unwrap().to_vec();
            for (g, t) in got.iter().zip(w) {
                worst_logit = worst_logit.max((g - t).abs());
            }
            let target = masked_argmax(w, m);
            for (p, same) in [(&pf[*k], &mut same_f32), (&pq[*k], &mut same_i8)] {
                let Action::Ugv { choice } = p.act(o, m, &mut scratch).unwrap() else {
                    panic!("UGV blob gave a UAV action");
                };
                *same += usize::from(choice as usize == target);
            }
        }
        let n = ugv_rows.len();
        assert!(
            worst_logit <= 1e-5,
            "{campus:?}: f32 logits differ by {worst_logit}"
        );
        assert_eq!(same_f32, n, "{campus:?}: f32 argmax");
        assert!(
            same_i8 * 100 >= 99 * n,
            "{campus:?}: int8 argmax agrees on {same_i8}/{n}"
        );
        eprintln!(
            "{campus:?}: {} UAV rows, worst |Δa| f32 {worst_f32:.2e}, int8 {worst_i8:.2e}; {n} UGV rows, \
             worst |Δlogit| f32 {worst_logit:.2e}, int8 same action {same_i8}/{n}",
            uav_rows.len()
        );
    }
}

#[test]
fn exported_blobs_fly_a_whole_episode() {
    for campus in Campus::ALL {
        let s = setup(campus, 5);
        let mut env = Env::new(s.sc, s.data.clone()).unwrap();
        let det = ActionRule::Deterministic;
        let f = fly_episode(&mut env, &blobs(&s, Precision::F32), det).unwrap();
        let (mf, rf) = (f.metrics, f.returns);
        let mf2 = fly_episode(&mut env, &blobs(&s, Precision::F32), det)
            .unwrap()
            .metrics;
        assert_eq!(mf, mf2, "deterministic policies fly the same episode twice");
        let mq = fly_episode(&mut env, &blobs(&s, Precision::Int8), det)
            .unwrap()
            .metrics;
        eprintln!(
            "{campus:?}: f32 λ = {:.6}, int8 λ = {:.6}, returns {rf:?}",
            mf.lambda, mq.lambda
        );
        assert!(mf.lambda.is_finite() && mf.lambda > 0.0);
        assert!(
            (mq.lambda - mf.lambda).abs() <= 0.02 * mf.lambda,
            "{campus:?}: int8 λ {} vs f32 λ {}",
            mq.lambda,
            mf.lambda
        );
        // Wrong agent order is refused, not flown.
        let mut wrong = blobs(&s, Precision::F32);
        wrong.swap(0, 2);
        assert!(fly_episode(&mut env, &wrong, det).is_err());
    }
}

/// The sampled rule in-process: one seed, one episode (the same actions and metrics twice);
/// another seed, another episode; the actions replay to the same metrics through `agsc replay`'s
/// path (written as an action file and parsed back); and the evaluation protocol's sampled
/// episode `s` is the episode flown with seed `s`.
#[test]
fn sampled_blobs_fly_reproducible_replayable_episodes() {
    use agsc_train::onboard::{evaluate, fly_episode};
    use agsc_train::sim::replay::{format_action_file, parse_action_file, replay};
    let s = setup(Campus::Purdue, 5);
    let mut env = Env::new(s.sc, s.data.clone()).unwrap();
    for precision in [Precision::F32, Precision::Int8] {
        let b = blobs(&s, precision);
        let fly = |env: &mut Env, rule| fly_episode(env, &b, rule).unwrap();
        let a = fly(&mut env, ActionRule::Sampled { seed: 7 });
        let again = fly(&mut env, ActionRule::Sampled { seed: 7 });
        assert_eq!(
            a.actions, again.actions,
            "{precision:?}: one seed, one episode"
        );
        assert_eq!(a.metrics, again.metrics);
        let other = fly(&mut env, ActionRule::Sampled { seed: 8 });
        assert_ne!(
            a.actions, other.actions,
            "{precision:?}: seeds 7 and 8 fly the same"
        );
        let det = fly(&mut env, ActionRule::Deterministic);
        assert_ne!(
            a.actions, det.actions,
            "{precision:?}: sampling changed nothing"
        );
        let text = format_action_file(&a.actions);
        let path = std::path::Path::new("sampled.csv");
        let (nu, ng) = (s.sc.num_uav, s.sc.num_ugv);
        let parsed = parse_action_file(&text, path, nu, ng, s.sc.num_slots).unwrap();
        let mut r = env.clone();
        let out = replay(&mut r, &parsed, path).unwrap();
        assert_eq!(
            out.metrics, a.metrics,
            "{precision:?}: the sampled episode replays"
        );
        assert_eq!(out.returns, a.returns);
        let e = evaluate(&mut env, &b, 3).unwrap();
        assert_eq!(e.deterministic.metrics, det.metrics);
        assert_eq!(e.sampled.len(), 3);
        let s2 = fly(&mut env, ActionRule::Sampled { seed: 2 });
        assert_eq!(
            e.sampled[2], s2.metrics,
            "{precision:?}: sampled episode 2 = seed 2"
        );
    }
}
