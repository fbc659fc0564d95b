//! The dfdx plumbing of e-Divert's autodiff: the tensor aliases, the tape-splitting [`fan`] and
//! the fully connected layer [`Dense`] its networks ([`nets`](super::nets),
//! [`lstm`](super::lstm)) are built from.
//!
//! dfdx 0.13's `Linear` fixes its sizes at compile time and its optimisers need compile-time
//! shapes, so the layers here keep runtime-shaped tensors; their gradients are read out by the
//! network ([`RecNet::read_grads`](super::nets::RecNet::read_grads)).
//!
//! * A tensor used in several places is split with [`fan`] (tape on one use, `retaped` copies
//!   elsewhere; gradients meet through the tensor id). Never combine a tensor with itself in one
//!   binary op (`x * x` panics in backward): use `square()`.
//!
//! The h/i-MADRL learners do not use dfdx (they run on the hand-differentiated
//! [`MlpBank`](crate::learn::mlp::MlpBank)); their test-only gradient oracle borrows these
//! layers.

use dfdx::prelude::*;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

use crate::learn::{check_len, LearnError};

/// An f32 tensor on the CPU with tape `T` ([`NoneTape`] by default, `OwnedTape<f32, Cpu>` while
/// recording gradients).
pub type Tn<S, T = NoneTape> = Tensor<S, f32, Cpu, T>;

/// A batch of row vectors, `[B, features]`.
pub type Batch<T = NoneTape> = Tn<(usize, usize), T>;

/// Splits the tape off `t`, returning the taped tensor for one use and a tape-less copy from
/// which further uses are made with `retaped::<T>()` (gradients meet again through the tensor id).
pub fn fan<S: Shape, T: Tape<f32, Cpu>>(t: Tn<S, T>) -> (Tn<S, T>, Tn<S>) {
    let (plain, tape) = t.split_tape();
    (plain.clone().put_tape(tape), plain)
}

/// A fully connected layer `y = x·Wᵀ + b`.
#[derive(Debug, Clone)]
pub struct Dense {
    /// Weight, `[out, in]` (row-major: row `o` holds the weights into output `o`).
    pub w: Tn<(usize, usize)>,
    /// Bias, `[out]`.
    pub b: Tn<(usize,)>,
}

impl Dense {
    /// A layer initialised like PyTorch's `nn.Linear`: weight then bias, each element
    /// U(−1/√inp, 1/√inp), drawn in row-major order from `rng`.
    pub fn init(dev: &Cpu, inp: usize, out: usize, rng: &mut ChaCha8Rng) -> Self {
        let bound = 1.0 / (inp as f32).sqrt();
        let u = Uniform::new_inclusive(-bound, bound);
        let w: Vec<f32> = (0..inp * out).map(|_| u.sample(rng)).collect();
        let b: Vec<f32> = (0..out).map(|_| u.sample(rng)).collect();
        Self {
            w: dev.tensor_from_vec(w, (out, inp)),
            b: dev.tensor_from_vec(b, (out,)),
        }
    }

    /// A layer from explicit values.
    ///
    /// # Shapes
    /// `w`: `[out][in]` row-major (`out·inp` values), `b`: `[out]`.
    ///
    /// # Errors
    /// [`LearnError::Shape`] if a buffer has the wrong length.
    pub fn from_row_major(
        dev: &Cpu,
        inp: usize,
        out: usize,
        w: &[f32],
        b: &[f32],
    ) -> Result<Self, LearnError> {
        check_len("weight", inp * out, w.len())?;
        check_len("bias", out, b.len())?;
        Ok(Self {
            w: dev.tensor_from_vec(w.to_vec(), (out, inp)),
            b: dev.tensor_from_vec(b.to_vec(), (out,)),
        })
    }

    /// Input width.
    pub fn inp(&self) -> usize {
        self.w.shape().1
    }

    /// Output width.
    pub fn out(&self) -> usize {
        self.w.shape().0
    }

    /// Number of parameters (`out·in + out`).
    pub fn num_params(&self) -> usize {
        self.inp() * self.out() + self.out()
    }

    /// Applies the layer (no activation).
    ///
    /// # Shapes
    /// `x`: `[B, in]` → `[B, out]`. Panics (dfdx shape check) if the width differs.
    pub fn forward<T: Tape<f32, Cpu>>(&self, x: Batch<T>) -> Batch<T> {
        let batch = x.shape().0;
        let wt = self
            .w
            .retaped::<T>()
            .permute::<(usize, usize), Axes2<1, 0>>();
        let bias = self
            .b
            .retaped::<T>()
            .broadcast_like::<(usize, usize), Axis<0>>(&(batch, self.out()));
        x.matmul(wt) + bias
    }
}
