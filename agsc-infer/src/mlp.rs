//! Dense-layer kernels and activations on borrowed blob bytes.
//!
//! Weights stay in the blob: `f32` weights are little-endian bytes read with
//! [`f32::from_le_bytes`], int8 weights are bytes reinterpreted with `b as i8`. Neither needs
//! alignment, so a blob can sit anywhere in flash or in a `Vec<u8>`.
//!
//! The dot products keep [`LANES`] independent accumulators. Floating-point addition is not
//! associative, so a single running sum cannot be vectorised by the compiler; `LANES` partial sums
//! can (SSE/AVX on the host), and on a Cortex-M4 they cost nothing extra. The summation order is
//! fixed, so results are deterministic for a given build target.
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

/// Number of independent partial sums in the dot products.
pub const LANES: usize = 16;

/// Width of the second, narrower loop that handles most of the `in % LANES` tail.
const SUB_LANES: usize = 4;

#[inline(always)]
fn le_f32(b: &[u8]) -> f32 {
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

#[inline(always)]
fn sum_lanes_f32(mut acc: [f32; LANES]) -> f32 {
    let mut width = LANES;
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
    let mut acc = [0.0f32; LANES];
    let rows = row.chunks_exact(4 * LANES);
    let xs = x.chunks_exact(LANES);
    let (row_tail, x_tail) = (rows.remainder(), xs.remainder());
    for (r, v) in rows.zip(xs) {
        for l in 0..LANES {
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
    let mut acc = [0i32; LANES];
    let rows = row.chunks_exact(LANES);
    let qs = q.chunks_exact(LANES);
    let (row_tail, q_tail) = (rows.remainder(), qs.remainder());
    for (r, v) in rows.zip(qs) {
        let (Ok(r), Ok(v)) = (<&[u8; LANES]>::try_from(r), <&[i8; LANES]>::try_from(v)) else {
            continue; // unreachable: chunks_exact yields LANES-long chunks
        };
        for l in 0..LANES {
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

/// Rows per block of [`dot_i8_rows`].
pub const I8_ROWS: usize = 4;

/// Whether [`dense_i8`] uses [`dot_i8_rows`] (32-bit Arm: few registers, no SIMD, so sharing each
/// input load across rows pays) or [`dot_i8`] per row (hosts: [`LANES`]-wide SIMD).
pub const I8_ROW_BLOCKED: bool = cfg!(target_arch = "arm");

/// [`dot_i8`] for [`I8_ROWS`] rows of `q.len()` bytes each, loading each `q[i]` once.
/// Returns zeros if a row is shorter than `q`.
#[inline]
pub fn dot_i8_rows(rows: [&[u8]; I8_ROWS], q: &[i8]) -> [i32; I8_ROWS] {
    let n = q.len();
    let [r0, r1, r2, r3] = rows.map(|r| r.get(..n).unwrap_or_default());
    let mut acc = [0i32; I8_ROWS];
    if [r0, r1, r2, r3].iter().any(|r| r.len() != n) {
        return acc;
    }
    for i in 0..n {
        let v = i32::from(q[i]);
        acc[0] += i32::from(r0[i] as i8) * v;
        acc[1] += i32::from(r1[i] as i8) * v;
        acc[2] += i32::from(r2[i] as i8) * v;
        acc[3] += i32::from(r3[i] as i8) * v;
    }
    acc
}

/// `y = W·x + b` with `f32` weights; `in = x.len()`, `out = y.len()`.
pub fn dense_f32(weights: &[u8], bias: &[u8], x: &[f32], y: &mut [f32]) {
    if x.is_empty() {
        for (yo, b) in y.iter_mut().zip(le_f32s(bias)) {
            *yo = b;
        }
        return;
    }
    for ((yo, row), b) in y
        .iter_mut()
        .zip(weights.chunks_exact(4 * x.len()))
        .zip(le_f32s(bias))
    {
        *yo = dot_f32(row, x) + b;
    }
}

/// Quantises `x` into `q` with one symmetric scale: `q[i] = round(x[i]/s)`, `s = max|x|/127`.
///
/// Returns `s` (0 when `x` is all zeros, in which case `q` is all zeros). Rounds half away from
/// zero. `x` must be finite.
pub fn quantize_symmetric(x: &[f32], q: &mut [i8]) -> f32 {
    let amax = x.iter().fold(0.0f32, |m, v| m.max(libm::fabsf(*v)));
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
    // Rows handled in blocks of I8_ROWS (none unless row blocking pays on this target).
    let blocked_rows = if I8_ROW_BLOCKED {
        y.len() / I8_ROWS * I8_ROWS
    } else {
        0
    };
    let (blocked, rest) = weights.split_at((blocked_rows * n).min(weights.len()));
    let mut o = 0;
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
    for (row, yo) in rest.chunks_exact(n).zip(y.iter_mut().skip(o)) {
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
        for n in 0..3 * LANES + 3 {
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
