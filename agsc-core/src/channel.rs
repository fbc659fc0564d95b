//! The AG-NOMA channel model (docs/environment.md §5) as pure `f64` functions.
//!
//! Keep these in `f64`: some decision SINRs lie within 2.5e-8 (relative) of the threshold 1.0, so
//! `f32` arithmetic would flip loss decisions.
//!
//! One NOMA subchannel carries, for a UAV u relaying to its UGV g:
//! * PoI i → UAV u (G2A), interfered by PoI j (which UGV g receives on the same subchannel);
//! * UAV u → UGV g (relay), interfered at g by PoI j;
//! * PoI j → UGV g (G2G), no interference term.

use crate::params::{ChannelParams, LosModel};

/// 3-D Euclidean distance, m.
#[inline]
pub fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    libm::sqrt(dx * dx + dy * dy + dz * dz)
}

/// Elevation angle, degrees, of a UAV at height H seen from the ground at 3-D distance `d`:
/// `(180/π)·asin(H/d)`. Clamped to 90° when `d < H` (cannot happen for ground–air links).
#[inline]
pub fn elevation_deg(ch: &ChannelParams, d: f64) -> f64 {
    let s = ch.uav_height / d;
    let s = if s > 1.0 { 1.0 } else { s };
    libm::asin(s) * (180.0 / core::f64::consts::PI)
}

/// Line-of-sight probability at 3-D distance `d` (docs/environment.md Profiles table, first row).
#[inline]
pub fn los_probability(ch: &ChannelParams, d: f64) -> f64 {
    let theta = elevation_deg(ch, d);
    let arg = match ch.los {
        LosModel::Shifted => -ch.los_b * (theta - ch.los_a),
        LosModel::Plain => -ch.los_b * theta,
    };
    1.0 / (1.0 + ch.los_a * libm::exp(arg))
}

/// `d^(−α)`, with the integer exponents of both profiles (2, 4) as exact products: they agree with
/// `pow` to an ulp or so (far below any decision margin) and cost a fraction of it.
#[inline]
pub fn path_loss(d: f64, alpha: f64) -> f64 {
    if alpha == 2.0 {
        1.0 / (d * d)
    } else if alpha == 4.0 {
        let d2 = d * d;
        1.0 / (d2 * d2)
    } else {
        libm::pow(d, -alpha)
    }
}

/// G2A channel gain (PoI → UAV and UAV → UGV):
/// `[P_LoS·η_LoS + (1 − P_LoS)·η_NLoS]·d^(−α1)`.
#[inline]
pub fn g2a_gain(ch: &ChannelParams, d: f64) -> f64 {
    let p = los_probability(ch, d);
    (p * ch.eta_los + (1.0 - p) * ch.eta_nlos) * path_loss(d, ch.alpha_g2a)
}

/// G2G channel gain (PoI → UGV): `|h|²·max(d, 1)^(−α2)`; `fading` = `|h|²` (1 without fading).
#[inline]
pub fn g2g_gain(ch: &ChannelParams, d: f64, fading: f64) -> f64 {
    let d = if d > 1.0 { d } else { 1.0 };
    fading * path_loss(d, ch.alpha_g2g)
}

/// Shannon capacity `B·log2(1 + γ)`, bit/s.
#[inline]
pub fn capacity(ch: &ChannelParams, sinr: f64) -> f64 {
    ch.bandwidth * libm::log2(1.0 + sinr)
}

/// Distances and fading of one (UAV u, UGV g, PoI i, PoI j) subchannel assignment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkGeometry {
    /// d(PoI i, UAV u), m.
    pub d_iu: f64,
    /// d(PoI j, UAV u), m.
    pub d_ju: f64,
    /// d(UAV u, UGV g), m.
    pub d_ug: f64,
    /// d(PoI j, UGV g), m.
    pub d_jg: f64,
    /// d(PoI i, UGV g), m (only the paper's relay numerator uses it).
    pub d_ig: f64,
    /// `|h|²` of the PoI j → UGV g link (1 without fading).
    pub fading_jg: f64,
    /// `|h|²` of the PoI i → UGV g link (1 without fading).
    pub fading_ig: f64,
}

/// SINRs (linear) and capacities (bit/s) of one subchannel assignment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NomaLink {
    /// γ_G2A: PoI i at UAV u.
    pub sinr_g2a: f64,
    /// γ_RE: UAV u's relay at UGV g.
    pub sinr_relay: f64,
    /// γ_G2G: PoI j at UGV g.
    pub sinr_g2g: f64,
    /// R_G2A.
    pub rate_g2a: f64,
    /// R_RE.
    pub rate_relay: f64,
    /// R_G2G.
    pub rate_g2g: f64,
}

impl NomaLink {
    /// Decision SINR of the UAV event: `min(γ_G2A, γ_RE)`.
    #[inline]
    pub fn uav_sinr(&self) -> f64 {
        min(self.sinr_g2a, self.sinr_relay)
    }

    /// Capacity of the UAV event: `min(R_G2A, R_RE)`.
    #[inline]
    pub fn uav_rate(&self) -> f64 {
        min(self.rate_g2a, self.rate_relay)
    }
}

#[inline]
fn min(a: f64, b: f64) -> f64 {
    if b < a {
        b
    } else {
        a
    }
}

/// The channel gains of one subchannel assignment (the [`LinkGeometry`] distances and fadings
/// put through [`g2a_gain`] / [`g2g_gain`]), for callers that compute a gain once and use it in
/// several links.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkGains {
    /// G2A gain PoI i → UAV u.
    pub g_iu: f64,
    /// G2A gain PoI j → UAV u.
    pub g_ju: f64,
    /// G2A gain UAV u → UGV g.
    pub g_ug: f64,
    /// G2G gain PoI j → UGV g (fading included).
    pub g_jg: f64,
    /// G2G gain PoI i → UGV g, only with the paper's direct relay term.
    pub g_ig: Option<f64>,
}

/// Evaluates the three links of one subchannel.
///
/// * `γ_G2A = g_A(d_iu)·ρ^i / (N + g_A(d_ju)·ρ^i)`
/// * `γ_RE = (g_A(d_ug)·ρ^u [+ ζ^{i,g}·ρ^i]) / (N + ζ^{j,g}·ρ^i)` — the bracketed direct term only
///   with `relay_direct_term` (paper profile)
/// * `γ_G2G = ζ^{j,g}·ρ^i / N`
pub fn noma_link(ch: &ChannelParams, geo: &LinkGeometry, relay_direct_term: bool) -> NomaLink {
    let gains = LinkGains {
        g_iu: g2a_gain(ch, geo.d_iu),
        g_ju: g2a_gain(ch, geo.d_ju),
        g_ug: g2a_gain(ch, geo.d_ug),
        g_jg: g2g_gain(ch, geo.d_jg, geo.fading_jg),
        g_ig: relay_direct_term.then(|| g2g_gain(ch, geo.d_ig, geo.fading_ig)),
    };
    noma_link_from_gains(ch, &gains)
}

/// [`noma_link`] from gains instead of distances (the direct relay term is present when
/// `gains.g_ig` is).
pub fn noma_link_from_gains(ch: &ChannelParams, gains: &LinkGains) -> NomaLink {
    let noise = ch.noise_power();
    let p = ch.poi_power;
    let s_iu = gains.g_iu * p;
    let s_ju = gains.g_ju * p;
    let s_jg = gains.g_jg * p;
    let mut relay_signal = gains.g_ug * ch.uav_power;
    if let Some(g_ig) = gains.g_ig {
        relay_signal += g_ig * p;
    }
    let sinr_g2a = s_iu / (noise + s_ju);
    let sinr_relay = relay_signal / (noise + s_jg);
    let sinr_g2g = s_jg / noise;
    NomaLink {
        sinr_g2a,
        sinr_relay,
        sinr_g2g,
        rate_g2a: capacity(ch, sinr_g2a),
        rate_relay: capacity(ch, sinr_relay),
        rate_g2g: capacity(ch, sinr_g2g),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Campus, Profile, Scenario};

    fn rel(a: f64, b: f64) -> f64 {
        if a == b {
            0.0
        } else {
            (a - b).abs() / b.abs().max(1e-300)
        }
    }

    /// docs/test-vectors.md §2 (P_LoS printed to 9 decimals, gains to 10 significant digits).
    #[test]
    fn gain_and_los_table() {
        let ch = Scenario::reference(Campus::Purdue).channel;
        #[rustfmt::skip]
        let rows: [(f64, f64, f64, f64, f64); 8] = [
            (50.0, 90.000000, 0.999975140, 3.999901556e-04, 1.600000000e-07),
            (60.0, 56.442690, 0.994691204, 2.763178590e-04, 7.716049383e-08),
            (70.7106781, 45.000000, 0.967774371, 1.936193256e-04, 4.000000004e-08),
            (100.0, 30.000000, 0.731498153, 7.341831713e-05, 1.000000000e-08),
            (200.0, 14.477512, 0.185221914, 4.834242368e-06, 6.250000000e-10),
            (305.25, 9.427541, 0.092008288, 1.084898574e-06, 1.151800624e-10),
            (500.0, 5.739170, 0.053176515, 2.505790011e-07, 1.600000000e-11),
            (1000.0, 2.865984, 0.034250423, 4.390791835e-08, 1.000000000e-12),
        ];
        for (d, ang, plos, ga, gg) in rows {
            assert!((elevation_deg(&ch, d) - ang).abs() < 1e-6, "angle at {d}");
            assert!(
                (los_probability(&ch, d) - plos).abs() < 6e-10,
                "P_LoS at {d}"
            );
            assert!(rel(g2a_gain(&ch, d), ga) < 1e-9, "g2a at {d}");
            assert!(rel(g2g_gain(&ch, d, 1.0), gg) < 1e-9, "g2g at {d}");
        }
        // max(d, 1) clamp
        assert_eq!(g2g_gain(&ch, 0.25, 1.0), 1.0);
    }

    /// docs/test-vectors.md §1, the full channel table (values printed to 7 significant digits).
    #[test]
    fn channel_table() {
        let ch = Scenario::reference(Campus::Purdue).channel;
        type P = (f64, f64);
        #[rustfmt::skip]
        let rows: [(P, P, P, P, [f64; 10]); 8] = [
            ((0.0, 0.0), (0.0, 500.0), (0.0, 250.0), (0.0, 250.0),
             [9.999950e-01, 4.511167e+07, 2.560000e+01, 1.999993e+07, 5.085399e+08, 9.466709e+07, 9.999950e-01, 1.999993e+07, 254.9510, 250.0]),
            ((100.0, 100.0), (120.0, 100.0), (100.0, 100.0), (120.0, 100.0),
             [1.160906e+00, 1.033650e-02, 1.000000e+11, 2.223272e+07, 2.967175e+05, 7.308242e+08, 1.033650e-02, 2.967175e+05, 50.0, 0.0]),
            ((100.0, 100.0), (400.0, 100.0), (100.0, 100.0), (380.0, 100.0),
             [3.643420e+02, 6.570638e+00, 6.250000e+05, 1.702621e+08, 5.840830e+07, 3.850700e+08, 6.570638e+00, 5.840830e+07, 50.0, 20.0]),
            ((0.0, 0.0), (300.0, 0.0), (200.0, 0.0), (300.0, 0.0),
             [8.752200e-02, 1.476373e-03, 1.000000e+11, 2.420892e+06, 4.256769e+04, 7.308242e+08, 1.476373e-03, 4.256769e+04, 206.1553, 0.0]),
            ((0.0, 0.0), (50.0, 0.0), (0.0, 0.0), (600.0, 0.0),
             [2.065859e+00, 2.190173e+05, 1.092822e+00, 3.232582e+07, 3.548138e+08, 2.130899e+07, 2.065859e+00, 3.232582e+07, 50.0, 550.0]),
            ((500.0, 500.0), (510.0, 505.0), (700.0, 700.0), (510.0, 500.0),
             [8.836256e-01, 2.693596e-02, 1.600000e+08, 1.827024e+07, 7.669244e+05, 5.450699e+08, 2.693596e-02, 7.669244e+05, 287.2281, 5.0]),
            ((0.0, 0.0), (1000.0, 0.0), (0.0, 0.0), (999.5, 0.0),
             [9.134338e+03, 1.314927e-06, 1.000000e+11, 2.631448e+08, 3.794075e+01, 7.308242e+08, 1.314927e-06, 3.794075e+01, 50.0, 0.5]),
            ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0),
             [1.000000e+00, 1.199970e-02, 1.000000e+11, 2.000000e+07, 3.441774e+05, 7.308242e+08, 1.199970e-02, 3.441774e+05, 50.0, 0.0]),
        ];
        for (i, j, u, g, e) in rows {
            let pi = [i.0, i.1, 0.0];
            let pj = [j.0, j.1, 0.0];
            let pu = [u.0, u.1, 50.0];
            let pg = [g.0, g.1, 0.0];
            let geo = LinkGeometry {
                d_iu: dist3(pi, pu),
                d_ju: dist3(pj, pu),
                d_ug: dist3(pu, pg),
                d_jg: dist3(pj, pg),
                d_ig: dist3(pi, pg),
                fading_jg: 1.0,
                fading_ig: 1.0,
            };
            assert!((geo.d_iu - e[8]).abs() < 1e-4);
            assert!((geo.d_jg - e[9]).abs() < 1e-4);
            let l = noma_link(&ch, &geo, false);
            let got = [
                l.sinr_g2a,
                l.sinr_relay,
                l.sinr_g2g,
                l.rate_g2a,
                l.rate_relay,
                l.rate_g2g,
                l.uav_sinr(),
                l.uav_rate(),
            ];
            for (k, (&g, &w)) in got.iter().zip(e.iter()).enumerate() {
                assert!(rel(g, w) < 6e-7, "row {i:?}/{j:?} column {k}: {g} vs {w}");
            }
        }
    }

    /// With i = j at the same point, γ_G2A = S/(N+S) is just below 1: the UAV event is a loss at γ_th = 1.
    #[test]
    fn path_loss_fast_paths_agree_with_pow() {
        for k in 1..2000 {
            let d = 0.37 * k as f64;
            for a in [2.0, 4.0] {
                let want = libm::pow(d, -a);
                assert!(rel(path_loss(d, a), want) < 4e-16, "d = {d}, alpha = {a}");
            }
        }
        assert_eq!(path_loss(10.0, 3.0), libm::pow(10.0, -3.0));
    }

    #[test]
    fn same_poi_is_just_below_threshold() {
        let ch = Scenario::reference(Campus::Ncsu).channel;
        let geo = LinkGeometry {
            d_iu: 80.0,
            d_ju: 80.0,
            d_ug: 60.0,
            d_jg: 40.0,
            d_ig: 40.0,
            fading_jg: 1.0,
            fading_ig: 1.0,
        };
        let l = noma_link(&ch, &geo, false);
        assert!(l.sinr_g2a < 1.0 && l.sinr_g2a > 1.0 - 1e-6);
    }

    #[test]
    fn paper_relay_adds_direct_term() {
        let sc = Scenario::new(Campus::Purdue, Profile::Paper);
        let geo = LinkGeometry {
            d_iu: 100.0,
            d_ju: 120.0,
            d_ug: 80.0,
            d_jg: 30.0,
            d_ig: 10.0,
            fading_jg: 1.0,
            fading_ig: 1.0,
        };
        let a = noma_link(&sc.channel, &geo, false);
        let b = noma_link(&sc.channel, &geo, true);
        let extra = g2g_gain(&sc.channel, 10.0, 1.0) * 0.1
            / (1e-12 + g2g_gain(&sc.channel, 30.0, 1.0) * 0.1);
        assert!(rel(b.sinr_relay - a.sinr_relay, extra) < 1e-9);
        assert_eq!(a.sinr_g2a, b.sinr_g2a);
    }
}
