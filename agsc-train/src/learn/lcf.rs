//! Local coordination factors (LCFs) of CoPO (copo_kind 1) and h-CoPO (copo_kind 2),
//! docs/algorithms.md §7.2–7.4: parameterisation, the cooperation-aware advantage A_CO (eqn 27), the
//! analytic gradient of the LCF objective `L3` w.r.t. the unconstrained parameters, stepped by
//! the learners' Adam ([`optim::Adam`](super::optim::Adam) in f64, lr `svo_lr` = 1e-4).
//!
//! # Parameterisation (default mapping of the reference code)
//! * h-CoPO: `s_φ = clamp(σ(p_φ), 1e-6, 1−1e-6)`, `φ = s_φ·π/2 ∈ (0°, 90°)`;
//!   `s_θ = clamp(σ(p_θ), 1e-6, 1−1e-6)`, `θ = s_θ·2π ∈ (0°, 360°)`. θ is the paper's χ.
//!   Initial parameters come from the reference lookup: φ 0° → p = −8.0 (φ ≈ 0.03°),
//!   90° → 8.0; θ 45° → −1.9450, 135° → −0.5108, 315° → 1.9460. The paper's initialisation
//!   φ = 0°, χ = 45° is [`Lcf::hcopo_default`].
//! * CoPO: `svo = clamp(tanh(p), −1+1e-6, 1−1e-6)`, `φ = svo·π/2 ∈ (−90°, 90°)`, p = 0 initially.
//! * While a clamp is active the mapping is flat, so its gradient is 0 there.
//! * The `--hcopo_shift` / `--hcopo_shift_513` mappings are not implemented.
//!
//! # A_CO (§7.3)
//! kind 1: `A_CO = cos φ·A + sin φ·A_nei`; kind 2:
//! `A_CO = cos φ·A + sin φ·(κ·cos θ·A_uav + sin θ·A_car)` with κ = √2 when `hcopo_sqrt2_scale`
//! (default on). The streams are whatever the caller passes; docs/algorithms.md §7.3 (the code)
//! combines the **raw** GAE advantages and then normalises A_CO for the actor
//! ([`normalize`](super::gae::normalize)); passing per-stream-normalised advantages instead is
//! a caller choice.
//!
//! # Meta-gradient (§7.4)
//! `L3(p) = mean_b (A_CO(φ(p), θ(p)) − m) / s` over a minibatch, with m and s fixed once per
//! update. Decision on §11.A.2: `s = max(1e-4, std(A_CO))` with the true (unbiased) standard
//! deviation ([`lcf_scale`]), not the reference's `s = m`. The step is
//! [`Lcf::meta_step`]: Adam on the gradient `−c·∂L3/∂p`, i.e. ascend `c·L3`, where
//! `c = ⟨g1, g2⟩` comes from the two actor backward passes.

use std::f64::consts::{FRAC_PI_2, PI, SQRT_2};

use super::gae::Moments;
use super::optim::Adam;
use super::special::sigmoid_f64;
use super::{check_len, LearnError};

/// LCF learning rate (`svo_lr`).
pub const SVO_LR: f64 = 1e-4;

/// Clamp margin of the σ / tanh mappings.
const CLAMP: f64 = 1e-6;

/// Which coordination scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LcfKind {
    /// copo_kind 1: one angle φ ∈ (−90°, 90°) weighting the lumped neighbour advantage.
    Copo,
    /// copo_kind 2: φ ∈ (0°, 90°) and θ ∈ (0°, 360°) over the UAV / UGV neighbour advantages.
    Hcopo {
        /// Multiply the UAV-neighbour term by √2 (`hcopo_sqrt2_scale`, default true).
        sqrt2_scale: bool,
    },
}

/// The advantage streams A_CO is built from, for all samples of an update (or any subset).
#[derive(Debug, Clone, Copy)]
pub enum CoStreams<'a> {
    /// kind 1: own advantage A and lumped neighbour advantage A_nei.
    Copo {
        /// Own A (the EOI-shaped one when i-EOI is on).
        own: &'a [f32],
        /// A_nei.
        nei: &'a [f32],
    },
    /// kind 2: own A and type-split neighbour advantages.
    Hcopo {
        /// Own A.
        own: &'a [f32],
        /// A_uav (mean reward of UAV-type neighbours).
        uav: &'a [f32],
        /// A_car (mean reward of UGV-type neighbours).
        ugv: &'a [f32],
    },
}

impl CoStreams<'_> {
    fn len(&self) -> usize {
        match self {
            CoStreams::Copo { own, .. } | CoStreams::Hcopo { own, .. } => own.len(),
        }
    }

    fn check(&self) -> Result<(), LearnError> {
        match *self {
            CoStreams::Copo { own, nei } => check_len("A_nei", own.len(), nei.len()),
            CoStreams::Hcopo { own, uav, ugv } => {
                check_len("A_uav", own.len(), uav.len())?;
                check_len("A_ugv", own.len(), ugv.len())
            }
        }
    }
}

/// Gradient of `L3` w.r.t. the unconstrained parameters (`d_theta` is 0 for CoPO).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LcfGrad {
    /// ∂L3/∂p_φ.
    pub d_phi: f64,
    /// ∂L3/∂p_θ.
    pub d_theta: f64,
}

/// The LCF normaliser `s = max(1e-4, std(A_CO))` (§11.A.2 decision).
pub fn lcf_scale(raw_co: Moments) -> f64 {
    raw_co.std.max(1e-4)
}

/// One agent's LCF parameters and their optimiser state.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Lcf {
    /// Scheme.
    pub kind: LcfKind,
    /// Unconstrained φ parameter (CoPO: the tanh argument).
    pub p_phi: f64,
    /// Unconstrained θ parameter (unused for CoPO).
    pub p_theta: f64,
    #[serde(with = "scalar_adam")]
    adam_phi: Adam<f64>,
    #[serde(with = "scalar_adam")]
    adam_theta: Adam<f64>,
}

/// The stored form of one LCF parameter's Adam state, as checkpoints have always held it
/// (`lr, β₁, β₂, ε, m, v, t`, from when the LCF had a scalar Adam of its own): a one-parameter
/// [`Adam<f64>`](Adam) written with scalar moments.
mod scalar_adam {
    use serde::{ser::Error as _, Deserialize, Deserializer, Serialize, Serializer};

    use super::Adam;

    #[derive(Serialize, Deserialize)]
    struct ScalarAdam {
        lr: f64,
        beta1: f64,
        beta2: f64,
        eps: f64,
        m: f64,
        v: f64,
        t: i32,
    }

    pub(super) fn serialize<S: Serializer>(a: &Adam<f64>, s: S) -> Result<S::Ok, S::Error> {
        let (&[m], &[v]) = a.moments() else {
            return Err(S::Error::custom("an LCF Adam state holds one parameter"));
        };
        ScalarAdam {
            lr: a.lr,
            beta1: a.beta1,
            beta2: a.beta2,
            eps: a.eps,
            m,
            v,
            t: a.t,
        }
        .serialize(s)
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Adam<f64>, D::Error> {
        let a = ScalarAdam::deserialize(d)?;
        Ok(Adam::from_parts(
            a.lr,
            a.beta1,
            a.beta2,
            a.eps,
            a.t,
            vec![a.m],
            vec![a.v],
        ))
    }
}

/// `(clamped value, d value / d p)` of the clamped sigmoid.
fn clamped_sigmoid(p: f64) -> (f64, f64) {
    let s = sigmoid_f64(p);
    if s < CLAMP {
        (CLAMP, 0.0)
    } else if s > 1.0 - CLAMP {
        (1.0 - CLAMP, 0.0)
    } else {
        (s, s * (1.0 - s))
    }
}

/// `(clamped value, d value / d p)` of the clamped tanh.
fn clamped_tanh(p: f64) -> (f64, f64) {
    let t = p.tanh();
    if t < -1.0 + CLAMP {
        (-1.0 + CLAMP, 0.0)
    } else if t > 1.0 - CLAMP {
        (1.0 - CLAMP, 0.0)
    } else {
        (t, 1.0 - t * t)
    }
}

/// Reference initial p_φ for h-CoPO, keyed by degrees.
const HCOPO_PHI_INIT: [(f64, f64); 2] = [(0.0, -8.0), (90.0, 8.0)];

/// Reference initial p_θ for h-CoPO, keyed by degrees.
const HCOPO_THETA_INIT: [(f64, f64); 3] = [(45.0, -1.9450), (135.0, -0.5108), (315.0, 1.9460)];

fn lookup(table: &[(f64, f64)], deg: f64) -> Option<f64> {
    table.iter().find(|(d, _)| *d == deg).map(|(_, p)| *p)
}

/// Inverse of the logistic function on (0, 1).
fn logit(s: f64) -> f64 {
    (s / (1.0 - s)).ln()
}

impl Lcf {
    /// CoPO LCF with p = 0 (φ = 0°, self-interested).
    pub fn copo() -> Self {
        Self::from_params(LcfKind::Copo, 0.0, 0.0)
    }

    /// h-CoPO LCF. The reference's angles (φ ∈ {0°, 90°}, θ ∈ {45°, 135°, 315°}) use its lookup
    /// table; any other φ in (0°, 90°) or θ in (0°, 360°) starts at the exact inverse of the
    /// mapping, `p = logit(φ/90°)` / `logit(θ/360°)`. Needed because from the reference's
    /// φ ≈ 0.03° (p_φ = −8) Adam at lr 1e-4 moves p_φ by at most ≈ 1e-4 per step and, with a
    /// noisy meta-gradient sign, φ stays at ≈ 0 through a paper-size run.
    ///
    /// # Errors
    /// [`LearnError::Domain`] for an angle outside those ranges.
    pub fn hcopo(phi_deg: f64, theta_deg: f64, sqrt2_scale: bool) -> Result<Self, LearnError> {
        let init = |table: &[(f64, f64)], deg: f64, full: f64, what| {
            lookup(table, deg)
                .or_else(|| (deg > 0.0 && deg < full).then(|| logit(deg / full)))
                .ok_or(LearnError::Domain { what, value: deg })
        };
        let p_phi = init(&HCOPO_PHI_INIT, phi_deg, 90.0, "initial φ (degrees)")?;
        let p_theta = init(&HCOPO_THETA_INIT, theta_deg, 360.0, "initial θ (degrees)")?;
        Ok(Self::from_params(
            LcfKind::Hcopo { sqrt2_scale },
            p_phi,
            p_theta,
        ))
    }

    /// The paper's and the code's default: φ = 0°, χ = θ = 45°, √2 scale on.
    pub fn hcopo_default() -> Self {
        Self::from_params(LcfKind::Hcopo { sqrt2_scale: true }, -8.0, -1.9450)
    }

    /// From raw unconstrained parameters, with fresh Adam states (lr [`SVO_LR`]).
    pub fn from_params(kind: LcfKind, p_phi: f64, p_theta: f64) -> Self {
        Self {
            kind,
            p_phi,
            p_theta,
            adam_phi: Adam::new(1, SVO_LR),
            adam_theta: Adam::new(1, SVO_LR),
        }
    }

    /// `(φ, dφ/dp_φ)` in radians.
    fn phi_and_slope(&self) -> (f64, f64) {
        match self.kind {
            LcfKind::Copo => {
                let (t, dt) = clamped_tanh(self.p_phi);
                (t * FRAC_PI_2, dt * FRAC_PI_2)
            }
            LcfKind::Hcopo { .. } => {
                let (s, ds) = clamped_sigmoid(self.p_phi);
                (s * FRAC_PI_2, ds * FRAC_PI_2)
            }
        }
    }

    /// `(θ, dθ/dp_θ)` in radians (0 for CoPO).
    fn theta_and_slope(&self) -> (f64, f64) {
        match self.kind {
            LcfKind::Copo => (0.0, 0.0),
            LcfKind::Hcopo { .. } => {
                let (s, ds) = clamped_sigmoid(self.p_theta);
                (s * 2.0 * PI, ds * 2.0 * PI)
            }
        }
    }

    /// φ in radians.
    pub fn phi(&self) -> f64 {
        self.phi_and_slope().0
    }

    /// θ (the paper's χ) in radians; 0 for CoPO.
    pub fn theta(&self) -> f64 {
        self.theta_and_slope().0
    }

    /// φ in degrees (the logged `svo·90` / `s_φ·90`).
    pub fn phi_deg(&self) -> f64 {
        self.phi().to_degrees()
    }

    /// θ in degrees (the logged `s_θ·360`).
    pub fn theta_deg(&self) -> f64 {
        self.theta().to_degrees()
    }

    fn kappa(&self) -> f64 {
        match self.kind {
            LcfKind::Hcopo { sqrt2_scale: true } => SQRT_2,
            _ => 1.0,
        }
    }

    fn check_kind(&self, streams: &CoStreams) -> Result<(), LearnError> {
        let ok = matches!(
            (self.kind, streams),
            (LcfKind::Copo, CoStreams::Copo { .. })
                | (LcfKind::Hcopo { .. }, CoStreams::Hcopo { .. })
        );
        if ok {
            streams.check()
        } else {
            Err(LearnError::Domain {
                what: "advantage streams of the other LCF kind",
                value: f64::NAN,
            })
        }
    }

    /// The cooperation-aware advantage A_CO (eqn 27, §7.3) with the current φ, θ as constants.
    ///
    /// # Shapes
    /// Every stream and `out`: `[N]`.
    ///
    /// # Errors
    /// [`LearnError::Shape`] on a length mismatch, [`LearnError::Domain`] if the streams are of
    /// the other kind.
    pub fn co_advantage(&self, streams: &CoStreams, out: &mut [f32]) -> Result<(), LearnError> {
        self.check_kind(streams)?;
        check_len("out", streams.len(), out.len())?;
        let (phi, theta) = (self.phi(), self.theta());
        let (cp, sp) = (phi.cos(), phi.sin());
        match *streams {
            CoStreams::Copo { own, nei } => {
                for ((o, &a), &n) in out.iter_mut().zip(own).zip(nei) {
                    *o = (cp * a as f64 + sp * n as f64) as f32;
                }
            }
            CoStreams::Hcopo { own, uav, ugv } => {
                let (ku, kc) = (self.kappa() * theta.cos(), theta.sin());
                for (((o, &a), &u), &c) in out.iter_mut().zip(own).zip(uav).zip(ugv) {
                    *o = (cp * a as f64 + sp * (ku * u as f64 + kc * c as f64)) as f32;
                }
            }
        }
        Ok(())
    }

    /// Analytic gradient of `L3 = mean_{i∈idx}(A_CO,i − m)/s` w.r.t. `(p_φ, p_θ)` (§7.4 step 4);
    /// m drops out. `idx` selects the minibatch from the full streams.
    ///
    /// # Shapes
    /// Streams `[N]`, `idx`: `[B]` with entries `< N`.
    ///
    /// # Errors
    /// As [`Self::co_advantage`]; [`LearnError::Shape`] if an index is out of range or `idx`
    /// is empty.
    pub fn l3_grad(
        &self,
        streams: &CoStreams,
        idx: &[usize],
        s: f64,
    ) -> Result<LcfGrad, LearnError> {
        self.check_kind(streams)?;
        let n = streams.len();
        if idx.is_empty() || idx.iter().any(|&i| i >= n) {
            return Err(LearnError::Shape {
                what: "minibatch indices",
                expected: n,
                got: idx.iter().copied().max().map_or(0, |m| m + 1),
            });
        }
        let (phi, dphi) = self.phi_and_slope();
        let (theta, dtheta) = self.theta_and_slope();
        let (cp, sp) = (phi.cos(), phi.sin());
        let inv = 1.0 / (s * idx.len() as f64);
        match *streams {
            CoStreams::Copo { own, nei } => {
                let sum: f64 = idx
                    .iter()
                    .map(|&i| -sp * own[i] as f64 + cp * nei[i] as f64)
                    .sum();
                Ok(LcfGrad {
                    d_phi: sum * inv * dphi,
                    d_theta: 0.0,
                })
            }
            CoStreams::Hcopo { own, uav, ugv } => {
                let k = self.kappa();
                let (ct, st) = (theta.cos(), theta.sin());
                let (mut s_phi, mut s_theta) = (0.0, 0.0);
                for &i in idx {
                    let (a, u, c) = (own[i] as f64, uav[i] as f64, ugv[i] as f64);
                    s_phi += -sp * a + cp * (k * ct * u + st * c);
                    s_theta += sp * (-k * st * u + ct * c);
                }
                Ok(LcfGrad {
                    d_phi: s_phi * inv * dphi,
                    d_theta: s_theta * inv * dtheta,
                })
            }
        }
    }

    /// Sets the learning rate of both Adam states (`svo_lr`).
    pub fn set_lr(&mut self, lr: f64) {
        self.adam_phi.lr = lr;
        self.adam_theta.lr = lr;
    }

    /// LCF step (§7.4 step 5): Adam on `−c·∂L3/∂p` for each parameter (ascending `c·L3`).
    pub fn meta_step(&mut self, c: f64, grad: LcfGrad) {
        let step = |adam: &mut Adam<f64>, p: &mut f64, g: f64| {
            adam.step(std::slice::from_mut(p), &[g]);
        };
        step(&mut self.adam_phi, &mut self.p_phi, -c * grad.d_phi);
        if matches!(self.kind, LcfKind::Hcopo { .. }) {
            step(&mut self.adam_theta, &mut self.p_theta, -c * grad.d_theta);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn initial_angles() {
        let l = Lcf::hcopo_default();
        // 90·σ(−8) = 90·3.3535e-4 = 0.03018°; 360·σ(−1.945) = 360/(1 + 6.9934) = 45.04°.
        assert!((l.phi_deg() - 0.030_18).abs() < 1e-4, "{}", l.phi_deg());
        assert!((l.theta_deg() - 45.04).abs() < 0.01, "{}", l.theta_deg());
        assert_eq!(Lcf::hcopo(0.0, 45.0, true).unwrap(), l);
        assert!((Lcf::hcopo(90.0, 315.0, true).unwrap().theta_deg() - 315.0).abs() < 0.05);
        let l = Lcf::hcopo(30.0, 100.0, true).unwrap();
        assert!((l.phi_deg() - 30.0).abs() < 1e-9 && (l.theta_deg() - 100.0).abs() < 1e-9);
        for (phi, theta) in [(-1.0, 45.0), (95.0, 45.0), (30.0, 0.0), (30.0, 360.0)] {
            assert!(matches!(
                Lcf::hcopo(phi, theta, true),
                Err(LearnError::Domain { .. })
            ));
        }
        assert_eq!(Lcf::copo().phi_deg(), 0.0);
    }

    /// p_φ = p_θ = 0 → φ = π/4, θ = π: A_CO = (A + κ·(−1)·A_uav + 0·A_car)/√2.
    /// A = [2, 0], A_uav = [1, 3], A_car = [5, 5]:
    /// κ = √2 → [2/√2 − 1, −3] = [0.41421356, −3]; κ = 1 → [0.70710678, −2.12132034].
    /// CoPO with tanh p = 0.5 → φ = π/4: A = [1, −1], A_nei = [1, 3] → [√2, √2].
    #[test]
    fn co_advantage_hand_example() {
        let (own, uav, ugv) = ([2.0f32, 0.0], [1.0f32, 3.0], [5.0f32, 5.0]);
        let s = CoStreams::Hcopo {
            own: &own,
            uav: &uav,
            ugv: &ugv,
        };
        let mut out = [0.0f32; 2];
        let l = Lcf::from_params(LcfKind::Hcopo { sqrt2_scale: true }, 0.0, 0.0);
        l.co_advantage(&s, &mut out).unwrap();
        assert!(
            (out[0] - 0.414_213_56).abs() < 1e-6 && (out[1] + 3.0).abs() < 1e-6,
            "{out:?}"
        );
        let l = Lcf::from_params(LcfKind::Hcopo { sqrt2_scale: false }, 0.0, 0.0);
        l.co_advantage(&s, &mut out).unwrap();
        let (r2, h) = (std::f32::consts::FRAC_1_SQRT_2, 2.121_320_3_f32);
        assert!((out[0] - r2).abs() < 1e-6 && (out[1] + h).abs() < 1e-6);
        let l = Lcf::from_params(LcfKind::Copo, 0.5f64.atanh(), 0.0);
        let c = CoStreams::Copo {
            own: &[1.0, -1.0],
            nei: &[1.0, 3.0],
        };
        l.co_advantage(&c, &mut out).unwrap();
        assert!(out
            .iter()
            .all(|v| (v - std::f32::consts::SQRT_2).abs() < 1e-6));
        // Streams of the other kind, or of unequal length, are rejected.
        assert!(l.co_advantage(&s, &mut out).is_err());
        let bad = CoStreams::Copo {
            own: &[1.0, -1.0],
            nei: &[1.0],
        };
        assert!(matches!(
            l.co_advantage(&bad, &mut out),
            Err(LearnError::Shape { .. })
        ));
    }

    /// L3 evaluated independently in f64 from eqn 27 with the angles of a perturbed LCF.
    fn l3_fd(l: &Lcf, st: &CoStreams, idx: &[usize], m: f64, s: f64) -> f64 {
        let (phi, theta) = (l.phi(), l.theta());
        let k = if l.kind == (LcfKind::Hcopo { sqrt2_scale: true }) {
            SQRT_2
        } else {
            1.0
        };
        let co = |i: usize| match *st {
            CoStreams::Copo { own, nei } => phi.cos() * own[i] as f64 + phi.sin() * nei[i] as f64,
            CoStreams::Hcopo { own, uav, ugv } => {
                phi.cos() * own[i] as f64
                    + phi.sin() * (k * theta.cos() * uav[i] as f64 + theta.sin() * ugv[i] as f64)
            }
        };
        idx.iter().map(|&i| (co(i) - m) / s).sum::<f64>() / idx.len() as f64
    }

    fn assert_rel(got: f64, want: f64, what: &str) {
        let tol = 1e-4 * want.abs().max(1e-6);
        assert!(
            (got - want).abs() <= tol,
            "{what}: analytic {got} vs FD {want}"
        );
    }

    #[test]
    fn hcopo_gradient_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 200;
        let mut draw = || -> Vec<f32> { (0..n).map(|_| rng.gen_range(-2.0..3.0)).collect() };
        let (own, uav, ugv) = (draw(), draw(), draw());
        let st = CoStreams::Hcopo {
            own: &own,
            uav: &uav,
            ugv: &ugv,
        };
        let idx: Vec<usize> = (0..n).step_by(3).collect();
        let (m, s) = (0.37, 1.9);
        for sqrt2 in [true, false] {
            for (pp, pt) in [(-8.0, -1.945), (0.3, 1.2), (-1.0, 2.5), (2.0, -0.5)] {
                let kind = LcfKind::Hcopo { sqrt2_scale: sqrt2 };
                let l = Lcf::from_params(kind, pp, pt);
                let g = l.l3_grad(&st, &idx, s).unwrap();
                let h = 1e-5;
                let f = |a: f64, b: f64| l3_fd(&Lcf::from_params(kind, a, b), &st, &idx, m, s);
                let fd_phi = (f(pp + h, pt) - f(pp - h, pt)) / (2.0 * h);
                let fd_theta = (f(pp, pt + h) - f(pp, pt - h)) / (2.0 * h);
                assert_rel(g.d_phi, fd_phi, "dL3/dp_φ");
                assert_rel(g.d_theta, fd_theta, "dL3/dp_θ");
                assert!(g.d_phi != 0.0 && g.d_theta != 0.0);
            }
        }
        // With the σ clamp active (σ(−20) < 1e-6) the mapping is flat: gradient 0, FD 0.
        let kind = LcfKind::Hcopo { sqrt2_scale: true };
        let g = Lcf::from_params(kind, -20.0, 0.0)
            .l3_grad(&st, &idx, s)
            .unwrap();
        assert_eq!(g.d_phi, 0.0);
        let f = |a: f64| l3_fd(&Lcf::from_params(kind, a, 0.0), &st, &idx, m, s);
        assert_eq!(f(-20.0 + 1e-5), f(-20.0 - 1e-5));
    }

    #[test]
    fn copo_single_angle_gradient_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 64;
        let own: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..2.0)).collect();
        let nei: Vec<f32> = (0..n).map(|_| rng.gen_range(-3.0..1.0)).collect();
        let st = CoStreams::Copo {
            own: &own,
            nei: &nei,
        };
        let idx: Vec<usize> = (0..n).collect();
        for p in [0.0, 0.7, -1.3, 3.0] {
            let l = Lcf::from_params(LcfKind::Copo, p, 0.0);
            let g = l.l3_grad(&st, &idx, 0.8).unwrap();
            let f = |a: f64| {
                l3_fd(
                    &Lcf::from_params(LcfKind::Copo, a, 0.0),
                    &st,
                    &idx,
                    0.0,
                    0.8,
                )
            };
            let fd = (f(p + 1e-5) - f(p - 1e-5)) / 2e-5;
            assert_rel(g.d_phi, fd, "dL3/dp (CoPO)");
            assert_eq!(g.d_theta, 0.0);
        }
        // φ ranges over (−90°, 90°): negative (competitive) angles are reachable.
        assert!(Lcf::from_params(LcfKind::Copo, -1.0, 0.0).phi_deg() < -60.0);
        assert!(Lcf::copo().l3_grad(&st, &[], 1.0).is_err());
        assert!(Lcf::copo().l3_grad(&st, &[n], 1.0).is_err());
    }

    #[test]
    fn meta_step_ascends_c_times_l3() {
        let mut l = Lcf::hcopo_default();
        let (p0, t0) = (l.p_phi, l.p_theta);
        l.meta_step(
            2.0,
            LcfGrad {
                d_phi: 0.5,
                d_theta: -0.25,
            },
        );
        // Adam on −c·∂L3/∂p = (−1, +0.5): p_φ rises by lr, p_θ falls by lr (first Adam step:
        // lr·|g|/(|g| + 1e-8), i.e. lr up to 1e-8 relative).
        assert!((l.p_phi - p0 - SVO_LR).abs() < 1e-11);
        assert!((l.p_theta - t0 + SVO_LR).abs() < 1e-11);
        // A negative c (the two actor gradients disagree) reverses the direction.
        let mut l = Lcf::copo();
        l.meta_step(
            -1.0,
            LcfGrad {
                d_phi: 0.5,
                d_theta: 9.0,
            },
        );
        assert!((l.p_phi + SVO_LR).abs() < 1e-11);
        assert_eq!(l.p_theta, 0.0);
    }

    #[test]
    fn scale_is_std_with_a_floor() {
        assert_eq!(
            lcf_scale(Moments {
                mean: 5.0,
                std: 2.0
            }),
            2.0
        );
        assert_eq!(
            lcf_scale(Moments {
                mean: 5.0,
                std: 0.0
            }),
            1e-4
        );
    }
}
