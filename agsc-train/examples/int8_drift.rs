//! How far the int8 runtime is from the f32 one on a trained run, step by step, and how
//! sensitive the deterministic episode's λ is to action differences of that size.
//!
//! `cargo run --release -p agsc-train --example int8_drift -- RUN_DIR [best|final|checkpoint]`
//!
//! 1. Along the f32 runtime's deterministic episode, every agent's action from the f32 and the
//!    int8 blobs on the same observation: the largest and mean UAV action difference, the UGV
//!    choices that agree, and how many of the 79 input quads are nonzero.
//! 2. λ of the episode each runtime flies on its own (what `agsc eval --runtime` reports).
//! 3. λ of the f32 episode with every UAV action component moved by ±δ (a fixed pseudo-random
//!    sign per component and step, three sign sequences per δ): if λ moves by more than the
//!    target for δ far below the int8 differences, the single-episode λ cannot tell whether
//!    the int8 runtime is accurate enough.

use agsc_core::blob::Precision;
use agsc_infer::ActionRule;
use agsc_infer::{Action, Policy};
use agsc_train::export::export_run;
use agsc_train::onboard::{fly_episode, nudged_episode, PolicyScratch};
use agsc_train::run::{load, Which};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().ok_or("usage: int8_drift RUN_DIR [which]")?);
    let which = match args.next().as_deref() {
        None | Some("checkpoint") => Which::Checkpoint,
        Some("best") => Which::Best,
        Some("final") => Which::Final,
        Some(other) => return Err(format!("unknown policy {other}").into()),
    };
    let run = load(&dir, which)?;
    let blobs = |precision| -> Result<Vec<Vec<u8>>, Box<dyn std::error::Error>> {
        let exported = export_run(&run, None, precision)?;
        Ok(exported.into_iter().map(|b| b.bytes).collect())
    };
    let (f32_blobs, int8_blobs) = (blobs(Precision::F32)?, blobs(Precision::Int8)?);
    let f32_policies = f32_blobs
        .iter()
        .map(|b| Policy::from_bytes(b))
        .collect::<Result<Vec<_>, _>>()?;
    let int8_policies = int8_blobs
        .iter()
        .map(|b| Policy::from_bytes(b))
        .collect::<Result<Vec<_>, _>>()?;
    let mut env = run.env.clone();
    let nu = env.scenario().num_uav;
    let mut scratch = PolicyScratch::new();

    // 1. Step by step along the f32 episode.
    let (mut worst, mut sum, mut uav_rows) = (0.0f32, 0.0f64, 0usize);
    let (mut same, mut ugv_rows) = (0usize, 0usize);
    let mut nonzero_quads = Vec::new();
    let mut uav = vec![[0.0f64; 2]; nu];
    let mut ugv = vec![0usize; env.scenario().num_ugv];
    env.reset(0);
    while !env.done() {
        for (k, (pf, pq)) in f32_policies.iter().zip(&int8_policies).enumerate() {
            let mask = if k < nu { &[][..] } else { env.mask(k - nu) };
            let obs = env.observation(k);
            let quads = obs.chunks_exact(4);
            nonzero_quads.push(quads.filter(|c| c.iter().any(|&v| v != 0.0)).count());
            match (
                pf.act(obs, mask, &mut scratch)?,
                pq.act(obs, mask, &mut scratch)?,
            ) {
                (
                    Action::Uav { heading, speed },
                    Action::Uav {
                        heading: h8,
                        speed: s8,
                    },
                ) => {
                    let d = (heading - h8).abs().max((speed - s8).abs());
                    worst = worst.max(d);
                    sum += f64::from(d);
                    uav_rows += 1;
                    uav[k] = [f64::from(heading), f64::from(speed)];
                }
                (Action::Ugv { choice }, Action::Ugv { choice: c8 }) => {
                    same += usize::from(choice == c8);
                    ugv_rows += 1;
                    ugv[k - nu] = usize::from(choice);
                }
                _ => return Err("the f32 and int8 blobs disagree on the agent kind".into()),
            }
        }
        env.step(&uav, &ugv)?;
    }
    nonzero_quads.sort_unstable();
    let median = nonzero_quads
        .get(nonzero_quads.len() / 2)
        .copied()
        .unwrap_or(0);
    println!(
        "along the f32 episode: UAV |Δa| max {worst:.3e}, mean {:.3e} ({uav_rows} rows); UGV same \
         choice {same}/{ugv_rows}; nonzero input quads: median {median}, max {}",
        sum / uav_rows.max(1) as f64,
        nonzero_quads.last().copied().unwrap_or(0)
    );

    // 2. Each runtime's own episode.
    let lambda_f32 = fly_episode(&mut env, &f32_blobs, ActionRule::Deterministic)?
        .metrics
        .lambda;
    let lambda_int8 = fly_episode(&mut env, &int8_blobs, ActionRule::Deterministic)?
        .metrics
        .lambda;
    println!(
        "lambda: f32 {lambda_f32:.4}, int8 {lambda_int8:.4} ({:+.2} %)",
        100.0 * (lambda_int8 / lambda_f32 - 1.0)
    );

    // 3. The f32 episode with perturbed UAV actions.
    for delta in [1e-6, 1e-5, 1e-4, 1e-3] {
        let lambdas = (0..3u64)
            .map(|seq| nudged_episode(&mut env, &f32_policies, delta, seq).map(|m| m.lambda))
            .collect::<Result<Vec<_>, _>>()?;
        println!(
            "f32 episode, UAV actions ±{delta:.0e}: lambda {}",
            lambdas
                .iter()
                .map(|l| format!("{l:.4} ({:+.1} %)", 100.0 * (l / lambda_f32 - 1.0)))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}
