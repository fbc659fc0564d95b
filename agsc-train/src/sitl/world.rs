//! The MAVLink side of the simulator without any I/O: environment state → the messages of a slot
//! burst, incoming messages → stored setpoints → environment actions.
//!
//! [`SitlWorld`] owns no sockets and no clocks; the server ([`super::server`]) feeds it messages
//! and decides when to advance. Everything here is deterministic and unit-tested.

// GCSs and SDKs still send the superseded messages, commands and frames (MAVProxy:
// REQUEST_DATA_STREAM, SET_MODE; MAVSDK: BODY_NED, the *_INT global frames): answering them is
// the point.
#![allow(deprecated)]

use std::sync::Arc;

use agsc_core::action::UavLimits;
use agsc_core::contract::{self, target_kind, Setpoint, TargetKind, UGV_TARGET_RADIUS_M};
use agsc_core::frame::NedFrame;
use agsc_core::Scenario;
use mavlink::dialects::common::{
    GpsFixType, MavAutopilot, MavBatteryFault, MavBatteryFunction, MavBatteryType, MavCmd,
    MavFrame, MavLandedState, MavMessage, MavModeFlag, MavProtocolCapability, MavState,
    MavSysStatusSensor, MavType, MavVtolState, ATTITUDE_DATA, AUTOPILOT_VERSION_DATA,
    BATTERY_STATUS_DATA, DEBUG_FLOAT_ARRAY_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA,
    GPS_GLOBAL_ORIGIN_DATA, GPS_RAW_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA,
    LOCAL_POSITION_NED_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    REQUEST_DATA_STREAM_DATA, SET_MODE_DATA, SET_POSITION_TARGET_GLOBAL_INT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, SYSTEM_TIME_DATA, SYS_STATUS_DATA,
};
use mavlink::{MavHeader, Message as _};

use super::autopilot::{self, Autopilot, Effect, MESSAGE_INTERVAL_REQUEST};
use super::SitlError;
use crate::sim::{CampusData, Env};

pub use agsc_core::contract::{
    mission_fields, AUTOPILOT_COMPID, MAX_VEHICLES, POI_CHUNK, TASK_SERVER_COMPID,
    TASK_SERVER_SYSID, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY,
};
/// `DEBUG_FLOAT_ARRAY.name` of the PoI chunks.
pub const POI_ARRAY_NAME: &str = contract::POI_DATA_NAME;
/// `DEBUG_FLOAT_ARRAY.name` of the task server's mission announcement.
pub const MISSION_ARRAY_NAME: &str = contract::MISSION_NAME;

/// One outgoing message with the header of the system that sends it.
pub type Outgoing = (MavHeader, MavMessage);

/// How the server advances; decides which stored setpoints count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Advance {
    /// Only setpoints stamped with the current slot's `time_boot_ms` count.
    Lockstep,
    /// The latest setpoint of each vehicle counts, whatever its stamp.
    Clock,
}

#[derive(Clone, Copy, Debug)]
struct Stored {
    setpoint: Setpoint,
    stamp_ms: u32,
}

/// What [`SitlWorld::handle`] did with an incoming message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Handled {
    /// A setpoint was stored for vehicle `k` (0-based agent index).
    Setpoint {
        /// Agent index.
        vehicle: usize,
        /// It is stamped with the current slot (lockstep counts it).
        current: bool,
    },
    /// A HEARTBEAT from a peer.
    Heartbeat {
        /// Sender's sysid.
        sysid: u32,
        /// Sender's compid.
        compid: u8,
    },
    /// A setpoint addressed to a system this server does not simulate.
    WrongTarget {
        /// `target_system`.
        system: u8,
        /// `target_component`.
        component: u8,
    },
    /// A setpoint for vehicle `k` with a `type_mask` or frame other than the contract's.
    WrongKind {
        /// Agent index.
        vehicle: usize,
        /// The message's `type_mask`.
        type_mask: u16,
    },
    /// A command, parameter, mission or stream request for vehicle `k`, answered in the
    /// replies.
    Request {
        /// Agent index.
        vehicle: usize,
        /// What it changed.
        effect: Effect,
    },
    /// Any other message: not used.
    Ignored,
}

/// Why a vehicle's action this slot is not what its agent asked for (or that it asked nothing).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fallback {
    /// No setpoint (for this slot, in lockstep): hover / stay.
    Missing,
    /// A non-finite setpoint: hover / stay.
    NotFinite,
    /// The UGV target is a masked candidate: stay.
    Masked,
    /// The UGV target is not near any candidate node: the UGV takes the step towards it that
    /// brings it nearest (or stays when none does).
    NotACandidate,
    /// Clock mode: the vehicle is not armed in OFFBOARD, its setpoints do not fly it (hover /
    /// stay).
    NotOffboard,
}

/// Running counts of what the server had to ignore or replace, for the end-of-run report.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Setpoints stored.
    pub setpoints: u64,
    /// Lockstep setpoints stamped with another slot (ignored).
    pub stale: u64,
    /// Setpoints for a system or component the server does not simulate.
    pub wrong_target: u64,
    /// Setpoints with the wrong `type_mask` or frame for the vehicle's kind.
    pub wrong_kind: u64,
    /// Vehicle-slots stepped with no setpoint (hover / stay).
    pub missing: u64,
    /// Vehicle-slots whose setpoint was not finite (hover / stay).
    pub not_finite: u64,
    /// UGV-slots whose target was a masked candidate (stay).
    pub masked: u64,
    /// UGV-slots whose target was no candidate's node (a greedy step towards it).
    pub not_a_candidate: u64,
    /// Clock-mode vehicle-slots not armed in OFFBOARD (hover / stay).
    pub not_offboard: u64,
    /// Commands, parameter, mission and stream requests answered.
    pub requests: u64,
}

/// The actions of one step and what had to be replaced.
#[derive(Clone, Debug, PartialEq)]
pub struct StepActions {
    /// UAV actions in `[0,1]²`.
    pub uav: Vec<[f64; 2]>,
    /// UGV candidate indices.
    pub ugv: Vec<usize>,
    /// Per vehicle (agent order): why its action is a fallback, if it is.
    pub fallbacks: Vec<Option<Fallback>>,
}

/// Simulator state as MAVLink: the burst of a slot and the setpoints of the next step.
#[derive(Clone, Debug)]
pub struct SitlWorld {
    sc: Scenario,
    mode: Advance,
    campus: Arc<CampusData>,
    limits: UavLimits,
    num_uav: usize,
    num_vehicles: usize,
    /// Positions (campus x, y, z) at the previous slot, for the reported velocities.
    prev: Vec<[f64; 3]>,
    /// Velocity over the last slot, campus frame, m/s.
    vel: Vec<[f64; 3]>,
    setpoints: Vec<Option<Stored>>,
    seq: Vec<u8>,
    counters: Counters,
    autopilots: Vec<Autopilot>,
    /// Positions (campus) at the episode start: the home positions.
    home: Vec<[f64; 3]>,
}

impl SitlWorld {
    /// A world for `env`'s scenario advancing by `mode`; call [`SitlWorld::begin_episode`] after
    /// each reset.
    pub fn new(env: &Env, mode: Advance) -> Result<SitlWorld, SitlError> {
        let sc = *env.scenario();
        let k = sc.num_agents();
        if k > MAX_VEHICLES {
            return Err(SitlError::TooManyVehicles {
                vehicles: k,
                max: MAX_VEHICLES,
            });
        }
        let mut w = SitlWorld {
            sc,
            mode,
            campus: Arc::clone(env.campus()),
            limits: UavLimits::of(&sc),
            num_uav: sc.num_uav,
            num_vehicles: k,
            prev: vec![[0.0; 3]; k],
            vel: vec![[0.0; 3]; k],
            setpoints: vec![None; k],
            seq: vec![0; k + 1],
            counters: Counters::default(),
            autopilots: (0..k)
                .map(|i| Autopilot::new(&sc, Self::sysid(i), i < sc.num_uav))
                .collect(),
            home: vec![[0.0; 3]; k],
        };
        w.begin_episode(env);
        Ok(w)
    }

    /// Number of vehicles (UAVs then UGVs).
    pub fn num_vehicles(&self) -> usize {
        self.num_vehicles
    }

    /// The vehicle is a UAV (else a UGV).
    pub fn is_uav(&self, k: usize) -> bool {
        k < self.num_uav
    }

    /// MAVLink system id of vehicle `k`.
    pub fn sysid(k: usize) -> u8 {
        // k < MAX_VEHICLES is checked at construction.
        (1 + k).min(u8::MAX as usize) as u8
    }

    /// How the world advances.
    pub fn mode(&self) -> Advance {
        self.mode
    }

    /// The counts so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Forgets setpoints and velocities and reboots the autopilots (disarmed, HOLD; parameters
    /// and stream intervals stay); call after `env.reset`.
    pub fn begin_episode(&mut self, env: &Env) {
        for k in 0..self.num_vehicles {
            self.prev[k] = position(env, k);
            self.home[k] = self.prev[k];
        }
        self.vel.fill([0.0; 3]);
        self.setpoints.fill(None);
        for a in &mut self.autopilots {
            a.reboot();
        }
    }

    /// `time_boot_ms` of the environment's current slot.
    pub fn slot_ms(&self, env: &Env) -> u32 {
        contract::slot_time_ms(env.t(), self.sc.tau_move)
    }

    /// Vehicle `k`'s autopilot state.
    pub fn autopilot(&self, k: usize) -> Option<&Autopilot> {
        self.autopilots.get(k)
    }

    /// Runs every vehicle's offboard-loss failsafe at `now_ms` (server wall clock); returns the
    /// vehicles that left OFFBOARD.
    pub fn tick(&mut self, now_ms: u64) -> Vec<usize> {
        let mut left = Vec::new();
        for (k, a) in self.autopilots.iter_mut().enumerate() {
            if a.tick(now_ms).is_some() {
                left.push(k);
            }
        }
        left
    }

    fn header(&mut self, k: usize) -> MavHeader {
        // Index num_vehicles is the task server.
        let (sysid, compid, i) = if k >= self.num_vehicles {
            (TASK_SERVER_SYSID, TASK_SERVER_COMPID, self.num_vehicles)
        } else {
            (Self::sysid(k), AUTOPILOT_COMPID, k)
        };
        let sequence = self.seq[i];
        self.seq[i] = sequence.wrapping_add(1);
        MavHeader {
            system_id: u32::from(sysid),
            component_id: compid,
            sequence,
        }
    }

    /// One HEARTBEAT per vehicle (PX4 autopilot, its mode as PX4's `custom_mode`, armed flag),
    /// then the task server's (a non-autopilot component).
    pub fn heartbeats(&mut self) -> Vec<Outgoing> {
        let mut out: Vec<Outgoing> = (0..self.num_vehicles)
            .map(|k| {
                let msg = self.heartbeat(k);
                (self.header(k), msg)
            })
            .collect();
        let task = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        out.push((self.header(self.num_vehicles), task));
        out
    }

    /// Vehicle `k`'s HEARTBEAT.
    pub fn heartbeat(&self, k: usize) -> MavMessage {
        let mavtype = if self.is_uav(k) {
            MavType::MAV_TYPE_QUADROTOR
        } else {
            MavType::MAV_TYPE_GROUND_ROVER
        };
        let (mode, armed) = self
            .autopilots
            .get(k)
            .map_or((contract::Px4Mode::Hold, false), |a| (a.mode(), a.armed()));
        // As PX4 sets it: custom mode, and for its auto / offboard modes the auto, guided and
        // stabilize flags.
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if mode != contract::Px4Mode::Position {
            base |=
                MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        } else {
            base |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        }
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode.custom_mode(),
            mavtype,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    /// The telemetry burst of the environment's current slot, in contract order: PoI chunks,
    /// then per vehicle ATTITUDE, BATTERY_STATUS, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, then
    /// SYSTEM_TIME.
    pub fn burst(&mut self, env: &Env) -> Vec<Outgoing> {
        let ms = self.slot_ms(env);
        let usec = u64::from(ms) * 1000;
        let mut out = Vec::with_capacity(4 * self.num_vehicles + 8);
        let d0 = self.sc.poi_data0;
        let pois = env.pois();
        for (c, chunk) in pois.chunks(POI_CHUNK).enumerate() {
            let mut data = [f32::NAN; POI_CHUNK];
            for (d, p) in data.iter_mut().zip(chunk) {
                *d = (p.data / d0) as f32;
            }
            let msg = MavMessage::DEBUG_FLOAT_ARRAY(DEBUG_FLOAT_ARRAY_DATA {
                time_usec: usec,
                array_id: c.min(u16::MAX as usize) as u16,
                name: POI_ARRAY_NAME.into(),
                data,
            });
            out.push((self.header(self.num_vehicles), msg));
        }
        self.vehicle_telemetry(env, true, &mut out);
        let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 0,
            time_boot_ms: ms,
        });
        out.push((self.header(self.num_vehicles), st));
        out
    }

    /// The vehicles' state between two bursts (clock mode sends it at 1 Hz, so that an agent's
    /// own position never looks lost while a real-time slot lasts): per vehicle ATTITUDE,
    /// BATTERY_STATUS and LOCAL_POSITION_NED of the current slot, stamped with its
    /// `time_boot_ms`, and no SYSTEM_TIME (it is not the end of a slot).
    pub fn telemetry(&mut self, env: &Env) -> Vec<Outgoing> {
        let mut out = Vec::with_capacity(3 * self.num_vehicles);
        self.vehicle_telemetry(env, false, &mut out);
        out
    }

    /// The task server's mission announcement: a `DEBUG_FLOAT_ARRAY` named
    /// [`MISSION_ARRAY_NAME`] whose `data` is [`mission_fields`] (see `docs/mavlink.md`), so that an onboard agent can refuse to fly a policy
    /// made for another campus or scenario.
    pub fn mission(&mut self, env: &Env) -> Outgoing {
        let ms = self.slot_ms(env);
        let mut data = [f32::NAN; POI_CHUNK];
        for (d, v) in data.iter_mut().zip(mission_fields(&self.sc)) {
            *d = v;
        }
        let msg = MavMessage::DEBUG_FLOAT_ARRAY(DEBUG_FLOAT_ARRAY_DATA {
            time_usec: u64::from(ms) * 1000,
            array_id: 0,
            name: MISSION_ARRAY_NAME.into(),
            data,
        });
        (self.header(self.num_vehicles), msg)
    }

    fn vehicle_telemetry(&mut self, env: &Env, global: bool, out: &mut Vec<Outgoing>) {
        let ids: &[u32] = if global {
            &[
                autopilot::ID_ATTITUDE,
                autopilot::ID_BATTERY_STATUS,
                autopilot::ID_GLOBAL_POSITION_INT,
                autopilot::ID_LOCAL_POSITION_NED,
            ]
        } else {
            &[
                autopilot::ID_ATTITUDE,
                autopilot::ID_BATTERY_STATUS,
                autopilot::ID_LOCAL_POSITION_NED,
            ]
        };
        for k in 0..self.num_vehicles {
            for &id in ids {
                if let Some(m) = self.vehicle_message(env, k, id) {
                    out.push((self.header(k), m));
                }
            }
        }
    }

    /// Vehicle `k`'s message `id` for the current slot (telemetry, status, home, origin,
    /// version), with its header; `None` for an id the server does not produce.
    pub fn vehicle_outgoing(&mut self, env: &Env, k: usize, id: u32) -> Option<Outgoing> {
        let m = self.vehicle_message(env, k, id)?;
        Some((self.header(k), m))
    }

    fn state(&self, env: &Env, k: usize) -> (agsc_core::obs::VehicleState, f64) {
        if self.is_uav(k) {
            (env.uavs()[k], self.sc.uav_energy0)
        } else {
            (env.ugvs()[k - self.num_uav], self.sc.ugv_energy0)
        }
    }

    /// Vehicle `k`'s message `id` of the current slot; every timestamp is the slot's (the state
    /// is held between slots, not interpolated).
    pub fn vehicle_message(&self, env: &Env, k: usize, id: u32) -> Option<MavMessage> {
        if k >= self.num_vehicles {
            return None;
        }
        let r = self.report(env, k);
        let msg = match id {
            autopilot::ID_ATTITUDE => r.attitude(),
            autopilot::ID_BATTERY_STATUS => r.battery_status(),
            autopilot::ID_GLOBAL_POSITION_INT => r.global_position_int(),
            autopilot::ID_LOCAL_POSITION_NED => r.local_position_ned(),
            autopilot::ID_SYS_STATUS => r.sys_status(),
            autopilot::ID_EXTENDED_SYS_STATE => self.extended_sys_state(k),
            autopilot::ID_GPS_RAW_INT => r.gps_raw_int(),
            autopilot::ID_HOME_POSITION => self.home_position(k),
            autopilot::ID_GPS_GLOBAL_ORIGIN => self.gps_global_origin(),
            autopilot::ID_AUTOPILOT_VERSION => autopilot_version(k),
            _ => return None,
        };
        Some(msg)
    }

    /// Vehicle `k`'s state in the units of its telemetry.
    fn report(&self, env: &Env, k: usize) -> Report {
        let (state, e0) = self.state(env, k);
        let ned = NedFrame::CAMPUS_CORNER.campus_to_ned(state.x, state.y, state.z);
        let [vx, vy, vz] = self.vel[k];
        let [vn, ve] = NedFrame::velocity_to_ned(vx, vy);
        let moved = state.heading > 0.0 || vx != 0.0 || vy != 0.0;
        let yaw = contract::yaw_from_stored_heading(state.heading);
        let (lon, lat) = self.sc.frame.xy_to_lonlat(state.x, state.y);
        let hdg = if moved {
            let deg = f64::from(yaw).to_degrees().rem_euclid(360.0);
            ((deg * 100.0).round() as u32 % 36_000) as u16
        } else {
            u16::MAX
        };
        let (used_hj, pct) = contract::battery_fields(state.energy, e0);
        Report {
            ms: self.slot_ms(env),
            ned,
            vel_ned: [vn, ve, -vz],
            alt: state.z,
            lon,
            lat,
            yaw,
            hdg,
            used_hj,
            pct,
        }
    }

    fn extended_sys_state(&self, k: usize) -> MavMessage {
        MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            // UAVs fly at their fixed altitude from the start; UGVs drive.
            landed_state: if self.is_uav(k) {
                MavLandedState::MAV_LANDED_STATE_IN_AIR
            } else {
                MavLandedState::MAV_LANDED_STATE_ON_GROUND
            },
        })
    }

    /// Where vehicle `k` started the episode.
    fn home_position(&self, k: usize) -> MavMessage {
        let [hx, hy, hz] = self.home[k];
        let [hn, he, hd] = NedFrame::CAMPUS_CORNER.campus_to_ned(hx, hy, hz);
        let (hlon, hlat) = self.sc.frame.xy_to_lonlat(hx, hy);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: scaled_i32(hlat, 1e7),
            longitude: scaled_i32(hlon, 1e7),
            altitude: scaled_i32(hz, 1e3),
            x: hn as f32,
            y: he as f32,
            z: hd as f32,
            q: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        })
    }

    /// The campus corner (campus x = y = 0) as the origin of the local frame.
    fn gps_global_origin(&self) -> MavMessage {
        let (olon, olat) = self.sc.frame.xy_to_lonlat(0.0, 0.0);
        MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: scaled_i32(olat, 1e7),
            longitude: scaled_i32(olon, 1e7),
            altitude: 0,
            ..Default::default()
        })
    }

    /// Takes one incoming message at `now_ms` (the server's wall clock): stores a valid
    /// setpoint (the latest per vehicle, with its stamp), answers commands, parameter, mission
    /// and stream requests addressed to a vehicle (the answers go to `replies`, from that
    /// vehicle), reports heartbeats, ignores everything else.
    pub fn handle(
        &mut self,
        env: &Env,
        header: &MavHeader,
        msg: &MavMessage,
        now_ms: u64,
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let from = (
            u8::try_from(header.system_id).unwrap_or(0),
            header.component_id,
        );
        match msg {
            MavMessage::HEARTBEAT(_) => Handled::Heartbeat {
                sysid: header.system_id,
                compid: header.component_id,
            },
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                self.handle_local_setpoint(env, sp, now_ms)
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(sp) => {
                self.handle_global_setpoint(env, sp, now_ms)
            }
            MavMessage::COMMAND_LONG(c) => {
                let p = [c.param1, c.param2, c.param3, c.param4];
                let target = (c.target_system, c.target_component);
                self.handle_command(env, target, c.command, p, from, now_ms, replies)
            }
            MavMessage::COMMAND_INT(c) => {
                let p = [c.param1, c.param2, c.param3, c.param4];
                let target = (c.target_system, c.target_component);
                self.handle_command(env, target, c.command, p, from, now_ms, replies)
            }
            MavMessage::SET_MODE(m) => self.handle_set_mode(m, now_ms),
            MavMessage::PARAM_REQUEST_LIST(r) => self.handle_param_list(r, replies),
            MavMessage::PARAM_REQUEST_READ(r) => self.handle_param_read(r, from, replies),
            MavMessage::PARAM_SET(r) => self.handle_param_set(r, from, replies),
            MavMessage::REQUEST_DATA_STREAM(r) => self.handle_data_stream(r),
            MavMessage::MISSION_REQUEST_LIST(_)
            | MavMessage::MISSION_COUNT(_)
            | MavMessage::MISSION_CLEAR_ALL(_)
            | MavMessage::MISSION_REQUEST_INT(_)
            | MavMessage::MISSION_REQUEST(_)
            | MavMessage::MISSION_ITEM_INT(_)
            | MavMessage::MISSION_ITEM(_) => self.handle_mission(msg, from, replies),
            _ => Handled::Ignored,
        }
    }

    /// SET_MODE: a PX4 mode by its `custom_mode`. No COMMAND_ACK (a message, not a command):
    /// the heartbeat shows whether it took.
    fn handle_set_mode(&mut self, m: &SET_MODE_DATA, now_ms: u64) -> Handled {
        let Some(k) = self.vehicle_of(m.target_system, AUTOPILOT_COMPID) else {
            return Handled::Ignored;
        };
        let effect = match contract::Px4Mode::from_custom_mode(m.custom_mode) {
            Some(mode) => self.autopilots[k].set_mode(mode, now_ms).2,
            None => Effect::None,
        };
        self.request(k, effect)
    }

    /// PARAM_REQUEST_LIST: every parameter's PARAM_VALUE.
    fn handle_param_list(
        &mut self,
        r: &PARAM_REQUEST_LIST_DATA,
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let Some(k) = self.vehicle_of(r.target_system, r.target_component) else {
            return Handled::Ignored;
        };
        for i in 0..self.autopilots[k].params().len() {
            if let Some(m) = self.autopilots[k].param_value(i) {
                replies.push((self.header(k), m));
            }
        }
        self.request(k, Effect::None)
    }

    /// PARAM_REQUEST_READ: one parameter by index or name.
    fn handle_param_read(
        &mut self,
        r: &PARAM_REQUEST_READ_DATA,
        from: (u8, u8),
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let Some(k) = self.vehicle_of(r.target_system, r.target_component) else {
            return Handled::Ignored;
        };
        let name = r.param_id.to_str().unwrap_or("");
        let m = self.autopilots[k].param_read(r.param_index, name, from);
        replies.push((self.header(k), m));
        self.request(k, Effect::None)
    }

    /// PARAM_SET: answered with the new PARAM_VALUE, or PARAM_ERROR and the unchanged one.
    fn handle_param_set(
        &mut self,
        r: &PARAM_SET_DATA,
        from: (u8, u8),
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let Some(k) = self.vehicle_of(r.target_system, r.target_component) else {
            return Handled::Ignored;
        };
        let name = r.param_id.to_str().unwrap_or("");
        for m in self.autopilots[k].param_set(name, r.param_value, r.param_type, from) {
            replies.push((self.header(k), m));
        }
        self.request(k, Effect::None)
    }

    /// REQUEST_DATA_STREAM: starts or stops a stream group (no reply).
    fn handle_data_stream(&mut self, r: &REQUEST_DATA_STREAM_DATA) -> Handled {
        let Some(k) = self.vehicle_of(r.target_system, r.target_component) else {
            return Handled::Ignored;
        };
        self.autopilots[k].request_data_stream(
            r.req_stream_id as u8,
            r.req_message_rate,
            r.start_stop != 0,
        );
        self.request(k, Effect::None)
    }

    /// A mission-protocol message: the mission is empty, an upload is refused, clearing
    /// succeeds.
    fn handle_mission(
        &mut self,
        msg: &MavMessage,
        from: (u8, u8),
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let (Some(ts), Some(tc)) = (msg.target_system_id(), msg.target_component_id()) else {
            return Handled::Ignored;
        };
        let Some(k) = self.vehicle_of(ts, tc) else {
            return Handled::Ignored;
        };
        if let Some(m) = self.autopilots[k].mission(msg, from) {
            replies.push((self.header(k), m));
        }
        self.request(k, Effect::None)
    }

    fn request(&mut self, vehicle: usize, effect: Effect) -> Handled {
        self.counters.requests += 1;
        Handled::Request { vehicle, effect }
    }

    /// The vehicle a message addressed to `(system, component)` is for: a vehicle's sysid with
    /// its autopilot's component id or 0 (broadcast).
    fn vehicle_of(&self, system: u8, component: u8) -> Option<usize> {
        let sys = usize::from(system);
        let comp_ok = component == AUTOPILOT_COMPID || component == 0;
        (sys >= 1 && sys <= self.num_vehicles && comp_ok).then(|| sys - 1)
    }

    #[allow(clippy::too_many_arguments)]
    fn handle_command(
        &mut self,
        env: &Env,
        (target_system, target_component): (u8, u8),
        cmd: MavCmd,
        p: [f32; 4],
        from: (u8, u8),
        now_ms: u64,
        replies: &mut Vec<Outgoing>,
    ) -> Handled {
        let Some(k) = self.vehicle_of(target_system, target_component) else {
            // Not for a vehicle here: another system's, or the task server (which takes no
            // commands: answer so that the sender does not wait).
            if target_system == TASK_SERVER_SYSID {
                let ack = Autopilot::ack(
                    cmd,
                    mavlink::dialects::common::MavResult::MAV_RESULT_UNSUPPORTED,
                    0,
                    from.0,
                    from.1,
                );
                replies.push((self.header(self.num_vehicles), ack));
            }
            return Handled::Ignored;
        };
        let (result, why, effect) = self.autopilots[k].command(cmd, p, now_ms);
        let ack = Autopilot::ack(cmd, result, why, from.0, from.1);
        replies.push((self.header(k), ack));
        match effect {
            Effect::Request(id) if id & MESSAGE_INTERVAL_REQUEST != 0 => {
                let m = self.autopilots[k].message_interval(id & !MESSAGE_INTERVAL_REQUEST);
                replies.push((self.header(k), m));
            }
            Effect::Request(id) => {
                if let Some(o) = self.vehicle_outgoing(env, k, id) {
                    replies.push(o);
                }
            }
            Effect::Interval(id, _) => {
                let m = self.autopilots[k].message_interval(id);
                replies.push((self.header(k), m));
            }
            _ => {}
        }
        self.request(k, effect)
    }

    fn handle_local_setpoint(
        &mut self,
        env: &Env,
        sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
        now_ms: u64,
    ) -> Handled {
        let Some(k) = self.vehicle_of(sp.target_system, sp.target_component) else {
            self.counters.wrong_target += 1;
            return Handled::WrongTarget {
                system: sp.target_system,
                component: sp.target_component,
            };
        };
        let mask = sp.type_mask.bits();
        let (state, _) = self.state(env, k);
        let [pn, pe, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(state.x, state.y, state.z);
        // Body frames turn by the vehicle's yaw (its direction of motion); offset frames add the
        // current position.
        let yaw = f64::from(contract::yaw_from_stored_heading(state.heading));
        let (body, offset) = match sp.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => (false, false),
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => (false, true),
            MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED => (true, true),
            _ => return self.wrong_kind(k, mask),
        };
        let rot = |a: f32, b: f32| -> (f64, f64) {
            let (a, b) = (f64::from(a), f64::from(b));
            if body {
                let (sn, cs) = yaw.sin_cos();
                (a * cs - b * sn, a * sn + b * cs)
            } else {
                (a, b)
            }
        };
        let setpoint = match target_kind(mask) {
            TargetKind::Velocity => {
                let (n, e) = rot(sp.vx, sp.vy);
                Setpoint::Velocity {
                    north: n as f32,
                    east: e as f32,
                }
            }
            TargetKind::Position => {
                let (n, e) = rot(sp.x, sp.y);
                let (n, e) = if offset { (pn + n, pe + e) } else { (n, e) };
                Setpoint::Position {
                    north: n as f32,
                    east: e as f32,
                }
            }
            TargetKind::Unsupported => return self.wrong_kind(k, mask),
        };
        self.store(env, k, mask, setpoint, sp.time_boot_ms, now_ms)
    }

    fn handle_global_setpoint(
        &mut self,
        env: &Env,
        sp: &SET_POSITION_TARGET_GLOBAL_INT_DATA,
        now_ms: u64,
    ) -> Handled {
        let Some(k) = self.vehicle_of(sp.target_system, sp.target_component) else {
            self.counters.wrong_target += 1;
            return Handled::WrongTarget {
                system: sp.target_system,
                component: sp.target_component,
            };
        };
        let mask = sp.type_mask.bits();
        if !matches!(
            sp.coordinate_frame,
            MavFrame::MAV_FRAME_GLOBAL_INT
                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
                | MavFrame::MAV_FRAME_GLOBAL
                | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
        ) {
            return self.wrong_kind(k, mask);
        }
        let setpoint = match target_kind(mask) {
            // Velocities of the global frames are NED.
            TargetKind::Velocity => Setpoint::Velocity {
                north: sp.vx,
                east: sp.vy,
            },
            TargetKind::Position => {
                let (lat, lon) = (f64::from(sp.lat_int) * 1e-7, f64::from(sp.lon_int) * 1e-7);
                let (x, y) = self.sc.frame.lonlat_to_xy(lon, lat);
                let [n, e, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(x, y, 0.0);
                Setpoint::Position {
                    north: n as f32,
                    east: e as f32,
                }
            }
            TargetKind::Unsupported => return self.wrong_kind(k, mask),
        };
        self.store(env, k, mask, setpoint, sp.time_boot_ms, now_ms)
    }

    fn wrong_kind(&mut self, vehicle: usize, type_mask: u16) -> Handled {
        self.counters.wrong_kind += 1;
        Handled::WrongKind { vehicle, type_mask }
    }

    fn store(
        &mut self,
        env: &Env,
        k: usize,
        mask: u16,
        setpoint: Setpoint,
        stamp_ms: u32,
        now_ms: u64,
    ) -> Handled {
        if !self.is_uav(k) && matches!(setpoint, Setpoint::Velocity { .. }) {
            // A UGV moves along roads, between grid nodes: it takes positions only.
            return self.wrong_kind(k, mask);
        }
        let current = stamp_ms == self.slot_ms(env);
        if self.mode == Advance::Lockstep && !current {
            // Ignored: in lockstep only the current slot's setpoint counts, and a late
            // duplicate of an earlier slot's must not replace the one that already arrived.
            self.counters.stale += 1;
            return Handled::Setpoint {
                vehicle: k,
                current,
            };
        }
        // A setpoint that counts keeps OFFBOARD alive (PX4 counts any valid one).
        self.autopilots[k].setpoint_received(now_ms);
        self.setpoints[k] = Some(Stored { setpoint, stamp_ms });
        self.counters.setpoints += 1;
        Handled::Setpoint {
            vehicle: k,
            current,
        }
    }

    fn usable(&self, env: &Env, k: usize) -> Option<Setpoint> {
        let s = self.setpoints[k]?;
        match self.mode {
            Advance::Clock => Some(s.setpoint),
            Advance::Lockstep => (s.stamp_ms == self.slot_ms(env)).then_some(s.setpoint),
        }
    }

    /// Clock mode flies a vehicle's setpoints only while it is armed in OFFBOARD (PX4); lockstep
    /// replays the slot's setpoint whatever the mode (`docs/mavlink.md`, "Lockstep").
    fn flying(&self, k: usize) -> bool {
        self.mode == Advance::Lockstep || self.autopilots[k].offboard_active()
    }

    /// Every vehicle has a setpoint stamped with the current slot.
    pub fn all_current(&self, env: &Env) -> bool {
        (0..self.num_vehicles).all(|k| self.current(env, k))
    }

    /// Vehicles (agent indices) without a setpoint stamped with the current slot.
    pub fn missing_current(&self, env: &Env) -> Vec<usize> {
        (0..self.num_vehicles)
            .filter(|&k| !self.current(env, k))
            .collect()
    }

    fn current(&self, env: &Env, k: usize) -> bool {
        self.setpoints[k].is_some_and(|s| s.stamp_ms == self.slot_ms(env))
    }

    /// The environment actions of the stored setpoints that count in this mode, with hover /
    /// stay for the rest.
    pub fn actions(&self, env: &Env) -> StepActions {
        let grid = &self.campus.grid;
        let mut out = StepActions {
            uav: Vec::with_capacity(self.num_uav),
            ugv: Vec::with_capacity(self.num_vehicles - self.num_uav),
            fallbacks: vec![None; self.num_vehicles],
        };
        for k in 0..self.num_vehicles {
            let sp = match self.usable(env, k) {
                Some(_) if !self.flying(k) => {
                    out.fallbacks[k] = Some(Fallback::NotOffboard);
                    None
                }
                None => {
                    out.fallbacks[k] = Some(Fallback::Missing);
                    None
                }
                sp => sp,
            };
            if self.is_uav(k) {
                let vmax = self.limits.speed_max;
                let a = match sp {
                    Some(Setpoint::Velocity { north, east }) => {
                        contract::uav_action_from_velocity(north, east, vmax)
                    }
                    Some(Setpoint::Position { north, east }) => {
                        // Towards the target at up to v_max: reaches it within the slot when
                        // it is near enough, and stops there.
                        let (state, _) = self.state(env, k);
                        let [n, e, _] =
                            NedFrame::CAMPUS_CORNER.campus_to_ned(state.x, state.y, state.z);
                        let tau = self.limits.tau_move;
                        let vn = (f64::from(north) - n) / tau;
                        let ve = (f64::from(east) - e) / tau;
                        contract::uav_action_from_velocity(vn as f32, ve as f32, vmax)
                    }
                    None => Some([0.0, 0.0]),
                };
                if a.is_none() {
                    out.fallbacks[k] = Some(Fallback::NotFinite);
                }
                out.uav.push(a.unwrap_or([0.0, 0.0]));
            } else {
                let g = k - self.num_uav;
                let target = match sp {
                    Some(Setpoint::Position { north, east }) => ugv_choice_from_target(
                        north,
                        east,
                        env.ugv_candidates(g),
                        env.mask(g),
                        grid,
                    ),
                    _ => UgvTarget::Choice(0),
                };
                out.fallbacks[k] = out.fallbacks[k].or(match target {
                    UgvTarget::Choice(_) => None,
                    UgvTarget::Masked(_) => Some(Fallback::Masked),
                    UgvTarget::Toward(_) => Some(Fallback::NotACandidate),
                    UgvTarget::Invalid => Some(Fallback::NotFinite),
                });
                out.ugv.push(target.choice());
            }
        }
        out
    }

    /// Steps `env` with the actions of the stored setpoints and returns them (with the
    /// fallbacks, which are also counted). Returns the environment's `done`.
    pub fn advance(&mut self, env: &mut Env) -> Result<(bool, StepActions), SitlError> {
        let acts = self.actions(env);
        for f in acts.fallbacks.iter().flatten() {
            let c = &mut self.counters;
            match f {
                Fallback::Missing => c.missing += 1,
                Fallback::NotFinite => c.not_finite += 1,
                Fallback::Masked => c.masked += 1,
                Fallback::NotACandidate => c.not_a_candidate += 1,
                Fallback::NotOffboard => c.not_offboard += 1,
            }
        }
        let done = env.step(&acts.uav, &acts.ugv)?;
        let tau = self.sc.tau_move;
        for k in 0..self.num_vehicles {
            let p = position(env, k);
            let q = self.prev[k];
            self.vel[k] = [
                (p[0] - q[0]) / tau,
                (p[1] - q[1]) / tau,
                (p[2] - q[2]) / tau,
            ];
            self.prev[k] = p;
        }
        Ok((done, acts))
    }
}

/// What a UGV position setpoint selects among the current node's candidates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UgvTarget {
    /// Candidate `j`'s node is the target (within [`UGV_TARGET_RADIUS_M`]) and selectable.
    Choice(usize),
    /// Candidate `j`'s node is the target, but the candidate is masked: the UGV stays.
    Masked(usize),
    /// The target is no candidate's node: candidate `j` is the selectable one whose node is
    /// nearest to it (a greedy step along the roads; the lowest index on ties, so "stay" when
    /// no step gets nearer than the current node).
    Toward(usize),
    /// The target has a non-finite coordinate: the UGV stays.
    Invalid,
}

impl UgvTarget {
    /// The candidate index to step with (0, "stay", for masked and invalid targets).
    pub fn choice(self) -> usize {
        match self {
            UgvTarget::Choice(j) | UgvTarget::Toward(j) => j,
            UgvTarget::Masked(_) | UgvTarget::Invalid => 0,
        }
    }
}

/// Maps a UGV position setpoint `(north, east)` to a candidate of the current node: the one
/// whose grid node lies within [`UGV_TARGET_RADIUS_M`] (the agent's contract), else the
/// selectable one nearest to the target. `mask[j]` says whether candidate `j` may be chosen now.
pub fn ugv_choice_from_target(
    north: f32,
    east: f32,
    candidates: &[agsc_core::action::Candidate],
    mask: &[bool],
    grid: &[crate::sim::campus::GridNode],
) -> UgvTarget {
    let (n, e) = (f64::from(north), f64::from(east));
    if !n.is_finite() || !e.is_finite() {
        return UgvTarget::Invalid;
    }
    let [x, y, _] = NedFrame::CAMPUS_CORNER.ned_to_campus(n, e, 0.0);
    let dist = |c: &agsc_core::action::Candidate| {
        grid.get(c.node as usize)
            .map(|node| (node.x - x).hypot(node.y - y))
    };
    let mut exact: Option<(f64, usize)> = None;
    let mut toward: Option<(f64, usize)> = None;
    for (j, c) in candidates.iter().enumerate() {
        let Some(d) = dist(c) else { continue };
        if d <= UGV_TARGET_RADIUS_M && exact.is_none_or(|(bd, _)| d < bd) {
            exact = Some((d, j));
        }
        if mask.get(j).copied().unwrap_or(false) && toward.is_none_or(|(bd, _)| d < bd) {
            toward = Some((d, j));
        }
    }
    match (exact, toward) {
        (Some((_, j)), _) if mask.get(j).copied().unwrap_or(false) => UgvTarget::Choice(j),
        (Some((_, j)), _) => UgvTarget::Masked(j),
        (None, Some((_, j))) => UgvTarget::Toward(j),
        (None, None) => UgvTarget::Toward(0),
    }
}

/// One vehicle's state in a slot, in the units its telemetry reports.
struct Report {
    /// `time_boot_ms` of the slot.
    ms: u32,
    /// Position, local NED (m).
    ned: [f64; 3],
    /// Velocity over the last slot, NED (m/s).
    vel_ned: [f64; 3],
    /// Altitude above the campus (m).
    alt: f64,
    /// Longitude (degrees).
    lon: f64,
    /// Latitude (degrees).
    lat: f64,
    /// Yaw (rad).
    yaw: f32,
    /// Heading in centidegrees, `u16::MAX` before the vehicle has moved.
    hdg: u16,
    /// Energy used (hJ, `BATTERY_STATUS.energy_consumed`).
    used_hj: i32,
    /// Battery remaining (%).
    pct: i8,
}

impl Report {
    fn attitude(&self) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: self.ms,
            roll: 0.0,
            pitch: 0.0,
            yaw: self.yaw,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        })
    }

    fn battery_status(&self) -> MavMessage {
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: -1,
            energy_consumed: self.used_hj,
            temperature: i16::MAX,
            voltages: [u16::MAX; 10],
            current_battery: -1,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: self.pct,
            // No fault known (the crate's default is DEEP_DISCHARGE, bit 0).
            fault_bitmask: MavBatteryFault::empty(),
            ..Default::default()
        })
    }

    fn global_position_int(&self) -> MavMessage {
        let [vn, ve, vd] = self.vel_ned;
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: self.ms,
            lat: scaled_i32(self.lat, 1e7),
            lon: scaled_i32(self.lon, 1e7),
            alt: scaled_i32(self.alt, 1e3),
            relative_alt: scaled_i32(self.alt, 1e3),
            vx: scaled_i16(vn, 100.0),
            vy: scaled_i16(ve, 100.0),
            vz: scaled_i16(vd, 100.0),
            hdg: self.hdg,
        })
    }

    fn local_position_ned(&self) -> MavMessage {
        let [n, e, d] = self.ned;
        let [vn, ve, vd] = self.vel_ned;
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: self.ms,
            x: n as f32,
            y: e as f32,
            z: d as f32,
            vx: vn as f32,
            vy: ve as f32,
            vz: vd as f32,
        })
    }

    /// The simulated vehicle knows its state exactly: its (simulated) sensors, the estimator
    /// and the controllers are present, enabled and healthy; no RC receiver, no terrain, no
    /// geofence.
    fn sys_status(&self) -> MavMessage {
        let s = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
            | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
            | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            onboard_control_sensors_present: s,
            onboard_control_sensors_enabled: s,
            onboard_control_sensors_health: s,
            load: 0,
            voltage_battery: u16::MAX,
            current_battery: -1,
            battery_remaining: self.pct,
            ..Default::default()
        })
    }

    fn gps_raw_int(&self) -> MavMessage {
        let [vn, ve, _] = self.vel_ned;
        let speed = vn.hypot(ve);
        MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
            time_usec: u64::from(self.ms) * 1000,
            lat: scaled_i32(self.lat, 1e7),
            lon: scaled_i32(self.lon, 1e7),
            alt: scaled_i32(self.alt, 1e3),
            // Simulated: exact, reported as a 3D fix with 1 cm accuracy.
            eph: 1,
            epv: 1,
            vel: (speed * 100.0).round().clamp(0.0, 65_534.0) as u16,
            cog: self.hdg,
            fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
            satellites_visible: 12,
            ..Default::default()
        })
    }
}

/// Vehicle `k`'s AUTOPILOT_VERSION: what the server's MAVLink side supports, this crate's
/// version as PX4's `flight_sw_version`.
fn autopilot_version(k: usize) -> MavMessage {
    let c = MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT;
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: c,
        uid: u64::from(SitlWorld::sysid(k)),
        flight_sw_version: sw_version(),
        ..Default::default()
    })
}

/// PX4's `flight_sw_version` layout (major, minor, patch, type = dev) of this crate's version.
fn sw_version() -> u32 {
    let v = |s: &str| s.parse::<u32>().unwrap_or(0) & 0xff;
    (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
}

fn position(env: &Env, k: usize) -> [f64; 3] {
    let nu = env.scenario().num_uav;
    let v = if k < nu {
        env.uavs()[k]
    } else {
        env.ugvs()[k - nu]
    };
    [v.x, v.y, v.z]
}

fn scaled_i32(v: f64, scale: f64) -> i32 {
    let s = (v * scale).round();
    if s.is_nan() {
        0
    } else {
        s.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    }
}

fn scaled_i16(v: f64, scale: f64) -> i16 {
    let s = (v * scale).round();
    if s.is_nan() {
        0
    } else {
        s.clamp(i16::MIN as f64, i16::MAX as f64) as i16
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use agsc_core::{Campus, Profile};
    use core::f64::consts::PI;
    use mavlink::dialects::common::PositionTargetTypemask;

    fn ugv_target_setpoint(node: &crate::sim::campus::GridNode) -> [f32; 2] {
        let [n, e, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(node.x, node.y, 0.0);
        [n as f32, e as f32]
    }

    fn env() -> Env {
        load_env(Campus::Purdue, Profile::Reference, None).unwrap()
    }

    fn header(sysid: u32) -> MavHeader {
        MavHeader {
            system_id: sysid,
            component_id: 191,
            sequence: 0,
        }
    }

    fn setpoint(k: usize, ms: u32, mask: u16, xy: [f32; 2], v: [f32; 2]) -> MavMessage {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: ms,
            x: xy[0],
            y: xy[1],
            vx: v[0],
            vy: v[1],
            type_mask: PositionTargetTypemask::from_bits_retain(mask),
            target_system: SitlWorld::sysid(k),
            target_component: AUTOPILOT_COMPID,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    }

    /// The setpoints an agent sends for `uav` actions and `ugv` candidate choices.
    fn send_actions(w: &mut SitlWorld, env: &Env, uav: &[[f64; 2]], ugv: &[usize]) {
        let lim = UavLimits::of(env.scenario());
        let ms = w.slot_ms(env);
        for (u, a) in uav.iter().enumerate() {
            let v = match contract::uav_velocity_setpoint(&lim, *a) {
                Setpoint::Velocity { north, east } => [north, east],
                Setpoint::Position { .. } => unreachable!(),
            };
            let m = setpoint(u, ms, TYPE_MASK_VELOCITY, [0.0; 2], v);
            let h = w.handle(env, &header(1 + u as u32), &m, 0, &mut Vec::new());
            assert_eq!(
                h,
                Handled::Setpoint {
                    vehicle: u,
                    current: true
                }
            );
        }
        let nu = uav.len();
        for (g, &j) in ugv.iter().enumerate() {
            let node = env.campus().grid[env.ugv_candidates(g)[j].node as usize];
            let xy = ugv_target_setpoint(&node);
            let m = setpoint(nu + g, ms, TYPE_MASK_POSITION, xy, [0.0; 2]);
            w.handle(env, &header((1 + nu + g) as u32), &m, 0, &mut Vec::new());
        }
    }

    #[test]
    fn setpoints_give_back_the_actions() {
        let mut env = env();
        let mut w = SitlWorld::new(&env, Advance::Lockstep).unwrap();
        for t in 0..20 {
            let uav = [
                [(0.13 * t as f64) % 1.0, 0.3 + 0.05 * t as f64 % 0.7],
                [(0.5 + 0.21 * t as f64) % 1.0, 0.9],
            ];
            // The first valid candidate after index t % K, for each UGV.
            let ugv: Vec<usize> = (0..2)
                .map(|g| {
                    let m = env.mask(g);
                    (0..m.len())
                        .map(|i| (i + t + g) % m.len())
                        .find(|&i| m[i])
                        .unwrap()
                })
                .collect();
            assert!(!w.all_current(&env));
            send_actions(&mut w, &env, &uav, &ugv);
            assert!(w.all_current(&env));
            let acts = w.actions(&env);
            assert_eq!(acts.ugv, ugv, "slot {t}");
            assert_eq!(acts.fallbacks, vec![None; 4]);
            for (a, b) in uav.iter().zip(&acts.uav) {
                let d0 = (a[0] - b[0]).abs();
                assert!(
                    d0.min(1.0 - d0) < 1e-6 && (a[1] - b[1]).abs() < 1e-6,
                    "{a:?} {b:?}"
                );
            }
            w.advance(&mut env).unwrap();
        }
        assert_eq!(w.counters().missing, 0);
        assert_eq!(w.counters().setpoints, 80);
    }

    #[test]
    fn missing_wrong_and_stale_setpoints_hover_or_stay() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Lockstep).unwrap();
        // Nothing received: everybody hovers / stays.
        let acts = w.actions(&env);
        assert_eq!(acts.uav, vec![[0.0, 0.0]; 2]);
        assert_eq!(acts.ugv, vec![0, 0]);
        assert_eq!(acts.fallbacks, vec![Some(Fallback::Missing); 4]);
        // Wrong target system, wrong component, wrong mask for the kind, wrong frame.
        let m = setpoint(10, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        assert!(matches!(
            w.handle(&env, &header(255), &m, 0, &mut Vec::new()),
            Handled::WrongTarget { system: 11, .. }
        ));
        let mut m = setpoint(0, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
            d.target_component = 7;
        }
        assert!(matches!(
            w.handle(&env, &header(255), &m, 0, &mut Vec::new()),
            Handled::WrongTarget { component: 7, .. }
        ));
        // Acceleration only: nothing the simulator can fly.
        let m = setpoint(0, 0, 0x0C3F, [0.0; 2], [1.0, 1.0]);
        assert!(matches!(
            w.handle(&env, &header(1), &m, 0, &mut Vec::new()),
            Handled::WrongKind { vehicle: 0, .. }
        ));
        let m = setpoint(2, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        assert!(matches!(
            w.handle(&env, &header(3), &m, 0, &mut Vec::new()),
            Handled::WrongKind { vehicle: 2, .. }
        ));
        let mut m = setpoint(0, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
            d.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        }
        assert!(matches!(
            w.handle(&env, &header(1), &m, 0, &mut Vec::new()),
            Handled::WrongKind { .. }
        ));
        // Stamped for another slot: stored, but lockstep does not count it.
        let m = setpoint(0, 10_000, TYPE_MASK_VELOCITY, [0.0; 2], [-10.0, 0.0]);
        assert_eq!(
            w.handle(&env, &header(1), &m, 0, &mut Vec::new()),
            Handled::Setpoint {
                vehicle: 0,
                current: false
            }
        );
        assert_eq!(w.actions(&env).fallbacks[0], Some(Fallback::Missing));
        let c = w.counters();
        assert_eq!((c.wrong_target, c.wrong_kind, c.stale), (2, 3, 1));
        // NaN velocity: hover; a UGV target off the grid: a greedy step towards it.
        let m = setpoint(1, 0, TYPE_MASK_VELOCITY, [0.0; 2], [f32::NAN, 1.0]);
        w.handle(&env, &header(2), &m, 0, &mut Vec::new());
        let m = setpoint(2, 0, TYPE_MASK_POSITION, [-1.0e4, 5.0], [0.0; 2]);
        w.handle(&env, &header(3), &m, 0, &mut Vec::new());
        let acts = w.actions(&env);
        assert_eq!(acts.uav[1], [0.0, 0.0]);
        assert_eq!(acts.fallbacks[1], Some(Fallback::NotFinite));
        assert!(env.mask(0)[acts.ugv[0]]);
        assert_eq!(acts.fallbacks[2], Some(Fallback::NotACandidate));
        // Other messages are ignored.
        let hb = w.heartbeats().remove(0).1;
        assert_eq!(
            w.handle(&env, &header(1), &hb, 0, &mut Vec::new()),
            Handled::Heartbeat {
                sysid: 1,
                compid: 191
            }
        );
        let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA::default());
        assert_eq!(
            w.handle(&env, &header(1), &st, 0, &mut Vec::new()),
            Handled::Ignored
        );
    }

    /// Issue 9 item 1: a setpoint stamped for another slot that arrives after the vehicle's
    /// valid one for this slot (a late duplicate of the previous slot's) is ignored; before the
    /// fix it replaced the valid one and the vehicle counted as missing.
    #[test]
    fn late_stale_setpoint_does_not_replace_the_current_one() {
        let mut env = env();
        let mut w = SitlWorld::new(&env, Advance::Lockstep).unwrap();
        // Slot 0 → 1 with everybody's valid setpoints.
        send_actions(&mut w, &env, &[[0.25, 1.0], [0.75, 1.0]], &[0, 0]);
        w.advance(&mut env).unwrap();
        let ms = w.slot_ms(&env);
        assert_eq!(ms, 10_000);
        send_actions(&mut w, &env, &[[0.25, 1.0], [0.75, 0.5]], &[0, 0]);
        assert!(w.all_current(&env));
        // Late duplicates of slot 0's setpoint for uav1 and ugv1.
        let m = setpoint(0, 0, TYPE_MASK_VELOCITY, [0.0; 2], [-20.0, 0.0]);
        assert_eq!(
            w.handle(&env, &header(1), &m, 0, &mut Vec::new()),
            Handled::Setpoint {
                vehicle: 0,
                current: false
            }
        );
        let m = setpoint(2, 0, TYPE_MASK_POSITION, [0.0, 0.0], [0.0; 2]);
        w.handle(&env, &header(3), &m, 0, &mut Vec::new());
        assert!(w.all_current(&env), "{:?}", w.missing_current(&env));
        let acts = w.actions(&env);
        assert_eq!(acts.fallbacks, vec![None; 4]);
        assert!((acts.uav[0][0] - 0.25).abs() < 1e-6 && (acts.uav[0][1] - 1.0).abs() < 1e-6);
        assert_eq!(w.counters().stale, 2);
    }

    /// Issue 9 item 11: BATTERY_STATUS reports no fault (the crate's default bitmask is
    /// `MAV_BATTERY_FAULT_DEEP_DISCHARGE`).
    #[test]
    fn battery_status_reports_no_fault() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        for burst in [w.burst(&env), w.telemetry(&env)] {
            let bats: Vec<_> = burst
                .iter()
                .filter_map(|(_, m)| match m {
                    MavMessage::BATTERY_STATUS(b) => Some(b.clone()),
                    _ => None,
                })
                .collect();
            assert_eq!(bats.len(), 4);
            for b in bats {
                assert!(b.fault_bitmask.is_empty(), "{:?}", b.fault_bitmask);
            }
        }
    }

    /// Issue 9 item 13: between bursts the vehicles' attitude, battery and position of the
    /// current slot (no SYSTEM_TIME, which would end a slot).
    #[test]
    fn telemetry_between_bursts_is_the_slot_state_without_a_slot_end() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let burst = w.burst(&env);
        let tel = w.telemetry(&env);
        let ids: Vec<(u32, u32)> = tel
            .iter()
            .map(|(h, m)| (h.system_id, mavlink::Message::message_id(m)))
            .collect();
        let want: Vec<(u32, u32)> = (1..=4).flat_map(|s| [(s, 30), (s, 147), (s, 32)]).collect();
        assert_eq!(ids, want);
        for (_, m) in &tel {
            let same = burst.iter().any(|(_, b)| {
                mavlink::Message::message_id(b) == mavlink::Message::message_id(m) && b == m
            });
            assert!(same, "{m:?} is not the burst's");
        }
    }

    #[test]
    fn mission_names_the_campus_and_scenario() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let (h, m) = w.mission(&env);
        assert_eq!(h.system_id, u32::from(TASK_SERVER_SYSID));
        let MavMessage::DEBUG_FLOAT_ARRAY(d) = m else {
            panic!("{m:?}")
        };
        assert_eq!(d.name.to_str().unwrap(), MISSION_ARRAY_NAME);
        let sc = env.scenario();
        assert_eq!(
            &d.data[..9],
            &[
                1.0,
                1.0,
                0.0,
                2.0,
                2.0,
                100.0,
                sc.num_slots as f32,
                sc.max_x as f32,
                sc.max_y as f32
            ]
        );
        assert!(d.data[9..].iter().all(|v| v.is_nan()));
    }

    #[test]
    fn masked_ugv_target_stays() {
        let mut env = env();
        // On purdue, driving to the farthest valid candidate twice ends in a sink node, whose
        // candidates other than "stay" are all masked.
        for _ in 0..2 {
            let hi = |m: &[bool]| (0..m.len()).rev().find(|&i| m[i]).unwrap();
            let ugv = [hi(env.mask(0)), hi(env.mask(1))];
            env.step(&[[0.0, 0.0]; 2], &ugv).unwrap();
        }
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let j = env.mask(0).iter().position(|&m| !m).expect("a sink node");
        let node = env.campus().grid[env.ugv_candidates(0)[j].node as usize];
        let xy = ugv_target_setpoint(&node);
        let m = setpoint(2, 0, TYPE_MASK_POSITION, xy, [0.0; 2]);
        w.handle(&env, &header(3), &m, 0, &mut Vec::new());
        offboard(&mut w, &env, 2);
        let acts = w.actions(&env);
        assert_eq!(acts.ugv[0], 0);
        assert_eq!(acts.fallbacks[2], Some(Fallback::Masked));
        w.advance(&mut env).unwrap();
        assert_eq!(w.counters().masked, 1);
    }

    #[test]
    fn clock_mode_uses_the_latest_setpoint_whatever_its_stamp() {
        let mut env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let m = setpoint(0, 4242, TYPE_MASK_VELOCITY, [0.0; 2], [10.0, 0.0]);
        w.handle(&env, &header(1), &m, 0, &mut Vec::new());
        // Not armed in OFFBOARD yet: the setpoint is held, not flown.
        assert_eq!(w.actions(&env).fallbacks[0], Some(Fallback::NotOffboard));
        offboard(&mut w, &env, 0);
        let acts = w.actions(&env);
        assert_eq!(acts.uav[0], [0.5, 0.5]);
        assert_eq!(acts.fallbacks[0], None);
        // Still used after a step.
        w.advance(&mut env).unwrap();
        assert_eq!(w.actions(&env).uav[0], [0.5, 0.5]);
        assert_eq!(w.counters().stale, 0);
    }

    fn find(burst: &[Outgoing], sysid: u32, id: u32) -> Vec<&MavMessage> {
        burst
            .iter()
            .filter(|(h, m)| h.system_id == sysid && mavlink::Message::message_id(m) == id)
            .map(|(_, m)| m)
            .collect()
    }

    #[test]
    fn burst_follows_the_contract() {
        let mut env = env();
        let mut w = SitlWorld::new(&env, Advance::Lockstep).unwrap();
        let sc = *env.scenario();
        // Slot 0 → 1: uav1 flies north-ish at 15 m/s (a = (0.45, 0.75)), uav2 hovers, ugv1
        // drives to candidate 1, ugv2 stays.
        let j1 = (1..sc.ugv_actions).find(|&j| env.mask(0)[j]).unwrap();
        send_actions(&mut w, &env, &[[0.45, 0.75], [0.3, 0.0]], &[j1, 0]);
        let before = env.uavs()[0];
        w.advance(&mut env).unwrap();
        let burst = w.burst(&env);
        assert_eq!(env.t(), 1);

        // Order: PoI chunks, 4 messages per vehicle, SYSTEM_TIME last.
        let chunks = sc.num_poi.div_ceil(POI_CHUNK);
        assert_eq!(burst.len(), chunks + 4 * 4 + 1);
        let ids: Vec<u32> = burst
            .iter()
            .map(|(_, m)| mavlink::Message::message_id(m))
            .collect();
        assert!(ids[..chunks].iter().all(|&i| i == 350));
        for k in 0..4 {
            assert_eq!(&ids[chunks + 4 * k..chunks + 4 * k + 4], &[30, 147, 33, 32]);
            assert!(burst[chunks + 4 * k..chunks + 4 * k + 4]
                .iter()
                .all(|(h, _)| h.system_id == 1 + k as u32 && h.component_id == 1));
        }
        let (h, last) = burst.last().unwrap();
        assert_eq!(h.system_id, 250);
        let MavMessage::SYSTEM_TIME(st) = last else {
            panic!("{last:?}")
        };
        assert_eq!(st.time_boot_ms, 10_000);

        // POI_DATA: D_i/D0, NaN past the last PoI.
        for (c, m) in find(&burst, 250, 350).into_iter().enumerate() {
            let MavMessage::DEBUG_FLOAT_ARRAY(d) = m else {
                panic!()
            };
            assert_eq!(d.array_id as usize, c);
            assert_eq!(d.name.to_str().unwrap(), "POI_DATA");
            assert_eq!(d.time_usec, 10_000_000);
            for (j, &x) in d.data.iter().enumerate() {
                let i = POI_CHUNK * c + j;
                if i < sc.num_poi {
                    assert_eq!(x, (env.pois()[i].data / sc.poi_data0) as f32);
                } else {
                    assert!(x.is_nan());
                }
            }
        }
        // Some PoI lost data in the first slot (the value is not trivially 1).
        assert!(env.pois().iter().any(|p| p.data < sc.poi_data0));

        // uav1: position, velocity and yaw.
        let u = env.uavs()[0];
        let MavMessage::LOCAL_POSITION_NED(p) = find(&burst, 1, 32)[0] else {
            panic!()
        };
        assert_eq!([p.x, p.y, p.z], [-u.x as f32, u.y as f32, -50.0]);
        let (vx, vy) = ((u.x - before.x) / 10.0, (u.y - before.y) / 10.0);
        assert!((p.vx as f64 + vx).abs() < 1e-5 && (p.vy as f64 - vy).abs() < 1e-5);
        assert!((f64::from(p.vx).hypot(f64::from(p.vy)) - 15.0).abs() < 1e-4);
        let MavMessage::ATTITUDE(att) = find(&burst, 1, 30)[0] else {
            panic!()
        };
        // Campus angle θ = 0.45·2π → NED yaw π − θ.
        assert!(
            (f64::from(att.yaw) - (PI - 0.9 * PI)).abs() < 1e-6,
            "{}",
            att.yaw
        );
        assert!((contract::heading_from_yaw(att.yaw) - u.heading).abs() < 1e-6);
        // uav2 hovered: yaw π, zero velocity, heading unknown in GLOBAL_POSITION_INT.
        let MavMessage::ATTITUDE(att2) = find(&burst, 2, 30)[0] else {
            panic!()
        };
        assert_eq!(att2.yaw, PI as f32);
        let MavMessage::GLOBAL_POSITION_INT(g2) = find(&burst, 2, 33)[0] else {
            panic!()
        };
        assert_eq!((g2.vx, g2.vy, g2.hdg), (0, 0, u16::MAX));
        assert_eq!(g2.relative_alt, 50_000);

        // GLOBAL_POSITION_INT of uav1 is the same point in WGS-84.
        let MavMessage::GLOBAL_POSITION_INT(g) = find(&burst, 1, 33)[0] else {
            panic!()
        };
        let (lon, lat) = sc.frame.xy_to_lonlat(u.x, u.y);
        assert!((f64::from(g.lat) * 1e-7 - lat).abs() < 1e-7);
        assert!((f64::from(g.lon) * 1e-7 - lon).abs() < 1e-7);

        // BATTERY_STATUS: E = E0 − 100·energy_consumed to within 50 J.
        for k in 0..4 {
            let MavMessage::BATTERY_STATUS(b) = find(&burst, 1 + k as u32, 147)[0] else {
                panic!()
            };
            let (state, e0) = if k < 2 {
                (env.uavs()[k], sc.uav_energy0)
            } else {
                (env.ugvs()[k - 2], sc.ugv_energy0)
            };
            let e = contract::energy_from_consumed(b.energy_consumed, e0);
            assert!(
                (e - state.energy).abs() <= 50.0,
                "{k}: {e} {}",
                state.energy
            );
            assert!(b.energy_consumed > 0);
            assert!((0..=100).contains(&b.battery_remaining));
        }

        // ugv1 is on its new node, at z = 0.
        let node = env.campus().grid[env.ugv_node(0)];
        let MavMessage::LOCAL_POSITION_NED(p) = find(&burst, 3, 32)[0] else {
            panic!()
        };
        assert_eq!([p.x, p.y, p.z], [-node.x as f32, node.y as f32, 0.0]);

        // Every message of the slot carries its time.
        for m in [att, att2] {
            assert_eq!(m.time_boot_ms, 10_000);
        }
    }

    #[test]
    fn headers_count_per_system_and_heartbeats_name_the_kind() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let a = w.burst(&env);
        let b = w.burst(&env);
        // Sysid 1 sent 4 messages in the first burst: the second starts at sequence 4.
        let seq = |burst: &[Outgoing], s: u32| {
            burst
                .iter()
                .find(|(h, _)| h.system_id == s)
                .map(|(h, _)| h.sequence)
        };
        assert_eq!(seq(&a, 1), Some(0));
        assert_eq!(seq(&b, 1), Some(4));
        let hb = w.heartbeats();
        assert_eq!(hb.len(), 5);
        // The task server: not an autopilot, not the autopilot component.
        let (h, m) = &hb[4];
        assert_eq!(
            (h.system_id, h.component_id),
            (u32::from(TASK_SERVER_SYSID), TASK_SERVER_COMPID)
        );
        assert!(
            matches!(m, MavMessage::HEARTBEAT(d) if d.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID)
        );
        for (k, (h, m)) in hb.iter().take(4).enumerate() {
            let MavMessage::HEARTBEAT(d) = m else {
                panic!()
            };
            assert_eq!(h.system_id, 1 + k as u32);
            let want = if k < 2 {
                MavType::MAV_TYPE_QUADROTOR
            } else {
                MavType::MAV_TYPE_GROUND_ROVER
            };
            assert_eq!(d.mavtype, want);
            assert_eq!(d.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
            assert_eq!(d.custom_mode, contract::Px4Mode::Hold.custom_mode());
            assert!(!d
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        }
    }

    /// Arms vehicle `k` and switches it to OFFBOARD as an SDK does (after a setpoint), checking
    /// both COMMAND_ACKs.
    fn offboard(w: &mut SitlWorld, env: &Env, k: usize) {
        use mavlink::dialects::common::{MavResult, COMMAND_LONG_DATA};
        for (command, p1, p2) in [
            (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 6.0),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
        ] {
            let c = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p1,
                param2: p2,
                command,
                target_system: SitlWorld::sysid(k),
                target_component: 1,
                ..Default::default()
            });
            let mut replies = Vec::new();
            w.handle(env, &header(255), &c, 0, &mut replies);
            assert!(
                matches!(&replies[..], [(h, MavMessage::COMMAND_ACK(a))]
                    if a.result == MavResult::MAV_RESULT_ACCEPTED && a.command == command
                        && h.system_id == u32::from(SitlWorld::sysid(k))),
                "{replies:?}"
            );
        }
        assert!(w.autopilot(k).unwrap().offboard_active());
    }

    #[test]
    fn px4_setpoint_masks_frames_and_global_targets_fly() {
        let env = env();
        let mut w = SitlWorld::new(&env, Advance::Clock).unwrap();
        let u = env.uavs()[0];
        let [n0, e0, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(u.x, u.y, u.z);
        // MAVSDK's set_velocity_ned mask (velocity + yaw): 10 m/s north.
        let m = setpoint(
            0,
            7,
            contract::TYPE_MASK_VELOCITY_YAW,
            [0.0; 2],
            [10.0, 0.0],
        );
        w.handle(&env, &header(255), &m, 0, &mut Vec::new());
        offboard(&mut w, &env, 0);
        assert_eq!(w.actions(&env).uav[0], [0.5, 0.5]);
        // MAVSDK's set_position_ned mask: 50 m north of the UAV is reached in the slot (5 m/s).
        let m = setpoint(
            0,
            7,
            contract::TYPE_MASK_POSITION_YAW,
            [(n0 + 50.0) as f32, e0 as f32],
            [0.0; 2],
        );
        w.handle(&env, &header(255), &m, 0, &mut Vec::new());
        let a = w.actions(&env).uav[0];
        assert!(
            (a[0] - 0.5).abs() < 1e-6 && (a[1] - 0.25).abs() < 1e-6,
            "{a:?}"
        );
        // The same target as a global position.
        let (lon, lat) = env.scenario().frame.xy_to_lonlat(u.x - 50.0, u.y);
        let g = MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA {
            lat_int: (lat * 1e7).round() as i32,
            lon_int: (lon * 1e7).round() as i32,
            type_mask: mavlink::dialects::common::PositionTargetTypemask::from_bits_retain(
                contract::TYPE_MASK_POSITION_YAW,
            ),
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            ..Default::default()
        });
        w.handle(&env, &header(255), &g, 0, &mut Vec::new());
        let b = w.actions(&env).uav[0];
        assert!(
            (b[0] - 0.5).abs() < 1e-4 && (b[1] - 0.25).abs() < 1e-3,
            "{b:?}"
        );
        // A UGV does not take velocities.
        let m = setpoint(2, 7, contract::TYPE_MASK_VELOCITY_YAW, [0.0; 2], [1.0, 0.0]);
        assert!(matches!(
            w.handle(&env, &header(255), &m, 0, &mut Vec::new()),
            Handled::WrongKind { vehicle: 2, .. }
        ));
    }

    #[test]
    fn a_ugv_position_that_is_no_candidate_steps_towards_it() {
        let env = env();
        let cands = env.ugv_candidates(0);
        let grid = &env.campus().grid;
        // Far beyond the selectable candidate nearest to some far point: the step goes there.
        let far = grid[cands[cands.len() - 1].node as usize];
        let here = grid[cands[0].node as usize];
        let goal = (
            far.x + 3.0 * (far.x - here.x),
            far.y + 3.0 * (far.y - here.y),
        );
        let [n, e, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(goal.0, goal.1, 0.0);
        let t = ugv_choice_from_target(n as f32, e as f32, cands, env.mask(0), grid);
        let UgvTarget::Toward(j) = t else {
            panic!("{t:?}")
        };
        assert!(env.mask(0)[j]);
        let d = |c: usize| {
            let p = grid[cands[c].node as usize];
            (p.x - goal.0).hypot(p.y - goal.1)
        };
        for c in 0..cands.len() {
            if env.mask(0)[c] {
                assert!(d(j) <= d(c));
            }
        }
    }
}
