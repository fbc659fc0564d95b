//! The seeded stochastic action rule: actions drawn from the policy's own distributions with a
//! per-vehicle random stream, computed bit for bit the same on the host and on the vehicle.
//!
//! A trained PPO actor is a distribution — a Beta per UAV action component, a masked categorical
//! over a UGV's road candidates — and the efficiency the paper reports is that of episodes
//! *sampled* from it. A deterministic summary of the same distribution (mean, mode, argmax) is a
//! different policy and can fly much worse (docs/algorithms.md, "The flown action rule"). With
//! [`ActionRule::Sampled`] a vehicle flies the distribution itself, reproducibly: episode `s` of
//! `agsc eval --runtime f32 --episodes N` is the episode the vehicles fly with sample seed `s`.
//!
//! # Streams
//!
//! Vehicle `k` (agent index, UAVs first) of episode seed `s` draws from
//! [`Pcg32`]`::new(splitmix64(s), k)` — one PCG stream per vehicle, so no vehicle needs another's
//! draws and each can sample onboard. Draws happen only when the policy produced finite outputs,
//! in this order per decision: UAV — heading Beta, then speed Beta, each as two Gamma variates;
//! UGV — one uniform. (A normal variate takes two uniforms per tried point, a Gamma one normal
//! and one uniform per tried candidate.)
//!
//! # Why the samplers are written here
//!
//! `rand_distr` has Beta and Gamma samplers, but their floating-point functions come from `std`
//! or from `libm` depending on the features the whole build enables, so the same seed can draw
//! different numbers in a host tool and in a `no_std` vehicle build. These use `libm` (pure
//! Rust, the same bits on every target) and `f32` only (the Cortex-M4F has no double FPU), and
//! bound every rejection loop ([`MAX_REJECTIONS`]) so a decision takes bounded time.

use rand_core::RngCore;
pub use rand_pcg::Pcg32;

/// How a vehicle turns its policy's distribution into an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ActionRule {
    /// The deterministic summary the blob's head names: UAV heading circular mean (or Beta
    /// mean), speed Beta mean; UGV masked argmax ([`crate::Policy::act`]).
    #[default]
    Deterministic,
    /// Draws from the distributions with the vehicle's stream of this episode seed
    /// ([`vehicle_rng`], [`crate::Policy::sample`]).
    Sampled {
        /// Episode seed; the vehicles of one episode share it.
        seed: u64,
    },
}

/// Rejections before a draw gives up and returns the distribution's mean. Marsaglia and Tsang's
/// Gamma method accepts ≥ 95 % of candidates for shape ≥ 1 and the polar normal method π/4, so
/// this is never reached in practice (probability < 1e-21 per draw); it only bounds the time of
/// a decision.
pub const MAX_REJECTIONS: usize = 32;

/// Sampled Beta actions are clamped to `[SAMPLE_EPS, 1 − SAMPLE_EPS]`, as the trainer clamps
/// them before taking their log-density.
pub const SAMPLE_EPS: f32 = 1e-6;

/// SplitMix64's output function: spreads nearby episode seeds (0, 1, 2, …) over the PCG state.
pub fn splitmix64(seed: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random stream of vehicle `vehicle` (agent index) in the episode with seed `seed`.
pub fn vehicle_rng(seed: u64, vehicle: usize) -> Pcg32 {
    Pcg32::new(splitmix64(seed), vehicle as u64)
}

/// A uniform `f32` in the open interval `(0, 1)`: the top 23 bits `k` of a draw, centred in
/// their cell, `(k + ½)·2⁻²³` — exact in `f32` (24 significant bits), so neither 0 nor 1 can occur
/// and `ln` is always finite. (With 24 bits, `2²⁴ − ½` would round up to 1.)
pub fn uniform_open<R: RngCore + ?Sized>(rng: &mut R) -> f32 {
    ((rng.next_u32() >> 9) as f32 + 0.5) * (1.0 / 8_388_608.0)
}

/// A standard normal variate by Marsaglia's polar method: a point `(u, v)` uniform in the square
/// `(−1, 1)²`, kept if `0 < s = u² + v² < 1` (probability π/4), gives `u·√(−2 ln s / s)`. No
/// trigonometry (whose argument reduction would cost the firmware ≈ 6 KB of flash). After
/// [`MAX_REJECTIONS`] rejected points the mean 0 is returned.
pub fn standard_normal<R: RngCore + ?Sized>(rng: &mut R) -> f32 {
    for _ in 0..MAX_REJECTIONS {
        let u = 2.0 * uniform_open(rng) - 1.0;
        let v = 2.0 * uniform_open(rng) - 1.0;
        let s = u * u + v * v;
        if s > 0.0 && s < 1.0 {
            return u * libm::sqrtf(-2.0 * libm::logf(s) / s);
        }
    }
    0.0
}

/// A Gamma(`shape`, 1) variate by Marsaglia and Tsang's method (2000), for `shape ≥ 1` (smaller
/// shapes are treated as 1, which the policy heads never produce: their parameters are
/// `1 + softplus(·)`). After [`MAX_REJECTIONS`] rejections the mean `shape` is returned.
// Not inlined: two call sites per Beta, and flash is scarce on the vehicle.
#[inline(never)]
pub fn gamma<R: RngCore + ?Sized>(shape: f32, rng: &mut R) -> f32 {
    let shape = shape.max(1.0);
    let d = shape - 1.0 / 3.0;
    let c = 1.0 / libm::sqrtf(9.0 * d);
    for _ in 0..MAX_REJECTIONS {
        let x = standard_normal(rng);
        let v = 1.0 + c * x;
        if v <= 0.0 {
            continue;
        }
        let v = v * v * v;
        let u = uniform_open(rng);
        let x2 = x * x;
        // The squeeze accepts most candidates without a logarithm.
        if u < 1.0 - 0.0331 * x2 * x2 || libm::logf(u) < 0.5 * x2 + d * (1.0 - v + libm::logf(v)) {
            return d * v;
        }
    }
    shape
}

/// A Beta(`alpha`, `beta`) variate as `X/(X+Y)` with `X ~ Gamma(α)`, `Y ~ Gamma(β)` (α drawn
/// first), clamped to `[SAMPLE_EPS, 1 − SAMPLE_EPS]`. Both parameters must be finite and ≥ 1.
pub fn beta<R: RngCore + ?Sized>(alpha: f32, beta: f32, rng: &mut R) -> f32 {
    let x = gamma(alpha, rng);
    let y = gamma(beta, rng);
    (x / (x + y)).clamp(SAMPLE_EPS, 1.0 - SAMPLE_EPS)
}

/// A draw from the Beta with head outputs `h_α`, `h_β` (`α = softplus(h_α) + 1`, likewise β),
/// or `None` when an output is not finite (nothing is drawn then).
pub fn beta_from_head<R: RngCore + ?Sized>(h_alpha: f32, h_beta: f32, rng: &mut R) -> Option<f32> {
    let a = crate::mlp::softplus(h_alpha) + 1.0;
    let b = crate::mlp::softplus(h_beta) + 1.0;
    if !a.is_finite() || !b.is_finite() {
        return None;
    }
    Some(beta(a, b, rng))
}

/// A draw from the softmax of `logits` over the entries with `mask[j]`: one uniform `u`, then the
/// first candidate whose cumulative weight `Σ exp(lⱼ − max)` exceeds `u` times the total (the
/// last valid one if rounding leaves `u·total` at the end). `Some(0)` ("stay") without drawing
/// when every entry is masked; `None` without drawing when an unmasked logit is not finite.
pub fn masked_categorical<R: RngCore + ?Sized>(
    logits: &[f32],
    mask: &[bool],
    rng: &mut R,
) -> Option<usize> {
    let mut max = f32::NEG_INFINITY;
    let mut last = None;
    for (j, (&l, &m)) in logits.iter().zip(mask).enumerate() {
        if !m {
            continue;
        }
        if !l.is_finite() {
            return None;
        }
        max = max.max(l);
        last = Some(j);
    }
    let Some(last) = last else {
        return Some(0);
    };
    let weights = || {
        logits
            .iter()
            .zip(mask)
            .enumerate()
            .filter(|(_, (_, &m))| m)
            .map(move |(j, (&l, _))| (j, libm::expf(l - max)))
    };
    let total: f32 = weights().map(|(_, w)| w).sum();
    let target = uniform_open(rng) * total;
    let mut acc = 0.0f32;
    for (j, w) in weights() {
        acc += w;
        if target < acc {
            return Some(j);
        }
    }
    Some(last)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moments(xs: &[f32]) -> (f64, f64) {
        let n = xs.len() as f64;
        let mean = xs.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        let var = xs
            .iter()
            .map(|&x| (f64::from(x) - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        (mean, var)
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let draw = |s, k| {
            let mut r = vehicle_rng(s, k);
            [r.next_u32(), r.next_u32(), r.next_u32()]
        };
        assert_eq!(draw(3, 1), draw(3, 1));
        assert_ne!(draw(3, 1), draw(3, 2));
        assert_ne!(draw(3, 1), draw(4, 1));
        // Pinned: a change of generator or seeding changes every sampled episode.
        assert_eq!(vehicle_rng(0, 0).next_u32(), {
            let mut r = Pcg32::new(splitmix64(0), 0);
            r.next_u32()
        });
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn uniform_open_never_reaches_the_ends() {
        struct Fixed(u32);
        impl RngCore for Fixed {
            fn next_u32(&mut self) -> u32 {
                self.0
            }
            fn next_u64(&mut self) -> u64 {
                u64::from(self.0)
            }
            fn fill_bytes(&mut self, dest: &mut [u8]) {
                dest.fill(0);
            }
            fn try_fill_bytes(&mut self, dest: &mut [u8]) -> Result<(), rand_core::Error> {
                dest.fill(0);
                Ok(())
            }
        }
        let lo = uniform_open(&mut Fixed(0));
        let hi = uniform_open(&mut Fixed(u32::MAX));
        assert_eq!(lo, 2f32.powi(-24));
        assert_eq!(hi, 1.0 - 2f32.powi(-24));
    }

    #[test]
    fn normal_and_gamma_have_their_moments() {
        let mut r = vehicle_rng(11, 0);
        let z: Vec<f32> = (0..200_000).map(|_| standard_normal(&mut r)).collect();
        let (m, v) = moments(&z);
        assert!(
            m.abs() < 0.01 && (v - 1.0).abs() < 0.015,
            "normal mean {m} var {v}"
        );
        for shape in [1.0f32, 1.3, 2.5, 9.0, 150.0] {
            let g: Vec<f32> = (0..100_000).map(|_| gamma(shape, &mut r)).collect();
            let (m, v) = moments(&g);
            let s = f64::from(shape);
            // Mean and variance of Gamma(k, 1) are both k; 5 standard errors.
            assert!(
                (m - s).abs() < 5.0 * (s / 1e5).sqrt(),
                "gamma({s}) mean {m}"
            );
            assert!((v - s).abs() < 0.05 * s, "gamma({s}) var {v}");
            assert!(g.iter().all(|&x| x > 0.0 && x.is_finite()));
        }
    }

    #[test]
    fn beta_matches_its_mean_and_variance() {
        let mut r = vehicle_rng(5, 2);
        for (a, b) in [
            (1.0f32, 1.0f32),
            (1.0, 7.0),
            (3.5, 1.2),
            (40.0, 60.0),
            (900.0, 2.0),
        ] {
            let xs: Vec<f32> = (0..100_000).map(|_| beta(a, b, &mut r)).collect();
            let (m, v) = moments(&xs);
            let (a, b) = (f64::from(a), f64::from(b));
            let mean = a / (a + b);
            let var = a * b / ((a + b).powi(2) * (a + b + 1.0));
            assert!(
                (m - mean).abs() < 5.0 * (var / 1e5).sqrt() + 1e-6,
                "Beta({a},{b}) mean {m} vs {mean}"
            );
            assert!(
                (v - var).abs() < 0.05 * var + 1e-9,
                "Beta({a},{b}) var {v} vs {var}"
            );
            assert!(xs
                .iter()
                .all(|&x| (SAMPLE_EPS..=1.0 - SAMPLE_EPS).contains(&x)));
        }
    }

    #[test]
    fn beta_from_head_refuses_non_finite_outputs_without_drawing() {
        let mut r = vehicle_rng(1, 0);
        let before = r.clone();
        assert_eq!(beta_from_head(f32::NAN, 0.0, &mut r), None);
        assert_eq!(beta_from_head(0.0, f32::INFINITY, &mut r), None);
        assert_eq!(r, before);
        assert!(beta_from_head(0.3, -2.0, &mut r).is_some());
    }

    #[test]
    fn categorical_follows_the_masked_softmax() {
        let logits = [0.5f32, 2.0, -1.0, 1.0, 30.0];
        let mask = [true, true, true, true, false];
        let mut r = vehicle_rng(9, 3);
        let mut counts = [0usize; 5];
        let n = 200_000;
        for _ in 0..n {
            counts[masked_categorical(&logits, &mask, &mut r).unwrap()] += 1;
        }
        assert_eq!(counts[4], 0, "a masked candidate was drawn");
        let z: f64 = logits[..4].iter().map(|&l| f64::from(l).exp()).sum();
        for j in 0..4 {
            let p = f64::from(logits[j]).exp() / z;
            let f = counts[j] as f64 / n as f64;
            assert!(
                (f - p).abs() < 5.0 * (p * (1.0 - p) / n as f64).sqrt(),
                "candidate {j}: {f} vs {p}"
            );
        }
    }

    #[test]
    fn categorical_edge_cases() {
        let mut r = vehicle_rng(2, 2);
        let before = r.clone();
        assert_eq!(
            masked_categorical(&[1.0, 2.0], &[false, false], &mut r),
            Some(0)
        );
        assert_eq!(
            masked_categorical(&[f32::NAN, 2.0], &[true, true], &mut r),
            None
        );
        assert_eq!(
            r, before,
            "nothing is drawn when there is nothing to choose"
        );
        // A masked NaN is ignored; a single valid candidate is always chosen.
        for _ in 0..100 {
            assert_eq!(
                masked_categorical(&[f32::NAN, 2.0, 0.0], &[false, false, true], &mut r),
                Some(2)
            );
        }
    }
}
