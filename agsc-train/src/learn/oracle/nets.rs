//! The networks of docs/algorithms.md §3 on dfdx, for the gradient oracle (the learners' are the
//! fused banks of [`crate::learn::mlp`]): UAV Beta actor, UGV categorical actor, critic and the
//! i-EOI identity classifier, with runtime input size, width and output size, two hidden layers.
//!
//! All layers are e-Divert's [`Dense`] (fully connected, weight stored row-major `[out][in]` as
//! in PyTorch, initialised U(−1/√fan_in, 1/√fan_in) for weight and bias from a seed). dfdx
//! 0.13's `Linear` fixes its sizes at compile time, so this module keeps runtime-shaped tensors
//! and pairs them with the flat gradient container [`NetGrads`]. Hidden `tanh` layers use
//! [`fast_tanh`]. Exports are the learners' [`LayerExport`]s, so a dfdx network can be loaded
//! into a bank or written as a policy blob.
//!
//! Default sizes (U = G = 2, I = 100 PoIs → obs dim `4U + 4G + 3I` = 316, width 150, 10 UGV
//! actions, K = 4 agents): 70,804 / 71,710 / 70,351 / 57,604 parameters.
//!
//! # Gradients
//! ```text
//! let x = obs.trace(net.alloc_grads());      // [B, obs] with a tape
//! let loss = some_loss(net.forward(x));       // 0-d tensor
//! let g = NetGrads::collect(&net, &loss.backward());
//! ```
//! [`Network::alloc_grads`] pre-registers every parameter, so a parameter that did not take part
//! in the loss gets a zero gradient instead of a panic.

use dfdx::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::dist::beta_params;
use crate::baselines::edivert::tensor::{fan, Tn};
pub use crate::baselines::edivert::tensor::{Batch, Dense};
pub use crate::learn::mlp::{Activation, LayerExport};
use crate::learn::{check_len, LearnError};

/// A copy of `l` with freshly allocated tensors (new tensor ids), e.g. for a θ_old snapshot,
/// whose gradients must never mix with those of the live network.
fn snapshot_dense(l: &Dense) -> Dense {
    let dev = l.w.device().clone();
    Dense {
        w: dev.tensor_from_vec(l.w.as_vec(), *l.w.shape()),
        b: dev.tensor_from_vec(l.b.as_vec(), *l.b.shape()),
    }
}

/// `tanh(x)` computed as `2σ(2x) − 1`: dfdx's CPU `tanh` goes through libm `tanhf` and costs
/// ≈ 11 ns per element (≈ 100 µs for a 64×150 activation, as much as the 316→150 matmul),
/// the sigmoid form ≈ 2.5 ns. Mathematically identical; the f32 result differs from `tanhf` by
/// at most ≈ 1e-7 absolute (the subtraction loses relative precision near 0 only).
pub fn fast_tanh<S: Shape, T: Tape<f32, Cpu>>(x: Tn<S, T>) -> Tn<S, T> {
    (x * 2.0).sigmoid() * 2.0 - 1.0
}

fn act<T: Tape<f32, Cpu>>(x: Batch<T>, a: Activation) -> Batch<T> {
    match a {
        Activation::Tanh => fast_tanh(x),
        Activation::Relu => x.relu(),
        Activation::Identity => x,
    }
}

/// What every network offers: its layers in a fixed order (the order of [`NetGrads`] and of
/// exports), parameter counting, gradient allocation and export.
pub trait Network {
    /// The layers in their fixed order.
    fn layers(&self) -> Vec<&Dense>;
    /// The layers in the same order, mutably.
    fn layers_mut(&mut self) -> Vec<&mut Dense>;
    /// Names and following activations of the layers, in the same order.
    fn layer_info(&self) -> Vec<(&'static str, Activation)>;

    /// Total number of parameters.
    fn num_params(&self) -> usize {
        self.layers().iter().map(|l| l.num_params()).sum()
    }

    /// A [`Gradients`] object with a zero gradient registered for every parameter; trace the
    /// input batch with it.
    fn alloc_grads(&self) -> Gradients<f32, Cpu> {
        let mut g = Gradients::leaky();
        for l in self.layers() {
            // The CPU device cannot fail to allocate short of aborting.
            g.try_alloc_for(&l.w).expect("cpu allocation");
            g.try_alloc_for(&l.b).expect("cpu allocation");
        }
        g
    }

    /// Every layer's weights (row-major `[out][in]`) and bias, in layer order.
    fn export(&self) -> Vec<LayerExport> {
        self.layers()
            .into_iter()
            .zip(self.layer_info())
            .map(|(l, (name, activation))| LayerExport {
                name,
                inp: l.inp(),
                out: l.out(),
                activation,
                weight: l.w.as_vec(),
                bias: l.b.as_vec(),
            })
            .collect()
    }

    /// Overwrites the parameters from exported layers (e.g. a checkpoint).
    ///
    /// # Errors
    /// [`LearnError::Shape`] if the number of layers or any layer size differs.
    fn import(&mut self, layers: &[LayerExport]) -> Result<(), LearnError> {
        let mut mine = self.layers_mut();
        check_len("layers", mine.len(), layers.len())?;
        for (l, e) in mine.iter_mut().zip(layers) {
            check_len("weight", l.inp() * l.out(), e.weight.len())?;
            check_len("bias", l.out(), e.bias.len())?;
            check_len("input width", l.inp(), e.inp)?;
        }
        for (l, e) in mine.iter_mut().zip(layers) {
            l.w.copy_from(&e.weight);
            l.b.copy_from(&e.bias);
        }
        Ok(())
    }
}

/// Two-layer hidden trunk `in → h (act) → h (act)` shared by actors and critics.
#[derive(Debug, Clone)]
pub struct Trunk {
    /// First layer `[h, in]`.
    pub l0: Dense,
    /// Second layer `[h, h]`.
    pub l1: Dense,
    /// Hidden activation.
    pub activation: Activation,
}

impl Trunk {
    fn init(dev: &Cpu, inp: usize, h: usize, a: Activation, rng: &mut ChaCha8Rng) -> Self {
        Self {
            l0: Dense::init(dev, inp, h, rng),
            l1: Dense::init(dev, h, h, rng),
            activation: a,
        }
    }

    /// # Shapes
    /// `[B, in]` → `[B, h]`.
    pub fn forward<T: Tape<f32, Cpu>>(&self, x: Batch<T>) -> Batch<T> {
        let h = act(self.l0.forward(x), self.activation);
        act(self.l1.forward(h), self.activation)
    }

    fn snapshot(&self) -> Self {
        Self {
            l0: snapshot_dense(&self.l0),
            l1: snapshot_dense(&self.l1),
            activation: self.activation,
        }
    }
}

/// UAV actor (Beta policy): `obs → h tanh → h tanh`, then heads `h → A` for α and β with
/// `α = softplus(h_α) + 1`, `β = softplus(h_β) + 1` (A = 2: heading and speed).
#[derive(Debug, Clone)]
pub struct UavActor {
    /// Hidden trunk.
    pub trunk: Trunk,
    /// α head `[A, h]`.
    pub alpha: Dense,
    /// β head `[A, h]`.
    pub beta: Dense,
}

impl UavActor {
    /// New actor from a seed (deterministic: same seed, same weights).
    pub fn new(dev: &Cpu, obs_dim: usize, width: usize, act_dim: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let trunk = Trunk::init(dev, obs_dim, width, Activation::Tanh, &mut rng);
        let alpha = Dense::init(dev, width, act_dim, &mut rng);
        let beta = Dense::init(dev, width, act_dim, &mut rng);
        Self { trunk, alpha, beta }
    }

    /// Beta parameters (α, β), both ≥ 1.
    ///
    /// # Shapes
    /// `x`: `[B, obs]` → (`[B, A]`, `[B, A]`).
    pub fn forward<T: Tape<f32, Cpu>>(&self, x: Batch<T>) -> (Batch<T>, Batch<T>) {
        let (h, hp) = fan(self.trunk.forward(x));
        let a = beta_params(self.alpha.forward(h));
        let b = beta_params(self.beta.forward(hp.retaped::<T>()));
        (a, b)
    }

    /// Deep copy with new tensor ids (every layer copied into fresh tensors).
    pub fn snapshot(&self) -> Self {
        Self {
            trunk: self.trunk.snapshot(),
            alpha: snapshot_dense(&self.alpha),
            beta: snapshot_dense(&self.beta),
        }
    }
}

impl Network for UavActor {
    fn layers(&self) -> Vec<&Dense> {
        vec![&self.trunk.l0, &self.trunk.l1, &self.alpha, &self.beta]
    }
    fn layers_mut(&mut self) -> Vec<&mut Dense> {
        vec![
            &mut self.trunk.l0,
            &mut self.trunk.l1,
            &mut self.alpha,
            &mut self.beta,
        ]
    }
    fn layer_info(&self) -> Vec<(&'static str, Activation)> {
        let a = self.trunk.activation;
        vec![
            ("trunk.0", a),
            ("trunk.1", a),
            ("alpha", Activation::Identity),
            ("beta", Activation::Identity),
        ]
    }
}

/// A trunk followed by one linear head: the UGV actor (head = action logits), the critic
/// (head width 1) and, with ReLU, the EOI classifier (head = per-agent logits).
#[derive(Debug, Clone)]
pub struct HeadNet {
    /// Hidden trunk.
    pub trunk: Trunk,
    /// Output head `[out, h]`.
    pub head: Dense,
}

impl HeadNet {
    /// New network from a seed (deterministic).
    pub fn new(
        dev: &Cpu,
        inp: usize,
        width: usize,
        out: usize,
        hidden: Activation,
        seed: u64,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let trunk = Trunk::init(dev, inp, width, hidden, &mut rng);
        let head = Dense::init(dev, width, out, &mut rng);
        Self { trunk, head }
    }

    /// Raw head output (logits or value).
    ///
    /// # Shapes
    /// `x`: `[B, in]` → `[B, out]`.
    pub fn forward<T: Tape<f32, Cpu>>(&self, x: Batch<T>) -> Batch<T> {
        self.head.forward(self.trunk.forward(x))
    }

    /// Head output flattened to one value per row (for width-1 heads: the critic's V).
    ///
    /// # Shapes
    /// `x`: `[B, in]` → `[B·out]`.
    pub fn forward_flat<T: Tape<f32, Cpu>>(&self, x: Batch<T>) -> Tn<(usize,), T> {
        let y = self.forward(x);
        let n = y.shape().0 * y.shape().1;
        y.reshape_like(&(n,))
    }

    /// Deep copy with new tensor ids (every layer copied into fresh tensors).
    pub fn snapshot(&self) -> Self {
        Self {
            trunk: self.trunk.snapshot(),
            head: snapshot_dense(&self.head),
        }
    }
}

impl Network for HeadNet {
    fn layers(&self) -> Vec<&Dense> {
        vec![&self.trunk.l0, &self.trunk.l1, &self.head]
    }
    fn layers_mut(&mut self) -> Vec<&mut Dense> {
        vec![&mut self.trunk.l0, &mut self.trunk.l1, &mut self.head]
    }
    fn layer_info(&self) -> Vec<(&'static str, Activation)> {
        let a = self.trunk.activation;
        vec![
            ("trunk.0", a),
            ("trunk.1", a),
            ("head", Activation::Identity),
        ]
    }
}

/// UGV actor: `obs → h tanh → h tanh → n_actions` logits (softmax / mask in
/// [`CategoricalMask`](super::dist::CategoricalMask)).
pub fn ugv_actor(dev: &Cpu, obs_dim: usize, width: usize, n_actions: usize, seed: u64) -> HeadNet {
    HeadNet::new(dev, obs_dim, width, n_actions, Activation::Tanh, seed)
}

/// Critic: `obs → h tanh → h tanh → 1` (linear value).
pub fn critic(dev: &Cpu, obs_dim: usize, width: usize, seed: u64) -> HeadNet {
    HeadNet::new(dev, obs_dim, width, 1, Activation::Tanh, seed)
}

/// EOI classifier p_μ: `obs → h ReLU → h ReLU → K` logits (softmax over the K agents;
/// docs/algorithms.md §3.3 uses h = 128).
pub fn eoi_classifier(
    dev: &Cpu,
    obs_dim: usize,
    width: usize,
    agents: usize,
    seed: u64,
) -> HeadNet {
    HeadNet::new(dev, obs_dim, width, agents, Activation::Relu, seed)
}

/// Flat per-layer gradients of a [`Network`], in [`Network::layers`] order: `(dW, db)` with dW
/// row-major `[out][in]`.
#[derive(Debug, Clone, PartialEq)]
pub struct NetGrads {
    /// `(weight gradient, bias gradient)` per layer.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl NetGrads {
    /// Zero gradients shaped like `net`.
    pub fn zeros(net: &impl Network) -> Self {
        Self {
            layers: net
                .layers()
                .iter()
                .map(|l| (vec![0.0; l.inp() * l.out()], vec![0.0; l.out()]))
                .collect(),
        }
    }

    /// Reads the gradients of `net`'s parameters out of a backward pass.
    ///
    /// Panics if a parameter has no entry: trace the input with [`Network::alloc_grads`].
    pub fn collect(net: &impl Network, g: &Gradients<f32, Cpu>) -> Self {
        Self {
            layers: net
                .layers()
                .iter()
                .map(|l| (g.get(&l.w).as_vec(), g.get(&l.b).as_vec()))
                .collect(),
        }
    }

    /// Like [`Self::collect`], reusing this container's buffers (it must be shaped like `net`,
    /// e.g. from [`Self::zeros`]).
    ///
    /// Panics if a parameter has no entry or the layouts differ.
    pub fn collect_into(&mut self, net: &impl Network, g: &Gradients<f32, Cpu>) {
        let layers = net.layers();
        assert_eq!(layers.len(), self.layers.len(), "layer count");
        for (l, (w, b)) in layers.iter().zip(&mut self.layers) {
            g.get(&l.w).copy_into(w);
            g.get(&l.b).copy_into(b);
        }
    }

    /// All gradient values (weights and biases of all layers).
    pub fn values(&self) -> impl Iterator<Item = &f32> {
        self.layers.iter().flat_map(|(w, b)| w.iter().chain(b))
    }

    /// Global L2 norm over all values (accumulated in f64).
    pub fn l2_norm(&self) -> f64 {
        self.values()
            .map(|&x| (x as f64) * (x as f64))
            .sum::<f64>()
            .sqrt()
    }

    /// Multiplies every value by `s`.
    pub fn scale(&mut self, s: f32) {
        for (w, b) in &mut self.layers {
            w.iter_mut().chain(b.iter_mut()).for_each(|x| *x *= s);
        }
    }

    /// Dot product `Σ self·other` over all values (accumulated in f64).
    ///
    /// Panics if the two have different layouts.
    pub fn dot(&self, other: &NetGrads) -> f64 {
        assert_eq!(self.layers.len(), other.layers.len(), "layer count");
        self.layers
            .iter()
            .zip(&other.layers)
            .map(|((w1, b1), (w2, b2))| {
                assert_eq!((w1.len(), b1.len()), (w2.len(), b2.len()), "layer size");
                w1.iter()
                    .zip(w2)
                    .chain(b1.iter().zip(b2))
                    .map(|(a, b)| *a as f64 * *b as f64)
                    .sum::<f64>()
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OBS: usize = 4 * 2 + 4 * 2 + 3 * 100;

    #[test]
    fn parameter_counts_match_the_spec() {
        let dev = Cpu::default();
        assert_eq!(OBS, 316);
        assert_eq!(UavActor::new(&dev, OBS, 150, 2, 0).num_params(), 70_804);
        assert_eq!(ugv_actor(&dev, OBS, 150, 10, 0).num_params(), 71_710);
        assert_eq!(critic(&dev, OBS, 150, 0).num_params(), 70_351);
        assert_eq!(eoi_classifier(&dev, OBS, 128, 4, 0).num_params(), 57_604);
    }

    #[test]
    fn init_is_deterministic_and_bounded() {
        let dev = Cpu::default();
        let a = UavActor::new(&dev, 20, 7, 2, 42).export();
        let b = UavActor::new(&dev, 20, 7, 2, 42).export();
        let c = UavActor::new(&dev, 20, 7, 2, 43).export();
        assert_eq!(a, b);
        assert_ne!(a[0].weight, c[0].weight);
        for l in &a {
            let bound = 1.0 / (l.inp as f32).sqrt();
            assert!(l.weight.iter().chain(&l.bias).all(|x| x.abs() <= bound));
            // Not degenerate: the values spread over most of the interval.
            let max = l.weight.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            assert!(max > 0.5 * bound);
        }
        let names: Vec<_> = a.iter().map(|l| (l.name, l.inp, l.out)).collect();
        assert_eq!(
            names,
            [
                ("trunk.0", 20, 7),
                ("trunk.1", 7, 7),
                ("alpha", 7, 2),
                ("beta", 7, 2)
            ]
        );
    }

    /// A row-major `[out][in]` reference forward written with plain loops.
    fn reference_forward(layers: &[LayerExport], x: &[f64]) -> Vec<f64> {
        let mut h = x.to_vec();
        for l in layers {
            let mut y = vec![0.0; l.out];
            for (o, yo) in y.iter_mut().enumerate() {
                let mut s = l.bias[o] as f64;
                for (i, hi) in h.iter().enumerate() {
                    s += l.weight[o * l.inp + i] as f64 * hi;
                }
                *yo = match l.activation {
                    Activation::Tanh => s.tanh(),
                    Activation::Relu => s.max(0.0),
                    Activation::Identity => s,
                };
            }
            h = y;
        }
        h
    }

    #[test]
    fn forward_matches_row_major_reference() {
        let dev = Cpu::default();
        let x: Vec<f32> = (0..2 * 6)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0)
            .collect();
        let xb = dev.tensor_from_vec(x.clone(), (2, 6));
        for net in [
            ugv_actor(&dev, 6, 5, 3, 1),
            critic(&dev, 6, 5, 2),
            eoi_classifier(&dev, 6, 5, 4, 3),
        ] {
            let got = net.forward(xb.clone()).as_vec();
            let e = net.export();
            let out = e.last().unwrap().out;
            for r in 0..2 {
                let xr: Vec<f64> = x[r * 6..(r + 1) * 6].iter().map(|&v| v as f64).collect();
                let want = reference_forward(&e, &xr);
                for o in 0..out {
                    assert!((got[r * out + o] as f64 - want[o]).abs() < 1e-5);
                }
            }
        }
        let uav = UavActor::new(&dev, 6, 5, 2, 4);
        let (a, b) = uav.forward(xb.clone());
        let (a, b) = (a.as_vec(), b.as_vec());
        let e = uav.export();
        for r in 0..2 {
            let xr: Vec<f64> = x[r * 6..(r + 1) * 6].iter().map(|&v| v as f64).collect();
            let ha = reference_forward(&[e[0].clone(), e[1].clone(), e[2].clone()], &xr);
            let hb = reference_forward(&[e[0].clone(), e[1].clone(), e[3].clone()], &xr);
            for d in 0..2 {
                let sp = |v: f64| 1.0 + (1.0 + v.exp()).ln();
                assert!((a[r * 2 + d] as f64 - sp(ha[d])).abs() < 1e-5);
                assert!((b[r * 2 + d] as f64 - sp(hb[d])).abs() < 1e-5);
                assert!(a[r * 2 + d] >= 1.0 && b[r * 2 + d] >= 1.0);
            }
        }
    }

    /// Loss = Σ α + 2·Σ β over a batch; autodiff gradients vs central differences (f64 reference
    /// forward) for a sample of weights in every layer, including both heads of the shared trunk.
    #[test]
    fn gradients_match_finite_differences() {
        let dev = Cpu::default();
        let uav = UavActor::new(&dev, 4, 3, 2, 9);
        let x: Vec<f32> = vec![0.5, -1.0, 0.25, 2.0, -0.3, 0.8, 1.5, -0.6];
        let xb = dev.tensor_from_vec(x.clone(), (2, 4));
        let (a, b) = uav.forward(xb.trace(uav.alloc_grads()));
        let loss = a.sum::<(), _>() + (b * 2.0).sum::<(), _>();
        let g = NetGrads::collect(&uav, &loss.backward());
        let loss_ref = |e: &[LayerExport]| {
            let sp = |v: f64| 1.0 + (1.0 + v.exp()).ln();
            let mut s = 0.0;
            for r in 0..2 {
                let xr: Vec<f64> = x[r * 4..(r + 1) * 4].iter().map(|&v| v as f64).collect();
                let ha = reference_forward(&[e[0].clone(), e[1].clone(), e[2].clone()], &xr);
                let hb = reference_forward(&[e[0].clone(), e[1].clone(), e[3].clone()], &xr);
                s += ha.iter().map(|&v| sp(v)).sum::<f64>()
                    + 2.0 * hb.iter().map(|&v| sp(v)).sum::<f64>();
            }
            s
        };
        let base = uav.export();
        for (li, l) in base.iter().enumerate() {
            for wi in [0, l.weight.len() / 2, l.weight.len() - 1] {
                let h = 1e-3f32;
                let mut plus = base.clone();
                plus[li].weight[wi] += h;
                let mut minus = base.clone();
                minus[li].weight[wi] -= h;
                let fd = (loss_ref(&plus) - loss_ref(&minus)) / (2.0 * h as f64);
                let got = g.layers[li].0[wi] as f64;
                assert!(
                    (got - fd).abs() < 1e-3 * fd.abs().max(0.1),
                    "layer {li} w{wi}: {got} vs {fd}"
                );
            }
            let bi = l.bias.len() - 1;
            let mut plus = base.clone();
            plus[li].bias[bi] += 1e-3;
            let mut minus = base.clone();
            minus[li].bias[bi] -= 1e-3;
            let fd = (loss_ref(&plus) - loss_ref(&minus)) / 2e-3;
            let got = g.layers[li].1[bi] as f64;
            assert!(
                (got - fd).abs() < 1e-3 * fd.abs().max(0.1),
                "layer {li} b: {got} vs {fd}"
            );
        }
    }

    #[test]
    fn unused_parameters_get_zero_gradients() {
        let dev = Cpu::default();
        let uav = UavActor::new(&dev, 4, 3, 2, 9);
        let xb = dev.tensor_from_vec(vec![0.1f32; 4], (1, 4));
        let (a, _b) = uav.forward(xb.trace(uav.alloc_grads()));
        let g = NetGrads::collect(&uav, &a.sum::<(), _>().backward());
        assert!(g.layers[3]
            .0
            .iter()
            .chain(&g.layers[3].1)
            .all(|&v| v == 0.0));
        assert!(g.layers[2].0.iter().any(|&v| v != 0.0));
    }

    #[test]
    fn export_import_round_trip_and_snapshot_independence() {
        let dev = Cpu::default();
        let src = critic(&dev, 5, 4, 1);
        let mut dst = critic(&dev, 5, 4, 2);
        let snap = dst.snapshot();
        assert_ne!(src.export(), dst.export());
        dst.import(&src.export()).unwrap();
        assert_eq!(src.export(), dst.export());
        assert_ne!(snap.export(), dst.export());
        let wrong = critic(&dev, 6, 4, 1).export();
        assert!(matches!(dst.import(&wrong), Err(LearnError::Shape { .. })));
        assert!(matches!(
            Dense::from_row_major(&dev, 2, 3, &[0.0; 5], &[0.0; 3]),
            Err(LearnError::Shape { .. })
        ));
    }

    #[test]
    fn fast_tanh_matches_tanh_and_its_gradient() {
        let dev = Cpu::default();
        let xs = [-30.0f32, -3.0, -0.7, -1e-3, 0.0, 2e-4, 0.4, 1.5, 9.0, 40.0];
        let x = dev.tensor(xs);
        let y = fast_tanh(x.leaky_trace());
        let v = y.retaped::<NoneTape>().array();
        let g = y.sum().backward().get(&x).array();
        for i in 0..xs.len() {
            let t = (xs[i] as f64).tanh();
            assert!(
                (v[i] as f64 - t).abs() < 2e-7,
                "tanh({}) {} vs {t}",
                xs[i],
                v[i]
            );
            assert!(
                (g[i] as f64 - (1.0 - t * t)).abs() < 1e-6,
                "tanh'({})",
                xs[i]
            );
        }
    }

    #[test]
    fn collect_into_reuses_buffers_with_the_same_values() {
        let dev = Cpu::default();
        let net = critic(&dev, 5, 4, 8);
        let x: Batch = dev.tensor_from_vec((0..10).map(|i| i as f32 * 0.1).collect(), (2, 5));
        let loss = net
            .forward_flat(x.trace(net.alloc_grads()))
            .square()
            .sum::<(), _>();
        let g = loss.backward();
        let mut buf = NetGrads::zeros(&net);
        buf.collect_into(&net, &g);
        assert_eq!(buf, NetGrads::collect(&net, &g));
        assert!(buf.l2_norm() > 0.0);
    }

    #[test]
    fn grad_container_arithmetic() {
        let mut g = NetGrads {
            layers: vec![(vec![3.0, 0.0], vec![4.0]), (vec![0.0], vec![0.0])],
        };
        assert!((g.l2_norm() - 5.0).abs() < 1e-12);
        let h = NetGrads {
            layers: vec![(vec![1.0, 2.0], vec![-1.0]), (vec![5.0], vec![1.0])],
        };
        assert!((g.dot(&h) - (3.0 - 4.0)).abs() < 1e-12);
        g.scale(0.5);
        assert_eq!(g.layers[0], (vec![1.5, 0.0], vec![2.0]));
    }
}
