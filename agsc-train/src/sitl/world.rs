//! The MAVLink side of the simulator without any I/O: environment state → the messages of a slot
//! burst, incoming messages → stored setpoints → environment actions.
//!
//! [`SitlWorld`] owns no sockets and no clocks; the server ([`super::server`]) feeds it messages
//! and decides when to advance. Everything here is deterministic and unit-tested.

use std::sync::Arc;

use agsc_core::action::UavLimits;
use agsc_core::frame::NedFrame;
use agsc_core::Scenario;
use mavlink::dialects::common::{
    MavAutopilot, MavBatteryFault, MavBatteryFunction, MavBatteryType, MavFrame, MavMessage,
    MavModeFlag, MavState, MavType, ATTITUDE_DATA, BATTERY_STATUS_DATA, DEBUG_FLOAT_ARRAY_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, SYSTEM_TIME_DATA,
};
use mavlink::MavHeader;

use super::convert::{self, UgvTarget};
use super::SitlError;
use crate::sim::{CampusData, Env};

/// System id of the task server (PoI state, slot clock).
pub const TASK_SERVER_SYSID: u8 = 250;
/// Component id of every system the server speaks for (`MAV_COMP_ID_AUTOPILOT1`).
pub const AUTOPILOT_COMPID: u8 = 1;
/// `type_mask` of a velocity-only setpoint (UAV).
pub const TYPE_MASK_VELOCITY: u16 = 3527;
/// `type_mask` of a position-only setpoint (UGV).
pub const TYPE_MASK_POSITION: u16 = 3576;
/// PoI values per `DEBUG_FLOAT_ARRAY` chunk.
pub const POI_CHUNK: usize = 58;
/// `DEBUG_FLOAT_ARRAY.name` of the PoI chunks.
pub const POI_ARRAY_NAME: &str = "POI_DATA";
/// The most vehicles the sysid scheme allows (`1 + k` must stay below the task server's 250).
pub const MAX_VEHICLES: usize = TASK_SERVER_SYSID as usize - 1;

/// `DEBUG_FLOAT_ARRAY.name` of the task server's mission announcement.
pub const MISSION_ARRAY_NAME: &str = "MISSION";

/// The mission fields the task server announces (`docs/mavlink.md`, "Mission"): format 1,
/// campus code (purdue 1, ncsu 2), profile code (reference 0, paper 1), U, G, I, T, and the
/// area `max_x`, `max_y` in metres.
pub fn mission_fields(sc: &Scenario) -> [f32; 9] {
    let campus = match sc.campus {
        agsc_core::Campus::Purdue => 1.0,
        agsc_core::Campus::Ncsu => 2.0,
    };
    let profile = match sc.profile {
        agsc_core::Profile::Reference => 0.0,
        agsc_core::Profile::Paper => 1.0,
    };
    [
        1.0,
        campus,
        profile,
        sc.num_uav as f32,
        sc.num_ugv as f32,
        sc.num_poi as f32,
        sc.num_slots as f32,
        sc.max_x as f32,
        sc.max_y as f32,
    ]
}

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

/// The last setpoint a vehicle received.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    /// UAV velocity `(north, east)`, m/s.
    Velocity {
        /// North, m/s.
        north: f32,
        /// East, m/s.
        east: f32,
    },
    /// UGV position `(north, east)`, m.
    Position {
        /// North, m.
        north: f32,
        /// East, m.
        east: f32,
    },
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
    /// The UGV target is not near any candidate node: stay.
    NotACandidate,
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
    /// UGV-slots whose target was no candidate's node (stay).
    pub not_a_candidate: u64,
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

    /// Forgets setpoints and velocities; call after `env.reset`.
    pub fn begin_episode(&mut self, env: &Env) {
        for k in 0..self.num_vehicles {
            self.prev[k] = position(env, k);
        }
        self.vel.fill([0.0; 3]);
        self.setpoints.fill(None);
    }

    /// `time_boot_ms` of the environment's current slot.
    pub fn slot_ms(&self, env: &Env) -> u32 {
        convert::slot_time_ms(env.t(), self.sc.tau_move)
    }

    fn header(&mut self, k: usize) -> MavHeader {
        // Index num_vehicles is the task server.
        let (sysid, i) = if k >= self.num_vehicles {
            (TASK_SERVER_SYSID, self.num_vehicles)
        } else {
            (Self::sysid(k), k)
        };
        let sequence = self.seq[i];
        self.seq[i] = sequence.wrapping_add(1);
        MavHeader {
            system_id: u32::from(sysid),
            component_id: AUTOPILOT_COMPID,
            sequence,
        }
    }

    /// One HEARTBEAT per vehicle.
    pub fn heartbeats(&mut self) -> Vec<Outgoing> {
        (0..self.num_vehicles)
            .map(|k| {
                let mavtype = if self.is_uav(k) {
                    MavType::MAV_TYPE_QUADROTOR
                } else {
                    MavType::MAV_TYPE_GROUND_ROVER
                };
                let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
                    base_mode: MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                        | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                    system_status: MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                });
                (self.header(k), msg)
            })
            .collect()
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
        self.vehicle_telemetry(env, ms, true, &mut out);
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
        let ms = self.slot_ms(env);
        let mut out = Vec::with_capacity(3 * self.num_vehicles);
        self.vehicle_telemetry(env, ms, false, &mut out);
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

    fn vehicle_telemetry(&mut self, env: &Env, ms: u32, global: bool, out: &mut Vec<Outgoing>) {
        let frame = self.sc.frame;
        for k in 0..self.num_vehicles {
            let (state, e0) = if self.is_uav(k) {
                (env.uavs()[k], self.sc.uav_energy0)
            } else {
                (env.ugvs()[k - self.num_uav], self.sc.ugv_energy0)
            };
            let [n, e, d] = NedFrame::CAMPUS_CORNER.campus_to_ned(state.x, state.y, state.z);
            let [vx, vy, vz] = self.vel[k];
            let [vn, ve] = NedFrame::velocity_to_ned(vx, vy);
            let vd = -vz;
            let moved = state.heading > 0.0 || vx != 0.0 || vy != 0.0;
            let yaw = convert::yaw_from_stored_heading(state.heading);
            let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                roll: 0.0,
                pitch: 0.0,
                yaw,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            });
            let (used_hj, pct) = convert::battery_fields(state.energy, e0);
            let bat = MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                current_consumed: -1,
                energy_consumed: used_hj,
                temperature: i16::MAX,
                voltages: [u16::MAX; 10],
                current_battery: -1,
                id: 0,
                battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                battery_remaining: pct,
                // No fault known (the crate's default is DEEP_DISCHARGE, bit 0).
                fault_bitmask: MavBatteryFault::empty(),
                ..Default::default()
            });
            let (lon, lat) = frame.xy_to_lonlat(state.x, state.y);
            let hdg = if moved {
                let deg = f64::from(yaw).to_degrees().rem_euclid(360.0);
                ((deg * 100.0).round() as u32 % 36_000) as u16
            } else {
                u16::MAX
            };
            let gpi = MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: ms,
                lat: scaled_i32(lat, 1e7),
                lon: scaled_i32(lon, 1e7),
                alt: scaled_i32(state.z, 1e3),
                relative_alt: scaled_i32(state.z, 1e3),
                vx: scaled_i16(vn, 100.0),
                vy: scaled_i16(ve, 100.0),
                vz: scaled_i16(vd, 100.0),
                hdg,
            });
            let lpn = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: n as f32,
                y: e as f32,
                z: d as f32,
                vx: vn as f32,
                vy: ve as f32,
                vz: vd as f32,
            });
            if global {
                for msg in [att, bat, gpi, lpn] {
                    out.push((self.header(k), msg));
                }
            } else {
                for msg in [att, bat, lpn] {
                    out.push((self.header(k), msg));
                }
            }
        }
    }

    /// Takes one incoming message: stores a valid setpoint (the latest per vehicle, with its
    /// stamp), reports heartbeats, ignores everything else.
    pub fn handle(&mut self, env: &Env, header: &MavHeader, msg: &MavMessage) -> Handled {
        match msg {
            MavMessage::HEARTBEAT(_) => Handled::Heartbeat {
                sysid: header.system_id,
                compid: header.component_id,
            },
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => self.handle_setpoint(env, sp),
            _ => Handled::Ignored,
        }
    }

    fn handle_setpoint(&mut self, env: &Env, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Handled {
        let sys = sp.target_system as usize;
        let comp_ok = sp.target_component == AUTOPILOT_COMPID || sp.target_component == 0;
        if sys == 0 || sys > self.num_vehicles || !comp_ok {
            self.counters.wrong_target += 1;
            return Handled::WrongTarget {
                system: sp.target_system,
                component: sp.target_component,
            };
        }
        let k = sys - 1;
        let mask = sp.type_mask.bits();
        let frame_ok = sp.coordinate_frame == MavFrame::MAV_FRAME_LOCAL_NED;
        let setpoint = match (self.is_uav(k), mask) {
            (true, TYPE_MASK_VELOCITY) if frame_ok => Setpoint::Velocity {
                north: sp.vx,
                east: sp.vy,
            },
            (false, TYPE_MASK_POSITION) if frame_ok => Setpoint::Position {
                north: sp.x,
                east: sp.y,
            },
            _ => {
                self.counters.wrong_kind += 1;
                return Handled::WrongKind {
                    vehicle: k,
                    type_mask: mask,
                };
            }
        };
        let current = sp.time_boot_ms == self.slot_ms(env);
        if self.mode == Advance::Lockstep && !current {
            // Ignored: in lockstep only the current slot's setpoint counts, and a late
            // duplicate of an earlier slot's must not replace the one that already arrived.
            self.counters.stale += 1;
            return Handled::Setpoint {
                vehicle: k,
                current,
            };
        }
        self.setpoints[k] = Some(Stored {
            setpoint,
            stamp_ms: sp.time_boot_ms,
        });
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
            let sp = self.usable(env, k);
            if self.is_uav(k) {
                let a = match sp {
                    Some(Setpoint::Velocity { north, east }) => {
                        let a =
                            convert::uav_action_from_velocity(north, east, self.limits.speed_max);
                        if a.is_none() {
                            out.fallbacks[k] = Some(Fallback::NotFinite);
                        }
                        a
                    }
                    _ => {
                        out.fallbacks[k] = Some(Fallback::Missing);
                        None
                    }
                };
                out.uav.push(a.unwrap_or([0.0, 0.0]));
            } else {
                let g = k - self.num_uav;
                let target = match sp {
                    Some(Setpoint::Position { north, east }) => convert::ugv_choice_from_target(
                        north,
                        east,
                        env.ugv_candidates(g),
                        env.mask(g),
                        grid,
                    ),
                    _ => {
                        out.fallbacks[k] = Some(Fallback::Missing);
                        UgvTarget::Choice(0)
                    }
                };
                out.fallbacks[k] = out.fallbacks[k].or(match target {
                    UgvTarget::Choice(_) => None,
                    UgvTarget::Masked(_) => Some(Fallback::Masked),
                    UgvTarget::NotACandidate => Some(Fallback::NotACandidate),
                    UgvTarget::Invalid => Some(Fallback::NotFinite),
                });
                out.ugv.push(target.choice_or_stay());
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
            let v = convert::uav_velocity_setpoint(&lim, *a);
            let m = setpoint(u, ms, TYPE_MASK_VELOCITY, [0.0; 2], v);
            let h = w.handle(env, &header(1 + u as u32), &m);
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
            let xy = convert::ugv_target_setpoint(&node);
            let m = setpoint(nu + g, ms, TYPE_MASK_POSITION, xy, [0.0; 2]);
            w.handle(env, &header((1 + nu + g) as u32), &m);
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
            w.handle(&env, &header(255), &m),
            Handled::WrongTarget { system: 11, .. }
        ));
        let mut m = setpoint(0, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
            d.target_component = 7;
        }
        assert!(matches!(
            w.handle(&env, &header(255), &m),
            Handled::WrongTarget { component: 7, .. }
        ));
        let m = setpoint(0, 0, TYPE_MASK_POSITION, [0.0; 2], [1.0, 1.0]);
        assert!(matches!(
            w.handle(&env, &header(1), &m),
            Handled::WrongKind { vehicle: 0, .. }
        ));
        let m = setpoint(2, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        assert!(matches!(
            w.handle(&env, &header(3), &m),
            Handled::WrongKind { vehicle: 2, .. }
        ));
        let mut m = setpoint(0, 0, TYPE_MASK_VELOCITY, [0.0; 2], [1.0, 1.0]);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
            d.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        }
        assert!(matches!(
            w.handle(&env, &header(1), &m),
            Handled::WrongKind { .. }
        ));
        // Stamped for another slot: stored, but lockstep does not count it.
        let m = setpoint(0, 10_000, TYPE_MASK_VELOCITY, [0.0; 2], [-10.0, 0.0]);
        assert_eq!(
            w.handle(&env, &header(1), &m),
            Handled::Setpoint {
                vehicle: 0,
                current: false
            }
        );
        assert_eq!(w.actions(&env).fallbacks[0], Some(Fallback::Missing));
        let c = w.counters();
        assert_eq!((c.wrong_target, c.wrong_kind, c.stale), (2, 3, 1));
        // NaN velocity: hover; a UGV target off the grid: stay.
        let m = setpoint(1, 0, TYPE_MASK_VELOCITY, [0.0; 2], [f32::NAN, 1.0]);
        w.handle(&env, &header(2), &m);
        let m = setpoint(2, 0, TYPE_MASK_POSITION, [-1.0e4, 5.0], [0.0; 2]);
        w.handle(&env, &header(3), &m);
        let acts = w.actions(&env);
        assert_eq!(acts.uav[1], [0.0, 0.0]);
        assert_eq!(acts.fallbacks[1], Some(Fallback::NotFinite));
        assert_eq!(acts.ugv[0], 0);
        assert_eq!(acts.fallbacks[2], Some(Fallback::NotACandidate));
        // Other messages are ignored.
        let hb = w.heartbeats().remove(0).1;
        assert_eq!(
            w.handle(&env, &header(1), &hb),
            Handled::Heartbeat {
                sysid: 1,
                compid: 191
            }
        );
        let st = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA::default());
        assert_eq!(w.handle(&env, &header(1), &st), Handled::Ignored);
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
            w.handle(&env, &header(1), &m),
            Handled::Setpoint {
                vehicle: 0,
                current: false
            }
        );
        let m = setpoint(2, 0, TYPE_MASK_POSITION, [0.0, 0.0], [0.0; 2]);
        w.handle(&env, &header(3), &m);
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
        let xy = convert::ugv_target_setpoint(&node);
        let m = setpoint(2, 0, TYPE_MASK_POSITION, xy, [0.0; 2]);
        w.handle(&env, &header(3), &m);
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
        w.handle(&env, &header(1), &m);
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
        assert!((convert::stored_heading_from_yaw(att.yaw) - u.heading).abs() < 1e-6);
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
            let e = convert::energy_from_consumed(b.energy_consumed, e0);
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
        assert_eq!(hb.len(), 4);
        for (k, (h, m)) in hb.iter().enumerate() {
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
            assert!(d
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED));
        }
    }
}
