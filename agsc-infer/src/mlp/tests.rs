use super::*;
use std::vec::Vec;

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Natural-order values into the dense pair-permuted layout of [`QInput`].
fn permute(x: &[i16]) -> Vec<i16> {
    let mut q = x.to_vec();
    for c in q.chunks_exact_mut(4) {
        c.swap(1, 2);
    }
    q
}

fn naive_i64(w: &[u8], x: &[i16]) -> i64 {
    w.iter()
        .zip(x)
        .map(|(&a, &b)| i64::from(a as i8) * i64::from(b))
        .sum()
}

/// Quantised values of `input` in natural order.
fn values(input: &QInput<'_>) -> Vec<i16> {
    (0..input.len()).map(|i| input.get(i).unwrap()).collect()
}

#[test]
fn pair_permutation_swaps_the_middle_of_each_quad() {
    assert_eq!(PAIR_PERM[..8], [0, 2, 1, 3, 4, 6, 5, 7]);
    assert_eq!(permute(&[0, 1, 2, 3, 4, 5]), [0, 2, 1, 3, 4, 5]);
}

#[test]
fn dot_products_match_naive_for_all_tail_lengths() {
    for n in 0..3 * I8_LANES + 7 {
        let w: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
        let x: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let naive: f64 = w.iter().zip(&x).map(|(a, b)| *a as f64 * *b as f64).sum();
        assert!((dot_f32(&bytes(&w), &x) as f64 - naive).abs() < 1e-5, "{n}");
        let wq: Vec<u8> = (0..n).map(|i| (i as i32 * 37 - 128) as u8).collect();
        let xq: Vec<i16> = (0..n)
            .map(|i| (i as i32 * 7919 % 65535 - 32767) as i16)
            .collect();
        let want = naive_i64(&wq, &xq);
        assert_eq!(i64::from(dot_i8(&wq, &permute(&xq))), want, "{n}");
        // Extra weight bytes are ignored; a short row gives 0.
        let mut longer = wq.clone();
        longer.push(0x7f);
        assert_eq!(i64::from(dot_i8(&longer, &permute(&xq))), want, "{n}");
        if n > 0 {
            assert_eq!(dot_i8(&wq[1..], &permute(&xq)), 0);
        }
    }
}

#[test]
fn qmax_keeps_the_accumulator_in_i32() {
    for n in [
        1usize,
        2,
        150,
        316,
        512,
        513,
        516,
        517,
        1000,
        65_535,
        1 << 24,
        usize::MAX,
    ] {
        let q = qmax_for(n);
        assert!((0..=32767).contains(&q), "{n}");
        // 128·qmax·n ≤ 2³¹ − 1, and qmax is the largest such value (or 32767).
        let bound = |q: i32| (128 * q as u128).saturating_mul(n as u128);
        assert!(bound(q) <= i32::MAX as u128, "{n}");
        assert!(q == 32767 || bound(q + 1) > i32::MAX as u128, "{n}");
    }
    assert_eq!(qmax_for(0), 32767);
    assert_eq!(qmax_for(512), 32767);
    assert_eq!(qmax_for(513), 32704);
    assert_eq!(qmax_for(1 << 24), 0);
    // The extreme sum for the widest blob layer: every weight −128, every input at ±qmax.
    let n = 65_535;
    let w = std::vec![0x80u8; n];
    let x = std::vec![-1.0f32; n];
    let mut q = std::vec![0i16; n];
    let input = quantize_input(&x, &mut q);
    assert_eq!(input.get(0), Some(-qmax_for(n) as i16));
    let want = 128 * i64::from(qmax_for(n)) * n as i64;
    assert!(want <= i64::from(i32::MAX));
    assert_eq!(i64::from(dot_row(&w, &input)), want);
    assert_eq!(dot_rows3_portable([&w[..]; 3], &input), [want as i32; 3]);
}

#[test]
fn quantize_rounds_half_away_from_zero() {
    // max|x| = 32767 = qmax, so the scale is 1 and x_q = round(x) exactly.
    let x = [
        32767.0,
        0.5 - 2f32.powi(-25),
        0.5,
        1.5,
        2.5,
        -0.5,
        -2.5,
        16383.5,
        -32766.5,
        0.25,
        -0.0,
        1.4999999,
    ];
    let mut q = [0i16; 12];
    let input = quantize_input(&x, &mut q);
    assert_eq!(input.scale(), 1.0);
    assert_eq!(input.sparse_quads(), None, "every quad is nonzero: dense");
    let want = [32767, 0, 1, 2, 3, -1, -3, 16384, -32767, 0, 0, 1];
    assert_eq!(values(&input), want);
    assert_eq!(
        q[..4],
        [32767, 1, 0, 2],
        "quads are stored as [x0, x2, x1, x3]"
    );
    // The dense-only entry point writes the same layout.
    let mut q2 = [0i16; 12];
    assert_eq!(quantize_symmetric(&x, &mut q2), 1.0);
    assert_eq!(q2, q);
}

#[test]
fn quantize_scales_to_qmax_and_handles_degenerate_inputs() {
    let mut q = [0i16; 5];
    let input = quantize_input(&[1.0, -1.0, 0.5, 0.25, 0.0], &mut q);
    assert_eq!(input.scale(), 1.0 / 32767.0);
    assert_eq!(values(&input), [32767, -32767, 16384, 8192, 0]);
    // All zeros: scale 0 and zeros (sparse: nothing but the sentinel and the tail).
    let mut q = [7i16; 9];
    let input = quantize_input(&[0.0; 9], &mut q);
    assert_eq!(input.scale(), 0.0);
    assert_eq!(input.sparse_quads(), Some(0));
    assert_eq!(values(&input), [0; 9]);
    // Non-finite or vanishing max|x|: zeros, no panic.
    for bad in [
        [0.5, f32::NAN],
        [f32::INFINITY, 1.0],
        [0.0, f32::NEG_INFINITY],
        [1e-40, -1e-36],
    ] {
        let mut q = [7i16; 4];
        let input = quantize_input(&[bad[0], bad[1], -0.0, 0.0], &mut q);
        assert_eq!(
            (input.scale(), values(&input)),
            (0.0, std::vec![0; 4]),
            "{bad:?}"
        );
    }
    // Largest finite magnitudes quantise normally.
    let mut q = [0i16; 2];
    let input = quantize_input(&[f32::MAX, -f32::MAX / 4.0], &mut q);
    assert_eq!(values(&input), [32767, -8192]);
    // `q` shorter than `x`: the common prefix; empty input.
    let mut q = [0i16; 2];
    assert_eq!(quantize_input(&[1.0, 2.0, 3.0], &mut q).len(), 2);
    assert!(quantize_input(&[], &mut q).is_empty());
}

#[test]
fn sparse_layout_skips_zero_quads_and_sums_the_same() {
    for n in [4usize, 9, 16, 33, 150, 316] {
        let rows: Vec<u8> = (0..3 * n).map(|i| (i * 97 % 256) as u8).collect();
        let rows = [&rows[..n], &rows[n..2 * n], &rows[2 * n..]];
        for density in [0usize, 1, 3, 5, 10] {
            // Quads with a nonzero value every `10 / density` quads, and a nonzero tail.
            let x: Vec<f32> = (0..n)
                .map(|i| {
                    let quad_on = density > 0 && (i / 4) % (10 / density.max(1)) == 0;
                    if quad_on || i >= n / 4 * 4 {
                        ((i as f32) * 0.7).sin()
                    } else {
                        0.0
                    }
                })
                .collect();
            let mut qs = std::vec![0i16; n];
            let sparse = quantize_input(&x, &mut qs);
            let mut qd = std::vec![0i16; n];
            let scale = quantize_symmetric(&x, &mut qd);
            assert_eq!(sparse.scale(), scale);
            let nonzero = x
                .chunks_exact(4)
                .filter(|c| c.iter().any(|&v| v != 0.0))
                .count();
            let fits = 6 * nonzero + 2 + n % 4 <= n;
            assert_eq!(
                sparse.sparse_quads(),
                fits.then_some(nonzero),
                "{n} {density}"
            );
            let natural: Vec<i16> = {
                let mut v = qd.clone();
                for c in v[..n / 4 * 4].chunks_exact_mut(4) {
                    c.swap(1, 2);
                }
                v
            };
            assert_eq!(values(&sparse), natural, "{n} {density}");
            let want = rows.map(|r| naive_i64(r, &natural) as i32);
            assert_eq!(rows.map(|r| dot_row(r, &sparse)), want);
            assert_eq!(dot_rows3(rows, &sparse), want);
            assert_eq!(dot_rows3_portable(rows, &sparse), want);
            assert_eq!(dot_i8_rows3(rows, &qd), want);
            // A row shorter than the input gives zeros rather than a panic.
            assert_eq!(
                dot_rows3([&rows[0][1..], rows[1], rows[2]], &sparse),
                [0; 3]
            );
        }
    }
}

#[test]
fn dense_layers_match_naive_for_odd_and_even_shapes() {
    for (n_in, n_out) in [
        (1, 1),
        (3, 2),
        (17, 5),
        (33, 4),
        (316, 7),
        (150, 10),
        (8, 3),
    ] {
        let w: Vec<f32> = (0..n_in * n_out)
            .map(|i| ((i * 7919 % 201) as f32 - 100.0) / 300.0)
            .collect();
        let b: Vec<f32> = (0..n_out).map(|o| o as f32 * 0.1 - 0.2).collect();
        for sparse_x in [false, true] {
            let x: Vec<f32> = (0..n_in)
                .map(|i| match sparse_x && i % 16 >= 4 {
                    true => 0.0,
                    false => (i as f32 * 0.3).sin(),
                })
                .collect();
            let mut y = std::vec![0.0f32; n_out];
            dense_f32(&bytes(&w), &bytes(&b), &x, &mut y);
            for o in 0..n_out {
                let naive: f64 = b[o] as f64
                    + (0..n_in)
                        .map(|i| w[o * n_in + i] as f64 * x[i] as f64)
                        .sum::<f64>();
                assert!((y[o] as f64 - naive).abs() < 1e-5, "{n_in}x{n_out} row {o}");
            }
            // int8 with unit scales on already-integral weights: exact up to the input rounding.
            let wq: Vec<u8> = (0..n_in * n_out).map(|i| (i * 31 % 256) as u8).collect();
            let ones = bytes(&std::vec![1.0f32; n_out]);
            let mut q = std::vec![0i16; n_in];
            let mut yq = std::vec![0.0f32; n_out];
            let mut yb = std::vec![0.0f32; n_out];
            dense_i8_impl(&wq, &ones, &bytes(&b), &x, &mut q, &mut yb, true);
            dense_i8_impl(&wq, &ones, &bytes(&b), &x, &mut q, &mut yq, false);
            assert_eq!(yq, yb, "row-blocked and per-row int8 loops agree exactly");
            let input = quantize_input(&x, &mut q);
            let (s_x, xq) = (input.scale(), values(&input));
            for o in 0..n_out {
                let row = &wq[o * n_in..(o + 1) * n_in];
                let acc = naive_i64(row, &xq) as i32;
                assert_eq!(yq[o], b[o] + acc as f32 * s_x, "{n_in}x{n_out} row {o}");
                assert_eq!(dot_i8_rows3([row; 3], &permute(&xq)), [acc; 3]);
            }
        }
    }
}

#[test]
fn int8_layer_is_close_to_f32_with_i16_inputs() {
    // Per-channel int8 weights, i16 inputs: the input rounding is now far below the weights'.
    let (n_in, n_out) = (316, 150);
    let w: Vec<f32> = (0..n_in * n_out)
        .map(|i| ((i * 7919 % 2001) as f32 - 1000.0) / 18_000.0)
        .collect();
    let x: Vec<f32> = (0..n_in).map(|i| (i as f32 * 0.37).sin() * 0.9).collect();
    let (wq, scales) = crate::host::quantize_per_channel(&w, n_out, n_in);
    let wq: Vec<u8> = wq.iter().map(|&v| v as u8).collect();
    let bias = bytes(&std::vec![0.0f32; n_out]);
    let (mut y8, mut yf) = (std::vec![0.0f32; n_out], std::vec![0.0f32; n_out]);
    let mut q = std::vec![0i16; n_in];
    dense_i8(&wq, &bytes(&scales), &bias, &x, &mut q, &mut y8);
    // Reference: the dequantised int8 weights times the exact input.
    for o in 0..n_out {
        let exact: f64 = (0..n_in)
            .map(|i| f64::from(wq[o * n_in + i] as i8) * f64::from(scales[o]) * f64::from(x[i]))
            .sum();
        yf[o] = exact as f32;
    }
    let worst = y8
        .iter()
        .zip(&yf)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    // The input step is max|x|/32767 ≈ 2.7e-5; the rounding errors add up to ≈ 1e-5 here.
    assert!(worst < 1e-4, "i16 input rounding error {worst}");
}

#[test]
fn rows_missing_from_weights_or_outputs_are_skipped_without_panic() {
    let x = [0.5f32, -0.25, 0.0, 1.0, 0.3];
    let mut q = [0i16; 5];
    for blocked in [false, true] {
        let mut y = [9.0f32; 4];
        // Weights for 2 rows only, scales and bias for 1: rows 0–1 computed, 2–3 untouched.
        dense_i8_impl(
            &[1u8; 10],
            &bytes(&[1.0]),
            &bytes(&[0.5]),
            &x,
            &mut q,
            &mut y,
            blocked,
        );
        assert_eq!(y[2..], [9.0, 9.0]);
        assert!(y[0].is_finite() && y[1].is_finite());
        // `q` shorter than `x`: the layer sees the first `q.len()` inputs.
        let mut y = [0.0f32; 1];
        dense_i8_impl(
            &[1u8; 5],
            &bytes(&[1.0]),
            &bytes(&[0.0]),
            &x,
            &mut q[..2],
            &mut y,
            blocked,
        );
        assert!((y[0] - 0.25).abs() < 1e-4, "{}", y[0]);
    }
}

#[test]
fn three_row_kernel_matches_single_rows() {
    for n in 0..70 {
        let w: Vec<u8> = (0..3 * n).map(|i| (i * 97 % 256) as u8).collect();
        let q: Vec<i16> = (0..n)
            .map(|i| (i as i32 * 8053 % 65535 - 32767) as i16)
            .collect();
        let rows = [&w[..n], &w[n..2 * n], &w[2 * n..]];
        let want = rows.map(|r| dot_i8(r, &q));
        assert_eq!(dot_i8_rows3_portable(rows, &q), want, "{n}");
        assert_eq!(dot_i8_rows3(rows, &q), want, "{n}");
    }
    // A row shorter than the input gives zeros rather than a panic.
    assert_eq!(dot_i8_rows3([&[1u8][..], &[1], &[]], &[1]), [0; SMLAD_ROWS]);
}

#[test]
fn tanh_fast_tracks_libm() {
    // Dense grid: every 2⁻¹⁴ over [−12, 12] (393,217 points), plus every float in [0, 2⁻¹⁰].
    let mut worst = (0.0f32, 0.0f32);
    let mut check = |x: f32| {
        let (got, want) = (tanh_fast(x), libm::tanhf(x));
        let err = (got - want).abs();
        if err > worst.0 {
            worst = (err, x);
        }
        // Close to odd, though not bit for bit.
        assert!((tanh_fast(-x) + got).abs() <= 2.4e-7, "odd at {x}");
    };
    for i in -(12 << 14)..=(12 << 14) {
        check(i as f32 / 16384.0);
    }
    for bits in (0..0x3A80_0000u32).step_by(9973) {
        check(f32::from_bits(bits));
    }
    eprintln!("tanh_fast: max |error| {:.3e} at x = {}", worst.0, worst.1);
    // Measured: 1.192e-7 = 2⁻²³ (two ulps just below 1) at x = ±1.0299.
    assert!(
        worst.0 <= 1.2e-7,
        "max |tanh_fast − tanhf| = {} at {}",
        worst.0,
        worst.1
    );
    // Zeros, saturation, NaN.
    assert_eq!(tanh_fast(0.0), 0.0);
    assert_eq!(tanh_fast(-0.0), 0.0);
    for big in [9.0f32, 20.0, 1e30, f32::MAX, f32::INFINITY] {
        assert!((tanh_fast(big) - 1.0).abs() <= 6e-8, "{big}");
        assert!((tanh_fast(-big) + 1.0).abs() <= 6e-8, "-{big}");
        assert_eq!(tanh_fast(big), tanh_fast(TANH_CLAMP));
    }
    assert!(tanh_fast(f32::NAN).is_nan());
    assert!(tanh_fast(-f32::NAN).is_nan());
    // The int8 activation uses it, the f32 one keeps libm.
    let mut y = [0.3f32, -2.0];
    activate_fast(Activation::Tanh, &mut y);
    assert_eq!(y, [tanh_fast(0.3), tanh_fast(-2.0)]);
    let mut y = [0.3f32, -2.0];
    activate(Activation::Tanh, &mut y);
    assert_eq!(y, [libm::tanhf(0.3), libm::tanhf(-2.0)]);
}

/// Every `f32` in `[−12, 12]` (≈ 2.2e9 values; run with
/// `cargo test --release -p agsc-infer --lib tanh_fast_exhaustive -- --ignored`).
#[test]
#[ignore = "exhaustive: about two minutes in release"]
fn tanh_fast_exhaustive() {
    let (mut worst, mut at) = (0.0f32, 0.0f32);
    for bits in 0..=12.0f32.to_bits() {
        for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
            let err = (tanh_fast(x) - libm::tanhf(x)).abs();
            if err > worst {
                (worst, at) = (err, x);
            }
        }
    }
    eprintln!("tanh_fast over every float in [−12, 12]: max |error| {worst:.3e} at {at}");
    assert!(worst <= 1.2e-7, "{worst} at {at}");
}

#[test]
fn heads() {
    assert!((softplus(0.0) - core::f32::consts::LN_2).abs() < 1e-7);
    assert_eq!(softplus(100.0), 100.0);
    assert!(softplus(-100.0) >= 0.0);
    assert_eq!(beta_mean(3.0, 3.0), 0.5);
    assert!(beta_mean(50.0, -50.0) > 0.97);
    assert_eq!(masked_argmax(&[1.0, 3.0, 3.0], &[true; 3]), Some(1));
    assert_eq!(
        masked_argmax(&[1.0, 3.0, 2.0], &[true, false, true]),
        Some(2)
    );
    assert_eq!(masked_argmax(&[1.0, 3.0], &[false, false]), Some(0));
    assert_eq!(masked_argmax(&[f32::NAN, 3.0], &[false, true]), Some(1));
    assert_eq!(masked_argmax(&[f32::NAN, 3.0], &[true, true]), None);
}

/// Direction of `E[exp(i·2π·a)]`, `a ~ Beta(α, β)`, in turns, by midpoint quadrature in f64 of
/// the unnormalised density (the normalisation does not change the direction); also the
/// resultant length.
fn quadrature_circular_mean(alpha: f64, beta: f64) -> (f64, f64) {
    let n = 200_000;
    let log_density = |x: f64| (alpha - 1.0) * x.ln() + (beta - 1.0) * (1.0 - x).ln();
    // Scaled by the density at the mode so that narrow distributions do not underflow.
    let mode = if alpha + beta > 2.0 {
        ((alpha - 1.0) / (alpha + beta - 2.0)).clamp(1e-12, 1.0 - 1e-12)
    } else {
        0.5
    };
    let peak = log_density(mode);
    let (mut re, mut im, mut mass) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..n {
        let x = (i as f64 + 0.5) / n as f64;
        let w = (log_density(x) - peak).exp();
        let t = std::f64::consts::TAU * x;
        re += w * t.cos();
        im += w * t.sin();
        mass += w;
    }
    let turn = im.atan2(re) / std::f64::consts::TAU;
    (turn.rem_euclid(1.0), (re * re + im * im).sqrt() / mass)
}

#[test]
fn circular_mean_matches_closed_forms() {
    // Beta(1, 2): density 2(1 − x), E[e^{2πix}] = i/π → a quarter turn (its mean is 1/3).
    assert!((circular_mean_of_beta(1.0, 2.0) - 0.25).abs() < 2e-6);
    assert!((circular_mean_of_beta(2.0, 1.0) - 0.75).abs() < 2e-6);
    // Symmetric distributions point at the middle.
    for a in [1.5f32, 3.0, 40.0, 5000.0] {
        assert!((circular_mean_of_beta(a, a) - 0.5).abs() < 2e-6, "{a}");
    }
    // Uniform: no direction, the Beta mean is used.
    assert_eq!(circular_mean_of_beta(1.0, 1.0), 0.5);
    assert!(circular_mean_of_beta(f32::NAN, 2.0).is_nan());
    // An infinite β is a point mass at 0.
    assert_eq!(circular_mean_of_beta(2.0, f32::INFINITY), 0.0);
    // Through the softplus parameterisation.
    assert_eq!(
        beta_circular_mean(0.3, -1.2),
        circular_mean_of_beta(softplus(0.3) + 1.0, softplus(-1.2) + 1.0)
    );
}

#[test]
fn circular_mean_matches_quadrature() {
    let grid = [1.0f32, 1.05, 1.3, 2.0, 3.7, 9.0, 30.0, 150.0, 2000.0];
    let mut worst = 0.0f64;
    for &a in &grid {
        for &b in &grid {
            let (turn, resultant) = quadrature_circular_mean(a as f64, b as f64);
            let got = circular_mean_of_beta(a, b) as f64;
            assert!((0.0..=1.0).contains(&got), "{a} {b}: {got}");
            if resultant < 0.01 {
                continue;
            }
            // Distance on the circle, in turns.
            let d = (got - turn).rem_euclid(1.0);
            let d = d.min(1.0 - d);
            worst = worst.max(d);
            assert!(d < 2e-5, "Beta({a}, {b}): {got} against {turn}");
        }
    }
    assert!(worst > 0.0, "the comparison ran");
}
