//! The learners' networks: fused, hand-differentiated MLPs. A *bank* is `C` networks of `L`
//! hidden layers (1 ≤ L ≤ 4, the trunk depths a policy blob can hold) that read the same input:
//! one wide first layer (`d → C·h`), then per network `L − 1` hidden layers (`h → h`) and a
//! head (`h → out`). The learners use `L = 2` (docs/algorithms.md §3.1).
//!
//! Autodiff (the dfdx networks of the test-only gradient oracle) records a tape and allocates per
//! op; at the sizes of docs/algorithms.md (batch 64, obs 316, width 150) that bookkeeping costs
//! more than the matmuls. The bank keeps every parameter in one flat `Vec<f32>`, runs the matmuls
//! through the CPU-independent kernels of [`kernels`] into reusable scratch buffers, and
//! computes the backward pass by hand. It is used for all learner networks:
//!
//! * the critics of one agent (`C` = 1, 3 or 4, `out = 1`): one forward and one backward for
//!   V, V_uav / V_nei, V_car and V_global together (they all read the same input);
//! * the UAV actor (`C = 1`, `out = 4`: α-head outputs then β-head outputs), the UGV actor
//!   (`out` = number of actions) and the EOI classifier (ReLU, `out = K`).
//!
//! The losses that drive these (PPO surrogate, Beta / categorical terms, MSE, EOI) are in
//! [`losses`](super::losses), the optimiser in [`optim`](super::optim); tests there and here
//! check every output and gradient against the dfdx autodiff of the gradient oracle. A network
//! leaves the learner as [`LayerExport`]s ([`MlpBank::export_layers`]), the layer description
//! the policy blob is built from (`crate::export`).
//!
//! # Parameter layout (flat, in this order)
//! | block | shape | meaning |
//! |---|---|---|
//! | `w0` | `[d][C·h]` | first layer, input-major: column `c·h + j` is hidden unit j of network c |
//! | `b0` | `[C·h]` | |
//! | `w_l`, l = 1 … L−1 | `C × [h][h]` | later hidden layers, `[in][out]` |
//! | `b_l` | `C × [h]` | (`w_1, b_1, w_2, b_2, …`) |
//! | `w_head` | `C × [h][out]` | heads, `[in][out]` |
//! | `b_head` | `C × [out]` | |
//!
//! The serialised form (checkpoints, policy files) is the fields of [`MlpBank`]; L is not stored
//! but follows from the parameter count ([`MlpBank::depth`]), so the files of two-layer banks
//! read the same as before banks had a depth.
//!
//! Initialisation is PyTorch's `nn.Linear` default (U(−1/√fan_in, 1/√fan_in) for weights and
//! biases), block by block in layout order from one seeded stream. Network c of a two-layer bank
//! is exactly the function of the oracle's dfdx `HeadNet` with the same weights (the tests load
//! dfdx networks into a bank to check this).
//!
//! # Shapes
//! Batches are row-major `[B][features]`. Outputs and output gradients are network-major
//! `[C][B][out]`.

use std::ops::Range;

use agsc_core::blob::MAX_TRUNK_LAYERS;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

use super::kernels::{self, sparse_bwd, sparse_fwd, tanh_back, tanh_inplace, View};
#[cfg(test)]
use super::oracle::nets::{HeadNet, Network, UavActor};
#[cfg(test)]
use super::{check_len, LearnError};

/// Activation after a layer, as the policy blob records it (`Identity` on output heads: softplus
/// and softmax belong to the distribution code).
pub use agsc_core::blob::Activation;

/// Hidden-layer nonlinearity of a bank.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Hidden {
    /// `tanh` (actors and critics).
    Tanh,
    /// `max(0, x)` (EOI classifier).
    Relu,
}

/// `C` MLPs `d → h → … → h → out` sharing their input; see the module docs for the layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpBank {
    /// Number of networks C.
    pub c: usize,
    /// Input width d.
    pub d: usize,
    /// Hidden width h.
    pub h: usize,
    /// Head width.
    pub out: usize,
    /// Hidden nonlinearity.
    pub hidden: Hidden,
    /// All parameters, flat (module docs).
    pub params: Vec<f32>,
}

/// Offsets of the parameter blocks in the flat vector.
#[derive(Debug, Clone, Copy)]
struct Offsets {
    /// Hidden layers L.
    depth: usize,
    /// Start of `b0`.
    b0: usize,
    /// Start of `w_1`.
    mid: usize,
    /// Values of one later hidden layer's weights (all networks), `C·h·h`.
    mid_w: usize,
    /// Values of one later hidden layer (all networks), `C·h·h + C·h`.
    mid_len: usize,
    /// Start of `w_head`.
    head_w: usize,
    /// Start of `b_head`.
    head_b: usize,
    /// Number of parameters.
    end: usize,
}

impl Offsets {
    /// Start of `w_l`, later hidden layer `l` (1 ≤ l < L); its `b_l` follows at `+ mid_w`.
    fn w(&self, l: usize) -> usize {
        self.mid + (l - 1) * self.mid_len
    }
}

/// Reusable forward / backward buffers for batches of up to a given size.
#[derive(Debug, Clone, Default)]
pub struct BankScratch {
    /// First hidden activations `[B][C·h]`.
    pub a0: Vec<f32>,
    /// Later hidden activations `[L−1][C][B][h]` (layer 1 first).
    pub a: Vec<f32>,
    /// Outputs `[C][B][out]`.
    pub y: Vec<f32>,
    dz: Vec<f32>,
    da: Vec<f32>,
    da0: Vec<f32>,
    batch: usize,
    /// The input index of [`MlpBank::forward`] / [`MlpBank::backward`] (the `_indexed` forms
    /// take the caller's instead).
    index: NzIndex,
}

/// The nonzero index of one batch `[B][d]`: per row, the columns and values of its nonzeros
/// in increasing column order, the form the row-sparse first layer reads. Built once per
/// batch and shared by every bank that reads the same input
/// ([`MlpBank::forward_indexed`]: the actor and the critic bank of a minibatch, or the actor
/// before and after an update).
#[derive(Debug, Clone, Default)]
pub struct NzIndex {
    rows: usize,
    width: usize,
    sparse: bool,
    /// Number of nonzeros (`idx` and `val` may be longer: they keep their largest length).
    nnz: usize,
    start: Vec<u32>,
    idx: Vec<u32>,
    val: Vec<f32>,
}

impl NzIndex {
    /// Indexes the batch `x` of `b` rows of width `d`. The batch goes through the row-sparse
    /// first layer if its fraction of nonzeros is below [`SPARSE_MAX_DENSITY`].
    ///
    /// Panics if `x` does not hold `b·d` values.
    pub fn build(&mut self, x: &[f32], b: usize, d: usize) {
        assert_eq!(x.len(), b * d, "indexed batch");
        self.rows = b;
        self.width = d;
        if self.idx.len() < x.len() {
            self.idx.resize(x.len(), 0);
            self.val.resize(x.len(), 0.0);
        }
        self.start.clear();
        self.start.push(0);
        let (idx, val) = (&mut self.idx[..], &mut self.val[..]);
        let mut n = 0;
        // One pass: a bit mask of the nonzeros of 16 columns at a time (the observations are
        // mostly runs of zeros), then one push per set bit.
        const LANES: usize = 16;
        for row in x.chunks_exact(d.max(1)) {
            let blocks = row.chunks_exact(LANES);
            let tail = blocks.remainder();
            for (c, block) in blocks.enumerate() {
                let mut mask = block
                    .iter()
                    .enumerate()
                    .fold(0u32, |m, (k, &v)| m | u32::from(v != 0.0) << k);
                while mask != 0 {
                    let k = mask.trailing_zeros() as usize;
                    (idx[n], val[n]) = ((c * LANES + k) as u32, block[k]);
                    n += 1;
                    mask &= mask - 1;
                }
            }
            let base = row.len() - tail.len();
            for (k, &v) in tail.iter().enumerate() {
                if v != 0.0 {
                    (idx[n], val[n]) = ((base + k) as u32, v);
                    n += 1;
                }
            }
            self.start.push(n as u32);
        }
        self.nnz = n;
        self.sparse = (n as f64) < SPARSE_MAX_DENSITY * (b * d) as f64;
    }

    /// The index of the batch made of rows `rows` of the batch `all` indexes (a minibatch of
    /// a rollout buffer indexed once): the same index [`Self::build`] makes of the gathered
    /// rows, by copying each row's nonzeros instead of scanning its columns.
    ///
    /// Panics if a row is out of range.
    pub fn gather(&mut self, all: &NzIndex, rows: &[u32]) {
        self.rows = rows.len();
        self.width = all.width;
        self.idx.clear();
        self.val.clear();
        self.start.clear();
        self.start.push(0);
        for &r in rows {
            let r = r as usize;
            let span = all.start[r] as usize..all.start[r + 1] as usize;
            self.idx.extend_from_slice(&all.idx[span.clone()]);
            self.val.extend_from_slice(&all.val[span]);
            self.start.push(self.idx.len() as u32);
        }
        self.nnz = self.idx.len();
        self.sparse = (self.nnz as f64) < SPARSE_MAX_DENSITY * (self.rows * self.width) as f64;
    }

    /// Whether the batch is sparse enough for the row-sparse first layer.
    pub fn is_sparse(&self) -> bool {
        self.sparse
    }

    /// `(start, idx, val)` of the row-sparse kernels.
    fn parts(&self) -> (&[u32], &[u32], &[f32]) {
        (&self.start, &self.idx[..self.nnz], &self.val[..self.nnz])
    }
}

/// `dst[m×n] (+)= lhs[m×k]·rhs[k×n]` on strided views (row stride, column stride), by the
/// CPU-independent [`kernels::matmul`].
#[allow(clippy::too_many_arguments)]
fn mm(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: &[f32],
    rhs_rs: usize,
    rhs_cs: usize,
) {
    let lhs = View {
        data: lhs,
        rs: lhs_rs,
        cs: lhs_cs,
    };
    let rhs = View {
        data: rhs,
        rs: rhs_rs,
        cs: rhs_cs,
    };
    kernels::matmul(m, n, k, dst, dst_rs, accumulate, lhs, rhs);
}

pub use agsc_kernels::flush_denormals;

/// One layer's values for export to the embedded runtime.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerExport {
    /// Stable layer name (e.g. `"trunk.0"`, `"alpha"`).
    pub name: &'static str,
    /// Input width.
    pub inp: usize,
    /// Output width.
    pub out: usize,
    /// Activation that follows the layer.
    pub activation: Activation,
    /// Weights, row-major `[out][in]` (`out·inp` values).
    pub weight: Vec<f32>,
    /// Bias, `[out]`.
    pub bias: Vec<f32>,
}

/// Inputs whose fraction of nonzeros is below this go through the row-sparse first layer
/// (observations zero every entity outside the observation range: ≈ 7 % nonzero on Purdue,
/// ≈ 23 % on NCSU); denser batches use the dense product (both give the same bits).
pub const SPARSE_MAX_DENSITY: f64 = 0.3;

fn activate(v: &mut [f32], hidden: Hidden) {
    match hidden {
        Hidden::Tanh => tanh_inplace(v),
        Hidden::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
    }
}

/// `g ← g ⊙ act'(a)` from the activation values `a`.
fn activate_back(g: &mut [f32], a: &[f32], hidden: Hidden) {
    match hidden {
        Hidden::Tanh => tanh_back(g, a),
        Hidden::Relu => g
            .iter_mut()
            .zip(a)
            .for_each(|(g, &a)| *g = if a > 0.0 { *g } else { 0.0 }),
    }
}

fn fill_rows(dst: &mut [f32], rows: usize, bias: &[f32]) {
    let n = bias.len();
    for r in 0..rows {
        dst[r * n..(r + 1) * n].copy_from_slice(bias);
    }
}

/// `out[j] = Σ_r m[r][j]` (column sums of a row-major `[rows][n]` block).
fn col_sums(m: &[f32], rows: usize, n: usize, out: &mut [f32]) {
    out.fill(0.0);
    for r in 0..rows {
        out.iter_mut()
            .zip(&m[r * n..(r + 1) * n])
            .for_each(|(o, &v)| *o += v);
    }
}

/// The activations network `k`'s head reads, with their row stride: the last hidden layer of a
/// forward pass (`a0` and `a` of [`BankScratch`], `dims = [C, B, h]`).
fn last_hidden<'s>(
    a0: &'s [f32],
    a: &'s [f32],
    depth: usize,
    dims: [usize; 3],
    k: usize,
) -> (&'s [f32], usize) {
    let [c, b, h] = dims;
    if depth == 1 {
        (&a0[k * h..], c * h)
    } else {
        let start = (depth - 2) * c * b * h + k * b * h;
        (&a[start..start + b * h], h)
    }
}

/// Names of the exported trunk layers, by position.
const TRUNK_NAMES: [&str; MAX_TRUNK_LAYERS] = ["trunk.0", "trunk.1", "trunk.2", "trunk.3"];

impl MlpBank {
    /// A two-hidden-layer bank (the learners' networks, docs/algorithms.md §3.1) initialised
    /// like PyTorch's `nn.Linear` from `seed` (deterministic); [`Self::with_depth`] with
    /// `depth = 2`.
    pub fn new(c: usize, d: usize, h: usize, out: usize, hidden: Hidden, seed: u64) -> Self {
        Self::with_depth(c, d, h, 2, out, hidden, seed)
    }

    /// A bank of `depth` hidden layers initialised like PyTorch's `nn.Linear` from `seed`
    /// (deterministic): every block in layout order, weights and biases U(−1/√fan_in,
    /// 1/√fan_in), from one ChaCha8 stream.
    ///
    /// Panics unless `1 ≤ depth ≤ 4` (the trunk depths of a policy blob) and `h ≥ 1`.
    pub fn with_depth(
        c: usize,
        d: usize,
        h: usize,
        depth: usize,
        out: usize,
        hidden: Hidden,
        seed: u64,
    ) -> Self {
        assert!(
            (1..=MAX_TRUNK_LAYERS).contains(&depth),
            "a bank has 1 to {MAX_TRUNK_LAYERS} hidden layers, not {depth}"
        );
        assert!(h >= 1, "hidden width 0");
        let mut bank = Self {
            c,
            d,
            h,
            out,
            hidden,
            params: Vec::new(),
        };
        let o = bank.layout(depth);
        bank.params = vec![0.0; o.end];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut fill = |range: Range<usize>, fan_in: usize, p: &mut [f32]| {
            let bound = 1.0 / (fan_in as f32).sqrt();
            let u = Uniform::new_inclusive(-bound, bound);
            p[range].iter_mut().for_each(|x| *x = u.sample(&mut rng));
        };
        let p = &mut bank.params;
        fill(0..o.b0, d, p);
        fill(o.b0..o.mid, d, p);
        for l in 1..depth {
            let w = o.w(l);
            fill(w..w + o.mid_w, h, p);
            fill(w + o.mid_w..w + o.mid_len, h, p);
        }
        fill(o.head_w..o.head_b, h, p);
        fill(o.head_b..o.end, h, p);
        bank
    }

    /// The block offsets of a bank of this shape with `depth` hidden layers.
    fn layout(&self, depth: usize) -> Offsets {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let b0 = d * c * h;
        let mid = b0 + c * h;
        let mid_w = c * h * h;
        let mid_len = mid_w + c * h;
        let head_w = mid + (depth - 1) * mid_len;
        let head_b = head_w + c * h * out;
        Offsets {
            depth,
            b0,
            mid,
            mid_w,
            mid_len,
            head_w,
            head_b,
            end: head_b + c * out,
        }
    }

    fn offsets(&self) -> Offsets {
        self.layout(self.depth())
    }

    /// Number of hidden layers L, from the parameter count (the module docs' layout; the count
    /// of a bank with L hidden layers is `C·h·(d + 1) + (L − 1)·C·h·(h + 1) + C·out·(h + 1)`).
    pub fn depth(&self) -> usize {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let fixed = c * h * (d + 1) + c * out * (h + 1);
        let per_layer = (c * h * (h + 1)).max(1);
        1 + self.params.len().saturating_sub(fixed) / per_layer
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Index ranges of the weight matrices, first layer to head (the blocks an L2 penalty
    /// applies to; biases are excluded).
    pub fn weight_ranges(&self) -> Vec<Range<usize>> {
        let o = self.offsets();
        std::iter::once(0..o.b0)
            .chain((1..o.depth).map(|l| o.w(l)..o.w(l) + o.mid_w))
            .chain(std::iter::once(o.head_w..o.head_b))
            .collect()
    }

    /// Forward pass for a batch of `b` rows; fills `s.a0`, `s.a` and `s.y` (`[C][B][out]`).
    /// Indexes the nonzeros of `x` into `s` ([`Self::forward_indexed`] with an index of its
    /// own).
    ///
    /// # Shapes
    /// `x`: `[b][d]`.
    ///
    /// Panics if `x` does not hold `b·d` values.
    pub fn forward(&self, x: &[f32], b: usize, s: &mut BankScratch) {
        let mut ix = std::mem::take(&mut s.index);
        ix.build(x, b, self.d);
        self.forward_indexed(x, b, &ix, s);
        s.index = ix;
    }

    /// [`Self::forward`] with the nonzero index `ix` of `x` built by the caller
    /// ([`NzIndex::build`]); pair it with [`Self::backward_indexed`] on the same index.
    ///
    /// Panics if `x` does not hold `b·d` values or `ix` indexes another shape.
    pub fn forward_indexed(&self, x: &[f32], b: usize, ix: &NzIndex, s: &mut BankScratch) {
        assert_eq!(x.len(), b * self.d, "bank input");
        assert_eq!((ix.rows, ix.width), (b, self.d), "bank input index");
        flush_denormals();
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let ch = c * h;
        let o = self.offsets();
        let layer = c * b * h;
        let p = &self.params;
        s.batch = b;
        s.a0.resize(b * ch, 0.0);
        s.a.resize((o.depth - 1) * layer, 0.0);
        s.y.resize(c * b * out, 0.0);
        fill_rows(&mut s.a0, b, &p[o.b0..o.mid]);
        if ix.sparse {
            let (start, idx, val) = ix.parts();
            sparse_fwd(start, idx, val, &p[..o.b0], ch, &mut s.a0);
        } else {
            mm(b, ch, d, &mut s.a0, ch, true, x, d, 1, &p[..o.b0], ch, 1);
        }
        activate(&mut s.a0, self.hidden);
        for k in 0..c {
            for l in 1..o.depth {
                // Layer l of network k reads layer l − 1: a0's column block k, or a block of a.
                let (prev, cur) = s.a.split_at_mut((l - 1) * layer);
                let (inp, inp_rs): (&[f32], usize) = if l == 1 {
                    (&s.a0[k * h..], ch)
                } else {
                    let start = (l - 2) * layer + k * b * h;
                    (&prev[start..start + b * h], h)
                };
                let a = &mut cur[k * b * h..(k + 1) * b * h];
                let (w, bias) = (o.w(l) + k * h * h, o.w(l) + o.mid_w + k * h);
                fill_rows(a, b, &p[bias..bias + h]);
                mm(b, h, h, a, h, true, inp, inp_rs, 1, &p[w..w + h * h], h, 1);
                activate(a, self.hidden);
            }
            let (last, last_rs) = last_hidden(&s.a0, &s.a, o.depth, [c, b, h], k);
            let y = &mut s.y[k * b * out..(k + 1) * b * out];
            fill_rows(y, b, &p[o.head_b + k * out..o.head_b + (k + 1) * out]);
            let w = &p[o.head_w + k * h * out..o.head_w + (k + 1) * h * out];
            mm(b, out, h, y, out, true, last, last_rs, 1, w, out, 1);
        }
    }

    /// Backward pass after [`Self::forward`] on the same `x`: writes the gradient of
    /// `Σ dy ⊙ y` w.r.t. every parameter into `grad` (overwritten).
    ///
    /// # Shapes
    /// `x`: `[B][d]` as in the forward pass, `dy`: `[C][B][out]`, `grad`: `[num_params]`.
    ///
    /// Panics on a length mismatch.
    pub fn backward(&self, x: &[f32], dy: &[f32], s: &mut BankScratch, grad: &mut [f32]) {
        let ix = std::mem::take(&mut s.index);
        self.backward_indexed(x, dy, &ix, s, grad);
        s.index = ix;
    }

    /// [`Self::backward`] after [`Self::forward_indexed`] with the same `x` and index `ix`.
    ///
    /// Panics on a length mismatch.
    pub fn backward_indexed(
        &self,
        x: &[f32],
        dy: &[f32],
        ix: &NzIndex,
        s: &mut BankScratch,
        grad: &mut [f32],
    ) {
        let b = s.batch;
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let ch = c * h;
        assert_eq!(x.len(), b * d, "bank input");
        assert_eq!(dy.len(), c * b * out, "bank output gradient");
        assert_eq!(grad.len(), self.params.len(), "bank gradient");
        assert_eq!((ix.rows, ix.width), (b, d), "bank input index");
        let o = self.offsets();
        let layer = c * b * h;
        let p = &self.params;
        s.dz.resize(b * h, 0.0);
        s.da.resize(b * h, 0.0);
        s.da0.resize(b * ch, 0.0);
        for k in 0..c {
            let dyk = &dy[k * b * out..(k + 1) * b * out];
            // Head: dW = Aᵀ·dY, db = Σ_b dY of the last hidden activations A.
            let (last, last_rs) = last_hidden(&s.a0, &s.a, o.depth, [c, b, h], k);
            let gw = &mut grad[o.head_w + k * h * out..o.head_w + (k + 1) * h * out];
            mm(h, out, b, gw, out, false, last, 1, last_rs, dyk, out, 1);
            let gb = &mut grad[o.head_b + k * out..o.head_b + (k + 1) * out];
            col_sums(dyk, b, out, gb);
            // dA = dY·Wᵀ: into a0's gradient (one hidden layer) or the last layer's.
            let w = &p[o.head_w + k * h * out..o.head_w + (k + 1) * h * out];
            if o.depth == 1 {
                mm(
                    b,
                    h,
                    out,
                    &mut s.da0[k * h..],
                    ch,
                    false,
                    dyk,
                    out,
                    1,
                    w,
                    1,
                    out,
                );
                continue;
            }
            mm(b, h, out, &mut s.dz, h, false, dyk, out, 1, w, 1, out);
            for l in (1..o.depth).rev() {
                // dZ_l = dA_l ⊙ act'; dW_l = A_{l−1}ᵀ·dZ_l, db_l = Σ_b dZ_l.
                let a = &s.a[(l - 1) * layer + k * b * h..(l - 1) * layer + (k + 1) * b * h];
                activate_back(&mut s.dz, a, self.hidden);
                let (inp, inp_rs): (&[f32], usize) = if l == 1 {
                    (&s.a0[k * h..], ch)
                } else {
                    let start = (l - 2) * layer + k * b * h;
                    (&s.a[start..start + b * h], h)
                };
                let (wl, bl) = (o.w(l) + k * h * h, o.w(l) + o.mid_w + k * h);
                let gw = &mut grad[wl..wl + h * h];
                mm(h, h, b, gw, h, false, inp, 1, inp_rs, &s.dz, h, 1);
                col_sums(&s.dz, b, h, &mut grad[bl..bl + h]);
                // dA_{l−1} = dZ_l·W_lᵀ: into the k-th column block of dA0, or the next dZ.
                let w = &p[wl..wl + h * h];
                if l == 1 {
                    mm(
                        b,
                        h,
                        h,
                        &mut s.da0[k * h..],
                        ch,
                        false,
                        &s.dz,
                        h,
                        1,
                        w,
                        1,
                        h,
                    );
                } else {
                    mm(b, h, h, &mut s.da, h, false, &s.dz, h, 1, w, 1, h);
                    std::mem::swap(&mut s.dz, &mut s.da);
                }
            }
        }
        activate_back(&mut s.da0, &s.a0, self.hidden);
        // dW0 = Xᵀ·dZ0, db0 = Σ_b dZ0.
        if ix.sparse {
            grad[..o.b0].fill(0.0);
            let (start, idx, val) = ix.parts();
            sparse_bwd(start, idx, val, &s.da0, ch, &mut grad[..o.b0]);
        } else {
            mm(
                d,
                ch,
                b,
                &mut grad[..o.b0],
                ch,
                false,
                x,
                1,
                d,
                &s.da0,
                ch,
                1,
            );
        }
        col_sums(&s.da0, b, ch, &mut grad[o.b0..o.mid]);
    }

    // Test-only: the dfdx networks are the gradient oracle of the tests.
    #[cfg(test)]
    /// Loads network `k` of a two-layer bank from a dfdx [`HeadNet`] (`in → h → h → out`).
    ///
    /// # Errors
    /// [`LearnError::Shape`] if the sizes differ or `k ≥ C`.
    pub fn import_headnet(&mut self, k: usize, net: &HeadNet) -> Result<(), LearnError> {
        let layers = net.export();
        self.import_layers(k, &[&layers[0], &layers[1]], &[&layers[2]])
    }

    // Test-only: the dfdx networks are the gradient oracle of the tests.
    #[cfg(test)]
    /// Loads a one-network two-layer bank (`out = 2·A`) from a dfdx [`UavActor`]: head
    /// outputs are the α head's then the β head's.
    ///
    /// # Errors
    /// [`LearnError::Shape`] if the sizes differ.
    pub fn import_uav_actor(&mut self, actor: &UavActor) -> Result<(), LearnError> {
        let l = actor.export();
        self.import_layers(0, &[&l[0], &l[1]], &[&l[2], &l[3]])
    }

    // Test-only: the inverse of `export_layers` (heads may come split, as the UAV actor's).
    #[cfg(test)]
    fn import_layers(
        &mut self,
        k: usize,
        trunk: &[&LayerExport],
        heads: &[&LayerExport],
    ) -> Result<(), LearnError> {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let o = self.offsets();
        check_len("network index", c, c.max(k + 1))?;
        check_len("hidden layers", o.depth, trunk.len())?;
        check_len("input width", d, trunk[0].inp)?;
        for l in trunk {
            check_len("hidden width", h, l.out)?;
        }
        check_len("head width", out, heads.iter().map(|l| l.out).sum())?;
        let ch = c * h;
        let p = &mut self.params;
        for j in 0..h {
            for i in 0..d {
                p[i * ch + k * h + j] = trunk[0].weight[j * d + i];
            }
            p[o.b0 + k * h + j] = trunk[0].bias[j];
            for (l, t) in trunk.iter().enumerate().skip(1) {
                let (wl, bl) = (o.w(l) + k * h * h, o.w(l) + o.mid_w + k * h);
                for i in 0..h {
                    p[wl + i * h + j] = t.weight[j * h + i];
                }
                p[bl + j] = t.bias[j];
            }
        }
        let mut col = 0;
        for l in heads {
            for q in 0..l.out {
                for i in 0..h {
                    p[o.head_w + k * h * out + i * out + col + q] = l.weight[q * h + i];
                }
                p[o.head_b + k * out + col + q] = l.bias[q];
            }
            col += l.out;
        }
        Ok(())
    }

    /// Network `k` as exported layers, `[out][in]` row-major as the policy blob stores them:
    /// the hidden layers `trunk.0`, `trunk.1`, … with the bank's activation, then the linear
    /// `head` (the embedded policy blob's layer description, and the form the tests compare
    /// with the dfdx networks).
    pub fn export_layers(&self, k: usize) -> Vec<LayerExport> {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let o = self.offsets();
        let ch = c * h;
        let p = &self.params;
        let act = match self.hidden {
            Hidden::Tanh => Activation::Tanh,
            Hidden::Relu => Activation::Relu,
        };
        let mut layers = Vec::with_capacity(o.depth + 1);
        let mut w0 = vec![0.0; h * d];
        for j in 0..h {
            for i in 0..d {
                w0[j * d + i] = p[i * ch + k * h + j];
            }
        }
        layers.push(LayerExport {
            name: TRUNK_NAMES[0],
            inp: d,
            out: h,
            activation: act,
            weight: w0,
            bias: p[o.b0 + k * h..o.b0 + (k + 1) * h].to_vec(),
        });
        for (l, &name) in TRUNK_NAMES.iter().enumerate().take(o.depth).skip(1) {
            let (wl, bl) = (o.w(l) + k * h * h, o.w(l) + o.mid_w + k * h);
            let mut w = vec![0.0; h * h];
            for j in 0..h {
                for i in 0..h {
                    w[j * h + i] = p[wl + i * h + j];
                }
            }
            layers.push(LayerExport {
                name,
                inp: h,
                out: h,
                activation: act,
                weight: w,
                bias: p[bl..bl + h].to_vec(),
            });
        }
        let mut w = vec![0.0; out * h];
        for q in 0..out {
            for i in 0..h {
                w[q * h + i] = p[o.head_w + k * h * out + i * out + q];
            }
        }
        layers.push(LayerExport {
            name: "head",
            inp: h,
            out,
            activation: Activation::Identity,
            weight: w,
            bias: p[o.head_b + k * out..o.head_b + (k + 1) * out].to_vec(),
        });
        layers
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::oracle::nets::{critic, eoi_classifier, NetGrads};
    use dfdx::prelude::*;

    fn batch(b: usize, d: usize) -> Vec<f32> {
        (0..b * d)
            .map(|i| (((i * 7919) % 23) as f32 - 11.0) / 9.0)
            .collect()
    }

    /// Every network of a bank computes the same function and the same parameter gradients as
    /// the dfdx [`HeadNet`] it was imported from (loss Σ y·w for fixed weights w).
    #[test]
    fn bank_matches_dfdx_headnets() {
        let dev = Cpu::default();
        for (hidden, mk) in [
            (
                Hidden::Tanh,
                critic as fn(&Cpu, usize, usize, u64) -> HeadNet,
            ),
            (Hidden::Relu, |dev: &Cpu, d, h, s| {
                eoi_classifier(dev, d, h, 1, s)
            }),
        ] {
            let (b, d, h) = (5, 7, 6);
            let nets: Vec<HeadNet> = (0..3).map(|s| mk(&dev, d, h, 10 + s)).collect();
            let mut bank = MlpBank::new(3, d, h, 1, hidden, 0);
            for (k, n) in nets.iter().enumerate() {
                bank.import_headnet(k, n).unwrap();
                assert_eq!(bank.export_layers(k)[..2], n.export()[..2]);
            }
            for x in [batch(b, d), sparse_batch(b, d)] {
                let mut s = BankScratch::default();
                bank.forward(&x, b, &mut s);
                let wts: Vec<f32> = (0..3 * b).map(|i| 0.3 + i as f32 * 0.1).collect();
                let mut grad = vec![0.0; bank.num_params()];
                bank.backward(&x, &wts, &mut s, &mut grad);
                let mut mine = bank.clone();
                mine.params = grad;
                for (k, n) in nets.iter().enumerate() {
                    let xt = dev.tensor_from_vec(x.clone(), (b, d));
                    let y = n.forward_flat(xt.trace(n.alloc_grads()));
                    for (r, v) in y.as_vec().iter().enumerate() {
                        assert!((v - s.y[k * b + r]).abs() < 1e-5, "{hidden:?} out {k} {r}");
                    }
                    let w = dev.tensor_from_vec(wts[k * b..(k + 1) * b].to_vec(), (b,));
                    let g = NetGrads::collect(n, &(y * w).sum::<(), _>().backward());
                    let want = g.layers;
                    let got = mine.export_layers(k);
                    for (li, (gw, gb)) in want.iter().enumerate() {
                        for (a, e) in got[li].weight.iter().zip(gw) {
                            assert!((a - e).abs() < 1e-4, "{hidden:?} net {k} layer {li} w");
                        }
                        for (a, e) in got[li].bias.iter().zip(gb) {
                            assert!((a - e).abs() < 1e-4, "{hidden:?} net {k} layer {li} b");
                        }
                    }
                }
            }
        }
    }

    /// 80 % zeros: the row-sparse first layer is taken (and gives the same answers above).
    fn sparse_batch(b: usize, d: usize) -> Vec<f32> {
        let x: Vec<f32> = batch(b, d)
            .into_iter()
            .enumerate()
            .map(|(i, v)| if i % 5 == 2 { v } else { 0.0 })
            .collect();
        let bank = MlpBank::new(1, d, 3, 1, Hidden::Tanh, 0);
        let mut s = BankScratch::default();
        bank.forward(&x, b, &mut s);
        assert!(s.index.is_sparse());
        bank.forward(&batch(b, d), b, &mut s);
        assert!(!s.index.is_sparse());
        x
    }

    /// An index gathered from a whole batch's index equals the index built from the gathered
    /// rows (sparse and dense batches, repeated rows, widths with and without a partial mask).
    #[test]
    fn gathered_index_equals_built_index() {
        for d in [7, 16, 37] {
            for x in [batch(12, d), sparse_batch(12, d)] {
                let mut all = NzIndex::default();
                all.build(&x, 12, d);
                let rows = [3u32, 0, 11, 3, 7];
                let picked: Vec<f32> = rows
                    .iter()
                    .flat_map(|&r| x[r as usize * d..(r as usize + 1) * d].to_vec())
                    .collect();
                let mut built = NzIndex::default();
                built.build(&picked, rows.len(), d);
                let mut gathered = NzIndex::default();
                gathered.gather(&all, &rows);
                assert_eq!(built.parts(), gathered.parts(), "d = {d}");
                assert_eq!(built.is_sparse(), gathered.is_sparse());
                assert_eq!((built.rows, built.width), (gathered.rows, gathered.width));
            }
        }
    }

    /// The default depth is 2, a bank's depth follows from its parameter count (also after a
    /// serialisation round trip, whose form has no depth field), and the count is the layout's.
    #[test]
    fn depth_follows_the_parameter_count() {
        let (c, d, h, out) = (3, 7, 5, 2);
        assert_eq!(
            MlpBank::new(c, d, h, out, Hidden::Tanh, 4),
            MlpBank::with_depth(c, d, h, 2, out, Hidden::Tanh, 4)
        );
        for depth in 1..=MAX_TRUNK_LAYERS {
            let bank = MlpBank::with_depth(c, d, h, depth, out, Hidden::Relu, 9);
            assert_eq!(bank.depth(), depth);
            let want = c * h * (d + 1) + (depth - 1) * c * h * (h + 1) + c * out * (h + 1);
            assert_eq!(bank.num_params(), want);
            let bytes = postcard::to_stdvec(&bank).unwrap();
            let back: MlpBank = postcard::from_bytes(&bytes).unwrap();
            assert_eq!(back, bank);
            assert_eq!(back.depth(), depth);
            let w = bank.weight_ranges();
            assert_eq!(w.len(), depth + 1);
            let weights: usize = w.iter().map(|r| r.len()).sum();
            assert_eq!(weights, c * h * d + (depth - 1) * c * h * h + c * h * out);
        }
        // Banks of one depth share their first layers' initial values with the default's
        // stream order (w0, b0 first), whatever comes after.
        let two = MlpBank::new(c, d, h, out, Hidden::Tanh, 4);
        let three = MlpBank::with_depth(c, d, h, 3, out, Hidden::Tanh, 4);
        let first = c * h * (d + 1);
        assert_eq!(two.params[..first], three.params[..first]);
    }

    #[test]
    #[should_panic(expected = "hidden layers")]
    fn depth_beyond_the_blob_format_is_refused() {
        MlpBank::with_depth(1, 3, 2, MAX_TRUNK_LAYERS + 1, 1, Hidden::Tanh, 0);
    }

    /// A plain f64 forward of exported layers (exact tanh).
    fn reference_forward(layers: &[LayerExport], x: &[f32]) -> Vec<f64> {
        let mut v: Vec<f64> = x.iter().map(|&x| x as f64).collect();
        for l in layers {
            v = (0..l.out)
                .map(|o| {
                    let z = l.bias[o] as f64
                        + (0..l.inp)
                            .map(|i| l.weight[o * l.inp + i] as f64 * v[i])
                            .sum::<f64>();
                    match l.activation {
                        Activation::Tanh => z.tanh(),
                        Activation::Relu => z.max(0.0),
                        Activation::Identity => z,
                    }
                })
                .collect();
        }
        v
    }

    /// `Σ_k Σ_r Σ_j wts[k][r][j]·y_k[r][j]` of the reference forward.
    fn reference_loss(bank: &MlpBank, x: &[f32], b: usize, wts: &[f32]) -> f64 {
        let mut loss = 0.0;
        for k in 0..bank.c {
            let layers = bank.export_layers(k);
            for r in 0..b {
                let y = reference_forward(&layers, &x[r * bank.d..(r + 1) * bank.d]);
                for (j, v) in y.iter().enumerate() {
                    loss += wts[(k * b + r) * bank.out + j] as f64 * v;
                }
            }
        }
        loss
    }

    /// At every depth and for both nonlinearities, on dense and row-sparse batches: the outputs
    /// are those of the exported layers, and the gradient of `Σ y·w` matches central
    /// differences of the reference at indices in every weight and bias block.
    #[test]
    fn every_depth_matches_a_reference_forward_and_finite_differences() {
        let (c, b, d, h, out) = (2, 4, 6, 5, 3);
        for depth in 1..=MAX_TRUNK_LAYERS {
            for hidden in [Hidden::Tanh, Hidden::Relu] {
                let bank = MlpBank::with_depth(c, d, h, depth, out, hidden, 17 + depth as u64);
                for x in [batch(b, d), sparse_batch(b, d)] {
                    let mut s = BankScratch::default();
                    bank.forward(&x, b, &mut s);
                    for k in 0..c {
                        let layers = bank.export_layers(k);
                        assert_eq!(layers.len(), depth + 1);
                        for r in 0..b {
                            let want = reference_forward(&layers, &x[r * d..(r + 1) * d]);
                            for (j, w) in want.iter().enumerate() {
                                let got = s.y[(k * b + r) * out + j] as f64;
                                assert!((got - w).abs() < 1e-5, "depth {depth} {hidden:?}");
                            }
                        }
                    }
                    let wts: Vec<f32> = (0..c * b * out).map(|i| 0.2 + 0.05 * i as f32).collect();
                    let mut grad = vec![0.0; bank.num_params()];
                    bank.backward(&x, &wts, &mut s, &mut grad);
                    let mut blocks = bank.weight_ranges();
                    let ends: Vec<usize> = blocks.iter().skip(1).map(|r| r.start).collect();
                    // The bias block after each weight block (b0 ends where w_1 or w_head starts).
                    for (i, r) in blocks.clone().iter().enumerate() {
                        let end = ends.get(i).copied().unwrap_or(bank.num_params());
                        blocks.push(r.end..end);
                    }
                    for r in blocks {
                        for i in [r.start, (r.start + r.end) / 2, r.end - 1] {
                            let (mut plus, mut minus) = (bank.clone(), bank.clone());
                            plus.params[i] += 1e-4;
                            minus.params[i] -= 1e-4;
                            let dp = plus.params[i] as f64 - minus.params[i] as f64;
                            let fd = (reference_loss(&plus, &x, b, &wts)
                                - reference_loss(&minus, &x, b, &wts))
                                / dp;
                            let got = grad[i] as f64;
                            assert!(
                                (got - fd).abs() < 2e-3 * fd.abs().max(0.1),
                                "depth {depth} {hidden:?} param {i}: {got} vs {fd}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// Importing a network's exported layers reproduces its parameters, at every depth.
    #[test]
    fn export_import_round_trip_at_every_depth() {
        for depth in 1..=MAX_TRUNK_LAYERS {
            let src = MlpBank::with_depth(3, 4, 3, depth, 2, Hidden::Tanh, 5);
            let mut dst = MlpBank::with_depth(3, 4, 3, depth, 2, Hidden::Tanh, 6);
            assert_ne!(src.params, dst.params);
            for k in 0..3 {
                let l = src.export_layers(k);
                let trunk: Vec<&LayerExport> = l[..depth].iter().collect();
                dst.import_layers(k, &trunk, &[&l[depth]]).unwrap();
                let names: Vec<&str> = l.iter().map(|l| l.name).collect();
                assert_eq!(names[depth], "head");
                assert_eq!(names[..depth], TRUNK_NAMES[..depth]);
            }
            assert_eq!(src.params, dst.params);
        }
    }
}
