//! The number conversions of the SITL contract (`docs/mavlink.md`), free of MAVLink types and I/O.
//!
//! Both directions are here so that tests (and scripted clients) can check that what the server
//! decodes is what an agent encoded:
//!
//! * UAV action `a ∈ [0,1]²` ↔ NED velocity setpoint `(v_north, v_east)` in `f32`;
//! * UGV candidate choice ↔ NED position of the chosen road-grid node;
//! * stored heading ↔ `ATTITUDE.yaw`;
//! * remaining energy ↔ `BATTERY_STATUS` (`energy_consumed` in hJ, `battery_remaining` in %);
//! * slot index ↔ `time_boot_ms`.

use core::f64::consts::PI;

use agsc_core::action::{self, Candidate, UavLimits};
use agsc_core::frame::NedFrame;

use crate::sim::campus::GridNode;

/// How close (m) a UGV position setpoint must be to a candidate's node to select it.
pub const UGV_TARGET_RADIUS_M: f64 = 1.0;

/// `time_boot_ms` of slot `t` with slot length `tau` seconds: `t·τ·1000`, saturating at `u32::MAX`.
pub fn slot_time_ms(t: usize, tau: f64) -> u32 {
    let ms = (t as f64 * tau * 1000.0).round();
    if ms >= u32::MAX as f64 {
        u32::MAX
    } else if ms > 0.0 {
        ms as u32
    } else {
        0
    }
}

/// The NED velocity setpoint `(v_north, v_east)` (m/s, `f32` as on the wire) an agent sends for
/// UAV action `a`: campus `(v·cos θ, v·sin θ)` with `θ = a0·2π`, `v = a1·v_max`, as NED
/// `(−v·cos θ, v·sin θ)`.
pub fn uav_velocity_setpoint(lim: &UavLimits, a: [f64; 2]) -> [f32; 2] {
    let (vx, vy) = action::uav_velocity(lim, a);
    let [n, e] = NedFrame::velocity_to_ned(vx, vy);
    [n as f32, e as f32]
}

/// The UAV action of a NED velocity setpoint: `θ = atan2(v_east, −v_north) mod 2π` (the campus
/// angle from +x/south towards +y/east), `a0 = θ/2π`, `a1 = min(|v|/v_max, 1)`.
///
/// A zero velocity gives `(0, 0)`. A non-finite component, or a non-positive `v_max`, gives `None`:
/// the caller treats that as hover.
pub fn uav_action_from_velocity(v_north: f32, v_east: f32, v_max: f64) -> Option<[f64; 2]> {
    let (n, e) = (f64::from(v_north), f64::from(v_east));
    if !n.is_finite() || !e.is_finite() || v_max.is_nan() || v_max <= 0.0 {
        return None;
    }
    // Campus velocity: x southward = −north, y eastward = east.
    let (vx, vy) = (-n, e);
    let speed = vx.hypot(vy);
    if speed == 0.0 {
        return Some([0.0, 0.0]);
    }
    let mut theta = vy.atan2(vx);
    if theta < 0.0 {
        theta += 2.0 * PI;
    }
    // atan2 of a tiny negative vy can round θ + 2π up to exactly 2π: that is θ = 0.
    let a0 = theta / (2.0 * PI);
    let a0 = if a0 >= 1.0 { 0.0 } else { a0 };
    Some([a0, (speed / v_max).min(1.0)])
}

/// `ATTITUDE.yaw` (rad, in `(−π, π]`) of a vehicle whose stored heading is `h`.
///
/// A vehicle that moved along campus angle θ has stored heading `h = (−θ) mod 2π` and NED yaw
/// `π − θ`; in MAVLink's range that is `h − π` for `h > 0` and `π` for `h = 0` (θ = 0, due south,
/// or no move).
pub fn yaw_from_stored_heading(h: f64) -> f32 {
    if h > 0.0 && h.is_finite() {
        (h - PI) as f32
    } else {
        PI as f32
    }
}

/// The stored heading an agent recovers from `ATTITUDE.yaw`: `(yaw − π) mod 2π`.
pub fn stored_heading_from_yaw(yaw: f32) -> f64 {
    let r = (f64::from(yaw) - PI).rem_euclid(2.0 * PI);
    // rem_euclid can return exactly 2π for a tiny negative argument.
    if r >= 2.0 * PI {
        0.0
    } else {
        r
    }
}

/// `BATTERY_STATUS` fields of a vehicle with `energy` J left of `e0` J:
/// `energy_consumed = round((E0 − E)/100)` hJ and `battery_remaining = round(100·E/E0)` clamped to
/// `0..=100` %.
pub fn battery_fields(energy: f64, e0: f64) -> (i32, i8) {
    let used_hj = ((e0 - energy) / 100.0).round();
    let used_hj = if used_hj.is_nan() {
        0
    } else {
        used_hj.clamp(i32::MIN as f64, i32::MAX as f64) as i32
    };
    let pct = if e0 > 0.0 {
        (100.0 * energy / e0).round()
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

/// The remaining energy (J) an agent recovers from `energy_consumed` (hJ): `E0 − 100·hJ`.
pub fn energy_from_consumed(energy_consumed_hj: i32, e0: f64) -> f64 {
    e0 - 100.0 * f64::from(energy_consumed_hj)
}

/// What a UGV position setpoint selects among the current node's candidates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UgvTarget {
    /// Candidate `j` (selectable).
    Choice(usize),
    /// Candidate `j`'s node is the target, but the candidate is masked: the UGV stays.
    Masked(usize),
    /// No candidate node lies within [`UGV_TARGET_RADIUS_M`] of the target: the UGV stays.
    NotACandidate,
    /// The target has a non-finite coordinate: the UGV stays.
    Invalid,
}

impl UgvTarget {
    /// The candidate index to step with: the choice, or 0 ("stay") for everything else.
    pub fn choice_or_stay(self) -> usize {
        match self {
            UgvTarget::Choice(j) => j,
            _ => 0,
        }
    }
}

/// The NED position setpoint `(north, east)` (m, `f32`) of grid node `node`.
pub fn ugv_target_setpoint(node: &GridNode) -> [f32; 2] {
    let [n, e, _] = NedFrame::CAMPUS_CORNER.campus_to_ned(node.x, node.y, 0.0);
    [n as f32, e as f32]
}

/// Maps a UGV position setpoint `(north, east)` to the candidate whose grid node is nearest to it,
/// if that node lies within [`UGV_TARGET_RADIUS_M`]. `mask[j]` says whether candidate `j` may be
/// chosen now.
pub fn ugv_choice_from_target(
    north: f32,
    east: f32,
    candidates: &[Candidate],
    mask: &[bool],
    grid: &[GridNode],
) -> UgvTarget {
    let (n, e) = (f64::from(north), f64::from(east));
    if !n.is_finite() || !e.is_finite() {
        return UgvTarget::Invalid;
    }
    let [x, y, _] = NedFrame::CAMPUS_CORNER.ned_to_campus(n, e, 0.0);
    let mut best: Option<(f64, usize)> = None;
    for (j, c) in candidates.iter().enumerate() {
        let Some(node) = grid.get(c.node as usize) else {
            continue;
        };
        let d = (node.x - x).hypot(node.y - y);
        if d <= UGV_TARGET_RADIUS_M && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, j));
        }
    }
    match best {
        None => UgvTarget::NotACandidate,
        Some((_, j)) if mask.get(j).copied().unwrap_or(false) => UgvTarget::Choice(j),
        Some((_, j)) => UgvTarget::Masked(j),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: UavLimits = UavLimits {
        max_x: 1221.0,
        max_y: 1672.0,
        speed_max: 20.0,
        tau_move: 10.0,
    };

    /// The displacement two actions request differs by at most `tol` metres.
    fn same_move(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        let (ax, ay) = action::uav_displacement(&LIM, a);
        let (bx, by) = action::uav_displacement(&LIM, b);
        (ax - bx).hypot(ay - by) <= tol
    }

    #[test]
    fn velocity_setpoint_roundtrips_the_action() {
        // A grid over [0,1)² plus the edges; f32 on the wire keeps a to ~1e-7.
        let mut worst = [0.0f64; 2];
        for i in 0..=100 {
            for j in 1..=20 {
                let a = [i as f64 / 100.0 * 0.999_999, j as f64 / 20.0];
                let [n, e] = uav_velocity_setpoint(&LIM, a);
                let b = uav_action_from_velocity(n, e, LIM.speed_max).unwrap();
                // a0 is an angle: compare on the circle.
                let d0 = (a[0] - b[0]).abs();
                let d0 = d0.min(1.0 - d0);
                worst[0] = worst[0].max(d0);
                worst[1] = worst[1].max((a[1] - b[1]).abs());
                assert!(d0 < 1e-6 && (a[1] - b[1]).abs() < 1e-6, "{a:?} -> {b:?}");
                assert!((0.0..1.0).contains(&b[0]) && (0.0..=1.0).contains(&b[1]));
            }
        }
        // The bound is not vacuous: f32 rounding does show up.
        assert!(worst[0] > 0.0 || worst[1] > 0.0);
    }

    #[test]
    fn velocity_directions_follow_the_frames() {
        // a0 = 0: south = −north.
        let [n, e] = uav_velocity_setpoint(&LIM, [0.0, 1.0]);
        assert_eq!((n, e), (-20.0, 0.0));
        // a0 = 0.25: east.
        let [n, e] = uav_velocity_setpoint(&LIM, [0.25, 0.5]);
        assert!(n.abs() < 1e-6 && (e - 10.0).abs() < 1e-6);
        // North at 10 m/s is θ = π: a = (0.5, 0.5).
        assert_eq!(uav_action_from_velocity(10.0, 0.0, 20.0), Some([0.5, 0.5]));
        // West is θ = 3π/2.
        let a = uav_action_from_velocity(0.0, -20.0, 20.0).unwrap();
        assert!((a[0] - 0.75).abs() < 1e-12 && a[1] == 1.0);
    }

    #[test]
    fn velocity_edge_cases() {
        // Too fast is clipped to v_max.
        assert_eq!(
            uav_action_from_velocity(-100.0, 0.0, 20.0),
            Some([0.0, 1.0])
        );
        // Zero is hover with heading 0.
        assert_eq!(uav_action_from_velocity(0.0, 0.0, 20.0), Some([0.0, 0.0]));
        assert_eq!(uav_action_from_velocity(-0.0, -0.0, 20.0), Some([0.0, 0.0]));
        // Non-finite is refused.
        assert_eq!(uav_action_from_velocity(f32::NAN, 1.0, 20.0), None);
        assert_eq!(uav_action_from_velocity(1.0, f32::INFINITY, 20.0), None);
        assert_eq!(uav_action_from_velocity(1.0, 1.0, 0.0), None);
        // Heading just below 2π stays below 1 (or wraps to exactly 0), never reaches 1.
        let [n, e] = uav_velocity_setpoint(&LIM, [1.0 - 1e-12, 1.0]);
        let b = uav_action_from_velocity(n, e, 20.0).unwrap();
        assert!(b[0] < 1.0);
        assert!(same_move([1.0 - 1e-12, 1.0], b, 1e-4));
    }

    #[test]
    fn yaw_and_stored_heading_roundtrip() {
        for k in 0..=200 {
            let a0 = k as f64 / 200.0;
            let (dx, dy) = action::uav_displacement(&LIM, [a0, 1.0]);
            let h = action::stored_heading(dx, dy);
            let yaw = yaw_from_stored_heading(h);
            assert!((-PI as f32..=PI as f32).contains(&yaw), "{yaw}");
            // NED yaw is atan2(east, north) of the move.
            let ned = (dy).atan2(-dx) as f32;
            let dyaw = (yaw - ned).abs();
            assert!(
                dyaw < 1e-5 || (dyaw - 2.0 * PI as f32).abs() < 1e-5,
                "{a0}: {yaw} {ned}"
            );
            let back = stored_heading_from_yaw(yaw);
            let dh = (back - h).abs();
            assert!(dh.min(2.0 * PI - dh) < 1e-6, "{h} -> {yaw} -> {back}");
        }
        // No move: yaw π, stored heading 0.
        assert_eq!(yaw_from_stored_heading(0.0), PI as f32);
        assert!(stored_heading_from_yaw(PI as f32) < 1e-6);
    }

    #[test]
    fn battery_fields_follow_the_contract() {
        assert_eq!(battery_fields(1.5e6, 1.5e6), (0, 100));
        // 123 456 J used: 1235 hJ (rounded), 91.77 % left.
        let (hj, pct) = battery_fields(1.5e6 - 123_456.0, 1.5e6);
        assert_eq!((hj, pct), (1235, 92));
        assert!((energy_from_consumed(hj, 1.5e6) - (1.5e6 - 123_456.0)).abs() <= 50.0);
        // Negative energy: more than E0 used, 0 % left.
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

    fn node(x: f64, y: f64) -> GridNode {
        GridNode {
            osm_id: 0,
            graph_index: 0,
            x,
            y,
        }
    }

    #[test]
    fn ugv_targets_map_to_candidates() {
        let grid = [node(100.0, 200.0), node(300.0, 200.0), node(100.0, 400.0)];
        let cands = [
            Candidate {
                node: 0,
                length: 0.0,
            },
            Candidate {
                node: 1,
                length: 210.0,
            },
            Candidate {
                node: 2,
                length: f64::INFINITY,
            },
        ];
        let mask = [true, true, false];
        for (j, c) in cands.iter().enumerate() {
            let [n, e] = ugv_target_setpoint(&grid[c.node as usize]);
            let want = if mask[j] {
                UgvTarget::Choice(j)
            } else {
                UgvTarget::Masked(j)
            };
            assert_eq!(ugv_choice_from_target(n, e, &cands, &mask, &grid), want);
        }
        // Node 1 is at NED (−300, 200); 0.9 m off still selects it, 1.1 m off does not.
        assert_eq!(
            ugv_choice_from_target(-300.9, 200.0, &cands, &mask, &grid),
            UgvTarget::Choice(1)
        );
        assert_eq!(
            ugv_choice_from_target(-300.0, 201.1, &cands, &mask, &grid),
            UgvTarget::NotACandidate
        );
        assert_eq!(
            ugv_choice_from_target(f32::NAN, 0.0, &cands, &mask, &grid),
            UgvTarget::Invalid
        );
        assert_eq!(UgvTarget::Masked(2).choice_or_stay(), 0);
        assert_eq!(UgvTarget::Choice(1).choice_or_stay(), 1);
    }
}
