//! Shared fixtures: small blobs for exhaustive corruption tests, and an independent reference
//! forward pass in `f64`.

#![allow(dead_code)]

use agsc_core::blob::{crc32, Activation, AgentId, AgentKind, Dims, CRC_LEN};
use agsc_infer::host::{ActorSpec, BlobSpec, DenseSpec, HeadSpec, RoadSpec, SplitMix64};

/// A small scenario: 1 UAV + 1 UGV, 3 PoIs (obs_dim 17), 3 UGV actions, 4 road nodes, and a
/// `17 → hidden… → head` actor for agent 0 (UAV) or 1 (UGV).
pub fn small_spec(kind: AgentKind, seed: u64, hidden: &[usize]) -> BlobSpec {
    let mut spec = BlobSpec::example(kind, seed);
    let mut rng = SplitMix64(seed ^ 0xA5A5);
    spec.dims = Dims {
        num_uav: 1,
        num_ugv: 1,
        num_poi: 3,
        num_subchannel: 3,
        obs_dim: 17,
        ugv_actions: 3,
    };
    spec.agent = AgentId {
        index: if kind == AgentKind::Uav { 0 } else { 1 },
        kind,
    };
    spec.pois = vec![[10.0, 20.0], [300.5, 400.25], [1000.0, 1500.0]];
    spec.actor = ActorSpec::random(kind, 17, hidden, 3, &mut rng);
    spec.road = (kind == AgentKind::Ugv).then(|| RoadSpec {
        nodes: vec![[0.0, 0.0], [100.0, 0.0], [0.0, 100.0], [100.0, 100.0]],
        candidates: (0u16..4)
            .map(|n| {
                vec![
                    (n, 0.0),
                    ((n + 1) % 4, 120.0),
                    ((n + 2) % 4, if n == 3 { f32::INFINITY } else { 150.0 }),
                ]
            })
            .collect(),
    });
    spec
}

/// Replaces the CRC trailer of `bytes` with the CRC of the (possibly edited) body.
pub fn reseal(bytes: &mut [u8]) {
    let n = bytes.len() - CRC_LEN;
    let crc = crc32(&bytes[..n]);
    bytes[n..].copy_from_slice(&crc.to_le_bytes());
}

/// Independent reference: one dense layer in `f64`.
pub fn reference_dense(layer: &DenseSpec, x: &[f64]) -> Vec<f64> {
    assert_eq!(x.len(), layer.in_dim);
    (0..layer.out_dim)
        .map(|o| {
            let mut sum = f64::from(layer.bias[o]);
            for (i, &xi) in x.iter().enumerate() {
                sum += f64::from(layer.weights[o * layer.in_dim + i]) * xi;
            }
            match layer.activation {
                Activation::Identity => sum,
                Activation::Tanh => sum.tanh(),
                Activation::Relu => sum.max(0.0),
            }
        })
        .collect()
}

/// Independent reference: raw head outputs (`[h_α, h_β]` or logits) in `f64`.
pub fn reference_head_outputs(actor: &ActorSpec, obs: &[f32]) -> Vec<f64> {
    let mut h: Vec<f64> = obs.iter().map(|&v| f64::from(v)).collect();
    for layer in &actor.trunk {
        h = reference_dense(layer, &h);
    }
    match &actor.head {
        HeadSpec::BetaMean { alpha, beta } | HeadSpec::BetaCircularMean { alpha, beta } => {
            let mut out = reference_dense(alpha, &h);
            out.extend(reference_dense(beta, &h));
            out
        }
        HeadSpec::MaskedArgmax { logits } => reference_dense(logits, &h),
    }
}

/// Independent reference: Beta mean from pre-softplus α/β outputs.
pub fn reference_beta_mean(h_alpha: f64, h_beta: f64) -> f64 {
    let softplus = |x: f64| if x > 30.0 { x } else { x.exp().ln_1p() };
    let a = softplus(h_alpha) + 1.0;
    let b = softplus(h_beta) + 1.0;
    a / (a + b)
}

/// Independent reference: circular mean (in turns, `[0, 1)`) of a heading `a ~ Beta(α, β)`
/// meaning the angle `a·2π`, from pre-softplus α/β outputs, by midpoint quadrature of
/// `E[exp(i·2π·a)]`; also the resultant length.
pub fn reference_circular_mean(h_alpha: f64, h_beta: f64) -> (f64, f64) {
    let softplus = |x: f64| if x > 30.0 { x } else { x.exp().ln_1p() };
    let a = softplus(h_alpha) + 1.0;
    let b = softplus(h_beta) + 1.0;
    let log_density = |x: f64| (a - 1.0) * x.ln() + (b - 1.0) * (1.0 - x).ln();
    let mode = ((a - 1.0) / (a + b - 2.0).max(1e-12)).clamp(1e-12, 1.0 - 1e-12);
    let peak = log_density(mode);
    let n = 100_000;
    let (mut re, mut im, mut mass) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let x = (i as f64 + 0.5) / n as f64;
        let w = (log_density(x) - peak).exp();
        let t = std::f64::consts::TAU * x;
        re += w * t.cos();
        im += w * t.sin();
        mass += w;
    }
    (
        (im.atan2(re) / std::f64::consts::TAU).rem_euclid(1.0),
        (re * re + im * im).sqrt() / mass,
    )
}

/// A random observation shaped like the real one: values in `[0, 1)`, about a third of the
/// entity slots zeroed (out of range), with `obs_dim = 4U + 4G + 3I` slot structure ignored
/// beyond that.
pub fn random_obs(rng: &mut SplitMix64, len: usize) -> Vec<f32> {
    (0..len)
        .map(|_| {
            if rng.next_f32() < 0.3 {
                0.0
            } else {
                rng.next_f32()
            }
        })
        .collect()
}
