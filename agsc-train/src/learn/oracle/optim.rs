//! Adam for the runtime-shaped networks of [`nets`](super::nets) (PyTorch semantics, no weight
//! decay), operating on flat [`NetGrads`].

use super::nets::{NetGrads, Network};

/// Adam hyper-parameters (docs/algorithms.md §0: lr 2e-4 for actors and critics, betas 0.9 / 0.999,
/// eps 1e-8).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamSettings {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay β₁.
    pub beta1: f32,
    /// Second-moment decay β₂.
    pub beta2: f32,
    /// Denominator epsilon.
    pub eps: f32,
}

impl Default for AdamSettings {
    fn default() -> Self {
        Self {
            lr: 2e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam state for one network: `m`, `v` and the step count.
#[derive(Debug, Clone)]
pub struct NetAdam {
    /// Hyper-parameters.
    pub cfg: AdamSettings,
    t: i32,
    m: NetGrads,
    v: NetGrads,
    scratch: Vec<f32>,
}

impl NetAdam {
    /// Fresh state (zero moments) shaped like `net`.
    pub fn new(net: &impl Network, cfg: AdamSettings) -> Self {
        Self {
            cfg,
            t: 0,
            m: NetGrads::zeros(net),
            v: NetGrads::zeros(net),
            scratch: Vec::new(),
        }
    }

    /// Number of steps taken.
    pub fn steps(&self) -> i32 {
        self.t
    }

    /// One Adam step: `p ← p − lr·m̂ / (√v̂ + eps)` with bias-corrected moments.
    ///
    /// Panics if `g` is not shaped like the network this state was made for.
    pub fn step(&mut self, net: &mut impl Network, g: &NetGrads) {
        self.t += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.t);
        let bc2_sqrt = (1.0 - c.beta2.powi(self.t)).sqrt();
        let step_size = c.lr / bc1;
        let layers = net.layers_mut();
        assert_eq!(layers.len(), g.layers.len(), "gradient layer count");
        for (i, layer) in layers.into_iter().enumerate() {
            for part in 0..2 {
                let (gv, mv, vv) = if part == 0 {
                    (
                        &g.layers[i].0,
                        &mut self.m.layers[i].0,
                        &mut self.v.layers[i].0,
                    )
                } else {
                    (
                        &g.layers[i].1,
                        &mut self.m.layers[i].1,
                        &mut self.v.layers[i].1,
                    )
                };
                assert_eq!(gv.len(), mv.len(), "gradient layer size");
                self.scratch.resize(gv.len(), 0.0);
                if part == 0 {
                    layer.w.copy_into(&mut self.scratch);
                } else {
                    layer.b.copy_into(&mut self.scratch);
                }
                for (((p, &gi), mi), vi) in self.scratch.iter_mut().zip(gv).zip(mv).zip(vv) {
                    *mi = c.beta1 * *mi + (1.0 - c.beta1) * gi;
                    *vi = c.beta2 * *vi + (1.0 - c.beta2) * gi * gi;
                    let denom = vi.sqrt() / bc2_sqrt + c.eps;
                    *p -= step_size * *mi / denom;
                }
                if part == 0 {
                    layer.w.copy_from(&self.scratch);
                } else {
                    layer.b.copy_from(&self.scratch);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::oracle::nets::Activation;
    use crate::learn::oracle::nets::{Dense, HeadNet, Network, Trunk};
    use dfdx::prelude::*;

    /// 1-1-1-1 network with all weights 0 except the ones written below.
    fn tiny(dev: &Cpu) -> HeadNet {
        let d = |w: f32, b: f32| Dense::from_row_major(dev, 1, 1, &[w], &[b]).unwrap();
        HeadNet {
            trunk: Trunk {
                l0: d(1.0, 0.0),
                l1: d(-2.0, 0.5),
                activation: Activation::Tanh,
            },
            head: d(3.0, 0.0),
        }
    }

    #[test]
    fn two_adam_steps_match_hand_computation() {
        let dev = Cpu::default();
        let mut net = tiny(&dev);
        let cfg = AdamSettings {
            lr: 0.01,
            ..AdamSettings::default()
        };
        let mut opt = NetAdam::new(&net, cfg);
        let g = |x: f32| NetGrads {
            layers: vec![
                (vec![x], vec![-x]),
                (vec![0.0], vec![0.0]),
                (vec![2.0 * x], vec![0.0]),
            ],
        };
        opt.step(&mut net, &g(1.0));
        // Step 1: m̂ = g, v̂ = g², so every parameter with g ≠ 0 moves by −lr·sign(g).
        let e = net.export();
        assert!((e[0].weight[0] - 0.99).abs() < 1e-7);
        assert!((e[0].bias[0] - 0.01).abs() < 1e-7);
        assert_eq!(e[1].weight[0], -2.0);
        assert!((e[2].weight[0] - 2.99).abs() < 1e-6);
        opt.step(&mut net, &g(0.5));
        // Step 2 for l0.w (g = 1 then 0.5): m = 0.14, v = 0.001249,
        // m̂ = 0.14/0.19 = 0.7368421, v̂ = 0.001249/0.001999 = 0.6248124, √v̂ = 0.7904507,
        // step = 0.01·0.7368421/0.7904507 = 0.00932180.
        let e = net.export();
        assert!(
            (e[0].weight[0] - (0.99 - 0.009_321_8)).abs() < 1e-6,
            "{}",
            e[0].weight[0]
        );
        assert!((e[0].bias[0] - (0.01 + 0.009_321_8)).abs() < 1e-6);
        assert_eq!(opt.steps(), 2);
    }

    #[test]
    fn adam_descends_a_regression_loss() {
        let dev = Cpu::default();
        let mut net = crate::learn::oracle::nets::critic(&dev, 3, 8, 5);
        let mut opt = NetAdam::new(
            &net,
            AdamSettings {
                lr: 1e-2,
                ..AdamSettings::default()
            },
        );
        let x: Tn2 = dev.tensor_from_vec(vec![0.1, 0.2, 0.3, -0.5, 0.4, 0.0], (2, 3));
        let y: Tn1 = dev.tensor_from_vec(vec![1.0, -1.0], (2,));
        let loss_of = |net: &HeadNet| {
            (net.forward_flat(x.clone()) - y.clone())
                .square()
                .mean()
                .array()
        };
        let first = loss_of(&net);
        for _ in 0..200 {
            let pred = net.forward_flat(x.trace(net.alloc_grads()));
            let loss = (pred - y.clone()).square().mean();
            let g = NetGrads::collect(&net, &loss.backward());
            opt.step(&mut net, &g);
        }
        let last = loss_of(&net);
        assert!(last < 0.01 * first, "{first} → {last}");
    }

    type Tn2 = crate::baselines::edivert::tensor::Tn<(usize, usize)>;
    type Tn1 = crate::baselines::edivert::tensor::Tn<(usize,)>;
}
