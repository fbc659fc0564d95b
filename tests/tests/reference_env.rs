//! The simulator against `docs/test-vectors.md` (reset states, first steps, scripted episodes) and
//! the reference episodes of data/episodes.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use agsc_core::{Campus, Profile, Scenario};
use agsc_train::scenario::load_campus;
use agsc_train::sim::replay;
use agsc_train::sim::Env;

fn env(campus: Campus) -> Env {
    let sc = Scenario::reference(campus);
    let data = load_campus(campus, sc.ugv_actions, None).unwrap();
    Env::new(sc, Arc::new(data)).unwrap()
}

fn episodes_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/episodes")
}

fn rel(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / b.abs().max(1e-12)
    }
}

fn osm(env: &Env, grid: usize) -> u64 {
    env.campus().grid[grid].osm_id
}

fn visible_pois(env: &Env, k: usize) -> Vec<usize> {
    let o = env.observation(k);
    (0..100)
        .filter(|i| o[16 + 3 * i..19 + 3 * i].iter().any(|&v| v != 0.0))
        .collect()
}

struct ResetVector {
    campus: Campus,
    uav_start: (f64, f64),
    ugv_node: u64,
    ugv_xy: (f64, f64),
    candidates: [u64; 10],
    lengths: [f64; 10],
    obs16: [f64; 16],
    uav_visible: Vec<usize>,
    car_visible: Vec<usize>,
    sums: (f64, f64),
}

fn reset_vectors() -> Vec<ResetVector> {
    vec![
        ResetVector {
            campus: Campus::Purdue,
            uav_start: (610.5, 836.0),
            ugv_node: 4764229184,
            ugv_xy: (619.0304433173914, 758.3464856677423),
            candidates: [
                4764229184, 4764229175, 37982010, 37998868, 37987667, 5030761272, 37982013,
                37998869, 6665092448, 6774435122,
            ],
            lengths: [
                0.0, 105.753, 313.193, 320.941, 328.106, 417.752, 418.906, 435.685, 534.07, 568.843,
            ],
            obs16: [
                0.5,
                0.5,
                0.0,
                1.0,
                0.5,
                0.5,
                0.0,
                1.0,
                0.5069863796234131,
                0.45355650782585144,
                0.0,
                1.0,
                0.5069863796234131,
                0.45355650782585144,
                0.0,
                1.0,
            ],
            uav_visible: vec![4, 14, 28, 45, 81, 96],
            car_visible: vec![4, 14, 28, 30, 45, 55, 78, 81, 95, 96],
            sums: (19.0988156, 25.9672872),
        },
        ResetVector {
            campus: Campus::Ncsu,
            uav_start: (1359.0, 1627.5),
            ugv_node: 195574308,
            ugv_xy: (1369.23868015876, 1664.8853955563811),
            candidates: [
                195574308, 195574306, 195576642, 1145490145, 195563512, 195489460, 195410419,
                195511184, 1153222739, 1756767559,
            ],
            lengths: [
                0.0, 136.04, 294.637, 338.503, 367.754, 411.627, 541.961, 684.777, 688.87, 699.866,
            ],
            obs16: [
                0.5,
                0.5,
                0.0,
                1.0,
                0.5,
                0.5,
                0.0,
                1.0,
                0.5037670135498047,
                0.5114855170249939,
                0.0,
                1.0,
                0.5037670135498047,
                0.5114855170249939,
                0.0,
                1.0,
            ],
            uav_visible: vec![
                4, 5, 11, 12, 14, 17, 20, 21, 22, 26, 29, 30, 33, 34, 35, 41, 42, 49, 54, 55, 56,
                58, 63, 69, 71, 72, 73, 75, 82, 83, 85, 90, 92, 95, 98,
            ],
            car_visible: vec![
                4, 5, 11, 12, 14, 17, 20, 21, 22, 26, 29, 30, 33, 34, 35, 41, 42, 49, 53, 54, 55,
                56, 58, 63, 69, 71, 72, 73, 75, 82, 83, 85, 90, 92, 95, 98,
            ],
            sums: (80.3073331, 82.6359553),
        },
    ]
}

#[test]
fn reset_states() {
    for v in reset_vectors() {
        let e = env(v.campus);
        let sc = e.scenario();
        assert_eq!(sc.obs_range, sc.max_x.min(sc.max_y) / 4.0);
        for u in e.uavs() {
            assert_eq!((u.x, u.y, u.z), (v.uav_start.0, v.uav_start.1, 50.0));
        }
        for g in 0..2 {
            assert_eq!(osm(&e, e.ugv_node(g)), v.ugv_node);
            let s = e.ugvs()[g];
            assert!((s.x - v.ugv_xy.0).abs() < 1e-9 && (s.y - v.ugv_xy.1).abs() < 1e-9);
            let cands = e.ugv_candidates(g);
            for (c, (&id, &len)) in cands.iter().zip(v.candidates.iter().zip(&v.lengths)) {
                assert_eq!(osm(&e, c.node as usize), id);
                assert!((c.length - len).abs() < 1e-3, "{} vs {len}", c.length);
            }
            assert!(e.mask(g).iter().all(|&m| m));
        }
        // uav1 and car1 share the same first 16 entries; same-type agents see identically.
        // The vectors were printed from a NumPy-2 run of the reference, whose float32 scalar
        // promotion moves some entries by an f32 ulp or so (docs/environment.md: "observations within
        // 2e-6"); we compute in f64 and round once, as the authors' NumPy-1.x setup does.
        for k in [0, 2] {
            for (a, b) in e.observation(k)[..16].iter().zip(&v.obs16) {
                assert!((*a as f64 - b).abs() <= 2e-7, "agent {k}: {a} vs {b}");
            }
        }
        assert_eq!(e.observation(0), e.observation(1));
        assert_eq!(e.observation(2), e.observation(3));
        assert_eq!(visible_pois(&e, 0), v.uav_visible);
        assert_eq!(visible_pois(&e, 2), v.car_visible);
        let sum = |k: usize| e.observation(k).iter().map(|&x| x as f64).sum::<f64>();
        assert!((sum(0) - v.sums.0).abs() < 2e-6, "{}", sum(0));
        assert!((sum(2) - v.sums.1).abs() < 2e-6, "{}", sum(2));
    }
}

type EventRow = (
    usize,
    usize,
    usize,
    usize,
    usize,
    [f64; 6],
    bool,
    bool,
    f64,
    f64,
);

struct FirstStep {
    campus: Campus,
    uav: [(f64, f64, f64); 2],
    car2: (u64, f64, f64, f64),
    rewards: [f64; 4],
    events: Vec<EventRow>,
}

fn first_steps() -> Vec<FirstStep> {
    vec![
        FirstStep {
            campus: Campus::Purdue,
            uav: [(810.5, 836.0, 0.0), (610.5, 936.0, 4.71238898038469)],
            car2: (
                4764229175,
                668.3889795713577,
                706.0508251116034,
                0.8142834182897027,
            ),
            rewards: [
                -6.217188545377e-04,
                -4.979151936273e-04,
                1.756247276039e-03,
                1.486693436165e-03,
            ],
            events: vec![
                (
                    0,
                    1,
                    0,
                    14,
                    45,
                    [
                        1.714234e+00,
                        9.333656e+04,
                        1.575379e+02,
                        2.881090e+07,
                        3.302034e+08,
                        1.461737e+08,
                    ],
                    true,
                    true,
                    2.881090e+07,
                    1.461737e+08,
                ),
                (
                    0,
                    1,
                    1,
                    81,
                    14,
                    [
                        9.911091e-01,
                        3.420906e+05,
                        4.225573e+01,
                        1.987145e+07,
                        3.676805e+08,
                        1.086964e+08,
                    ],
                    false,
                    true,
                    1.987145e+07,
                    1.086964e+08,
                ),
                (
                    0,
                    1,
                    2,
                    52,
                    81,
                    [
                        6.482863e-01,
                        3.820601e+05,
                        3.773049e+01,
                        1.441934e+07,
                        3.708689e+08,
                        1.055080e+08,
                    ],
                    false,
                    true,
                    1.441934e+07,
                    1.055080e+08,
                ),
                (
                    1,
                    0,
                    0,
                    81,
                    14,
                    [
                        1.166201e+00,
                        9.588488e+04,
                        2.047409e+02,
                        2.230334e+07,
                        3.309806e+08,
                        1.536937e+08,
                    ],
                    true,
                    true,
                    2.230334e+07,
                    1.536937e+08,
                ),
                (
                    1,
                    0,
                    1,
                    14,
                    81,
                    [
                        8.574848e-01,
                        1.134333e+05,
                        1.729122e+02,
                        1.786701e+07,
                        3.358300e+08,
                        1.488443e+08,
                    ],
                    false,
                    true,
                    1.786701e+07,
                    1.488443e+08,
                ),
                (
                    1,
                    0,
                    2,
                    28,
                    28,
                    [
                        9.999990e-01,
                        1.967525e+05,
                        9.926526e+01,
                        1.999999e+07,
                        3.517206e+08,
                        1.329536e+08,
                    ],
                    false,
                    true,
                    1.999999e+07,
                    1.329536e+08,
                ),
            ],
        },
        FirstStep {
            campus: Campus::Ncsu,
            uav: [(1559.0, 1627.5, 0.0), (1359.0, 1727.5, 4.71238898038469)],
            car2: (
                195574306,
                1491.9769669376444,
                1723.1315612796602,
                5.8400994614761625,
            ),
            rewards: [
                -2.387082520474e-05,
                -7.200968575567e-04,
                1.838842449123e-03,
                2.249351563531e-03,
            ],
            events: vec![
                (
                    0,
                    1,
                    0,
                    17,
                    14,
                    [
                        1.253930e+02,
                        1.216390e+05,
                        7.370805e+02,
                        1.396354e+08,
                        3.378452e+08,
                        1.905527e+08,
                    ],
                    true,
                    true,
                    1.396354e+08,
                    1.905527e+08,
                ),
                (
                    0,
                    1,
                    1,
                    82,
                    17,
                    [
                        2.119130e-01,
                        2.150811e+05,
                        4.164210e+02,
                        5.545723e+06,
                        3.542906e+08,
                        1.741072e+08,
                    ],
                    false,
                    true,
                    5.545723e+06,
                    1.741072e+08,
                ),
                (
                    0,
                    1,
                    2,
                    92,
                    92,
                    [
                        9.999997e-01,
                        4.726304e+05,
                        1.889568e+02,
                        2.000000e+07,
                        3.770071e+08,
                        1.513906e+08,
                    ],
                    false,
                    true,
                    2.000000e+07,
                    1.513906e+08,
                ),
                (
                    1,
                    0,
                    0,
                    14,
                    14,
                    [
                        9.999999e-01,
                        1.114679e+06,
                        3.749301e+02,
                        2.000000e+07,
                        4.017640e+08,
                        1.710864e+08,
                    ],
                    false,
                    true,
                    2.000000e+07,
                    1.710864e+08,
                ),
                (
                    1,
                    0,
                    1,
                    56,
                    56,
                    [
                        9.999998e-01,
                        1.788260e+06,
                        2.333290e+02,
                        2.000000e+07,
                        4.154025e+08,
                        1.574478e+08,
                    ],
                    false,
                    true,
                    2.000000e+07,
                    1.574478e+08,
                ),
                (
                    1,
                    0,
                    2,
                    95,
                    95,
                    [
                        9.999995e-01,
                        5.804339e+06,
                        7.119449e+01,
                        1.999999e+07,
                        4.493740e+08,
                        1.234763e+08,
                    ],
                    false,
                    true,
                    1.999999e+07,
                    1.234763e+08,
                ),
            ],
        },
    ]
}

/// docs/test-vectors.md §4/§5: step 1 with uav1 = (0, 1), uav2 = (0.25, 0.5), car1 = 0, car2 = 1.
#[test]
fn first_step_event_tables() {
    for v in first_steps() {
        let mut e = env(v.campus);
        e.set_trace(true);
        e.step(&[[0.0, 1.0], [0.25, 0.5]], &[0, 1]).unwrap();
        for (u, want) in e.uavs().iter().zip(&v.uav) {
            assert!((u.x - want.0).abs() < 1e-9 && (u.y - want.1).abs() < 1e-9);
            assert!((u.heading - want.2).abs() < 1e-12);
        }
        assert_eq!(osm(&e, e.ugv_node(0)), osm(&e, e.campus().start_node));
        assert_eq!(osm(&e, e.ugv_node(1)), v.car2.0);
        let c2 = e.ugvs()[1];
        assert!((c2.x - v.car2.1).abs() < 1e-9 && (c2.y - v.car2.2).abs() < 1e-9);
        assert!((c2.heading - v.car2.3).abs() < 1e-12);
        assert_eq!(e.ugvs()[0].heading, 0.0);
        for (r, w) in e.rewards().iter().zip(&v.rewards) {
            assert!(rel(*r, *w) < 1e-9, "reward {r} vs {w}");
        }
        let ev = e.events();
        assert_eq!(ev.len(), v.events.len());
        for (got, want) in ev.iter().zip(&v.events) {
            let (u, g, z, i, j, vals, ok_i, ok_j, ti, tj) = *want;
            assert_eq!((got.u, got.g, got.z, got.i, got.j), (u, g, z, i, j));
            let l = got.link;
            let have = [
                l.sinr_g2a,
                l.sinr_relay,
                l.sinr_g2g,
                l.rate_g2a,
                l.rate_relay,
                l.rate_g2g,
            ];
            for (h, w) in have.iter().zip(&vals) {
                assert!(rel(*h, *w) < 6e-7, "{h} vs {w}");
            }
            assert_eq!((got.ok_i, got.ok_j), (ok_i, ok_j));
            assert!(rel(got.ti, ti) < 6e-7 && rel(got.tj, tj) < 6e-7);
        }
    }
}

/// The scripted policies of docs/test-vectors.md §6, generated from their definitions.
fn scripted_actions(e: &Env, policy: char, t: usize) -> ([[f64; 2]; 2], [usize; 2]) {
    let valid = |g: usize| -> Vec<usize> { (0..10).filter(|&a| e.mask(g)[a]).collect() };
    match policy {
        'a' => {
            let mut uav = [[0.0; 2]; 2];
            for (u, a) in uav.iter_mut().enumerate() {
                let a0 = (0.13 * t as f64 + 0.5 * u as f64) % 1.0;
                let a1 = 0.3 + 0.7 * ((0.37 * t as f64 + 0.11 * u as f64) % 1.0);
                *a = [a0 as f32 as f64, a1 as f32 as f64];
            }
            let mut ugv = [0; 2];
            for (g, c) in ugv.iter_mut().enumerate() {
                let v = valid(g);
                *c = v[(3 * t + g) % v.len()];
            }
            (uav, ugv)
        }
        _ => {
            let v0 = valid(0);
            let v1 = valid(1);
            let c1 = if v1.len() > 1 { v1[1] } else { v1[0] };
            (
                [[0.5, 1.0], [0.75, 0.9f32 as f64]],
                [*v0.last().unwrap(), c1],
            )
        }
    }
}

struct ScriptedVector {
    campus: Campus,
    policy: char,
    first3: [([f64; 4], [u64; 2]); 3],
    loss_ratio: [f64; 4],
    collect: [f64; 4],
    energy: [f64; 4],
    uuf: f64,
}

fn scripted_vectors() -> Vec<ScriptedVector> {
    vec![
        ScriptedVector {
            campus: Campus::Purdue,
            policy: 'a',
            first3: [
                (
                    [
                        -7.5801600568e-04,
                        -7.3477897906e-04,
                        3.9337050521e-03,
                        -3.1519666461e-04,
                    ],
                    [4764229184, 4764229175],
                ),
                (
                    [
                        -4.8309354716e-04,
                        5.8312654002e-04,
                        9.7280416059e-04,
                        1.8165759636e-03,
                    ],
                    [37998868, 37987667],
                ),
                (
                    [
                        3.4213010068e-05,
                        9.8711969671e-04,
                        2.1146140644e-03,
                        1.1338028586e-03,
                    ],
                    [877150814, 6774483612],
                ),
            ],
            loss_ratio: [1.3e-01, 1.0833333333e-01, 6.6666666667e-03, 0.0],
            collect: [
                5.5004491195e-02,
                6.1284622883e-02,
                1.5151655073e-01,
                1.2940786964e-01,
            ],
            energy: [
                9.2727963848e-02,
                9.2727963848e-02,
                3.6740141959e-01,
                3.2216247376e-01,
            ],
            uuf: 1.5344639410e+00,
        },
        ScriptedVector {
            campus: Campus::Ncsu,
            policy: 'a',
            first3: [
                (
                    [
                        -2.9082975316e-05,
                        -1.2717143262e-04,
                        4.0988953982e-03,
                        -3.3090057299e-04,
                    ],
                    [195574308, 195574306],
                ),
                (
                    [
                        5.0974945437e-05,
                        5.0886085494e-04,
                        4.8882946179e-03,
                        -5.4795982890e-04,
                    ],
                    [1145490145, 195563512],
                ),
                (
                    [
                        -7.8857404430e-04,
                        1.4195679897e-03,
                        1.0063710377e-03,
                        2.6514733081e-03,
                    ],
                    [195574308, 195576642],
                ),
            ],
            loss_ratio: [
                2.8333333333e-02,
                9.0e-02,
                8.8333333333e-02,
                1.3666666667e-01,
            ],
            collect: [
                1.0663681716e-01,
                6.4464635874e-02,
                9.5978036645e-02,
                1.1089313303e-01,
            ],
            energy: [
                9.2727963848e-02,
                9.2727963848e-02,
                4.3467229145e-01,
                4.3244703252e-01,
            ],
            uuf: 1.8583900085e+00,
        },
        ScriptedVector {
            campus: Campus::Purdue,
            policy: 'b',
            first3: [
                (
                    [
                        6.2564702479e-04,
                        -2.4863301604e-04,
                        -4.6030901576e-03,
                        3.2885835369e-03,
                    ],
                    [6774435122, 4764229175],
                ),
                (
                    [
                        5.4464583981e-04,
                        1.8737227432e-03,
                        -4.1706378102e-03,
                        4.0397188875e-03,
                    ],
                    [5030761238, 4764229184],
                ),
                (
                    [
                        1.9757694533e-03,
                        2.2390987671e-03,
                        -4.2121050000e-04,
                        3.2885835369e-03,
                    ],
                    [5030761238, 4764229175],
                ),
            ],
            loss_ratio: [5.0e-03, 3.3333333333e-03, 0.0, 0.0],
            collect: [8.1940269252e-02, 1.0392173267e-01, 0.0, 2.2509878298e-01],
            energy: [
                1.1251903271e-01,
                1.1206902313e-01,
                1.0010471394e-01,
                6.3039332922e-02,
            ],
            uuf: 1.8330388971e+00,
        },
        ScriptedVector {
            campus: Campus::Ncsu,
            policy: 'b',
            first3: [
                (
                    [
                        3.3639465040e-04,
                        7.3500345700e-04,
                        -8.3371214008e-03,
                        4.8296037000e-03,
                    ],
                    [1756767559, 195574306],
                ),
                (
                    [
                        3.7164947771e-05,
                        8.3888097767e-04,
                        -3.7075044510e-03,
                        -3.3090057299e-04,
                    ],
                    [195574308, 195574308],
                ),
                (
                    [
                        8.6172272314e-04,
                        5.9591176929e-04,
                        -8.3371214008e-03,
                        4.8296037000e-03,
                    ],
                    [1756767559, 195574306],
                ),
            ],
            loss_ratio: [0.0; 4],
            collect: [
                9.2573591303e-02,
                5.7416384248e-02,
                1.7650052460e-01,
                7.4150738526e-02,
            ],
            energy: [
                1.1271526542e-01,
                1.1175180204e-01,
                1.6564731750e+00,
                6.6180114597e-02,
            ],
            uuf: 1.5984010361e+00,
        },
    ]
}

/// docs/test-vectors.md §6: the scripted policies, generated here from their definitions, give the
/// listed first-step rewards and car nodes, the final info, and the exact action files.
#[test]
fn scripted_episodes_from_their_definitions() {
    for v in scripted_vectors() {
        let mut e = env(v.campus);
        let mut file = replay::ActionFile {
            num_uav: 2,
            num_ugv: 2,
            rows: Vec::new(),
        };
        for t in 0..100 {
            let (uav, ugv) = scripted_actions(&e, v.policy, t);
            file.rows.push(replay::ActionRow {
                uav: uav.to_vec(),
                ugv: ugv.to_vec(),
            });
            e.step(&uav, &ugv).unwrap();
            if t < 3 {
                let (r, nodes) = v.first3[t];
                for (a, b) in e.rewards().iter().zip(&r) {
                    assert!(
                        rel(*a, *b) < 1e-9,
                        "{:?} {} step {t}: {a} vs {b}",
                        v.campus,
                        v.policy
                    );
                }
                assert_eq!([osm(&e, e.ugv_node(0)), osm(&e, e.ugv_node(1))], nodes);
            }
        }
        let info = e.final_info().unwrap();
        for k in 0..4 {
            assert!((info.loss_ratio[k] - v.loss_ratio[k]).abs() < 1e-10);
            assert!((info.collect_data_ratio[k] - v.collect[k]).abs() < 1e-10);
            assert!((info.energy_consumption_ratio[k] - v.energy[k]).abs() < 1e-9);
        }
        assert!(rel(info.uav_util_factor, v.uuf) < 1e-9);
        // The generated actions equal the committed action file, value for value.
        let name = format!("{}-scripted-{}.csv", v.campus.name(), v.policy);
        let path = episodes_dir().join(&name);
        let committed = replay::read_action_file(&path, 2, 2, 100).unwrap();
        assert_eq!(committed, file, "{name}");
    }
}

fn expected(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(episodes_dir().join(name)).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Every episode of data/episodes reproduces its .expected.json (all metrics and returns).
#[test]
fn reference_episodes_reproduce() {
    let mut names: Vec<String> = std::fs::read_dir(episodes_dir())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".csv"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 6);
    for name in names {
        let want = expected(&name.replace(".csv", ".expected.json"));
        let campus = Campus::from_name(want["campus"].as_str().unwrap()).unwrap();
        let mut e = env(campus);
        let path = episodes_dir().join(&name);
        let file = replay::read_action_file(&path, 2, 2, 100).unwrap();
        let out = replay::replay(&mut e, &file, &path).unwrap();
        let m = out.metrics;
        for (key, got) in [
            ("psi", m.psi),
            ("sigma", m.sigma),
            ("xi", m.xi),
            ("kappa", m.kappa),
            ("lambda", m.lambda),
        ] {
            let w = want[key].as_f64().unwrap();
            assert!(rel(got, w) < 1e-9, "{name} {key}: {got} vs {w}");
        }
        let rets = want["returns"].as_array().unwrap();
        for (k, (got, w)) in out.returns.iter().zip(rets).enumerate() {
            let w = w.as_f64().unwrap();
            assert!(
                (got - w).abs() <= 1e-9 * w.abs().max(1e-3),
                "{name} return {k}: {got} vs {w}"
            );
        }
    }
}

/// Same actions ⇒ identical numbers, bit for bit, across runs and environment copies.
#[test]
fn deterministic_replays() {
    for profile in [Profile::Reference, Profile::Paper] {
        let sc = Scenario::new(Campus::Purdue, profile);
        let data = Arc::new(load_campus(Campus::Purdue, 10, None).unwrap());
        let mut a = Env::new(sc, data.clone()).unwrap();
        let mut b = Env::new(sc, data).unwrap();
        let path = episodes_dir().join("purdue-scripted-a.csv");
        let file = replay::read_action_file(&path, 2, 2, 100).unwrap();
        // The paper profile's road-following UGVs accept only "continue" mid-trip: replay with 0s.
        let ugv_ok = |e: &Env, g: usize, c: usize| if e.mask(g)[c] { c } else { 0 };
        for _ in 0..2 {
            a.reset(7);
            b.reset(7);
            for row in &file.rows {
                let ua = [ugv_ok(&a, 0, row.ugv[0]), ugv_ok(&a, 1, row.ugv[1])];
                let ub = [ugv_ok(&b, 0, row.ugv[0]), ugv_ok(&b, 1, row.ugv[1])];
                a.step(&row.uav, &ua).unwrap();
                b.step(&row.uav, &ub).unwrap();
                assert_eq!(a.observations(), b.observations());
                assert_eq!(a.rewards(), b.rewards());
            }
            assert_eq!(a.returns(), b.returns());
            assert_eq!(a.metrics(), b.metrics());
        }
    }
}
