//! Minimum and median time per forward pass of the default actors, robust to a busy machine
//! (criterion's mean suffers when other jobs share the cores).
//!
//! `cargo run --release -p agsc-infer --example forward_timing`

use std::hint::black_box;
use std::time::Instant;

use agsc_core::blob::{AgentKind, Precision};
use agsc_infer::host::{BlobSpec, SplitMix64};
use agsc_infer::{Policy, Scratch};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut rng = SplitMix64(99);
    let dense: Vec<f32> = (0..316).map(|_| rng.next_f32()).collect();
    // Observation-like: the 16 vehicle values and 1 quad in 5 of the PoI values nonzero (the
    // int8 first layer skips the all-zero quads).
    let sparse: Vec<f32> = dense
        .iter()
        .enumerate()
        .map(|(i, &v)| if i < 16 || (i / 4) % 5 == 0 { v } else { 0.0 })
        .collect();
    for (kind, precision, obs, what) in [
        (AgentKind::Uav, Precision::F32, &dense, "dense obs"),
        (AgentKind::Uav, Precision::Int8, &dense, "dense obs"),
        (AgentKind::Uav, Precision::Int8, &sparse, "sparse obs"),
        (AgentKind::Ugv, Precision::F32, &dense, "dense obs"),
        (AgentKind::Ugv, Precision::Int8, &dense, "dense obs"),
        (AgentKind::Ugv, Precision::Int8, &sparse, "sparse obs"),
    ] {
        let bytes = BlobSpec::example(kind, 1).encode(precision)?;
        let policy = Policy::from_bytes(&bytes)?;
        let mask = vec![true; policy.mask_len()];
        let mut scratch = Scratch::<316>::for_policy(&policy)?;
        const BATCH: u32 = 200;
        let mut per_call = Vec::new();
        for _ in 0..300 {
            let start = Instant::now();
            for _ in 0..BATCH {
                black_box(policy.act(black_box(obs), &mask, &mut scratch)?);
            }
            per_call.push(start.elapsed().as_secs_f64() * 1e6 / f64::from(BATCH));
        }
        per_call.sort_by(f64::total_cmp);
        println!(
            "{kind:?} {precision:?}, {what}: min {:.2} µs, median {:.2} µs, blob {} bytes",
            per_call[0],
            per_call[per_call.len() / 2],
            bytes.len()
        );
    }
    Ok(())
}
