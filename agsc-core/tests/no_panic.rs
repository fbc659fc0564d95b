//! agsc-core never panics, whatever the numbers: NaN, infinities, huge values, wrong buffer sizes.

use agsc_core::action::{self, Candidate, UavLimits};
use agsc_core::channel::{self, LinkGeometry};
use agsc_core::metrics::{self, AgentTotals, MetricDims};
use agsc_core::obs::{self, ObsParams, PoiState, VehicleState, WorldView};
use agsc_core::params::MetricDefinition;
use agsc_core::{energy, Campus, Profile, Scenario};
use proptest::prelude::*;

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        -1e4f64..1e4,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(0.0),
    ]
}

fn vehicle() -> impl Strategy<Value = VehicleState> {
    (any_f64(), any_f64(), any_f64(), any_f64(), any_f64()).prop_map(
        |(x, y, z, heading, energy)| VehicleState {
            x,
            y,
            z,
            heading,
            energy,
        },
    )
}

proptest! {
    #[test]
    fn observation_builder(
        uavs in proptest::collection::vec(vehicle(), 0..4),
        ugvs in proptest::collection::vec(vehicle(), 0..4),
        pois in proptest::collection::vec((any_f64(), any_f64(), any_f64()), 0..8),
        agent in 0usize..10,
        extra in 0usize..3,
        nu in 0usize..4, ng in 0usize..4, np in 0usize..8,
    ) {
        let pois: Vec<PoiState> = pois.into_iter().map(|(x, y, data)| PoiState { x, y, data }).collect();
        let mut p = ObsParams::of(&Scenario::reference(Campus::Purdue));
        p.layout.num_uav = nu;
        p.layout.num_ugv = ng;
        p.layout.num_poi = np;
        let view = WorldView { uavs: &uavs, ugvs: &ugvs, pois: &pois };
        let mut out = vec![0.0f32; p.layout.dim() + extra];
        let r = obs::build_observation(&p, &view, agent, &mut out);
        // A successful build needs matching counts, an exact buffer and an existing agent.
        let fits = uavs.len() == nu && ugvs.len() == ng && pois.len() == np && extra == 0
            && agent < nu + ng;
        prop_assert_eq!(r.is_ok(), fits);
        let mut all = vec![0.0f32; p.layout.dim() * p.layout.num_agents() + extra];
        let _ = obs::build_all_observations(&p, &view, &mut all);
        let _ = obs::union_state(&all, &mut out);
    }

    #[test]
    fn action_codec(x in any_f64(), y in any_f64(), a0 in any_f64(), a1 in any_f64(), choice in 0usize..20,
                    lens in proptest::collection::vec(any_f64(), 0..12)) {
        let lim = UavLimits::of(&Scenario::reference(Campus::Ncsu));
        let m = action::uav_move(&lim, x, y, [a0, a1]);
        // Whatever the input, the move is bounded by v_max and never NaN.
        prop_assert!(m.speed <= 20.0 + 1e-9);
        prop_assert!(m.dx.is_finite() && m.dy.is_finite() && m.heading.is_finite());
        let _ = action::uav_velocity(&lim, [a0, a1]);
        let _ = action::stored_heading(x, y);
        let cands: Vec<Candidate> = lens.iter().map(|&length| Candidate { node: 0, length }).collect();
        let r = action::ugv_choice(&cands, choice);
        prop_assert_eq!(r.is_ok(), choice < cands.len() && cands[choice].length.is_finite());
    }

    #[test]
    fn channel_energy_metrics(d in proptest::collection::vec(any_f64(), 7), sinr in any_f64(), v in any_f64(),
                              loss in any::<u32>(), c in any_f64(), e in any_f64(), nu in 0usize..6) {
        for profile in [Profile::Reference, Profile::Paper] {
            let ch = Scenario::new(Campus::Purdue, profile).channel;
            let geo = LinkGeometry { d_iu: d[0], d_ju: d[1], d_ug: d[2], d_jg: d[3], d_ig: d[4],
                                     fading_jg: d[5], fading_ig: d[6] };
            let _ = channel::noma_link(&ch, &geo, profile == Profile::Paper);
            let _ = channel::capacity(&ch, sinr);
        }
        let _ = energy::slot_energy(&agsc_core::params::EnergyModel::REFERENCE, 10.0, v);
        let totals = [AgentTotals { loss_count: loss, collect_ratio: c, energy_ratio: e }; 4];
        let dims = MetricDims { num_uav: nu, num_slots: 100, num_subchannel: 3 };
        for def in [MetricDefinition::Coded, MetricDefinition::Paper] {
            let _ = metrics::compute(def, &dims, &totals, d.iter().copied(), 2e9);
            let _ = metrics::compute(def, &dims, &[], d.iter().copied(), 0.0);
        }
    }
}
