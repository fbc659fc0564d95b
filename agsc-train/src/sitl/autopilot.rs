//! What each simulated vehicle answers as a PX4-like autopilot, without I/O: arming and the flight
//! mode, COMMAND_LONG / COMMAND_INT with a COMMAND_ACK for every command, the parameter protocol,
//! an empty mission, and the message intervals (`docs/mavlink.md`, "Microservices").
//!
//! Time is the server's wall clock in milliseconds since start, passed in, so all of it is
//! deterministic and unit-tested.

// GCSs and SDKs still send the superseded messages, commands and frames (MAVProxy:
// REQUEST_DATA_STREAM, SET_MODE; MAVSDK: BODY_NED, the *_INT global frames): answering them is
// the point.
#![allow(deprecated)]

use agsc_core::contract::{self, Px4Mode, OFFBOARD_LOSS_MS};
use agsc_core::Scenario;
use mavlink::dialects::common::{
    MavCmd, MavMissionResult, MavParamError, MavParamType, MavResult, COMMAND_ACK_DATA,
    MISSION_ACK_DATA, MISSION_COUNT_DATA, PARAM_ERROR_DATA, PARAM_VALUE_DATA,
};
use mavlink::dialects::common::{MavMessage, MESSAGE_INTERVAL_DATA};

/// Message ids the server can stream, with their default interval in clock mode (µs; 0 = off).
pub const STREAMS: [(u32, i32); 8] = [
    (ID_ATTITUDE, 100_000),
    (ID_LOCAL_POSITION_NED, 100_000),
    (ID_GLOBAL_POSITION_INT, 100_000),
    (ID_SYS_STATUS, 1_000_000),
    (ID_BATTERY_STATUS, 1_000_000),
    (ID_EXTENDED_SYS_STATE, 1_000_000),
    (ID_GPS_RAW_INT, 1_000_000),
    (ID_HOME_POSITION, 5_000_000),
];

/// `SYS_STATUS`.
pub const ID_SYS_STATUS: u32 = 1;
/// `GPS_RAW_INT`.
pub const ID_GPS_RAW_INT: u32 = 24;
/// `ATTITUDE`.
pub const ID_ATTITUDE: u32 = 30;
/// `LOCAL_POSITION_NED`.
pub const ID_LOCAL_POSITION_NED: u32 = 32;
/// `GLOBAL_POSITION_INT`.
pub const ID_GLOBAL_POSITION_INT: u32 = 33;
/// `GPS_GLOBAL_ORIGIN`.
pub const ID_GPS_GLOBAL_ORIGIN: u32 = 49;
/// `BATTERY_STATUS`.
pub const ID_BATTERY_STATUS: u32 = 147;
/// `AUTOPILOT_VERSION`.
pub const ID_AUTOPILOT_VERSION: u32 = 148;
/// `HOME_POSITION`.
pub const ID_HOME_POSITION: u32 = 242;
/// `EXTENDED_SYS_STATE`.
pub const ID_EXTENDED_SYS_STATE: u32 = 245;

/// Shortest message interval the server honours (100 Hz).
pub const MIN_INTERVAL_US: i32 = 10_000;

/// `param2` of `MAV_CMD_COMPONENT_ARM_DISARM` that forces it (PX4's and ArduPilot's magic value).
const FORCE_ARM_DISARM: f32 = 21196.0;

/// One parameter of a vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Param {
    /// Name (≤ 16 characters).
    pub name: &'static str,
    /// Value.
    pub value: ParamValue,
    /// Writable, and then the allowed range.
    pub writable: Option<(f32, f32)>,
}

/// A parameter value with its MAVLink type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamValue {
    /// `MAV_PARAM_TYPE_INT32`, sent byte-wise in `param_value` (PX4's encoding).
    Int(i32),
    /// `MAV_PARAM_TYPE_REAL32`.
    Real(f32),
}

impl ParamValue {
    /// `(param_value, param_type)` on the wire.
    pub fn wire(self) -> (f32, MavParamType) {
        match self {
            ParamValue::Int(i) => (f32::from_bits(i as u32), MavParamType::MAV_PARAM_TYPE_INT32),
            ParamValue::Real(r) => (r, MavParamType::MAV_PARAM_TYPE_REAL32),
        }
    }
}

/// What a command, parameter or mission message did, for the server's report.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Effect {
    /// Nothing that changes the vehicle.
    None,
    /// Armed or disarmed.
    Armed(bool),
    /// The flight mode changed.
    Mode(Px4Mode),
    /// A stream interval changed (`message id`, interval µs, ≤ 0 = off).
    Interval(u32, i32),
    /// A one-off message was requested (`message id`).
    Request(u32),
}

/// The autopilot state of one vehicle.
#[derive(Clone, Debug)]
pub struct Autopilot {
    sysid: u8,
    uav: bool,
    armed: bool,
    mode: Px4Mode,
    last_setpoint_ms: Option<u64>,
    params: Vec<Param>,
    /// `(message id, interval µs)`, ≤ 0: not streamed.
    intervals: Vec<(u32, i32)>,
}

impl Autopilot {
    /// Vehicle `sysid` of `sc` (a UAV when `uav`), booted: disarmed, in HOLD, streams at their
    /// defaults.
    pub fn new(sc: &Scenario, sysid: u8, uav: bool) -> Autopilot {
        let int = |name, v: usize| Param {
            name,
            value: ParamValue::Int(i32::try_from(v).unwrap_or(i32::MAX)),
            writable: None,
        };
        let mut params = vec![
            int("AGSC_CAMPUS", usize::from(contract::campus_code(sc.campus))),
            int(
                "AGSC_PROFILE",
                usize::from(contract::profile_code(sc.profile)),
            ),
            int("AGSC_NUM_UAV", sc.num_uav),
            int("AGSC_NUM_UGV", sc.num_ugv),
            int("AGSC_NUM_POI", sc.num_poi),
            int("AGSC_NUM_SLOTS", sc.num_slots),
            Param {
                name: "AGSC_SLOT_S",
                value: ParamValue::Real(sc.tau_move as f32),
                writable: None,
            },
            Param {
                name: "COM_OF_LOSS_T",
                value: ParamValue::Real(OFFBOARD_LOSS_MS as f32 / 1000.0),
                writable: Some((0.1, 60.0)),
            },
            int("MAV_SYS_ID", usize::from(sysid)),
            int("MAV_TYPE", if uav { 2 } else { 10 }),
        ];
        if uav {
            params.push(Param {
                name: "MPC_XY_VEL_MAX",
                value: ParamValue::Real(sc.uav_speed_max as f32),
                writable: None,
            });
        } else {
            params.push(Param {
                name: "GND_SPEED_MAX",
                value: ParamValue::Real(sc.ugv_speed_max as f32),
                writable: None,
            });
        }
        Autopilot {
            sysid,
            uav,
            armed: false,
            mode: Px4Mode::Hold,
            last_setpoint_ms: None,
            params,
            intervals: STREAMS.to_vec(),
        }
    }

    /// Armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The flight mode.
    pub fn mode(&self) -> Px4Mode {
        self.mode
    }

    /// Armed and in OFFBOARD: the setpoints fly the vehicle.
    pub fn offboard_active(&self) -> bool {
        self.armed && self.mode == Px4Mode::Offboard
    }

    /// The parameters.
    pub fn params(&self) -> &[Param] {
        &self.params
    }

    /// The current interval of a streamed message (µs, ≤ 0: off), `None` if it is not streamable.
    pub fn interval(&self, message_id: u32) -> Option<i32> {
        self.intervals
            .iter()
            .find(|(id, _)| *id == message_id)
            .map(|(_, us)| *us)
    }

    /// The streams, `(message id, interval µs)`.
    pub fn intervals(&self) -> &[(u32, i32)] {
        &self.intervals
    }

    fn offboard_loss_ms(&self) -> u64 {
        let s = self
            .params
            .iter()
            .find(|p| p.name == "COM_OF_LOSS_T")
            .map_or(1.0, |p| match p.value {
                ParamValue::Real(r) => r,
                ParamValue::Int(i) => i as f32,
            });
        (f64::from(s) * 1000.0).round().max(1.0) as u64
    }

    /// A setpoint for this vehicle arrived at `now_ms`.
    pub fn setpoint_received(&mut self, now_ms: u64) {
        self.last_setpoint_ms = Some(now_ms);
    }

    /// Setpoints stream: one arrived within `COM_OF_LOSS_T`.
    pub fn setpoints_streaming(&self, now_ms: u64) -> bool {
        self.last_setpoint_ms
            .is_some_and(|t| now_ms.saturating_sub(t) <= self.offboard_loss_ms())
    }

    /// PX4's offboard-loss failsafe: in OFFBOARD without a setpoint for `COM_OF_LOSS_T`, switch
    /// to HOLD. Returns the new mode when it switched.
    pub fn tick(&mut self, now_ms: u64) -> Option<Px4Mode> {
        if self.mode == Px4Mode::Offboard && !self.setpoints_streaming(now_ms) {
            self.mode = Px4Mode::Hold;
            return Some(Px4Mode::Hold);
        }
        None
    }

    /// Resets the episode state (a new episode is a reboot): disarmed, HOLD, no setpoint; the
    /// parameters and intervals stay.
    pub fn reboot(&mut self) {
        self.armed = false;
        self.mode = Px4Mode::Hold;
        self.last_setpoint_ms = None;
    }

    /// A `COMMAND_LONG` / `COMMAND_INT` (`p` = param1..param4; COMMAND_INT's x, y, z are not
    /// used by any command handled here). Returns the `COMMAND_ACK` result, its `result_param2`
    /// (a reason code for DENIED, see `docs/mavlink.md`) and the effect.
    pub fn command(&mut self, cmd: MavCmd, p: [f32; 4], now_ms: u64) -> (MavResult, i32, Effect) {
        use MavCmd::*;
        use MavResult::*;
        match cmd {
            MAV_CMD_COMPONENT_ARM_DISARM => {
                let arm = if p[0] == 1.0 {
                    true
                } else if p[0] == 0.0 {
                    false
                } else {
                    return (MAV_RESULT_DENIED, REASON_BAD_PARAM, Effect::None);
                };
                // Disarming a UAV "in the air" needs the force value (as in PX4); the simulated
                // UAV then hovers, it does not fall.
                if !arm && self.uav && self.armed && p[1] != FORCE_ARM_DISARM {
                    return (MAV_RESULT_DENIED, REASON_IN_AIR, Effect::None);
                }
                self.armed = arm;
                (MAV_RESULT_ACCEPTED, 0, Effect::Armed(arm))
            }
            MAV_CMD_DO_SET_MODE => match Px4Mode::from_set_mode(p[0], p[1], p[2]) {
                Some(m) => self.set_mode(m, now_ms),
                None => (MAV_RESULT_DENIED, REASON_UNKNOWN_MODE, Effect::None),
            },
            MAV_CMD_NAV_TAKEOFF => {
                if !self.uav {
                    return (MAV_RESULT_UNSUPPORTED, 0, Effect::None);
                }
                if !self.armed {
                    return (MAV_RESULT_DENIED, REASON_NOT_ARMED, Effect::None);
                }
                // Already at the flight altitude: the takeoff completes at once into HOLD.
                self.mode = Px4Mode::Hold;
                (MAV_RESULT_ACCEPTED, 0, Effect::Mode(Px4Mode::Hold))
            }
            MAV_CMD_SET_MESSAGE_INTERVAL => {
                let Some(id) = message_id_param(p[0]) else {
                    return (MAV_RESULT_DENIED, REASON_BAD_PARAM, Effect::None);
                };
                let Some(default) = STREAMS.iter().find(|(i, _)| *i == id).map(|(_, us)| *us)
                else {
                    return (MAV_RESULT_UNSUPPORTED, 0, Effect::None);
                };
                let x = p[1];
                let us = if x == 0.0 {
                    default
                } else if x == -1.0 {
                    -1
                } else if x.is_finite() && x > 0.0 {
                    (x.min(i32::MAX as f32) as i32).max(MIN_INTERVAL_US)
                } else {
                    return (MAV_RESULT_DENIED, REASON_BAD_PARAM, Effect::None);
                };
                self.set_interval(id, us);
                (MAV_RESULT_ACCEPTED, 0, Effect::Interval(id, us))
            }
            MAV_CMD_GET_MESSAGE_INTERVAL => match message_id_param(p[0]) {
                Some(id) => (
                    MAV_RESULT_ACCEPTED,
                    0,
                    Effect::Request(MESSAGE_INTERVAL_REQUEST | id),
                ),
                None => (MAV_RESULT_DENIED, REASON_BAD_PARAM, Effect::None),
            },
            MAV_CMD_REQUEST_MESSAGE => match message_id_param(p[0]) {
                Some(id) if requestable(id) => (MAV_RESULT_ACCEPTED, 0, Effect::Request(id)),
                Some(_) => (MAV_RESULT_UNSUPPORTED, 0, Effect::None),
                None => (MAV_RESULT_DENIED, REASON_BAD_PARAM, Effect::None),
            },
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => (
                MAV_RESULT_ACCEPTED,
                0,
                Effect::Request(ID_AUTOPILOT_VERSION),
            ),
            _ => (MAV_RESULT_UNSUPPORTED, 0, Effect::None),
        }
    }

    /// A mode change (DO_SET_MODE or SET_MODE). OFFBOARD only while setpoints stream (PX4's
    /// rule); the modes the simulator cannot fly are denied.
    pub fn set_mode(&mut self, m: Px4Mode, now_ms: u64) -> (MavResult, i32, Effect) {
        match m {
            Px4Mode::Offboard if !self.setpoints_streaming(now_ms) => (
                MavResult::MAV_RESULT_DENIED,
                REASON_NO_SETPOINTS,
                Effect::None,
            ),
            Px4Mode::Offboard | Px4Mode::Hold | Px4Mode::Position => {
                self.mode = m;
                (MavResult::MAV_RESULT_ACCEPTED, 0, Effect::Mode(m))
            }
            _ => (
                MavResult::MAV_RESULT_DENIED,
                REASON_UNSUPPORTED_MODE,
                Effect::None,
            ),
        }
    }

    fn set_interval(&mut self, id: u32, us: i32) {
        if let Some(e) = self.intervals.iter_mut().find(|(i, _)| *i == id) {
            e.1 = us;
        }
    }

    /// `REQUEST_DATA_STREAM` (the pre-SET_MESSAGE_INTERVAL way, used by MAVProxy): stream
    /// `stream_id` (`MAV_DATA_STREAM`) at `rate_hz`, or stop it.
    pub fn request_data_stream(&mut self, stream_id: u8, rate_hz: u16, start: bool) {
        // MAV_DATA_STREAM: 0 ALL, 1 RAW_SENSORS, 2 EXTENDED_STATUS, 6 POSITION, 10 EXTRA1.
        let ids: &[u32] = match stream_id {
            0 => &[
                ID_ATTITUDE,
                ID_LOCAL_POSITION_NED,
                ID_GLOBAL_POSITION_INT,
                ID_SYS_STATUS,
                ID_BATTERY_STATUS,
                ID_EXTENDED_SYS_STATE,
                ID_GPS_RAW_INT,
            ],
            1 => &[ID_GPS_RAW_INT],
            2 => &[ID_SYS_STATUS, ID_BATTERY_STATUS, ID_EXTENDED_SYS_STATE],
            6 => &[ID_LOCAL_POSITION_NED, ID_GLOBAL_POSITION_INT],
            10 => &[ID_ATTITUDE],
            _ => &[],
        };
        let us = if start && rate_hz > 0 {
            (1_000_000 / i32::from(rate_hz)).max(MIN_INTERVAL_US)
        } else {
            -1
        };
        for &id in ids {
            self.set_interval(id, us);
        }
    }

    /// The `COMMAND_ACK` for `cmd`, addressed to the sender.
    pub fn ack(
        cmd: MavCmd,
        result: MavResult,
        result_param2: i32,
        to_sys: u8,
        to_comp: u8,
    ) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: cmd,
            result,
            progress: if result == MavResult::MAV_RESULT_ACCEPTED {
                100
            } else {
                0
            },
            result_param2,
            target_system: to_sys,
            target_component: to_comp,
        })
    }

    /// `MESSAGE_INTERVAL` for `id` (0: not streamable, as the spec says for "not available").
    pub fn message_interval(&self, id: u32) -> MavMessage {
        MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
            interval_us: self.interval(id).unwrap_or(0),
            message_id: u16::try_from(id).unwrap_or(u16::MAX),
        })
    }

    /// `PARAM_VALUE` of parameter `i`.
    pub fn param_value(&self, i: usize) -> Option<MavMessage> {
        let p = self.params.get(i)?;
        let (param_value, param_type) = p.value.wire();
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: p.name.into(),
            param_type,
        }))
    }

    /// Index of the parameter `name` (a NUL-padded id).
    pub fn param_index(&self, name: &str) -> Option<usize> {
        let name = name.trim_end_matches('\0');
        self.params.iter().position(|p| p.name == name)
    }

    /// `PARAM_REQUEST_READ`: by index (≥ 0) or by name (index −1).
    pub fn param_read(&self, index: i16, name: &str, to: (u8, u8)) -> MavMessage {
        let i = if index >= 0 {
            Some(index as usize).filter(|&i| i < self.params.len())
        } else {
            self.param_index(name)
        };
        match i.and_then(|i| self.param_value(i)) {
            Some(m) => m,
            None => param_error(
                to,
                index,
                name,
                MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
            ),
        }
    }

    /// `PARAM_SET`: the new `PARAM_VALUE` on success; otherwise `PARAM_ERROR` followed by the
    /// unchanged `PARAM_VALUE` (what a GCS of the older protocol expects).
    pub fn param_set(
        &mut self,
        name: &str,
        value: f32,
        ty: MavParamType,
        to: (u8, u8),
    ) -> Vec<MavMessage> {
        let Some(i) = self.param_index(name) else {
            return vec![param_error(
                to,
                -1,
                name,
                MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
            )];
        };
        let p = self.params[i];
        let (_, want_ty) = p.value.wire();
        let error = if ty != want_ty {
            Some(MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH)
        } else {
            match p.writable {
                None => Some(MavParamError::MAV_PARAM_ERROR_READ_ONLY),
                Some((lo, hi)) if !(value >= lo && value <= hi) => {
                    Some(MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
                }
                Some(_) => None,
            }
        };
        let mut out = Vec::with_capacity(2);
        match error {
            Some(e) => out.push(param_error(to, i as i16, name, e)),
            None => self.params[i].value = ParamValue::Real(value),
        }
        out.extend(self.param_value(i));
        out
    }

    /// The reply to a mission-protocol message: the mission (and fence, rally) is empty, an
    /// upload is refused, clearing succeeds. `None` for messages that need no reply.
    pub fn mission(&self, msg: &MavMessage, to: (u8, u8)) -> Option<MavMessage> {
        let ack = |mavtype, mission_type| {
            MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: to.0,
                target_component: to.1,
                mavtype,
                mission_type,
                ..Default::default()
            })
        };
        match msg {
            MavMessage::MISSION_REQUEST_LIST(m) => {
                Some(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 0,
                    target_system: to.0,
                    target_component: to.1,
                    mission_type: m.mission_type,
                    ..Default::default()
                }))
            }
            MavMessage::MISSION_COUNT(m) if m.count == 0 => {
                Some(ack(MavMissionResult::MAV_MISSION_ACCEPTED, m.mission_type))
            }
            MavMessage::MISSION_COUNT(m) => Some(ack(
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                m.mission_type,
            )),
            MavMessage::MISSION_CLEAR_ALL(m) => {
                Some(ack(MavMissionResult::MAV_MISSION_ACCEPTED, m.mission_type))
            }
            MavMessage::MISSION_REQUEST_INT(m) => Some(ack(
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                m.mission_type,
            )),
            MavMessage::MISSION_REQUEST(m) => Some(ack(
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                m.mission_type,
            )),
            MavMessage::MISSION_ITEM_INT(m) => Some(ack(
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                m.mission_type,
            )),
            MavMessage::MISSION_ITEM(m) => Some(ack(
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
                m.mission_type,
            )),
            _ => None,
        }
    }

    /// Own sysid.
    pub fn sysid(&self) -> u8 {
        self.sysid
    }
}

/// `result_param2` of a DENIED `COMMAND_ACK`: a parameter is out of range or not an integer.
pub const REASON_BAD_PARAM: i32 = 1;
/// DENIED: the mode is not one of PX4's.
pub const REASON_UNKNOWN_MODE: i32 = 2;
/// DENIED: OFFBOARD requested while no setpoint streams (PX4 needs them first).
pub const REASON_NO_SETPOINTS: i32 = 3;
/// DENIED: a PX4 mode the simulator cannot fly (mission, land, RTL, …).
pub const REASON_UNSUPPORTED_MODE: i32 = 4;
/// DENIED: takeoff while disarmed.
pub const REASON_NOT_ARMED: i32 = 5;
/// DENIED: disarming a flying UAV without the force value 21196 in `param2`.
pub const REASON_IN_AIR: i32 = 6;

/// [`Effect::Request`] flag: the reply is a `MESSAGE_INTERVAL` for the id in the low bits.
pub const MESSAGE_INTERVAL_REQUEST: u32 = 1 << 31;

fn message_id_param(p: f32) -> Option<u32> {
    (p.is_finite() && (0.0..=16_777_215.0).contains(&p) && p.trunc() == p).then_some(p as u32)
}

/// The messages `MAV_CMD_REQUEST_MESSAGE` can produce.
fn requestable(id: u32) -> bool {
    id == ID_AUTOPILOT_VERSION
        || id == ID_GPS_GLOBAL_ORIGIN
        || STREAMS.iter().any(|(i, _)| *i == id)
}

fn param_error(to: (u8, u8), index: i16, name: &str, error: MavParamError) -> MavMessage {
    MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
        param_index: index,
        target_system: to.0,
        target_component: to.1,
        param_id: name.trim_end_matches('\0').into(),
        error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use agsc_core::{Campus, Profile};

    fn ap() -> Autopilot {
        Autopilot::new(&Scenario::new(Campus::Purdue, Profile::Reference), 1, true)
    }

    #[test]
    fn offboard_needs_streaming_setpoints_and_falls_back_to_hold() {
        let mut a = ap();
        let (main, _) = Px4Mode::Offboard.main_sub();
        let set = [1.0, f32::from(main), 0.0, 0.0];
        let (r, why, _) = a.command(MavCmd::MAV_CMD_DO_SET_MODE, set, 0);
        assert_eq!(
            (r, why),
            (MavResult::MAV_RESULT_DENIED, REASON_NO_SETPOINTS)
        );
        a.setpoint_received(1000);
        let (r, _, e) = a.command(MavCmd::MAV_CMD_DO_SET_MODE, set, 1100);
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(e, Effect::Mode(Px4Mode::Offboard));
        assert!(!a.offboard_active(), "not armed yet");
        let (r, _, _) = a.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0],
            1100,
        );
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        assert!(a.offboard_active());
        // Setpoints keep coming: stays; they stop for more than COM_OF_LOSS_T: HOLD.
        assert_eq!(a.tick(1900), None);
        assert_eq!(a.tick(2001), Some(Px4Mode::Hold));
        assert!(!a.offboard_active() && a.armed());
    }

    #[test]
    fn every_command_gets_a_result() {
        let mut a = ap();
        let (r, _, _) = a.command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 4], 0);
        assert_eq!(r, MavResult::MAV_RESULT_UNSUPPORTED);
        let (r, _, _) = a.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.5, 0.0, 0.0, 0.0],
            0,
        );
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        let (r, _, e) = a.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, [148.0, 0.0, 0.0, 0.0], 0);
        assert_eq!(
            (r, e),
            (MavResult::MAV_RESULT_ACCEPTED, Effect::Request(148))
        );
        let (r, _, _) = a.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, [9999.0, 0.0, 0.0, 0.0], 0);
        assert_eq!(r, MavResult::MAV_RESULT_UNSUPPORTED);
        let (r, _, _) = a.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [f32::NAN, 0.0, 0.0, 0.0],
            0,
        );
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
        // Mission mode: denied with a reason.
        let (r, why, _) = a.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 4.0, 0.0], 0);
        assert_eq!(
            (r, why),
            (MavResult::MAV_RESULT_DENIED, REASON_UNSUPPORTED_MODE)
        );
        // Takeoff needs arming.
        let (r, _, _) = a.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 4], 0);
        assert_eq!(r, MavResult::MAV_RESULT_DENIED);
    }

    #[test]
    fn message_intervals() {
        let mut a = ap();
        assert_eq!(a.interval(ID_LOCAL_POSITION_NED), Some(100_000));
        a.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 50_000.0, 0.0, 0.0],
            0,
        );
        assert_eq!(a.interval(ID_LOCAL_POSITION_NED), Some(50_000));
        a.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 1.0, 0.0, 0.0],
            0,
        );
        assert_eq!(a.interval(ID_LOCAL_POSITION_NED), Some(MIN_INTERVAL_US));
        a.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, -1.0, 0.0, 0.0],
            0,
        );
        assert_eq!(a.interval(ID_LOCAL_POSITION_NED), Some(-1));
        a.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 0.0, 0.0, 0.0],
            0,
        );
        assert_eq!(a.interval(ID_LOCAL_POSITION_NED), Some(100_000));
        let (r, _, _) = a.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [77.0, 0.0, 0.0, 0.0],
            0,
        );
        assert_eq!(r, MavResult::MAV_RESULT_UNSUPPORTED);
        a.request_data_stream(6, 4, true);
        assert_eq!(a.interval(ID_GLOBAL_POSITION_INT), Some(250_000));
        a.request_data_stream(0, 0, false);
        assert_eq!(a.interval(ID_ATTITUDE), Some(-1));
    }

    #[test]
    fn parameters_read_write_and_refuse() {
        let mut a = ap();
        let to = (255, 190);
        let n = a.params().len();
        for i in 0..n {
            assert!(matches!(a.param_value(i), Some(MavMessage::PARAM_VALUE(_))));
        }
        match a.param_read(-1, "AGSC_CAMPUS\0\0\0\0\0", to) {
            MavMessage::PARAM_VALUE(v) => {
                assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
                assert_eq!(v.param_value.to_bits(), 1);
                assert_eq!(usize::from(v.param_count), n);
            }
            m => panic!("{m:?}"),
        }
        assert!(matches!(
            a.param_read(-1, "NOPE", to),
            MavMessage::PARAM_ERROR(_)
        ));
        assert!(matches!(
            a.param_read(99, "", to),
            MavMessage::PARAM_ERROR(_)
        ));
        // Read-only, out of range, wrong type: PARAM_ERROR + the unchanged value.
        let real = MavParamType::MAV_PARAM_TYPE_REAL32;
        for (name, v, ty, want) in [
            (
                "AGSC_SLOT_S",
                5.0,
                real,
                MavParamError::MAV_PARAM_ERROR_READ_ONLY,
            ),
            (
                "COM_OF_LOSS_T",
                100.0,
                real,
                MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
            ),
            (
                "COM_OF_LOSS_T",
                f32::NAN,
                real,
                MavParamError::MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
            ),
            (
                "COM_OF_LOSS_T",
                2.0,
                MavParamType::MAV_PARAM_TYPE_INT32,
                MavParamError::MAV_PARAM_ERROR_TYPE_MISMATCH,
            ),
        ] {
            let out = a.param_set(name, v, ty, to);
            match (&out[0], &out[1]) {
                (MavMessage::PARAM_ERROR(e), MavMessage::PARAM_VALUE(_)) => {
                    assert_eq!(e.error, want, "{name}")
                }
                m => panic!("{m:?}"),
            }
        }
        // A writable one changes, and so does the offboard-loss timeout.
        let out = a.param_set("COM_OF_LOSS_T", 3.0, real, to);
        assert!(matches!(&out[..], [MavMessage::PARAM_VALUE(v)] if v.param_value == 3.0));
        a.setpoint_received(0);
        a.set_mode(Px4Mode::Offboard, 0);
        assert_eq!(a.tick(2500), None);
        assert_eq!(a.tick(3001), Some(Px4Mode::Hold));
    }

    #[test]
    fn the_mission_is_empty() {
        let a = ap();
        let to = (255, 190);
        let req = MavMessage::MISSION_REQUEST_LIST(Default::default());
        assert!(matches!(a.mission(&req, to), Some(MavMessage::MISSION_COUNT(c)) if c.count == 0));
        let up = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 3,
            ..Default::default()
        });
        assert!(matches!(
            a.mission(&up, to),
            Some(MavMessage::MISSION_ACK(k)) if k.mavtype == MavMissionResult::MAV_MISSION_UNSUPPORTED
        ));
        let clear = MavMessage::MISSION_CLEAR_ALL(Default::default());
        assert!(matches!(
            a.mission(&clear, to),
            Some(MavMessage::MISSION_ACK(k)) if k.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED
        ));
    }
}
