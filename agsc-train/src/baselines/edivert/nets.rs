//! e-Divert's networks on dfdx: an MLP observation encoder, the layer-normalised LSTM of
//! [`lstm`](super::lstm) over the last `H` encoded observations, and an MLP `2 × 600` ReLU
//! head, for actors and critics alike.
//!
//! ```text
//! frames o_{t−H+1} … o_t ─► enc (Dense + ReLU, per frame) ─► LnLSTM (zero start state) ─► h
//! z = ReLU(h·W_hᵀ + Σ_k a_k·W_{a,k}ᵀ + b)   (critic: one block per vehicle's action; actor: none)
//! z = ReLU(Dense(z));  y = Dense(z)
//! ```
//!
//! The first head layer on `[h | a_1 | … | a_K]` is stored as one block per input part, which
//! is the same layer as one `Dense` on the concatenation (a test checks it) without building
//! the concatenation on the tape.
//!
//! # Parameters and optimisation
//! Parameters are runtime-shaped tensors in a fixed order ([`RecNet::values`]); gradients are
//! read out in that order, clipped per tensor ([`clip_by_norm`], as TensorFlow's
//! `clip_by_norm` in `minimize_and_clip` of the authors' MADDPG code) and applied by
//! [`FlatAdam`]; target networks follow by [`RecNet::soft_update_from`].

use dfdx::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

use super::lstm::LnLstmCell;
use super::tensor::{Batch, Dense, Tn};
use crate::learn::optim::{grad_norm, AdamStep};

/// Sizes of one recurrent network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetShape {
    /// Width of one input frame (an observation, or the joint observation for a critic).
    pub frame: usize,
    /// Encoder output width.
    pub enc: usize,
    /// LSTM units.
    pub lstm: usize,
    /// Hidden width of the head (both layers).
    pub hidden: usize,
    /// Widths of the extra inputs of the first head layer (the vehicles' actions for a
    /// critic; empty for an actor).
    pub extra: [usize; MAX_BLOCKS],
    /// Number of extra blocks in use.
    pub blocks: usize,
    /// Output width.
    pub out: usize,
}

/// Most extra input blocks a network can have (one per vehicle).
pub const MAX_BLOCKS: usize = 16;

impl NetShape {
    /// The extra blocks in use.
    pub fn extra(&self) -> &[usize] {
        &self.extra[..self.blocks]
    }
}

/// The values of a contiguous tensor by one slice copy (dfdx's `as_vec` walks the elements
/// one index at a time, ≈ 12 % of a training run's time when it was used here).
pub fn fast_vec<S: Shape>(t: &Tn<S>) -> Vec<f32> {
    let mut v = vec![0.0f32; t.shape().num_elements()];
    t.copy_into(&mut v);
    v
}

/// One parameter tensor, by reference.
enum P<'a> {
    M(&'a Tn<(usize, usize)>),
    V(&'a Tn<(usize,)>),
}

/// Encoder + LSTM + MLP head (module docs).
#[derive(Debug, Clone)]
pub struct RecNet {
    /// Sizes.
    pub shape: NetShape,
    /// Frame encoder `[enc, frame]` (ReLU).
    pub enc: Dense,
    /// The recurrent cell.
    pub lstm: LnLstmCell,
    /// First head layer on the LSTM output `[hidden, lstm]` (with the bias).
    pub l0: Dense,
    /// First head layer on the extra blocks, `[hidden, extra_k]` each (no bias).
    pub l0_extra: Vec<Tn<(usize, usize)>>,
    /// Second head layer `[hidden, hidden]`.
    pub l1: Dense,
    /// Output layer `[out, hidden]`.
    pub out: Dense,
}

impl RecNet {
    /// A network of `shape` initialised from `seed`: dense weights and biases
    /// U(−1/√fan_in, 1/√fan_in) (fan_in of the extra blocks: the whole first-layer input),
    /// the LSTM as [`LnLstmCell::new`].
    pub fn new(dev: &Cpu, shape: NetShape, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let enc = Dense::init(dev, shape.frame, shape.enc, &mut rng);
        let lstm = LnLstmCell::new(dev, shape.enc, shape.lstm, rng.next_u64_seed());
        let fan_in = shape.lstm + shape.extra().iter().sum::<usize>();
        let bound = 1.0 / (fan_in as f32).sqrt();
        let u = Uniform::new_inclusive(-bound, bound);
        let mat = |rows: usize, cols: usize, rng: &mut ChaCha8Rng| {
            let v: Vec<f32> = (0..rows * cols).map(|_| u.sample(rng)).collect();
            dev.tensor_from_vec(v, (rows, cols))
        };
        let w0 = mat(shape.hidden, shape.lstm, &mut rng);
        let b0 = mat(1, shape.hidden, &mut rng).as_vec();
        let l0 = Dense {
            w: w0,
            b: dev.tensor_from_vec(b0, (shape.hidden,)),
        };
        let l0_extra = shape
            .extra()
            .iter()
            .map(|&w| mat(shape.hidden, w, &mut rng))
            .collect();
        let l1 = Dense::init(dev, shape.hidden, shape.hidden, &mut rng);
        let out = Dense::init(dev, shape.hidden, shape.out, &mut rng);
        RecNet {
            shape,
            enc,
            lstm,
            l0,
            l0_extra,
            l1,
            out,
        }
    }

    fn params(&self) -> Vec<P<'_>> {
        let mut v = vec![P::M(&self.enc.w), P::V(&self.enc.b)];
        v.extend(self.lstm.wx.iter().map(P::M));
        v.extend(self.lstm.wh.iter().map(P::M));
        v.extend(self.lstm.gain.iter().map(P::V));
        v.extend(self.lstm.shift.iter().map(P::V));
        v.push(P::V(&self.lstm.c_gain));
        v.push(P::V(&self.lstm.c_shift));
        v.push(P::M(&self.l0.w));
        v.push(P::V(&self.l0.b));
        v.extend(self.l0_extra.iter().map(P::M));
        v.extend([
            P::M(&self.l1.w),
            P::V(&self.l1.b),
            P::M(&self.out.w),
            P::V(&self.out.b),
        ]);
        v
    }

    /// Every parameter tensor's values, in the fixed order: encoder (w, b), LSTM (as
    /// [`LnLstmCell::params`]), head layer 0 (w, b, extra blocks), layer 1 (w, b), output (w, b).
    pub fn values(&self) -> Vec<Vec<f32>> {
        self.params()
            .into_iter()
            .map(|p| match p {
                P::M(t) => fast_vec(t),
                P::V(t) => fast_vec(t),
            })
            .collect()
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.params()
            .into_iter()
            .map(|p| match p {
                P::M(t) => t.shape().0 * t.shape().1,
                P::V(t) => t.shape().0,
            })
            .sum()
    }

    /// Overwrites every parameter from `values` (the order of [`Self::values`]).
    ///
    /// # Errors
    /// A message naming the first tensor whose length differs (or a wrong tensor count).
    pub fn set_values(&mut self, values: &[Vec<f32>]) -> Result<(), String> {
        let lens: Vec<usize> = self.values().iter().map(|v| v.len()).collect();
        if lens.len() != values.len() {
            return Err(format!(
                "{} parameter tensors, expected {}",
                values.len(),
                lens.len()
            ));
        }
        for (i, (l, v)) in lens.iter().zip(values).enumerate() {
            if *l != v.len() {
                return Err(format!(
                    "parameter tensor {i} has {} values, expected {l}",
                    v.len()
                ));
            }
        }
        let mut it = values.iter();
        let mut next = || it.next().map(|v| v.as_slice()).unwrap_or(&[]);
        self.enc.w.copy_from(next());
        self.enc.b.copy_from(next());
        for t in self.lstm.wx.iter_mut().chain(self.lstm.wh.iter_mut()) {
            t.copy_from(next());
        }
        for t in self.lstm.gain.iter_mut().chain(self.lstm.shift.iter_mut()) {
            t.copy_from(next());
        }
        self.lstm.c_gain.copy_from(next());
        self.lstm.c_shift.copy_from(next());
        self.l0.w.copy_from(next());
        self.l0.b.copy_from(next());
        for t in &mut self.l0_extra {
            t.copy_from(next());
        }
        self.l1.w.copy_from(next());
        self.l1.b.copy_from(next());
        self.out.w.copy_from(next());
        self.out.b.copy_from(next());
        Ok(())
    }

    /// A [`Gradients`] with a zero gradient registered for every parameter.
    pub fn alloc_grads(&self) -> Gradients<f32, Cpu> {
        let mut g = Gradients::leaky();
        for p in self.params() {
            // The CPU device cannot fail to allocate short of aborting.
            match p {
                P::M(t) => g.try_alloc_for(t).expect("cpu allocation"),
                P::V(t) => g.try_alloc_for(t).expect("cpu allocation"),
            }
        }
        g
    }

    /// The gradients of every parameter in the order of [`Self::values`] (zero for a
    /// parameter not reached by the loss).
    pub fn read_grads(&self, mut g: Gradients<f32, Cpu>) -> Vec<Vec<f32>> {
        self.params()
            .into_iter()
            .map(|p| match p {
                P::M(t) => {
                    g.try_alloc_for(t).expect("cpu allocation");
                    fast_vec(&g.get(t))
                }
                P::V(t) => {
                    g.try_alloc_for(t).expect("cpu allocation");
                    fast_vec(&g.get(t))
                }
            })
            .collect()
    }

    /// `θ' ← (1 − τ)·θ' + τ·θ` for every parameter (Polyak averaging of a target network).
    pub fn soft_update_from(&mut self, live: &RecNet, tau: f32) {
        let mine = self.values();
        let theirs = live.values();
        let mixed: Vec<Vec<f32>> = mine
            .into_iter()
            .zip(theirs)
            .map(|(a, b)| {
                a.into_iter()
                    .zip(b)
                    .map(|(x, y)| (1.0 - tau) * x + tau * y)
                    .collect()
            })
            .collect();
        // Same network shape by construction.
        self.set_values(&mixed)
            .expect("target and live shapes agree");
    }

    /// The LSTM output `h` over the frames (oldest first).
    ///
    /// # Shapes
    /// `frames[t]`: `[B, frame]` → `[B, lstm]`.
    pub fn features<T: Tape<f32, Cpu>>(&self, frames: Vec<Batch<T>>) -> Batch<T> {
        let xs: Vec<Batch<T>> = frames
            .into_iter()
            .map(|f| self.enc.forward(f).relu())
            .collect();
        // At least one frame by construction (history ≥ 1).
        self.lstm.forward_seq(xs).expect("at least one frame")
    }

    /// The head on LSTM features and the extra blocks.
    ///
    /// # Shapes
    /// `h`: `[B, lstm]`, `extra[k]`: `[B, extra_k]` → `[B, out]`.
    pub fn head<T: Tape<f32, Cpu>>(&self, h: Batch<T>, extra: Vec<Batch<T>>) -> Batch<T> {
        let mut z = self.l0.forward(h);
        for (w, a) in self.l0_extra.iter().zip(extra) {
            z = z + a.matmul(w.retaped::<T>().permute::<(usize, usize), Axes2<1, 0>>());
        }
        let z = self.l1.forward(z.relu()).relu();
        self.out.forward(z)
    }

    /// [`Self::features`] then [`Self::head`].
    pub fn forward<T: Tape<f32, Cpu>>(
        &self,
        frames: Vec<Batch<T>>,
        extra: Vec<Batch<T>>,
    ) -> Batch<T> {
        let h = self.features(frames);
        self.head(h, extra)
    }
}

/// A seed for a sub-component, drawn from a parent generator.
trait NextSeed {
    fn next_u64_seed(&mut self) -> u64;
}

impl NextSeed for ChaCha8Rng {
    fn next_u64_seed(&mut self) -> u64 {
        rand::RngCore::next_u64(self)
    }
}

/// Scales each tensor's gradient so its L2 norm is at most `max_norm` (TensorFlow's
/// `clip_by_norm` per variable); `max_norm ≤ 0` disables clipping. Returns the largest norm
/// before clipping.
pub fn clip_by_norm(grads: &mut [Vec<f32>], max_norm: f64) -> f64 {
    let mut largest = 0.0f64;
    for g in grads.iter_mut() {
        let n = grad_norm(g);
        largest = largest.max(n);
        if max_norm > 0.0 && n > max_norm {
            let s = (max_norm / n) as f32;
            g.iter_mut().for_each(|x| *x *= s);
        }
    }
    largest
}

/// Adam (β₁ 0.9, β₂ 0.999, ε 1e-8, TensorFlow's default placement of ε: `lr_t·m/(√v + ε)`
/// with `lr_t = lr·√(1−β₂ᵗ)/(1−β₁ᵗ)`, [`AdamStep::tensorflow`]) on the flat parameter list of
/// a [`RecNet`]: the learners' Adam rule with e-Divert's per-tensor state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlatAdam {
    /// Learning rate.
    pub lr: f32,
    /// Steps taken.
    pub t: i32,
    /// First moments, per tensor.
    pub m: Vec<Vec<f32>>,
    /// Second moments, per tensor.
    pub v: Vec<Vec<f32>>,
}

impl FlatAdam {
    /// Zero moments shaped like `net`.
    pub fn new(net: &RecNet, lr: f32) -> Self {
        let z: Vec<Vec<f32>> = net.values().iter().map(|v| vec![0.0; v.len()]).collect();
        FlatAdam {
            lr,
            t: 0,
            m: z.clone(),
            v: z,
        }
    }

    /// One step on `net` with gradients `g` (the order of [`RecNet::values`]).
    pub fn step(&mut self, net: &mut RecNet, g: &[Vec<f32>]) {
        self.t += 1;
        let k = AdamStep::tensorflow(self.lr, 0.9, 0.999, 1e-8, self.t);
        let mut p = net.values();
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(&mut self.m).zip(&mut self.v) {
            k.apply(p, g, m, v);
        }
        // The moments were made from this network.
        net.set_values(&p).expect("Adam state fits its network");
    }
}

/// A [`RecNet`] as plain data (checkpoints and policy files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetData {
    /// Sizes.
    pub shape: NetShape,
    /// [`RecNet::values`].
    pub values: Vec<Vec<f32>>,
}

impl NetData {
    /// Captures `net`.
    pub fn of(net: &RecNet) -> Self {
        NetData {
            shape: net.shape,
            values: net.values(),
        }
    }

    /// Rebuilds the network.
    ///
    /// # Errors
    /// Values that do not fit the shape (a message naming the tensor).
    pub fn build(&self, dev: &Cpu) -> Result<RecNet, String> {
        if self.shape.blocks > MAX_BLOCKS {
            return Err(format!("{} extra blocks", self.shape.blocks));
        }
        let mut net = RecNet::new(dev, self.shape, 0);
        net.set_values(&self.values)?;
        Ok(net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn shape(extra: &[usize]) -> NetShape {
        let mut e = [0; MAX_BLOCKS];
        e[..extra.len()].copy_from_slice(extra);
        NetShape {
            frame: 5,
            enc: 4,
            lstm: 3,
            hidden: 6,
            extra: e,
            blocks: extra.len(),
            out: 2,
        }
    }

    fn batch(dev: &Cpu, rng: &mut ChaCha8Rng, b: usize, w: usize) -> Batch {
        dev.tensor_from_vec(
            (0..b * w).map(|_| rng.gen_range(-1.0..1.0)).collect(),
            (b, w),
        )
    }

    #[test]
    fn block_layer_equals_a_dense_layer_on_the_concatenation() {
        let dev = Cpu::default();
        let net = RecNet::new(&dev, shape(&[2, 3]), 5);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let frames: Vec<Batch> = (0..3).map(|_| batch(&dev, &mut rng, 4, 5)).collect();
        let a1 = batch(&dev, &mut rng, 4, 2);
        let a2 = batch(&dev, &mut rng, 4, 3);
        let y = net
            .forward(frames.clone(), vec![a1.clone(), a2.clone()])
            .as_vec();
        // By hand: z0 = [h | a1 | a2]·[W_h | W_a1 | W_a2]ᵀ + b.
        let h = net.features(frames).as_vec();
        let (wh, w1, w2) = (
            net.l0.w.as_vec(),
            net.l0_extra[0].as_vec(),
            net.l0_extra[1].as_vec(),
        );
        let b0 = net.l0.b.as_vec();
        let (a1, a2) = (a1.as_vec(), a2.as_vec());
        let (l1w, l1b, ow, ob) = (
            net.l1.w.as_vec(),
            net.l1.b.as_vec(),
            net.out.w.as_vec(),
            net.out.b.as_vec(),
        );
        for r in 0..4 {
            let x: Vec<f32> = h[r * 3..r * 3 + 3]
                .iter()
                .chain(&a1[r * 2..r * 2 + 2])
                .chain(&a2[r * 3..r * 3 + 3])
                .copied()
                .collect();
            let w = |o: usize| -> Vec<f32> {
                wh[o * 3..o * 3 + 3]
                    .iter()
                    .chain(&w1[o * 2..o * 2 + 2])
                    .chain(&w2[o * 3..o * 3 + 3])
                    .copied()
                    .collect()
            };
            let z0: Vec<f32> = (0..6)
                .map(|o| {
                    let s: f32 = w(o).iter().zip(&x).map(|(a, b)| a * b).sum();
                    (s + b0[o]).max(0.0)
                })
                .collect();
            let z1: Vec<f32> = (0..6)
                .map(|o| {
                    let s: f32 = (0..6).map(|i| l1w[o * 6 + i] * z0[i]).sum();
                    (s + l1b[o]).max(0.0)
                })
                .collect();
            for o in 0..2 {
                let s: f32 = (0..6).map(|i| ow[o * 6 + i] * z1[i]).sum::<f32>() + ob[o];
                assert!((s - y[r * 2 + o]).abs() < 1e-5, "row {r} out {o}");
            }
        }
    }

    #[test]
    fn values_round_trip_soft_update_and_clip() {
        let dev = Cpu::default();
        let a = RecNet::new(&dev, shape(&[2]), 1);
        let mut b = RecNet::new(&dev, shape(&[2]), 2);
        assert_ne!(a.values(), b.values());
        let data = NetData::of(&a);
        let c = data.build(&dev).unwrap();
        assert_eq!(c.values(), a.values());
        assert_eq!(
            a.num_params(),
            a.values().iter().map(|v| v.len()).sum::<usize>()
        );
        let before = b.values();
        b.soft_update_from(&a, 0.25);
        for ((x, y), z) in before.iter().zip(a.values()).zip(b.values()) {
            for i in 0..x.len() {
                assert!((0.75 * x[i] + 0.25 * y[i] - z[i]).abs() < 1e-6);
            }
        }
        let mut short = a.values();
        short[3].pop();
        assert!(b.set_values(&short).unwrap_err().contains("tensor 3"));
        let mut g = vec![vec![3.0, 4.0], vec![0.1, 0.0]];
        let n = clip_by_norm(&mut g, 0.5);
        assert!((n - 5.0).abs() < 1e-12);
        assert!((g[0][0] - 0.3).abs() < 1e-6 && (g[0][1] - 0.4).abs() < 1e-6);
        assert_eq!(
            g[1],
            vec![0.1, 0.0],
            "a tensor under the limit is left alone"
        );
    }

    #[test]
    fn gradients_reach_every_parameter_and_adam_descends() {
        let dev = Cpu::default();
        let mut net = RecNet::new(&dev, shape(&[2]), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let frames: Vec<Batch> = (0..3).map(|_| batch(&dev, &mut rng, 8, 5)).collect();
        let a = batch(&dev, &mut rng, 8, 2);
        let target = batch(&dev, &mut rng, 8, 2);
        let mut opt = FlatAdam::new(&net, 1e-2);
        let loss_of = |net: &RecNet| -> (f32, Vec<Vec<f32>>) {
            let g = net.alloc_grads();
            let mut fr: Vec<Batch<OwnedTape<f32, Cpu>>> = Vec::new();
            for (i, f) in frames.iter().enumerate() {
                fr.push(if i == 0 {
                    f.clone().traced(g.clone())
                } else {
                    f.clone().retaped()
                });
            }
            let y = net.forward(fr, vec![a.clone().retaped()]);
            let loss = (y - target.clone()).square().mean();
            let v = loss.array();
            (v, net.read_grads(loss.backward()))
        };
        let (first, g) = loss_of(&net);
        assert!(
            g.iter().all(|t| t.iter().any(|&x| x != 0.0)),
            "a dead parameter"
        );
        let mut last = first;
        for _ in 0..100 {
            let (l, g) = loss_of(&net);
            opt.step(&mut net, &g);
            last = l;
        }
        assert!(last < 0.2 * first, "{first} → {last}");
    }
}
