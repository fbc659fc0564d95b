//! Softplus, lnΓ and digamma ψ as differentiable dfdx tensor ops, built only from dfdx
//! primitives so that autodiff supplies ψ and ψ′: the tensor half of the special functions,
//! for the gradient oracle (the `f64` half the learners use is [`crate::learn::special`]).
//!
//! # Domain
//! [`ln_gamma`] and [`digamma`] shift every element by the fixed recurrence `z → z + 6` and
//! then evaluate the asymptotic (Stirling) series at `w = z + 6 ≥ 7`. They are built and tested
//! for **z ≥ 1** (the Beta parameters of the UAV actor are `softplus(h) + 1 ≥ 1`). For
//! `0 < z < 1` the formulas stay mathematically valid but are not tested; `z ≤ 0` gives NaN or
//! ±inf.
//!
//! # Accuracy
//! f32: the truncation error of the series at `w ≥ 7` is below 1e-9, so the result is limited by
//! f32 rounding. Measured on z ∈ [1, 20.75]: lnΓ within 1e-6·|lnΓ| + 1.5e-6 (worst 4.3e-6
//! absolute at z = 9.5, where lnΓ = 11.2; the shifted series subtracts terms of size ≈ 14), ψ
//! within 4e-7.

use dfdx::prelude::*;

use crate::baselines::edivert::tensor::{fan, Tn};
use crate::learn::special::HALF_LN_2PI;

/// Number of recurrence steps the tensor ops apply to every element.
const TENSOR_SHIFT: f32 = 6.0;

/// Softplus `ln(1 + eˣ)`, computed stably as `m + ln(exp(−m) + exp(x − m))` with the shift
/// `m = relu(x)` taken as a constant, i.e. the value of `relu(x) + ln(1 + exp(−|x|))`.
///
/// Treating `m` as a constant is exact for the gradient (a log-sum-exp does not depend on its
/// shift), and it makes the gradient exactly σ(x) everywhere, including σ(0) = ½ (writing the
/// formula with `relu` and `abs` on the tape would give 0 at x = 0, as both have zero
/// subgradient there). For very negative `x` the sum rounds in f32 (absolute error ≤ 6e-8);
/// this does not matter for `softplus(h) + 1`.
///
/// # Shapes
/// Elementwise: any shape `S` → `S`.
pub fn softplus<S: Shape, T: Tape<f32, Cpu>>(x: Tn<S, T>) -> Tn<S, T> {
    let (x, xp) = fan(x);
    let m = xp.relu();
    let floor = m.clone().negate().exp();
    ((x - m.clone()).exp() + floor).ln() + m
}

/// lnΓ(z) as a differentiable tensor op (its gradient is ψ(z)); valid for z ≥ 1, see the
/// [module docs](self).
///
/// `lnΓ(z) = S(z+6) − ln[z(z+1)] − ln[(z+2)(z+3)] − ln[(z+4)(z+5)]` with Stirling's series
/// `S(w) = (w−½)(ln w − 1) − ½ + ½ln 2π + 1/(12w) − 1/(360w³) + 1/(1260w⁵) − 1/(1680w⁷)`.
///
/// # Shapes
/// Elementwise: any shape `S` → `S`.
pub fn ln_gamma<S: Shape, T: Tape<f32, Cpu>>(z: Tn<S, T>) -> Tn<S, T> {
    let (z, zp) = fan(z);
    let (w, wp) = fan(z + TENSOR_SHIFT);
    let (r, rp) = fan(wp.retaped::<T>().recip());
    let (r2, r2p) = fan(r.square());
    // Horner in r²: 1/12 − r²(1/360 − r²(1/1260 − r²/1680)).
    let inner = r2 * (-1.0 / 1680.0) + 1.0 / 1260.0;
    let inner = (r2p.retaped::<T>() * inner).negate() + 1.0 / 360.0;
    let inner = (r2p.retaped::<T>() * inner).negate() + 1.0 / 12.0;
    let series = rp.retaped::<T>() * inner;
    // (w−½)(ln w − 1) − ½ + ½ln 2π keeps the magnitudes (and f32 rounding) about half as large
    // as (w−½)ln w − w; `ln w − 1` is exact in f32 for w ≥ 7 (Sterbenz).
    let stirling = (wp.retaped::<T>() - 0.5) * (w.ln() - 1.0) + (HALF_LN_2PI - 0.5) as f32;
    let p01 = zp.retaped::<T>() * (zp.retaped::<T>() + 1.0);
    let p23 = (zp.retaped::<T>() + 2.0) * (zp.retaped::<T>() + 3.0);
    let p45 = (zp.retaped::<T>() + 4.0) * (zp.retaped::<T>() + 5.0);
    stirling + series - p01.ln() - p23.ln() - p45.ln()
}

/// Digamma ψ(z) = d lnΓ(z)/dz as a differentiable tensor op (its gradient is the trigamma
/// function); valid for z ≥ 1, see the [module docs](self).
///
/// `ψ(z) = ln w − 1/(2w) − 1/(12w²) + 1/(120w⁴) − 1/(252w⁶) + 1/(240w⁸) − Σ_{j=0}^{5} 1/(z+j)`
/// with `w = z + 6`.
///
/// # Shapes
/// Elementwise: any shape `S` → `S`.
pub fn digamma<S: Shape, T: Tape<f32, Cpu>>(z: Tn<S, T>) -> Tn<S, T> {
    let (z, zp) = fan(z);
    let (w, wp) = fan(z + TENSOR_SHIFT);
    let (r, rp) = fan(wp.retaped::<T>().recip());
    let (r2, r2p) = fan(r.square());
    // Horner in r²: r²(1/12 − r²(1/120 − r²(1/252 − r²/240))).
    let inner = r2 * (-1.0 / 240.0) + 1.0 / 252.0;
    let inner = (r2p.retaped::<T>() * inner).negate() + 1.0 / 120.0;
    let inner = (r2p.retaped::<T>() * inner).negate() + 1.0 / 12.0;
    let series = r2p.retaped::<T>() * inner;
    let asym = w.ln() - rp.retaped::<T>() * 0.5 - series;
    let mut shift = zp.retaped::<T>().recip();
    for j in 1..6 {
        shift = shift + (zp.retaped::<T>() + j as f32).recip();
    }
    asym - shift
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::special::tests::{close, digamma_table, ln_gamma_table};
    use crate::learn::special::{digamma_f64, ln_gamma_f64, EULER_GAMMA};
    use std::f64::consts::PI;

    #[test]
    fn tensor_ln_gamma_known_values() {
        let dev = Cpu::default();
        let table = ln_gamma_table();
        let zs: Vec<f32> = table.iter().map(|(z, _)| *z as f32).collect();
        let got = ln_gamma(dev.tensor_from_vec(zs, (table.len(),))).as_vec();
        for ((z, want), got) in table.iter().zip(got) {
            // 1e-6 relative, or absolute for |value| < 1 (lnΓ has zeros at 1 and 2).
            assert!(
                close(got as f64, *want, 1e-6),
                "lnΓ({z}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn tensor_digamma_known_values() {
        let dev = Cpu::default();
        let table: Vec<(f64, f64)> = digamma_table()
            .into_iter()
            .filter(|(z, _)| *z >= 1.0)
            .collect();
        let zs: Vec<f32> = table.iter().map(|(z, _)| *z as f32).collect();
        let got = digamma(dev.tensor_from_vec(zs, (table.len(),))).as_vec();
        for ((z, want), got) in table.iter().zip(got) {
            assert!(
                close(got as f64, *want, 1e-6),
                "ψ({z}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn tensor_softplus_values() {
        let dev = Cpu::default();
        let x = dev.tensor([-20.0f32, -1.0, 0.0, 2.0, 30.0]);
        let got = softplus(x).array();
        let want = [
            (-20f64).exp(),
            (1.0 + (-1f64).exp()).ln(),
            2f64.ln(),
            (1.0 + 2f64.exp()).ln(),
            30.0,
        ];
        for (g, w) in got.iter().zip(want) {
            assert!((*g as f64 - w).abs() <= 1e-6 * w.max(1e-2), "{g} vs {w}");
        }
    }

    #[test]
    fn softplus_gradient_is_sigmoid() {
        let dev = Cpu::default();
        let x = dev.tensor([-3.0f32, 0.0, 0.5, 4.0]);
        let g = softplus(x.leaky_trace()).sum().backward();
        let got = g.get(&x).array();
        for (xi, gi) in [-3.0f64, 0.0, 0.5, 4.0].iter().zip(got) {
            let want = 1.0 / (1.0 + (-xi).exp());
            assert!((gi as f64 - want).abs() < 1e-6, "{gi} vs {want}");
        }
    }

    #[test]
    fn ln_gamma_gradient_is_digamma() {
        let dev = Cpu::default();
        let zs = [1.0f32, 1.3, 2.0, 2.7, 5.5, 9.0, 17.25];
        let z = dev.tensor(zs);
        let g = ln_gamma(z.leaky_trace()).sum().backward();
        let got = g.get(&z).array();
        for (zi, gi) in zs.iter().zip(got) {
            let want = digamma_f64(*zi as f64);
            assert!(
                close(gi as f64, want, 2e-6),
                "d lnΓ/dz at {zi}: {gi} vs ψ = {want}"
            );
        }
    }

    #[test]
    fn digamma_gradient_matches_finite_differences_and_trigamma() {
        let dev = Cpu::default();
        let zs = [1.0f32, 1.5, 2.0, 3.25, 8.0];
        let z = dev.tensor(zs);
        let g = digamma(z.leaky_trace()).sum().backward();
        let got = g.get(&z).array();
        for (zi, gi) in zs.iter().zip(got) {
            let h = 1e-5;
            let zi = *zi as f64;
            let fd = (digamma_f64(zi + h) - digamma_f64(zi - h)) / (2.0 * h);
            assert!(close(gi as f64, fd, 1e-5), "ψ'({zi}): {gi} vs FD {fd}");
        }
        // Closed forms: ψ'(1) = π²/6, ψ'(2) = π²/6 − 1.
        assert!(close(got[0] as f64, PI * PI / 6.0, 1e-6));
        assert!(close(got[2] as f64, PI * PI / 6.0 - 1.0, 1e-6));
    }

    #[test]
    fn ops_work_on_rank2_and_without_tape() {
        let dev = Cpu::default();
        let z: Tensor<(usize, usize), f32, Cpu> =
            dev.tensor_from_vec(vec![1.0, 2.0, 3.0, 4.0], (2, 2));
        let lg = ln_gamma(z.clone()).as_vec();
        assert!(close(lg[3] as f64, 6f64.ln(), 1e-6));
        let dg = digamma(z).as_vec();
        assert!(close(dg[1] as f64, 1.0 - EULER_GAMMA, 1e-6));
    }

    /// Over a grid of z ∈ [1, 20.75] the f32 tensor ops stay within the f32 floor of the f64
    /// scalars: lnΓ within 1e-6·|lnΓ| + 1.5e-6 (the shifted series subtracts quantities of
    /// size ≈ 14), ψ within 5e-7.
    #[test]
    fn tensor_ops_track_f64_scalars_on_a_grid() {
        let dev = Cpu::default();
        let zs: Vec<f32> = (0..80).map(|i| 1.0 + i as f32 * 0.25).collect();
        let lg = ln_gamma(dev.tensor_from_vec(zs.clone(), (zs.len(),))).as_vec();
        let dg = digamma(dev.tensor_from_vec(zs.clone(), (zs.len(),))).as_vec();
        for ((z, l), d) in zs.iter().zip(lg).zip(dg) {
            let (wl, wd) = (ln_gamma_f64(*z as f64), digamma_f64(*z as f64));
            assert!(
                (l as f64 - wl).abs() <= 1e-6 * wl.abs() + 1.5e-6,
                "lnΓ({z}) {l} vs {wl}"
            );
            assert!((d as f64 - wd).abs() <= 5e-7, "ψ({z}) {d} vs {wd}");
        }
    }
}
