//! Dense-layer kernels and activations on borrowed blob bytes.
//!
//! Weights stay in the blob: `f32` weights are little-endian bytes read with
//! [`f32::from_le_bytes`], int8 weights are bytes reinterpreted with `b as i8`. Neither needs
//! alignment, so a blob can sit anywhere in flash or in a `Vec<u8>`.
//!
//! The dot products keep [`F32_LANES`] / [`I8_LANES`] independent accumulators. Floating-point
//! addition is not associative, so a single running sum cannot be vectorised by the compiler;
//! separate partial sums can (SSE on the host). The summation order is fixed, so results are
//! deterministic and identical on every target. On 32-bit Arm (few registers, no SIMD) the int8
//! layer instead computes [`I8_ROWS`] rows per pass so each input is loaded once per block
//! ([`I8_ROW_BLOCKED`]); integer sums are exact, so the result does not change.
//!
//! # Cost
//!
//! One forward of the 316 → 150 → 150 → heads actors is ≈ 70.5k multiply-accumulates plus 300
//! `tanhf`. On x86-64 (baseline SSE2) f32 takes ≈ 8 µs and int8 ≈ 10 µs (`benches/forward.rs`,
//! `examples/forward_timing.rs`): without SSSE3/AVX2 the int8 path has to widen to 16 bits, so it
//! is not faster than f32 on the host. On a Cortex-M4 (QEMU `mps2-an386` with `-icount`, so
//! instructions rather than cycles) the f32 forward executes ≈ 373k instructions. The int8
//! forward was ≈ 317k with `ldrsb` + `smlabb` (one MAC at a time, ≈ 3.4 instructions per MAC);
//! with the dual 16-bit MAC kernel [`dot_i8_rows3`] (`sxtb16` + `smlad`, 3 rows per block, the
//! inputs split once per block, 8 inputs per loop round) and the input quantisation free of
//! `f32::max` calls it is ≈ 170k, bit-identical to the host (`firmware-example`'s self-test,
//! `BENCHMARKS.md`). What remains besides the ≈ 1.6 instructions per MAC is the input
//! quantisation (≈ 16k), the rescaling and the 300 `tanhf` (≈ 28k).
//!
//! # Shapes
//!
//! * `weights`: `out · in` elements, row-major `[out][in]`
//! * `bias`, `scales`, `y`: `out` elements
//! * `x`, `q`: `in` elements
//!
//! The kernels never panic: with inconsistent lengths they process the common prefix.
//! [`crate::Policy`] only calls them with lengths checked by the blob validation.

use agsc_core::blob::{le_f32_at, le_f32s, Activation};

/// Independent partial sums in [`dot_f32`] (two SSE registers; measured best on x86-64).
pub const F32_LANES: usize = 8;

/// Independent partial sums in [`dot_i8`] (eight SSE registers of `i32`; measured best on x86-64).
pub const I8_LANES: usize = 32;

/// Width of the second, narrower loop that handles most of the `in % F32_LANES` tail.
const SUB_LANES: usize = 4;
const _: () = assert!(F32_LANES >= 2 * SUB_LANES && F32_LANES.is_power_of_two());

#[inline(always)]
fn le_f32(b: &[u8]) -> f32 {
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

#[inline(always)]
fn sum_lanes_f32(mut acc: [f32; F32_LANES]) -> f32 {
    let mut width = F32_LANES;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            acc[l] += acc[l + width];
        }
    }
    acc[0]
}

/// `Σ_i row[i]·x[i]` with `row` as little-endian `f32` bytes (`4·x.len()` of them; extra bytes
/// or values are ignored).
#[inline]
pub fn dot_f32(row: &[u8], x: &[f32]) -> f32 {
    let mut acc = [0.0f32; F32_LANES];
    let rows = row.chunks_exact(4 * F32_LANES);
    let xs = x.chunks_exact(F32_LANES);
    let (row_tail, x_tail) = (rows.remainder(), xs.remainder());
    for (r, v) in rows.zip(xs) {
        for l in 0..F32_LANES {
            acc[l] += le_f32(&r[4 * l..4 * l + 4]) * v[l];
        }
    }
    let rows = row_tail.chunks_exact(4 * SUB_LANES);
    let xs = x_tail.chunks_exact(SUB_LANES);
    let (row_tail, x_tail) = (rows.remainder(), xs.remainder());
    for (r, v) in rows.zip(xs) {
        for l in 0..SUB_LANES {
            acc[l] += le_f32(&r[4 * l..4 * l + 4]) * v[l];
        }
    }
    for (l, (r, &v)) in row_tail.chunks_exact(4).zip(x_tail).enumerate() {
        acc[SUB_LANES + l] += le_f32(r) * v;
    }
    sum_lanes_f32(acc)
}

/// `Σ_i (row[i] as i8)·q[i]` accumulated exactly in `i32` (`q.len()` bytes of `row`).
///
/// Cannot overflow: `|row[i]·q[i]| ≤ 128·128` and `in ≤ 65535` give less than `2^31`.
// Not inlined: inside `dense_i8` the SLP vectoriser leaves this loop scalar; on its own it
// becomes `pmaddwd` on x86. The call costs nothing next to a 150-wide dot product.
#[inline(never)]
pub fn dot_i8(row: &[u8], q: &[i8]) -> i32 {
    let mut acc = [0i32; I8_LANES];
    let rows = row.chunks_exact(I8_LANES);
    let qs = q.chunks_exact(I8_LANES);
    let (row_tail, q_tail) = (rows.remainder(), qs.remainder());
    for (r, v) in rows.zip(qs) {
        let (Ok(r), Ok(v)) = (
            <&[u8; I8_LANES]>::try_from(r),
            <&[i8; I8_LANES]>::try_from(v),
        ) else {
            continue; // unreachable: chunks_exact yields I8_LANES-long chunks
        };
        for l in 0..I8_LANES {
            // An i8·i8 product always fits in i16 (|p| ≤ 16384): multiplying in 16 bits lets
            // SSE2 use `pmullw` on 8 lanes (it has no 32-bit lane multiply).
            acc[l] += i32::from(i16::from(r[l] as i8).wrapping_mul(i16::from(v[l])));
        }
    }
    let mut tail = 0i32;
    for (&w, &v) in row_tail.iter().zip(q_tail) {
        tail += i32::from(w as i8) * i32::from(v);
    }
    acc.iter().sum::<i32>() + tail
}

/// Rows per block of [`dot_i8_rows`] (2 and 3 measured best on a Cortex-M4; 4 spills registers).
pub const I8_ROWS: usize = 2;

/// Whether [`dense_i8`] uses [`dot_i8_rows`] (32-bit Arm: few registers, no SIMD, so sharing each
/// input load across rows pays) or [`dot_i8`] per row (hosts: [`I8_LANES`]-wide SIMD).
pub const I8_ROW_BLOCKED: bool = cfg!(target_arch = "arm");

/// [`dot_i8`] for [`I8_ROWS`] rows of `q.len()` bytes each, loading each `q[i]` once.
/// Returns zeros if a row is shorter than `q`.
#[inline]
pub fn dot_i8_rows(rows: [&[u8]; I8_ROWS], q: &[i8]) -> [i32; I8_ROWS] {
    let n = q.len();
    let rows = rows.map(|r| r.get(..n).unwrap_or_default());
    let mut acc = [0i32; I8_ROWS];
    if rows.iter().any(|r| r.len() != n) {
        return acc;
    }
    for (i, &v) in q.iter().enumerate() {
        let v = i32::from(v);
        for (a, r) in acc.iter_mut().zip(rows) {
            *a += i32::from(r[i] as i8) * v;
        }
    }
    acc
}

/// Rows per block of the dual-MAC kernel [`dot_i8_rows3`] (32-bit Arm).
pub const SMLAD_ROWS: usize = 3;

/// [`dot_i8`] for three rows of `q.len()` bytes each: the portable definition of
/// [`dot_i8_rows3`]. Returns zeros if a row is shorter than `q`.
pub fn dot_i8_rows3_portable(rows: [&[u8]; SMLAD_ROWS], q: &[i8]) -> [i32; SMLAD_ROWS] {
    let n = q.len();
    if rows.iter().any(|r| r.len() < n) {
        return [0; SMLAD_ROWS];
    }
    rows.map(|r| dot_i8(&r[..n], q))
}

/// [`dot_i8`] for three rows at once. On 32-bit Arm with the DSP extension (Cortex-M4/M7:
/// `thumbv7em`) this is the dual 16-bit MAC kernel (module `smlad`): per 4 inputs one `ldr` of the
/// quantised inputs split by `sxtb16` / `sxtb16 ror #8` into (x0, x2), (x1, x3), and per row one
/// `ldr` of 4 weight bytes, two `sxtb16` and two `smlad` — 4 MACs in 5 instructions, the input
/// work shared by the 3 rows, 8 inputs per loop round. Elsewhere it is [`dot_i8_rows3_portable`]. Integer sums are exact,
/// so both give the same result (the firmware self-test checks it on the target).
#[inline]
pub fn dot_i8_rows3(rows: [&[u8]; SMLAD_ROWS], q: &[i8]) -> [i32; SMLAD_ROWS] {
    #[cfg(target_arch = "arm")]
    {
        smlad::dot_i8_rows3(rows, q)
    }
    #[cfg(not(target_arch = "arm"))]
    {
        dot_i8_rows3_portable(rows, q)
    }
}

/// The `smlad` kernel (inline assembly: the Arm DSP intrinsics are unstable in Rust).
#[cfg(target_arch = "arm")]
pub mod smlad {
    use super::SMLAD_ROWS;

    /// See [`super::dot_i8_rows3`]. Returns zeros if a row is shorter than `q`.
    pub fn dot_i8_rows3(rows: [&[u8]; SMLAD_ROWS], q: &[i8]) -> [i32; SMLAD_ROWS] {
        let n = q.len();
        if rows.iter().any(|r| r.len() < n) {
            return [0; SMLAD_ROWS];
        }
        // The assembly takes 8 inputs per round; the last 0–7 inputs are summed here (a 4-input
        // assembly step for them measured slower: 175.8k vs 170.2k instructions per forward).
        let rounds = n / 8;
        let mut acc = [0i32; SMLAD_ROWS];
        if rounds > 0 {
            acc = rounds_dot(rows, q, rounds);
        }
        for i in 8 * rounds..n {
            let v = i32::from(q[i]);
            for (a, r) in acc.iter_mut().zip(rows) {
                *a += i32::from(r[i] as i8) * v;
            }
        }
        acc
    }

    /// `Σ_{i < 8·rounds}` for the three rows, in assembly. Needs `rounds ≥ 1` and every slice
    /// at least `8·rounds` bytes long (checked by the caller).
    #[allow(unsafe_code)]
    #[inline(always)]
    fn rounds_dot(rows: [&[u8]; SMLAD_ROWS], q: &[i8], rounds: usize) -> [i32; SMLAD_ROWS] {
        let (mut a0, mut a1, mut a2) = (0i32, 0i32, 0i32);
        let qp = q.as_ptr();
        // SAFETY: the loop reads `8·rounds` bytes from each of `q`, `rows[0..3]` (all at least
        // that long, checked by `dot_i8_rows3`) with post-incremented word loads; unaligned
        // `ldr` is allowed on ARMv7-M (the blob sits at any byte offset in flash). No stores,
        // no stack use; the pointers and the scratch registers are declared clobbered.
        // One round = two 4-input steps: split 4 inputs into (x0, x2), (x1, x3) with `sxtb16`,
        // then per row one weight word, split the same way, into two `smlad`s.
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {x}, [{q}], #4",
                "sxtb16 {x02}, {x}",
                "sxtb16 {x}, {x}, ror #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a0}, {t}, {x02}, {a0}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a0}, {t}, {x}, {a0}",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a1}, {t}, {x02}, {a1}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a1}, {t}, {x}, {a1}",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a2}, {t}, {x02}, {a2}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a2}, {t}, {x}, {a2}",
                "ldr {x}, [{q}], #4",
                "sxtb16 {x02}, {x}",
                "sxtb16 {x}, {x}, ror #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a0}, {t}, {x02}, {a0}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a0}, {t}, {x}, {a0}",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a1}, {t}, {x02}, {a1}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a1}, {t}, {x}, {a1}",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a2}, {t}, {x02}, {a2}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a2}, {t}, {x}, {a2}",
                "cmp {q}, {end}",
                "bne 2b",
                q = inout(reg) qp => _,
                end = in(reg) qp.wrapping_add(8 * rounds),
                p0 = inout(reg) rows[0].as_ptr() => _,
                p1 = inout(reg) rows[1].as_ptr() => _,
                p2 = inout(reg) rows[2].as_ptr() => _,
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                x = out(reg) _,
                x02 = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                options(pure, readonly, nostack),
            );
        }
        [a0, a1, a2]
    }
}

/// [`dot_f32`] for two rows of `4·x.len()` bytes, loading each `x` chunk once.
#[inline]
fn dot2_f32(r0: &[u8], r1: &[u8], x: &[f32]) -> [f32; 2] {
    let mut a0 = [0.0f32; F32_LANES];
    let mut a1 = [0.0f32; F32_LANES];
    let c0 = r0.chunks_exact(4 * F32_LANES);
    let c1 = r1.chunks_exact(4 * F32_LANES);
    let xs = x.chunks_exact(F32_LANES);
    let (t0, t1, xt) = (c0.remainder(), c1.remainder(), xs.remainder());
    for ((w0, w1), v) in c0.zip(c1).zip(xs) {
        for l in 0..F32_LANES {
            a0[l] += le_f32(&w0[4 * l..4 * l + 4]) * v[l];
            a1[l] += le_f32(&w1[4 * l..4 * l + 4]) * v[l];
        }
    }
    let c0 = t0.chunks_exact(4 * SUB_LANES);
    let c1 = t1.chunks_exact(4 * SUB_LANES);
    let xs = xt.chunks_exact(SUB_LANES);
    let (t0, t1, xt) = (c0.remainder(), c1.remainder(), xs.remainder());
    for ((w0, w1), v) in c0.zip(c1).zip(xs) {
        for l in 0..SUB_LANES {
            a0[l] += le_f32(&w0[4 * l..4 * l + 4]) * v[l];
            a1[l] += le_f32(&w1[4 * l..4 * l + 4]) * v[l];
        }
    }
    for (l, ((w0, w1), &v)) in t0
        .chunks_exact(4)
        .zip(t1.chunks_exact(4))
        .zip(xt)
        .enumerate()
    {
        a0[SUB_LANES + l] += le_f32(w0) * v;
        a1[SUB_LANES + l] += le_f32(w1) * v;
    }
    [sum_lanes_f32(a0), sum_lanes_f32(a1)]
}

/// `y = W·x + b` with `f32` weights; `in = x.len()`, `out = y.len()`.
pub fn dense_f32(weights: &[u8], bias: &[u8], x: &[f32], y: &mut [f32]) {
    let row_len = 4 * x.len();
    if row_len == 0 {
        for (yo, b) in y.iter_mut().zip(le_f32s(bias)) {
            *yo = b;
        }
        return;
    }
    // Rows in pairs (each input chunk is loaded once per pair), then a possible last odd row.
    let pairs = weights.chunks_exact(2 * row_len);
    let mut b = le_f32s(bias);
    let mut done = 0;
    for (w2, y2) in pairs.zip(y.chunks_exact_mut(2)) {
        let (r0, r1) = w2.split_at(row_len);
        let (Some(b0), Some(b1)) = (b.next(), b.next()) else {
            return;
        };
        let [d0, d1] = dot2_f32(r0, r1, x);
        y2[0] = d0 + b0;
        y2[1] = d1 + b1;
        done += 2;
    }
    let odd_row = weights.get(done * row_len..(done + 1) * row_len);
    if let (Some(y0), Some(b0), Some(row)) = (y.get_mut(done), b.next(), odd_row) {
        *y0 = dot_f32(row, x) + b0;
    }
}

/// Quantises `x` into `q` with one symmetric scale: `q[i] = round(x[i]/s)`, `s = max|x|/127`.
///
/// Returns `s` (0 when `x` is all zeros, in which case `q` is all zeros). Rounds half away from
/// zero. `x` must be finite.
pub fn quantize_symmetric(x: &[f32], q: &mut [i8]) -> f32 {
    // A comparison rather than `f32::max`: the same result (NaN is skipped either way), but
    // `max` is a libm call per element on a Cortex-M4 (≈ 20 instructions), `>` a `vcmp`.
    let amax = x.iter().fold(0.0f32, |m, v| {
        let a = libm::fabsf(*v);
        if a > m {
            a
        } else {
            m
        }
    });
    if amax <= 0.0 || !amax.is_finite() {
        q.iter_mut().for_each(|v| *v = 0);
        return 0.0;
    }
    let inv = 127.0 / amax;
    for (qi, &xi) in q.iter_mut().zip(x) {
        let v = xi * inv;
        let r = if v >= 0.0 { v + 0.5 } else { v - 0.5 };
        // `as` saturates; the clamp covers rounding just past ±127.
        *qi = (r as i32).clamp(-127, 127) as i8;
    }
    amax / 127.0
}

/// `y = W·x + b` with int8 weights: quantises `x` into `q` (per-tensor dynamic scale), accumulates
/// in `i32`, rescales by `scales[o]·s_x`. `in = x.len()`, `out = y.len()`; `q` needs `in` slots.
pub fn dense_i8(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    x: &[f32],
    q: &mut [i8],
    y: &mut [f32],
) {
    dense_i8_impl(weights, scales, bias, x, q, y, I8_ROW_BLOCKED);
}

/// [`dense_i8`] with the row-blocking choice explicit (so the host tests cover both loops).
fn dense_i8_impl(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    x: &[f32],
    q: &mut [i8],
    y: &mut [f32],
    row_blocked: bool,
) {
    let n = x.len().min(q.len());
    let (x, q) = (&x[..n], &mut q[..n]);
    let s_x = quantize_symmetric(x, q);
    if n == 0 {
        for (yo, b) in y.iter_mut().zip(le_f32s(bias)) {
            *yo = b;
        }
        return;
    }
    let q: &[i8] = q;
    let scale = |o: usize| le_f32_at(scales, o).unwrap_or(0.0) * s_x;
    let bias_at = |o: usize| le_f32_at(bias, o).unwrap_or(0.0);
    let mut o = 0;
    let mut weights = weights;
    let mut y = y;
    if row_blocked {
        // Blocks of SMLAD_ROWS rows (the dual-MAC kernel on Arm), then I8_ROWS, then single rows.
        let triples = (y.len() / SMLAD_ROWS * SMLAD_ROWS * n).min(weights.len()) / (SMLAD_ROWS * n);
        let (tri, rest) = weights.split_at(triples * SMLAD_ROWS * n);
        let (y3, y_rest) = y.split_at_mut(triples * SMLAD_ROWS);
        for (block, ys) in tri
            .chunks_exact(SMLAD_ROWS * n)
            .zip(y3.chunks_exact_mut(SMLAD_ROWS))
        {
            let rows = core::array::from_fn(|k| block.get(k * n..(k + 1) * n).unwrap_or_default());
            for (yo, acc) in ys.iter_mut().zip(dot_i8_rows3(rows, q)) {
                *yo = bias_at(o) + acc as f32 * scale(o);
                o += 1;
            }
        }
        weights = rest;
        y = y_rest;
    }
    // `y` now starts at output row `base`.
    let base = o;
    // Rows handled in blocks of I8_ROWS (none unless row blocking pays on this target).
    let blocked_rows = if row_blocked {
        y.len() / I8_ROWS * I8_ROWS
    } else {
        0
    };
    let (blocked, rest) = weights.split_at((blocked_rows * n).min(weights.len()));
    for (block, ys) in blocked
        .chunks_exact(I8_ROWS * n)
        .zip(y.chunks_exact_mut(I8_ROWS))
    {
        let rows = core::array::from_fn(|k| block.get(k * n..(k + 1) * n).unwrap_or_default());
        for (yo, acc) in ys.iter_mut().zip(dot_i8_rows(rows, q)) {
            *yo = bias_at(o) + acc as f32 * scale(o);
            o += 1;
        }
    }
    for (row, yo) in rest.chunks_exact(n).zip(y.iter_mut().skip(o - base)) {
        *yo = bias_at(o) + dot_i8(row, q) as f32 * scale(o);
        o += 1;
    }
}

/// Applies `activation` in place.
pub fn activate(activation: Activation, y: &mut [f32]) {
    match activation {
        Activation::Identity => {}
        Activation::Tanh => y.iter_mut().for_each(|v| *v = libm::tanhf(*v)),
        Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
    }
}

/// `softplus(x) = ln(1 + eˣ)`, computed as `max(x, 0) + ln(1 + e^−|x|)` (no overflow).
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + libm::log1pf(libm::expf(-libm::fabsf(x)))
}

/// Mean of Beta(α, β) with `α = softplus(h_α) + 1`, `β = softplus(h_β) + 1`, clamped to `[0, 1]`.
pub fn beta_mean(h_alpha: f32, h_beta: f32) -> f32 {
    let alpha = softplus(h_alpha) + 1.0;
    let beta = softplus(h_beta) + 1.0;
    (alpha / (alpha + beta)).clamp(0.0, 1.0)
}

/// Index of the largest `logits[j]` with `mask[j]`; ties go to the lowest index; `0` if every
/// entry is masked. Returns `None` if an unmasked logit is not finite.
pub fn masked_argmax(logits: &[f32], mask: &[bool]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (j, (&l, &m)) in logits.iter().zip(mask).enumerate() {
        if !m {
            continue;
        }
        if !l.is_finite() {
            return None;
        }
        if best.is_none_or(|(_, bl)| l > bl) {
            best = Some((j, l));
        }
    }
    Some(best.map_or(0, |(j, _)| j))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes(v: &[f32]) -> std::vec::Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn dot_products_match_naive_for_all_tail_lengths() {
        for n in 0..3 * I8_LANES + 3 {
            let w: std::vec::Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let x: std::vec::Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let naive: f64 = w.iter().zip(&x).map(|(a, b)| *a as f64 * *b as f64).sum();
            assert!((dot_f32(&bytes(&w), &x) as f64 - naive).abs() < 1e-5, "{n}");
            let wq: std::vec::Vec<u8> = (0..n).map(|i| (i as i32 * 37 - 128) as u8).collect();
            let xq: std::vec::Vec<i8> = (0..n).map(|i| (i as i32 * 13 % 255 - 127) as i8).collect();
            let naive: i32 = wq
                .iter()
                .zip(&xq)
                .map(|(&a, &b)| a as i8 as i32 * b as i32)
                .sum();
            assert_eq!(dot_i8(&wq, &xq), naive, "{n}");
        }
    }

    #[test]
    fn dense_layers_match_naive_for_odd_and_even_shapes() {
        for (n_in, n_out) in [(1, 1), (3, 2), (17, 5), (33, 4), (316, 7), (150, 10)] {
            let w: std::vec::Vec<f32> = (0..n_in * n_out)
                .map(|i| ((i * 7919 % 201) as f32 - 100.0) / 300.0)
                .collect();
            let b: std::vec::Vec<f32> = (0..n_out).map(|o| o as f32 * 0.1 - 0.2).collect();
            let x: std::vec::Vec<f32> = (0..n_in).map(|i| (i as f32 * 0.3).sin()).collect();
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
            let wq: std::vec::Vec<u8> = (0..n_in * n_out).map(|i| (i * 31 % 255) as u8).collect();
            let ones = bytes(&std::vec![1.0f32; n_out]);
            let mut q = std::vec![0i8; n_in];
            let mut yq = std::vec![0.0f32; n_out];
            let mut yb = std::vec![0.0f32; n_out];
            dense_i8_impl(&wq, &ones, &bytes(&b), &x, &mut q, &mut yb, true);
            dense_i8_impl(&wq, &ones, &bytes(&b), &x, &mut q, &mut yq, false);
            assert_eq!(yq, yb, "row-blocked and per-row int8 loops agree exactly");
            let s_x = quantize_symmetric(&x, &mut q.clone());
            for o in 0..n_out {
                let row = &wq[o * n_in..(o + 1) * n_in];
                let acc: i32 = row
                    .iter()
                    .zip(&q)
                    .map(|(&w, &v)| w as i8 as i32 * v as i32)
                    .sum();
                assert_eq!(yq[o], b[o] + acc as f32 * s_x, "{n_in}x{n_out} row {o}");
                let blocked = dot_i8_rows([row; I8_ROWS], &q);
                assert_eq!(blocked, [acc; I8_ROWS]);
            }
        }
    }

    #[test]
    fn three_row_kernel_matches_single_rows() {
        for n in 0..70 {
            let w: std::vec::Vec<u8> = (0..3 * n).map(|i| (i * 97 % 256) as u8).collect();
            let q: std::vec::Vec<i8> = (0..n).map(|i| (i as i32 * 53 % 255 - 127) as i8).collect();
            let rows = [&w[..n], &w[n..2 * n], &w[2 * n..]];
            let want = rows.map(|r| dot_i8(r, &q));
            assert_eq!(dot_i8_rows3_portable(rows, &q), want, "{n}");
            assert_eq!(dot_i8_rows3(rows, &q), want, "{n}");
        }
        // A row shorter than the input gives zeros rather than a panic.
        assert_eq!(dot_i8_rows3([&[1u8][..], &[1], &[]], &[1]), [0; SMLAD_ROWS]);
    }

    #[test]
    fn quantize_rounds_and_saturates() {
        let mut q = [0i8; 5];
        let s = quantize_symmetric(&[1.0, -1.0, 0.5, 0.25, 0.0], &mut q);
        assert_eq!(s, 1.0 / 127.0);
        assert_eq!(q, [127, -127, 64, 32, 0]);
        let s = quantize_symmetric(&[0.0; 5], &mut q);
        assert_eq!((s, q), (0.0, [0; 5]));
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
}
