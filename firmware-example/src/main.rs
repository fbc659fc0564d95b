//! Self-test: runs the embedded policies on the embedded observations, prints the actions over
//! semihosting and exits 0 only if every action — deterministic, and sampled with the case's
//! stream — is bit-identical to the host runtime's.
//! Also prints the cost of one forward (DWT cycles if modelled; SysTick ticks and calibrated
//! instructions, exact under QEMU `-icount shift=0`) and the agent's memory.
//!
//! `cargo run --release` (QEMU runner in `.cargo/config.toml`).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::hprintln;
use firmware_example::{data, Cases, Counters, Expected};
use panic_semihosting as _;

use agsc_infer::agent::DefaultAgent;
use agsc_infer::sample::vehicle_rng;
use agsc_infer::{Action, InferError, Policy, Scratch};
use rand_core::RngCore;

/// The self-test's form of an action.
fn expected_of(result: Option<&Result<Action, InferError>>) -> Option<Expected> {
    match result {
        Some(Ok(Action::Uav { heading, speed })) => {
            Some(Expected::Uav(heading.to_bits(), speed.to_bits()))
        }
        Some(Ok(Action::Ugv { choice })) => Some(Expected::Ugv(*choice)),
        _ => None,
    }
}

/// Runs one blob's cases; returns (cases, mismatches).
fn run(
    name: &str,
    blob: &[u8],
    (obs, expected): (&[u8], &[u8]),
    counters: &mut Counters,
) -> (usize, usize) {
    let policy = match Policy::from_bytes(blob) {
        Ok(p) => p,
        Err(e) => {
            hprintln!("{}: blob rejected: {}", name, e);
            return (1, 1);
        }
    };
    let cases = Cases::new(obs, expected, policy.obs_dim(), policy.mask_len());
    let mut scratch = Scratch::<316>::new();
    let mut obs = [0.0f32; 316];
    let mut mask = [false; 16];
    let (dim, n) = (policy.obs_dim(), policy.mask_len());
    let mut bad = 0;
    for i in 0..cases.len() {
        let Some(expected) = cases.get(i, &mut obs, &mut mask) else {
            hprintln!("{} case {}: malformed", name, i);
            bad += 1;
            continue;
        };
        let mut result = None;
        let cost = counters.measure(|| {
            result = Some(policy.act(&obs[..dim], &mask[..n], &mut scratch));
        });
        let got = expected_of(result.as_ref());
        let mut stream = vehicle_rng(i as u64, usize::from(policy.blob().agent.index));
        let mut sampled = None;
        let sample_cost = counters.measure(|| {
            sampled = Some(policy.sample(&obs[..dim], &mask[..n], &mut scratch, &mut stream));
        });
        let sampled = expected_of(sampled.as_ref());
        let sampled_ok =
            sampled == Some(expected.sampled) && stream.next_u32() == expected.next_draw;
        let ok = got == Some(expected.act) && sampled_ok;
        // The first layer skips the quads of the observation that are all zero.
        let quads = dim / 4;
        let nonzero = obs[..4 * quads]
            .chunks_exact(4)
            .filter(|c| c.iter().any(|&v| v != 0.0))
            .count();
        bad += usize::from(!ok);
        match got {
            Some(Expected::Uav(h, s)) => hprintln!(
                "{} case {}: heading {:08x} speed {:08x} (f32 bits) {} | {} ticks ≈ {} instr, dwt {} | obs quads nonzero {}/{}",
                name, i, h, s,
                if ok { "== host" } else { "!= HOST" },
                cost.systick_ticks, counters.instructions(cost), cost.dwt_cycles, nonzero, quads
            ),
            Some(Expected::Ugv(c)) => hprintln!(
                "{} case {}: choice {} {} | {} ticks ≈ {} instr, dwt {} | obs quads nonzero {}/{}",
                name, i, c, if ok { "== host" } else { "!= HOST" },
                cost.systick_ticks, counters.instructions(cost), cost.dwt_cycles, nonzero, quads
            ),
            None => match result {
                Some(Err(e)) => hprintln!("{} case {}: policy error: {}", name, i, e),
                _ => hprintln!("{} case {}: wrong action kind", name, i),
            },
        }
        let verdict = if sampled_ok { "== host" } else { "!= HOST" };
        match sampled {
            Some(Expected::Uav(h, s)) => hprintln!(
                "{} case {}: sampled heading {:08x} speed {:08x} {} | {} ticks ≈ {} instr",
                name,
                i,
                h,
                s,
                verdict,
                sample_cost.systick_ticks,
                counters.instructions(sample_cost)
            ),
            Some(Expected::Ugv(c)) => hprintln!(
                "{} case {}: sampled choice {} {} | {} ticks ≈ {} instr",
                name,
                i,
                c,
                verdict,
                sample_cost.systick_ticks,
                counters.instructions(sample_cost)
            ),
            None => hprintln!("{} case {}: sampling failed", name, i),
        }
    }
    (cases.len(), bad)
}

/// A word-aligned `i16` buffer, like `Scratch`'s (the `smlad` kernels' `ldrd` needs it).
#[repr(C, align(4))]
struct AlignedQ([i16; 316]);

/// The `smlad` kernels against the portable definitions on pseudo-random rows of every length
/// 0..=40 and the actor's widths: the dense kernel on raw inputs (aligned, and unaligned for
/// the fallback), the sparse one on quantised inputs with zero quads. Returns the mismatches.
fn kernel_check() -> usize {
    use agsc_infer::mlp::{
        dot_i8_rows3, dot_i8_rows3_portable, dot_rows3, dot_rows3_portable, quantize_input,
    };
    let mut w = [0u8; 3 * 316];
    let mut q = AlignedQ([0; 316]);
    let mut x = [0.0f32; 316];
    let mut state = 0x2545_F491u32;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state
    };
    let (mut bad, mut checked, mut sparse) = (0, 0, 0);
    for n in (0..=40).chain([149, 150, 315, 316]) {
        for round in 0..4 {
            w.iter_mut().for_each(|b| *b = next() as u8);
            // Include the extremes −128 / 127 of the weights and ±32767 of the inputs.
            q.0.iter_mut()
                .for_each(|v| *v = ((next() % 65535) as i32 - 32767) as i16);
            w[0] = 0x80;
            q.0[0] = -32767;
            let rows = [&w[..n], &w[316..316 + n], &w[632..632 + n]];
            let start = usize::from(round == 3 && n > 0); // one unaligned slice per length
            let qs = &q.0[start..n.max(start)];
            let rows = rows.map(|r| &r[..qs.len()]);
            bad += usize::from(dot_i8_rows3(rows, qs) != dot_i8_rows3_portable(rows, qs));
            checked += 1;
            // Quantised inputs with about two thirds of the quads all zero.
            for quad in x[..n].chunks_mut(4) {
                let zero = next() % 3 != 0;
                for v in quad {
                    *v = if zero {
                        0.0
                    } else {
                        (next() % 2001) as f32 - 1000.0
                    };
                }
            }
            let rows = [&w[..n], &w[316..316 + n], &w[632..632 + n]];
            let input = quantize_input(&x[..n], &mut q.0);
            sparse += usize::from(input.sparse_quads().is_some());
            bad += usize::from(dot_rows3(rows, &input) != dot_rows3_portable(rows, &input));
            checked += 1;
        }
    }
    hprintln!(
        "kernel check: smlad kernels == portable on {} of {} row triples ({} sparse inputs)",
        checked - bad,
        checked,
        sparse
    );
    bad + layer_check(&mut next)
}

/// `dense_i8` (assembly block loops) against `dense_i8_portable` on dense and sparse inputs:
/// the int8 layers of the UAV and UGV blobs, and small layers of every width mod 4 and
/// height mod 3. Returns the number of layers whose outputs differ in any bit.
fn layer_check(next: &mut impl FnMut() -> u32) -> usize {
    use agsc_core::blob::Weights;
    use agsc_infer::mlp::{dense_i8, dense_i8_portable};
    let mut w = [0u8; 2048];
    w.iter_mut().for_each(|b| *b = next() as u8);
    let mut sb = [0u8; 4 * 8];
    for (k, c) in sb.chunks_exact_mut(4).enumerate() {
        c.copy_from_slice(&(0.001 * (k + 1) as f32).to_le_bytes());
    }
    let mut x = [0.0f32; 316];
    let mut q = AlignedQ([0; 316]);
    let (mut y, mut y_ref) = ([0.0f32; 150], [0.0f32; 150]);
    let (mut bad, mut checked) = (0, 0);
    let mut compare = |weights: &[u8], scales: &[u8], bias: &[u8], n: usize, out: usize| {
        for zeros in [0, 2] {
            for quad in x[..n].chunks_mut(4) {
                let zero = zeros > 0 && next() % 3 < zeros;
                for v in quad {
                    *v = if zero {
                        0.0
                    } else {
                        ((next() % 2001) as f32 - 1000.0) / 700.0
                    };
                }
            }
            dense_i8(weights, scales, bias, &x[..n], &mut q.0, &mut y[..out]);
            dense_i8_portable(weights, scales, bias, &x[..n], &mut q.0, &mut y_ref[..out]);
            let same = y[..out]
                .iter()
                .zip(&y_ref[..out])
                .all(|(a, b)| a.to_bits() == b.to_bits());
            bad += usize::from(!same);
            checked += 1;
        }
    };
    for blob in [data::UAV_I8, data::UGV_I8] {
        let Ok(policy) = Policy::from_bytes(blob) else {
            continue;
        };
        let b = policy.blob();
        let heads = match b.actor.head {
            agsc_core::blob::Head::BetaMean { alpha, beta, .. }
            | agsc_core::blob::Head::BetaCircularMean { alpha, beta, .. } => {
                [Some(alpha), Some(beta)]
            }
            agsc_core::blob::Head::MaskedArgmax { logits, .. } => [Some(logits), None],
        };
        for layer in b
            .actor
            .trunk
            .iter()
            .copied()
            .chain(heads.into_iter().flatten())
        {
            if let Weights::Int8 {
                weights,
                scales,
                bias,
            } = layer.weights
            {
                compare(weights, scales, bias, layer.in_len(), layer.out_len());
            }
        }
    }
    for (n, out) in [
        (1, 1),
        (5, 2),
        (8, 3),
        (13, 4),
        (17, 5),
        (22, 7),
        (40, 8),
        (255, 8),
        (316, 6),
    ] {
        compare(&w[..n * out], &sb[..4 * out], &sb[..4 * out], n, out);
    }
    hprintln!(
        "layer check: dense_i8 == dense_i8_portable on {} of {} layers",
        checked - bad,
        checked
    );
    bad
}

/// Where an int8 forward's instructions go besides the dot products.
fn breakdown(counters: &mut Counters) {
    use agsc_core::blob::Activation;
    use agsc_infer::mlp::{activate, activate_fast, quantize_symmetric};
    let mut v = [0.0f32; 316];
    for (i, x) in v.iter_mut().enumerate() {
        *x = (i as f32 * 0.37) % 3.0 - 1.5;
    }
    let mut q = AlignedQ([0; 316]);
    core::hint::black_box(&mut v);
    let quant = counters.measure(|| quantize_symmetric(&v, &mut q.0));
    let mut h = [0.0f32; 300];
    h.copy_from_slice(&v[..300]);
    core::hint::black_box(&mut h);
    let tanh = counters.measure(|| activate_fast(Activation::Tanh, &mut h));
    h.copy_from_slice(&v[..300]);
    core::hint::black_box(&mut h);
    let tanhf = counters.measure(|| activate(Activation::Tanh, &mut h));
    // The first layer (316 → 150, int8) of the UAV blob on a dense input, without activation.
    let mut y = [0.0f32; 150];
    let layer1 = Policy::from_bytes(data::UAV_I8).ok().and_then(|p| {
        let blob = p.blob().clone();
        let first = blob.actor.trunk.first().copied()?;
        match first.weights {
            agsc_core::blob::Weights::Int8 {
                weights,
                scales,
                bias,
            } => Some(counters.measure(|| {
                agsc_infer::mlp::dense_i8(weights, scales, bias, &v, &mut q.0, &mut y)
            })),
            _ => None,
        }
    });
    hprintln!(
        "breakdown: quantize 316 inputs (dense) ≈ {} instr, 300 tanh_fast ≈ {} instr (300 libm tanhf ≈ {}), int8 dense 316 → 150 on a dense input ≈ {} instr",
        counters.instructions(quant),
        counters.instructions(tanh),
        counters.instructions(tanhf),
        layer1.map_or(0, |c| counters.instructions(c))
    );
}

/// The int8 forwards on an observation with every input nonzero (no quad can be skipped):
/// the worst case of the first layer's sparse input layout.
fn dense_worst_case(counters: &mut Counters) {
    let mut obs = [0.0f32; 316];
    for (i, v) in obs.iter_mut().enumerate() {
        *v = 0.05 + (i % 17) as f32 * 0.055;
    }
    let mut scratch = Scratch::<316>::new();
    for (name, blob) in [("uav_i8", data::UAV_I8), ("ugv_i8", data::UGV_I8)] {
        let Ok(policy) = Policy::from_bytes(blob) else {
            continue;
        };
        let mask = [true; 16];
        let (dim, n) = (policy.obs_dim(), policy.mask_len());
        let mut ok = false;
        let cost = counters.measure(|| {
            ok = policy.act(&obs[..dim], &mask[..n], &mut scratch).is_ok();
        });
        hprintln!(
            "{} dense worst case (all {} inputs nonzero): {} ticks ≈ {} instr{}",
            name,
            dim,
            cost.systick_ticks,
            counters.instructions(cost),
            if ok { "" } else { " (policy error)" }
        );
    }
}

#[entry]
fn main() -> ! {
    let Some(cp) = cortex_m::Peripherals::take() else {
        firmware_example::exit(false)
    };
    let mut counters = Counters::new(cp.SYST, cp.DCB, cp.DWT);
    hprintln!(
        "agsc firmware self-test (Cortex-M4F); calibration: {} instructions per 1000 SysTick ticks",
        (counters.instructions_per_tick * 1000.0) as u32
    );
    hprintln!(
        "memory: DefaultAgent {} B, Scratch<316> {} B (on the stack)",
        core::mem::size_of::<DefaultAgent<'static>>(),
        core::mem::size_of::<Scratch<316>>()
    );
    if (counters.instructions_per_tick - 40.0).abs() > 0.5 {
        hprintln!(
            "note: not under QEMU -icount shift=0: the instruction figures are not meaningful"
        );
    }
    let mut total = 1;
    let mut bad = kernel_check();
    for (name, blob, cases) in [
        (
            "uav_i8",
            data::UAV_I8,
            (data::UAV_OBS, data::UAV_I8_EXPECTED),
        ),
        (
            "uav_f32",
            data::UAV_F32,
            (data::UAV_OBS, data::UAV_F32_EXPECTED),
        ),
        (
            "ugv_i8",
            data::UGV_I8,
            (data::UGV_OBS, data::UGV_I8_EXPECTED),
        ),
    ] {
        let (n, b) = run(name, blob, cases, &mut counters);
        total += n;
        bad += b;
    }
    breakdown(&mut counters);
    dense_worst_case(&mut counters);
    let load = counters.measure(|| Policy::from_bytes(data::UAV_I8).is_ok());
    hprintln!(
        "Policy::from_bytes(uav_i8, {} B): {} ticks ≈ {} instr",
        data::UAV_I8.len(),
        load.systick_ticks,
        counters.instructions(load)
    );
    if bad == 0 && total > 0 {
        hprintln!(
            "self-test PASSED: {} cases bit-identical to the host runtime",
            total
        );
        firmware_example::exit(true)
    } else {
        hprintln!(
            "self-test FAILED: {} of {} cases differ from the host runtime",
            bad,
            total
        );
        firmware_example::exit(false)
    }
}
