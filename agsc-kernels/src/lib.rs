//! The numeric kernels of the training hot path — matrix products, the row-sparse first layer,
//! `tanh`, Adam — with results that do not depend on the CPU.
//!
//! # Reproducibility contract
//! Every kernel computes each output element by one fixed sequence of IEEE-754 operations,
//! whatever SIMD width executes it:
//!
//! * **Dot products** (matrix products, the sparse first layer and its weight gradient) are
//!   *fused*: `acc ← fma(a_p, b_p, acc)` for `p = 0, 1, …, k−1` in increasing order, starting
//!   from the destination (accumulate) or from `+0`. Vector lanes hold different output
//!   elements, never parts of one sum, so the register width, the blocking and the tile
//!   shapes cannot change a bit. The portable set computes the same chain with
//!   [`f32::mul_add`] (a hardware FMA where the target has one, a correctly rounded software
//!   `fmaf` otherwise — slow, but identical).
//! * **Elementwise** kernels (tanh, its derivative, Adam) use only separately rounded `+ − × ÷ √`
//!   (Rust never contracts `a * b + c` into an FMA), so they vectorise to the same bits.
//! * A zero input contributes `fma(0, w, acc) = acc` for finite `w`, so the sparse first layer
//!   equals the dense product exactly (tested); which one runs is a speed choice.
//!
//! The kernel set is chosen once per process: the best the CPU supports, or the one named by
//! the environment variable `AGSC_KERNELS` (`avx512`, `avx2`, `portable`), or [`force`]d (the
//! golden test runs every supported set and asserts identical bits). `agsc info` prints the
//! set and every training log line records it.
//!
//! The glibc `exp`/`ln`/`pow` used elsewhere in training (Beta sampling, the environment) are
//! the FMA variants on every CPU with AVX2, so they are the same on the machines this contract
//! covers; a CPU without FMA runs glibc's other variants and is not covered.
//!
//! # Why a kernel of our own
//! The `gemm` crate (which dfdx uses) picks its micro-kernel and blocking per CPU, so the same
//! seed trained different policies on AVX2 and AVX-512 machines. No well-kept crate offers a
//! product whose summation order is fixed across instruction sets; this one is small because
//! the shapes are (batch 64, width ≤ 600, depth ≤ 316): no cache blocking over k, one packed
//! panel of the right operand, register tiles of 6 × 16 (AVX2) and 8 × 32 (AVX-512).
//!
//! # Shapes
//! Matrices are strided views: element `(i, j)` of a view with row stride `rs` and column
//! stride `cs` is `data[i·rs + j·cs]`, so a transposed operand is the same buffer with the two
//! strides swapped.

#![deny(missing_docs)]
#![deny(unsafe_code)]

use std::cell::RefCell;
use std::sync::atomic::{AtomicU8, Ordering};

/// A family of kernels compiled for one instruction set. All give bit-identical results.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KernelSet {
    /// x86-64 AVX-512F (16 lanes, FMA).
    Avx512,
    /// x86-64 AVX2 + FMA (8 lanes).
    Avx2,
    /// Plain Rust for the compilation target (any CPU).
    Portable,
}

/// A kernel set was requested that this CPU cannot run, or a name is unknown.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KernelError {
    /// The name is not one of `avx512`, `avx2`, `portable`, `auto`.
    #[error("unknown kernel set `{0}` (expected auto, avx512, avx2 or portable)")]
    Unknown(String),
    /// The CPU lacks the instructions of the set.
    #[error("this CPU cannot run the {0} kernels (supported: {1})")]
    Unsupported(&'static str, String),
}

impl KernelSet {
    /// Every set, fastest first.
    pub const ALL: [KernelSet; 3] = [KernelSet::Avx512, KernelSet::Avx2, KernelSet::Portable];

    /// Name as in logs, `AGSC_KERNELS` and `agsc info`.
    pub fn name(self) -> &'static str {
        match self {
            KernelSet::Avx512 => "avx512",
            KernelSet::Avx2 => "avx2",
            KernelSet::Portable => "portable",
        }
    }

    /// Parses a name; `auto` is the best supported set.
    ///
    /// # Errors
    /// [`KernelError::Unknown`] for any other string.
    pub fn parse(s: &str) -> Result<Self, KernelError> {
        match s {
            "auto" => Ok(Self::best()),
            "avx512" => Ok(KernelSet::Avx512),
            "avx2" => Ok(KernelSet::Avx2),
            "portable" => Ok(KernelSet::Portable),
            other => Err(KernelError::Unknown(other.to_string())),
        }
    }

    /// Whether this CPU can run the set.
    pub fn supported(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            KernelSet::Avx512 => std::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            KernelSet::Avx2 => {
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
            }
            KernelSet::Portable => true,
            #[allow(unreachable_patterns)]
            _ => false,
        }
    }

    /// The supported sets, fastest first.
    pub fn all_supported() -> Vec<KernelSet> {
        Self::ALL.into_iter().filter(|s| s.supported()).collect()
    }

    /// The fastest supported set.
    pub fn best() -> Self {
        Self::ALL
            .into_iter()
            .find(|s| s.supported())
            .unwrap_or(KernelSet::Portable)
    }

    fn code(self) -> u8 {
        match self {
            KernelSet::Avx512 => 1,
            KernelSet::Avx2 => 2,
            KernelSet::Portable => 3,
        }
    }
}

/// 0 = not chosen yet, else [`KernelSet::code`].
static ACTIVE: AtomicU8 = AtomicU8::new(0);

/// The kernel set in use (chosen on first call: `AGSC_KERNELS` if set, else the best).
///
/// Panics if `AGSC_KERNELS` names an unknown or unsupported set: the variable is a request
/// that must not be silently ignored. [`init_from_env`] reports the same as an error.
pub fn active() -> KernelSet {
    match ACTIVE.load(Ordering::Relaxed) {
        1 => KernelSet::Avx512,
        2 => KernelSet::Avx2,
        3 => KernelSet::Portable,
        _ => match init_from_env() {
            Ok(s) => s,
            Err(e) => panic!("AGSC_KERNELS: {e}"),
        },
    }
}

/// Chooses the set from `AGSC_KERNELS` (unset or `auto`: the best supported) unless one is in
/// use already; returns the set in use. CLI commands call this first so a bad value is an
/// error message, not a panic.
///
/// # Errors
/// An unknown or unsupported name.
pub fn init_from_env() -> Result<KernelSet, KernelError> {
    if ACTIVE.load(Ordering::Relaxed) != 0 {
        return Ok(active());
    }
    let set = match std::env::var("AGSC_KERNELS") {
        Ok(v) if !v.is_empty() => KernelSet::parse(&v)?,
        _ => KernelSet::best(),
    };
    force(set)?;
    Ok(set)
}

/// Uses `set` from now on, in every thread.
///
/// # Errors
/// [`KernelError::Unsupported`] if the CPU cannot run it (nothing changes).
pub fn force(set: KernelSet) -> Result<(), KernelError> {
    if !set.supported() {
        let names: Vec<&str> = KernelSet::all_supported()
            .iter()
            .map(|s| s.name())
            .collect();
        return Err(KernelError::Unsupported(set.name(), names.join(", ")));
    }
    ACTIVE.store(set.code(), Ordering::Relaxed);
    Ok(())
}

/// Defines `fn $name` that runs the `#[inline(always)]` body `$body` compiled for the active
/// kernel set.
macro_rules! elementwise {
    ($(#[$m:meta])* $vis:vis fn $name:ident ($($a:ident: $t:ty),* $(,)?) = $body:ident) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) {
            match active() {
                #[cfg(target_arch = "x86_64")]
                KernelSet::Avx512 => {
                    #[target_feature(enable = "avx512f,avx2,fma")]
                    fn f($($a: $t),*) {
                        $body($($a),*)
                    }
                    // SAFETY: the active set is only ever a supported one (`force`).
                    #[allow(unsafe_code)]
                    unsafe {
                        f($($a),*)
                    }
                }
                #[cfg(target_arch = "x86_64")]
                KernelSet::Avx2 => {
                    #[target_feature(enable = "avx2,fma")]
                    fn f($($a: $t),*) {
                        $body($($a),*)
                    }
                    // SAFETY: the active set is only ever a supported one (`force`).
                    #[allow(unsafe_code)]
                    unsafe {
                        f($($a),*)
                    }
                }
                _ => $body($($a),*),
            }
        }
    };
}

// ---------------------------------------------------------------------------------------------
// Matrix products

/// A strided matrix view `data[i·rs + j·cs]`, `rows × cols`.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The buffer.
    pub data: &'a [f32],
    /// Row stride.
    pub rs: usize,
    /// Column stride.
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A row-major view with row stride `rs` (columns contiguous).
    pub fn rows(data: &'a [f32], rs: usize) -> Self {
        Self { data, rs, cs: 1 }
    }

    /// The transpose of a row-major matrix with row stride `rs`.
    pub fn transposed(data: &'a [f32], rs: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: rs,
        }
    }

    fn t(self) -> Self {
        Self {
            data: self.data,
            rs: self.cs,
            cs: self.rs,
        }
    }

    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.rs + j * self.cs]
    }
}

/// Largest index a `rows × cols` view with strides `rs`, `cs` touches.
fn extent(rows: usize, cols: usize, rs: usize, cs: usize) -> usize {
    (rows - 1) * rs + (cols - 1) * cs
}

thread_local! {
    /// The packed right-hand-side panel, one per thread.
    static PACK: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// `dst[m×n] ← (accumulate ? dst : 0) + lhs[m×k] · rhs[k×n]`, every element by the fused
/// chain of the module docs. `dst` is row-major with row stride `dst_rs`.
///
/// Panics if a view reaches outside its buffer.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: View<'_>,
    rhs: View<'_>,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(
        extent(m, n, dst_rs, 1) < dst.len(),
        "matmul: dst view out of bounds"
    );
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                dst[r * dst_rs..r * dst_rs + n].fill(0.0);
            }
        }
        return;
    }
    assert!(
        extent(m, k, lhs.rs, lhs.cs) < lhs.data.len(),
        "matmul: lhs view out of bounds"
    );
    assert!(
        extent(k, n, rhs.rs, rhs.cs) < rhs.data.len(),
        "matmul: rhs view out of bounds"
    );
    let d = Dst {
        data: dst,
        rs: dst_rs,
        cs: 1,
    };
    PACK.with(|pack| {
        let pack = &mut *pack.borrow_mut();
        match active() {
            #[cfg(target_arch = "x86_64")]
            KernelSet::Avx512 => {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn f(
                    m: usize,
                    n: usize,
                    k: usize,
                    d: Dst<'_>,
                    acc: bool,
                    l: View<'_>,
                    r: View<'_>,
                    pack: &mut Vec<f32>,
                ) {
                    oriented::<8, 32, _, _>(
                        m,
                        n,
                        k,
                        d,
                        acc,
                        l,
                        r,
                        pack,
                        x86::micro_avx512,
                        x86::pack_t_avx2,
                    )
                }
                // SAFETY: the active set is only ever a supported one (`force`).
                #[allow(unsafe_code)]
                unsafe {
                    f(m, n, k, d, accumulate, lhs, rhs, pack)
                }
            }
            #[cfg(target_arch = "x86_64")]
            KernelSet::Avx2 => {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn f(
                    m: usize,
                    n: usize,
                    k: usize,
                    d: Dst<'_>,
                    acc: bool,
                    l: View<'_>,
                    r: View<'_>,
                    pack: &mut Vec<f32>,
                ) {
                    oriented::<6, 16, _, _>(
                        m,
                        n,
                        k,
                        d,
                        acc,
                        l,
                        r,
                        pack,
                        x86::micro_avx2,
                        x86::pack_t_avx2,
                    )
                }
                // SAFETY: the active set is only ever a supported one (`force`).
                #[allow(unsafe_code)]
                unsafe {
                    f(m, n, k, d, accumulate, lhs, rhs, pack)
                }
            }
            _ => oriented::<4, 8, _, _>(
                m,
                n,
                k,
                d,
                accumulate,
                lhs,
                rhs,
                pack,
                micro_portable::<4, 8>,
                pack_t_portable,
            ),
        }
    });
}

/// A mutable strided destination.
struct Dst<'a> {
    data: &'a mut [f32],
    rs: usize,
    cs: usize,
}

/// The operands of one `MR × NR` micro-kernel call, as raw pointers into buffers whose
/// extents [`matmul`] checked. A micro-kernel computes `tile ← (load ? tile : 0)`, then
/// `tile[r][j] ← fma(a_r[p], b_p[j], tile[r][j])` for `p = 0..k` in order; every pointer is
/// valid for the `k` rows / `MR × NR` elements it addresses, and `c` aliases neither input.
struct Tile<const MR: usize> {
    /// Row r of the left operand starts at `a[r]`; element p is `a[r] + p·a_step`.
    a: [*const f32; MR],
    a_step: usize,
    /// Row p of the right panel (NR values) starts at `b + p·b_step`.
    b: *const f32,
    b_step: usize,
    /// Row r of the destination tile (NR values) starts at `c + r·c_rs`.
    c: *mut f32,
    c_rs: usize,
    /// Start from the destination (true) or from +0 (false).
    load: bool,
}

/// Lanes computed for an `m × n` product with `MR × NR` tiles (padding included).
fn padded(m: usize, n: usize, mr: usize, nr: usize) -> usize {
    m.div_ceil(mr) * mr * n.div_ceil(nr) * nr
}

/// Estimated work of an `m × n × k` product in one orientation, in lane-FMAs: the padded
/// lanes the micro-kernels compute, plus the transposing pack of a column-major right
/// operand and the element-wise copies of a strided (`d_cs ≠ 1`) destination.
fn cost<const MR: usize, const NR: usize>(
    m: usize,
    n: usize,
    k: usize,
    d_cs: usize,
    accumulate: bool,
    rhs: View<'_>,
) -> usize {
    let mut c = padded(m, n, MR, NR) * k;
    if rhs.rs == 1 && rhs.cs != 1 {
        c += PACK_T_COST * k * n;
    }
    if d_cs != 1 {
        c += SCATTER_COST * m * n * (1 + usize::from(accumulate));
    }
    c
}

/// Lane-FMAs one element of the vectorised transposing pack costs (an AVX2 core does 16
/// lane-FMAs per cycle; an 8 × 8 block of the pack takes ≈ 8 + 24 + 8 instructions).
const PACK_T_COST: usize = 3;
/// Lane-FMAs one element copied to or from a strided destination tile costs (a scalar load
/// and store with index arithmetic, ≈ 2 cycles). Measured on the AMD EPYC AVX2 machine,
/// `64 × 150 × 150` products: 16 still ran the `dZ·Wᵀ` product transposed (39.6 µs), 32
/// runs it in place with `Wᵀ` packed (37.3 µs).
const SCATTER_COST: usize = 32;

/// Runs the product as given or transposed (`Cᵀ = Bᵀ·Aᵀ` has the same chains, since
/// `fma(a, b, c) = fma(b, a, c)`), whichever [`cost`]s less: fewer padded lanes — a `64 × 1`
/// critic head runs as `1 × 64` — unless that orientation has to transpose-pack its right
/// operand and copy every destination element one by one (a `64 × 150` hidden layer runs
/// as given: 10 % more padded lanes, but its weights are read in place and the tiles
/// stored in place).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn oriented<const MR: usize, const NR: usize, M, P>(
    m: usize,
    n: usize,
    k: usize,
    d: Dst<'_>,
    accumulate: bool,
    lhs: View<'_>,
    rhs: View<'_>,
    pack: &mut Vec<f32>,
    micro: M,
    pack_t: P,
) where
    M: Copy + Fn(usize, &Tile<MR>),
    P: Copy + Fn(&[f32], usize, usize, usize, &mut [f32], usize),
{
    if cost::<MR, NR>(n, m, k, d.rs, accumulate, lhs.t())
        < cost::<MR, NR>(m, n, k, d.cs, accumulate, rhs)
    {
        let d = Dst {
            data: d.data,
            rs: d.cs,
            cs: d.rs,
        };
        tiled::<MR, NR, M, P>(
            n,
            m,
            k,
            d,
            accumulate,
            rhs.t(),
            lhs.t(),
            pack,
            micro,
            pack_t,
        )
    } else {
        tiled::<MR, NR, M, P>(m, n, k, d, accumulate, lhs, rhs, pack, micro, pack_t)
    }
}

/// The transposing pack of a column-major panel: `dst[p·nr + c] ← src[c·cs + p]` for
/// `c < cols`, `p < k` (column `c` of the panel is contiguous at `src[c·cs..]`), one scalar
/// load and store per element. Packing moves values and computes nothing, so a vectorised
/// packer gives the same bits.
///
/// Panics if a column or row reaches outside `src` or `dst`.
#[inline(always)]
fn pack_t_portable(src: &[f32], cs: usize, cols: usize, k: usize, dst: &mut [f32], nr: usize) {
    for c in 0..cols {
        let col = &src[c * cs..c * cs + k];
        for (v, &x) in dst[c..].iter_mut().step_by(nr).zip(col) {
            *v = x;
        }
    }
}

/// Walks the `NR`-column panels of `rhs` (read in place when contiguous and full, else packed
/// with zero padding) and the `MR`-row tiles of `lhs` (read in place; the last tile's missing
/// rows repeat its last row and are discarded) and runs the micro-kernel on each tile, in
/// place when the destination tile is full and contiguous, else through a local copy.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tiled<const MR: usize, const NR: usize, M, P>(
    m: usize,
    n: usize,
    k: usize,
    d: Dst<'_>,
    accumulate: bool,
    lhs: View<'_>,
    rhs: View<'_>,
    pack: &mut Vec<f32>,
    micro: M,
    pack_t: P,
) where
    M: Copy + Fn(usize, &Tile<MR>),
    P: Copy + Fn(&[f32], usize, usize, usize, &mut [f32], usize),
{
    let panels = n.div_ceil(NR);
    let tiles = m.div_ceil(MR);
    let a0 = lhs.data.as_ptr();
    for q in 0..panels {
        let cols = NR.min(n - q * NR);
        let (b, b_step) = if rhs.cs == 1 && cols == NR {
            // In bounds: columns q·NR .. q·NR + NR ≤ n of rows 0..k (extent checked).
            (rhs.data[q * NR..].as_ptr(), rhs.rs)
        } else {
            // Every (p, c < cols) is written below; the padding columns must be zeros.
            pack.resize(k * NR, 0.0);
            if cols < NR {
                for row in pack.chunks_exact_mut(NR) {
                    row[cols..].fill(0.0);
                }
            }
            if rhs.rs == 1 {
                // Column-major source (a transposed operand): the transposing pack.
                pack_t(&rhs.data[q * NR * rhs.cs..], rhs.cs, cols, k, pack, NR);
            } else if rhs.cs == 1 {
                // Row-major source, the last (narrow) panel: contiguous row pieces.
                for (p, row) in pack.chunks_exact_mut(NR).enumerate() {
                    let at = p * rhs.rs + q * NR;
                    row[..cols].copy_from_slice(&rhs.data[at..at + cols]);
                }
            } else {
                for (p, row) in pack.chunks_exact_mut(NR).enumerate() {
                    for (c, v) in row[..cols].iter_mut().enumerate() {
                        *v = rhs.at(p, q * NR + c);
                    }
                }
            }
            (pack.as_ptr(), NR)
        };
        for t in 0..tiles {
            let rows = MR.min(m - t * MR);
            let a: [*const f32; MR] = std::array::from_fn(|r| {
                // In bounds: row min(i, m − 1) < m of the checked lhs extent.
                a0.wrapping_add((t * MR + r).min(m - 1) * lhs.rs)
            });
            if d.cs == 1 && rows == MR && cols == NR {
                let c = d.data[(t * MR) * d.rs + q * NR..].as_mut_ptr();
                let tile = Tile {
                    a,
                    a_step: lhs.cs,
                    b,
                    b_step,
                    c,
                    c_rs: d.rs,
                    load: accumulate,
                };
                micro(k, &tile);
            } else {
                let mut buf = [[0.0f32; NR]; MR];
                let at = |r: usize, c: usize| (t * MR + r) * d.rs + (q * NR + c) * d.cs;
                if accumulate {
                    for (r, br) in buf.iter_mut().enumerate().take(rows) {
                        if d.cs == 1 {
                            br[..cols].copy_from_slice(&d.data[at(r, 0)..at(r, cols)]);
                        } else {
                            for (c, v) in br.iter_mut().enumerate().take(cols) {
                                *v = d.data[at(r, c)];
                            }
                        }
                    }
                }
                let tile = Tile {
                    a,
                    a_step: lhs.cs,
                    b,
                    b_step,
                    c: buf.as_mut_ptr().cast::<f32>(),
                    c_rs: NR,
                    load: true,
                };
                micro(k, &tile);
                for (r, br) in buf.iter().enumerate().take(rows) {
                    if d.cs == 1 {
                        d.data[at(r, 0)..at(r, cols)].copy_from_slice(&br[..cols]);
                    } else {
                        for (c, &v) in br.iter().enumerate().take(cols) {
                            d.data[at(r, c)] = v;
                        }
                    }
                }
            }
        }
    }
}

/// The portable micro-kernel ([`f32::mul_add`] on arrays; the compiler vectorises it where it
/// can).
#[inline(always)]
fn micro_portable<const MR: usize, const NR: usize>(k: usize, t: &Tile<MR>) {
    let mut acc = [[0.0f32; NR]; MR];
    // SAFETY (all raw reads and writes below): `tiled` builds every `Tile` from views whose
    // extents `matmul` checked, so rows 0..k of `a`/`b` and the MR × NR tile at `c` are in
    // bounds, and `c` does not alias `a` or `b` (it is the exclusively borrowed destination
    // or a local buffer).
    #[allow(unsafe_code)]
    unsafe {
        if t.load {
            for (r, row) in acc.iter_mut().enumerate() {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = *t.c.add(r * t.c_rs + j);
                }
            }
        }
        for p in 0..k {
            let b = std::slice::from_raw_parts(t.b.add(p * t.b_step), NR);
            for (r, row) in acc.iter_mut().enumerate() {
                let x = *t.a[r].add(p * t.a_step);
                for (v, &y) in row.iter_mut().zip(b) {
                    *v = x.mul_add(y, *v);
                }
            }
        }
        for (r, row) in acc.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                *t.c.add(r * t.c_rs + j) = v;
            }
        }
    }
}

/// Hand-written x86-64 micro-kernels: the accumulator tile lives in vector registers for the
/// whole `k` loop (12 of the 16 ymm registers for AVX2, 16 of the 32 zmm for AVX-512).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86 {
    use super::Tile;
    use std::arch::x86_64::*;

    /// AVX2 + FMA, 6 × 16.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA, and `t` is valid (see [`Tile`]).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn micro_avx2_raw(k: usize, t: &Tile<6>) {
        // SAFETY: the caller guarantees the pointers (the `Tile` contract).
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); 2]; 6];
            if t.load {
                for (r, row) in acc.iter_mut().enumerate() {
                    let c = t.c.add(r * t.c_rs);
                    row[0] = _mm256_loadu_ps(c);
                    row[1] = _mm256_loadu_ps(c.add(8));
                }
            }
            let mut b = t.b;
            let mut a = t.a;
            for _ in 0..k {
                let b0 = _mm256_loadu_ps(b);
                let b1 = _mm256_loadu_ps(b.add(8));
                for (row, ar) in acc.iter_mut().zip(a.iter_mut()) {
                    let x = _mm256_broadcast_ss(&**ar);
                    row[0] = _mm256_fmadd_ps(x, b0, row[0]);
                    row[1] = _mm256_fmadd_ps(x, b1, row[1]);
                    *ar = ar.add(t.a_step);
                }
                b = b.add(t.b_step);
            }
            for (r, row) in acc.iter().enumerate() {
                let c = t.c.add(r * t.c_rs);
                _mm256_storeu_ps(c, row[0]);
                _mm256_storeu_ps(c.add(8), row[1]);
            }
        }
    }

    /// [`super::pack_t_portable`] with 8 × 8 blocks transposed in registers (8 loads of 8
    /// contiguous column values, 24 shuffles, 8 stores of 8 row values); the partial blocks at
    /// the right and bottom edges go element by element.
    ///
    /// # Safety
    /// The CPU has AVX, column `c < cols` is valid for `k` reads at `src + c·cs`, and row
    /// `p < k` of `dst` for `cols` writes at `dst + p·nr`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pack_t_avx2_raw(
        src: *const f32,
        cs: usize,
        cols: usize,
        k: usize,
        dst: *mut f32,
        nr: usize,
    ) {
        let (c8, k8) = (cols / 8 * 8, k / 8 * 8);
        // SAFETY: every address is below the bounds the caller guarantees.
        unsafe {
            for c in (0..c8).step_by(8) {
                let col = src.add(c * cs);
                for p in (0..k8).step_by(8) {
                    let r: [__m256; 8] =
                        std::array::from_fn(|i| _mm256_loadu_ps(col.add(i * cs + p)));
                    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
                    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
                    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
                    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
                    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
                    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
                    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
                    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
                    // Lane halves: element l of columns 0..4 (low) and l + 4 (high).
                    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
                    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
                    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
                    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
                    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
                    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
                    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
                    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
                    let out = dst.add(p * nr + c);
                    let rows = [
                        _mm256_permute2f128_ps::<0x20>(u0, u4),
                        _mm256_permute2f128_ps::<0x20>(u1, u5),
                        _mm256_permute2f128_ps::<0x20>(u2, u6),
                        _mm256_permute2f128_ps::<0x20>(u3, u7),
                        _mm256_permute2f128_ps::<0x31>(u0, u4),
                        _mm256_permute2f128_ps::<0x31>(u1, u5),
                        _mm256_permute2f128_ps::<0x31>(u2, u6),
                        _mm256_permute2f128_ps::<0x31>(u3, u7),
                    ];
                    for (j, v) in rows.into_iter().enumerate() {
                        _mm256_storeu_ps(out.add(j * nr), v);
                    }
                }
                for p in k8..k {
                    for i in 0..8 {
                        *dst.add(p * nr + c + i) = *col.add(i * cs + p);
                    }
                }
            }
            for c in c8..cols {
                let col = src.add(c * cs);
                for p in 0..k {
                    *dst.add(p * nr + c) = *col.add(p);
                }
            }
        }
    }

    /// Safe entry for `tiled` on the AVX2 and AVX-512 paths: [`super::pack_t_portable`]'s
    /// contract, checked, then [`pack_t_avx2_raw`].
    #[inline(always)]
    pub(super) fn pack_t_avx2(
        src: &[f32],
        cs: usize,
        cols: usize,
        k: usize,
        dst: &mut [f32],
        nr: usize,
    ) {
        if cols == 0 || k == 0 {
            return;
        }
        assert!(
            (cols - 1) * cs + k <= src.len() && (k - 1) * nr + cols <= dst.len() && cols <= nr,
            "pack_t: panel out of bounds"
        );
        // SAFETY: reached only from `matmul`'s AVX2 / AVX-512 branches (CPU support checked by
        // `force`); the bounds were just checked.
        unsafe { pack_t_avx2_raw(src.as_ptr(), cs, cols, k, dst.as_mut_ptr(), nr) }
    }

    /// Safe entry for `tiled` (only reachable from AVX2 code paths).
    #[inline(always)]
    pub(super) fn micro_avx2(k: usize, t: &Tile<6>) {
        // SAFETY: called only from `matmul`'s AVX2 branch (CPU support checked by `force`),
        // with tiles built by `tiled` from checked extents.
        unsafe { micro_avx2_raw(k, t) }
    }

    /// AVX-512F, 8 × 32.
    ///
    /// # Safety
    /// The CPU has AVX-512F, and `t` is valid (see [`Tile`]).
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn micro_avx512_raw(k: usize, t: &Tile<8>) {
        // SAFETY: the caller guarantees the pointers (the `Tile` contract).
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); 2]; 8];
            if t.load {
                for (r, row) in acc.iter_mut().enumerate() {
                    let c = t.c.add(r * t.c_rs);
                    row[0] = _mm512_loadu_ps(c);
                    row[1] = _mm512_loadu_ps(c.add(16));
                }
            }
            let mut b = t.b;
            let mut a = t.a;
            for _ in 0..k {
                let b0 = _mm512_loadu_ps(b);
                let b1 = _mm512_loadu_ps(b.add(16));
                for (row, ar) in acc.iter_mut().zip(a.iter_mut()) {
                    let x = _mm512_set1_ps(**ar);
                    row[0] = _mm512_fmadd_ps(x, b0, row[0]);
                    row[1] = _mm512_fmadd_ps(x, b1, row[1]);
                    *ar = ar.add(t.a_step);
                }
                b = b.add(t.b_step);
            }
            for (r, row) in acc.iter().enumerate() {
                let c = t.c.add(r * t.c_rs);
                _mm512_storeu_ps(c, row[0]);
                _mm512_storeu_ps(c.add(16), row[1]);
            }
        }
    }

    /// Safe entry for `tiled` (only reachable from AVX-512 code paths).
    #[inline(always)]
    pub(super) fn micro_avx512(k: usize, t: &Tile<8>) {
        // SAFETY: called only from `matmul`'s AVX-512 branch (CPU support checked by
        // `force`), with tiles built by `tiled` from checked extents.
        unsafe { micro_avx512_raw(k, t) }
    }
}

// ---------------------------------------------------------------------------------------------
// Row-sparse first layer

/// Row-sparse first layer: `out[r] ← fma(val_j, w0[idx_j], out[r])` over row r's nonzeros
/// `start[r]..start[r+1]` in increasing column order (rows of `w0` and `out` have width `n`):
/// bit-identical to the dense product that includes the zeros.
#[inline(always)]
fn sparse_fwd_body(start: &[u32], idx: &[u32], val: &[f32], w0: &[f32], n: usize, out: &mut [f32]) {
    for r in 0..start.len() - 1 {
        let o = &mut out[r * n..(r + 1) * n];
        for j in start[r] as usize..start[r + 1] as usize {
            let (i, x) = (idx[j] as usize, val[j]);
            let w = &w0[i * n..(i + 1) * n];
            o.iter_mut()
                .zip(w)
                .for_each(|(o, &w)| *o = x.mul_add(w, *o));
        }
    }
}

/// Row-sparse weight gradient `dw0[idx_j] ← fma(val_j, dz[r], dw0[idx_j])`, rows in order:
/// bit-identical to `Xᵀ·dZ` including the zeros.
#[inline(always)]
fn sparse_bwd_body(start: &[u32], idx: &[u32], val: &[f32], dz: &[f32], n: usize, dw0: &mut [f32]) {
    for r in 0..start.len() - 1 {
        let g = &dz[r * n..(r + 1) * n];
        for j in start[r] as usize..start[r + 1] as usize {
            let (i, x) = (idx[j] as usize, val[j]);
            let d = &mut dw0[i * n..(i + 1) * n];
            d.iter_mut()
                .zip(g)
                .for_each(|(d, &g)| *d = x.mul_add(g, *d));
        }
    }
}

elementwise!(
    /// Row-sparse first layer: `out[r] ← fma(val_j, w0[idx_j], out[r])` over row r's nonzeros
    /// `start[r]..start[r+1]` in increasing column order (rows of `w0` and `out` have width
    /// `n`): bit-identical to the dense product that includes the zeros.
    pub fn sparse_fwd(
        start: &[u32],
        idx: &[u32],
        val: &[f32],
        w0: &[f32],
        n: usize,
        out: &mut [f32],
    ) = sparse_fwd_body
);
elementwise!(
    /// Row-sparse weight gradient `dw0[idx_j] ← fma(val_j, dz[r], dw0[idx_j])`, rows in order:
    /// bit-identical to `Xᵀ·dZ` including the zeros.
    pub fn sparse_bwd(
        start: &[u32],
        idx: &[u32],
        val: &[f32],
        dz: &[f32],
        n: usize,
        dw0: &mut [f32],
    ) = sparse_bwd_body
);

// ---------------------------------------------------------------------------------------------
// Elementwise

/// Puts the calling thread's SSE unit into flush-to-zero / denormals-are-zero mode (x86-64;
/// a no-op elsewhere).
///
/// Once a policy becomes nearly deterministic its gradients, and with them Adam's moments,
/// drift into the subnormal range (below 1.2e-38), where every multiply costs ~100 cycles: a
/// 100k-transition IPPO run slowed from 0.8 s to 3.5 s per update, 40 % of it in Adam. Values
/// that small are numerically irrelevant here, so every learner entry point (rollout forward
/// passes, agent updates, EOI training) calls this first; it is idempotent and cheap, and being
/// set on every thread that computes keeps results independent of the schedule.
pub fn flush_denormals() {
    #[cfg(target_arch = "x86_64")]
    {
        // FTZ (bit 15) and DAZ (bit 6).
        const FTZ_DAZ: u32 = 0x8040;
        let mut csr: u32 = 0;
        // SAFETY: `stmxcsr` / `ldmxcsr` read / write the 4-byte MXCSR through a valid pointer to
        // a local; only the denormal-handling bits change.
        #[allow(unsafe_code)]
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
            if csr & FTZ_DAZ != FTZ_DAZ {
                let new = csr | FTZ_DAZ;
                std::arch::asm!("ldmxcsr [{}]", in(reg) &new, options(nostack, readonly, preserves_flags));
            }
        }
    }
}

/// `tanh` by the rational approximation used by Eigen / XLA (odd degree-13 numerator, even
/// degree-6 denominator, input clamped to ±7.9053); absolute error below 4e-7 on f32 and
/// branch-free so the loops vectorise.
#[inline]
pub fn tanh_approx(x: f32) -> f32 {
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_7e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let p = ((((((A13 * x2 + A11) * x2 + A9) * x2 + A7) * x2 + A5) * x2 + A3) * x2 + A1) * x;
    let q = ((B6 * x2 + B4) * x2 + B2) * x2 + B0;
    p / q
}

#[inline(always)]
fn tanh_body(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = tanh_approx(*x));
}

#[inline(always)]
fn tanh_back_body(g: &mut [f32], a: &[f32]) {
    g.iter_mut().zip(a).for_each(|(g, &a)| *g *= 1.0 - a * a);
}

elementwise!(
    /// `v ← tanh(v)` ([`tanh_approx`]).
    pub fn tanh_inplace(v: &mut [f32]) = tanh_body
);
elementwise!(
    /// `g ← g ⊙ (1 − a²)`.
    pub fn tanh_back(g: &mut [f32], a: &[f32]) = tanh_back_body
);

/// Adam moments and parameter step; `k = [β₁, β₂, eps, step size, √(1 − β₂ᵗ)]`.
#[inline(always)]
fn adam_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: [f32; 5]) {
    let [b1, b2, eps, step, bc2_sqrt] = k;
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= step * *m / (v.sqrt() / bc2_sqrt + eps);
    }
}

/// [`adam_body`] on the gradient `g + 2·l2·p` (L2 penalty on these parameters, fused).
#[inline(always)]
fn adam_l2_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: [f32; 6]) {
    let [b1, b2, eps, step, bc2_sqrt, l2] = k;
    let two_l2 = 2.0 * l2;
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = g + two_l2 * *p;
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= step * *m / (v.sqrt() / bc2_sqrt + eps);
    }
}

/// `acc + Σ x²` in f64, element by element in order (each square is exact in f64).
#[inline(always)]
fn sum_sq_from(x: &[f32], acc: f64) -> f64 {
    x.iter().fold(acc, |a, &x| a + f64::from(x) * f64::from(x))
}

/// [`adam_l2_body`] with an independent job woven in: the in-order f64 sum of squares of
/// `side`, continuing `acc`. The sum is a chain of dependent additions that alone runs at
/// the adder's latency; cut into short pieces between blocks of the (memory-bound) Adam step,
/// it runs in the step's shadow. Neither result depends on the other or on the cut.
#[inline(always)]
fn adam_l2_sum_sq_body(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    k: [f32; 6],
    side: &[f32],
    acc: &mut f64,
) {
    const BLOCK: usize = 64;
    let n = p.len();
    assert!(g.len() == n && m.len() == n && v.len() == n, "adam slices");
    let blocks = n.div_ceil(BLOCK).max(1);
    let mut sides = side.chunks(side.len().div_ceil(blocks).max(1));
    let mut s = *acc;
    let parts = p
        .chunks_mut(BLOCK)
        .zip(g.chunks(BLOCK))
        .zip(m.chunks_mut(BLOCK))
        .zip(v.chunks_mut(BLOCK));
    for (((p, g), m), v) in parts {
        adam_l2_body(p, g, m, v, k);
        if let Some(x) = sides.next() {
            s = sum_sq_from(x, s);
        }
    }
    for x in sides {
        s = sum_sq_from(x, s);
    }
    *acc = s;
}

elementwise!(
    /// One Adam step over flat slices: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
    /// `p ← p − step·m / (√v / √(1−β₂ᵗ) + eps)` with `k = [β₁, β₂, eps, step, √(1−β₂ᵗ)]`.
    pub fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: [f32; 5]) = adam_body
);
elementwise!(
    /// [`adam`] on the gradient `g + 2·l2·p` (an L2 penalty on these parameters, fused);
    /// `k = [β₁, β₂, eps, step, √(1−β₂ᵗ), l2]`.
    pub fn adam_l2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: [f32; 6]) =
        adam_l2_body
);
elementwise!(
    /// [`adam_l2`], and `acc ← acc + Σ side²` (f64, in index order: the same sum as a plain
    /// loop over `side`) computed in the shadow of the step; `side` is any other slice, e.g.
    /// another network's gradient whose global norm is wanted.
    ///
    /// Panics if `p`, `g`, `m` and `v` differ in length.
    pub fn adam_l2_sum_sq(
        p: &mut [f32],
        g: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        k: [f32; 6],
        side: &[f32],
        acc: &mut f64,
    ) = adam_l2_sum_sq_body
);

#[cfg(test)]
mod tests {
    use super::*;

    /// The product by the definition: one fused chain per element, in order.
    fn reference(
        m: usize,
        n: usize,
        k: usize,
        init: &[f32],
        lhs: View<'_>,
        rhs: View<'_>,
    ) -> Vec<f32> {
        let mut out = init.to_vec();
        for i in 0..m {
            for j in 0..n {
                let mut acc = out[i * n + j];
                for p in 0..k {
                    acc = lhs.at(i, p).mul_add(rhs.at(p, j), acc);
                }
                out[i * n + j] = acc;
            }
        }
        out
    }

    fn data(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| ((((i + seed) * 7919) % 97) as f32 - 48.0) / 17.0 + 1e-3 * (i % 13) as f32)
            .collect()
    }

    /// Every supported set computes exactly the reference chains, for every orientation,
    /// transposition and edge shape (bits compared, not tolerances).
    #[test]
    fn every_set_matches_the_defined_chain_bit_for_bit() {
        let shapes = [
            (1, 1, 1),
            (64, 1, 150),
            (150, 1, 64),
            (64, 150, 150),
            (7, 33, 5),
            (13, 17, 316),
            (150, 150, 64),
            (3, 600, 20),
        ];
        let before = active();
        for set in KernelSet::all_supported() {
            force(set).unwrap();
            for &(m, n, k) in &shapes {
                for (lt, rt) in [(false, false), (true, false), (false, true), (true, true)] {
                    let a = data(m * k, 1);
                    let b = data(k * n, 2);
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
                    let init = data(m * n, 3);
                    for accumulate in [false, true] {
                        let start = if accumulate {
                            init.clone()
                        } else {
                            vec![0.0; m * n]
                        };
                        let want = reference(m, n, k, &start, lhs, rhs);
                        let mut got = init.clone();
                        matmul(m, n, k, &mut got, n, accumulate, lhs, rhs);
                        let same = want
                            .iter()
                            .zip(&got)
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(same, "{set:?} {m}x{n}x{k} lt {lt} rt {rt} acc {accumulate}");
                    }
                }
            }
        }
        force(before).unwrap();
    }

    /// The vectorised transposing pack moves exactly the values of the scalar one, for
    /// every partial block at the right and bottom edges.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn vector_pack_equals_scalar_pack() {
        if !KernelSet::Avx2.supported() {
            return;
        }
        for nr in [8, 16, 32] {
            for cols in 1..=nr {
                for k in [1, 7, 8, 9, 17, 64] {
                    let cs = k + 3;
                    let src = data(cols * cs, 8);
                    let mut want = vec![-1.0; k * nr];
                    let mut got = want.clone();
                    pack_t_portable(&src, cs, cols, k, &mut want, nr);
                    x86::pack_t_avx2(&src, cs, cols, k, &mut got, nr);
                    assert_eq!(want, got, "nr {nr} cols {cols} k {k}");
                }
            }
        }
    }

    /// The sparse first layer equals the dense product (which multiplies the zeros too).
    #[test]
    fn sparse_layer_equals_dense_product() {
        let before = active();
        // Widths with and without full register blocks (64, then 8, then single columns).
        for set in KernelSet::all_supported() {
            force(set).unwrap();
            for n in [37, 150, 613] {
                sparse_matches_dense(9, 40, n, set);
            }
        }
        force(before).unwrap();
    }

    fn sparse_matches_dense(b: usize, d: usize, n: usize, set: KernelSet) {
        let x: Vec<f32> = data(b * d, 4)
            .into_iter()
            .enumerate()
            .map(|(i, v)| if i % 6 == 1 { v } else { 0.0 })
            .collect();
        let w = data(d * n, 5);
        let (mut start, mut idx, mut val) = (vec![0u32], vec![], vec![]);
        for row in x.chunks_exact(d) {
            for (i, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    idx.push(i as u32);
                    val.push(v);
                }
            }
            start.push(idx.len() as u32);
        }
        let bias = data(b * n, 6);
        let mut dense = bias.clone();
        matmul(
            b,
            n,
            d,
            &mut dense,
            n,
            true,
            View::rows(&x, d),
            View::rows(&w, n),
        );
        let mut sparse = bias;
        sparse_fwd(&start, &idx, &val, &w, n, &mut sparse);
        assert_eq!(dense, sparse, "{set:?} forward, n = {n}");
        let dz = data(b * n, 7);
        let mut gd = vec![0.0; d * n];
        matmul(
            d,
            n,
            b,
            &mut gd,
            n,
            false,
            View::transposed(&x, d),
            View::rows(&dz, n),
        );
        let mut gs = vec![0.0; d * n];
        sparse_bwd(&start, &idx, &val, &dz, n, &mut gs);
        assert_eq!(gd, gs, "{set:?} weight gradient, n = {n}");
    }

    /// The Adam step with a sum of squares woven in is the plain step and the plain in-order
    /// f64 sum, on every kernel set, for sides shorter and longer than the step.
    #[test]
    fn adam_with_a_sum_of_squares_equals_the_separate_passes() {
        let before = active();
        let k = [0.9, 0.999, 1e-8, 1e-3, 0.3, 1e-3];
        for set in KernelSet::all_supported() {
            force(set).unwrap();
            for (n, side_len) in [(0, 5), (1000, 0), (1000, 77), (200, 3000), (64, 64)] {
                let side = data(side_len, 9);
                let want_sum = side.iter().fold(0.5, |a, &x| a + x as f64 * x as f64);
                let (mut p1, g, mut m1) = (data(n, 1), data(n, 2), data(n, 3));
                let mut v1: Vec<f32> = data(n, 4).iter().map(|x| x * x).collect();
                let (mut p2, mut m2, mut v2) = (p1.clone(), m1.clone(), v1.clone());
                adam_l2(&mut p1, &g, &mut m1, &mut v1, k);
                let mut sum = 0.5;
                adam_l2_sum_sq(&mut p2, &g, &mut m2, &mut v2, k, &side, &mut sum);
                assert_eq!(sum.to_bits(), want_sum.to_bits(), "{set:?} {n} {side_len}");
                assert_eq!((p1, m1, v1), (p2, m2, v2), "{set:?} {n} {side_len}");
            }
        }
        force(before).unwrap();
    }

    #[test]
    fn names_parse_and_unsupported_sets_are_refused() {
        for s in KernelSet::ALL {
            assert_eq!(KernelSet::parse(s.name()).unwrap(), s);
        }
        assert_eq!(KernelSet::parse("auto").unwrap(), KernelSet::best());
        assert!(matches!(
            KernelSet::parse("sse9"),
            Err(KernelError::Unknown(_))
        ));
        assert!(KernelSet::Portable.supported());
        for s in KernelSet::ALL {
            if !s.supported() {
                assert!(matches!(force(s), Err(KernelError::Unsupported(..))));
            }
        }
    }

    #[test]
    fn tanh_approx_is_accurate() {
        let mut worst = 0.0f64;
        for i in -20000..=20000 {
            let x = i as f32 * 1e-3;
            let e = (tanh_approx(x) as f64 - (x as f64).tanh()).abs();
            worst = worst.max(e);
        }
        assert!(worst < 4e-7, "worst {worst}");
        assert_eq!(tanh_approx(0.0), 0.0);
        assert!((tanh_approx(50.0) - 1.0).abs() < 1e-6);
    }
}
