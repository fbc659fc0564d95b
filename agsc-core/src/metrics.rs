//! The five metrics ψ, σ, ξ, κ, λ (docs/environment.md §9) as coded and as in the paper (eqns 12–16).
//!
//! | metric | [`MetricDefinition::Coded`] (reference; the paper's reported numbers) | [`MetricDefinition::Paper`] |
//! |---|---|---|
//! | ψ collection ratio | Σ_k collected_k/(I·D0) | same (eqn 12) |
//! | σ loss ratio | losses/(2·T·Z·(U+G)) | losses/(Z·T·(U+G)) (eqn 13) |
//! | ξ energy ratio | mean over all U+G of Σ_t e/E0 | (1/U)Σ_UAV + (1/G)Σ_UGV (eqn 14) |
//! | κ fairness | (Σx)²/(I·Σx² + 0.01) | (Σx)²/(I·Σx²) (eqn 15) |
//! | λ efficiency | ψ(1−σ)κ/ξ | same (eqn 16) |
//!
//! with `x_i = (D0 − D_i)/D0` the collected fraction of PoI i.

use crate::params::MetricDefinition;

/// Per-agent episode totals the metrics are computed from.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct AgentTotals {
    /// Number of lost collection events.
    pub loss_count: u32,
    /// Σ of successful amounts / (I·D0).
    pub collect_ratio: f64,
    /// Σ_t e_t / E0 of this agent.
    pub energy_ratio: f64,
}

/// The five metrics.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Metrics {
    /// ψ, data collection ratio.
    pub psi: f64,
    /// σ, data loss ratio.
    pub sigma: f64,
    /// ξ, energy consumption ratio.
    pub xi: f64,
    /// κ, geographical fairness (Jain's index).
    pub kappa: f64,
    /// λ = ψ(1−σ)κ/ξ, efficiency.
    pub lambda: f64,
}

/// Sizes the normalisers need.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MetricDims {
    /// Number of UAVs U (the first U entries of the totals).
    pub num_uav: usize,
    /// Number of slots T.
    pub num_slots: usize,
    /// Number of subchannels Z.
    pub num_subchannel: usize,
}

/// The coded per-agent loss ratio `loss_count/(T·Z·2)` (the 2 is a constant in the reference).
#[inline]
pub fn coded_loss_ratio(loss_count: u32, d: &MetricDims) -> f64 {
    loss_count as f64 / (d.num_slots * d.num_subchannel * 2) as f64
}

/// Jain's fairness over collected fractions `x_i = (D0 − D_i)/D0`; `eps` is 0.01 as coded, 0 in
/// the paper. With nothing collected and `eps = 0` the index is 0/0; this returns 0 then.
pub fn fairness(remaining: impl IntoIterator<Item = f64>, d0: f64, eps: f64) -> f64 {
    let (mut n, mut s, mut s2) = (0usize, 0.0f64, 0.0f64);
    for d in remaining {
        let x = (d0 - d) / d0;
        s += x;
        s2 += x * x;
        n += 1;
    }
    let den = n as f64 * s2 + eps;
    if den == 0.0 {
        0.0
    } else {
        s * s / den
    }
}

/// Computes the metrics from the per-agent totals (agent order: UAVs then UGVs) and the PoIs'
/// remaining data.
pub fn compute(
    def: MetricDefinition,
    dims: &MetricDims,
    totals: &[AgentTotals],
    remaining: impl IntoIterator<Item = f64>,
    d0: f64,
) -> Metrics {
    let k = totals.len();
    let psi: f64 = totals.iter().map(|t| t.collect_ratio).sum();
    let (sigma, xi, kappa) = match def {
        MetricDefinition::Coded => {
            let sigma = totals
                .iter()
                .map(|t| coded_loss_ratio(t.loss_count, dims))
                .sum::<f64>()
                / k as f64;
            let xi = totals.iter().map(|t| t.energy_ratio).sum::<f64>() / k as f64;
            (sigma, xi, fairness(remaining, d0, 0.01))
        }
        MetricDefinition::Paper => {
            let losses: u64 = totals.iter().map(|t| t.loss_count as u64).sum();
            let sigma = losses as f64 / (dims.num_subchannel * dims.num_slots * k) as f64;
            let u = dims.num_uav.min(k);
            let mean = |s: &[AgentTotals]| {
                if s.is_empty() {
                    0.0
                } else {
                    s.iter().map(|t| t.energy_ratio).sum::<f64>() / s.len() as f64
                }
            };
            let xi = mean(&totals[..u]) + mean(&totals[u..]);
            (sigma, xi, fairness(remaining, d0, 0.0))
        }
    };
    Metrics {
        psi,
        sigma,
        xi,
        kappa,
        lambda: psi * (1.0 - sigma) * kappa / xi,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIMS: MetricDims = MetricDims {
        num_uav: 2,
        num_slots: 100,
        num_subchannel: 3,
    };

    /// The purdue policy-A final info of docs/test-vectors.md §6 (loss counts = ratio·600).
    fn purdue_a() -> [AgentTotals; 4] {
        let t = |loss, c, e| AgentTotals {
            loss_count: loss,
            collect_ratio: c,
            energy_ratio: e,
        };
        [
            t(78, 5.5004491195e-02, 9.2727963848e-02),
            t(65, 6.1284622883e-02, 9.2727963848e-02),
            t(4, 1.5151655073e-01, 3.6740141959e-01),
            t(0, 1.2940786964e-01, 3.2216247376e-01),
        ]
    }

    #[test]
    fn coded_sigma_xi_psi() {
        let m = compute(MetricDefinition::Coded, &DIMS, &purdue_a(), [1e9; 1], 2e9);
        assert!((m.psi - 3.9721353445e-01).abs() < 1e-10);
        assert!((m.sigma - 6.125e-02).abs() < 1e-15);
        assert!((m.xi - 2.1875495526e-01).abs() < 1e-10);
    }

    #[test]
    fn paper_sigma_is_twice_coded() {
        let c = compute(MetricDefinition::Coded, &DIMS, &purdue_a(), [0.0; 3], 2e9);
        let p = compute(MetricDefinition::Paper, &DIMS, &purdue_a(), [0.0; 3], 2e9);
        assert!((p.sigma - 2.0 * c.sigma).abs() < 1e-15);
        assert_eq!(p.sigma, 147.0 / 1200.0);
    }

    #[test]
    fn paper_xi_is_per_type_sum() {
        let p = compute(MetricDefinition::Paper, &DIMS, &purdue_a(), [0.0; 3], 2e9);
        let want = (9.2727963848e-02 * 2.0) / 2.0 + (3.6740141959e-01 + 3.2216247376e-01) / 2.0;
        assert!((p.xi - want).abs() < 1e-15);
        let c = compute(MetricDefinition::Coded, &DIMS, &purdue_a(), [0.0; 3], 2e9);
        assert!((p.xi - 2.0 * c.xi).abs() < 1e-15);
    }

    #[test]
    fn fairness_epsilon() {
        // x = (1, 0.5, 0): (1.5)² / (3·1.25 + eps)
        let rem = [0.0, 1e9, 2e9];
        assert!((fairness(rem, 2e9, 0.01) - 2.25 / 3.76).abs() < 1e-15);
        assert!((fairness(rem, 2e9, 0.0) - 2.25 / 3.75).abs() < 1e-15);
        // uniform collection is perfectly fair in the paper's definition
        assert!((fairness([1e9; 100], 2e9, 0.0) - 1.0).abs() < 1e-15);
        assert_eq!(fairness([2e9; 5], 2e9, 0.0), 0.0);
    }

    #[test]
    fn lambda_formula() {
        let m = compute(MetricDefinition::Coded, &DIMS, &purdue_a(), [1e9, 0.0], 2e9);
        assert!((m.lambda - m.psi * (1.0 - m.sigma) * m.kappa / m.xi).abs() < 1e-15);
    }
}
