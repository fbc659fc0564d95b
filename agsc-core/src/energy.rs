//! The rotary-wing propulsion energy model (docs/environment.md §4.2), used by the reference for UAVs **and**
//! UGVs (the paper's eqn (1) says UGV energy is "∝ τ·v"; the code uses this formula for both).

use crate::params::EnergyModel;

/// Propulsion power at horizontal speed `v` (m/s), W:
///
/// `P(v) = P0·(1 + 3v²/U_tip²) + P1·sqrt(sqrt(1 + v⁴/(4·v0⁴)) − v²/(2·v0²)) + ½·d0·ρ·s·A·v³`.
///
/// The induced-power term is evaluated as written (with its cancellation at high speed), as the
/// reference does, so UGV energies at 100+ m/s agree with it.
#[inline]
pub fn power(m: &EnergyModel, v: f64) -> f64 {
    let v2 = v * v;
    let v4 = v2 * v2;
    let v04 = m.v0 * m.v0 * m.v0 * m.v0;
    let blade = m.p0 * (1.0 + 3.0 * v2 / (m.u_tip * m.u_tip));
    let induced_inner = libm::sqrt(1.0 + v4 / (4.0 * v04)) - v2 / (2.0 * m.v0 * m.v0);
    // The inner difference is mathematically > 0; guard against rounding to a tiny negative.
    let induced = m.p1
        * libm::sqrt(if induced_inner > 0.0 {
            induced_inner
        } else {
            0.0
        });
    let parasite = 0.5 * m.d0 * m.rho_air * m.solidity * m.rotor_area * v2 * v;
    blade + induced + parasite
}

/// Energy of one slot of `tau` seconds at speed `v`, J: `τ·P(v)`.
#[inline]
pub fn slot_energy(m: &EnergyModel, tau: f64, v: f64) -> f64 {
    tau * power(m, v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/test-vectors.md §3.
    #[test]
    fn energy_table() {
        let m = EnergyModel::REFERENCE;
        #[rustfmt::skip]
        let rows = [
            (0.0, 168.484200, 1684.842000, 1.123228000e-03, 8.424210000e-04),
            (1.0, 167.156468, 1671.564679, 1.114376453e-03, 8.357823397e-04),
            (5.0, 143.608298, 1436.082977, 9.573886513e-04, 7.180414885e-04),
            (10.0, 126.029074, 1260.290741, 8.401938271e-04, 6.301453703e-04),
            (15.0, 138.543314, 1385.433136, 9.236220904e-04, 6.927165678e-04),
            (18.0, 158.967571, 1589.675714, 1.059783809e-03, 7.948378569e-04),
            (20.0, 178.295836, 1782.958356, 1.188638904e-03, 8.914791778e-04),
            (30.0, 356.283975, 3562.839751, 2.375226501e-03, 1.781419876e-03),
            (50.0, 1283.919506, 12839.195059, 8.559463373e-03, 6.419597530e-03),
            (100.0, 9492.420291, 94924.202913, 6.328280194e-02, 4.746210146e-02),
            (130.0, 20669.811612, 206698.116115, 1.377987441e-01, 1.033490581e-01),
        ];
        for (v, p, e, r_uav, r_ugv) in rows {
            let got_p = power(&m, v);
            let got_e = slot_energy(&m, 10.0, v);
            assert!((got_p - p).abs() < 1e-6, "power at {v}: {got_p}");
            assert!((got_e - e).abs() < 1e-5, "energy at {v}: {got_e}");
            assert!(((got_e / 1.5e6) - r_uav).abs() / r_uav < 1e-9);
            assert!(((got_e / 2.0e6) - r_ugv).abs() / r_ugv < 1e-9);
        }
    }

    #[test]
    fn ten_metres_per_second_is_cheaper_than_hovering() {
        let m = EnergyModel::REFERENCE;
        assert!(power(&m, 10.0) < power(&m, 0.0));
        // the minimum is near 10.21 m/s at about 126.003 W
        assert!((power(&m, 10.21) - 126.003).abs() < 1e-3);
    }
}
