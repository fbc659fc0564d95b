//! Dense-layer kernels and activations on borrowed blob bytes.
//!
//! Weights stay in the blob: `f32` weights are little-endian bytes read with
//! [`f32::from_le_bytes`], int8 weights are bytes reinterpreted with `b as i8`. Neither needs
//! alignment, so a blob can sit anywhere in flash or in a `Vec<u8>`.
//!
//! The f32 dot products keep [`F32_LANES`] independent accumulators: floating-point addition is
//! not associative, so a single running sum cannot be vectorised by the compiler; separate partial
//! sums can (SSE on the host). The summation order is fixed, so results are deterministic and
//! identical on every target.
//!
//! # Int8 layers (W8A16)
//!
//! An int8 layer quantises its input to `i16` ([`quantize_input`]: one symmetric per-tensor scale,
//! `qmax` = [`qmax_for`]`(n)` = 32767 for the actors, so the step is `max|x|/32767` instead of the
//! `max|x|/127` of int8 inputs, which was ≈ 10 m of campus for positions normalised to [0, 1]),
//! multiplies by the int8 weights and accumulates exactly in `i32`, then rescales in `f32`. The
//! quantised inputs are stored pair-permuted, `[x0, x2, x1, x3]` per quad ([`QInput`]), so that
//! on a Cortex-M4 one 32-bit load yields the input pair that matches each `sxtb16` of four weight
//! bytes; when most quads of the input are all zero (an observation's invisible entities), only
//! the nonzero quads are stored (the sparse layout) and the first layer reads only their weights.
//! Every target uses the same layouts and the sums are exact, so every kernel — x86 SIMD
//! ([`dot_i8`], `I8_LANES`-wide, `pmaddwd`), the Arm `smlad` assembly, the portable loops —
//! computes the same integers. Tanh after an int8 layer is [`tanh_fast`] (≤ 1.2e-7 from
//! `libm::tanhf`); f32 layers use `libm::tanhf` itself. (The trainer's hidden tanh is a rational
//! approximation within 4e-7 of tanh, so f32 blob outputs agree with the trainer to about 1e-5,
//! not bit for bit.)
//!
//! # Cost
//!
//! One forward of the 316 → 150 → 150 → heads actors is ≈ 70.5k multiply-accumulates plus 300
//! tanh. On a Cortex-M4 (QEMU `mps2-an386` with `-icount shift=0`: instructions, not cycles; the
//! firmware self-test, `BENCHMARKS.md`), bit-identical to the host:
//!
//! * f32: ≈ 373k instructions (unchanged).
//! * int8 before (int8 inputs split by `sxtb16` in the kernel, `libm::tanhf`): ≈ 170k.
//! * int8 now: 72.3k – 90.2k on the self-test observations (10 – 28 of the 79 input quads
//!   nonzero), ≈ 130k when every input is nonzero (no quad to skip). For a UAV case with 16
//!   nonzero quads (77.1k): quantising the observation ≈ 3.9k; the first layer ≈ 18k (19
//!   instructions per nonzero quad and block of 3 rows, plus rescaling); the 150 → 150 layer
//!   ≈ 37.8k, near the kernel's floor (16 instructions per quad and 3 rows: one `ldrd` of the
//!   inputs, per row `ldr`, 2 × `sxtb16`, 2 × `smlad`; ≈ 1.42 per MAC with the loop; 8-bit
//!   weights need ≥ 1.25); 300 × [`tanh_fast`] ≈ 10.2k (`libm::tanhf`: ≈ 27.8k); the heads,
//!   which share one quantisation of their input, ≈ 4k; the observation check and Beta means
//!   ≈ 3k.
//!
//! The loop over blocks of 3 rows runs in assembly as well (`smlad::blocks_dense`,
//! `smlad::blocks_sparse`), so a block costs ≈ 20 instructions besides its dot products.
//!
//! On x86-64 (baseline SSE2; `examples/forward_timing.rs`, `benches/forward.rs`) f32 takes
//! ≈ 8.0 µs and int8 ≈ 11.8 µs on a dense observation (≈ 10.5 µs with int8 inputs: i8·i8
//! products fit `pmullw`, i8·i16 ones need widening, a weight shuffle and `pmaddwd`), ≈ 9–10 µs
//! on an observation-like one (the sparse first layer); 150 × [`tanh_fast`] ≈ 0.25 µs against
//! ≈ 1.5 µs for `libm::tanhf`.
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

/// Inputs per round of [`dot_i8`]: `I8_LANES / 2` independent `i32` partial sums, each over
/// one input pair (`pmaddwd` on x86-64: four SSE registers).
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

/// `Σ_i (row[i] as i8)·x_i` over a dense quantised input `q` (layout: [`QInput`]), exact
/// whenever the sum fits `i32` ([`qmax_for`] guarantees it for quantised layer inputs; the sum
/// wraps otherwise, as `smlad` does). Returns 0 if `row` is shorter than `q`.
///
/// `q` holds `n = q.len()` inputs: `n/4` pair-permuted quads `[x0, x2, x1, x3]`, then the last
/// `n % 4` inputs in natural order.
// Not inlined: inside `dense_i8` the SLP vectoriser leaves this loop scalar; on its own it
// becomes SSE2 (`pmaddwd`) on x86. The call costs nothing next to a 150-wide dot product.
#[inline(never)]
pub fn dot_i8(row: &[u8], q: &[i16]) -> i32 {
    let n = q.len();
    let Some(row) = row.get(..n) else {
        return 0;
    };
    let quad_len = n / 4 * 4;
    let (row_quads, row_tail) = row.split_at(quad_len);
    let (q_quads, q_tail) = q.split_at(quad_len);
    if cfg!(target_arch = "arm") {
        // No SIMD to feed on 32-bit Arm, where this is only the portable fallback of the
        // `smlad` kernels: a compact loop, one quad at a time (the same exact sum).
        let quads = row_quads.chunks_exact(4).zip(q_quads.chunks_exact(4));
        let acc = quads.fold(0i32, |s, (r, v)| s.wrapping_add(quad_dot(r, v)));
        return acc.wrapping_add(natural_dot(row_tail, q_tail));
    }
    let mut acc = [0i32; I8_LANES];
    let rows = row_quads.chunks_exact(I8_LANES);
    let qs = q_quads.chunks_exact(I8_LANES);
    let (row_rest, q_rest) = (rows.remainder(), qs.remainder());
    for (r, v) in rows.zip(qs) {
        let (Ok(r), Ok(v)) = (
            <&[u8; I8_LANES]>::try_from(r),
            <&[i16; I8_LANES]>::try_from(v),
        ) else {
            continue; // unreachable: chunks_exact yields I8_LANES-long chunks
        };
        // The inputs back in natural order (the middle two of each quad swapped back: `pshuflw`
        // / `pshufhw`), then one product per lane, summed in `I8_LANES` partial sums.
        let mut x = [0i16; I8_LANES];
        for (xq, vq) in x.chunks_exact_mut(4).zip(v.chunks_exact(4)) {
            xq[0] = vq[0];
            xq[1] = vq[2];
            xq[2] = vq[1];
            xq[3] = vq[3];
        }
        for l in 0..I8_LANES {
            acc[l] = acc[l].wrapping_add(i32::from(r[l] as i8) * i32::from(x[l]));
        }
    }
    let mut rest = 0i32;
    for (r, v) in row_rest.chunks_exact(4).zip(q_rest.chunks_exact(4)) {
        rest = rest.wrapping_add(quad_dot(r, v));
    }
    rest = rest.wrapping_add(natural_dot(row_tail, q_tail));
    acc.iter().fold(rest, |s, &a| s.wrapping_add(a))
}

/// `PAIR_PERM[l]`: the input (and weight) index within its quad that lane `l` of the
/// pair-permuted layout holds: `[0, 2, 1, 3]` repeated.
const PAIR_PERM: [usize; I8_LANES] = {
    let mut p = [0; I8_LANES];
    let mut l = 0;
    while l < I8_LANES {
        p[l] = (l & !3) | ((l & 1) << 1) | ((l >> 1) & 1);
        l += 1;
    }
    p
};

/// One quad: 4 weight bytes `w` in natural order against `[x0, x2, x1, x3]`.
#[inline(always)]
fn quad_dot(w: &[u8], x: &[i16]) -> i32 {
    let (Some(w), Some(x)) = (w.get(..4), x.get(..4)) else {
        return 0;
    };
    let wi = |k: usize| i32::from(w[k] as i8);
    let xi = |k: usize| i32::from(x[k]);
    (wi(0) * xi(0) + wi(2) * xi(1)).wrapping_add(wi(1) * xi(2) + wi(3) * xi(3))
}

/// Natural-order dot product of the `n % 4` tail (common prefix).
#[inline(always)]
fn natural_dot(w: &[u8], x: &[i16]) -> i32 {
    w.iter().zip(x).fold(0i32, |s, (&w, &x)| {
        s.wrapping_add(i32::from(w as i8) * i32::from(x))
    })
}

/// Whether [`dense_i8`] computes [`SMLAD_ROWS`] rows per pass with [`dot_rows3`] (32-bit Arm:
/// few registers, no SIMD, so sharing each input load across rows pays) or one row at a time
/// with [`dot_row`] (hosts: [`I8_LANES`]-wide SIMD).
pub const I8_ROW_BLOCKED: bool = cfg!(target_arch = "arm");

/// Rows per block of the dual-MAC kernel [`dot_i8_rows3`] (32-bit Arm).
pub const SMLAD_ROWS: usize = 3;

/// [`dot_i8`] for three rows: the portable definition of [`dot_i8_rows3`]. Returns zeros if a
/// row is shorter than `q`.
pub fn dot_i8_rows3_portable(rows: [&[u8]; SMLAD_ROWS], q: &[i16]) -> [i32; SMLAD_ROWS] {
    if rows.iter().any(|r| r.len() < q.len()) {
        return [0; SMLAD_ROWS];
    }
    rows.map(|r| dot_i8(r, q))
}

/// [`dot_i8`] for three rows at once over a dense quantised input. On 32-bit Arm with the DSP
/// extension (Cortex-M4/M7: `thumbv7em`) this is the dual 16-bit MAC kernel (module `smlad`):
/// per quad of inputs one `ldrd` of the two input pairs (x0, x2), (x1, x3), and per row one
/// `ldr` of 4 weight bytes split by `sxtb16` / `sxtb16 ror #8` into (w0, w2), (w1, w3) and two
/// `smlad` — 4 MACs in 5 instructions, the input load shared by the 3 rows, 8 inputs per loop
/// round. Elsewhere (or if `q` is not 4-byte aligned) it is [`dot_i8_rows3_portable`]. Integer
/// sums are exact, so both give the same result (the firmware self-test checks it on the
/// target). Returns zeros if a row is shorter than `q`.
#[inline]
pub fn dot_i8_rows3(rows: [&[u8]; SMLAD_ROWS], q: &[i16]) -> [i32; SMLAD_ROWS] {
    #[cfg(target_arch = "arm")]
    {
        smlad::dot_i8_rows3(rows, q)
    }
    #[cfg(not(target_arch = "arm"))]
    {
        dot_i8_rows3_portable(rows, q)
    }
}

/// Sums over the entries of a sparse input (layout: [`QInput`]) for one row; stops at the
/// sentinel. An entry whose weights lie outside `row` contributes nothing.
fn sparse_dot(row: &[u8], entries: &[i16]) -> i32 {
    let mut acc = 0i32;
    for e in entries.chunks_exact(ENTRY) {
        let Ok(off) = usize::try_from(entry_offset(e)) else {
            break; // the sentinel
        };
        let (Some(w), Some(x)) = (row.get(off..off.saturating_add(4)), e.get(2..)) else {
            continue;
        };
        acc = acc.wrapping_add(quad_dot(w, x));
    }
    acc
}

/// The weight-byte offset stored in a sparse entry (negative: the sentinel).
#[inline(always)]
fn entry_offset(e: &[i16]) -> i32 {
    match e {
        [lo, hi, ..] => i32::from(*lo as u16) | (i32::from(*hi) << 16),
        _ => -1,
    }
}

/// `Σ_i (row[i] as i8)·x_i` for one row over a quantised input in either layout: [`dot_i8`]
/// (dense) or the entries of the nonzero quads (sparse). Returns 0 if `row` is shorter than the
/// input.
pub fn dot_row(row: &[u8], q: &QInput<'_>) -> i32 {
    if row.len() < q.n {
        return 0;
    }
    match q.layout {
        Layout::Dense(d) => dot_i8(row, d),
        Layout::Sparse { entries, tail } => {
            sparse_dot(row, entries).wrapping_add(natural_dot(&row[q.n - tail.len()..q.n], tail))
        }
    }
}

/// [`dot_row`] for three rows: the portable definition of [`dot_rows3`].
pub fn dot_rows3_portable(rows: [&[u8]; SMLAD_ROWS], q: &QInput<'_>) -> [i32; SMLAD_ROWS] {
    if rows.iter().any(|r| r.len() < q.n) {
        return [0; SMLAD_ROWS];
    }
    rows.map(|r| dot_row(r, q))
}

/// [`dot_row`] for three rows at once: [`dot_i8_rows3`] for a dense input; for a sparse one,
/// on 32-bit Arm, the `smlad` kernel over the entries (19 instructions per nonzero quad and 3
/// rows, zero quads cost nothing), elsewhere [`dot_rows3_portable`]. Returns zeros if a row is
/// shorter than the input.
pub fn dot_rows3(rows: [&[u8]; SMLAD_ROWS], q: &QInput<'_>) -> [i32; SMLAD_ROWS] {
    if rows.iter().any(|r| r.len() < q.n) {
        return [0; SMLAD_ROWS];
    }
    match q.layout {
        Layout::Dense(d) => dot_i8_rows3(rows, d),
        Layout::Sparse { entries, tail } => {
            #[cfg(target_arch = "arm")]
            let mut acc = smlad::sparse_rows3(rows, entries, q.n);
            #[cfg(not(target_arch = "arm"))]
            let mut acc = rows.map(|r| sparse_dot(r, entries));
            for (a, r) in acc.iter_mut().zip(rows) {
                *a = a.wrapping_add(natural_dot(&r[q.n - tail.len()..q.n], tail));
            }
            acc
        }
    }
}

/// The `smlad` kernels (inline assembly: the Arm DSP intrinsics are unstable in Rust).
#[cfg(target_arch = "arm")]
pub mod smlad {
    use super::{natural_dot, SMLAD_ROWS};

    /// See [`super::dot_i8_rows3`]. Returns zeros if a row is shorter than `q`.
    pub fn dot_i8_rows3(rows: [&[u8]; SMLAD_ROWS], q: &[i16]) -> [i32; SMLAD_ROWS] {
        let n = q.len();
        if rows.iter().any(|r| r.len() < n) {
            return [0; SMLAD_ROWS];
        }
        let quads = n / 4;
        // `ldrd` needs a word-aligned address (`Scratch` guarantees it for its buffer).
        if quads == 0 || (q.as_ptr() as usize) % 4 != 0 {
            return super::dot_i8_rows3_portable(rows, q);
        }
        let mut acc = quads_dot(rows, q, quads);
        let (start, tail) = (4 * quads, &q[4 * quads..]);
        for (a, r) in acc.iter_mut().zip(rows) {
            *a = a.wrapping_add(natural_dot(&r[start..n], tail));
        }
        acc
    }

    /// `Σ` over the first `4·quads` inputs for the three rows, in assembly. Needs `quads ≥ 1`,
    /// `q` word-aligned and every slice at least `4·quads` elements long (checked by the caller).
    #[allow(unsafe_code)]
    #[inline(always)]
    fn quads_dot(rows: [&[u8]; SMLAD_ROWS], q: &[i16], quads: usize) -> [i32; SMLAD_ROWS] {
        let (mut a0, mut a1, mut a2) = (0i32, 0i32, 0i32);
        let qp = q.as_ptr();
        // SAFETY: the loop reads `quads` quads: `8·quads` bytes of `q` (word-aligned, as `ldrd`
        // requires) and `4·quads` bytes of each of `rows[0..3]` (all at least that long, checked
        // by `dot_i8_rows3`) with post-incremented loads; unaligned `ldr` is allowed on ARMv7-M
        // (the blob sits at any byte offset in flash). No stores, no stack use; the pointers and
        // the scratch registers are declared clobbered. Two quads per round; an odd count
        // enters the loop at its second half (label 3).
        unsafe {
            core::arch::asm!(
                "tst {w}, #1",
                "bne 3f",
                "2:",
                "ldrd {x02}, {x13}, [{q}], #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a0}, {t}, {x02}, {a0}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a0}, {t}, {x13}, {a0}",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a1}, {t}, {x02}, {a1}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a1}, {t}, {x13}, {a1}",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a2}, {t}, {x02}, {a2}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a2}, {t}, {x13}, {a2}",
                "3:",
                "ldrd {x02}, {x13}, [{q}], #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a0}, {t}, {x02}, {a0}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a0}, {t}, {x13}, {a0}",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a1}, {t}, {x02}, {a1}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a1}, {t}, {x13}, {a1}",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad {a2}, {t}, {x02}, {a2}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a2}, {t}, {x13}, {a2}",
                "cmp {q}, {end}",
                "bne 2b",
                q = inout(reg) qp => _,
                end = in(reg) qp.wrapping_add(4 * quads),
                p0 = inout(reg) rows[0].as_ptr() => _,
                p1 = inout(reg) rows[1].as_ptr() => _,
                p2 = inout(reg) rows[2].as_ptr() => _,
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                w = inout(reg) quads => _,
                x02 = out(reg) _,
                x13 = out(reg) _,
                t = out(reg) _,
                options(pure, readonly, nostack),
            );
        }
        [a0, a1, a2]
    }

    /// The sparse entries (layout: [`super::QInput`]) for the three rows, in assembly. The
    /// caller guarantees the [`super::QInput`] invariant (`entries` word-aligned, well-formed
    /// entries with offsets `≤ n − 4`, then the sentinel) and that every row has `n` bytes.
    #[allow(unsafe_code)]
    #[inline(always)]
    pub(super) fn sparse_rows3(
        rows: [&[u8]; SMLAD_ROWS],
        entries: &[i16],
        n: usize,
    ) -> [i32; SMLAD_ROWS] {
        if rows.iter().any(|r| r.len() < n) || entries.len() < 2 {
            return [0; SMLAD_ROWS];
        }
        if (entries.as_ptr() as usize) % 4 != 0 {
            return rows.map(|r| super::sparse_dot(r, entries));
        }
        let (mut a0, mut a1, mut a2) = (0i32, 0i32, 0i32);
        // SAFETY: `entries` holds whole 12-byte entries [offset: i32, (x0, x2), (x1, x3)], each
        // offset a multiple of 4 in `0..=n − 4`, and ends with the sentinel word −1 (the
        // `QInput` invariant, established by `quantize_input`, the only constructor, and kept
        // by the shared borrow); it is word-aligned (checked above; `ldrd` needs it). The loop reads each entry's
        // offset, stops at the first negative one (the sentinel, the last word it reads), and
        // reads 4 bytes at `rows[k] + offset`, inside each row (≥ n bytes, checked above).
        // No stores, no stack use; clobbers declared.
        unsafe {
            core::arch::asm!(
                "ldr {o}, [{q}], #12",
                "cmp {o}, #0",
                "blt 3f",
                "2:",
                "ldrd {x02}, {x13}, [{q}, #-8]",
                "ldr {w}, [{p0}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad {a0}, {t}, {x02}, {a0}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a0}, {t}, {x13}, {a0}",
                "ldr {w}, [{p1}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad {a1}, {t}, {x02}, {a1}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a1}, {t}, {x13}, {a1}",
                "ldr {w}, [{p2}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad {a2}, {t}, {x02}, {a2}",
                "sxtb16 {t}, {w}, ror #8",
                "smlad {a2}, {t}, {x13}, {a2}",
                "ldr {o}, [{q}], #12",
                "cmp {o}, #0",
                "bge 2b",
                "3:",
                q = inout(reg) entries.as_ptr() => _,
                p0 = in(reg) rows[0].as_ptr(),
                p1 = in(reg) rows[1].as_ptr(),
                p2 = in(reg) rows[2].as_ptr(),
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                a2 = inout(reg) a2,
                o = out(reg) _,
                x02 = out(reg) _,
                x13 = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                options(pure, readonly, nostack),
            );
        }
        [a0, a1, a2]
    }

    /// Every full block of three rows at once, the block loop in assembly too: for row
    /// `o < acc.len()` (a multiple of 3, at least 3) of `weights` (`n` bytes per row, `n ≥
    /// 4·quads`), `Σ` over the first `quads` quads of the dense input `q` (word-aligned, at
    /// least `4·quads` long), written to `acc[o]` as `i32` bits. The caller checks the lengths.
    #[allow(unsafe_code)]
    pub(super) fn blocks_dense(weights: &[u8], n: usize, q: &[i16], quads: usize, acc: &mut [f32]) {
        let blocks = acc.len() / SMLAD_ROWS;
        let qp = q.as_ptr();
        // SAFETY: per block, the inner loop reads `quads` quads of `q` (`8·quads` bytes from
        // `qp`, word-aligned for `ldrd`) and `4·quads` bytes from each of three rows starting at
        // `p0 + k·n` (inside `weights`: `3·blocks·n ≤ weights.len()`, checked by the caller),
        // then stores the three sums to `acc` (`stmia`, `3·blocks` words in all, inside `acc`)
        // and moves `p0` to the next block (`p2 + n − 4·quads`). The loop constants live in
        // 24 bytes of stack below `sp` (restored at the end; sp stays 8-byte aligned). Two
        // quads per round; an odd count enters the round at its second half (label 3).
        unsafe {
            core::arch::asm!(
                "sub sp, sp, #24",
                "str {q}, [sp]",
                "str {p1}, [sp, #4]",
                "str {p2}, [sp, #8]",
                "str {x02}, [sp, #12]",
                "str {x13}, [sp, #16]",
                "str {w}, [sp, #20]",
                "4:",
                "movs r0, #0",
                "movs r1, #0",
                "movs r2, #0",
                "ldr {q}, [sp]",
                "ldr {t}, [sp, #4]",
                "add {p1}, {p0}, {t}",
                "add {p2}, {p1}, {t}",
                "ldr {w}, [sp, #16]",
                "tst {w}, #1",
                "bne 3f",
                "2:",
                "ldrd {x02}, {x13}, [{q}], #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad r0, {t}, {x02}, r0",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r0, {t}, {x13}, r0",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad r1, {t}, {x02}, r1",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r1, {t}, {x13}, r1",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad r2, {t}, {x02}, r2",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r2, {t}, {x13}, r2",
                "3:",
                "ldrd {x02}, {x13}, [{q}], #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {t}, {w}",
                "smlad r0, {t}, {x02}, r0",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r0, {t}, {x13}, r0",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {t}, {w}",
                "smlad r1, {t}, {x02}, r1",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r1, {t}, {x13}, r1",
                "ldr {w}, [{p2}], #4",
                "sxtb16 {t}, {w}",
                "smlad r2, {t}, {x02}, r2",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r2, {t}, {x13}, r2",
                "cmp {q}, {end}",
                "bne 2b",
                "ldr {t}, [sp, #8]",
                "stmia {t}!, {{r0, r1, r2}}",
                "str {t}, [sp, #8]",
                "ldr {t}, [sp, #20]",
                "add {p0}, {p2}, {t}",
                "ldr {t}, [sp, #12]",
                "subs {t}, {t}, #1",
                "str {t}, [sp, #12]",
                "bne 4b",
                "add sp, sp, #24",
                q = inout(reg) qp => _,
                end = in(reg) qp.wrapping_add(4 * quads),
                p0 = inout(reg) weights.as_ptr() => _,
                p1 = inout(reg) n => _,
                p2 = inout(reg) acc.as_mut_ptr() => _,
                x02 = inout(reg) blocks => _,
                x13 = inout(reg) quads => _,
                w = inout(reg) n - 4 * quads => _,
                t = out(reg) _,
                out("r0") _,
                out("r1") _,
                out("r2") _,
            );
        }
    }

    /// [`blocks_dense`] for a sparse input: `Σ` over the entries (the `QInput` invariant:
    /// well-formed, offsets `≤ n − 4`, sentinel-terminated, word-aligned) for each row
    /// `o < acc.len()` (a multiple of 3, at least 3), as `i32` bits. The caller checks that
    /// `weights` holds `acc.len()` rows of `n` bytes.
    #[allow(unsafe_code)]
    pub(super) fn blocks_sparse(weights: &[u8], n: usize, entries: &[i16], acc: &mut [f32]) {
        let blocks = acc.len() / SMLAD_ROWS;
        // SAFETY: per block, the inner loop reads the entries up to and including the
        // sentinel (the `QInput` invariant) and 4 bytes at `row + offset` of each of the three
        // rows `p0 + k·n`, inside `weights` (`offset + 4 ≤ n`, `3·blocks·n ≤ weights.len()`);
        // then it stores the three sums to `acc` (`3·blocks` words in all) and moves `p0` to
        // the next block. Loop constants in 16 bytes of stack below `sp`, restored at the end.
        unsafe {
            core::arch::asm!(
                "sub sp, sp, #16",
                "str {q}, [sp]",
                "str {p1}, [sp, #4]",
                "str {p2}, [sp, #8]",
                "str {x02}, [sp, #12]",
                "4:",
                "movs r0, #0",
                "movs r1, #0",
                "movs r2, #0",
                "ldr {q}, [sp]",
                "ldr {t}, [sp, #4]",
                "add {p1}, {p0}, {t}",
                "add {p2}, {p1}, {t}",
                "ldr {o}, [{q}], #12",
                "cmp {o}, #0",
                "blt 6f",
                "5:",
                "ldrd {x02}, {x13}, [{q}, #-8]",
                "ldr {w}, [{p0}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad r0, {t}, {x02}, r0",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r0, {t}, {x13}, r0",
                "ldr {w}, [{p1}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad r1, {t}, {x02}, r1",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r1, {t}, {x13}, r1",
                "ldr {w}, [{p2}, {o}]",
                "sxtb16 {t}, {w}",
                "smlad r2, {t}, {x02}, r2",
                "sxtb16 {t}, {w}, ror #8",
                "smlad r2, {t}, {x13}, r2",
                "ldr {o}, [{q}], #12",
                "cmp {o}, #0",
                "bge 5b",
                "6:",
                "ldr {t}, [sp, #8]",
                "stmia {t}!, {{r0, r1, r2}}",
                "str {t}, [sp, #8]",
                "ldr {t}, [sp, #4]",
                "add {p0}, {p2}, {t}",
                "ldr {t}, [sp, #12]",
                "subs {t}, {t}, #1",
                "str {t}, [sp, #12]",
                "bne 4b",
                "add sp, sp, #16",
                q = inout(reg) entries.as_ptr() => _,
                p0 = inout(reg) weights.as_ptr() => _,
                p1 = inout(reg) n => _,
                p2 = inout(reg) acc.as_mut_ptr() => _,
                x02 = inout(reg) blocks => _,
                x13 = out(reg) _,
                o = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                out("r0") _,
                out("r1") _,
                out("r2") _,
            );
        }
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

/// Largest quantised input magnitude for an `n`-input int8 layer:
/// `min(32767, ⌊(2³¹ − 1) / (128·n)⌋)` (32767 for every `n ≤ 512`).
///
/// With `|w| ≤ 128` (the blob accepts the byte `0x80` = −128, although the exporter only
/// writes −127..=127) and `|x_q| ≤ qmax`, every partial sum of the `n` products is at most
/// `128·qmax·n ≤ 2³¹ − 1` in magnitude, so the `i32` accumulators cannot overflow. `n = 0`
/// gives 32767; `n > 2²⁴ − 1` (no such layer fits a blob) gives 0, i.e. an all-zero input.
pub const fn qmax_for(n: usize) -> i32 {
    if n == 0 {
        return I16_QMAX;
    }
    // ⌊⌊a / 128⌋ / n⌋ = ⌊a / (128·n)⌋, without a product that could overflow.
    let bound = (i32::MAX as usize / 128) / n;
    if bound > I16_QMAX as usize {
        I16_QMAX
    } else {
        bound as i32
    }
}

const I16_QMAX: i32 = 32767;

/// `|x|` as bits: for non-negative floats the integer order is the numeric order.
const ABS_MASK: u32 = 0x7FFF_FFFF;
const INF_BITS: u32 = 0x7F80_0000;

/// Halfwords per sparse entry: the weight-byte offset (`i32`, low half first) and one quad.
const ENTRY: usize = 6;

/// Largest layer width the sparse layout is used for (its offsets are `i32`).
const SPARSE_MAX_N: usize = 1 << 20;

/// A layer input quantised by [`quantize_input`] (borrowing the buffer it was written to).
///
/// `x_q[i] = round(x[i] / s)` (half away from zero) with one symmetric per-tensor scale
/// `s = max|x| / qmax`, [`qmax_for`]`(n)` = 32767 for the actors, stored as `i16` in one of
/// two layouts (the same on every target, so every kernel sums the same integers):
///
/// * **dense**: `n` halfwords; the first `4·⌊n/4⌋` inputs in quads stored pair-permuted as
///   `[x0, x2, x1, x3]` — one 32-bit load gives the pair (x0, x2) that matches `sxtb16 w` of
///   the four weight bytes, the next the pair (x1, x3) that matches `sxtb16 w, ror #8` — then
///   the last `n % 4` inputs in natural order.
/// * **sparse**, when the quads with a nonzero input fit: per such quad an entry of 6
///   halfwords `[offset_lo, offset_hi, x0, x2, x1, x3]` (`offset` = the quad's first weight
///   byte in a row, as `i32`), then the sentinel `[−1, −1]`, then the `n % 4` tail inputs.
///   Quads whose inputs are all zero (an observation's invisible entities) are skipped: a
///   first layer on a sparse observation reads only the weights it needs. Used when
///   `6·m + 2 + n % 4 ≤ n` for `m` nonzero quads (at most ≈ ⅔ of them nonzero).
///
/// Sums over either layout are the same exact integers, so the choice never changes a result.
#[derive(Clone, Copy, Debug)]
pub struct QInput<'q> {
    scale: f32,
    n: usize,
    layout: Layout<'q>,
}

// Invariant of `Sparse` (relied on by the `smlad` assembly): `entries` is whole entries, each
// offset a multiple of 4 with `offset + 4 ≤ n`, followed by exactly one sentinel (2 halfwords).
#[derive(Clone, Copy, Debug)]
enum Layout<'q> {
    Dense(&'q [i16]),
    Sparse { entries: &'q [i16], tail: &'q [i16] },
}

impl QInput<'_> {
    /// The scale `s`: `x[i] ≈ s·x_q[i]` (0 for an all-zero input).
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// Number of inputs `n`.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there are no inputs.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// `Some(m)` if stored sparse with `m` nonzero quads, `None` if dense.
    pub fn sparse_quads(&self) -> Option<usize> {
        match self.layout {
            Layout::Dense(_) => None,
            Layout::Sparse { entries, .. } => Some(entries.len() / ENTRY),
        }
    }

    /// The quantised value of input `i` (natural index), `None` out of range.
    pub fn get(&self, i: usize) -> Option<i16> {
        if i >= self.n {
            return None;
        }
        let quad_len = self.n / 4 * 4;
        let (quad, lane) = (i / 4, PAIR_PERM[i % 4]);
        match self.layout {
            Layout::Dense(d) => d
                .get(if i < quad_len { 4 * quad + lane } else { i })
                .copied(),
            Layout::Sparse { entries, tail } => {
                if i >= quad_len {
                    return tail.get(i - quad_len).copied();
                }
                let hit = entries
                    .chunks_exact(ENTRY)
                    .find(|e| usize::try_from(entry_offset(e)) == Ok(4 * quad));
                Some(hit.map_or(0, |e| e[2 + lane]))
            }
        }
    }
}

/// Pass 1 over the input: the largest `|x|` as bits and the number of quads with a nonzero
/// input (`±0.0` counts as zero). A NaN compares above every finite value here.
fn scan(x: &[f32]) -> (u32, usize) {
    let (mut max, mut nonzero) = (0u32, 0usize);
    let quads = x.chunks_exact(4);
    let tail = quads.remainder();
    for c in quads {
        let b = |k: usize| c[k].to_bits() & ABS_MASK;
        let m = b(0).max(b(1)).max(b(2).max(b(3)));
        max = max.max(m);
        nonzero += usize::from(m != 0);
    }
    for v in tail {
        max = max.max(v.to_bits() & ABS_MASK);
    }
    (max, nonzero)
}

/// `round(x·inv)`, half away from zero, given `inv2 = 2·inv`; the caller keeps
/// `|x·inv| ≤ qmax + 2⁻⁸`.
///
/// `t = trunc(2v)` (`v = x·inv`; `fl(x·2inv) = 2·fl(x·inv)` exactly) decides it without a
/// float comparison: `round(v) = ⌊(t + 1)/2⌋` for `t ≥ 0` and `⌊t/2⌋` for `t < 0`, i.e.
/// `(t + 1 + (t >> 31)) >> 1`. Exact for every `|v| < 2³⁰` (`v + 0.5` rounded to `f32` first
/// would get `0.5 − 2⁻²⁵` wrong). On the M4: `vmul`, `vcvt` (truncating, saturating; NaN → 0),
/// `vmov` and three integer instructions.
#[inline(always)]
fn quantize_one(x: f32, inv2: f32) -> i16 {
    let t = (x * inv2) as i32;
    (t.wrapping_add(1).wrapping_add(t >> 31) >> 1) as i16
}

/// One quad of inputs into the pair-permuted order `[x0, x2, x1, x3]`.
#[inline(always)]
fn quantize_quad(x: &[f32], inv2: f32, out: &mut [i16]) {
    if let (Some(x), Some(out)) = (x.get(..4), out.get_mut(..4)) {
        out[0] = quantize_one(x[0], inv2);
        out[1] = quantize_one(x[2], inv2);
        out[2] = quantize_one(x[1], inv2);
        out[3] = quantize_one(x[3], inv2);
    }
}

/// Quantises the layer input `x` into `q` (the first `n = min(x.len(), q.len())` values):
/// `x_q = round(x / s)`, half away from zero, `s = max|x| / qmax` with `qmax =`
/// [`qmax_for`]`(n)`, in the sparse layout if it fits, else the dense one (see [`QInput`]).
///
/// An all-zero input gives `s = 0` and zeros. So does an input whose `max|x|` is not finite
/// (`x` should be finite: [`crate::Policy::act`] checks the observation) or so small that
/// `2·qmax / max|x|` overflows (`max|x| < 2e-34`: the layer then sees zeros, an error below
/// `2e-34·Σ|w|`).
pub fn quantize_input<'q>(x: &[f32], q: &'q mut [i16]) -> QInput<'q> {
    quantize(x, q, true)
}

/// [`quantize_input`] in the dense layout only; returns the scale `s`.
pub fn quantize_symmetric(x: &[f32], q: &mut [i16]) -> f32 {
    quantize(x, q, false).scale
}

fn quantize<'q>(x: &[f32], q: &'q mut [i16], allow_sparse: bool) -> QInput<'q> {
    let n = x.len().min(q.len());
    let (x, q) = (&x[..n], &mut q[..n]);
    let (amax_bits, nonzero) = scan(x);
    let qmax = qmax_for(n);
    let amax = f32::from_bits(amax_bits);
    // `2·qmax / amax` (= 2·fl(qmax / amax) exactly): the doubled reciprocal `quantize_one` takes.
    let inv2 = if amax_bits == 0 {
        0.0
    } else {
        (2 * qmax) as f32 / amax
    };
    if amax_bits >= INF_BITS || qmax == 0 || !(amax_bits == 0 || inv2.is_normal()) {
        q.fill(0);
        return QInput {
            scale: 0.0,
            n,
            layout: Layout::Dense(q),
        };
    }
    // `inv = inv2 / 2` rounds to within 2⁻²⁴ of `qmax / amax` and `x·inv` to within 2⁻²⁴ again,
    // so `|x·inv| ≤ qmax·(1 + 2⁻²³) < qmax + 2⁻⁸`: after rounding `|x_q| ≤ qmax`, no clamp.
    let sparse_len = nonzero
        .checked_mul(ENTRY)
        .and_then(|v| v.checked_add(2 + n % 4));
    let layout = if allow_sparse && n <= SPARSE_MAX_N && sparse_len.is_some_and(|len| len <= n) {
        write_sparse(x, q, inv2)
    } else {
        write_dense(x, q, inv2)
    };
    QInput {
        scale: amax / qmax as f32,
        n,
        layout,
    }
}

/// The dense layout of `x` (`x.len() ≤ q.len()`) into `q`.
fn write_dense<'q>(x: &[f32], q: &'q mut [i16], inv2: f32) -> Layout<'q> {
    let quad_len = x.len() / 4 * 4;
    let (x_quads, x_tail) = x.split_at(quad_len);
    let (q_quads, q_tail) = q.split_at_mut(quad_len);
    for (xc, qc) in x_quads.chunks_exact(4).zip(q_quads.chunks_exact_mut(4)) {
        quantize_quad(xc, inv2, qc);
    }
    for (qi, &xi) in q_tail.iter_mut().zip(x_tail) {
        *qi = quantize_one(xi, inv2);
    }
    Layout::Dense(&q[..x.len()])
}

/// The sparse layout of `x` into `q` (`x.len() ≤ q.len()`, at most 2²⁰). Falls back to the dense
/// layout if the entries, the sentinel and the tail do not fit (never, when the caller checked
/// the nonzero quads `scan` counted).
fn write_sparse<'q>(x: &[f32], q: &'q mut [i16], inv2: f32) -> Layout<'q> {
    let n = x.len();
    let quad_len = n / 4 * 4;
    let (x_quads, x_tail) = x.split_at(quad_len);
    let reserve = 2 + x_tail.len(); // sentinel and tail after the entries
    let mut end = 0; // halfwords of entries written
    for (k, xc) in x_quads.chunks_exact(4).enumerate() {
        if xc.iter().all(|v| v.to_bits() & ABS_MASK == 0) {
            continue;
        }
        let slot = match end + ENTRY + reserve <= n {
            true => q.get_mut(end..end + ENTRY),
            false => None,
        };
        let Some(e) = slot else {
            return write_dense(x, q, inv2);
        };
        // The offset `4k < n ≤ 2²⁰`: non-negative as an `i32`.
        let off = (4 * k) as u32;
        e[0] = off as u16 as i16;
        e[1] = (off >> 16) as u16 as i16;
        quantize_quad(xc, inv2, &mut e[2..]);
        end += ENTRY;
    }
    let Some(rest) = q.get_mut(end..end + reserve) else {
        return write_dense(x, q, inv2);
    };
    let (sentinel, tail) = rest.split_at_mut(2);
    sentinel.fill(-1);
    for (qi, &xi) in tail.iter_mut().zip(x_tail) {
        *qi = quantize_one(xi, inv2);
    }
    let q: &'q [i16] = q;
    let (entries, tail) = q[..end + reserve].split_at(end + 2);
    Layout::Sparse { entries, tail }
}

/// `y = W·x + b` with int8 weights: quantises `x` into `q` ([`quantize_input`]: `i16`,
/// per-tensor dynamic scale `s_x`), accumulates `Σ w·x_q` exactly in `i32`, and computes
/// `y[o] = b[o] + acc·(scales[o]·s_x)`. `in = x.len()`, `out = y.len()`; `q` needs `in` slots.
pub fn dense_i8(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    x: &[f32],
    q: &mut [i16],
    y: &mut [f32],
) {
    dense_i8_impl(weights, scales, bias, x, q, y, I8_ROW_BLOCKED);
}

/// [`dense_i8`] computed one row at a time with the portable kernels (no assembly): the same
/// results bit for bit (the firmware self-test compares the two on the target).
pub fn dense_i8_portable(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    x: &[f32],
    q: &mut [i16],
    y: &mut [f32],
) {
    dense_i8_impl(weights, scales, bias, x, q, y, false);
}

/// Exact sums `Σ_i (row[i] as i8)·x_i` for the `acc.len()` rows of `weights` (`input.len()`
/// bytes each, all present: checked by the caller), stored as `i32` bits in `acc` (the
/// layer's output buffer, rescaled in place afterwards). Blocks of [`SMLAD_ROWS`] rows with
/// [`dot_rows3`]'s kernels — on 32-bit Arm the block loop itself runs in assembly too — and a
/// last block of 1 or 2 rows that repeats its last row (the extra sums are dropped).
fn dot_all_rows(weights: &[u8], input: &QInput<'_>, acc: &mut [f32]) {
    let n = input.n;
    let rows = acc.len();
    if n == 0 || weights.len() / n < rows {
        acc.fill(0.0);
        return;
    }
    let full = rows / SMLAD_ROWS * SMLAD_ROWS;
    let (blocked, rest) = acc.split_at_mut(full);
    if !(full > 0 && blocks_fast(weights, input, blocked)) {
        let blocks = weights.chunks_exact(SMLAD_ROWS * n);
        for (block, out) in blocks.zip(blocked.chunks_exact_mut(SMLAD_ROWS)) {
            let (r0, r12) = block.split_at(n);
            let (r1, r2) = r12.split_at(n);
            for (o, a) in out.iter_mut().zip(dot_rows3([r0, r1, r2], input)) {
                *o = f32::from_bits(a as u32);
            }
        }
    }
    if let Some(last) = rows.checked_sub(1).filter(|_| !rest.is_empty()) {
        let row = |o: usize| &weights[o * n..(o + 1) * n];
        let block = core::array::from_fn(|k| row((full + k).min(last)));
        for (o, a) in rest.iter_mut().zip(dot_rows3(block, input)) {
            *o = f32::from_bits(a as u32);
        }
    }
}

/// [`dot_all_rows`] for whole blocks with the block loop in assembly (32-bit Arm); `false`
/// (nothing written) where that does not apply. `acc.len()` is a multiple of 3, at least 3, and
/// `weights` holds `acc.len()` rows of `input.len()` bytes (checked by the caller).
#[cfg(target_arch = "arm")]
fn blocks_fast(weights: &[u8], input: &QInput<'_>, acc: &mut [f32]) -> bool {
    let n = input.n;
    if n == 0 || acc.len() < SMLAD_ROWS || weights.len() / n < acc.len() {
        return false;
    }
    let (tail_w, tail_q) = match input.layout {
        Layout::Dense(q) => {
            let quads = n / 4;
            if quads == 0 || q.len() < n || (q.as_ptr() as usize) % 4 != 0 {
                return false;
            }
            smlad::blocks_dense(weights, n, q, quads, acc);
            (4 * quads, &q[4 * quads..n])
        }
        Layout::Sparse { entries, tail } => {
            if (entries.as_ptr() as usize) % 4 != 0 {
                return false;
            }
            smlad::blocks_sparse(weights, n, entries, acc);
            (n - tail.len(), tail)
        }
    };
    add_tails(acc, weights, n, tail_w, tail_q);
    true
}

/// `acc[o] += Σ_j row_o[start + j]·tail[j]` (sums as `i32` bits) for the `n % 4` tail inputs
/// (at most 3) of each of the `acc.len()` rows of `n` bytes.
#[cfg(target_arch = "arm")]
fn add_tails(acc: &mut [f32], weights: &[u8], n: usize, start: usize, tail: &[i16]) {
    let x = |j: usize| tail.get(j).map_or(0, |&v| i32::from(v));
    let (x0, x1, x2) = (x(0), x(1), x(2));
    let len = tail.len();
    if len == 0 || len > 3 {
        return;
    }
    for (a, row) in acc.iter_mut().zip(weights.chunks_exact(n)) {
        let Some(w) = row.get(start..start + len) else {
            continue;
        };
        let wi = |j: usize| i32::from(w[j] as i8);
        let sum = match len {
            1 => wi(0) * x0,
            2 => wi(0) * x0 + wi(1) * x1,
            _ => wi(0) * x0 + wi(1) * x1 + wi(2) * x2,
        };
        *a = f32::from_bits((a.to_bits() as i32).wrapping_add(sum) as u32);
    }
}

/// No assembly here: the portable block loop of [`dot_all_rows`] runs instead.
#[cfg(not(target_arch = "arm"))]
fn blocks_fast(_: &[u8], _: &QInput<'_>, _: &mut [f32]) -> bool {
    false
}

/// [`dense_i8`] with the row-blocking choice explicit (so the host tests cover both loops).
fn dense_i8_impl(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    x: &[f32],
    q: &mut [i16],
    y: &mut [f32],
    row_blocked: bool,
) {
    let input = quantize_input(x, q);
    dense_i8_on(weights, scales, bias, &input, y, row_blocked);
}

/// [`dense_i8`] on an input quantised beforehand ([`quantize_input`]), e.g. once for several
/// layers that read the same input (the two heads of a UAV actor). `in = input.len()`.
pub fn dense_i8_quantized(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    input: &QInput<'_>,
    y: &mut [f32],
) {
    dense_i8_on(weights, scales, bias, input, y, I8_ROW_BLOCKED);
}

// One copy of the layer loop (it is large): not inlined into each caller.
#[inline(never)]
fn dense_i8_on(
    weights: &[u8],
    scales: &[u8],
    bias: &[u8],
    input: &QInput<'_>,
    y: &mut [f32],
    row_blocked: bool,
) {
    let n = input.len();
    if n == 0 {
        for (yo, b) in y.iter_mut().zip(le_f32s(bias)) {
            *yo = b;
        }
        return;
    }
    let s_x = input.scale();
    // Rows present in `weights` and `y` (the common prefix).
    let out = y.len().min(weights.len() / n);
    let (weights, y) = (&weights[..out * n], &mut y[..out]);
    if scales.len() / 4 < out || bias.len() / 4 < out {
        // Not from a validated blob: missing scales and biases count as 0.
        let rescale = |o: usize, acc: i32| {
            let s = le_f32_at(scales, o).unwrap_or(0.0);
            le_f32_at(bias, o).unwrap_or(0.0) + acc as f32 * (s * s_x)
        };
        for (o, (r, yo)) in weights.chunks_exact(n).zip(y.iter_mut()).enumerate() {
            *yo = rescale(o, dot_row(r, input));
        }
        return;
    }
    let rescale = |acc: i32, s: &[u8], b: &[u8]| le_f32(b) + acc as f32 * (le_f32(s) * s_x);
    if row_blocked {
        // The sums go to `y` as `i32` bits first, then are rescaled in place.
        dot_all_rows(weights, input, y);
        let ss = scales.chunks_exact(4);
        let bs = bias.chunks_exact(4);
        for ((yo, s), b) in y.iter_mut().zip(ss).zip(bs) {
            *yo = rescale(yo.to_bits() as i32, s, b);
        }
    } else {
        let ss = scales.chunks_exact(4);
        let bs = bias.chunks_exact(4);
        for (((r, yo), s), b) in weights.chunks_exact(n).zip(y.iter_mut()).zip(ss).zip(bs) {
            *yo = rescale(dot_row(r, input), s, b);
        }
    }
}

/// Applies `activation` in place (`libm::tanhf`: the f32 layers).
pub fn activate(activation: Activation, y: &mut [f32]) {
    match activation {
        Activation::Identity => {}
        Activation::Tanh => y.iter_mut().for_each(|v| *v = libm::tanhf(*v)),
        Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
    }
}

/// Applies `activation` in place with [`tanh_fast`]: the int8 layers, whose quantisation error
/// (≈ 1e-3 relative, from the int8 weights) dwarfs the approximation's ≤ 1.2e-7.
pub fn activate_fast(activation: Activation, y: &mut [f32]) {
    match activation {
        Activation::Tanh => y.iter_mut().for_each(|v| *v = tanh_fast(*v)),
        other => activate(other, y),
    }
}

/// `|x|` beyond which [`tanh_fast`] returns `tanh_fast(±TANH_CLAMP)` (`tanh 9 = 1 − 3e-8`).
const TANH_CLAMP: f32 = 9.0;

/// `1.5·2²³`: `(t + ROUND_MAGIC) − ROUND_MAGIC` is `t` rounded to an integer for `|t| < 2²²`.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// `2·log₂e`: `e^{2x} = 2^{x·TWO_LOG2_E}`.
const TWO_LOG2_E: f32 = 2.0 * core::f32::consts::LOG2_E;

/// `2^f ≈ Σ P2[k]·f^k` on `[−½, ½]`: Chebyshev interpolation of degree 6 (relative error
/// 1.9e-8 with these `f32` coefficients, below the `f32` evaluation's rounding). The fitted
/// `P2[0]` and `P2[1]` round to exactly `1` and `ln 2` in `f32`.
const P2: [f32; 7] = [
    1.0,
    core::f32::consts::LN_2,
    0.240_226_5,
    0.055_503_27,
    0.009_618_057,
    0.001_340_042_8,
    0.000_154_614_45,
];

/// `tanh(x)` without libm, for the int8 layers: `(e − 1)/(e + 1)` with `e = e^{2x}`, `x`
/// clamped to `[−9, 9]`, `e = 2^k·p(f)`, `k = round(2x·log₂e) ∈ [−26, 26]`, `f ∈ [−½, ½]`, `p`
/// of degree 6 (a Chebyshev fit of `2^f`), `2^k` built from exponent bits.
///
/// Absolute error against `libm::tanhf` ≤ 1.2e-7 (2⁻²³; measured on every `f32` in
/// `[−12, 12]`, tests `tanh_fast_tracks_libm` and `tanh_fast_exhaustive`); `|x| > 9` and `±∞`
/// give `±tanh_fast(9)` (within 6e-8 of ±1); NaN gives NaN (it fails both clamp comparisons
/// and propagates through every operation); `tanh_fast(−0.0) = +0.0`. Close to odd but not
/// bit for bit (`|tanh_fast(−x) + tanh_fast(x)| ≤ 2.4e-7`). Plain multiplies and adds (no
/// fused multiply-add), so every target computes the same bits. About 34 instructions on a
/// Cortex-M4 (one `vdiv`), against ≈ 93 for `libm::tanhf`.
#[inline]
pub fn tanh_fast(x: f32) -> f32 {
    // `clamp` is two comparisons (`f32::min`/`max` would be libm calls on the M4); NaN stays.
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let t = x * TWO_LOG2_E;
    // t ∈ [−26, 26]: adding 1.5·2²³ rounds it to the integer k held in the low mantissa
    // bits (ties to even), without a float-to-int conversion.
    let s = t + ROUND_MAGIC;
    let f = t - (s - ROUND_MAGIC);
    let mut p = P2[6];
    for &c in P2[..6].iter().rev() {
        p = p * f + c;
    }
    // 2^k, a normal float with biased exponent k + 127 ∈ [101, 153]: `bits(s) = bits(1.5·2²³)
    // + k`, and the shift drops everything above k's 9 low bits. (NaN: 2⁰ here, NaN via `f`.)
    let two_k = f32::from_bits((s.to_bits() << 23).wrapping_add(127 << 23));
    let e = p * two_k;
    (e - 1.0) / (e + 1.0)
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

/// Terms of the series summed by [`circular_mean_of_beta`]. The `n`-th term is at most
/// `(2π)ⁿ/n!` in modulus: below `2e-9` from `n = 32` on, so 40 terms leave a truncation error far
/// below the f32 rounding of the sum (≈ 1e-5 after the cancellation of terms up to ≈ 85).
pub const CIRCULAR_TERMS: usize = 40;

/// Below this resultant length `|E[exp(i·2π·a)]|` a heading distribution has no preferred
/// direction (the uniform Beta(1, 1) has 0), its circular mean is ill-conditioned, and
/// [`circular_mean_of_beta`] returns the Beta mean instead.
pub const CIRCULAR_MIN_RESULTANT: f32 = 1e-3;

/// Circular mean of a heading `a ~ Beta(α, β)` that means the angle `a·2π`: the direction of
/// `E[exp(i·2π·a)]`, as a fraction of a turn in `[0, 1]`.
///
/// `E[exp(i·t·a)]` of a Beta variable is Kummer's function `M(α; α+β; i·t)`, summed here as its
/// power series `Σₙ (α)ₙ/(α+β)ₙ · (i·t)ⁿ/n!` with a fixed number of terms
/// ([`CIRCULAR_TERMS`]), so the cost is bounded and the result depends on nothing but `α` and
/// `β`. The Beta mean `α/(α+β)` treats the interval as a line: a distribution with its mass
/// near `0 ≡ 1` (east) has a mean near `½` (west). When the resultant length is below
/// [`CIRCULAR_MIN_RESULTANT`] the Beta mean is returned. Non-finite inputs give a non-finite
/// result.
pub fn circular_mean_of_beta(alpha: f32, beta: f32) -> f32 {
    circular_mean_and_resultant(alpha, beta).0
}

/// [`circular_mean_of_beta`] and the resultant length `R = |E[exp(i·2π·a)]|` ∈ [0, 1] it was
/// taken from (1 for a point mass, 0 for the uniform distribution). An error `ε` in the
/// distribution's parameters moves the direction by about `ε/R`: the heading of a broad
/// distribution is as uncertain as the policy's preference for it.
pub fn circular_mean_and_resultant(alpha: f32, beta: f32) -> (f32, f32) {
    let t = core::f32::consts::TAU;
    let (mut re, mut im) = (1.0f32, 0.0f32);
    let (mut tr, mut ti) = (1.0f32, 0.0f32);
    for n in 0..CIRCULAR_TERMS {
        let n = n as f32;
        let f = (alpha + n) / (alpha + beta + n) * (t / (n + 1.0));
        // term ← term · i·f
        let next_re = -ti * f;
        ti = tr * f;
        tr = next_re;
        re += tr;
        im += ti;
    }
    let mean = (alpha / (alpha + beta)).clamp(0.0, 1.0);
    let resultant = libm::sqrtf(re * re + im * im);
    if !resultant.is_finite() || !mean.is_finite() {
        return (f32::NAN, f32::NAN);
    }
    if resultant < CIRCULAR_MIN_RESULTANT {
        return (mean, resultant);
    }
    let turn = libm::atan2f(im, re) / t;
    let turn = if turn < 0.0 { turn + 1.0 } else { turn };
    (turn.clamp(0.0, 1.0), resultant.min(1.0))
}

/// [`circular_mean_of_beta`] with `α = softplus(h_α) + 1`, `β = softplus(h_β) + 1`.
pub fn beta_circular_mean(h_alpha: f32, h_beta: f32) -> f32 {
    circular_mean_of_beta(softplus(h_alpha) + 1.0, softplus(h_beta) + 1.0)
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
mod tests;
