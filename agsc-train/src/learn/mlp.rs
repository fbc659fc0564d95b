//! Fused, hand-differentiated MLPs for the training hot path: a *bank* of `C` two-hidden-layer
//! networks that read the same input, with one wide first layer (`d → C·h`), `C` independent
//! second layers (`h → h`) and `C` heads (`h → out`).
//!
//! Autodiff (the dfdx networks of the test-only gradient oracle) records a tape and allocates per
//! op; at the sizes of docs/algorithms.md (batch 64, obs 316, width 150) that bookkeeping costs
//! more than the matmuls. The bank keeps every parameter in one flat `Vec<f32>`, runs the matmuls through the
//! CPU-independent kernels of [`kernels`] into reusable scratch buffers, and
//! computes the backward pass by hand. It is used for all learner networks:
//!
//! * the critics of one agent (`C` = 1, 3 or 4, `out = 1`): one forward and one backward for
//!   V, V_uav / V_nei, V_car and V_global together (they all read the same input);
//! * the UAV actor (`C = 1`, `out = 4`: α-head outputs then β-head outputs), the UGV actor
//!   (`out` = number of actions) and the EOI classifier (ReLU, `out = K`).
//!
//! The losses that drive these (PPO surrogate, Beta / categorical terms, MSE, EOI) are in
//! [`losses`](super::losses); tests there and here check every output and gradient against the
//! dfdx autodiff of the gradient oracle.
//!
//! # Parameter layout (flat, in this order)
//! | block | shape | meaning |
//! |---|---|---|
//! | `w0` | `[d][C·h]` | first layer, input-major: column `c·h + j` is hidden unit j of network c |
//! | `b0` | `[C·h]` | |
//! | `w1` | `C × [h][h]` | second layers, `[in][out]` |
//! | `b1` | `C × [h]` | |
//! | `w2` | `C × [h][out]` | heads, `[in][out]` |
//! | `b2` | `C × [out]` | |
//!
//! Initialisation is PyTorch's `nn.Linear` default (U(−1/√fan_in, 1/√fan_in) for weights and
//! biases). Network c of a bank is exactly the function of the oracle's dfdx `HeadNet` with the
//! same weights (the tests load dfdx networks into a bank to check this).
//!
//! # Shapes
//! Batches are row-major `[B][features]`. Outputs and output gradients are network-major
//! `[C][B][out]`.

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

/// `C` MLPs `d → h → h → out` sharing their input; see the module docs for the layout.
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
    b0: usize,
    w1: usize,
    b1: usize,
    w2: usize,
    b2: usize,
    end: usize,
}

/// Reusable forward / backward buffers for batches of up to a given size.
#[derive(Debug, Clone, Default)]
pub struct BankScratch {
    /// First hidden activations `[B][C·h]`.
    pub a0: Vec<f32>,
    /// Second hidden activations `[C][B][h]`.
    pub a1: Vec<f32>,
    /// Outputs `[C][B][out]`.
    pub y: Vec<f32>,
    dz1: Vec<f32>,
    da0: Vec<f32>,
    batch: usize,
    sparse: bool,
    nz_start: Vec<u32>,
    nz_idx: Vec<u32>,
    nz_val: Vec<f32>,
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

impl MlpBank {
    /// A bank initialised like PyTorch's `nn.Linear` from `seed` (deterministic).
    pub fn new(c: usize, d: usize, h: usize, out: usize, hidden: Hidden, seed: u64) -> Self {
        let mut bank = Self {
            c,
            d,
            h,
            out,
            hidden,
            params: Vec::new(),
        };
        let o = bank.offsets();
        bank.params = vec![0.0; o.end];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut fill = |range: std::ops::Range<usize>, fan_in: usize, p: &mut [f32]| {
            let bound = 1.0 / (fan_in as f32).sqrt();
            let u = Uniform::new_inclusive(-bound, bound);
            p[range].iter_mut().for_each(|x| *x = u.sample(&mut rng));
        };
        let p = &mut bank.params;
        fill(0..o.b0, d, p);
        fill(o.b0..o.w1, d, p);
        fill(o.w1..o.b1, h, p);
        fill(o.b1..o.w2, h, p);
        fill(o.w2..o.b2, h, p);
        fill(o.b2..o.end, h, p);
        bank
    }

    fn offsets(&self) -> Offsets {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let b0 = d * c * h;
        let w1 = b0 + c * h;
        let b1 = w1 + c * h * h;
        let w2 = b1 + c * h;
        let b2 = w2 + c * h * out;
        Offsets {
            b0,
            w1,
            b1,
            w2,
            b2,
            end: b2 + c * out,
        }
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Index ranges of the weight matrices (the blocks an L2 penalty applies to; biases are
    /// excluded).
    pub fn weight_ranges(&self) -> [std::ops::Range<usize>; 3] {
        let o = self.offsets();
        [0..o.b0, o.w1..o.b1, o.w2..o.b2]
    }

    /// Forward pass for a batch of `b` rows; fills `s.a0`, `s.a1` and `s.y` (`[C][B][out]`).
    ///
    /// # Shapes
    /// `x`: `[b][d]`.
    ///
    /// Panics if `x` does not hold `b·d` values.
    pub fn forward(&self, x: &[f32], b: usize, s: &mut BankScratch) {
        assert_eq!(x.len(), b * self.d, "bank input");
        flush_denormals();
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let ch = c * h;
        let o = self.offsets();
        let p = &self.params;
        s.batch = b;
        s.a0.resize(b * ch, 0.0);
        s.a1.resize(c * b * h, 0.0);
        s.y.resize(c * b * out, 0.0);
        fill_rows(&mut s.a0, b, &p[o.b0..o.w1]);
        let nnz = x.iter().filter(|&&v| v != 0.0).count();
        s.sparse = (nnz as f64) < SPARSE_MAX_DENSITY * (b * d) as f64;
        if s.sparse {
            s.nz_start.clear();
            s.nz_idx.clear();
            s.nz_val.clear();
            s.nz_start.push(0);
            for row in x.chunks_exact(d) {
                for (i, &v) in row.iter().enumerate() {
                    if v != 0.0 {
                        s.nz_idx.push(i as u32);
                        s.nz_val.push(v);
                    }
                }
                s.nz_start.push(s.nz_idx.len() as u32);
            }
            sparse_fwd(&s.nz_start, &s.nz_idx, &s.nz_val, &p[..o.b0], ch, &mut s.a0);
        } else {
            mm(b, ch, d, &mut s.a0, ch, true, x, d, 1, &p[..o.b0], ch, 1);
        }
        activate(&mut s.a0, self.hidden);
        for k in 0..c {
            let a1 = &mut s.a1[k * b * h..(k + 1) * b * h];
            fill_rows(a1, b, &p[o.b1 + k * h..o.b1 + (k + 1) * h]);
            let w1 = &p[o.w1 + k * h * h..o.w1 + (k + 1) * h * h];
            mm(b, h, h, a1, h, true, &s.a0[k * h..], ch, 1, w1, h, 1);
            activate(a1, self.hidden);
            let y = &mut s.y[k * b * out..(k + 1) * b * out];
            fill_rows(y, b, &p[o.b2 + k * out..o.b2 + (k + 1) * out]);
            let w2 = &p[o.w2 + k * h * out..o.w2 + (k + 1) * h * out];
            mm(b, out, h, y, out, true, a1, h, 1, w2, out, 1);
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
        let b = s.batch;
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let ch = c * h;
        assert_eq!(x.len(), b * d, "bank input");
        assert_eq!(dy.len(), c * b * out, "bank output gradient");
        assert_eq!(grad.len(), self.params.len(), "bank gradient");
        let o = self.offsets();
        let p = &self.params;
        s.dz1.resize(b * h, 0.0);
        s.da0.resize(b * ch, 0.0);
        for k in 0..c {
            let a1 = &s.a1[k * b * h..(k + 1) * b * h];
            let dyk = &dy[k * b * out..(k + 1) * b * out];
            // Head: dW2 = A1ᵀ·dY, db2 = Σ_b dY.
            let gw2 = &mut grad[o.w2 + k * h * out..o.w2 + (k + 1) * h * out];
            mm(h, out, b, gw2, out, false, a1, 1, h, dyk, out, 1);
            col_sums(dyk, b, out, &mut grad[o.b2 + k * out..o.b2 + (k + 1) * out]);
            // dA1 = dY·W2ᵀ, dZ1 = dA1 ⊙ act'.
            let w2 = &p[o.w2 + k * h * out..o.w2 + (k + 1) * h * out];
            mm(b, h, out, &mut s.dz1, h, false, dyk, out, 1, w2, 1, out);
            activate_back(&mut s.dz1, a1, self.hidden);
            // dW1 = A0_kᵀ·dZ1, db1 = Σ_b dZ1.
            mm(
                h,
                h,
                b,
                &mut grad[o.w1 + k * h * h..o.w1 + (k + 1) * h * h],
                h,
                false,
                &s.a0[k * h..],
                1,
                ch,
                &s.dz1,
                h,
                1,
            );
            col_sums(&s.dz1, b, h, &mut grad[o.b1 + k * h..o.b1 + (k + 1) * h]);
            // dA0_k = dZ1·W1ᵀ into the k-th column block of dA0.
            let w1 = &p[o.w1 + k * h * h..o.w1 + (k + 1) * h * h];
            mm(
                b,
                h,
                h,
                &mut s.da0[k * h..],
                ch,
                false,
                &s.dz1,
                h,
                1,
                w1,
                1,
                h,
            );
        }
        activate_back(&mut s.da0, &s.a0, self.hidden);
        // dW0 = Xᵀ·dZ0, db0 = Σ_b dZ0.
        if s.sparse {
            grad[..o.b0].fill(0.0);
            sparse_bwd(
                &s.nz_start,
                &s.nz_idx,
                &s.nz_val,
                &s.da0,
                ch,
                &mut grad[..o.b0],
            );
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
        col_sums(&s.da0, b, ch, &mut grad[o.b0..o.w1]);
    }

    // Test-only: the dfdx networks are the gradient oracle of the tests.
    #[cfg(test)]
    /// Loads network `k` of the bank from a dfdx [`HeadNet`] (`in → h → h → out`).
    ///
    /// # Errors
    /// [`LearnError::Shape`] if the sizes differ or `k ≥ C`.
    pub fn import_headnet(&mut self, k: usize, net: &HeadNet) -> Result<(), LearnError> {
        let layers = net.export();
        self.import_layers(k, &layers[0], &layers[1], &[&layers[2]])
    }

    // Test-only: the dfdx networks are the gradient oracle of the tests.
    #[cfg(test)]
    /// Loads a one-network bank (`out = 2·A`) from a dfdx [`UavActor`]: head outputs are the α
    /// head's then the β head's.
    ///
    /// # Errors
    /// [`LearnError::Shape`] if the sizes differ.
    pub fn import_uav_actor(&mut self, actor: &UavActor) -> Result<(), LearnError> {
        let l = actor.export();
        self.import_layers(0, &l[0], &l[1], &[&l[2], &l[3]])
    }

    // Test-only: the dfdx networks are the gradient oracle of the tests.
    #[cfg(test)]
    fn import_layers(
        &mut self,
        k: usize,
        l0: &LayerExport,
        l1: &LayerExport,
        heads: &[&LayerExport],
    ) -> Result<(), LearnError> {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        check_len("network index", c, c.max(k + 1))?;
        check_len("input width", d, l0.inp)?;
        check_len("hidden width", h, l0.out)?;
        check_len("hidden width", h, l1.out)?;
        check_len("head width", out, heads.iter().map(|l| l.out).sum())?;
        let o = self.offsets();
        let ch = c * h;
        let p = &mut self.params;
        for j in 0..h {
            for i in 0..d {
                p[i * ch + k * h + j] = l0.weight[j * d + i];
            }
            p[o.b0 + k * h + j] = l0.bias[j];
            for i in 0..h {
                p[o.w1 + k * h * h + i * h + j] = l1.weight[j * h + i];
            }
            p[o.b1 + k * h + j] = l1.bias[j];
        }
        let mut col = 0;
        for l in heads {
            for q in 0..l.out {
                for i in 0..h {
                    p[o.w2 + k * h * out + i * out + col + q] = l.weight[q * h + i];
                }
                p[o.b2 + k * out + col + q] = l.bias[q];
            }
            col += l.out;
        }
        Ok(())
    }

    /// Network `k` as exported layers (`[out][in]` row-major, as the policy blob stores them), for the
    /// embedded policy blob and for cross-checks with the dfdx networks.
    pub fn export_layers(&self, k: usize) -> Vec<LayerExport> {
        let (c, d, h, out) = (self.c, self.d, self.h, self.out);
        let o = self.offsets();
        let ch = c * h;
        let p = &self.params;
        let act = match self.hidden {
            Hidden::Tanh => Activation::Tanh,
            Hidden::Relu => Activation::Relu,
        };
        let mut w0 = vec![0.0; h * d];
        let mut w1 = vec![0.0; h * h];
        let mut w2 = vec![0.0; out * h];
        for j in 0..h {
            for i in 0..d {
                w0[j * d + i] = p[i * ch + k * h + j];
            }
            for i in 0..h {
                w1[j * h + i] = p[o.w1 + k * h * h + i * h + j];
            }
        }
        for q in 0..out {
            for i in 0..h {
                w2[q * h + i] = p[o.w2 + k * h * out + i * out + q];
            }
        }
        vec![
            LayerExport {
                name: "trunk.0",
                inp: d,
                out: h,
                activation: act,
                weight: w0,
                bias: p[o.b0 + k * h..o.b0 + (k + 1) * h].to_vec(),
            },
            LayerExport {
                name: "trunk.1",
                inp: h,
                out: h,
                activation: act,
                weight: w1,
                bias: p[o.b1 + k * h..o.b1 + (k + 1) * h].to_vec(),
            },
            LayerExport {
                name: "head",
                inp: h,
                out,
                activation: Activation::Identity,
                weight: w2,
                bias: p[o.b2 + k * out..o.b2 + (k + 1) * out].to_vec(),
            },
        ]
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
        assert!(s.sparse);
        bank.forward(&batch(b, d), b, &mut s);
        assert!(!s.sparse);
        x
    }
}
