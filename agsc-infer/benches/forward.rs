//! Forward-pass cost of the default actors (316 → 150 → 150 → heads), f32 and int8.
//!
//! `cargo bench -p agsc-infer --bench forward`

use agsc_core::blob::{AgentKind, Precision};
use agsc_infer::host::{BlobSpec, SplitMix64};
use agsc_infer::{Policy, Scratch};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn observation(rng: &mut SplitMix64) -> Vec<f32> {
    (0..316).map(|_| rng.next_f32()).collect()
}

fn forward(c: &mut Criterion) {
    let mut rng = SplitMix64(99);
    let obs = observation(&mut rng);
    let mut group = c.benchmark_group("forward");
    for (kind, name) in [(AgentKind::Uav, "uav"), (AgentKind::Ugv, "ugv")] {
        let spec = BlobSpec::example(kind, 1);
        for (precision, pname) in [(Precision::F32, "f32"), (Precision::Int8, "int8")] {
            let bytes = spec.encode(precision).expect("example blob encodes");
            let policy = Policy::from_bytes(&bytes).expect("example blob decodes");
            let mask = vec![true; policy.mask_len()];
            let mut scratch = Scratch::<316>::for_policy(&policy).expect("scratch fits");
            group.bench_function(format!("{name}_{pname}"), |b| {
                b.iter(|| {
                    policy
                        .act(black_box(&obs), black_box(&mask), &mut scratch)
                        .expect("finite observation")
                })
            });
        }
    }
    let spec = BlobSpec::example(AgentKind::Uav, 1);
    let bytes = spec.encode(Precision::F32).expect("example blob encodes");
    group.bench_function("decode_validate_uav_f32", |b| {
        b.iter(|| Policy::from_bytes(black_box(&bytes)).expect("decodes"))
    });
    group.finish();
}

fn kernels(c: &mut Criterion) {
    let mut rng = SplitMix64(5);
    let x = observation(&mut rng);
    let w: Vec<u8> = (0..316 * 150)
        .flat_map(|_| rng.uniform(-0.06, 0.06).to_le_bytes())
        .collect();
    let wq: Vec<u8> = (0..316 * 150).map(|_| rng.next_u64() as u8).collect();
    let bias: Vec<u8> = (0..150).flat_map(|_| 0.01f32.to_le_bytes()).collect();
    let scales: Vec<u8> = (0..150).flat_map(|_| 0.0005f32.to_le_bytes()).collect();
    let mut y = vec![0.0f32; 150];
    let mut q = vec![0i16; 316];
    let mut group = c.benchmark_group("kernels");
    group.bench_function("dense_316x150_f32", |b| {
        b.iter(|| agsc_infer::mlp::dense_f32(black_box(&w), &bias, black_box(&x), &mut y))
    });
    group.bench_function("dense_316x150_int8", |b| {
        b.iter(|| {
            agsc_infer::mlp::dense_i8(
                black_box(&wq),
                &scales,
                &bias,
                black_box(&x),
                &mut q,
                &mut y,
            )
        })
    });
    // An observation-like input: 85 % of the quads all zero (the sparse layout).
    let sparse: Vec<f32> = x
        .iter()
        .enumerate()
        .map(|(i, &v)| if (i / 4) % 7 == 0 { v } else { 0.0 })
        .collect();
    group.bench_function("dense_316x150_int8_sparse_input", |b| {
        b.iter(|| {
            agsc_infer::mlp::dense_i8(
                black_box(&wq),
                &scales,
                &bias,
                black_box(&sparse),
                &mut q,
                &mut y,
            )
        })
    });
    group.bench_function("tanh_150", |b| {
        b.iter(|| {
            y.copy_from_slice(&x[..150]);
            agsc_infer::mlp::activate(agsc_core::blob::Activation::Tanh, black_box(&mut y))
        })
    });
    group.bench_function("tanh_fast_150", |b| {
        b.iter(|| {
            y.copy_from_slice(&x[..150]);
            agsc_infer::mlp::activate_fast(agsc_core::blob::Activation::Tanh, black_box(&mut y))
        })
    });
    group.finish();
}

criterion_group!(benches, forward, kernels);
criterion_main!(benches);
