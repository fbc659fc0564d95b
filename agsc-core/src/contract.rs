//! The MAVLink contract between `agsc sitl` (the simulator as PX4-like autopilots) and the
//! onboard agent, in one place (`docs/mavlink.md` is its prose).
//!
//! Everything both sides must agree on and that is not a MAVLink message layout lives here:
//! system and component ids, the `type_mask`s and what a mask means, the [`Setpoint`] type, the
//! number conversions (UAV action ↔ NED velocity, stored heading ↔ yaw, energy ↔ battery fields,
//! slot ↔ `time_boot_ms`), the timeouts and rates, the PX4 flight-mode encoding, and the mission
//! announcement. It has no dependency on the `mavlink` crate (the message types stay with each
//! side: the agent's allocation-free decoder, the server's dialect), so it builds for the flight
//! controller and is linked into both.
//!
//! All floating-point math goes through `libm`, so host and firmware compute the same numbers.

use core::f64::consts::PI;

use crate::action::{uav_velocity, UavLimits};
use crate::frame::NedFrame;
use crate::params::{Campus, Profile, Scenario};

/// System id of the task server (PoI state, slot clock, mission announcement).
pub const TASK_SERVER_SYSID: u8 = 250;
/// Component id of the task server: `MAV_COMP_ID_PATHPLANNER` (195), a component that supplies a
/// mission, not an autopilot — a GCS or SDK does not take it for a vehicle.
pub const TASK_SERVER_COMPID: u8 = 195;
/// Component id of each vehicle's autopilot (`MAV_COMP_ID_AUTOPILOT1`).
pub const AUTOPILOT_COMPID: u8 = 1;
/// Component id of the onboard agent's messages (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const ONBOARD_COMPID: u8 = 191;
/// The most vehicles the id scheme allows: vehicle `k` is system `1 + k`, below the task server.
pub const MAX_VEHICLES: usize = TASK_SERVER_SYSID as usize - 1;

/// MAVLink system id of vehicle `k` (agent order: UAVs, then UGVs), `None` past [`MAX_VEHICLES`].
pub fn vehicle_sysid(k: usize) -> Option<u8> {
    if k < MAX_VEHICLES {
        u8::try_from(k + 1).ok()
    } else {
        None
    }
}

/// `type_mask` the agent sends for a UAV velocity setpoint (0x0DC7: vx, vy, vz used).
pub const TYPE_MASK_VELOCITY: u16 = 3527;
/// `type_mask` the agent sends for a UGV position setpoint (0x0DF8: x, y, z used).
pub const TYPE_MASK_POSITION: u16 = 3576;
/// MAVSDK's `set_velocity_ned` mask (0x09C7: velocity and yaw used).
pub const TYPE_MASK_VELOCITY_YAW: u16 = 2503;
/// MAVSDK's `set_position_ned` mask (0x09F8: position and yaw used).
pub const TYPE_MASK_POSITION_YAW: u16 = 2552;

/// `POSITION_TARGET_TYPEMASK` bits: x, y, z ignored.
pub const MASK_X: u16 = 1;
/// y ignored.
pub const MASK_Y: u16 = 2;
/// z ignored.
pub const MASK_Z: u16 = 4;
/// vx ignored.
pub const MASK_VX: u16 = 8;
/// vy ignored.
pub const MASK_VY: u16 = 16;
/// vz ignored.
pub const MASK_VZ: u16 = 32;
/// ax ignored.
pub const MASK_AX: u16 = 64;
/// ay ignored.
pub const MASK_AY: u16 = 128;
/// az ignored.
pub const MASK_AZ: u16 = 256;
/// The acceleration fields are a force.
pub const MASK_FORCE: u16 = 512;
/// yaw ignored.
pub const MASK_YAW: u16 = 1024;
/// yaw rate ignored.
pub const MASK_YAW_RATE: u16 = 2048;

/// What the horizontal part of a `type_mask` asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetKind {
    /// x and y are used (velocity, if also used, is a feed-forward and not needed here).
    Position,
    /// vx and vy are used, x and y are not.
    Velocity,
    /// Neither x/y nor vx/vy are both used (acceleration or force only, or half a pair): not
    /// something the simulator can fly.
    Unsupported,
}

/// Classifies a `type_mask` the way PX4's offboard receiver reads one: the horizontal position
/// pair wins over the velocity pair; acceleration, force, z, yaw and yaw rate are not used by
/// the simulator (altitudes are fixed, the heading is the direction of motion) and do not change
/// the class.
pub fn target_kind(type_mask: u16) -> TargetKind {
    let pos = type_mask & (MASK_X | MASK_Y) == 0;
    let vel = type_mask & (MASK_VX | MASK_VY) == 0;
    if pos {
        TargetKind::Position
    } else if vel {
        TargetKind::Velocity
    } else {
        TargetKind::Unsupported
    }
}

/// A setpoint in the local NED frame (the campus corner, [`NedFrame::CAMPUS_CORNER`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Setpoint {
    /// Horizontal velocity, m/s (the agent's UAV setpoint, [`TYPE_MASK_VELOCITY`]).
    Velocity {
        /// North velocity.
        north: f32,
        /// East velocity.
        east: f32,
    },
    /// Horizontal position, m (the agent's UGV setpoint, [`TYPE_MASK_POSITION`]: the chosen
    /// road-grid node).
    Position {
        /// North.
        north: f32,
        /// East.
        east: f32,
    },
}

impl Setpoint {
    /// The `type_mask` the agent sends for this setpoint.
    pub fn type_mask(&self) -> u16 {
        match self {
            Setpoint::Velocity { .. } => TYPE_MASK_VELOCITY,
            Setpoint::Position { .. } => TYPE_MASK_POSITION,
        }
    }
}

/// How close (m) a UGV position setpoint must be to a candidate's node to select it.
pub const UGV_TARGET_RADIUS_M: f64 = 1.0;

/// Agent heartbeat period, ms (MAVLink's 1 Hz).
pub const HEARTBEAT_PERIOD_MS: u64 = 1000;
/// Own telemetry older than this (ms) stops the agent's setpoints.
pub const TELEMETRY_TIMEOUT_MS: u64 = 1000;
/// Period (ms) at which the agent re-sends its slot's setpoint: 10 Hz, above PX4's 2 Hz minimum
/// for entering OFFBOARD.
pub const SETPOINT_PERIOD_MS: u64 = 100;
/// Setpoint loss after which the server leaves OFFBOARD for HOLD: PX4's `COM_OF_LOSS_T` default.
pub const OFFBOARD_LOSS_MS: u64 = 1000;
/// The agent repeats an unacknowledged command after this long (ms).
pub const COMMAND_RETRY_MS: u64 = 500;
/// Times the agent sends a command before it gives up and reports the refusal.
pub const COMMAND_ATTEMPTS: u8 = 5;
/// Period (ms) of the position and attitude streams in clock mode (10 Hz).
pub const POSITION_STREAM_PERIOD_MS: u64 = 100;

/// PoIs per `POI_DATA` chunk (`DEBUG_FLOAT_ARRAY.data` length).
pub const POI_CHUNK: usize = 58;
/// `DEBUG_FLOAT_ARRAY.name` of the PoI state chunks.
pub const POI_DATA_NAME: &str = "POI_DATA";
/// `DEBUG_FLOAT_ARRAY.name` of the task server's mission announcement.
pub const MISSION_NAME: &str = "MISSION";
/// Format number of the mission announcement (`data[0]`).
pub const MISSION_FORMAT: f32 = 1.0;
/// The fields of the mission announcement, in order.
pub const MISSION_FIELDS: [&str; 9] = [
    "format",
    "campus",
    "profile",
    "num_uav",
    "num_ugv",
    "num_poi",
    "num_slots",
    "max_x",
    "max_y",
];

/// Campus code of the mission announcement and the `AGSC_CAMPUS` parameter (purdue 1, ncsu 2).
pub fn campus_code(c: Campus) -> u8 {
    match c {
        Campus::Purdue => 1,
        Campus::Ncsu => 2,
    }
}

/// Profile code of the mission announcement and the `AGSC_PROFILE` parameter (reference 0,
/// paper 1).
pub fn profile_code(p: Profile) -> u8 {
    match p {
        Profile::Reference => 0,
        Profile::Paper => 1,
    }
}

/// The mission announcement's `data[0..9]`: format, campus, profile, U, G, I, T, `max_x`,
/// `max_y` (m).
pub fn mission_fields(sc: &Scenario) -> [f32; 9] {
    [
        MISSION_FORMAT,
        f32::from(campus_code(sc.campus)),
        f32::from(profile_code(sc.profile)),
        sc.num_uav as f32,
        sc.num_ugv as f32,
        sc.num_poi as f32,
        sc.num_slots as f32,
        sc.max_x as f32,
        sc.max_y as f32,
    ]
}

/// `time_boot_ms` of slot `t` with slot length `tau` seconds: `t·τ·1000`, saturating at
/// `u32::MAX`.
pub fn slot_time_ms(t: usize, tau: f64) -> u32 {
    let ms = libm::round(t as f64 * tau * 1000.0);
    if ms >= u32::MAX as f64 {
        u32::MAX
    } else if ms > 0.0 {
        ms as u32
    } else {
        0
    }
}

/// The NED velocity setpoint `(v_north, v_east)` (m/s, `f32` as on the wire) of UAV action `a`:
/// campus `(v·cos θ, v·sin θ)` with `θ = a0·2π`, `v = a1·v_max`, as NED `(−v·cos θ, v·sin θ)`.
pub fn uav_velocity_setpoint(lim: &UavLimits, a: [f64; 2]) -> Setpoint {
    let (vx, vy) = uav_velocity(lim, a);
    let [n, e] = NedFrame::velocity_to_ned(vx, vy);
    Setpoint::Velocity {
        north: n as f32,
        east: e as f32,
    }
}

/// The UAV action of a NED velocity setpoint: `θ = atan2(v_east, −v_north) mod 2π` (the campus
/// angle from +x/south towards +y/east), `a0 = θ/2π`, `a1 = min(|v|/v_max, 1)`.
///
/// A zero velocity gives `(0, 0)`. A non-finite component, or a non-positive `v_max`, gives
/// `None`: the caller treats that as hover.
pub fn uav_action_from_velocity(v_north: f32, v_east: f32, v_max: f64) -> Option<[f64; 2]> {
    let (n, e) = (f64::from(v_north), f64::from(v_east));
    if !n.is_finite() || !e.is_finite() || v_max.is_nan() || v_max <= 0.0 {
        return None;
    }
    // Campus velocity: x southward = −north, y eastward = east.
    let (vx, vy) = (-n, e);
    let speed = libm::hypot(vx, vy);
    if speed == 0.0 {
        return Some([0.0, 0.0]);
    }
    let mut theta = libm::atan2(vy, vx);
    if theta < 0.0 {
        theta += 2.0 * PI;
    }
    // atan2 of a tiny negative vy can round θ + 2π up to exactly 2π: that is θ = 0.
    let a0 = theta / (2.0 * PI);
    let a0 = if a0 >= 1.0 { 0.0 } else { a0 };
    let a1 = speed / v_max;
    Some([a0, if a1 > 1.0 { 1.0 } else { a1 }])
}

/// `ATTITUDE.yaw` (rad, in `(−π, π]`) of a vehicle whose stored heading is `h`.
///
/// A vehicle that moved along campus angle θ has stored heading `h = (−θ) mod 2π` and NED yaw
/// `π − θ`; in MAVLink's range that is `h − π` for `h > 0` and `π` for `h = 0` (θ = 0, due
/// south, or no move).
pub fn yaw_from_stored_heading(h: f64) -> f32 {
    if h > 0.0 && h.is_finite() {
        (h - PI) as f32
    } else {
        PI as f32
    }
}

/// Stored heading (rad, `[0, 2π)`) from an `ATTITUDE.yaw`: `(yaw − π) mod 2π`.
///
/// `π` is taken as the `f32` nearest to it, which is what [`yaw_from_stored_heading`] sends for
/// "did not move", so that case decodes to exactly 0 as in the simulator. NaN stays NaN.
pub fn heading_from_yaw(yaw: f32) -> f64 {
    let two_pi = 2.0 * PI;
    let h = libm::fmod(f64::from(yaw) - f64::from(core::f32::consts::PI), two_pi);
    let h = if h < 0.0 { h + two_pi } else { h };
    if h >= two_pi {
        0.0
    } else {
        h
    }
}

/// `BATTERY_STATUS` fields of a vehicle with `energy` J left of `e0` J:
/// `energy_consumed = round((E0 − E)/100)` hJ and `battery_remaining = round(100·E/E0)` clamped
/// to `0..=100` %.
pub fn battery_fields(energy: f64, e0: f64) -> (i32, i8) {
    let used_hj = libm::round((e0 - energy) / 100.0);
    let used_hj = if used_hj.is_nan() {
        0
    } else {
        used_hj.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    };
    let pct = if e0 > 0.0 {
        libm::round(100.0 * energy / e0)
    } else {
        0.0
    };
    let pct = if pct.is_nan() {
        0
    } else {
        pct.clamp(0.0, 100.0) as i8
    };
    (used_hj, pct)
}

/// The remaining energy (J) of `energy_consumed` hJ used of `e0` J: `E0 − 100·hJ`.
pub fn energy_from_consumed(energy_consumed_hj: i32, e0: f64) -> f64 {
    e0 - 100.0 * f64::from(energy_consumed_hj)
}

/// `MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`.
pub const MODE_FLAG_CUSTOM: u8 = 1;
/// `MAV_MODE_FLAG_SAFETY_ARMED`.
pub const MODE_FLAG_ARMED: u8 = 128;

/// PX4's flight modes as the server models them, with PX4's `custom_mode` encoding
/// (`main_mode << 16 | sub_mode << 24`, px4_custom_mode.h).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Px4Mode {
    /// `POSCTL` (main 3): what a vehicle boots into; it holds still without a pilot.
    Position,
    /// `AUTO.LOITER` (main 4, sub 3), PX4's "Hold": hover / stay.
    Hold,
    /// `AUTO.TAKEOFF` (4, 2): accepted, behaves as Hold (altitudes are fixed).
    Takeoff,
    /// `AUTO.LAND` (4, 6): accepted, behaves as Hold.
    Land,
    /// `AUTO.MISSION` (4, 4): accepted, behaves as Hold (the mission is empty).
    Mission,
    /// `AUTO.RTL` (4, 5): accepted, behaves as Hold.
    ReturnToLaunch,
    /// `OFFBOARD` (main 6): the setpoints fly the vehicle.
    Offboard,
}

/// PX4 main mode numbers.
const PX4_MAIN_POSCTL: u8 = 3;
const PX4_MAIN_AUTO: u8 = 4;
const PX4_MAIN_OFFBOARD: u8 = 6;
/// PX4 AUTO sub-mode numbers.
const PX4_SUB_TAKEOFF: u8 = 2;
const PX4_SUB_LOITER: u8 = 3;
const PX4_SUB_MISSION: u8 = 4;
const PX4_SUB_RTL: u8 = 5;
const PX4_SUB_LAND: u8 = 6;

impl Px4Mode {
    /// Every mode, for tables and tests.
    pub const ALL: [Px4Mode; 7] = [
        Px4Mode::Position,
        Px4Mode::Hold,
        Px4Mode::Takeoff,
        Px4Mode::Land,
        Px4Mode::Mission,
        Px4Mode::ReturnToLaunch,
        Px4Mode::Offboard,
    ];

    /// `(main_mode, sub_mode)`.
    pub fn main_sub(self) -> (u8, u8) {
        match self {
            Px4Mode::Position => (PX4_MAIN_POSCTL, 0),
            Px4Mode::Hold => (PX4_MAIN_AUTO, PX4_SUB_LOITER),
            Px4Mode::Takeoff => (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF),
            Px4Mode::Land => (PX4_MAIN_AUTO, PX4_SUB_LAND),
            Px4Mode::Mission => (PX4_MAIN_AUTO, PX4_SUB_MISSION),
            Px4Mode::ReturnToLaunch => (PX4_MAIN_AUTO, PX4_SUB_RTL),
            Px4Mode::Offboard => (PX4_MAIN_OFFBOARD, 0),
        }
    }

    /// `HEARTBEAT.custom_mode`.
    pub fn custom_mode(self) -> u32 {
        let (main, sub) = self.main_sub();
        (u32::from(main) << 16) | (u32::from(sub) << 24)
    }

    /// The mode of `(main_mode, sub_mode)`; `None` for modes the server does not model.
    pub fn from_main_sub(main: u8, sub: u8) -> Option<Px4Mode> {
        Px4Mode::ALL.into_iter().find(|m| {
            let (mm, ms) = m.main_sub();
            // POSCTL and OFFBOARD have no sub mode: any sub mode given with them is ignored.
            mm == main && (ms == sub || mm != PX4_MAIN_AUTO)
        })
    }

    /// The mode of a `custom_mode` field.
    pub fn from_custom_mode(custom_mode: u32) -> Option<Px4Mode> {
        let main = ((custom_mode >> 16) & 0xff) as u8;
        let sub = ((custom_mode >> 24) & 0xff) as u8;
        Px4Mode::from_main_sub(main, sub)
    }

    /// The mode a `MAV_CMD_DO_SET_MODE` asks for: `param1` the base mode (must have
    /// [`MODE_FLAG_CUSTOM`]), `param2` the main mode, `param3` the sub mode.
    pub fn from_set_mode(param1: f32, param2: f32, param3: f32) -> Option<Px4Mode> {
        let int = |p: f32| -> Option<u8> {
            (p.is_finite() && (0.0..=255.0).contains(&p) && libm::truncf(p) == p).then_some(p as u8)
        };
        let base = int(param1)?;
        if base & MODE_FLAG_CUSTOM == 0 {
            return None;
        }
        Px4Mode::from_main_sub(int(param2)?, int(param3)?)
    }

    /// PX4's name of the mode (as QGroundControl shows it).
    pub fn name(self) -> &'static str {
        match self {
            Px4Mode::Position => "POSCTL",
            Px4Mode::Hold => "AUTO.LOITER",
            Px4Mode::Takeoff => "AUTO.TAKEOFF",
            Px4Mode::Land => "AUTO.LAND",
            Px4Mode::Mission => "AUTO.MISSION",
            Px4Mode::ReturnToLaunch => "AUTO.RTL",
            Px4Mode::Offboard => "OFFBOARD",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::action::{stored_heading, uav_displacement};

    const LIM: UavLimits = UavLimits {
        max_x: 1221.0,
        max_y: 1672.0,
        speed_max: 20.0,
        tau_move: 10.0,
    };

    fn vel(s: Setpoint) -> (f32, f32) {
        match s {
            Setpoint::Velocity { north, east } => (north, east),
            Setpoint::Position { .. } => panic!("not a velocity"),
        }
    }

    #[test]
    fn velocity_setpoint_roundtrips_the_action() {
        let mut worst = [0.0f64; 2];
        for i in 0..=100 {
            for j in 1..=20 {
                let a = [i as f64 / 100.0 * 0.999_999, j as f64 / 20.0];
                let (n, e) = vel(uav_velocity_setpoint(&LIM, a));
                let b = uav_action_from_velocity(n, e, LIM.speed_max).unwrap();
                let d0 = (a[0] - b[0]).abs();
                let d0 = d0.min(1.0 - d0);
                worst[0] = worst[0].max(d0);
                worst[1] = worst[1].max((a[1] - b[1]).abs());
                assert!(d0 < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{a:?} -> {b:?}");
                assert!((0.0..1.0).contains(&b[0]) && (0.0..=1.0).contains(&b[1]));
            }
        }
        // f32 rounding does show up: the bound is not vacuous.
        assert!(worst[0] > 0.0 || worst[1] > 0.0);
    }

    #[test]
    fn velocity_directions_follow_the_frames() {
        assert_eq!(vel(uav_velocity_setpoint(&LIM, [0.0, 1.0])), (-20.0, 0.0));
        let (n, e) = vel(uav_velocity_setpoint(&LIM, [0.25, 0.5]));
        assert!(n.abs() < 1e-6 && (e - 10.0).abs() < 1e-6);
        assert_eq!(uav_action_from_velocity(10.0, 0.0, 20.0), Some([0.5, 0.5]));
        let a = uav_action_from_velocity(0.0, -20.0, 20.0).unwrap();
        assert!((a[0] - 0.75).abs() < 1e-12 && a[1] == 1.0);
    }

    #[test]
    fn velocity_edge_cases() {
        assert_eq!(
            uav_action_from_velocity(-100.0, 0.0, 20.0),
            Some([0.0, 1.0])
        );
        assert_eq!(uav_action_from_velocity(0.0, 0.0, 20.0), Some([0.0, 0.0]));
        assert_eq!(uav_action_from_velocity(-0.0, -0.0, 20.0), Some([0.0, 0.0]));
        assert_eq!(uav_action_from_velocity(f32::NAN, 1.0, 20.0), None);
        assert_eq!(uav_action_from_velocity(1.0, f32::INFINITY, 20.0), None);
        assert_eq!(uav_action_from_velocity(1.0, 1.0, 0.0), None);
        let (n, e) = vel(uav_velocity_setpoint(&LIM, [1.0 - 1e-12, 1.0]));
        let b = uav_action_from_velocity(n, e, 20.0).unwrap();
        assert!(b[0] < 1.0);
    }

    #[test]
    fn yaw_and_stored_heading_roundtrip() {
        for k in 0..=200 {
            let a0 = k as f64 / 200.0;
            let (dx, dy) = uav_displacement(&LIM, [a0, 1.0]);
            let h = stored_heading(dx, dy);
            let yaw = yaw_from_stored_heading(h);
            assert!((-PI as f32..=PI as f32).contains(&yaw), "{yaw}");
            // NED yaw is atan2(east, north) of the move.
            let ned = libm::atan2(dy, -dx) as f32;
            let dyaw = (yaw - ned).abs();
            assert!(
                dyaw < 1e-5 || (dyaw - 2.0 * PI as f32).abs() < 1e-5,
                "{a0}: {yaw} {ned}"
            );
            let back = heading_from_yaw(yaw);
            let dh = (back - h).abs();
            assert!(dh.min(2.0 * PI - dh) < 1e-6, "{h} -> {yaw} -> {back}");
        }
        // No move: yaw π, stored heading exactly 0.
        assert_eq!(yaw_from_stored_heading(0.0), PI as f32);
        assert_eq!(heading_from_yaw(core::f32::consts::PI), 0.0);
        for yaw in [-4.0f32, -PI as f32, 0.0, 1.0, 3.5, 100.0] {
            let h = heading_from_yaw(yaw);
            assert!((0.0..2.0 * PI).contains(&h), "{yaw} → {h}");
        }
        assert!(heading_from_yaw(f32::NAN).is_nan());
    }

    #[test]
    fn battery_fields_follow_the_contract() {
        assert_eq!(battery_fields(1.5e6, 1.5e6), (0, 100));
        let (hj, pct) = battery_fields(1.5e6 - 123_456.0, 1.5e6);
        assert_eq!((hj, pct), (1235, 92));
        assert!((energy_from_consumed(hj, 1.5e6) - (1.5e6 - 123_456.0)).abs() <= 50.0);
        assert_eq!(battery_fields(-2.0e5, 2.0e6), (22_000, 0));
        assert_eq!(battery_fields(f64::NAN, 2.0e6).1, 0);
    }

    #[test]
    fn slot_times() {
        assert_eq!(slot_time_ms(0, 10.0), 0);
        assert_eq!(slot_time_ms(1, 10.0), 10_000);
        assert_eq!(slot_time_ms(100, 10.0), 1_000_000);
        assert_eq!(slot_time_ms(usize::MAX, 10.0), u32::MAX);
    }

    #[test]
    fn type_masks_classify_like_px4() {
        assert_eq!(target_kind(TYPE_MASK_VELOCITY), TargetKind::Velocity);
        assert_eq!(target_kind(TYPE_MASK_VELOCITY_YAW), TargetKind::Velocity);
        assert_eq!(target_kind(TYPE_MASK_POSITION), TargetKind::Position);
        assert_eq!(target_kind(TYPE_MASK_POSITION_YAW), TargetKind::Position);
        // Position with velocity feed-forward (MAVSDK's position_velocity_ned: 0x0C00 | yaw).
        assert_eq!(target_kind(0x0800), TargetKind::Position);
        // Velocity + yaw rate (0x05C7).
        assert_eq!(target_kind(0x05C7), TargetKind::Velocity);
        // Acceleration only, everything ignored, half a pair.
        assert_eq!(target_kind(0x0C3F), TargetKind::Unsupported);
        assert_eq!(target_kind(0xFFFF), TargetKind::Unsupported);
        assert_eq!(target_kind(MASK_Y | MASK_VX), TargetKind::Unsupported);
    }

    #[test]
    fn px4_custom_modes() {
        // Values as PX4 and MAVSDK encode them.
        assert_eq!(Px4Mode::Offboard.custom_mode(), 6 << 16);
        assert_eq!(Px4Mode::Hold.custom_mode(), (4 << 16) | (3 << 24));
        assert_eq!(Px4Mode::Position.custom_mode(), 3 << 16);
        for m in Px4Mode::ALL {
            assert_eq!(Px4Mode::from_custom_mode(m.custom_mode()), Some(m));
            let (main, sub) = m.main_sub();
            assert_eq!(
                Px4Mode::from_set_mode(1.0, f32::from(main), f32::from(sub)),
                Some(m)
            );
        }
        // No custom-mode flag, unknown modes, fractions and NaN are refused.
        assert_eq!(Px4Mode::from_set_mode(0.0, 6.0, 0.0), None);
        assert_eq!(Px4Mode::from_set_mode(1.0, 9.0, 0.0), None);
        assert_eq!(Px4Mode::from_set_mode(1.0, 4.0, 9.0), None);
        assert_eq!(Px4Mode::from_set_mode(1.0, 6.5, 0.0), None);
        assert_eq!(Px4Mode::from_set_mode(f32::NAN, 6.0, 0.0), None);
        assert_eq!(
            Px4Mode::from_set_mode(129.0, 6.0, 0.0),
            Some(Px4Mode::Offboard)
        );
    }

    #[test]
    fn ids() {
        assert_eq!(vehicle_sysid(0), Some(1));
        assert_eq!(vehicle_sysid(MAX_VEHICLES - 1), Some(249));
        assert_eq!(vehicle_sysid(MAX_VEHICLES), None);
    }
}
