//! Criterion benchmark of the training kernels on the shapes of a default update (minibatch 64,
//! observation 316, width 150, the four critics' first layer 600 wide), for every kernel set the
//! CPU supports. Throughput is reported in elements (= multiply-adds), so GFLOP/s is twice the
//! reported Gelem/s.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

use agsc_kernels::{self as kernels, matmul, sparse_bwd, sparse_fwd, KernelSet, View};

fn data(len: usize) -> Vec<f32> {
    (0..len)
        .map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5)
        .collect()
}

fn bench(c: &mut Criterion) {
    // (name, m, n, k, lhs transposed, rhs transposed): forward hidden layer, its weight
    // gradient, its input gradient, the dense first layer of four critics.
    let shapes = [
        ("fwd 64x150x150", 64, 150, 150, false, false),
        ("dW 150x150x64", 150, 150, 64, true, false),
        ("dA 64x150x150", 64, 150, 150, false, true),
        ("fwd0 64x600x316", 64, 600, 316, false, false),
        ("head 64x1x150", 64, 1, 150, false, false),
    ];
    let mut g = c.benchmark_group("matmul");
    for set in KernelSet::all_supported() {
        kernels::force(set).expect("supported");
        for &(name, m, n, k, lt, rt) in &shapes {
            let a = data(m * k);
            let b = data(k * n);
            let mut out = vec![0.0f32; m * n];
            g.throughput(Throughput::Elements((m * n * k) as u64));
            g.bench_function(BenchmarkId::new(set.name(), name), |bench| {
                bench.iter(|| {
                    let lhs = if lt {
                        View::transposed(&a, m)
                    } else {
                        View::rows(&a, k)
                    };
                    let rhs = if rt {
                        View::transposed(&b, k)
                    } else {
                        View::rows(&b, n)
                    };
                    matmul(m, n, k, &mut out, n, false, lhs, rhs);
                    std::hint::black_box(&out);
                })
            });
        }
    }
    g.finish();
    // The row-sparse first layer at the density of a Purdue observation (≈ 7 % of 316
    // features nonzero): the actor (150 wide) and the four critics fused (600 wide).
    let (rows, d, per_row) = (64, 316, 22);
    let (mut start, mut idx, mut val) = (vec![0u32], Vec::new(), Vec::new());
    for r in 0..rows {
        for j in 0..per_row {
            idx.push(((r * 13 + j * 14) % d) as u32);
            val.push(0.25 + j as f32 / 64.0);
        }
        let row = &mut idx[r * per_row..];
        row.sort_unstable();
        start.push(idx.len() as u32);
    }
    let mut g = c.benchmark_group("sparse");
    for set in KernelSet::all_supported() {
        kernels::force(set).expect("supported");
        for n in [150, 600] {
            let w = data(d * n);
            let dz = data(rows * n);
            let mut out = vec![0.0f32; rows * n];
            let mut dw = vec![0.0f32; d * n];
            g.throughput(Throughput::Elements((rows * per_row * n) as u64));
            g.bench_function(
                BenchmarkId::new(set.name(), format!("fwd {rows}x{n}")),
                |b| {
                    b.iter(|| {
                        sparse_fwd(&start, &idx, &val, &w, n, &mut out);
                        std::hint::black_box(&out);
                    })
                },
            );
            g.bench_function(
                BenchmarkId::new(set.name(), format!("bwd {rows}x{n}")),
                |b| {
                    b.iter(|| {
                        sparse_bwd(&start, &idx, &val, &dz, n, &mut dw);
                        std::hint::black_box(&dw);
                    })
                },
            );
        }
    }
    g.finish();
    kernels::force(KernelSet::best()).expect("supported");
}

criterion_group!(benches, bench);
criterion_main!(benches);
