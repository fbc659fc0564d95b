//! Self-test: runs the embedded policies on the embedded observations, prints the actions over
//! semihosting and exits 0 only if every action is bit-identical to the host runtime's.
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
use agsc_infer::{Action, Policy, Scratch};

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
        let got = match result {
            Some(Ok(Action::Uav { heading, speed })) => {
                Some(Expected::Uav(heading.to_bits(), speed.to_bits()))
            }
            Some(Ok(Action::Ugv { choice })) => Some(Expected::Ugv(choice)),
            _ => None,
        };
        let ok = got == Some(expected);
        bad += usize::from(!ok);
        match got {
            Some(Expected::Uav(h, s)) => hprintln!(
                "{} case {}: heading {:08x} speed {:08x} (f32 bits) {} | {} ticks ≈ {} instr, dwt {}",
                name, i, h, s,
                if ok { "== host" } else { "!= HOST" },
                cost.systick_ticks, counters.instructions(cost), cost.dwt_cycles
            ),
            Some(Expected::Ugv(c)) => hprintln!(
                "{} case {}: choice {} {} | {} ticks ≈ {} instr, dwt {}",
                name, i, c, if ok { "== host" } else { "!= HOST" },
                cost.systick_ticks, counters.instructions(cost), cost.dwt_cycles
            ),
            None => match result {
                Some(Err(e)) => hprintln!("{} case {}: policy error: {}", name, i, e),
                _ => hprintln!("{} case {}: wrong action kind", name, i),
            },
        }
    }
    (cases.len(), bad)
}

/// The `smlad` kernel against the portable definition on pseudo-random rows of every length
/// 0..=40 and the actor's widths; returns the number of mismatches.
fn kernel_check() -> usize {
    use agsc_infer::mlp::{dot_i8_rows3, dot_i8_rows3_portable};
    let mut w = [0u8; 3 * 316];
    let mut q = [0i8; 316];
    let mut state = 0x2545_F491u32;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state
    };
    let mut bad = 0;
    let mut checked = 0;
    for n in (0..=40).chain([149, 150, 315, 316]) {
        for _ in 0..4 {
            w.iter_mut().for_each(|b| *b = next() as u8);
            // Include the extremes −128 / 127 of the weights and ±127 of the inputs.
            q.iter_mut()
                .for_each(|v| *v = ((next() % 255) as i32 - 127) as i8);
            w[0] = 0x80;
            let rows = [&w[..n], &w[316..316 + n], &w[632..632 + n]];
            let (fast, portable) = (
                dot_i8_rows3(rows, &q[..n]),
                dot_i8_rows3_portable(rows, &q[..n]),
            );
            bad += usize::from(fast != portable);
            checked += 1;
        }
    }
    hprintln!(
        "kernel check: dot_i8_rows3 (smlad) == portable on {} of {} row triples",
        checked - bad,
        checked
    );
    bad
}

/// Where an int8 forward's instructions go besides the dot products.
fn breakdown(counters: &mut Counters) {
    use agsc_core::blob::Activation;
    use agsc_infer::mlp::{activate, quantize_symmetric};
    let mut v = [0.0f32; 316];
    for (i, x) in v.iter_mut().enumerate() {
        *x = (i as f32 * 0.37) % 3.0 - 1.5;
    }
    let mut q = [0i8; 316];
    core::hint::black_box(&mut v);
    let quant = counters.measure(|| quantize_symmetric(&v, &mut q));
    let mut h = [0.0f32; 300];
    h.copy_from_slice(&v[..300]);
    core::hint::black_box(&mut h);
    let tanh = counters.measure(|| activate(Activation::Tanh, &mut h));
    // The first layer (316 → 150, int8) of the UAV blob, without its activation.
    let mut y = [0.0f32; 150];
    let layer1 =
        Policy::from_bytes(data::UAV_I8).ok().and_then(|p| {
            let blob = p.blob().clone();
            let first = blob.actor.trunk.first().copied()?;
            match first.weights {
                agsc_core::blob::Weights::Int8 {
                    weights,
                    scales,
                    bias,
                } => Some(counters.measure(|| {
                    agsc_infer::mlp::dense_i8(weights, scales, bias, &v, &mut q, &mut y)
                })),
                _ => None,
            }
        });
    hprintln!(
        "breakdown: quantize 316 inputs ≈ {} instr, 300 tanhf ≈ {} instr, int8 dense 316 → 150 ≈ {} instr",
        counters.instructions(quant),
        counters.instructions(tanh),
        layer1.map_or(0, |c| counters.instructions(c))
    );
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
