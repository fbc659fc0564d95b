//! Special functions in `f64` for the Beta distribution and its gradients: lnΓ, digamma ψ,
//! trigamma ψ′, softplus and the logistic sigmoid (docs/algorithms.md §13). The learners'
//! Beta log-densities, entropies and their analytic gradients ([`dist`](super::dist),
//! [`losses`](super::losses)) are built on these.
//!
//! # Domain
//! [`ln_gamma_f64`], [`digamma_f64`] and [`trigamma_f64`] accept any `z > 0` (they shift by a
//! data-dependent number of steps until `z ≥ 10`) and return NaN for `z ≤ 0` or NaN input.
//!
//! # Accuracy
//! Better than 1e-13 relative (series truncated after the `w⁻¹³` / `w⁻¹⁴` term at `w ≥ 10`).

/// Euler–Mascheroni constant γ (ψ(1) = −γ).
pub const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;

/// ½·ln(2π), the constant term of Stirling's series.
pub(crate) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// Threshold the scalar functions shift up to.
const SCALAR_THRESHOLD: f64 = 10.0;

/// Scalar lnΓ(z) for z > 0 (NaN for z ≤ 0 or NaN).
pub fn ln_gamma_f64(z: f64) -> f64 {
    if z.is_nan() || z <= 0.0 {
        return f64::NAN;
    }
    let mut w = z;
    let mut shift = 0.0;
    while w < SCALAR_THRESHOLD {
        shift += w.ln();
        w += 1.0;
    }
    let r = 1.0 / w;
    let r2 = r * r;
    // Bernoulli terms B_2k / (2k(2k−1) w^(2k−1)), k = 1..7.
    let series = r
        * (1.0 / 12.0
            - r2 * (1.0 / 360.0
                - r2 * (1.0 / 1260.0
                    - r2 * (1.0 / 1680.0
                        - r2 * (1.0 / 1188.0 - r2 * (691.0 / 360_360.0 - r2 / 156.0))))));
    (w - 0.5) * w.ln() - w + HALF_LN_2PI + series - shift
}

/// Scalar digamma ψ(z) for z > 0 (NaN for z ≤ 0 or NaN).
pub fn digamma_f64(z: f64) -> f64 {
    if z.is_nan() || z <= 0.0 {
        return f64::NAN;
    }
    let mut w = z;
    let mut shift = 0.0;
    while w < SCALAR_THRESHOLD {
        shift += 1.0 / w;
        w += 1.0;
    }
    let r = 1.0 / w;
    let r2 = r * r;
    // Bernoulli terms B_2k / (2k w^(2k)), k = 1..7.
    let series = r2
        * (1.0 / 12.0
            - r2 * (1.0 / 120.0
                - r2 * (1.0 / 252.0
                    - r2 * (1.0 / 240.0
                        - r2 * (1.0 / 132.0 - r2 * (691.0 / 32_760.0 - r2 / 12.0))))));
    w.ln() - 0.5 * r - series - shift
}

/// Scalar trigamma ψ′(z) for z > 0 (NaN for z ≤ 0 or NaN): the recurrence
/// `ψ′(z) = ψ′(z+1) + 1/z²` up to z ≥ 10, then the asymptotic series
/// `1/w + 1/(2w²) + Σ_k B_2k / w^(2k+1)`.
pub fn trigamma_f64(z: f64) -> f64 {
    if z.is_nan() || z <= 0.0 {
        return f64::NAN;
    }
    let mut w = z;
    let mut shift = 0.0;
    while w < SCALAR_THRESHOLD {
        shift += 1.0 / (w * w);
        w += 1.0;
    }
    let r = 1.0 / w;
    let r2 = r * r;
    // B_2k / w^(2k+1), k = 1..7: 1/6, −1/30, 1/42, −1/30, 5/66, −691/2730, 7/6.
    let series = r
        * r2
        * (1.0 / 6.0
            - r2 * (1.0 / 30.0
                - r2 * (1.0 / 42.0
                    - r2 * (1.0 / 30.0
                        - r2 * (5.0 / 66.0 - r2 * (691.0 / 2730.0 - r2 * 7.0 / 6.0))))));
    r + 0.5 * r2 + series + shift
}

/// Scalar softplus `ln(1 + eˣ)`, stable for all x.
pub fn softplus_f64(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// The logistic sigmoid `σ(x) = 1/(1 + e⁻ˣ)`, the derivative of [`softplus_f64`].
pub fn sigmoid_f64(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// ψ′(1) = π²/6, ψ′(½) = π²/2, ψ′(z+1) = ψ′(z) − 1/z², and ψ′ is the slope of ψ.
    #[test]
    fn trigamma_values() {
        assert!(close(trigamma_f64(1.0), PI * PI / 6.0, 1e-13));
        assert!(close(trigamma_f64(0.5), PI * PI / 2.0, 1e-13));
        for z in [1.3, 2.7, 9.9, 10.5, 40.0] {
            assert!(close(
                trigamma_f64(z + 1.0),
                trigamma_f64(z) - 1.0 / (z * z),
                1e-12
            ));
            let h = 1e-5;
            let fd = (digamma_f64(z + h) - digamma_f64(z - h)) / (2.0 * h);
            assert!(close(trigamma_f64(z), fd, 1e-7), "{z}");
        }
        assert!(trigamma_f64(0.0).is_nan() && trigamma_f64(-1.0).is_nan());
    }

    pub(crate) fn close(got: f64, want: f64, rel: f64) -> bool {
        (got - want).abs() <= rel * want.abs().max(1.0)
    }

    /// Reference values: lnΓ(n) = ln((n−1)!), lnΓ(½) = ½ln π, lnΓ(3/2) = ln(√π/2),
    /// lnΓ(7/2) = ln(15√π/8).
    pub(crate) fn ln_gamma_table() -> Vec<(f64, f64)> {
        vec![
            (1.0, 0.0),
            (2.0, 0.0),
            (3.0, 2f64.ln()),
            (4.0, 6f64.ln()),
            (10.0, 362_880f64.ln()),
            (1.5, (PI.sqrt() / 2.0).ln()),
            (3.5, (15.0 * PI.sqrt() / 8.0).ln()),
            (25.0, 620_448_401_733_239_439_360_000f64.ln()),
        ]
    }

    /// ψ(n) = H_{n−1} − γ, ψ(½) = −γ − 2 ln 2, ψ(3/2) = ψ(½) + 2.
    pub(crate) fn digamma_table() -> Vec<(f64, f64)> {
        vec![
            (1.0, -0.577_215_664_901_532_9),
            (2.0, 1.0 - EULER_GAMMA),
            (3.0, 1.5 - EULER_GAMMA),
            (4.0, 1.0 + 0.5 + 1.0 / 3.0 - EULER_GAMMA),
            (10.0, 7_129.0 / 2_520.0 - EULER_GAMMA),
            (1.5, 2.0 - EULER_GAMMA - 2.0 * 2f64.ln()),
            (0.5, -EULER_GAMMA - 2.0 * 2f64.ln()),
        ]
    }

    #[test]
    fn scalar_ln_gamma_known_values() {
        for (z, want) in ln_gamma_table() {
            let got = ln_gamma_f64(z);
            assert!(close(got, want, 1e-12), "lnΓ({z}) = {got}, want {want}");
        }
        assert!(close(ln_gamma_f64(0.5), 0.5 * PI.ln(), 1e-12));
        assert!(ln_gamma_f64(0.0).is_nan() && ln_gamma_f64(-1.0).is_nan());
    }

    #[test]
    fn scalar_digamma_known_values() {
        for (z, want) in digamma_table() {
            let got = digamma_f64(z);
            assert!(close(got, want, 1e-12), "ψ({z}) = {got}, want {want}");
        }
        assert!(digamma_f64(0.0).is_nan());
    }

    #[test]
    fn scalar_softplus_values() {
        assert!(close(softplus_f64(0.0), 2f64.ln(), 1e-15));
        assert!(close(softplus_f64(1.0), (1.0 + 1f64.exp()).ln(), 1e-15));
        assert!(close(softplus_f64(-30.0), (-30f64).exp(), 1e-12));
        assert!(close(softplus_f64(50.0), 50.0, 1e-15));
    }
}
