//! A minimal stand-in for `agsc sitl` on one TCP link, to test an onboard agent (the
//! `firmware-example` `fly` binary in QEMU, `-serial tcp:127.0.0.1:PORT`). The full SITL server
//! is `agsc sitl` (`agsc-train/src/sitl/`); this stand-in needs only `agsc-infer`, serves a single
//! link and checks every setpoint bit for bit, which is what `scripts/firmware` uses it for.
//!
//! It listens on `127.0.0.1:PORT`, waits for the agent's heartbeat, then runs `SLOTS` lockstep
//! slots: send slot t's burst in docs/mavlink.md order (PoI chunks, each vehicle's ATTITUDE /
//! BATTERY_STATUS / GLOBAL_POSITION_INT / LOCAL_POSITION_NED, SYSTEM_TIME), wait for the agent's
//! SET_POSITION_TARGET_LOCAL_NED for slot t, and check it bit for bit against `Policy::act` + the
//! action codec on the observation `agsc_core::obs::build_observation` gives for the stand-in's
//! world. The agent's vehicle then moves as commanded — a UAV by the velocity (boundary rule of
//! `agsc_core::action::uav_move`), a UGV to the commanded grid node; the other vehicles stay.
//! Exit status 0 iff every setpoint matched.
//!
//! The blob must be the one the agent flies: `AGSC_FIRMWARE_BLOB` if set (as for the firmware
//! build), else the synthetic int8 blob the firmware embeds (`BlobSpec::example(Uav, 7)` for
//! `uav`, the default, as in `fly`; `BlobSpec::example(Ugv, 8)` for `ugv`, as in `fly-ugv`).
//!
//! ```sh
//! cargo run -p agsc-infer --example sitl_standin -- PORT SLOTS [uav|ugv]   # PORT 0: any free one
//! ```

use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use agsc_core::action::{uav_move, uav_velocity};
use agsc_core::blob::{AgentKind, PolicyBlob, Precision};
use agsc_core::frame::{CampusFrame, NedFrame};
use agsc_core::obs::{build_observation, PoiState, VehicleState, WorldView};
use agsc_infer::agent::inbound::ID_DEBUG_FLOAT_ARRAY;
use agsc_infer::agent::mavlink::dialects::common::{
    MavMessage, ATTITUDE_DATA, BATTERY_STATUS_DATA, DEBUG_FLOAT_ARRAY_DATA,
    GLOBAL_POSITION_INT_DATA, LOCAL_POSITION_NED_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
    SYSTEM_TIME_DATA,
};
use agsc_infer::agent::mavlink::{
    calculate_crc, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MessageData,
};
use agsc_infer::agent::{
    heading_from_yaw, AgentConfig, AUTOPILOT_COMPID, POI_CHUNK, TASK_SERVER_COMPID,
    TASK_SERVER_SYSID, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY,
};
use agsc_infer::host::{BlobSpec, SplitMix64};
use agsc_infer::{Action, Policy, Scratch};

const TAU_MS: u32 = 10_000;

/// The setpoint the agent must send, and what it does to the stand-in's world.
enum Expected {
    /// UAV: NED velocity, and the action for the move.
    Velocity(f32, f32, [f64; 2]),
    /// UGV: NED position, and the node's campus position.
    Position(f32, f32, [f64; 2]),
}

/// One MAVLink 2 frame from `sysid`: compid 1 (the autopilot) for a vehicle, the task server's
/// own compid for sysid 250 (the agent ignores the task server under any other compid).
fn frame(sysid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader {
        system_id: u32::from(sysid),
        component_id: if sysid == TASK_SERVER_SYSID {
            TASK_SERVER_COMPID
        } else {
            AUTOPILOT_COMPID
        },
        sequence: seq,
    };
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// DEBUG_FLOAT_ARRAY with its `data` extension, encoded by hand (see `agsc_infer::agent::inbound`).
fn poi_chunk(seq: u8, time_usec: u64, chunk: u16, data: &[f32; POI_CHUNK]) -> Vec<u8> {
    let mut payload = Vec::new();
    payload.extend_from_slice(&time_usec.to_le_bytes());
    payload.extend_from_slice(&chunk.to_le_bytes());
    payload.extend_from_slice(b"POI_DATA\0\0");
    data.iter()
        .for_each(|v| payload.extend_from_slice(&v.to_le_bytes()));
    while payload.last() == Some(&0) && payload.len() > 1 {
        payload.pop();
    }
    let id = ID_DEBUG_FLOAT_ARRAY.to_le_bytes();
    let mut f = vec![
        0xFD,
        payload.len() as u8,
        0,
        0,
        seq,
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

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (port, slots, bytes) = parse_args()?;
    let policy = Policy::from_bytes(&bytes)?;
    let mut world = World::new(policy.blob());
    let me = world.me;
    let (mut stream, mut reader) = accept_agent(port, me)?;
    wait_for_heartbeat(&mut reader, me)?;
    let mut seq = 0u8;
    let mut scratch = Scratch::<1024>::new();
    let mut matched = 0;
    for t in 0..slots {
        let ms = t * TAU_MS;
        stream.write_all(&world.burst(ms, &mut seq))?;
        let expected = world.expected(&policy, &mut scratch)?;
        let sp = wait_for_setpoint(&mut reader, me, ms, t)?;
        let ok = world.take_setpoint(t, &sp, expected);
        if !ok {
            println!("standin: slot {t}: MISMATCH");
        }
        matched += usize::from(ok);
    }
    println!("standin: {matched} of {slots} setpoints matched");
    if matched == slots as usize {
        Ok(())
    } else {
        Err("setpoint mismatch".into())
    }
}

/// `PORT SLOTS [uav|ugv]` and the blob the agent flies.
fn parse_args() -> Result<(u16, u32, Vec<u8>), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let port: u16 = args.next().as_deref().unwrap_or("5760").parse()?;
    let slots: u32 = args.next().as_deref().unwrap_or("5").parse()?;
    let (kind, seed) = match args.next().as_deref() {
        None | Some("uav") => (AgentKind::Uav, 7),
        Some("ugv") => (AgentKind::Ugv, 8),
        Some(other) => return Err(format!("kind must be uav or ugv, not {other}").into()),
    };
    let bytes = match std::env::var_os("AGSC_FIRMWARE_BLOB") {
        Some(path) => std::fs::read(path)?,
        None => BlobSpec::example(kind, seed).encode(Precision::Int8)?,
    };
    Ok((port, slots, bytes))
}

/// Listens on `127.0.0.1:port` (0: any free port, printed for the caller to hand to QEMU) and
/// takes the agent's connection.
fn accept_agent(
    port: u16,
    me: usize,
) -> Result<(TcpStream, MavlinkReader<TcpStream>), Box<dyn std::error::Error>> {
    let listener = TcpListener::bind(("127.0.0.1", port))?;
    let port = listener.local_addr()?.port();
    println!(
        "standin: listening on 127.0.0.1:{port} for agent {me} (sysid {})",
        me + 1
    );
    let (stream, peer) = listener.accept()?;
    println!("standin: connected: {peer}");
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    let reader = MavlinkReader::new(stream.try_clone()?);
    Ok((stream, reader))
}

fn wait_for_heartbeat(
    reader: &mut MavlinkReader<TcpStream>,
    me: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if Instant::now() > deadline {
            return Err("no heartbeat from the agent within 30 s".into());
        }
        if let Ok((h, MavMessage::HEARTBEAT(_))) = reader.read_any_message::<MavMessage>() {
            if h.system_id == me as u32 + 1 && h.component_id == 191 {
                println!("standin: agent heartbeat");
                return Ok(());
            }
        }
    }
}

/// The agent's setpoint for slot `t` (stamped `ms`).
fn wait_for_setpoint(
    reader: &mut MavlinkReader<TcpStream>,
    me: usize,
    ms: u32,
    t: u32,
) -> Result<SET_POSITION_TARGET_LOCAL_NED_DATA, Box<dyn std::error::Error>> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if Instant::now() > deadline {
            return Err(format!("slot {t}: no setpoint within 20 s").into());
        }
        match reader.read_any_message::<MavMessage>() {
            Ok((h, MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)))
                if h.system_id == me as u32 + 1 && sp.time_boot_ms == ms =>
            {
                return Ok(sp)
            }
            _ => continue,
        }
    }
}

/// The next MAVLink sequence number (the first is 1).
fn next_seq(seq: &mut u8) -> u8 {
    *seq = seq.wrapping_add(1);
    *seq
}

/// The stand-in's world: the blob's scenario, every vehicle's state and the PoI data.
struct World<'b> {
    blob: &'b PolicyBlob<'b>,
    /// The agent's vehicle.
    me: usize,
    nu: usize,
    np: usize,
    config: AgentConfig,
    campus: CampusFrame,
    ned: NedFrame,
    vehicles: Vec<VehicleState>,
    /// Data left per PoI.
    data: Vec<f64>,
}

impl<'b> World<'b> {
    /// Vehicles near the campus centre, PoI data from a seeded generator.
    fn new(blob: &'b PolicyBlob<'b>) -> Self {
        let (nu, ng, np) = (
            usize::from(blob.dims.num_uav),
            usize::from(blob.dims.num_ugv),
            usize::from(blob.dims.num_poi),
        );
        let mut rng = SplitMix64(2024);
        let vehicles: Vec<VehicleState> = (0..nu + ng)
            .map(|k| VehicleState {
                x: 600.0 + f64::from(rng.uniform(-100.0, 100.0)),
                y: 800.0 + f64::from(rng.uniform(-100.0, 100.0)),
                z: if k < nu { blob.obs.uav_height } else { 0.0 },
                heading: 0.0,
                energy: if k < nu {
                    blob.obs.e0_uav
                } else {
                    blob.obs.e0_ugv
                },
            })
            .collect();
        let data: Vec<f64> = (0..np)
            .map(|_| f64::from(rng.next_f32()) * blob.obs.d0)
            .collect();
        World {
            blob,
            me: usize::from(blob.agent.index),
            nu,
            np,
            config: AgentConfig::for_blob(blob),
            campus: CampusFrame::from(blob.frame),
            ned: NedFrame::CAMPUS_CORNER,
            vehicles,
            data,
        }
    }

    /// Slot `ms`'s burst in docs/mavlink.md order: PoI chunks, each vehicle's telemetry,
    /// SYSTEM_TIME.
    fn burst(&self, ms: u32, seq: &mut u8) -> Vec<u8> {
        let mut burst = Vec::new();
        for c in 0..self.np.div_ceil(POI_CHUNK) as u16 {
            let mut chunk = [f32::NAN; POI_CHUNK];
            for (j, v) in chunk.iter_mut().enumerate() {
                if let Some(d) = self.data.get(usize::from(c) * POI_CHUNK + j) {
                    *v = (d / self.blob.obs.d0) as f32;
                }
            }
            burst.extend(poi_chunk(next_seq(seq), u64::from(ms) * 1000, c, &chunk));
        }
        for k in 0..self.vehicles.len() {
            self.vehicle_telemetry(k, ms, seq, &mut burst);
        }
        let time = SYSTEM_TIME_DATA {
            time_boot_ms: ms,
            time_unix_usec: 0,
        };
        burst.extend(frame(
            TASK_SERVER_SYSID,
            next_seq(seq),
            &MavMessage::SYSTEM_TIME(time),
        ));
        burst
    }

    /// Vehicle k's ATTITUDE, BATTERY_STATUS, GLOBAL_POSITION_INT and LOCAL_POSITION_NED.
    fn vehicle_telemetry(&self, k: usize, ms: u32, seq: &mut u8, burst: &mut Vec<u8>) {
        let v = &self.vehicles[k];
        let sys = k as u8 + 1;
        let theta = (std::f64::consts::TAU - v.heading) % std::f64::consts::TAU;
        let yaw = (std::f64::consts::PI - theta) as f32;
        let attitude = ATTITUDE_DATA {
            time_boot_ms: ms,
            yaw,
            ..Default::default()
        };
        burst.extend(frame(sys, next_seq(seq), &MavMessage::ATTITUDE(attitude)));
        let e0 = if k < self.nu {
            self.blob.obs.e0_uav
        } else {
            self.blob.obs.e0_ugv
        };
        let battery = BATTERY_STATUS_DATA {
            energy_consumed: ((e0 - v.energy) / 100.0).round() as i32,
            battery_remaining: 100,
            ..Default::default()
        };
        burst.extend(frame(
            sys,
            next_seq(seq),
            &MavMessage::BATTERY_STATUS(battery),
        ));
        let (lon, lat) = self.campus.xy_to_lonlat(v.x, v.y);
        let global = GLOBAL_POSITION_INT_DATA {
            time_boot_ms: ms,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            relative_alt: (v.z * 1000.0) as i32,
            ..Default::default()
        };
        burst.extend(frame(
            sys,
            next_seq(seq),
            &MavMessage::GLOBAL_POSITION_INT(global),
        ));
        let [n, e, d] = self.ned.campus_to_ned(v.x, v.y, v.z);
        let local = LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: n as f32,
            y: e as f32,
            z: d as f32,
            ..Default::default()
        };
        burst.extend(frame(
            sys,
            next_seq(seq),
            &MavMessage::LOCAL_POSITION_NED(local),
        ));
    }

    /// What the agent must answer: the builder's observation of what was sent (positions as
    /// the f32 telemetry carries them), `Policy::act`, the codec.
    fn expected(
        &self,
        policy: &Policy<'_>,
        scratch: &mut Scratch<1024>,
    ) -> Result<Expected, Box<dyn std::error::Error>> {
        let (blob, ned) = (self.blob, self.ned);
        let sent: Vec<VehicleState> = self.vehicles.iter().map(|v| self.as_sent(v)).collect();
        let pois: Vec<PoiState> = (0..self.np)
            .map(|i| {
                let [x, y] = blob.poi(i).unwrap_or([f32::NAN; 2]);
                PoiState {
                    x: f64::from(x),
                    y: f64::from(y),
                    data: f64::from((self.data[i] / blob.obs.d0) as f32) * blob.obs.d0,
                }
            })
            .collect();
        let view = WorldView {
            uavs: &sent[..self.nu],
            ugvs: &sent[self.nu..],
            pois: &pois,
        };
        let mut obs = vec![0.0f32; policy.obs_dim()];
        build_observation(&blob.obs_params(), &view, self.me, &mut obs)?;
        let own = sent[self.me];
        Ok(match policy.kind() {
            AgentKind::Uav => {
                let Action::Uav { heading, speed } = policy.act(&obs, &[], scratch)? else {
                    return Err("UAV policy gave a UGV action".into());
                };
                let a = [f64::from(heading), f64::from(speed)];
                let (vx, vy) = uav_velocity(&self.config.uav_limits, a);
                let [n, e] = NedFrame::velocity_to_ned(vx, vy);
                Expected::Velocity(n as f32, e as f32, a)
            }
            AgentKind::Ugv => {
                let road = blob.road.ok_or("UGV blob without a road grid")?;
                let node = road.nearest_node(own.x, own.y).ok_or("empty grid")?;
                let mut mask = vec![false; policy.mask_len()];
                road.fill_mask(usize::from(node), &mut mask).ok_or("mask")?;
                let Action::Ugv { choice } = policy.act(&obs, &mask, scratch)? else {
                    return Err("UGV policy gave a UAV action".into());
                };
                let dest = road
                    .candidate(usize::from(node), usize::from(choice))
                    .ok_or("candidate")?
                    .node;
                let [x, y] = road.node(usize::from(dest)).ok_or("node")?;
                let [n, e, _] = ned.campus_to_ned(x, y, 0.0);
                Expected::Position(n as f32, e as f32, [x, y])
            }
        })
    }

    /// Vehicle `v` as the agent sees it: position through the f32 NED telemetry, heading from
    /// the reported yaw.
    fn as_sent(&self, v: &VehicleState) -> VehicleState {
        let ned = self.ned;
        let [n, e, d] = ned.campus_to_ned(v.x, v.y, v.z);
        let [x, y, z] = ned.ned_to_campus(
            f64::from(n as f32),
            f64::from(e as f32),
            f64::from(d as f32),
        );
        let theta = (std::f64::consts::TAU - v.heading) % std::f64::consts::TAU;
        let heading = heading_from_yaw((std::f64::consts::PI - theta) as f32);
        VehicleState {
            x,
            y,
            z,
            heading,
            ..*v
        }
    }

    /// Checks slot `t`'s setpoint `sp` bit for bit against `expected` and moves the agent's
    /// vehicle as expected (whatever it sent). Returns whether it matched.
    fn take_setpoint(
        &mut self,
        t: u32,
        sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
        expected: Expected,
    ) -> bool {
        let same = |a: f32, b: f32| a.to_bits() == b.to_bits();
        let addressed = sp.target_system == self.me as u8 + 1 && sp.target_component == 1;
        let limits = self.config.uav_limits;
        let v = &mut self.vehicles[self.me];
        let ok = match expected {
            Expected::Velocity(n, e, a) => {
                println!(
                    "standin: slot {t}: velocity ({}, {}) m/s, expected ({n}, {e})",
                    sp.vx, sp.vy
                );
                let m = uav_move(&limits, v.x, v.y, a);
                v.x += m.dx;
                v.y += m.dy;
                v.heading = m.heading;
                sp.type_mask.bits() == TYPE_MASK_VELOCITY
                    && same(sp.vx, n)
                    && same(sp.vy, e)
                    && sp.vz == 0.0
            }
            Expected::Position(n, e, [x, y]) => {
                println!(
                    "standin: slot {t}: position ({}, {}) m, expected ({n}, {e})",
                    sp.x, sp.y
                );
                let (dx, dy) = (x - v.x, y - v.y);
                if dx != 0.0 || dy != 0.0 {
                    v.heading = agsc_core::action::stored_heading(dx, dy);
                }
                v.x = x;
                v.y = y;
                sp.type_mask.bits() == TYPE_MASK_POSITION && same(sp.x, n) && same(sp.y, e)
            }
        };
        ok && addressed
    }
}
