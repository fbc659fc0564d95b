//! Trainer ↔ vehicle parity on the **trained** policies committed under
//! `results/<campus>/hi-madrl-example/final-policy.bin` (random-initialised actors are covered by
//! `onboard_parity.rs`). Observations come from stochastic episodes of the trained policy itself,
//! i.e. from the states it actually visits.
//!
//! Asserted (issue targets): the f32 runtime's actions within 1e-5 of the trainer's deterministic
//! actions (Beta mean, masked argmax) and the same UGV choice everywhere; int8 UAV actions within
//! 0.02, the same UGV choice on ≥ 99 % of observations, and a deterministic episode flown by the
//! int8 blobs within 2 % of the f32 blobs' λ — or, where the f32 episode itself is that sensitive,
//! within the λ spread of f32 episodes whose UAV actions are moved by ±2× the mean int8 action
//! error (the deterministic episode can be chaotic: on the Purdue policy a ±1e-5 nudge already
//! moves λ by 2 %; `agsc-train/examples/int8_drift.rs` measures it). `--nocapture` prints the
//! measured figures.

use std::path::{Path, PathBuf};

use agsc_core::blob::Precision;
use agsc_core::Campus;
use agsc_infer::{Action, Policy, Scratch};
use agsc_train::export::export_run;
use agsc_train::learn::rollout::{actor_outputs, choose, Decision, DetRule, EnvActions};
use agsc_train::onboard::{eval_onboard, nudged_episode};
use agsc_train::run::{self, Which};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Stochastic episodes whose states are compared (× 100 slots × 4 agents rows).
const EPISODES: u64 = 3;

fn run_dir(campus: Campus) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../results")
        .join(campus.name())
        .join("hi-madrl-example")
}

#[test]
fn trained_policies_run_the_same_onboard() {
    for campus in Campus::ALL {
        let dir = run_dir(campus);
        let run = run::load(&dir, Which::Final).unwrap();
        let mut env = run.env.clone();
        let sc = *env.scenario();
        let load = |precision| -> Vec<Vec<u8>> {
            export_run(&run, None, precision)
                .unwrap()
                .into_iter()
                .map(|b| b.bytes)
                .collect()
        };
        let (f32_blobs, int8_blobs) = (load(Precision::F32), load(Precision::Int8));
        let pf: Vec<Policy> = f32_blobs
            .iter()
            .map(|b| Policy::from_bytes(b).unwrap())
            .collect();
        let pq: Vec<Policy> = int8_blobs
            .iter()
            .map(|b| Policy::from_bytes(b).unwrap())
            .collect();
        let mut scratch = Scratch::<1024>::new();
        let (mut det, mut sto) = (EnvActions::default(), EnvActions::default());
        let (mut uav_rows, mut ugv_rows) = (0usize, 0usize);
        let (mut worst_f32, mut worst_i8, mut sum_i8) = (0.0f64, 0.0f64, 0.0f64);
        let (mut same_f32, mut same_i8) = (0usize, 0usize);
        for ep in 0..EPISODES {
            let mut rng = ChaCha8Rng::seed_from_u64(100 + ep);
            env.reset(ep);
            while !env.done() {
                let ys = actor_outputs(&run.agents, std::slice::from_ref(&env));
                choose(
                    &run.agents,
                    &ys,
                    &env,
                    0,
                    Decision::Deterministic(DetRule::CircularMean),
                    &mut det,
                );
                for k in 0..sc.num_agents() {
                    let obs = env.observation(k);
                    if k < sc.num_uav {
                        uav_rows += 1;
                        let want = det.uav[k];
                        // The heading is the direction of a vector of length R (the
                        // resultant of its Beta): parameter errors ε move it by ≈ ε/R, so the
                        // heading error is compared as R·Δ (on the circle, 1 ≡ 0) — for a
                        // broad distribution the policy has no preference to preserve.
                        let row = &ys[k][..4];
                        let sp = agsc_infer::mlp::softplus;
                        let (_, r) = agsc_infer::mlp::circular_mean_and_resultant(
                            sp(row[0]) + 1.0,
                            sp(row[2]) + 1.0,
                        );
                        let diff = |p: &Policy, scratch: &mut Scratch<1024>| {
                            let Action::Uav { heading, speed } = p.act(obs, &[], scratch).unwrap()
                            else {
                                panic!("{campus:?}: UAV blob {k} gave a UGV action");
                            };
                            let dh = (f64::from(heading) - want[0]).abs();
                            (f64::from(r) * dh.min(1.0 - dh))
                                .max((f64::from(speed) - want[1]).abs())
                        };
                        worst_f32 = worst_f32.max(diff(&pf[k], &mut scratch));
                        let d = diff(&pq[k], &mut scratch);
                        worst_i8 = worst_i8.max(d);
                        sum_i8 += d;
                    } else {
                        ugv_rows += 1;
                        let g = k - sc.num_uav;
                        let want = det.ugv[g];
                        for (p, same) in [(&pf[k], &mut same_f32), (&pq[k], &mut same_i8)] {
                            let Action::Ugv { choice } =
                                p.act(obs, env.mask(g), &mut scratch).unwrap()
                            else {
                                panic!("{campus:?}: UGV blob {k} gave a UAV action");
                            };
                            *same += usize::from(usize::from(choice) == want);
                        }
                    }
                }
                choose(
                    &run.agents,
                    &ys,
                    &env,
                    0,
                    Decision::Sample(&mut rng),
                    &mut sto,
                );
                env.step(&sto.uav, &sto.ugv).unwrap();
            }
        }
        assert!(uav_rows + ugv_rows >= 1000);
        let lam = |precision| {
            eval_onboard(&dir, Which::Final, precision, 0, None, None)
                .unwrap()
                .lambda
        };
        let (lam_f32, lam_i8) = (lam(Precision::F32), lam(Precision::Int8));
        let lam_rel = (lam_i8 - lam_f32).abs() / lam_f32;
        let delta = 2.0 * sum_i8 / uav_rows as f64;
        let spread = (0..16u64)
            .map(|seq| {
                (nudged_episode(&mut env, &pf, delta, seq).unwrap().lambda - lam_f32).abs()
                    / lam_f32
            })
            .fold(0.0f64, f64::max);
        eprintln!(
            "{campus:?}: {uav_rows} UAV rows, worst |Δa| (heading weighted by R) f32 {worst_f32:.2e}, int8 {worst_i8:.2e}; \
             {ugv_rows} UGV rows, same action f32 {same_f32}, int8 {same_i8}; deterministic λ \
             f32 {lam_f32:.6}, int8 {lam_i8:.6} ({:.2} %); f32 λ spread under ±{delta:.1e} UAV \
             nudges {:.2} %",
            100.0 * lam_rel,
            100.0 * spread
        );
        assert!(
            worst_f32 <= 1e-5,
            "{campus:?}: f32 UAV actions differ by {worst_f32}"
        );
        assert_eq!(same_f32, ugv_rows, "{campus:?}: f32 UGV choices");
        assert!(
            worst_i8 <= 0.02,
            "{campus:?}: int8 UAV actions differ by {worst_i8}"
        );
        assert!(
            same_i8 * 100 >= 99 * ugv_rows,
            "{campus:?}: int8 UGV choice agrees on {same_i8}/{ugv_rows}"
        );
        assert!(
            lam_rel <= 0.02_f64.max(spread),
            "{campus:?}: int8 λ {lam_i8} is {:.2} % from f32 λ {lam_f32} (spread {:.2} %)",
            100.0 * lam_rel,
            100.0 * spread
        );
    }
}

/// `agsc eval` counts the deterministic slots in which a UAV's heading has no preferred
/// direction: the Purdue example policy (the annealed-rate default, seed 1) has a Beta(1, 1)-like
/// heading in 2 of its 100 slots for each UAV (the constant-rate default's example had 0 and 10,
/// the decaying entropy bonus's 83 for uav2; RESULTS.md, "Where things stand").
#[test]
fn the_example_policys_directionless_headings_are_counted() {
    let r = agsc_train::learn::eval::eval_run_dir(&run_dir(Campus::Purdue), Which::Final, 0, None)
        .unwrap();
    assert_eq!(r.uniform_heading_slots, Some(vec![2, 2]));
}
