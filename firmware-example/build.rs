//! Build script: the linker script, and the data the firmware embeds.
//!
//! * `memory.x` goes to `OUT_DIR` (cortex-m-rt's `link.x` includes it).
//! * Self-test blobs: synthetic purdue-like actors from `agsc_infer::host::BlobSpec::example`
//!   (random initialisation, 316 → 150 → 150 → head): UAV int8, UAV f32, UGV int8.
//! * Self-test cases per blob: observations built with `agsc_core::obs::build_observation` (the
//!   simulator's builder) from synthetic world states (random positions, headings, energies and
//!   PoI data, seeded), UGV masks from the blob's road grid, and the actions the **host** runtime
//!   computes for them — deterministic, and sampled with the vehicle's stream of episode seed
//!   `case` (`agsc_infer::sample`), plus the stream's next draw after it. The firmware
//!   recomputes the actions and compares bit for bit.
//! * The blob the `fly` binary flies: `$AGSC_FIRMWARE_BLOB` if set (e.g. a trained, exported
//!   policy), else the int8 UAV self-test blob; and its action rule, `fly.rule`: sampled with
//!   episode seed `$AGSC_FIRMWARE_SAMPLE_SEED` if set, else deterministic (9 bytes: `u8` 0/1,
//!   `u64` seed, little-endian).

use std::env;
use std::fs;
use std::path::{Path, PathBuf};

use agsc_core::blob::{AgentKind, Precision};
use agsc_core::obs::{build_observation, PoiState, VehicleState, WorldView};
use agsc_infer::host::{BlobSpec, SplitMix64};
use agsc_infer::sample::vehicle_rng;
use agsc_infer::{Action, Policy, Scratch};
use rand_core::RngCore;

/// Observations per blob. Three: the self-test binary (three embedded blobs, one of them f32 at
/// 284 KB) must fit the 512 KiB FLASH region. Six fitted until the blob v3 circular-mean head,
/// five until the sampled action rule (its Gamma, normal and categorical samplers overflowed it
/// by 4144 B); each case costs ≈ 2.6 KB (two 316-float observations and the expected actions).
const CASES: usize = 3;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=AGSC_FIRMWARE_BLOB");
    println!("cargo:rerun-if-env-changed=AGSC_FIRMWARE_SAMPLE_SEED");

    let blobs = [
        ("uav_i8", AgentKind::Uav, Precision::Int8, 7u64),
        ("uav_f32", AgentKind::Uav, Precision::F32, 7),
        ("ugv_i8", AgentKind::Ugv, Precision::Int8, 8),
    ];
    for (name, kind, precision, seed) in blobs {
        let bytes = BlobSpec::example(kind, seed)
            .encode(precision)
            .expect("example blob encodes");
        fs::write(out.join(format!("{name}.agsc")), &bytes).expect("write blob");
        let (obs, expected) = cases(&bytes, seed);
        fs::write(out.join(format!("{name}.obs")), obs).expect("write observations");
        fs::write(out.join(format!("{name}.expected")), expected).expect("write actions");
    }
    let fly = match env::var_os("AGSC_FIRMWARE_BLOB") {
        Some(path) => {
            println!("cargo:rerun-if-changed={}", Path::new(&path).display());
            let bytes = fs::read(&path).expect("read $AGSC_FIRMWARE_BLOB");
            Policy::from_bytes(&bytes).expect("$AGSC_FIRMWARE_BLOB is a valid policy blob");
            bytes
        }
        None => fs::read(out.join("uav_i8.agsc")).expect("read uav_i8.agsc"),
    };
    fs::write(out.join("fly.agsc"), fly).expect("write fly blob");
    let mut rule = vec![0u8; 9];
    // Unset or empty: deterministic.
    if let Some(seed) = env::var_os("AGSC_FIRMWARE_SAMPLE_SEED").filter(|s| !s.is_empty()) {
        let seed = seed
            .to_str()
            .and_then(|s| s.parse::<u64>().ok())
            .unwrap_or_else(|| {
                panic!("$AGSC_FIRMWARE_SAMPLE_SEED = {seed:?} is not an integer in 0..2^64")
            });
        rule[0] = 1;
        rule[1..].copy_from_slice(&seed.to_le_bytes());
    }
    fs::write(out.join("fly.rule"), rule).expect("write fly rule");
}

/// An action as the self-test stores it: `u8` tag (0 UAV, 1 UGV), `u32, u32` (UAV: heading and
/// speed bits; UGV: choice, 0).
fn push_action(out: &mut Vec<u8>, action: Action) {
    let (tag, a, b) = match action {
        Action::Uav { heading, speed } => (0u8, heading.to_bits(), speed.to_bits()),
        Action::Ugv { choice } => (1, u32::from(choice), 0),
    };
    out.push(tag);
    out.extend_from_slice(&a.to_le_bytes());
    out.extend_from_slice(&b.to_le_bytes());
}

/// `CASES` observations and the host runtime's actions for them, as two files:
/// observations `u32 count`, then per case `obs_dim × f32`, `mask_len × u8`; actions per case
/// the deterministic action, the action sampled with `vehicle_rng(case, agent)` (each as in
/// [`push_action`]) and that stream's next `u32`. All little-endian. The same agent and seed give the same observations (the f32 and int8 UAV
/// blobs share theirs in flash).
fn cases(bytes: &[u8], seed: u64) -> (Vec<u8>, Vec<u8>) {
    let policy = Policy::from_bytes(bytes).expect("valid blob");
    let blob = policy.blob();
    let params = blob.obs_params();
    let (nu, ng, np) = (
        usize::from(blob.dims.num_uav),
        usize::from(blob.dims.num_ugv),
        usize::from(blob.dims.num_poi),
    );
    let me = usize::from(blob.agent.index);
    let mut rng = SplitMix64(seed ^ 0xF1F0);
    let mut scratch = Scratch::<316>::new();
    let mut out = (CASES as u32).to_le_bytes().to_vec();
    let mut actions = Vec::new();
    for case in 0..CASES {
        // Cluster the vehicles around a random centre (so teammates and PoIs are in range) in
        // all but the first case, where they are spread over the campus.
        let spread = if case == 0 { 1.0 } else { 0.25 };
        let (cx, cy) = (
            rng.uniform(0.0, blob.obs.max_x as f32),
            rng.uniform(0.0, blob.obs.max_y as f32),
        );
        let mut vehicle = |k: usize| {
            let r = spread * 600.0;
            VehicleState {
                x: f64::from((cx + rng.uniform(-r, r)).clamp(0.0, blob.obs.max_x as f32)),
                y: f64::from((cy + rng.uniform(-r, r)).clamp(0.0, blob.obs.max_y as f32)),
                z: if k < nu { blob.obs.uav_height } else { 0.0 },
                heading: f64::from(rng.uniform(0.0, std::f32::consts::TAU)),
                energy: f64::from(rng.uniform(0.1, 1.0))
                    * if k < nu {
                        blob.obs.e0_uav
                    } else {
                        blob.obs.e0_ugv
                    },
            }
        };
        let vehicles: Vec<VehicleState> = (0..nu + ng).map(&mut vehicle).collect();
        let pois: Vec<PoiState> = (0..np)
            .map(|i| {
                let [x, y] = blob.poi(i).expect("poi in range");
                PoiState {
                    x: f64::from(x),
                    y: f64::from(y),
                    data: f64::from(rng.next_f32()) * blob.obs.d0,
                }
            })
            .collect();
        let view = WorldView {
            uavs: &vehicles[..nu],
            ugvs: &vehicles[nu..],
            pois: &pois,
        };
        let mut obs = vec![0.0f32; policy.obs_dim()];
        build_observation(&params, &view, me, &mut obs).expect("observation builds");
        let mut mask = vec![false; policy.mask_len()];
        if let Some(road) = blob.road {
            let node = road
                .nearest_node(vehicles[me].x, vehicles[me].y)
                .expect("non-empty grid");
            road.fill_mask(usize::from(node), &mut mask).expect("mask");
        }
        let action = policy.act(&obs, &mask, &mut scratch).expect("host acts");
        let mut stream = vehicle_rng(case as u64, me);
        let sampled = policy
            .sample(&obs, &mask, &mut scratch, &mut stream)
            .expect("host samples");
        for v in &obs {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend(mask.iter().map(|&m| u8::from(m)));
        push_action(&mut actions, action);
        push_action(&mut actions, sampled);
        actions.extend_from_slice(&stream.next_u32().to_le_bytes());
    }
    (out, actions)
}
