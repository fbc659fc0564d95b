//! A layer-normalised LSTM cell built from dfdx primitives (matmul, layer normalisation,
//! sigmoid, tanh), for e-Divert's recurrent encoder (64 units over the last 3 observations).
//!
//! The cell is the layer-normalised LSTM of Ba et al. (2016) in the form of TensorFlow's
//! `LayerNormBasicLSTMCell`, the cell family of the authors' TensorFlow code: the four gate
//! pre-activations `x·W_xᵀ + h·W_hᵀ` (no bias) are each layer-normalised with their own gain
//! and shift, the new cell state is normalised too, and the forget gate gets a bias of 1:
//!
//! ```text
//! a_k = LN_k(x·W_{x,k}ᵀ + h·W_{h,k}ᵀ)            k ∈ {i, j, f, o}
//! c'  = LN_c(c ⊙ σ(a_f + 1) + σ(a_i) ⊙ tanh(a_j))
//! h'  = tanh(c') ⊙ σ(a_o)
//! LN(z) = gain ⊙ (z − mean(z)) / sqrt(var(z) + 1e-5) + shift   (over the units of a row)
//! ```
//!
//! Gradients come from dfdx's autodiff; a test checks them against central finite differences
//! of an independent f64 implementation.

use dfdx::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

use super::tensor::{Batch, Tn};

/// Layer-norm ε.
pub const LN_EPS: f64 = 1e-5;
/// Bias added to the forget gate's pre-activation.
pub const FORGET_BIAS: f32 = 1.0;

/// The parameters of one cell. Gate order i (input), j (candidate), f (forget), o (output).
#[derive(Debug, Clone)]
pub struct LnLstmCell {
    /// Input weights per gate, `[hidden, in]`.
    pub wx: [Tn<(usize, usize)>; 4],
    /// Recurrent weights per gate, `[hidden, hidden]`.
    pub wh: [Tn<(usize, usize)>; 4],
    /// Layer-norm gains per gate, `[hidden]` (initially 1).
    pub gain: [Tn<(usize,)>; 4],
    /// Layer-norm shifts per gate, `[hidden]` (initially 0).
    pub shift: [Tn<(usize,)>; 4],
    /// Cell-state layer-norm gain and shift, `[hidden]`.
    pub c_gain: Tn<(usize,)>,
    /// See `c_gain`.
    pub c_shift: Tn<(usize,)>,
}

fn layer_norm<T: Tape<f32, Cpu>>(
    z: Batch<T>,
    gain: &Tn<(usize,)>,
    shift: &Tn<(usize,)>,
) -> Batch<T> {
    let shape = *z.shape();
    let n = z.normalize::<Axis<1>>(LN_EPS);
    n * gain
        .retaped::<T>()
        .broadcast_like::<(usize, usize), Axis<0>>(&shape)
        + shift
            .retaped::<T>()
            .broadcast_like::<(usize, usize), Axis<0>>(&shape)
}

impl LnLstmCell {
    /// A cell for `inp` inputs and `hidden` units: weights U(−1/√hidden, 1/√hidden) drawn in
    /// the order W_x (i, j, f, o), W_h (i, j, f, o), row-major, from `seed`.
    pub fn new(dev: &Cpu, inp: usize, hidden: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let bound = 1.0 / (hidden as f32).sqrt();
        let u = Uniform::new_inclusive(-bound, bound);
        let mut mat = |rows: usize, cols: usize| {
            let v: Vec<f32> = (0..rows * cols).map(|_| u.sample(&mut rng)).collect();
            dev.tensor_from_vec(v, (rows, cols))
        };
        let wx = [(); 4].map(|_| mat(hidden, inp));
        let wh = [(); 4].map(|_| mat(hidden, hidden));
        let ones = || dev.tensor_from_vec(vec![1.0f32; hidden], (hidden,));
        let zeros = || dev.tensor_from_vec(vec![0.0f32; hidden], (hidden,));
        LnLstmCell {
            wx,
            wh,
            gain: [(); 4].map(|_| ones()),
            shift: [(); 4].map(|_| zeros()),
            c_gain: ones(),
            c_shift: zeros(),
        }
    }

    /// Units.
    pub fn hidden(&self) -> usize {
        self.wh[0].shape().0
    }

    /// One step.
    ///
    /// # Shapes
    /// `x`: `[B, in]`, `h`, `c`: `[B, hidden]` → `(h', c')`, each `[B, hidden]`. The tape
    /// travels with `h'`; `c'` carries an empty one (its backward operations are on `h'`'s).
    pub fn step<T: Tape<f32, Cpu>>(
        &self,
        x: Batch<T>,
        h: Batch<T>,
        c: Batch<T>,
    ) -> (Batch<T>, Batch<T>) {
        let mut x = Some(x);
        let mut h = Some(h);
        let mut gate = |k: usize| {
            // The last gate takes the tapes of x and h; the others use tape-less views.
            let (xk, hk) = if k == 3 {
                (x.take(), h.take())
            } else {
                (
                    x.as_ref().map(|t| t.retaped::<T>()),
                    h.as_ref().map(|t| t.retaped::<T>()),
                )
            };
            let (Some(xk), Some(hk)) = (xk, hk) else {
                unreachable!("each gate is built once, the last one last")
            };
            let pre = xk.matmul(
                self.wx[k]
                    .retaped::<T>()
                    .permute::<(usize, usize), Axes2<1, 0>>(),
            ) + hk.matmul(
                self.wh[k]
                    .retaped::<T>()
                    .permute::<(usize, usize), Axes2<1, 0>>(),
            );
            layer_norm(pre, &self.gain[k], &self.shift[k])
        };
        let a_i = gate(0);
        let a_j = gate(1);
        let a_f = gate(2);
        let a_o = gate(3);
        let c_raw = c * (a_f + FORGET_BIAS).sigmoid() + a_i.sigmoid() * a_j.tanh();
        let c_new = layer_norm(c_raw, &self.c_gain, &self.c_shift);
        let c_out = c_new.retaped::<T>();
        let h_new = c_new.tanh() * a_o.sigmoid();
        (h_new, c_out)
    }

    /// Runs the cell over a sequence from zero state and returns the last `h`.
    ///
    /// # Shapes
    /// `xs[t]`: `[B, in]` for t = 0..L → `[B, hidden]`.
    pub fn forward_seq<T: Tape<f32, Cpu>>(&self, xs: Vec<Batch<T>>) -> Option<Batch<T>> {
        let mut state: Option<(Batch<T>, Batch<T>)> = None;
        for x in xs {
            let (b, hdim) = (x.shape().0, self.hidden());
            let (h, c) = state.take().unwrap_or_else(|| {
                let dev = x.device().clone();
                (
                    dev.zeros_like(&(b, hdim)).retaped::<T>(),
                    dev.zeros_like(&(b, hdim)).retaped::<T>(),
                )
            });
            state = Some(self.step(x, h, c));
        }
        state.map(|(h, _)| h)
    }

    /// Every parameter tensor in a fixed order (W_x ×4, W_h ×4, gains ×4, shifts ×4, c gain,
    /// c shift), e.g. for optimisers and checkpoints.
    pub fn params(&self) -> Vec<Vec<f32>> {
        let mut v: Vec<Vec<f32>> = Vec::with_capacity(18);
        v.extend(self.wx.iter().map(|t| t.as_vec()));
        v.extend(self.wh.iter().map(|t| t.as_vec()));
        v.extend(self.gain.iter().map(|t| t.as_vec()));
        v.extend(self.shift.iter().map(|t| t.as_vec()));
        v.push(self.c_gain.as_vec());
        v.push(self.c_shift.as_vec());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// An independent f64 implementation over the flat parameter list of [`LnLstmCell::params`].
    fn reference_loss(
        p: &[Vec<f64>],
        inp: usize,
        hid: usize,
        xs: &[Vec<f64>],
        batch: usize,
        rh: &[f64],
        rc: &[f64],
    ) -> f64 {
        let ln = |z: &[f64], g: &[f64], s: &[f64]| -> Vec<f64> {
            let n = z.len() as f64;
            let m = z.iter().sum::<f64>() / n;
            let v = z.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n;
            let sd = (v + LN_EPS).sqrt();
            z.iter()
                .zip(g.iter().zip(s))
                .map(|(x, (g, s))| g * (x - m) / sd + s)
                .collect()
        };
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let mut loss = 0.0;
        for b in 0..batch {
            let mut h = vec![0.0; hid];
            let mut c = vec![0.0; hid];
            for x in xs {
                let x = &x[b * inp..(b + 1) * inp];
                let mut a = Vec::new();
                for k in 0..4 {
                    let pre: Vec<f64> = (0..hid)
                        .map(|u| {
                            (0..inp).map(|i| p[k][u * inp + i] * x[i]).sum::<f64>()
                                + (0..hid).map(|i| p[4 + k][u * hid + i] * h[i]).sum::<f64>()
                        })
                        .collect();
                    a.push(ln(&pre, &p[8 + k], &p[12 + k]));
                }
                let raw: Vec<f64> = (0..hid)
                    .map(|u| {
                        c[u] * sig(a[2][u] + FORGET_BIAS as f64) + sig(a[0][u]) * a[1][u].tanh()
                    })
                    .collect();
                c = ln(&raw, &p[16], &p[17]);
                h = (0..hid).map(|u| c[u].tanh() * sig(a[3][u])).collect();
            }
            loss += (0..hid)
                .map(|u| h[u] * rh[b * hid + u] + c[u] * rc[b * hid + u])
                .sum::<f64>();
        }
        loss
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Cpu::default();
        let (inp, hid, batch, len) = (3, 4, 2, 3);
        let mut cell = LnLstmCell::new(&dev, inp, hid, 7);
        // Move gains and shifts off their initial 1 / 0 so their gradients are generic.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut jitter = |t: &mut Tn<(usize,)>, base: f32| {
            let v: Vec<f32> = (0..hid).map(|_| base + rng.gen_range(-0.3..0.3)).collect();
            *t = dev.tensor_from_vec(v, (hid,));
        };
        for k in 0..4 {
            jitter(&mut cell.gain[k], 1.0);
            jitter(&mut cell.shift[k], 0.0);
        }
        jitter(&mut cell.c_gain, 1.0);
        jitter(&mut cell.c_shift, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let xs: Vec<Vec<f64>> = (0..len)
            .map(|_| (0..batch * inp).map(|_| rng.gen_range(-1.0..1.0)).collect())
            .collect();
        let rh: Vec<f64> = (0..batch * hid).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let rc: Vec<f64> = (0..batch * hid).map(|_| rng.gen_range(-1.0..1.0)).collect();

        // dfdx: the loss reads h and c of the last step (c through its tape-less view, whose
        // backward operations travel on h's tape).
        let grads = Gradients::leaky();
        let to32 = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let x_t: Vec<Batch<OwnedTape<f32, Cpu>>> = xs
            .iter()
            .enumerate()
            .map(|(t, x)| {
                let x = dev.tensor_from_vec(to32(x), (batch, inp));
                if t == 0 {
                    x.traced(grads.clone())
                } else {
                    x.retaped()
                }
            })
            .collect();
        let mut state = None;
        for x in x_t {
            let (h, c) = state.take().unwrap_or_else(|| {
                (
                    dev.zeros_like(&(batch, hid))
                        .retaped::<OwnedTape<f32, Cpu>>(),
                    dev.zeros_like(&(batch, hid))
                        .retaped::<OwnedTape<f32, Cpu>>(),
                )
            });
            state = Some(cell.step(x, h, c));
        }
        let (h, c) = state.unwrap();
        let rh_t = dev.tensor_from_vec(to32(&rh), (batch, hid));
        let rc_t = dev.tensor_from_vec(to32(&rc), (batch, hid));
        let loss = (h * rh_t).sum::<(), _>() + (c * rc_t).sum::<(), _>();
        let loss_v = loss.array() as f64;
        let g = loss.backward();

        let p64: Vec<Vec<f64>> = cell
            .params()
            .iter()
            .map(|v| v.iter().map(|&x| x as f64).collect())
            .collect();
        let want = reference_loss(&p64, inp, hid, &xs, batch, &rh, &rc);
        assert!((loss_v - want).abs() < 1e-4, "forward {loss_v} vs {want}");

        let tensors2: Vec<&Tn<(usize, usize)>> = cell.wx.iter().chain(cell.wh.iter()).collect();
        let tensors1: Vec<&Tn<(usize,)>> = cell
            .gain
            .iter()
            .chain(cell.shift.iter())
            .chain([&cell.c_gain, &cell.c_shift])
            .collect();
        let mut autodiff: Vec<Vec<f32>> = tensors2.iter().map(|t| g.get(*t).as_vec()).collect();
        autodiff.extend(tensors1.iter().map(|t| g.get(*t).as_vec()));
        let h = 1e-6;
        let mut checked = 0;
        for (pi, ad) in autodiff.iter().enumerate() {
            for e in 0..ad.len() {
                let mut plus = p64.clone();
                plus[pi][e] += h;
                let mut minus = p64.clone();
                minus[pi][e] -= h;
                let fd = (reference_loss(&plus, inp, hid, &xs, batch, &rh, &rc)
                    - reference_loss(&minus, inp, hid, &xs, batch, &rh, &rc))
                    / (2.0 * h);
                let tol = 2e-3 * (1.0 + fd.abs());
                assert!(
                    (ad[e] as f64 - fd).abs() < tol,
                    "parameter {pi}[{e}]: autodiff {} vs finite difference {fd}",
                    ad[e]
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 4 * hid * inp + 4 * hid * hid + 10 * hid);
    }

    #[test]
    fn sequence_forward_is_seeded_and_bounded() {
        let dev = Cpu::default();
        let cell = LnLstmCell::new(&dev, 5, 8, 3);
        let xs: Vec<Batch> = (0..3)
            .map(|t| dev.tensor_from_vec((0..10).map(|i| (i + t) as f32 * 0.1).collect(), (2, 5)))
            .collect();
        let h = cell.forward_seq(xs.clone()).unwrap().as_vec();
        assert_eq!(h.len(), 16);
        assert!(
            h.iter().all(|v| v.abs() < 1.0),
            "h = tanh(·)·σ(·) lies in (−1, 1)"
        );
        let again = LnLstmCell::new(&dev, 5, 8, 3)
            .forward_seq(xs.clone())
            .unwrap()
            .as_vec();
        assert_eq!(h, again);
        let other = LnLstmCell::new(&dev, 5, 8, 4)
            .forward_seq(xs)
            .unwrap()
            .as_vec();
        assert_ne!(h, other);
        assert!(cell.forward_seq(Vec::<Batch>::new()).is_none());
    }
}
