//! The onboard agent against synthetic SITL bursts encoded with the mavlink crate
//! (docs/mavlink.md): setpoints equal `Policy::act` + the action codec on the observation the
//! simulator's builder produces, staleness gives zeros, telemetry loss stops the setpoints,
//! policy errors give the safe action, and no byte sequence makes the agent panic.

use agsc_core::action::uav_velocity;
use agsc_core::blob::{AgentKind, Precision};
use agsc_core::frame::NedFrame;
use agsc_core::obs::{build_observation, PoiState, VehicleState, WorldView};
use agsc_infer::agent::inbound::{Inbound, ID_DEBUG_FLOAT_ARRAY};
use agsc_infer::agent::mavlink::dialects::common::{
    MavMessage, MavModeFlag, MavType, ATTITUDE_DATA, BATTERY_STATUS_DATA, DEBUG_FLOAT_ARRAY_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, SYSTEM_TIME_DATA,
};
use agsc_infer::agent::mavlink::{
    self, calculate_crc, MAVLinkV2MessageRaw, MavHeader, MessageData,
};
use agsc_infer::agent::{
    AgentConfig, AgentState, DefaultAgent, Outbound, SerialLink, Setpoint, POI_CHUNK,
    TASK_SERVER_COMPID, TASK_SERVER_SYSID, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY,
};
use agsc_infer::host::{BlobSpec, SplitMix64};
use agsc_infer::sample::vehicle_rng;
use agsc_infer::{Action, ActionRule, InferError, Policy, Scratch};
use proptest::prelude::*;

const TAU_MS: u32 = 10_000;

/// The simulator's state of one slot: every vehicle (agent order) and the PoIs' remaining data.
#[derive(Clone, Debug)]
struct World {
    vehicles: Vec<VehicleState>,
    data: Vec<f64>,
}

fn blob(kind: AgentKind, precision: Precision) -> Vec<u8> {
    BlobSpec::example(kind, 11)
        .encode(precision)
        .expect("example blob encodes")
}

/// A world whose every value survives the wire exactly: positions on a 0.25 m grid, energies in
/// whole hJ below E0, heading 0 (yaw = π), PoI fractions that are `f32`.
fn exact_world(seed: u64) -> World {
    let mut rng = SplitMix64(seed);
    let grid =
        |rng: &mut SplitMix64, lo: f32, hi: f32| (rng.uniform(lo, hi) * 4.0).round() as f64 / 4.0;
    // Observer-centred cluster so that teammates and some PoIs are in range, one vehicle far.
    let centres = [
        (600.0, 800.0),
        (700.0, 850.0),
        (650.0, 700.0),
        (100.0, 100.0),
    ];
    let vehicles = centres
        .iter()
        .enumerate()
        .map(|(k, &(cx, cy))| VehicleState {
            x: cx + grid(&mut rng, -20.0, 20.0),
            y: cy + grid(&mut rng, -20.0, 20.0),
            z: if k < 2 { 50.0 } else { 0.0 },
            heading: 0.0,
            energy: if k < 2 { 1.5e6 } else { 2.0e6 } - 100.0 * f64::from(rng.next_u64() as u16),
        })
        .collect();
    let data = (0..100).map(|_| f64::from(rng.next_f32()) * 2e9).collect();
    World { vehicles, data }
}

/// [`exact_world`] with random headings (not exact through `ATTITUDE.yaw`'s `f32`).
fn headed_world(seed: u64) -> World {
    let mut w = exact_world(seed);
    let mut rng = SplitMix64(seed ^ 77);
    for v in &mut w.vehicles {
        v.heading = f64::from(rng.uniform(0.0, std::f32::consts::TAU));
    }
    w
}

fn header(sysid: u8, compid: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(sysid),
        component_id: compid,
        sequence: 0,
    }
}

fn frame(h: MavHeader, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(h, msg);
    raw.raw_bytes().to_vec()
}

/// A `DEBUG_FLOAT_ARRAY` frame with `data` (an extension field mavlink 0.21 only generates with
/// `mav2-message-extensions`): payload per the MAVLink spec, trailing zeros stripped, X.25 CRC
/// with the message's CRC_EXTRA from the mavlink crate.
fn debug_float_array(
    time_usec: u64,
    array_id: u16,
    name: &str,
    data: &[f32; POI_CHUNK],
) -> Vec<u8> {
    let mut payload = Vec::new();
    payload.extend_from_slice(&time_usec.to_le_bytes());
    payload.extend_from_slice(&array_id.to_le_bytes());
    let mut n = [0u8; 10];
    n[..name.len()].copy_from_slice(name.as_bytes());
    payload.extend_from_slice(&n);
    for v in data {
        payload.extend_from_slice(&v.to_le_bytes());
    }
    while payload.last() == Some(&0) && payload.len() > 1 {
        payload.pop();
    }
    let id = ID_DEBUG_FLOAT_ARRAY.to_le_bytes();
    let mut f = vec![
        0xFD,
        payload.len() as u8,
        0,
        0,
        0,
        TASK_SERVER_SYSID,
        TASK_SERVER_COMPID,
        id[0],
        id[1],
        id[2],
    ];
    f.extend_from_slice(&payload);
    let crc = calculate_crc(&f[1..], DEBUG_FLOAT_ARRAY_DATA::EXTRA_CRC);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

/// What to leave out of a burst.
#[derive(Clone, Copy, Default)]
struct Omit {
    /// Vehicle whose four telemetry messages are left out.
    vehicle: Option<usize>,
    /// PoI chunk left out.
    chunk: Option<u16>,
    /// No SYSTEM_TIME at the end.
    system_time: bool,
}

/// Slot `t`'s burst in docs/mavlink.md order.
fn burst(policy: &Policy<'_>, w: &World, t: u32, omit: Omit) -> Vec<u8> {
    let blob = policy.blob();
    let frame_ll = agsc_core::frame::CampusFrame::from(blob.frame);
    let ms = t * TAU_MS;
    let mut out = Vec::new();
    let chunks = w.data.len().div_ceil(POI_CHUNK);
    for c in 0..chunks as u16 {
        if omit.chunk == Some(c) {
            continue;
        }
        let mut data = [f32::NAN; POI_CHUNK];
        for (j, d) in data.iter_mut().enumerate() {
            if let Some(v) = w.data.get(usize::from(c) * POI_CHUNK + j) {
                *d = (v / blob.obs.d0) as f32;
            }
        }
        out.extend(debug_float_array(
            u64::from(ms) * 1000,
            c,
            "POI_DATA",
            &data,
        ));
    }
    let ned = NedFrame::CAMPUS_CORNER;
    for (k, v) in w.vehicles.iter().enumerate() {
        if omit.vehicle == Some(k) {
            continue;
        }
        let h = header(1 + k as u8, 1);
        // Campus angle θ of the stored heading h = (−θ) mod 2π; yaw = π − θ.
        let theta = (2.0 * std::f64::consts::PI - v.heading) % (2.0 * std::f64::consts::PI);
        let yaw = (std::f64::consts::PI - theta) as f32;
        out.extend(frame(
            h,
            &MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                yaw,
                ..Default::default()
            }),
        ));
        let e0 = if k < usize::from(blob.dims.num_uav) {
            blob.obs.e0_uav
        } else {
            blob.obs.e0_ugv
        };
        let consumed = ((e0 - v.energy) / 100.0).round() as i32;
        out.extend(frame(
            h,
            &MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                energy_consumed: consumed,
                battery_remaining: (100.0 * v.energy / e0).clamp(0.0, 100.0) as i8,
                ..Default::default()
            }),
        ));
        let (lon, lat) = frame_ll.xy_to_lonlat(v.x, v.y);
        out.extend(frame(
            h,
            &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: ms,
                lat: (lat * 1e7).round() as i32,
                lon: (lon * 1e7).round() as i32,
                relative_alt: (v.z * 1000.0) as i32,
                ..Default::default()
            }),
        ));
        let [n, e, d] = ned.campus_to_ned(v.x, v.y, v.z);
        out.extend(frame(
            h,
            &MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: n as f32,
                y: e as f32,
                z: d as f32,
                ..Default::default()
            }),
        ));
        out.extend(frame(
            h,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                // Disarmed, as the server boots (mavlink's `Default` is SAFETY_ARMED, the
                // first flag, which the agent would take as "arming done").
                base_mode: MavModeFlag::empty(),
                ..Default::default()
            }),
        ));
    }
    if !omit.system_time {
        out.extend(frame(
            header(TASK_SERVER_SYSID, TASK_SERVER_COMPID),
            &MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_boot_ms: ms,
                time_unix_usec: 0,
            }),
        ));
    }
    out
}

/// The observation the simulator's builder makes for the policy's agent; `hidden_vehicle` /
/// `hidden_pois` are given NaN positions (not visible).
fn sim_observation(
    policy: &Policy<'_>,
    w: &World,
    hidden_vehicle: Option<usize>,
    hidden_pois: std::ops::Range<usize>,
) -> Vec<f32> {
    let blob = policy.blob();
    let mut vehicles = w.vehicles.clone();
    if let Some(k) = hidden_vehicle {
        vehicles[k].x = f64::NAN;
    }
    let pois: Vec<PoiState> = (0..w.data.len())
        .map(|i| {
            let [x, y] = blob.poi(i).expect("poi");
            PoiState {
                x: if hidden_pois.contains(&i) {
                    f64::NAN
                } else {
                    f64::from(x)
                },
                y: f64::from(y),
                data: w.data[i],
            }
        })
        .collect();
    let nu = usize::from(blob.dims.num_uav);
    let view = WorldView {
        uavs: &vehicles[..nu],
        ugvs: &vehicles[nu..],
        pois: &pois,
    };
    let mut obs = vec![0.0f32; policy.obs_dim()];
    build_observation(
        &blob.obs_params(),
        &view,
        usize::from(blob.agent.index),
        &mut obs,
    )
    .expect("builds");
    obs
}

/// `Policy::act` + the codec on `obs` for a vehicle at `own` (campus x, y).
fn expected_setpoint(policy: &Policy<'_>, obs: &[f32], own: (f64, f64)) -> Setpoint {
    let mut scratch = Scratch::<316>::new();
    let config = AgentConfig::for_blob(policy.blob());
    match policy.kind() {
        AgentKind::Uav => {
            let Action::Uav { heading, speed } = policy.act(obs, &[], &mut scratch).expect("acts")
            else {
                panic!("UAV policy gave a UGV action")
            };
            let (vx, vy) = uav_velocity(&config.uav_limits, [f64::from(heading), f64::from(speed)]);
            let [n, e] = NedFrame::velocity_to_ned(vx, vy);
            Setpoint::Velocity {
                north: n as f32,
                east: e as f32,
            }
        }
        AgentKind::Ugv => {
            let road = policy.blob().road.expect("UGV blob has a road grid");
            let node = road.nearest_node(own.0, own.1).expect("node");
            let mut mask = vec![false; policy.mask_len()];
            road.fill_mask(usize::from(node), &mut mask).expect("mask");
            let Action::Ugv { choice } = policy.act(obs, &mask, &mut scratch).expect("acts") else {
                panic!("UGV policy gave a UAV action")
            };
            let dest = road
                .candidate(usize::from(node), usize::from(choice))
                .expect("candidate")
                .node;
            let [x, y] = road.node(usize::from(dest)).expect("node");
            let [n, e, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(x, y, 0.0);
            Setpoint::Position {
                north: n as f32,
                east: e as f32,
            }
        }
    }
}

/// A byte source that gives at most `chunk` bytes per read and `Ok(0)` between reads, like a
/// UART polled faster than bytes arrive.
struct Trickle {
    bytes: Vec<u8>,
    pos: usize,
    chunk: usize,
    idle: bool,
}

impl Trickle {
    fn new(chunk: usize) -> Self {
        Trickle {
            bytes: Vec::new(),
            pos: 0,
            chunk: chunk.max(1),
            idle: false,
        }
    }
    fn push(&mut self, b: &[u8]) {
        self.bytes.extend_from_slice(b);
    }
    fn drained(&self) -> bool {
        self.pos >= self.bytes.len()
    }
}

impl embedded_io::ErrorType for Trickle {
    type Error = core::convert::Infallible;
}

impl embedded_io::Read for Trickle {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        self.idle = !self.idle;
        if self.idle {
            return Ok(0);
        }
        let n = buf.len().min(self.chunk).min(self.bytes.len() - self.pos);
        buf[..n].copy_from_slice(&self.bytes[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

type TestLink = SerialLink<Trickle, Vec<u8>>;

fn new_link(chunk: usize) -> TestLink {
    SerialLink::new(Trickle::new(chunk), Vec::new())
}

/// Steps the agent until the link's input is drained (the clock stays at `now_ms`).
fn pump(
    agent: &mut DefaultAgent<'_>,
    link: &mut TestLink,
    now_ms: u64,
) -> Vec<agsc_infer::agent::Decision> {
    let mut decisions = Vec::new();
    let mut idle_steps = 0;
    while idle_steps < 4 {
        let before = agent.stats().messages;
        if let Some(d) = agent.step(link, now_ms).expect("infallible link") {
            decisions.push(d);
        }
        if agent.stats().messages == before && link.reader().drained() {
            idle_steps += 1;
        }
    }
    decisions
}

/// Everything the agent wrote, decoded with the mavlink crate.
fn sent(link: &mut TestLink) -> Vec<(MavHeader, MavMessage)> {
    let bytes = std::mem::take(link.writer());
    let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
    let mut out = Vec::new();
    while let Ok(m) = reader.read_any_message::<MavMessage>() {
        out.push(m);
    }
    out
}

fn setpoints(
    msgs: &[(MavHeader, MavMessage)],
) -> Vec<(
    MavHeader,
    agsc_infer::agent::mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA,
)> {
    msgs.iter()
        .filter_map(|(h, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some((*h, s.clone())),
            _ => None,
        })
        .collect()
}

#[test]
fn uav_setpoint_is_policy_act_plus_codec_for_the_simulator_observation() {
    for precision in [Precision::F32, Precision::Int8] {
        let bytes = blob(AgentKind::Uav, precision);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let mut agent = Box::new(
            DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
        );
        let mut link = new_link(7);
        for t in 0..3u32 {
            let w = exact_world(100 + u64::from(t));
            link.reader_mut()
                .push(&burst(&policy, &w, t, Omit::default()));
            let decisions = pump(&mut agent, &mut link, 100 * u64::from(t));
            assert_eq!(decisions.len(), 1, "one decision per slot");
            let obs = sim_observation(&policy, &w, None, 0..0);
            assert_eq!(
                agent.observation(),
                &obs[..],
                "slot {t}: observation = simulator builder's"
            );
            assert!(
                obs.iter().any(|&v| v != 0.0)
                    && obs[policy.obs_dim() - 3..].iter().all(|&v| v.is_finite())
            );
            let want = expected_setpoint(&policy, &obs, (w.vehicles[0].x, w.vehicles[0].y));
            assert_eq!(decisions[0].setpoint, want);
            assert!(decisions[0].action.is_ok());
            // The slot's decision once, besides the previous slot's re-sent from the agent's loop
            // (every 100 ms of its clock: the pump runs 100 ms later).
            let sps: Vec<_> = setpoints(&sent(&mut link))
                .into_iter()
                .filter(|(_, sp)| sp.time_boot_ms == t * TAU_MS)
                .collect();
            assert_eq!(sps.len(), 1);
            let (h, sp) = sps[0].clone();
            assert_eq!((h.system_id, h.component_id), (1, 191));
            assert_eq!((sp.target_system, sp.target_component), (1, 1));
            assert_eq!(sp.type_mask.bits(), TYPE_MASK_VELOCITY);
            assert_eq!(sp.time_boot_ms, t * TAU_MS);
            let Setpoint::Velocity { north, east } = want else {
                unreachable!()
            };
            assert_eq!((sp.vx, sp.vy, sp.vz), (north, east, 0.0));
        }
        assert_eq!(agent.stats().faults, 0);
    }
}

#[test]
fn ugv_setpoint_is_the_chosen_grid_node() {
    for precision in [Precision::F32, Precision::Int8] {
        let bytes = blob(AgentKind::Ugv, precision);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let mut agent = Box::new(
            DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
        );
        assert_eq!(agent.system_id(), 3);
        let mut link = new_link(64);
        let mut moved = 0;
        for t in 0..6u32 {
            let w = exact_world(300 + u64::from(t));
            link.reader_mut()
                .push(&burst(&policy, &w, t, Omit::default()));
            let decisions = pump(&mut agent, &mut link, 10 * u64::from(t));
            assert_eq!(decisions.len(), 1);
            let obs = sim_observation(&policy, &w, None, 0..0);
            assert_eq!(agent.observation(), &obs[..]);
            let own = (w.vehicles[2].x, w.vehicles[2].y);
            let want = expected_setpoint(&policy, &obs, own);
            assert_eq!(decisions[0].setpoint, want);
            let road = policy.blob().road.expect("road");
            let node = road.nearest_node(own.0, own.1).expect("node");
            let mut mask = vec![false; 10];
            road.fill_mask(usize::from(node), &mut mask).expect("mask");
            assert_eq!(agent.mask(), &mask[..]);
            if !matches!(decisions[0].action, Ok(Action::Ugv { choice: 0 })) {
                moved += 1;
            }
            let sps = setpoints(&sent(&mut link));
            assert_eq!(sps.len(), 1);
            let sp = sps[0].1.clone();
            assert_eq!(sp.type_mask.bits(), TYPE_MASK_POSITION);
            assert_eq!((sp.target_system, sp.z), (3, 0.0));
            let Setpoint::Position { north, east } = want else {
                unreachable!()
            };
            assert_eq!((sp.x, sp.y), (north, east));
        }
        assert!(
            moved > 0,
            "the random policy picks a non-stay candidate at least once"
        );
    }
}

/// Under `ActionRule::Sampled`, each slot's action is `Policy::sample` on the simulator's
/// observation (and mask) with the vehicle's stream, continued across slots — what
/// `agsc_train::onboard` computes in-process for the same seed.
#[test]
fn sampled_rule_draws_from_the_vehicles_stream_one_decision_per_slot() {
    for (kind, me, first_world) in [(AgentKind::Uav, 0usize, 100u64), (AgentKind::Ugv, 2, 300)] {
        let bytes = blob(kind, Precision::Int8);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let seed = 41;
        let config = AgentConfig {
            rule: ActionRule::Sampled { seed },
            ..AgentConfig::for_blob(policy.blob())
        };
        let mut agent = Box::new(DefaultAgent::new(policy.clone(), config).expect("fits"));
        let mut stream = vehicle_rng(seed, me);
        let mut scratch = Scratch::<316>::new();
        let mut link = new_link(64);
        let mut differs = 0;
        for t in 0..8u32 {
            let w = exact_world(first_world + u64::from(t));
            link.reader_mut()
                .push(&burst(&policy, &w, t, Omit::default()));
            let decisions = pump(&mut agent, &mut link, 100 * u64::from(t));
            assert_eq!(decisions.len(), 1, "{kind:?} slot {t}: one decision");
            let obs = sim_observation(&policy, &w, None, 0..0);
            let mask = agent.mask()[..policy.mask_len()].to_vec();
            let want = policy
                .sample(&obs, &mask, &mut scratch, &mut stream)
                .expect("samples");
            assert_eq!(decisions[0].action, Ok(want), "{kind:?} slot {t}");
            let det = policy.act(&obs, &mask, &mut scratch).expect("acts");
            differs += usize::from(det != want);
        }
        assert!(
            differs > 0,
            "{kind:?}: sampling never left the deterministic action"
        );
        assert_eq!(agent.stats().faults, 0);
    }
}

#[test]
fn headings_decode_to_the_simulator_observation_within_f32_rounding() {
    let bytes = blob(AgentKind::Uav, Precision::F32);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(300);
    let w = headed_world(5);
    link.reader_mut()
        .push(&burst(&policy, &w, 0, Omit::default()));
    let d = pump(&mut agent, &mut link, 0);
    let obs = sim_observation(&policy, &w, None, 0..0);
    for (i, (a, b)) in agent.observation().iter().zip(&obs).enumerate() {
        // Heading slots: a yaw of f32 precision; ±1e-6 of a turn, or the wrap-around at 0 ≡ 1.
        let close = (a - b).abs() <= 1e-6 || (i % 4 == 2 && ((a - b).abs() - 1.0).abs() <= 1e-6);
        assert!(close, "obs[{i}]: agent {a} vs simulator {b}");
    }
    // The setpoint is the codec applied to what the agent observed.
    let want = expected_setpoint(
        &policy,
        agent.observation(),
        (w.vehicles[0].x, w.vehicles[0].y),
    );
    assert_eq!(d[0].setpoint, want);
}

#[test]
fn stale_or_nan_teammate_and_poi_data_are_not_visible() {
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(32);
    let w0 = exact_world(1);
    link.reader_mut()
        .push(&burst(&policy, &w0, 0, Omit::default()));
    pump(&mut agent, &mut link, 0);
    // Slot 1: teammate UAV 1 (in range) sends nothing and PoI chunk 0 is missing, so both keep
    // slot-0 data: stale ⇒ zeros.
    let w1 = exact_world(2);
    let omit = Omit {
        vehicle: Some(1),
        chunk: Some(0),
        system_time: false,
    };
    link.reader_mut().push(&burst(&policy, &w1, 1, omit));
    let d = pump(&mut agent, &mut link, 10);
    assert_eq!(d.len(), 1);
    let want = sim_observation(&policy, &w1, Some(1), 0..POI_CHUNK);
    assert_eq!(agent.observation(), &want[..]);
    // The builder really sees UAV 1 when it is fresh, so the zeros come from staleness.
    let fresh = sim_observation(&policy, &w1, None, 0..0);
    assert!(fresh[4..8].iter().any(|&v| v != 0.0) && agent.observation()[4..8] == [0.0; 4]);
    assert_ne!(fresh, want);
    assert_eq!(
        d[0].setpoint,
        expected_setpoint(&policy, &want, (w1.vehicles[0].x, w1.vehicles[0].y))
    );

    // Slot 2: a NaN teammate yaw, a teammate battery without an energy estimate
    // (`energy_consumed` = −1) and NaN PoI fractions are not visible either.
    let mut w2 = exact_world(3);
    w2.vehicles[1].heading = f64::NAN;
    w2.vehicles[2].energy = policy.blob().obs.e0_ugv + 100.0;
    for v in &mut w2.data[60..70] {
        *v = f64::NAN;
    }
    link.reader_mut()
        .push(&burst(&policy, &w2, 2, Omit::default()));
    pump(&mut agent, &mut link, 20);
    let mut want = sim_observation(&policy, &w2, Some(1), 60..70);
    assert!(want[8..12].iter().any(|&v| v != 0.0), "UGV 2 is in range");
    want[8..12].fill(0.0);
    assert_eq!(agent.observation(), &want[..]);
}

#[test]
fn own_telemetry_lost_for_more_than_a_second_stops_setpoints_but_not_heartbeats() {
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(100);
    link.reader_mut()
        .push(&burst(&policy, &exact_world(1), 0, Omit::default()));
    assert_eq!(pump(&mut agent, &mut link, 0).len(), 1);
    assert_eq!(agent.state(), AgentState::Commanding);
    let _ = sent(&mut link);
    // Own vehicle (sysid 1) goes silent; the others and the slot clock keep coming.
    let silent = Omit {
        vehicle: Some(0),
        ..Omit::default()
    };
    link.reader_mut()
        .push(&burst(&policy, &exact_world(2), 1, silent));
    assert_eq!(
        pump(&mut agent, &mut link, 1000).len(),
        1,
        "1.0 s old: still commanding"
    );
    for (t, now) in [(2u32, 1001u64), (3, 2500), (4, 9000)] {
        link.reader_mut()
            .push(&burst(&policy, &exact_world(3), t, silent));
        assert!(
            pump(&mut agent, &mut link, now).is_empty(),
            "slot {t} at {now} ms"
        );
        assert_eq!(agent.state(), AgentState::TelemetryLost);
    }
    let msgs = sent(&mut link);
    // Slot 0's setpoint re-sent at 1000 ms (telemetry exactly 1 s old still counts) and slot
    // 1's decision; nothing once the telemetry is older.
    let sps = setpoints(&msgs);
    assert!(
        sps.iter().all(|(_, sp)| sp.time_boot_ms <= TAU_MS),
        "{sps:?}"
    );
    assert_eq!(
        sps.iter()
            .filter(|(_, sp)| sp.time_boot_ms == TAU_MS)
            .count(),
        1,
        "only the slot-1 setpoint"
    );
    let heartbeats: Vec<_> = msgs
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(h) => Some(h.system_status),
            _ => None,
        })
        .collect();
    assert!(heartbeats.len() >= 2, "heartbeats continue: {heartbeats:?}");
    assert_eq!(
        heartbeats.last(),
        Some(&agsc_infer::agent::mavlink::dialects::common::MavState::MAV_STATE_CRITICAL)
    );
    assert_eq!(agent.stats().skipped, 3);
    // Telemetry returns: commanding again on the next slot.
    link.reader_mut()
        .push(&burst(&policy, &exact_world(4), 5, Omit::default()));
    assert_eq!(pump(&mut agent, &mut link, 9100).len(), 1);
    assert_eq!(agent.state(), AgentState::Commanding);
}

#[test]
fn no_setpoint_before_own_telemetry_and_one_per_slot() {
    let bytes = blob(AgentKind::Uav, Precision::F32);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(50);
    // PoIs and teammates only: waiting.
    link.reader_mut().push(&burst(
        &policy,
        &exact_world(1),
        0,
        Omit {
            vehicle: Some(0),
            ..Omit::default()
        },
    ));
    assert!(pump(&mut agent, &mut link, 0).is_empty());
    assert_eq!(agent.state(), AgentState::WaitingForTelemetry);
    // The same slot's SYSTEM_TIME twice: one decision.
    let b = burst(&policy, &exact_world(2), 1, Omit::default());
    link.reader_mut().push(&b);
    link.reader_mut().push(&b);
    assert_eq!(pump(&mut agent, &mut link, 5).len(), 1);
    assert_eq!(agent.stats().duplicate_slots, 1);
    // No SYSTEM_TIME: no decision.
    link.reader_mut().push(&burst(
        &policy,
        &exact_world(3),
        2,
        Omit {
            system_time: true,
            ..Omit::default()
        },
    ));
    assert!(pump(&mut agent, &mut link, 6).is_empty());
}

#[test]
fn policy_error_gives_the_safe_action_and_counts_a_fault() {
    for kind in [AgentKind::Uav, AgentKind::Ugv] {
        let bytes = blob(kind, Precision::Int8);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let mut agent = Box::new(
            DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
        );
        let me = usize::from(policy.blob().agent.index);
        let mut w = exact_world(9);
        w.vehicles[me].heading = f64::NAN; // own yaw NaN ⇒ NaN in the observation
        let mut link = new_link(90);
        link.reader_mut()
            .push(&burst(&policy, &w, 0, Omit::default()));
        let d = pump(&mut agent, &mut link, 0);
        assert_eq!(d.len(), 1);
        assert!(
            matches!(d[0].action, Err(InferError::NonFiniteObservation { .. })),
            "{:?}",
            d[0].action
        );
        assert_eq!(agent.stats().faults, 1);
        let sp = setpoints(&sent(&mut link))[0].1.clone();
        match kind {
            AgentKind::Uav => assert_eq!(
                (sp.vx, sp.vy, sp.type_mask.bits()),
                (0.0, 0.0, TYPE_MASK_VELOCITY)
            ),
            AgentKind::Ugv => {
                // Stay: the current grid node.
                let road = policy.blob().road.expect("road");
                let node = road
                    .nearest_node(w.vehicles[me].x, w.vehicles[me].y)
                    .expect("node");
                let [x, y] = road.node(usize::from(node)).expect("node");
                assert_eq!(
                    (sp.x, sp.y, sp.type_mask.bits()),
                    ((-x) as f32, y as f32, TYPE_MASK_POSITION)
                );
            }
        }
    }
}

#[test]
fn garbage_unknown_messages_and_foreign_ids_are_ignored() {
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let w = exact_world(21);
    let clean = {
        let mut agent = Box::new(
            DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
        );
        let mut link = new_link(13);
        link.reader_mut()
            .push(&burst(&policy, &w, 0, Omit::default()));
        pump(&mut agent, &mut link, 0)
    };
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(13);
    let mut rng = SplitMix64(4);
    let noise: Vec<u8> = (0..500).map(|_| (rng.next_u64() % 256) as u8).collect();
    link.reader_mut().push(&noise);
    link.reader_mut().push(&[0xFD, 0xFD, 0xFE, 0x09]);
    // A foreign vehicle and a foreign component claiming impossible positions.
    let bogus = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        x: 1e9,
        ..Default::default()
    });
    let good = burst(&policy, &w, 0, Omit::default());
    // Split at the frame boundary nearest the middle: the garbage goes between frames (garbage
    // inside a frame destroys that frame, as on a real wire).
    let mut boundaries = Vec::new();
    let mut reader = mavlink::MavlinkReader::new(&good[..]);
    let mut at = 0;
    while let Ok(mavlink::MAVLinkMessageRaw::V2(raw)) = reader.read_any_raw_message::<MavMessage>()
    {
        at += raw.raw_bytes().len();
        boundaries.push(at);
    }
    assert_eq!(at, good.len());
    let mid = *boundaries
        .iter()
        .min_by_key(|&&b| b.abs_diff(good.len() / 2))
        .expect("frames");
    let (first, rest) = good.split_at(mid);
    link.reader_mut().push(first);
    link.reader_mut().push(&frame(header(77, 1), &bogus));
    link.reader_mut().push(&frame(header(1, 191), &bogus));
    link.reader_mut().push(&frame(header(2, 190), &bogus));
    link.reader_mut()
        .push(&debug_float_array(0, 0, "OTHER", &[1.0; POI_CHUNK]));
    // A frame with a broken CRC.
    let mut broken = frame(header(1, 1), &bogus);
    let n = broken.len();
    broken[n - 1] ^= 0x55;
    link.reader_mut().push(&broken);
    link.reader_mut().push(&noise[..100]);
    link.reader_mut().push(rest);
    let noisy = pump(&mut agent, &mut link, 0);
    assert_eq!(noisy, clean);
    assert!(agent.stats().ignored >= 4, "{:?}", agent.stats());
}

#[test]
fn heartbeat_once_per_second_of_the_callers_clock() {
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let beats: Vec<u64> = [0u64, 1, 500, 999, 1000, 1500, 1999, 2000, 2001, 5000]
        .into_iter()
        .filter(|&t| agent.poll(t).is_some())
        .collect();
    assert_eq!(beats, [0, 1000, 2000, 5000]);
    let Outbound::Heartbeat(hb) = agent.heartbeat() else {
        panic!("not a heartbeat")
    };
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(
        hb.autopilot,
        agsc_infer::agent::mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID
    );
}

#[test]
fn inbound_decoder_agrees_with_the_mavlink_crate() {
    let mut rng = SplitMix64(8);
    for _ in 0..200 {
        let f = |rng: &mut SplitMix64| f32::from_bits(rng.next_u64() as u32);
        let t = rng.next_u64() as u32;
        let msgs = [
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                x: f(&mut rng),
                y: f(&mut rng),
                z: f(&mut rng),
                vx: 1.0,
                ..Default::default()
            }),
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                yaw: f(&mut rng),
                roll: 0.5,
                ..Default::default()
            }),
            MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                energy_consumed: rng.next_u64() as i32,
                current_consumed: 7,
                ..Default::default()
            }),
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_boot_ms: t,
                time_unix_usec: rng.next_u64(),
            }),
        ];
        for m in msgs {
            let bytes = frame(header(1, 1), &m);
            let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
            let raw = reader.read_any_raw_message::<MavMessage>().expect("frame");
            let got = Inbound::decode(raw.message_id(), raw.payload());
            let same = |a: f32, b: f32| a.to_bits() == b.to_bits();
            match (m, got) {
                (
                    MavMessage::LOCAL_POSITION_NED(p),
                    Inbound::LocalPosition { time_boot_ms, ned },
                ) => {
                    assert!(
                        time_boot_ms == p.time_boot_ms
                            && same(ned[0], p.x)
                            && same(ned[1], p.y)
                            && same(ned[2], p.z)
                    );
                }
                (MavMessage::ATTITUDE(a), Inbound::Attitude { time_boot_ms, yaw }) => {
                    assert!(time_boot_ms == a.time_boot_ms && same(yaw, a.yaw));
                }
                (MavMessage::BATTERY_STATUS(b), Inbound::Battery { energy_consumed }) => {
                    assert_eq!(energy_consumed, b.energy_consumed);
                }
                (MavMessage::SYSTEM_TIME(s), Inbound::SystemTime { time_boot_ms }) => {
                    assert_eq!(time_boot_ms, s.time_boot_ms);
                }
                (m, got) => panic!("{m:?} decoded as {got:?}"),
            }
        }
    }
    // DEBUG_FLOAT_ARRAY: our frame also parses with the mavlink crate (same CRC_EXTRA and base
    // fields); `data` round-trips through the payload, trailing zeros stripped.
    let mut data = [0.0f32; POI_CHUNK];
    data[0] = 0.25;
    data[3] = f32::NAN;
    let bytes = debug_float_array(123_000, 1, "POI_DATA", &data);
    let (h, m) = mavlink::MavlinkReader::new(&bytes[..])
        .read_any_message::<MavMessage>()
        .expect("parses");
    let MavMessage::DEBUG_FLOAT_ARRAY(d) = m else {
        panic!("{m:?}")
    };
    assert_eq!(
        (h.system_id, d.time_usec, d.array_id, d.name.to_str().ok()),
        (250, 123_000, 1, Some("POI_DATA"))
    );
    let raw = mavlink::MavlinkReader::new(&bytes[..])
        .read_any_raw_message::<MavMessage>()
        .expect("frame");
    assert!(
        raw.payload().len() < 20 + 4 * POI_CHUNK,
        "trailing zeros were stripped"
    );
    let Inbound::DebugFloatArray {
        time_usec,
        array_id,
        data: got,
        ..
    } = Inbound::decode(raw.message_id(), raw.payload())
    else {
        panic!("not decoded")
    };
    assert_eq!((time_usec, array_id), (123_000, 1));
    assert!(got
        .iter()
        .zip(&data)
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Arbitrary bytes, split arbitrarily, with an arbitrary clock: the agent never panics and
    /// everything it writes is valid MAVLink from its own sysid.
    #[test]
    fn arbitrary_bytes_never_panic(
        noise in proptest::collection::vec(any::<u8>(), 0..3000),
        chunk in 1usize..300,
        clock in proptest::collection::vec(any::<u64>(), 1..8),
        kind_ugv in any::<bool>(),
    ) {
        let kind = if kind_ugv { AgentKind::Ugv } else { AgentKind::Uav };
        let bytes = blob(kind, Precision::Int8);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let mut agent = Box::new(DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"));
        let mut link = new_link(chunk);
        // Noise around a real burst so the agent also gets to decide with odd state.
        link.reader_mut().push(&noise);
        link.reader_mut().push(&burst(&policy, &exact_world(noise.len() as u64), 0, Omit::default()));
        link.reader_mut().push(&noise);
        for &now in &clock {
            pump(&mut agent, &mut link, now);
        }
        for (h, _) in sent(&mut link) {
            prop_assert_eq!(h.system_id, u32::from(agent.system_id()));
        }
    }

    /// Arbitrary well-framed telemetry (any sysid, compid, field values including NaN and ±∞)
    /// never panics, and every decision's setpoint is finite.
    #[test]
    fn arbitrary_telemetry_never_panics(
        msgs in proptest::collection::vec((0u8..6, 0u8..8, 0u8..3, any::<u32>(), any::<[u32; 3]>(), any::<u16>()), 0..200),
        kind_ugv in any::<bool>(),
    ) {
        let kind = if kind_ugv { AgentKind::Ugv } else { AgentKind::Uav };
        let bytes = blob(kind, Precision::F32);
        let policy = Policy::from_bytes(&bytes).expect("valid");
        let mut agent = Box::new(DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"));
        for (i, &(which, sys, comp, t, vals, chunk)) in msgs.iter().enumerate() {
            let sysid = if sys == 7 { 250 } else { sys };
            let compid = [1, 191, 0][usize::from(comp)];
            let f = |k: usize| f32::from_bits(vals[k]);
            let msg = match which {
                0 => Inbound::LocalPosition { time_boot_ms: t % 4 * TAU_MS, ned: [f(0), f(1), f(2)] },
                1 => Inbound::Attitude { time_boot_ms: t % 4 * TAU_MS, yaw: f(0) },
                2 => Inbound::Battery { energy_consumed: vals[0] as i32 },
                3 => Inbound::SystemTime { time_boot_ms: t % 4 * TAU_MS },
                4 => Inbound::DebugFloatArray { time_usec: u64::from(t % 4 * TAU_MS) * 1000, array_id: chunk % 4, name: *b"POI_DATA\0\0", data: [f(1); POI_CHUNK] },
                _ => Inbound::Other { message_id: vals[0] },
            };
            if let Some(d) = agent.handle(&header(sysid, compid), &msg, i as u64 * 100) {
                let (Setpoint::Velocity { north, east } | Setpoint::Position { north, east }) = d.setpoint;
                prop_assert!(north.is_finite() && east.is_finite(), "{:?}", d);
            }
            let _ = agent.poll(i as u64 * 100);
        }
    }
}

/// The UDP companion mode against a loopback "autopilot": the agent's first heartbeat tells the
/// server where it is; one burst (one frame per datagram, as MAVLink over UDP) gives one setpoint.
#[test]
fn udp_link_flies_one_slot_over_loopback() {
    use agsc_infer::agent::udp::UdpLink;
    use std::net::UdpSocket;
    use std::time::{Duration, Instant};

    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let server = UdpSocket::bind("127.0.0.1:0").expect("bind");
    server
        .set_read_timeout(Some(Duration::from_millis(20)))
        .expect("timeout");
    let addr = server.local_addr().expect("addr");
    let mut link = UdpLink::connect(&format!("udpout:{addr}")).expect("connect");
    assert!(
        UdpLink::connect("tcpout:127.0.0.1:1").is_err(),
        "only UDP addresses"
    );

    // The agent's first step sends its heartbeat.
    let mut buf = [0u8; 600];
    let deadline = Instant::now() + Duration::from_secs(10);
    let peer = loop {
        assert!(Instant::now() < deadline, "no heartbeat over UDP");
        agent.step(&mut link, 0).expect("step");
        if let Ok((n, peer)) = server.recv_from(&mut buf) {
            let (h, m) = mavlink::MavlinkReader::new(&buf[..n])
                .read_any_message::<MavMessage>()
                .expect("frame");
            assert!(matches!(m, MavMessage::HEARTBEAT(_)) && h.component_id == 191);
            break peer;
        }
    };
    let w = exact_world(42);
    let burst = burst(&policy, &w, 0, Omit::default());
    let mut reader = mavlink::MavlinkReader::new(&burst[..]);
    while let Ok(mavlink::MAVLinkMessageRaw::V2(raw)) = reader.read_any_raw_message::<MavMessage>()
    {
        server.send_to(raw.raw_bytes(), peer).expect("send");
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    let decision = loop {
        assert!(Instant::now() < deadline, "no decision over UDP");
        if let Some(d) = agent.step(&mut link, 1).expect("step") {
            break d;
        }
    };
    let obs = sim_observation(&policy, &w, None, 0..0);
    let want = expected_setpoint(&policy, &obs, (w.vehicles[0].x, w.vehicles[0].y));
    assert_eq!(decision.setpoint, want);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "setpoint not received over UDP");
        let Ok((n, _)) = server.recv_from(&mut buf) else {
            continue;
        };
        if let Ok((_, MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp))) =
            mavlink::MavlinkReader::new(&buf[..n]).read_any_message::<MavMessage>()
        {
            let Setpoint::Velocity { north, east } = want else {
                unreachable!()
            };
            assert_eq!((sp.vx, sp.vy, sp.time_boot_ms), (north, east, 0));
            break;
        }
    }
}

// ---- issue 9 item 5: the agent trusts only its peer and its mission ----------------------

fn mission_message(policy: &Policy<'_>, tweak: impl FnOnce(&mut [f32; POI_CHUNK])) -> Inbound {
    let b = policy.blob();
    let campus = match b.scenario.campus {
        "purdue" => 1.0,
        "ncsu" => 2.0,
        _ => f32::NAN,
    };
    let profile = match b.scenario.profile {
        agsc_core::blob::WireProfile::Reference => 0.0,
        agsc_core::blob::WireProfile::Paper => 1.0,
    };
    let mut data = [f32::NAN; POI_CHUNK];
    data[..9].copy_from_slice(&[
        1.0,
        campus,
        profile,
        f32::from(b.dims.num_uav),
        f32::from(b.dims.num_ugv),
        f32::from(b.dims.num_poi),
        100.0,
        b.obs.max_x as f32,
        b.obs.max_y as f32,
    ]);
    tweak(&mut data);
    let mut name = [0u8; 10];
    name[..7].copy_from_slice(b"MISSION");
    Inbound::DebugFloatArray {
        time_usec: 0,
        array_id: 0,
        name,
        data,
    }
}

/// A blob flown against a server announcing another mission (campus, PoI count, area) sends
/// no setpoint and says what differs; a matching announcement changes nothing.
#[test]
fn a_mission_other_than_the_policys_is_refused() {
    use agsc_infer::agent::MissionCheck;
    let bytes = blob(AgentKind::Uav, Precision::F32);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let w = exact_world(7);
    for (tweak, field) in [
        (None, None),
        (Some(5usize), Some("num_poi")),
        (Some(1), Some("campus")),
        (Some(7), Some("max_x")),
    ] {
        let mut agent = Box::new(
            DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
        );
        let m = mission_message(&policy, |d| {
            if let Some(i) = tweak {
                d[i] += 3.0;
            }
        });
        assert!(agent
            .handle(&header(TASK_SERVER_SYSID, TASK_SERVER_COMPID), &m, 0)
            .is_none());
        let mut link = new_link(64);
        link.reader_mut()
            .push(&burst(&policy, &w, 0, Omit::default()));
        let decisions = pump(&mut agent, &mut link, 1);
        match field {
            None => {
                assert_eq!(agent.mission(), MissionCheck::Matches);
                assert_eq!(decisions.len(), 1);
            }
            Some(f) => {
                assert!(decisions.is_empty(), "{f}: {decisions:?}");
                assert_eq!(agent.state(), AgentState::WrongMission);
                let text = agent.mission().to_string();
                assert!(text.contains(f) && text.contains("refusing"), "{text}");
                let msgs = sent(&mut link);
                assert!(setpoints(&msgs).is_empty());
                assert!(msgs.iter().any(|(_, m)| matches!(m,
                    MavMessage::HEARTBEAT(h) if h.system_status
                        == agsc_infer::agent::mavlink::dialects::common::MavState::MAV_STATE_CRITICAL)));
            }
        }
    }
}

/// The UDP link accepts datagrams only from its peer: another local socket sending a slot
/// clock and NaN positions to the agent's port is not heard (it used to cause lockstep
/// timeouts and a lower λ).
#[test]
fn udp_link_ignores_datagrams_from_other_senders() {
    use agsc_infer::agent::udp::UdpLink;
    use agsc_infer::agent::Link;
    use std::net::UdpSocket;
    use std::time::{Duration, Instant};

    let server = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let mut link =
        UdpLink::connect(&format!("udpout:{}", server.local_addr().unwrap())).expect("connect");
    let port = link.local_addr().unwrap().port();
    let spoofer = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let frame = |sysid: u8, msg: &MavMessage| {
        let mut b = Vec::new();
        let compid = if sysid == TASK_SERVER_SYSID {
            TASK_SERVER_COMPID
        } else {
            1
        };
        mavlink::write_v2_msg(&mut b, header(sysid, compid), msg).unwrap();
        b
    };
    let st = MavMessage::SYSTEM_TIME(
        agsc_infer::agent::mavlink::dialects::common::SYSTEM_TIME_DATA {
            time_unix_usec: 0,
            time_boot_ms: 10_000,
        },
    );
    let lpn = MavMessage::LOCAL_POSITION_NED(
        agsc_infer::agent::mavlink::dialects::common::LOCAL_POSITION_NED_DATA {
            time_boot_ms: 10_000,
            x: f32::NAN,
            y: f32::NAN,
            z: f32::NAN,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        },
    );
    let to = ("127.0.0.1", port);
    spoofer.send_to(&frame(TASK_SERVER_SYSID, &st), to).unwrap();
    spoofer.send_to(&frame(1, &lpn), to).unwrap();
    let until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < until {
        assert!(link.recv().expect("recv").is_none(), "heard the spoofer");
    }
    // The peer is heard.
    server
        .send_to(&frame(TASK_SERVER_SYSID, &st), link.local_addr().unwrap())
        .unwrap();
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        assert!(Instant::now() < until, "the peer was not heard");
        if let Some((h, m)) = link.recv().expect("recv") {
            assert_eq!(h.system_id, u32::from(TASK_SERVER_SYSID));
            assert!(matches!(
                m,
                Inbound::SystemTime {
                    time_boot_ms: 10_000
                }
            ));
            break;
        }
    }
}

/// Item 7: with no server, `fly` gives up after its idle timeout with a message (it used to
/// wait forever).
#[test]
fn fly_gives_up_when_nothing_arrives() {
    use agsc_infer::agent::udp::{fly, FlyError, UdpLink};
    use std::time::{Duration, Instant};
    let bytes = blob(AgentKind::Uav, Precision::F32);
    let policy = Policy::from_bytes(&bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut link = UdpLink::connect(&format!("udpout:{}", silent.local_addr().unwrap())).unwrap();
    let t = Instant::now();
    let r = fly(&mut agent, &mut link, Duration::from_millis(300), |_| true);
    assert!(matches!(r, Err(FlyError::Idle(_))), "{r:?}");
    assert!(r.unwrap_err().to_string().contains("no MAVLink message"));
    assert!(t.elapsed() < Duration::from_secs(5));
}

/// Everything `poll` returns at `now_ms` (it is called until it returns `None`).
fn poll_all(agent: &mut DefaultAgent<'_>, now_ms: u64) -> Vec<Outbound> {
    let mut out = Vec::new();
    while let Some(m) = agent.poll(now_ms) {
        out.push(m);
        assert!(out.len() < 16, "poll does not run dry at {now_ms} ms");
    }
    out
}

/// An agent that has decided slot 0 at 0 ms (and sent what `step` sends then).
fn commanding_agent(bytes: &[u8]) -> (Box<DefaultAgent<'_>>, TestLink) {
    let policy = Policy::from_bytes(bytes).expect("valid");
    let mut agent = Box::new(
        DefaultAgent::new(policy.clone(), AgentConfig::for_blob(policy.blob())).expect("fits"),
    );
    let mut link = new_link(64);
    link.reader_mut()
        .push(&burst(&policy, &exact_world(1), 0, Omit::default()));
    assert_eq!(pump(&mut agent, &mut link, 0).len(), 1);
    assert_eq!(agent.state(), AgentState::Commanding);
    (agent, link)
}

/// Issue 15 item 4: the slot's setpoint goes out again every 100 ms from `poll`, identical to
/// the decision, while the own position is at most 1 s old, and stops the moment it is older
/// (the heartbeat goes on, `MAV_STATE_CRITICAL`); fresh telemetry resumes the stream.
#[test]
fn the_slot_setpoint_is_resent_at_10_hz_until_telemetry_goes_stale() {
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let (mut agent, mut link) = commanding_agent(&bytes);
    let first = setpoints(&sent(&mut link));
    assert_eq!(first.len(), 1, "step sends the decision once");
    let decided = first[0].1.clone();
    let mut times = Vec::new();
    let mut beats = Vec::new();
    for now in (10..=2500u64).step_by(10) {
        for m in poll_all(&mut agent, now) {
            match m {
                Outbound::Setpoint(sp) => {
                    assert_eq!(sp, decided, "the re-sent setpoint is the slot's decision");
                    times.push(now);
                }
                Outbound::Heartbeat(h) => beats.push((now, h.system_status)),
                Outbound::Command(_) => {}
            }
        }
    }
    // Telemetry arrived at 0 ms: 1000 ms old still counts, 1010 ms does not.
    let expected: Vec<u64> = (1..=10).map(|i| i * 100).collect();
    assert_eq!(times, expected);
    assert_eq!(agent.state(), AgentState::TelemetryLost);
    use agsc_infer::agent::mavlink::dialects::common::MavState;
    assert_eq!(
        beats,
        [
            (1000, MavState::MAV_STATE_ACTIVE),
            (2000, MavState::MAV_STATE_CRITICAL)
        ]
    );
    // 1 decision + 10 re-sends.
    assert_eq!(agent.stats().setpoints_sent, 11);
    // Own position again (no new slot yet): the same decision streams again.
    let own = Inbound::LocalPosition {
        time_boot_ms: 0,
        ned: [-600.0, 800.0, -50.0],
    };
    assert!(agent.handle(&header(1, 1), &own, 2600).is_none());
    let resumed: Vec<_> = poll_all(&mut agent, 2600)
        .into_iter()
        .filter(|m| matches!(m, Outbound::Setpoint(_)))
        .collect();
    assert_eq!(resumed, [Outbound::Setpoint(decided)]);
}

/// One sent `COMMAND_LONG`: (command id, confirmation, param1..3, (target system, component)).
type Cmd = (u16, u8, [f32; 3], (u8, u8));

/// The `COMMAND_LONG`s in `msgs`.
fn commands(msgs: &[Outbound]) -> Vec<Cmd> {
    msgs.iter()
        .filter_map(|m| match m {
            Outbound::Command(c) => Some((
                c.command as u16,
                c.confirmation,
                [c.param1, c.param2, c.param3],
                (c.target_system, c.target_component),
            )),
            _ => None,
        })
        .collect()
}

const DO_SET_MODE: u16 = 176;
const ARM_DISARM: u16 = 400;
/// DO_SET_MODE for PX4 OFFBOARD: custom-mode flag, main mode 6, sub mode 0.
const OFFBOARD: [f32; 3] = [1.0, 6.0, 0.0];
const ARM: [f32; 3] = [1.0, 0.0, 0.0];

/// Keeps the own telemetry fresh at `now_ms`.
fn fresh(agent: &mut DefaultAgent<'_>, now_ms: u64) {
    let own = Inbound::LocalPosition {
        time_boot_ms: 0,
        ned: [-600.0, 800.0, -50.0],
    };
    assert!(agent.handle(&header(1, 1), &own, now_ms).is_none());
}

fn ack(agent: &mut DefaultAgent<'_>, command: u16, result: u8, now_ms: u64) {
    let m = Inbound::CommandAck { command, result };
    assert!(agent.handle(&header(1, 1), &m, now_ms).is_none());
}

/// Issue 15 item 4: once setpoints stream, OFFBOARD (DO_SET_MODE) and arming go to the own
/// autopilot as COMMAND_LONG, each repeated every 500 ms (confirmation counting the retries)
/// until a COMMAND_ACK ACCEPTED or the autopilot's heartbeat shows it; a refusal is retried.
#[test]
fn offboard_and_arming_are_retried_until_acknowledged() {
    use agsc_infer::agent::Request;
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let (mut agent, mut link) = commanding_agent(&bytes);
    // `step` at 0 ms: the decision, the heartbeat, then both requests (first transmission).
    let sent0: Vec<Outbound> = sent(&mut link)
        .into_iter()
        .filter_map(|(_, m)| match m {
            MavMessage::COMMAND_LONG(c) => Some(Outbound::Command(c)),
            _ => None,
        })
        .collect();
    assert_eq!(
        commands(&sent0),
        [
            (DO_SET_MODE, 0, OFFBOARD, (1, 1)),
            (ARM_DISARM, 0, ARM, (1, 1))
        ]
    );
    // PX4 refuses OFFBOARD at first (MAV_RESULT_DENIED = 2); nothing answers the arming.
    ack(&mut agent, DO_SET_MODE, 2, 50);
    assert_eq!(
        agent.requests(),
        [
            Request::Pending { attempts: 1 },
            Request::Pending { attempts: 1 }
        ]
    );
    assert!(
        commands(&poll_all(&mut agent, 490)).is_empty(),
        "not due yet"
    );
    assert_eq!(
        commands(&poll_all(&mut agent, 500)),
        [
            (DO_SET_MODE, 1, OFFBOARD, (1, 1)),
            (ARM_DISARM, 1, ARM, (1, 1))
        ]
    );
    // Arming accepted; OFFBOARD still pending.
    ack(&mut agent, ARM_DISARM, 0, 600);
    fresh(&mut agent, 900);
    assert_eq!(
        commands(&poll_all(&mut agent, 1000)),
        [(DO_SET_MODE, 2, OFFBOARD, (1, 1))]
    );
    // The autopilot's heartbeat shows OFFBOARD: done without an ACK.
    let hb = Inbound::Heartbeat {
        custom_mode: 6 << 16,
        base_mode: 1 | 128,
    };
    assert!(agent.handle(&header(1, 1), &hb, 1100).is_none());
    assert_eq!(agent.requests(), [Request::Done, Request::Done]);
    fresh(&mut agent, 1400);
    for now in (1500..=2400).step_by(100) {
        assert!(commands(&poll_all(&mut agent, now)).is_empty(), "{now} ms");
    }
    assert_eq!(agent.stats().commands_sent, 5);
    assert_eq!(agent.stats().commands_given_up, 0);
    // Another vehicle's ACK or heartbeat changes nothing of ours.
    let (mut agent, _link) = commanding_agent(&bytes);
    ack(&mut agent, DO_SET_MODE, 0, 10);
    let other = Inbound::CommandAck {
        command: ARM_DISARM,
        result: 0,
    };
    agent.handle(&header(2, 1), &other, 10);
    let hb_other = Inbound::Heartbeat {
        custom_mode: 6 << 16,
        base_mode: 1 | 128,
    };
    agent.handle(&header(2, 1), &hb_other, 10);
    assert_eq!(
        agent.requests(),
        [Request::Done, Request::Pending { attempts: 1 }]
    );
}

/// A request refused (or unanswered) COMMAND_ATTEMPTS = 5 times is given up and counted; the
/// setpoints keep streaming (the autopilot decides what they do).
#[test]
fn requests_refused_or_unanswered_five_times_are_given_up() {
    use agsc_infer::agent::Request;
    let bytes = blob(AgentKind::Uav, Precision::Int8);
    let (mut agent, _link) = commanding_agent(&bytes);
    let mut sent_cmds = vec![(DO_SET_MODE, 0), (ARM_DISARM, 0)];
    // OFFBOARD denied after every attempt; arming never answered.
    ack(&mut agent, DO_SET_MODE, 2, 10);
    let mut streamed = 0;
    for now in (100..=3000u64).step_by(100) {
        fresh(&mut agent, now);
        let out = poll_all(&mut agent, now);
        streamed += out
            .iter()
            .filter(|m| matches!(m, Outbound::Setpoint(_)))
            .count();
        for (cmd, conf, _, _) in commands(&out) {
            sent_cmds.push((cmd, conf));
            if cmd == DO_SET_MODE {
                ack(&mut agent, DO_SET_MODE, 2, now + 10);
            }
        }
    }
    let of = |c: u16| {
        sent_cmds
            .iter()
            .filter(|(cmd, _)| *cmd == c)
            .map(|(_, conf)| *conf)
            .collect::<Vec<_>>()
    };
    assert_eq!(of(DO_SET_MODE), [0, 1, 2, 3, 4]);
    assert_eq!(of(ARM_DISARM), [0, 1, 2, 3, 4]);
    assert_eq!(
        agent.requests(),
        [
            Request::GaveUp { result: Some(2) },
            Request::GaveUp { result: None }
        ]
    );
    assert_eq!(agent.stats().commands_sent, 10);
    assert_eq!(agent.stats().commands_given_up, 2);
    assert_eq!(streamed, 30, "the stream goes on at 10 Hz");
}
