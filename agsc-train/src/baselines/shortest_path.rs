//! The Shortest Path baseline: every vehicle flies (UAV) or drives (UGV) a closed tour through
//! its share of the PoIs, the tour's order found by the genetic algorithm of [`super::ga`].
//!
//! Decisions (docs/baselines.md gives the reasons):
//! * **Split.** The area is cut into `U` equal strips along the east–west coordinate `y`
//!   (strip `s` holds the PoIs with `y ∈ [s·max_y/U, (s+1)·max_y/U)`); UAV `u` takes strip `u`.
//!   The UGVs are split the same way into `G` strips, so every PoI is on one UAV tour and one
//!   UGV tour and, with `U = G`, UAV `u` and UGV `u` cover the same strip (a UAV collects only
//!   through the UGV nearest to it, so pairs that share a strip stay close).
//! * **UAV tours** start and end at the UAV start point, Euclidean (horizontal) distances.
//! * **UGV tours** visit, for each PoI of the strip, the road-grid node nearest to it
//!   (Euclidean, among the nodes the UGV can reach from its start node and come back from
//!   over the candidate moves), each node once, starting and ending at the start node; the
//!   GA's costs are the campus's directed road distances (`pair_dis_dict_grid200.json`).
//! * **Execution**, slot by slot: a UAV flies straight toward its next waypoint at up to
//!   `v_max·τ` (stopping on it if it is closer); a UGV takes, among its unmasked candidates
//!   that are one candidate move closer (fewest moves on the candidate graph) to its next
//!   waypoint, the one with the shortest road distance to it. A finished tour starts over;
//!   the horizon truncates whatever is left (tours are not re-balanced).

use std::collections::VecDeque;
use std::time::Instant;

use agsc_core::Scenario;
use serde::Serialize;

use super::ga::{self, CostMatrix, GaConfig, GaConfigError};
use crate::learn::agent::mix_seed;
use crate::sim::replay::{ActionFile, ActionRow};
use crate::sim::{CampusData, Env, StepError};

/// A vehicle this close (m) to its waypoint has reached it.
const ARRIVED_M: f64 = 1e-6;

/// Tag mixed into the seed for vehicle `k`'s GA stream.
const GA_TAG: u64 = 0x5453_5000; // "TSP"

/// One vehicle's planned tour.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tour {
    /// Agent name (`uav1`, …, `ugv1`, …).
    pub agent: String,
    /// PoIs of the vehicle's strip (ids in the PoI file), ascending.
    pub pois: Vec<usize>,
    /// UAV tours: waypoints `[x, y]` (campus metres) in visiting order, the start point last
    /// (empty for UGVs).
    #[serde(skip)]
    pub points: Vec<[f64; 2]>,
    /// UGV tours: road-grid node indices in visiting order, the start node last (empty for
    /// UAVs).
    pub nodes: Vec<usize>,
    /// Closed-tour length, m (Euclidean for UAVs, road distance for UGVs).
    pub length_m: f64,
    /// GA generations run.
    pub generations: usize,
}

/// The tours of every vehicle.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    /// GA seed.
    pub seed: u64,
    /// UAV tours, then UGV tours (agent order).
    pub tours: Vec<Tour>,
    /// Wall-clock seconds the planning took.
    pub plan_seconds: f64,
}

/// How the execution of one tour went.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TourProgress {
    /// Stops reached (the start point counts when the vehicle returns to it).
    pub stops_reached: usize,
    /// Completed laps of the closed tour within the horizon.
    pub laps: usize,
    /// Slot after which the first lap was complete (`None`: truncated by the horizon).
    pub first_lap_slot: Option<usize>,
}

/// Strip of coordinate `y` among `n` equal strips of `[0, max]` (the last strip is closed).
pub fn strip_of(y: f64, max: f64, n: usize) -> usize {
    let s = (y / (max / n as f64)).floor();
    if s.is_nan() || s < 0.0 {
        0
    } else {
        (s as usize).min(n - 1)
    }
}

/// Fewest candidate moves between road-grid nodes (`usize::MAX`: unreachable), by BFS on the
/// graph whose edges are every node's valid candidates.
///
/// # Shapes
/// `[n · n]`, row-major `hops[src·n + dst]`.
pub fn candidate_hops(campus: &CampusData) -> Vec<usize> {
    let n = campus.grid.len();
    let mut hops = vec![usize::MAX; n * n];
    let mut queue = VecDeque::new();
    for src in 0..n {
        let row = &mut hops[src * n..(src + 1) * n];
        row[src] = 0;
        queue.clear();
        queue.push_back(src);
        while let Some(v) = queue.pop_front() {
            let d = row[v];
            for c in campus.candidates_of(v).iter().filter(|c| c.valid()) {
                let w = c.node as usize;
                if row[w] == usize::MAX {
                    row[w] = d + 1;
                    queue.push_back(w);
                }
            }
        }
    }
    hops
}

fn euclid(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Plans every vehicle's tour for the scenario of `env` with GA `seed`.
///
/// # Errors
/// `cfg` out of range.
pub fn plan(env: &Env, cfg: &GaConfig, seed: u64) -> Result<Plan, GaConfigError> {
    cfg.validate()?;
    let start = Instant::now();
    let sc = *env.scenario();
    let planner = Planner {
        sc,
        campus: env.campus(),
        pois: env.pois().iter().map(|p| [p.x, p.y]).collect(),
        names: crate::scenario::agent_names(&sc),
        cfg,
        seed,
    };
    let mut tours = Vec::with_capacity(sc.num_agents());
    for u in 0..sc.num_uav {
        tours.push(planner.uav_tour(u)?);
    }
    let usable = planner.usable_nodes();
    for g in 0..sc.num_ugv {
        tours.push(planner.ugv_tour(g, &usable)?);
    }
    Ok(Plan {
        seed,
        tours,
        plan_seconds: start.elapsed().as_secs_f64(),
    })
}

/// What every tour of one plan is made from.
struct Planner<'a> {
    sc: Scenario,
    campus: &'a CampusData,
    /// PoI positions `[x, y]`.
    pois: Vec<[f64; 2]>,
    names: Vec<String>,
    cfg: &'a GaConfig,
    seed: u64,
}

impl Planner<'_> {
    /// The PoIs of strip `k` of `n` (by y).
    fn strip(&self, k: usize, n: usize) -> Vec<usize> {
        (0..self.pois.len())
            .filter(|&i| strip_of(self.pois[i][1], self.sc.max_y, n) == k)
            .collect()
    }

    /// The GA's visiting order over `m` stops with `cost` (`[m · m]`, stop 0 the depot) for
    /// agent `k`'s stream of the plan's seed.
    fn solve(&self, m: usize, cost: Vec<f64>, k: usize) -> Result<ga::GaResult, GaConfigError> {
        let costs = CostMatrix::new(m, cost);
        ga::solve(&costs, self.cfg, mix_seed(self.seed, GA_TAG + k as u64))
    }

    /// UAV u's Euclidean tour from the start point over the PoIs of its strip.
    fn uav_tour(&self, u: usize) -> Result<Tour, GaConfigError> {
        let sc = &self.sc;
        let depot = {
            let (x, y) = sc.uav_start();
            [x, y]
        };
        let eps = 1e-6;
        let mine = self.strip(u, sc.num_uav);
        let pts: Vec<[f64; 2]> = std::iter::once(depot)
            .chain(mine.iter().map(|&i| {
                // Waypoints strictly inside the area, so no rounding can cancel a move.
                [
                    self.pois[i][0].clamp(eps, sc.max_x - eps),
                    self.pois[i][1].clamp(eps, sc.max_y - eps),
                ]
            }))
            .collect();
        let m = pts.len();
        let mut cost = Vec::with_capacity(m * m);
        for a in &pts {
            for b in &pts {
                cost.push(euclid(*a, *b));
            }
        }
        let r = self.solve(m, cost, u)?;
        let mut points: Vec<[f64; 2]> = r.order.iter().map(|&s| pts[s]).collect();
        points.push(depot);
        Ok(Tour {
            agent: self.names[u].clone(),
            pois: mine,
            points,
            nodes: Vec::new(),
            length_m: r.length,
            generations: r.generations,
        })
    }

    /// The grid nodes a UGV can reach from the start node and return from.
    fn usable_nodes(&self) -> Vec<usize> {
        let campus = self.campus;
        let hops = candidate_hops(campus);
        let n = campus.grid.len();
        let s0 = campus.start_node;
        (0..n)
            .filter(|&v| hops[s0 * n + v] != usize::MAX && hops[v * n + s0] != usize::MAX)
            .collect()
    }

    /// UGV g's road tour from the start node over the usable grid nodes nearest to the PoIs
    /// of its strip.
    fn ugv_tour(&self, g: usize, usable: &[usize]) -> Result<Tour, GaConfigError> {
        let campus = self.campus;
        let n = campus.grid.len();
        let s0 = campus.start_node;
        let mine = self.strip(g, self.sc.num_ugv);
        let stops = self.road_stops(&mine, usable);
        let nodes_all: Vec<usize> = std::iter::once(s0).chain(stops.iter().copied()).collect();
        let m = nodes_all.len();
        let mut cost = Vec::with_capacity(m * m);
        for &a in &nodes_all {
            for &b in &nodes_all {
                cost.push(campus.grid_dist[a * n + b]);
            }
        }
        let k = self.sc.num_uav + g;
        let r = self.solve(m, cost, k)?;
        let mut nodes: Vec<usize> = r.order.iter().map(|&s| nodes_all[s]).collect();
        nodes.push(s0);
        Ok(Tour {
            agent: self.names[k].clone(),
            pois: mine,
            points: Vec::new(),
            nodes,
            length_m: r.length,
            generations: r.generations,
        })
    }

    /// The distinct usable nodes nearest (Euclidean) to `pois`, in PoI order, without the start
    /// node.
    fn road_stops(&self, pois: &[usize], usable: &[usize]) -> Vec<usize> {
        let campus = self.campus;
        let s0 = campus.start_node;
        let mut stops: Vec<usize> = Vec::new();
        for &i in pois {
            let mut best = (f64::INFINITY, s0);
            for &v in usable {
                let d = euclid(self.pois[i], [campus.grid[v].x, campus.grid[v].y]);
                if d < best.0 {
                    best = (d, v);
                }
            }
            if best.1 != s0 && !stops.contains(&best.1) {
                stops.push(best.1);
            }
        }
        stops
    }
}

/// Where one vehicle is on its tour.
#[derive(Debug, Clone, Copy, Default)]
struct Cursor {
    reached: usize,
    first_lap: Option<usize>,
}

impl Cursor {
    /// Advances past every stop the vehicle already stands on (at most one lap's worth).
    fn skip_reached(&mut self, len: usize, slot: usize, mut at: impl FnMut(usize) -> bool) {
        for _ in 0..len {
            if !at(self.reached % len) {
                return;
            }
            self.reached += 1;
            if self.reached == len && self.first_lap.is_none() {
                self.first_lap = Some(slot);
            }
        }
    }

    fn progress(&self, len: usize) -> TourProgress {
        TourProgress {
            stops_reached: self.reached,
            laps: self.reached / len.max(1),
            first_lap_slot: self.first_lap,
        }
    }
}

/// The UAV action that flies from `pos` toward `target`: straight, at most `step` metres.
pub fn uav_toward(pos: [f64; 2], target: [f64; 2], step: f64) -> [f64; 2] {
    let (dx, dy) = (target[0] - pos[0], target[1] - pos[1]);
    let d = (dx * dx + dy * dy).sqrt();
    if d <= 0.0 || step <= 0.0 {
        return [0.0, 0.0];
    }
    let turn = dy.atan2(dx) / (2.0 * std::f64::consts::PI);
    let heading = turn.rem_euclid(1.0).clamp(0.0, 1.0);
    [heading, (d / step).min(1.0)]
}

/// The candidate index UGV `g` of `env` takes toward grid node `target`: among the unmasked
/// candidates one move closer to it on the candidate graph (`hops`, from [`candidate_hops`]),
/// the one with the shortest road distance to it (ties: lowest index). Stays (index 0) when
/// no candidate makes progress.
pub fn ugv_toward(env: &Env, g: usize, target: usize, hops: &[usize]) -> usize {
    let campus = env.campus();
    let n = campus.grid.len();
    let here = env.ugv_node(g);
    let need = hops[here * n + target];
    let mut best: Option<(f64, usize)> = None;
    if need != usize::MAX && need > 0 {
        for (c, (cand, &ok)) in env.ugv_candidates(g).iter().zip(env.mask(g)).enumerate() {
            let w = cand.node as usize;
            if !ok || hops[w * n + target] != need - 1 {
                continue;
            }
            let d = campus.grid_dist[w * n + target];
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, c));
            }
        }
    }
    best.map_or(0, |(_, c)| c)
}

/// Flies `plan` on `env` from a reset (seed 0) for the whole horizon. Returns the action file
/// (which `agsc replay` reproduces) and each tour's progress.
///
/// # Errors
/// A refused action (cannot happen: UGV choices are taken from the masks).
pub fn execute(env: &mut Env, plan: &Plan) -> Result<(ActionFile, Vec<TourProgress>), StepError> {
    env.reset(0);
    let sc = *env.scenario();
    let (nu, ng) = (sc.num_uav, sc.num_ugv);
    let hops = candidate_hops(env.campus());
    let step = sc.uav_step_max();
    let mut cur = vec![Cursor::default(); nu + ng];
    let mut rows = Vec::with_capacity(sc.num_slots);
    let mut uav = vec![[0.0; 2]; nu];
    let mut ugv = vec![0usize; ng];
    let arrive = |env: &Env, cur: &mut [Cursor], slot: usize| {
        for (u, c) in cur.iter_mut().enumerate().take(nu) {
            let v = env.uavs()[u];
            let pts = &plan.tours[u].points;
            c.skip_reached(pts.len(), slot, |s| euclid([v.x, v.y], pts[s]) < ARRIVED_M);
        }
        for g in 0..ng {
            let node = env.ugv_node(g);
            let nodes = &plan.tours[nu + g].nodes;
            cur[nu + g].skip_reached(nodes.len(), slot, |s| nodes[s] == node);
        }
    };
    let mut slot = 0;
    loop {
        arrive(env, &mut cur, slot);
        for (u, a) in uav.iter_mut().enumerate() {
            let v = env.uavs()[u];
            let pts = &plan.tours[u].points;
            let target = pts[cur[u].reached % pts.len()];
            *a = uav_toward([v.x, v.y], target, step);
        }
        for (g, c) in ugv.iter_mut().enumerate() {
            let nodes = &plan.tours[nu + g].nodes;
            *c = ugv_toward(env, g, nodes[cur[nu + g].reached % nodes.len()], &hops);
        }
        rows.push(ActionRow {
            uav: uav.clone(),
            ugv: ugv.clone(),
        });
        slot += 1;
        if env.step(&uav, &ugv)? {
            break;
        }
    }
    arrive(env, &mut cur, slot);
    let progress = cur
        .iter()
        .zip(&plan.tours)
        .enumerate()
        .map(|(k, (c, t))| {
            c.progress(if k < nu {
                t.points.len()
            } else {
                t.nodes.len()
            })
        })
        .collect();
    Ok((
        ActionFile {
            num_uav: nu,
            num_ugv: ng,
            rows,
        },
        progress,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use crate::sim::replay::{format_action_file, parse_action_file, replay};
    use agsc_core::{Campus, Profile};
    use std::path::Path;

    /// A fast GA for tests (the full one takes seconds per plan in debug builds).
    fn quick() -> GaConfig {
        GaConfig {
            population: 60,
            elites: 10,
            max_generations: 200,
            ..GaConfig::default()
        }
    }

    #[test]
    fn strips_cover_the_area() {
        assert_eq!(strip_of(0.0, 100.0, 2), 0);
        assert_eq!(strip_of(49.999, 100.0, 2), 0);
        assert_eq!(strip_of(50.0, 100.0, 2), 1);
        assert_eq!(strip_of(100.0, 100.0, 2), 1);
        assert_eq!(strip_of(-1.0, 100.0, 2), 0);
        assert_eq!(strip_of(250.0, 100.0, 3), 2);
    }

    #[test]
    fn uav_toward_reaches_close_targets_and_caps_far_ones() {
        let a = uav_toward([0.0, 0.0], [0.0, -50.0], 200.0);
        assert!(
            (a[0] - 0.75).abs() < 1e-12 && (a[1] - 0.25).abs() < 1e-12,
            "{a:?}"
        );
        let a = uav_toward([10.0, 10.0], [1010.0, 10.0], 200.0);
        assert_eq!(a, [0.0, 1.0]);
        assert_eq!(uav_toward([1.0, 1.0], [1.0, 1.0], 200.0), [0.0, 0.0]);
    }

    #[test]
    fn plan_splits_every_poi_once_per_vehicle_kind() {
        let env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
        let sc = *env.scenario();
        let p = plan(&env, &quick(), 0).unwrap();
        assert_eq!(p.tours.len(), sc.num_agents());
        let mut uav_pois: Vec<usize> = p.tours[..sc.num_uav]
            .iter()
            .flat_map(|t| t.pois.clone())
            .collect();
        uav_pois.sort_unstable();
        assert_eq!(uav_pois, (0..sc.num_poi).collect::<Vec<_>>());
        let mut ugv_pois: Vec<usize> = p.tours[sc.num_uav..]
            .iter()
            .flat_map(|t| t.pois.clone())
            .collect();
        ugv_pois.sort_unstable();
        assert_eq!(ugv_pois, (0..sc.num_poi).collect::<Vec<_>>());
        let campus = env.campus();
        for t in &p.tours[..sc.num_uav] {
            assert_eq!(t.points.len(), t.pois.len() + 1);
        }
        for t in &p.tours[sc.num_uav..] {
            assert_eq!(*t.nodes.last().unwrap(), campus.start_node);
            let n = campus.grid.len();
            let mut len = 0.0;
            let mut prev = campus.start_node;
            for &v in &t.nodes {
                len += campus.grid_dist[prev * n + v];
                prev = v;
            }
            assert!((len - t.length_m).abs() < 1e-6 * len.max(1.0));
        }
        assert_eq!(plan(&env, &quick(), 0).unwrap().tours, p.tours, "seeded");
    }

    #[test]
    fn executed_plans_replay_exactly_on_both_campuses() {
        for campus in Campus::ALL {
            let mut env = load_env(campus, Profile::Reference, None).unwrap();
            let sc = *env.scenario();
            let p = plan(&env, &quick(), 1).unwrap();
            let (file, progress) = execute(&mut env, &p).unwrap();
            let m = env.metrics();
            let returns = env.returns().to_vec();
            // Through the text format, as `agsc replay` reads it.
            let text = format_action_file(&file);
            let path = Path::new("plan.csv");
            let parsed =
                parse_action_file(&text, path, sc.num_uav, sc.num_ugv, sc.num_slots).unwrap();
            let mut fresh = load_env(campus, Profile::Reference, None).unwrap();
            let out = replay(&mut fresh, &parsed, path).unwrap();
            assert_eq!(out.metrics, m, "{campus:?}");
            assert_eq!(out.returns, returns, "{campus:?}");
            // A UAV reaches at most one stop per slot and most legs take one or two slots.
            for (k, pr) in progress.iter().enumerate().take(sc.num_uav) {
                let stops = p.tours[k].points.len();
                assert!(
                    pr.stops_reached >= stops.min(sc.num_slots / 3),
                    "{campus:?} uav{}: {pr:?} of {stops} stops",
                    k + 1
                );
                assert_eq!(pr.laps, pr.stops_reached / stops);
            }
            assert!(
                progress.iter().all(|pr| pr.stops_reached > 0),
                "{progress:?}"
            );
            assert!(m.psi > 0.0, "{campus:?}: nothing collected");
        }
    }

    #[test]
    fn ugv_moves_follow_the_tour_toward_each_stop() {
        let mut env = load_env(Campus::Ncsu, Profile::Reference, None).unwrap();
        let hops = candidate_hops(env.campus());
        let n = env.campus().grid.len();
        let s0 = env.campus().start_node;
        // Pick a far reachable node; every greedy move must reduce the hop count by one.
        let target = (0..n)
            .filter(|&v| hops[s0 * n + v] != usize::MAX)
            .max_by_key(|&v| hops[s0 * n + v])
            .unwrap();
        let need = hops[s0 * n + target];
        assert!(need >= 2);
        let sc = *env.scenario();
        for i in 0..need {
            let c = ugv_toward(&env, 0, target, &hops);
            assert!(env.mask(0)[c]);
            env.step(&vec![[0.0, 0.0]; sc.num_uav], &[c, 0]).unwrap();
            assert_eq!(hops[env.ugv_node(0) * n + target], need - i - 1);
        }
        assert_eq!(env.ugv_node(0), target);
        assert_eq!(ugv_toward(&env, 0, target, &hops), 0, "arrived: stay");
    }
}
