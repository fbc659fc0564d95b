//! The `paper` profile differs from `reference` in exactly the items of docs/environment.md's Profiles table:
//! one test per item, each flipping only that item on top of the reference profile.

use std::sync::Arc;

use agsc_core::channel;
use agsc_core::params::{LosModel, MetricDefinition};
use agsc_core::{Campus, Profile, Scenario};
use agsc_train::scenario::load_campus;
use agsc_train::sim::{CampusData, Env};

fn data(campus: Campus) -> Arc<CampusData> {
    Arc::new(load_campus(campus, 10, None).unwrap())
}

fn reference() -> Scenario {
    Scenario::reference(Campus::Purdue)
}

/// The first step of docs/test-vectors.md §4 with tracing on.
fn first_step(sc: Scenario) -> Env {
    let mut e = Env::new(sc, data(sc.campus)).unwrap();
    e.set_trace(true);
    e.step(&[[0.0, 1.0], [0.25, 0.5]], &[0, 1]).unwrap();
    e
}

/// Runs the purdue scripted-A action file (UGV choices replaced by "stay" where masked).
fn scripted_episode(sc: Scenario, seed: u64) -> Env {
    let mut e = Env::new(sc, data(sc.campus)).unwrap();
    e.reset(seed);
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../data/episodes/purdue-scripted-a.csv");
    let file = agsc_train::sim::replay::read_action_file(&path, 2, 2, 100).unwrap();
    for row in &file.rows {
        let ugv: Vec<usize> = (0..2)
            .map(|g| if e.mask(g)[row.ugv[g]] { row.ugv[g] } else { 0 })
            .collect();
        e.step(&row.uav, &ugv).unwrap();
    }
    e
}

#[test]
fn paper_profile_flips_every_switch_and_only_the_listed_constants() {
    let r = Scenario::new(Campus::Ncsu, Profile::Reference);
    let p = Scenario::new(Campus::Ncsu, Profile::Paper);
    let (rs, ps) = (r.switches, p.switches);
    assert_eq!((rs.los, ps.los), (LosModel::Shifted, LosModel::Plain));
    assert!(!rs.relay_direct_term && ps.relay_direct_term);
    assert!(!rs.g2g_fading && ps.g2g_fading);
    assert!(!rs.collect_for_tau && ps.collect_for_tau);
    assert!(!rs.ugv_range_limit && ps.ugv_range_limit);
    assert_eq!(
        (rs.metrics, ps.metrics),
        (MetricDefinition::Coded, MetricDefinition::Paper)
    );
    assert!(!rs.distinct_pois_per_subchannel && ps.distinct_pois_per_subchannel);
    assert_eq!((r.uav_speed_max, p.uav_speed_max), (20.0, 18.0));
    assert_eq!((r.uav_height(), p.uav_height()), (50.0, 60.0));
    assert_eq!((r.poi_data0, p.poi_data0), (2e9, 3e9));
    // Everything else is identical: copy the differing items over and compare whole structs.
    let mut q = p;
    q.profile = r.profile;
    q.switches = r.switches;
    q.channel.los = r.channel.los;
    q.uav_speed_max = r.uav_speed_max;
    q.channel.uav_height = r.channel.uav_height;
    q.poi_data0 = r.poi_data0;
    assert_eq!(q, r);
}

#[test]
fn item_los_probability() {
    let r = reference();
    let mut p = r;
    p.set_los(LosModel::Plain);
    // 1/(1 + 9.6·exp(−0.16·30°)) at d = 100 (30° elevation).
    let want = 1.0 / (1.0 + 9.6 * (-0.16f64 * 30.0).exp());
    assert!((channel::los_probability(&p.channel, 100.0) - want).abs() < 1e-12);
    assert!((channel::los_probability(&r.channel, 100.0) - 0.731498153).abs() < 1e-9);
    // In the environment the G2A SINRs change, the G2G ones do not.
    let (a, b) = (first_step(r), first_step(p));
    for (x, y) in a.events().iter().zip(b.events()) {
        assert_ne!(x.link.sinr_g2a, y.link.sinr_g2a);
        assert_eq!(x.link.sinr_g2g, y.link.sinr_g2g);
    }
}

#[test]
fn item_relay_sinr_direct_term() {
    let r = reference();
    let mut p = r;
    p.switches.relay_direct_term = true;
    let (a, b) = (first_step(r), first_step(p));
    for (x, y) in a.events().iter().zip(b.events()) {
        assert!(y.link.sinr_relay > x.link.sinr_relay);
        assert_eq!(x.link.sinr_g2a, y.link.sinr_g2a);
        assert_eq!(x.link.sinr_g2g, y.link.sinr_g2g);
    }
}

#[test]
fn item_g2g_rayleigh_fading() {
    let r = reference();
    let mut p = r;
    p.switches.g2g_fading = true;
    let a = scripted_episode(r, 1);
    let b1 = scripted_episode(p, 1);
    let b1_again = scripted_episode(p, 1);
    let b2 = scripted_episode(p, 2);
    assert_ne!(a.returns(), b1.returns());
    assert_eq!(b1.returns(), b1_again.returns(), "same seed, same fading");
    assert_ne!(b1.returns(), b2.returns(), "other seed, other fading");
    // |h|² ~ Exp(1): the ratio of faded to unfaded G2G SINR has mean ≈ 1 over many draws.
    let mut ratios = Vec::new();
    for seed in 0..200 {
        let mut e = Env::new(p, data(Campus::Purdue)).unwrap();
        e.reset(seed);
        e.set_trace(true);
        e.step(&[[0.0, 1.0], [0.25, 0.5]], &[0, 1]).unwrap();
        let f = first_step(r);
        for (x, y) in f.events().iter().zip(e.events()) {
            ratios.push(y.link.sinr_g2g / x.link.sinr_g2g);
        }
    }
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!((mean - 1.0).abs() < 0.1, "mean |h|² = {mean}");
    assert!(ratios.iter().any(|&x| x < 0.2) && ratios.iter().any(|&x| x > 2.5));
}

#[test]
fn item_uav_speed() {
    let mut p = reference();
    p.uav_speed_max = Scenario::new(Campus::Purdue, Profile::Paper).uav_speed_max;
    let e = first_step(p);
    // a = (0, 1): 18 m/s × 10 s = 180 m south.
    assert!((e.uavs()[0].x - (610.5 + 180.0)).abs() < 1e-9);
    assert!((first_step(reference()).uavs()[0].x - 810.5).abs() < 1e-9);
}

#[test]
fn item_uav_altitude() {
    let mut p = reference();
    p.set_uav_height(Scenario::new(Campus::Purdue, Profile::Paper).uav_height());
    let e = Env::new(p, data(Campus::Purdue)).unwrap();
    assert!(e.uavs().iter().all(|u| u.z == 60.0));
    // Higher UAVs see less: 3-D range 305.25 m leaves a horizontal radius of 299.3 m, not 301.1 m.
    let r = Env::new(reference(), data(Campus::Purdue)).unwrap();
    let visible = |e: &Env| {
        let o = e.observation(0);
        (0..100).filter(|i| o[16 + 3 * i] != 0.0).count()
    };
    assert!(visible(&e) <= visible(&r));
    let (a, b) = (first_step(reference()), first_step(p));
    assert_ne!(a.events()[0].link.sinr_g2a, b.events()[0].link.sinr_g2a);
}

#[test]
fn item_initial_data() {
    let mut p = reference();
    p.poi_data0 = 3e9;
    let e = Env::new(p, data(Campus::Purdue)).unwrap();
    assert!(e.pois().iter().all(|q| q.data == 3e9));
    // Normalised observation entries stay in [0, 1] (D/D0 = 1 at reset).
    assert_eq!(e.observation(0)[16 + 3 * 4 + 2], 1.0);
}

#[test]
fn item_data_per_event() {
    let r = reference();
    let mut p = r;
    p.switches.collect_for_tau = true;
    let (a, b) = (first_step(r), first_step(p));
    // The first event of the slot sees a full PoI: amount = min(C·τ_coll, D0) with τ_coll = 10 s,
    // against min(C·1 s, D0).
    let (x, y) = (a.events()[0], b.events()[0]);
    assert_eq!(x.ti, x.link.uav_rate().min(2e9));
    assert_eq!(y.ti, (y.link.uav_rate() * 10.0).min(2e9));
    assert_eq!(x.link, y.link);
    assert!(y.ti > 9.9 * x.ti);
    assert!(b.returns()[2] > a.returns()[2]);
}

#[test]
fn item_ugv_range() {
    let r = reference();
    let mut p = r;
    p.switches.ugv_range_limit = true;
    let mut e = Env::new(p, data(Campus::Purdue)).unwrap();
    let start = e.ugvs()[0];
    let target = e.ugv_candidates(0)[9]; // 568.843 m of road away
    let dst = e.campus().grid[target.node as usize];
    let mut slots = 0;
    loop {
        let before = e.ugvs()[0];
        let choice = if slots == 0 { 9 } else { 0 };
        e.step(&[[0.0, 0.0]; 2], &[choice, 0]).unwrap();
        slots += 1;
        let after = e.ugvs()[0];
        let straight = ((after.x - before.x).powi(2) + (after.y - before.y).powi(2)).sqrt();
        // ≤ 100 m of road; the campus frame is a linear lon/lat scaling, so a straight line in it
        // can come out a fraction of a percent longer than the geodesic road length.
        assert!(straight <= 100.0 * 1.01, "moved {straight} m in one slot");
        if e.ugv_node(0) == target.node as usize {
            break;
        }
        // Mid-trip only "continue" is selectable.
        assert!(e.mask(0)[0]);
        assert!(e.mask(0)[1..].iter().all(|&m| !m));
        assert!(slots < 20);
    }
    assert_eq!(slots, (target.length / 100.0).ceil() as usize);
    assert_eq!((e.ugvs()[0].x, e.ugvs()[0].y), (dst.x, dst.y));
    assert!((start.x, start.y) != (dst.x, dst.y));
    // The reference teleports there in one slot.
    let mut q = Env::new(r, data(Campus::Purdue)).unwrap();
    q.step(&[[0.0, 0.0]; 2], &[9, 0]).unwrap();
    assert_eq!(q.ugv_node(0), target.node as usize);
}

fn metric_pair(def: MetricDefinition) -> (agsc_core::metrics::Metrics, Env) {
    let e = scripted_episode(reference(), 0);
    (e.metrics_with(def), e)
}

#[test]
fn item_sigma() {
    let (m, e) = metric_pair(MetricDefinition::Paper);
    let losses: u32 = e.totals().iter().map(|t| t.loss_count).sum();
    assert_eq!(m.sigma, losses as f64 / (3.0 * 100.0 * 4.0));
    assert!((e.metrics().sigma - 6.125e-2).abs() < 1e-15);
    assert!((m.sigma - 2.0 * e.metrics().sigma).abs() < 1e-15);
}

#[test]
fn item_xi() {
    let (m, e) = metric_pair(MetricDefinition::Paper);
    let t = e.totals();
    let want = (t[0].energy_ratio + t[1].energy_ratio) / 2.0
        + (t[2].energy_ratio + t[3].energy_ratio) / 2.0;
    assert_eq!(m.xi, want);
    assert!((e.metrics().xi - 0.218_754_955_260_882_1).abs() < 1e-12);
}

#[test]
fn item_kappa() {
    let (m, e) = metric_pair(MetricDefinition::Paper);
    let x: Vec<f64> = e.pois().iter().map(|p| (2e9 - p.data) / 2e9).collect();
    let s: f64 = x.iter().sum();
    let s2: f64 = x.iter().map(|v| v * v).sum();
    assert!((m.kappa - s * s / (100.0 * s2)).abs() < 1e-14);
    assert!((e.metrics().kappa - s * s / (100.0 * s2 + 0.01)).abs() < 1e-14);
    assert!(m.kappa > e.metrics().kappa);
}

#[test]
fn item_distinct_pois_per_subchannel() {
    let r = reference();
    let mut p = r;
    p.switches.distinct_pois_per_subchannel = true;
    let a = first_step(r);
    let b = first_step(p);
    assert!(
        a.events().iter().any(|ev| ev.i == ev.j),
        "the reference lets i = j"
    );
    assert!(b.events().iter().all(|ev| ev.i != ev.j));
    // For each UAV, the UGV's PoIs stay distinct across subchannels.
    for u in 0..2 {
        let js: Vec<usize> = b
            .events()
            .iter()
            .filter(|ev| ev.u == u)
            .map(|ev| ev.j)
            .collect();
        let mut d = js.clone();
        d.sort();
        d.dedup();
        assert_eq!(d.len(), js.len());
    }
    // Over a whole episode no event pairs one PoI with itself.
    let mut e = Env::new(p, data(Campus::Purdue)).unwrap();
    e.set_trace(true);
    for t in 0..100 {
        let a0 = (0.13 * t as f64) % 1.0;
        e.step(&[[a0, 0.5], [1.0 - a0, 0.3]], &[0, 0]).unwrap();
        assert!(e.events().iter().all(|ev| ev.i != ev.j));
    }
}

#[test]
fn whole_paper_profile_runs_on_both_campuses() {
    for campus in Campus::ALL {
        let sc = Scenario::new(campus, Profile::Paper);
        let mut e = Env::new(sc, data(campus)).unwrap();
        e.reset(3);
        let mut rng = agsc_train::bench::ActionRng::new(3);
        let (mut uav, mut ugv) = ([[0.0; 2]; 2], [0usize; 2]);
        while !e.done() {
            rng.actions(&e, &mut uav, &mut ugv);
            e.step(&uav, &ugv).unwrap();
        }
        let m = e.metrics();
        assert!(m.psi > 0.0 && m.psi <= 1.0 && m.lambda.is_finite(), "{m:?}");
        assert!(e.uavs().iter().all(|u| u.z == 60.0));
    }
}

/// The paper's sweeps vary U = G, Z, H, γ_th and D0: every combination runs whole episodes and
/// keeps the bookkeeping consistent (collected + remaining = initial data, obs dimension 4U+4G+3I).
#[test]
fn scenario_sweeps_keep_bookkeeping_consistent() {
    let sweeps: [(usize, usize, usize, f64, f64, f64); 6] = [
        (1, 1, 3, 50.0, 1.0, 2e9),
        (3, 3, 3, 50.0, 1.0, 2e9),
        (4, 2, 1, 70.0, 0.2, 2e9),
        (2, 4, 5, 90.0, 5.0, 1e9),
        (2, 2, 4, 30.0, 0.6, 3e9),
        (5, 5, 2, 50.0, 2.0, 5e8),
    ];
    for campus in Campus::ALL {
        let data = data(campus);
        for (u, g, z, h, th, d0) in sweeps {
            let mut sc = Scenario::reference(campus);
            sc.num_uav = u;
            sc.num_ugv = g;
            sc.num_subchannel = z;
            sc.set_uav_height(h);
            sc.sinr_threshold = th;
            sc.poi_data0 = d0;
            let mut e = Env::new(sc, data.clone()).unwrap();
            assert_eq!(e.obs_dim(), 4 * u + 4 * g + 300);
            assert_eq!(e.observations().len(), (u + g) * e.obs_dim());
            let mut rng = agsc_train::bench::ActionRng::new(u as u64 * 31 + z as u64);
            let (mut ua, mut ga) = (vec![[0.0; 2]; u], vec![0usize; g]);
            while !e.done() {
                rng.actions(&e, &mut ua, &mut ga);
                e.step(&ua, &ga).unwrap();
            }
            let m = e.metrics();
            let remaining: f64 = e.pois().iter().map(|p| p.data).sum();
            let total = 100.0 * d0;
            assert!(
                (m.psi - (1.0 - remaining / total)).abs() < 1e-9,
                "{u} {g} {z}: {m:?}"
            );
            assert!(e.pois().iter().all(|p| p.data >= 0.0 && p.data <= d0));
            let events: u32 = e.totals().iter().map(|t| t.loss_count).sum();
            assert!(
                events as usize <= 2 * u * z * 100,
                "more losses than events"
            );
            assert!(m.xi > 0.0 && (0.0..=1.0).contains(&m.sigma) && m.kappa >= 0.0);
            assert!(e.uavs().iter().all(|v| v.z == h));
        }
    }
}

/// Sink nodes trap a UGV: only "stay" is selectable there (docs/environment.md §2.3).
#[test]
fn sink_nodes_only_allow_staying() {
    for (campus, sinks) in [
        (Campus::Purdue, &[891726802u64, 5030761238][..]),
        (Campus::Ncsu, &[3451407133u64][..]),
    ] {
        let d = data(campus);
        for &sink in sinks {
            let idx = d.grid.iter().position(|n| n.osm_id == sink).unwrap();
            let c = d.candidates_of(idx);
            assert_eq!((c[0].node as usize, c[0].length), (idx, 0.0));
            assert!(c[1..].iter().all(|c| !c.valid()), "{sink}");
        }
        let valid_elsewhere = (0..d.grid.len())
            .filter(|&n| !sinks.contains(&d.grid[n].osm_id))
            .all(|n| d.candidates_of(n)[1].valid());
        assert!(valid_elsewhere);
    }
}
