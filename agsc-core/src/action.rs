//! The action codec (docs/environment.md §2.4, §2.5).
//!
//! **UAV**: the policy emits `a ∈ [0,1]²` (an `f32` policy output widens exactly to the `f64` taken
//! here; replay files carry full `f64` actions). `a` is clipped to `[0,1]` (a non-finite component
//! becomes 0, i.e. a safe hover), then heading angle `θ = a0·2π`, speed `v = a1·v_max`, and the
//! requested displacement over the slot is `r = v·τ_move`, `(dx, dy) = (r·cos θ, r·sin θ)`.
//! `θ = 0` points to +x (south), `θ = π/2` to +y (east). If the target point leaves
//! `[0, max_x] × [0, max_y]` (inclusive) the whole move is **cancelled** (hover); it is not clipped.
//!
//! **Stored heading** (what observations report) is `(−atan2(dy, dx)) mod 2π`, the *negated*
//! action angle, with Python's floating-point `%`; a cancelled or zero move gives 0 (docs/environment.md §11.7).
//!
//! **UGV**: an index into the current node's candidate list; index 0 is "stay"; a candidate is
//! valid iff its road length is finite.

use core::f64::consts::PI;

/// The area and step size a UAV move is checked against.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavLimits {
    /// Area extent along x, m (rounded).
    pub max_x: f64,
    /// Area extent along y, m (rounded).
    pub max_y: f64,
    /// Maximum speed v_max, m/s.
    pub speed_max: f64,
    /// Slot duration τ_move, s.
    pub tau_move: f64,
}

impl UavLimits {
    /// Limits of a scenario.
    pub fn of(s: &crate::params::Scenario) -> UavLimits {
        UavLimits {
            max_x: s.max_x,
            max_y: s.max_y,
            speed_max: s.uav_speed_max,
            tau_move: s.tau_move,
        }
    }
}

/// The outcome of a UAV action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavMove {
    /// Applied displacement along x, m (0 if cancelled).
    pub dx: f64,
    /// Applied displacement along y, m (0 if cancelled).
    pub dy: f64,
    /// Speed used by the energy model, `|(dx, dy)|/τ_move`, m/s.
    pub speed: f64,
    /// New stored heading, rad.
    pub heading: f64,
    /// The requested move left the area and was cancelled.
    pub cancelled: bool,
}

/// Clips one action component to `[0, 1]`; NaN becomes 0.
#[inline]
pub fn clip_unit(a: f64) -> f64 {
    if a >= 1.0 {
        1.0
    } else if a > 0.0 {
        a
    } else {
        0.0
    }
}

/// Python's float `%` with a positive divisor (the result takes the divisor's sign).
#[inline]
fn py_mod(a: f64, m: f64) -> f64 {
    let r = libm::fmod(a, m);
    if r != 0.0 && r < 0.0 {
        r + m
    } else if r == 0.0 {
        0.0
    } else {
        r
    }
}

/// Stored heading of a displacement: `(−atan2(dy, dx)) mod 2π`; 0 for no move.
#[inline]
pub fn stored_heading(dx: f64, dy: f64) -> f64 {
    py_mod(-libm::atan2(dy, dx), 2.0 * PI)
}

/// Requested displacement of a UAV action, before the boundary rule.
#[inline]
pub fn uav_displacement(lim: &UavLimits, a: [f64; 2]) -> (f64, f64) {
    let a0 = clip_unit(a[0]);
    let a1 = clip_unit(a[1]);
    let theta = a0 * 2.0 * PI;
    let r = a1 * lim.speed_max * lim.tau_move;
    (r * libm::cos(theta), r * libm::sin(theta))
}

/// Applies a UAV action at position `(x, y)`.
pub fn uav_move(lim: &UavLimits, x: f64, y: f64, a: [f64; 2]) -> UavMove {
    let (mut dx, mut dy) = uav_displacement(lim, a);
    let (tx, ty) = (x + dx, y + dy);
    let inside = tx >= 0.0 && tx <= lim.max_x && ty >= 0.0 && ty <= lim.max_y;
    if !inside {
        dx = 0.0;
        dy = 0.0;
    }
    UavMove {
        dx,
        dy,
        speed: libm::sqrt(dx * dx + dy * dy) / lim.tau_move,
        heading: stored_heading(dx, dy),
        cancelled: !inside,
    }
}

/// The commanded velocity of a UAV action over the slot in the campus frame (vx southward, vy
/// eastward), m/s, before the boundary rule: `(v·cos θ, v·sin θ)` with `v = a1·v_max`.
pub fn uav_velocity(lim: &UavLimits, a: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = uav_displacement(lim, a);
    (dx / lim.tau_move, dy / lim.tau_move)
}

/// Why a UGV choice cannot be applied.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ActionError {
    /// The index is not below the number of candidates.
    OutOfRange {
        /// Given index.
        choice: usize,
        /// Number of candidates.
        n: usize,
    },
    /// The candidate is masked (unreachable: infinite road length).
    Masked {
        /// Given index.
        choice: usize,
    },
}

impl core::fmt::Display for ActionError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            ActionError::OutOfRange { choice, n } => {
                write!(f, "UGV choice {choice} is out of range (0..{n})")
            }
            ActionError::Masked { choice } => {
                write!(f, "UGV choice {choice} is masked (candidate unreachable)")
            }
        }
    }
}

impl core::error::Error for ActionError {}

/// One entry of a road-grid node's candidate list.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Candidate {
    /// Grid-node index of the destination.
    pub node: u32,
    /// Directed shortest-path road length, m (`+∞` = unreachable, masked).
    pub length: f64,
}

impl Candidate {
    /// A candidate is selectable iff its road length is finite.
    #[inline]
    pub fn valid(&self) -> bool {
        self.length.is_finite()
    }
}

/// Checks a UGV choice against a candidate list and returns the chosen candidate.
pub fn ugv_choice(candidates: &[Candidate], choice: usize) -> Result<Candidate, ActionError> {
    let c = *candidates.get(choice).ok_or(ActionError::OutOfRange {
        choice,
        n: candidates.len(),
    })?;
    if c.valid() {
        Ok(c)
    } else {
        Err(ActionError::Masked { choice })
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

    #[test]
    fn heading_convention() {
        // a0 = 0: +x (south), full speed 200 m.
        let m = uav_move(&LIM, 610.5, 836.0, [0.0, 1.0]);
        assert_eq!((m.dx, m.dy, m.heading, m.speed), (200.0, 0.0, 0.0, 20.0));
        // a0 = 0.25: +y (east); stored heading is the negated angle, 3π/2.
        let m = uav_move(&LIM, 610.5, 836.0, [0.25, 0.5]);
        assert!((m.dy - 100.0).abs() < 1e-12 && m.dx.abs() < 1e-12);
        assert_eq!(m.heading, 4.71238898038469);
        // a0 = 0.5: −x (north).
        let m = uav_move(&LIM, 610.5, 836.0, [0.5, 1.0]);
        assert!((m.dx + 200.0).abs() < 1e-12);
        assert!((m.heading - PI).abs() < 1e-12);
    }

    #[test]
    fn boundary_cancels_whole_move() {
        // From x = 10.5, 200 m north would reach −189.5: cancelled, hover.
        let m = uav_move(&LIM, 10.5, 836.0, [0.5, 1.0]);
        assert!(m.cancelled);
        assert_eq!((m.dx, m.dy, m.speed, m.heading), (0.0, 0.0, 0.0, 0.0));
        // Exactly onto the boundary is inside.
        let m = uav_move(&LIM, 200.0, 836.0, [0.5, 1.0]);
        assert!(!m.cancelled);
        assert!((m.dx + 200.0).abs() < 1e-9);
    }

    #[test]
    fn clipping_and_nan() {
        assert_eq!(clip_unit(-0.5), 0.0);
        assert_eq!(clip_unit(1.5), 1.0);
        assert_eq!(clip_unit(f64::NAN), 0.0);
        let m = uav_move(&LIM, 600.0, 800.0, [f64::NAN, f64::INFINITY]);
        assert_eq!((m.dx, m.dy), (200.0, 0.0));
        let m = uav_move(&LIM, 600.0, 800.0, [0.3, f64::NAN]);
        assert_eq!((m.dx, m.dy, m.speed), (0.0, 0.0, 0.0));
    }

    #[test]
    fn stored_heading_range() {
        assert_eq!(stored_heading(0.0, 0.0), 0.0);
        assert!((stored_heading(0.0, -1.0) - PI / 2.0).abs() < 1e-15);
        assert!((stored_heading(-1.0, 0.0) - PI).abs() < 1e-15);
        for k in 0..1000 {
            let t = k as f64 * 0.00628;
            let h = stored_heading(libm::cos(t), libm::sin(t));
            assert!((0.0..=2.0 * PI).contains(&h));
        }
    }

    #[test]
    fn ugv_choices() {
        let c = [
            Candidate {
                node: 3,
                length: 0.0,
            },
            Candidate {
                node: 5,
                length: 105.7,
            },
            Candidate {
                node: 8,
                length: f64::INFINITY,
            },
        ];
        assert_eq!(ugv_choice(&c, 1).unwrap().node, 5);
        assert_eq!(ugv_choice(&c, 2), Err(ActionError::Masked { choice: 2 }));
        assert_eq!(
            ugv_choice(&c, 3),
            Err(ActionError::OutOfRange { choice: 3, n: 3 })
        );
    }

    #[test]
    fn velocity_matches_displacement() {
        let (vx, vy) = uav_velocity(&LIM, [0.25, 0.5]);
        assert!(vx.abs() < 1e-12 && (vy - 10.0).abs() < 1e-12);
    }
}
