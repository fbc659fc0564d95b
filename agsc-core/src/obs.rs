//! The observation layout and builder (docs/environment.md §6), shared by the simulator and the vehicles.
//!
//! Every agent observes a vector of the same layout:
//!
//! ```text
//! [ uav_0 .. uav_{U-1} : (x/max_x, y/max_y, heading/2π, energy/E0_uav)
//!   ugv_0 .. ugv_{G-1} : (x/max_x, y/max_y, heading/2π, energy/E0_ugv)
//!   poi_0 .. poi_{I-1} : (x/max_x, y/max_y, data/D0) ]            dim = 4U + 4G + 3I
//! ```
//!
//! Partial observability: an entity whose **3-D** distance from the observer is greater than
//! `obs_range` has its whole entry set to zeros; equality counts as visible. PoIs and UGVs sit at
//! z = 0, UAVs at their altitude. The observer itself is always at distance 0.
//!
//! Entries are computed in `f64` and rounded once to `f32`, as the reference does.
//!
//! **Unknown entities.** Onboard, a teammate or PoI whose telemetry is stale or invalid is passed
//! with a NaN coordinate: NaN distances compare false against the range, so the entity is "not
//! visible" (zeros), exactly as if it were out of range.

use crate::params::Scenario;

/// Index arithmetic of the observation vector.
///
/// # Shapes
/// `dim() = 4·num_uav + 4·num_ugv + 3·num_poi`; UAV u at `uav(u)..uav(u)+4`, UGV g at
/// `ugv(g)..ugv(g)+4`, PoI i at `poi(i)..poi(i)+3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ObsLayout {
    /// Number of UAVs U.
    pub num_uav: usize,
    /// Number of UGVs G.
    pub num_ugv: usize,
    /// Number of PoIs I.
    pub num_poi: usize,
}

/// Width of a vehicle entry.
pub const VEHICLE_ENTRY: usize = 4;
/// Width of a PoI entry.
pub const POI_ENTRY: usize = 3;

impl ObsLayout {
    /// The layout of a scenario.
    pub fn of(s: &Scenario) -> ObsLayout {
        ObsLayout {
            num_uav: s.num_uav,
            num_ugv: s.num_ugv,
            num_poi: s.num_poi,
        }
    }

    /// Number of agents U + G.
    #[inline]
    pub fn num_agents(&self) -> usize {
        self.num_uav + self.num_ugv
    }

    /// Observation dimension 4U + 4G + 3I.
    #[inline]
    pub fn dim(&self) -> usize {
        VEHICLE_ENTRY * (self.num_uav + self.num_ugv) + POI_ENTRY * self.num_poi
    }

    /// Offset of UAV `u`'s entry.
    #[inline]
    pub fn uav(&self, u: usize) -> usize {
        VEHICLE_ENTRY * u
    }

    /// Offset of UGV `g`'s entry.
    #[inline]
    pub fn ugv(&self, g: usize) -> usize {
        VEHICLE_ENTRY * (self.num_uav + g)
    }

    /// Offset of PoI `i`'s entry.
    #[inline]
    pub fn poi(&self, i: usize) -> usize {
        VEHICLE_ENTRY * (self.num_uav + self.num_ugv) + POI_ENTRY * i
    }
}

/// The normalisers and the radius the builder needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObsParams {
    /// Layout.
    pub layout: ObsLayout,
    /// x normaliser (rounded extent), m.
    pub max_x: f64,
    /// y normaliser, m.
    pub max_y: f64,
    /// UAV energy normaliser E0^u, J.
    pub uav_energy0: f64,
    /// UGV energy normaliser E0^g, J.
    pub ugv_energy0: f64,
    /// PoI data normaliser D0, bits.
    pub poi_data0: f64,
    /// Visibility radius on 3-D distance, m.
    pub obs_range: f64,
}

impl ObsParams {
    /// The parameters of a scenario.
    pub fn of(s: &Scenario) -> ObsParams {
        ObsParams {
            layout: ObsLayout::of(s),
            max_x: s.max_x,
            max_y: s.max_y,
            uav_energy0: s.uav_energy0,
            ugv_energy0: s.ugv_energy0,
            poi_data0: s.poi_data0,
            obs_range: s.obs_range,
        }
    }
}

/// State of one vehicle as the observation sees it.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct VehicleState {
    /// Campus x (southward), m.
    pub x: f64,
    /// Campus y (eastward), m.
    pub y: f64,
    /// Height, m (UAV altitude, 0 for UGVs).
    pub z: f64,
    /// Stored heading, rad, in [0, 2π) (see [`crate::action`]).
    pub heading: f64,
    /// Remaining energy, J (may be negative: energy never limits).
    pub energy: f64,
}

/// State of one PoI (z = 0).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PoiState {
    /// Campus x, m.
    pub x: f64,
    /// Campus y, m.
    pub y: f64,
    /// Remaining data, bits.
    pub data: f64,
}

/// Everything an observation is built from.
#[derive(Clone, Copy, Debug)]
pub struct WorldView<'a> {
    /// UAVs in agent order.
    pub uavs: &'a [VehicleState],
    /// UGVs in agent order.
    pub ugvs: &'a [VehicleState],
    /// PoIs in id order.
    pub pois: &'a [PoiState],
}

/// Why an observation could not be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ObsError {
    /// The output buffer length differs from the layout's dimension.
    BufferSize {
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// The world view's entity counts differ from the layout.
    Dimensions {
        /// Which entity kind.
        what: &'static str,
        /// Count in the layout.
        expected: usize,
        /// Count in the view.
        got: usize,
    },
    /// The observer index is not an agent of the layout.
    NoSuchAgent {
        /// Given agent index.
        agent: usize,
        /// Number of agents.
        agents: usize,
    },
}

impl core::fmt::Display for ObsError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            ObsError::BufferSize { expected, got } => {
                write!(
                    f,
                    "observation buffer has {got} floats, the layout needs {expected}"
                )
            }
            ObsError::Dimensions {
                what,
                expected,
                got,
            } => write!(f, "world view has {got} {what}, the layout has {expected}"),
            ObsError::NoSuchAgent { agent, agents } => {
                write!(
                    f,
                    "agent {agent} does not exist (the layout has {agents} agents)"
                )
            }
        }
    }
}

impl core::error::Error for ObsError {}

/// `sqrt(d2) <= range` (the reference's `norm <= obs_range`; NaN is invisible), deciding on the
/// squared distance unless it lies within 1e-12 (relative) of `range²`, where the correctly
/// rounded sqrt settles it exactly.
#[inline]
fn visible(d2: f64, range2_lo: f64, range2_hi: f64, range: f64) -> bool {
    if d2 < range2_lo {
        true
    } else if d2 > range2_hi {
        false
    } else {
        libm::sqrt(d2) <= range
    }
}

/// Builds agent `agent`'s observation (agent index: UAVs `0..U`, then UGVs `U..U+G`) into `out`.
///
/// # Shapes
/// `view.uavs.len() == U`, `view.ugvs.len() == G`, `view.pois.len() == I`,
/// `out.len() == 4U + 4G + 3I`.
pub fn build_observation(
    p: &ObsParams,
    view: &WorldView<'_>,
    agent: usize,
    out: &mut [f32],
) -> Result<(), ObsError> {
    let l = p.layout;
    check_counts(&l, view)?;
    if out.len() != l.dim() {
        return Err(ObsError::BufferSize {
            expected: l.dim(),
            got: out.len(),
        });
    }
    if agent >= l.num_agents() {
        return Err(ObsError::NoSuchAgent {
            agent,
            agents: l.num_agents(),
        });
    }
    write_observations(p, view, None, agent..agent + 1, out);
    Ok(())
}

/// Builds every agent's observation into `out`, agent-major. Identical, entry for entry, to
/// calling [`build_observation`] per agent (it is the same code), but each entity's normalised
/// entry is computed once for all its observers.
///
/// # Shapes
/// `out.len() == (U + G)·(4U + 4G + 3I)`; agent k's observation at `k·dim..(k+1)·dim`.
pub fn build_all_observations(
    p: &ObsParams,
    view: &WorldView<'_>,
    out: &mut [f32],
) -> Result<(), ObsError> {
    let l = p.layout;
    check_counts(&l, view)?;
    let need = l.num_agents() * l.dim();
    if out.len() != need {
        return Err(ObsError::BufferSize {
            expected: need,
            got: out.len(),
        });
    }
    write_observations(p, view, None, 0..l.num_agents(), out);
    Ok(())
}

/// Squared 3-D distance from a vehicle to a PoI (z = 0), the one formula every PoI distance in
/// the simulator and the builder uses.
#[inline]
pub fn poi_distance_sq(v: &VehicleState, poi: &PoiState) -> f64 {
    let (dx, dy) = (poi.x - v.x, poi.y - v.y);
    dx * dx + dy * dy + v.z * v.z
}

/// Fills `out[k·I + i]` with [`poi_distance_sq`] of agent k (UAVs first) to PoI i.
///
/// # Shapes
/// `out.len() == (U + G)·I`.
pub fn poi_distances_sq(view: &WorldView<'_>, out: &mut [f64]) -> Result<(), ObsError> {
    let np = view.pois.len();
    let need = (view.uavs.len() + view.ugvs.len()) * np;
    if out.len() != need {
        return Err(ObsError::BufferSize {
            expected: need,
            got: out.len(),
        });
    }
    for (v, row) in view
        .uavs
        .iter()
        .chain(view.ugvs)
        .zip(out.chunks_exact_mut(np.max(1)))
    {
        for (d, poi) in row.iter_mut().zip(view.pois) {
            *d = poi_distance_sq(v, poi);
        }
    }
    Ok(())
}

/// [`build_all_observations`] reusing the squared PoI distances of [`poi_distances_sq`] for the
/// same view (the simulator has them from the collection step): the same numbers, without
/// recomputing them.
///
/// # Shapes
/// As [`build_all_observations`], plus `poi_d2.len() == (U + G)·I`.
pub fn build_all_observations_with_distances(
    p: &ObsParams,
    view: &WorldView<'_>,
    poi_d2: &[f64],
    out: &mut [f32],
) -> Result<(), ObsError> {
    let l = p.layout;
    check_counts(&l, view)?;
    if poi_d2.len() != l.num_agents() * l.num_poi {
        return Err(ObsError::Dimensions {
            what: "PoI distances",
            expected: l.num_agents() * l.num_poi,
            got: poi_d2.len(),
        });
    }
    let need = l.num_agents() * l.dim();
    if out.len() != need {
        return Err(ObsError::BufferSize {
            expected: need,
            got: out.len(),
        });
    }
    write_observations(p, view, Some(poi_d2), 0..l.num_agents(), out);
    Ok(())
}

/// Position of agent `k` (UAVs first).
#[inline]
fn agent_pos(view: &WorldView<'_>, k: usize) -> (f64, f64, f64) {
    let nu = view.uavs.len();
    let v = if k < nu {
        &view.uavs[k]
    } else {
        &view.ugvs[k - nu]
    };
    (v.x, v.y, v.z)
}

/// Writes the observations of `agents` (checked: counts, range, `out.len() = agents.len()·dim`).
fn write_observations(
    p: &ObsParams,
    view: &WorldView<'_>,
    poi_d2: Option<&[f64]>,
    agents: core::ops::Range<usize>,
    out: &mut [f32],
) {
    let l = p.layout;
    let dim = l.dim();
    let r = p.obs_range;
    let (r2_lo, r2_hi) = (r * r * (1.0 - 1e-12), r * r * (1.0 + 1e-12));
    let two_pi = 2.0 * core::f64::consts::PI;
    let vehicles = view
        .uavs
        .iter()
        .map(|v| (v, p.uav_energy0))
        .chain(view.ugvs.iter().map(|v| (v, p.ugv_energy0)));
    for (e, (v, e0)) in vehicles.enumerate() {
        let off = VEHICLE_ENTRY * e;
        let mut entry: Option<[f32; VEHICLE_ENTRY]> = None;
        for (row, k) in agents.clone().enumerate() {
            let (mx, my, mz) = agent_pos(view, k);
            let (dx, dy, dz) = (v.x - mx, v.y - my, v.z - mz);
            let slot = &mut out[row * dim + off..row * dim + off + VEHICLE_ENTRY];
            if visible(dx * dx + dy * dy + dz * dz, r2_lo, r2_hi, r) {
                let values = *entry.get_or_insert_with(|| {
                    [
                        (v.x / p.max_x) as f32,
                        (v.y / p.max_y) as f32,
                        (v.heading / two_pi) as f32,
                        (v.energy / e0) as f32,
                    ]
                });
                slot.copy_from_slice(&values);
            } else {
                slot.fill(0.0);
            }
        }
    }
    let base = l.poi(0);
    let np = view.pois.len();
    for (row, k) in agents.enumerate() {
        let me = if k < view.uavs.len() {
            &view.uavs[k]
        } else {
            &view.ugvs[k - view.uavs.len()]
        };
        let poi_out = &mut out[row * dim + base..(row + 1) * dim];
        // Most PoIs are out of range: clear the block once, then write the visible entries.
        poi_out.fill(0.0);
        for (i, (poi, slot)) in view
            .pois
            .iter()
            .zip(poi_out.chunks_exact_mut(POI_ENTRY))
            .enumerate()
        {
            let d2 = match poi_d2 {
                Some(d) => d[k * np + i],
                None => poi_distance_sq(me, poi),
            };
            if visible(d2, r2_lo, r2_hi, r) {
                slot[0] = (poi.x / p.max_x) as f32;
                slot[1] = (poi.y / p.max_y) as f32;
                slot[2] = (poi.data / p.poi_data0) as f32;
            }
        }
    }
}

fn check_counts(l: &ObsLayout, view: &WorldView<'_>) -> Result<(), ObsError> {
    let pairs = [
        ("UAVs", l.num_uav, view.uavs.len()),
        ("UGVs", l.num_ugv, view.ugvs.len()),
        ("PoIs", l.num_poi, view.pois.len()),
    ];
    for (what, expected, got) in pairs {
        if expected != got {
            return Err(ObsError::Dimensions {
                what,
                expected,
                got,
            });
        }
    }
    Ok(())
}

/// The centralised-critic state: the element-wise maximum over the agents' observations.
///
/// Masked entries are 0 and visible entries exact, so this is the union of what the agents see.
///
/// # Shapes
/// `all.len() == K·dim` with `K ≥ 1`, `out.len() == dim` with `dim > 0`.
pub fn union_state(all: &[f32], out: &mut [f32]) -> Result<(), ObsError> {
    let dim = out.len();
    if dim == 0 || all.len() < dim || all.len() % dim != 0 {
        return Err(ObsError::BufferSize {
            expected: dim,
            got: all.len(),
        });
    }
    out.copy_from_slice(&all[..dim]);
    for obs in all.chunks_exact(dim).skip(1) {
        for (o, &v) in out.iter_mut().zip(obs) {
            if v > *o {
                *o = v;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Campus, Scenario};

    fn world() -> ([VehicleState; 2], [VehicleState; 2], [PoiState; 3]) {
        let uav = VehicleState {
            x: 100.0,
            y: 100.0,
            z: 50.0,
            heading: core::f64::consts::PI,
            energy: 1.5e6,
        };
        let ugv = VehicleState {
            x: 100.0,
            y: 400.0,
            z: 0.0,
            heading: 0.0,
            energy: 1.0e6,
        };
        let pois = [
            PoiState {
                x: 100.0,
                y: 100.0,
                data: 2e9,
            },
            // horizontal 301.127 m from the UAV: 3-D distance just inside 305.25
            PoiState {
                x: 100.0,
                y: 401.0,
                data: 1e9,
            },
            PoiState {
                x: 1000.0,
                y: 1000.0,
                data: 0.0,
            },
        ];
        ([uav, uav], [ugv, ugv], pois)
    }

    fn params() -> ObsParams {
        let mut p = ObsParams::of(&Scenario::reference(Campus::Purdue));
        p.layout.num_poi = 3;
        p
    }

    #[test]
    fn layout_offsets() {
        let l = ObsLayout::of(&Scenario::reference(Campus::Ncsu));
        assert_eq!(l.dim(), 316);
        assert_eq!(
            (l.uav(1), l.ugv(0), l.ugv(1), l.poi(0), l.poi(99)),
            (4, 8, 12, 16, 313)
        );
    }

    #[test]
    fn visibility_and_values() {
        let (u, g, pois) = world();
        let view = WorldView {
            uavs: &u,
            ugvs: &g,
            pois: &pois,
        };
        let p = params();
        let mut out = [9.0f32; 4 * 4 + 3 * 3];
        build_observation(&p, &view, 0, &mut out).unwrap();
        assert_eq!(
            &out[0..4],
            &[(100.0 / 1221.0) as f32, (100.0 / 1672.0) as f32, 0.5, 1.0]
        );
        // UGV at 3-D distance sqrt(300² + 50²) = 304.14 ≤ 305.25: visible.
        assert_eq!(out[8 + 3], 0.5);
        assert_eq!(
            &out[16..19],
            &[(100.0 / 1221.0) as f32, (100.0 / 1672.0) as f32, 1.0]
        );
        // PoI 1: sqrt(301² + 50²) = 305.12: visible, half its data left.
        assert_eq!(out[19 + 2], 0.5);
        assert_eq!(&out[22..25], &[0.0, 0.0, 0.0]);
        // From the UGV (z = 0), the UAV at 3-D distance 304.14 is visible and PoI 0 at 300 m too.
        build_observation(&p, &view, 2, &mut out).unwrap();
        assert_ne!(out[0], 0.0);
        assert_ne!(out[16], 0.0);
    }

    #[test]
    fn nan_entity_is_invisible() {
        let (mut u, g, pois) = world();
        u[1].x = f64::NAN;
        let view = WorldView {
            uavs: &u,
            ugvs: &g,
            pois: &pois,
        };
        let mut out = [1.0f32; 25];
        build_observation(&params(), &view, 0, &mut out).unwrap();
        assert_eq!(&out[4..8], &[0.0; 4]);
        assert!(out.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn errors() {
        let (u, g, pois) = world();
        let view = WorldView {
            uavs: &u,
            ugvs: &g,
            pois: &pois,
        };
        let p = params();
        let mut short = [0.0f32; 24];
        assert_eq!(
            build_observation(&p, &view, 0, &mut short),
            Err(ObsError::BufferSize {
                expected: 25,
                got: 24
            })
        );
        let mut out = [0.0f32; 25];
        assert_eq!(
            build_observation(&p, &view, 4, &mut out),
            Err(ObsError::NoSuchAgent {
                agent: 4,
                agents: 4
            })
        );
        let view2 = WorldView {
            uavs: &u[..1],
            ugvs: &g,
            pois: &pois,
        };
        assert!(matches!(
            build_observation(&p, &view2, 0, &mut out),
            Err(ObsError::Dimensions { what: "UAVs", .. })
        ));
    }

    #[test]
    fn visibility_at_the_exact_range() {
        let p = params();
        // A PoI at exactly obs_range horizontally from a UGV (z = 0) is visible; one ulp beyond is not.
        let r = p.obs_range;
        let (u, mut g, _) = world();
        g[0] = VehicleState {
            x: 0.0,
            y: 0.0,
            ..g[0]
        };
        for (y, want) in [
            (r, true),
            (r + 1e-9, false),
            (r - 1e-9, true),
            (f64::NAN, false),
        ] {
            let pois = [PoiState {
                x: 0.0,
                y,
                data: 1.0,
            }; 3];
            let view = WorldView {
                uavs: &u,
                ugvs: &g,
                pois: &pois,
            };
            let mut out = [0.0f32; 25];
            build_observation(&p, &view, 2, &mut out).unwrap();
            assert_eq!(out[18] != 0.0, want, "y = {y}");
        }
    }

    #[test]
    fn all_agents_equal_one_by_one() {
        let (u, g, pois) = world();
        let view = WorldView {
            uavs: &u,
            ugvs: &g,
            pois: &pois,
        };
        let p = params();
        let mut all = [7.0f32; 4 * 25];
        build_all_observations(&p, &view, &mut all).unwrap();
        for k in 0..4 {
            let mut one = [5.0f32; 25];
            build_observation(&p, &view, k, &mut one).unwrap();
            assert_eq!(&all[k * 25..(k + 1) * 25], &one);
        }
        assert!(build_all_observations(&p, &view, &mut all[..99]).is_err());
    }

    #[test]
    fn precomputed_distances_give_the_same_observations() {
        let (u, g, pois) = world();
        let view = WorldView {
            uavs: &u,
            ugvs: &g,
            pois: &pois,
        };
        let p = params();
        let mut d2 = [0.0f64; 12];
        poi_distances_sq(&view, &mut d2).unwrap();
        assert_eq!(d2[0], 2500.0);
        let (mut a, mut b) = ([1.0f32; 100], [2.0f32; 100]);
        build_all_observations(&p, &view, &mut a).unwrap();
        build_all_observations_with_distances(&p, &view, &d2, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(build_all_observations_with_distances(&p, &view, &d2[..11], &mut b).is_err());
        assert!(poi_distances_sq(&view, &mut d2[..5]).is_err());
    }

    #[test]
    fn union_is_elementwise_max() {
        let all = [0.0, 0.5, 0.2, 0.1, 0.0, 0.3];
        let mut out = [0.0f32; 3];
        union_state(&all, &mut out).unwrap();
        assert_eq!(out, [0.1, 0.5, 0.3]);
        assert!(union_state(&all[..5], &mut out).is_err());
        assert!(union_state(&[], &mut out).is_err());
    }
}
