//! The multi-agent environment, exact to the authors' code in the `reference` profile.
//!
//! One [`Env`] is one episode of `T` slots. The step order is docs/environment.md §4 exactly:
//! actions → moves and energy (UAVs, then UGVs) → AG-NOMA collection on the post-move positions →
//! done → observations and masks → neighbour reward streams.
//!
//! Quirk decisions (reference profile, docs/environment.md §11), all reproduced as the code runs:
//! * UGV range is not enforced: any of the K nearest grid nodes, teleport (§11.1); UGV energy uses
//!   the rotor formula at `v = L/τ` with L the road length.
//! * Only UGVs picked as a relay collect; a UGV picked by two UAVs processes its Z PoIs twice (§11.2).
//! * i = j is allowed (§11.3); no access range: the Z nearest PoIs are always accessed (§11.4).
//! * Collected amount per event is capacity × 1 s (§11.5).
//! * Stored heading is −(action angle) mod 2π, 0 when not moving (§11.7); an out-of-area UAV move
//!   is cancelled, hover energy still paid (§11.8); energy never limits (§11.9).
//! * Ties: access lists rank by (max(1, d), PoI index) — a stable order; the reference's unstable
//!   argsort can only differ among `+∞` (drained) entries, which matters only when fewer than Z
//!   PoIs still hold data (§11.15). Relay ties go to the lower UGV index.
//! * Zero-data detection uses exact `== 0` (§11.16).
//! * `uav_util_factor` is reported as computed and may be NaN or ∞ (§11.17).
//! * SINR, capacities and UAV actions are `f64` (a policy's `f32` output widens exactly), as in
//!   the authors' NumPy-1.x setup (§11.18).
//! * Choosing a masked or out-of-range UGV action is an error ([`StepError`]) and leaves the
//!   environment unchanged (the reference asserts and crashes).

use std::sync::Arc;

use agsc_core::action::{self, Candidate, UavLimits};
use agsc_core::channel::{self, LinkGains, NomaLink};
use agsc_core::energy;
use agsc_core::metrics::{self, AgentTotals, MetricDims, Metrics};
use agsc_core::obs::{self, ObsParams, PoiState, VehicleState, WorldView};
use agsc_core::params::ScenarioError;
use agsc_core::Scenario;

use super::campus::{CampusData, CampusError};
use super::road::{Router, Trip};

/// Why an environment could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Invalid scenario parameters.
    #[error("{0}")]
    Scenario(#[from] ScenarioError),
    /// The campus data does not fit the scenario.
    #[error(transparent)]
    Campus(#[from] CampusError),
    /// The scenario's campus differs from the data's.
    #[error("scenario is for campus {scenario}, the data is for {data}")]
    CampusMismatch {
        /// Scenario campus.
        scenario: &'static str,
        /// Data campus.
        data: &'static str,
    },
    /// More subchannels than PoIs.
    #[error("{subchannels} subchannels need at least as many PoIs, the scenario has {pois}")]
    TooManySubchannels {
        /// Subchannels Z.
        subchannels: usize,
        /// PoIs I.
        pois: usize,
    },
    /// The candidate lists were prepared for another K.
    #[error("campus data has {data} candidates per node, the scenario wants {scenario}")]
    CandidateCount {
        /// K of the data.
        data: usize,
        /// K of the scenario.
        scenario: usize,
    },
}

/// Why a step was refused. The environment is unchanged.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StepError {
    /// Wrong number of UAV or UGV actions.
    #[error("expected {expected} {what} actions, got {got}")]
    ActionCount {
        /// `UAV` or `UGV`.
        what: &'static str,
        /// Expected count.
        expected: usize,
        /// Given count.
        got: usize,
    },
    /// A UGV choice is masked or out of range.
    #[error("ugv{} choice: {source}", .ugv + 1)]
    Ugv {
        /// 0-based UGV index.
        ugv: usize,
        /// What is wrong with it.
        source: action::ActionError,
    },
    /// The episode is over; call `reset`.
    #[error("the episode is over after {0} slots; reset first")]
    EpisodeOver(usize),
}

/// One collection event pair, recorded when tracing is on ([`Env::set_trace`]; feature
/// `test-support`, for the cross-crate tests).
#[cfg(feature = "test-support")]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollectEvent {
    /// UAV index.
    pub u: usize,
    /// Its relay UGV index.
    pub g: usize,
    /// Subchannel.
    pub z: usize,
    /// PoI of the UAV.
    pub i: usize,
    /// PoI of the UGV (`usize::MAX` if none could be assigned).
    pub j: usize,
    /// SINRs and rates.
    pub link: NomaLink,
    /// UAV event succeeded.
    pub ok_i: bool,
    /// UGV event succeeded.
    pub ok_j: bool,
    /// UAV amount, bits.
    pub ti: f64,
    /// UGV amount, bits.
    pub tj: f64,
}

/// End-of-episode information per agent (docs/environment.md §8).
#[derive(Clone, Debug, PartialEq)]
pub struct FinalInfo {
    /// `loss_count/(T·Z·2)` per agent.
    pub loss_ratio: Vec<f64>,
    /// Collected bits / ΣD0 per agent.
    pub collect_data_ratio: Vec<f64>,
    /// Σ_t e/E0 per agent.
    pub energy_consumption_ratio: Vec<f64>,
    /// κ as coded (same for all agents).
    pub fairness: f64,
    /// (mean UAV history + mean UGV history)/mean UGV history; may be NaN/∞.
    pub uav_util_factor: f64,
    /// Fraction of slots with at least one neighbour, per agent.
    pub have_nei_freq: Vec<f64>,
}

/// The auxiliary reward streams of the CoPO wrapper (docs/environment.md §8), per agent, for the last step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AuxRewards {
    /// Mean reward of all neighbours (own reward if none).
    pub nei: Vec<f64>,
    /// Mean reward of UAV-type neighbours (own reward if none).
    pub uav: Vec<f64>,
    /// Mean reward of UGV-type neighbours (own reward if none).
    pub ugv: Vec<f64>,
    /// Mean reward of all agents.
    pub global: f64,
}

/// A multi-agent air-ground crowdsourcing environment.
#[derive(Clone, Debug)]
pub struct Env {
    sc: Scenario,
    campus: Arc<CampusData>,
    obs_params: ObsParams,
    limits: UavLimits,
    seed: u64,
    t: usize,
    uavs: Vec<VehicleState>,
    ugvs: Vec<VehicleState>,
    ugv_node: Vec<usize>,
    trips: Vec<Option<Trip>>,
    router: Option<Router>,
    pois: Vec<PoiState>,
    /// The PoI positions again, x and y one array each (they never change; the distance loop
    /// over them vectorises, the one over `pois` does not).
    poi_x: Vec<f64>,
    poi_y: Vec<f64>,
    drained: Vec<bool>,
    totals: Vec<AgentTotals>,
    rewards: Vec<f64>,
    returns: Vec<f64>,
    aux: AuxRewards,
    nei: Vec<bool>,
    nei_steps: Vec<u32>,
    uav_hist_sum: f64,
    ugv_hist_sum: f64,
    obs: Vec<f32>,
    masks: Vec<bool>,
    // scratch
    dist2: Vec<f64>,
    access: Vec<usize>,
    relay: Vec<usize>,
    rank_keys: Vec<f64>,
    used_j: Vec<usize>,
    /// The G2A gains of the current UAV to the PoIs its links have used this slot, `(PoI,
    /// gain)`: a PoI that is one subchannel's i and another's j needs one `asin` and `exp`.
    g2a_memo: Vec<(usize, f64)>,
    #[cfg(feature = "test-support")]
    trace: Option<Vec<CollectEvent>>,
}

impl Env {
    /// Builds an environment and resets it with seed 0.
    pub fn new(sc: Scenario, campus: Arc<CampusData>) -> Result<Env, SimError> {
        sc.validate()?;
        if sc.campus != campus.campus {
            return Err(SimError::CampusMismatch {
                scenario: sc.campus.name(),
                data: campus.campus.name(),
            });
        }
        campus.check_pois(sc.num_poi)?;
        if sc.num_subchannel > sc.num_poi {
            return Err(SimError::TooManySubchannels {
                subchannels: sc.num_subchannel,
                pois: sc.num_poi,
            });
        }
        if campus.k != sc.ugv_actions {
            return Err(SimError::CandidateCount {
                data: campus.k,
                scenario: sc.ugv_actions,
            });
        }
        let k = sc.num_agents();
        let dim = sc.obs_dim();
        let router = sc
            .switches
            .ugv_range_limit
            .then(|| Router::new(&campus.graph, &campus.frame));
        let mut env = Env {
            obs_params: ObsParams::of(&sc),
            limits: UavLimits::of(&sc),
            seed: 0,
            t: 0,
            uavs: vec![VehicleState::default(); sc.num_uav],
            ugvs: vec![VehicleState::default(); sc.num_ugv],
            ugv_node: vec![0; sc.num_ugv],
            trips: vec![None; sc.num_ugv],
            router,
            pois: vec![PoiState::default(); sc.num_poi],
            poi_x: campus.pois.iter().take(sc.num_poi).map(|p| p[0]).collect(),
            poi_y: campus.pois.iter().take(sc.num_poi).map(|p| p[1]).collect(),
            drained: vec![false; sc.num_poi],
            totals: vec![AgentTotals::default(); k],
            rewards: vec![0.0; k],
            returns: vec![0.0; k],
            aux: AuxRewards {
                nei: vec![0.0; k],
                uav: vec![0.0; k],
                ugv: vec![0.0; k],
                global: 0.0,
            },
            nei: vec![false; k * k],
            nei_steps: vec![0; k],
            uav_hist_sum: 0.0,
            ugv_hist_sum: 0.0,
            obs: vec![0.0; k * dim],
            masks: vec![false; sc.num_ugv * sc.ugv_actions],
            dist2: vec![0.0; k * sc.num_poi],
            access: vec![0; k * (sc.num_subchannel + 1)],
            relay: vec![0; sc.num_uav],
            rank_keys: vec![0.0; sc.num_subchannel + 1],
            used_j: vec![usize::MAX; sc.num_subchannel],
            g2a_memo: Vec::with_capacity(2 * sc.num_subchannel),
            #[cfg(feature = "test-support")]
            trace: None,
            sc,
            campus,
        };
        env.reset(0);
        Ok(env)
    }

    /// Starts a new episode. The reference dynamics are deterministic; the seed only keys the
    /// paper profile's fading draws.
    pub fn reset(&mut self, seed: u64) {
        let sc = &self.sc;
        self.seed = seed;
        self.t = 0;
        let (sx, sy) = sc.uav_start();
        for u in &mut self.uavs {
            *u = VehicleState {
                x: sx,
                y: sy,
                z: sc.uav_height(),
                heading: 0.0,
                energy: sc.uav_energy0,
            };
        }
        let start = self.campus.grid[self.campus.start_node];
        for (g, v) in self.ugvs.iter_mut().enumerate() {
            *v = VehicleState {
                x: start.x,
                y: start.y,
                z: 0.0,
                heading: 0.0,
                energy: sc.ugv_energy0,
            };
            self.ugv_node[g] = self.campus.start_node;
            self.trips[g] = None;
        }
        for (p, xy) in self.pois.iter_mut().zip(&self.campus.pois) {
            *p = PoiState {
                x: xy[0],
                y: xy[1],
                data: sc.poi_data0,
            };
        }
        self.drained.fill(false);
        self.totals.fill(AgentTotals::default());
        self.rewards.fill(0.0);
        self.returns.fill(0.0);
        self.nei.fill(false);
        self.nei_steps.fill(0);
        self.uav_hist_sum = 0.0;
        self.ugv_hist_sum = 0.0;
        #[cfg(feature = "test-support")]
        if let Some(tr) = &mut self.trace {
            tr.clear();
        }
        self.vehicle_poi_distances();
        self.build_observations();
        self.build_masks();
    }

    /// Records every collection event of the following steps (see [`Env::events`]).
    #[cfg(feature = "test-support")]
    pub fn set_trace(&mut self, on: bool) {
        self.trace = on.then(Vec::new);
    }

    /// Events of the last step, if tracing is on.
    #[cfg(feature = "test-support")]
    pub fn events(&self) -> &[CollectEvent] {
        self.trace.as_deref().unwrap_or(&[])
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.sc
    }

    /// The campus data.
    pub fn campus(&self) -> &Arc<CampusData> {
        &self.campus
    }

    /// Slots elapsed in this episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// The episode has run its T slots.
    pub fn done(&self) -> bool {
        self.t >= self.sc.num_slots
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_params.layout.dim()
    }

    /// All observations, agent-major.
    ///
    /// # Shapes
    /// `[K · obs_dim]`, agent k at `k·obs_dim..(k+1)·obs_dim`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Agent `k`'s observation.
    pub fn observation(&self, k: usize) -> &[f32] {
        let d = self.obs_dim();
        &self.obs[k * d..(k + 1) * d]
    }

    /// UGV `g`'s action mask for the next step (`true` = selectable).
    pub fn mask(&self, g: usize) -> &[bool] {
        let k = self.sc.ugv_actions;
        &self.masks[g * k..(g + 1) * k]
    }

    /// All masks, UGV-major.
    ///
    /// # Shapes
    /// `[G · K]`.
    pub fn masks(&self) -> &[bool] {
        &self.masks
    }

    /// Rewards of the last step, per agent.
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Episode returns so far, per agent.
    pub fn returns(&self) -> &[f64] {
        &self.returns
    }

    /// The neighbour reward streams of the last step.
    pub fn aux_rewards(&self) -> &AuxRewards {
        &self.aux
    }

    /// The neighbour matrix of the last step, `[K · K]` row-major.
    pub fn neighbours(&self) -> &[bool] {
        &self.nei
    }

    /// UAV states.
    pub fn uavs(&self) -> &[VehicleState] {
        &self.uavs
    }

    /// UGV states.
    pub fn ugvs(&self) -> &[VehicleState] {
        &self.ugvs
    }

    /// PoI states.
    pub fn pois(&self) -> &[PoiState] {
        &self.pois
    }

    /// Grid index of UGV `g`'s current node (its last node while a paper-profile trip runs).
    pub fn ugv_node(&self, g: usize) -> usize {
        self.ugv_node[g]
    }

    /// Candidate list UGV `g` chooses from in the next step.
    pub fn ugv_candidates(&self, g: usize) -> &[Candidate] {
        self.campus.candidates_of(self.ugv_node[g])
    }

    /// Per-agent totals so far.
    pub fn totals(&self) -> &[AgentTotals] {
        &self.totals
    }

    /// Metrics of the episode so far (final after the last step), with the scenario's definitions.
    pub fn metrics(&self) -> Metrics {
        self.metrics_with(self.sc.switches.metrics)
    }

    /// Metrics with explicitly chosen definitions.
    pub fn metrics_with(&self, def: agsc_core::params::MetricDefinition) -> Metrics {
        metrics::compute(
            def,
            &self.metric_dims(),
            &self.totals,
            self.pois.iter().map(|p| p.data),
            self.sc.poi_data0,
        )
    }

    fn metric_dims(&self) -> MetricDims {
        MetricDims {
            num_uav: self.sc.num_uav,
            num_slots: self.sc.num_slots,
            num_subchannel: self.sc.num_subchannel,
        }
    }

    /// The final info, once the episode is done.
    pub fn final_info(&self) -> Option<FinalInfo> {
        if !self.done() {
            return None;
        }
        let dims = self.metric_dims();
        let t = self.sc.num_slots as f64;
        let uav_mean = self.uav_hist_sum / t;
        let ugv_mean = self.ugv_hist_sum / t;
        Some(FinalInfo {
            loss_ratio: self
                .totals
                .iter()
                .map(|a| metrics::coded_loss_ratio(a.loss_count, &dims))
                .collect(),
            collect_data_ratio: self.totals.iter().map(|a| a.collect_ratio).collect(),
            energy_consumption_ratio: self.totals.iter().map(|a| a.energy_ratio).collect(),
            fairness: metrics::fairness(self.pois.iter().map(|p| p.data), self.sc.poi_data0, 0.01),
            uav_util_factor: (uav_mean + ugv_mean) / ugv_mean,
            have_nei_freq: self.nei_steps.iter().map(|&c| c as f64 / t).collect(),
        })
    }

    /// Advances one slot. `uav[u]` is UAV u's raw action in `[0,1]²` (clipped), `ugv[g]` UGV g's
    /// candidate index. Returns `done`.
    pub fn step(&mut self, uav: &[[f64; 2]], ugv: &[usize]) -> Result<bool, StepError> {
        self.check_actions(uav, ugv)?;
        let sc = self.sc;
        let nu = sc.num_uav;
        self.t += 1;
        self.rewards.fill(0.0);
        self.nei.fill(false);
        #[cfg(feature = "test-support")]
        if let Some(tr) = &mut self.trace {
            tr.clear();
        }

        // 3. Movement and energy: UAVs first, then UGVs.
        for (u, a) in uav.iter().enumerate() {
            let v = &mut self.uavs[u];
            let m = action::uav_move(&self.limits, v.x, v.y, *a);
            v.x += m.dx;
            v.y += m.dy;
            v.heading = m.heading;
            let e = energy::slot_energy(&sc.energy, sc.tau_move, m.speed);
            v.energy -= e;
            self.totals[u].energy_ratio += e / sc.uav_energy0;
            self.rewards[u] -= sc.energy_weight * e / sc.uav_energy0;
        }
        for (g, &choice) in ugv.iter().enumerate() {
            let (dx, dy, speed) = self.move_ugv(g, choice);
            let v = &mut self.ugvs[g];
            v.heading = action::stored_heading(dx, dy);
            let e = energy::slot_energy(&sc.energy, sc.tau_move, speed);
            v.energy -= e;
            self.totals[nu + g].energy_ratio += e / sc.ugv_energy0;
            self.rewards[nu + g] -= sc.energy_weight * e / sc.ugv_energy0;
        }

        // 4. Collection on the post-move positions.
        self.collect();

        // 6. Observations and masks for the next step.
        self.build_observations();
        self.build_masks();

        // 7. Neighbour reward streams.
        self.aux_streams();
        for (r, &x) in self.returns.iter_mut().zip(&self.rewards) {
            *r += x;
        }
        Ok(self.done())
    }

    fn check_actions(&self, uav: &[[f64; 2]], ugv: &[usize]) -> Result<(), StepError> {
        if self.done() {
            return Err(StepError::EpisodeOver(self.t));
        }
        if uav.len() != self.sc.num_uav {
            return Err(StepError::ActionCount {
                what: "UAV",
                expected: self.sc.num_uav,
                got: uav.len(),
            });
        }
        if ugv.len() != self.sc.num_ugv {
            return Err(StepError::ActionCount {
                what: "UGV",
                expected: self.sc.num_ugv,
                got: ugv.len(),
            });
        }
        for (g, &c) in ugv.iter().enumerate() {
            let k = self.sc.ugv_actions;
            if c >= k {
                return Err(StepError::Ugv {
                    ugv: g,
                    source: action::ActionError::OutOfRange { choice: c, n: k },
                });
            }
            if !self.mask(g)[c] {
                return Err(StepError::Ugv {
                    ugv: g,
                    source: action::ActionError::Masked { choice: c },
                });
            }
        }
        Ok(())
    }

    /// Moves UGV g; returns the straight-line displacement and the speed for the energy model.
    fn move_ugv(&mut self, g: usize, choice: usize) -> (f64, f64, f64) {
        let sc = &self.sc;
        let old = self.ugvs[g];
        if !sc.switches.ugv_range_limit {
            let c = self.campus.candidates_of(self.ugv_node[g])[choice];
            let node = self.campus.grid[c.node as usize];
            self.ugv_node[g] = c.node as usize;
            self.ugvs[g].x = node.x;
            self.ugvs[g].y = node.y;
            return (node.x - old.x, node.y - old.y, c.length / sc.tau_move);
        }
        // Paper profile: road-following trips of at most τ·v_max per slot.
        if self.trips[g].is_none() && choice != 0 {
            let c = self.campus.candidates_of(self.ugv_node[g])[choice];
            let from = self.campus.grid[self.ugv_node[g]].graph_index;
            let to = self.campus.grid[c.node as usize].graph_index;
            if let Some(router) = &mut self.router {
                self.trips[g] = router.trip(from, to, c.node as usize, [old.x, old.y]);
            }
        }
        let Some(trip) = &mut self.trips[g] else {
            return (0.0, 0.0, 0.0);
        };
        let (p, driven, arrived) = trip.advance(sc.ugv_step_max());
        if arrived {
            let dst = trip.dst;
            let node = self.campus.grid[dst];
            self.ugv_node[g] = dst;
            self.trips[g] = None;
            self.ugvs[g].x = node.x;
            self.ugvs[g].y = node.y;
        } else {
            self.ugvs[g].x = p[0];
            self.ugvs[g].y = p[1];
        }
        let v = self.ugvs[g];
        (v.x - old.x, v.y - old.y, driven / sc.tau_move)
    }

    fn vehicle_pos(&self, k: usize) -> [f64; 3] {
        let v = if k < self.sc.num_uav {
            &self.uavs[k]
        } else {
            &self.ugvs[k - self.sc.num_uav]
        };
        [v.x, v.y, v.z]
    }

    /// Fills `dist2[k·I + i]` with the squared 3-D distance of vehicle k to PoI i (the ranking
    /// needs no square root: max(1, d) and max(1, d²) order alike). The observations of the same
    /// step reuse them. The numbers of [`obs::poi_distances_sq`] (the same operations in the same
    /// order, tested bit for bit), from the position arrays.
    fn vehicle_poi_distances(&mut self) {
        let np = self.sc.num_poi;
        let rows = self.dist2.chunks_exact_mut(np.max(1));
        for (v, row) in self.uavs.iter().chain(&self.ugvs).zip(rows) {
            let z2 = v.z * v.z;
            for ((d, &px), &py) in row.iter_mut().zip(&self.poi_x).zip(&self.poi_y) {
                let (dx, dy) = (px - v.x, py - v.y);
                *d = dx * dx + dy * dy + z2;
            }
        }
    }

    /// 3-D distance of vehicle k to PoI i, as `channel::dist3` computes it.
    #[inline]
    fn poi_dist(&self, k: usize, i: usize) -> f64 {
        self.dist2[k * self.sc.num_poi + i].sqrt()
    }

    /// The `n` best PoIs for vehicle k by (max(1, d²), index), drained PoIs at +∞, into
    /// `access[k·(Z+1) ..]`. Insertion into a short sorted list; strict `<` keeps index order on
    /// ties, so this is a stable partial argsort.
    fn rank_access(&mut self, k: usize, n: usize) {
        let np = self.sc.num_poi;
        let stride = self.sc.num_subchannel + 1;
        let row = &self.dist2[k * np..(k + 1) * np];
        let out = &mut self.access[k * stride..k * stride + n];
        let keys = &mut self.rank_keys[..n];
        let drained = &self.drained;
        keys.fill(f64::INFINITY);
        let mut filled = 0usize;
        let mut worst = f64::INFINITY;
        for (i, &d) in row.iter().enumerate() {
            let key = d.max(1.0);
            // Strict `<` keeps the earlier index on ties (and rejects NaN); drained PoIs rank
            // at +∞ (below).
            let better = key < worst;
            if !better || drained[i] {
                continue;
            }
            filled = (filled + 1).min(n);
            let mut pos = filled - 1;
            while pos > 0 && key < keys[pos - 1] {
                keys[pos] = keys[pos - 1];
                out[pos] = out[pos - 1];
                pos -= 1;
            }
            keys[pos] = key;
            out[pos] = i;
            worst = keys[n - 1];
        }
        // Fewer than n PoIs with data: the +∞ entries follow in index order.
        let mut i = 0;
        while filled < n && i < np {
            if !out[..filled].contains(&i) {
                out[filled] = i;
                filled += 1;
            }
            i += 1;
        }
    }

    fn fading(&self, poi: usize, g: usize, z: usize) -> f64 {
        if !self.sc.switches.g2g_fading {
            return 1.0;
        }
        let key = self
            .seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(self.t as u64)
            .wrapping_mul(0xBF58_476D_1CE4_E5B9)
            .wrapping_add(poi as u64)
            .wrapping_mul(0x94D0_49BB_1331_11EB)
            .wrapping_add(g as u64)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(z as u64);
        // Unit-mean exponential from a uniform in (0, 1].
        let u = ((splitmix64(key) >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        -u.ln()
    }

    /// AG-NOMA collection on the post-move positions. The steps are numbered as in
    /// docs/environment.md §5; the neighbour matrix (3) does not depend on the access lists (2).
    fn collect(&mut self) {
        self.pair_relays();
        self.mark_neighbours();
        self.rank_all_access();
        let (uav, ugv) = self.collection_events();
        // Step 5: the per-step mean throughput histories.
        self.uav_hist_sum += uav.mean();
        self.ugv_hist_sum += ugv.mean();
    }

    /// Step 1, relay pairing: each UAV's nearest UGV (3-D), ties to the lower index.
    fn pair_relays(&mut self) {
        let (nu, ng) = (self.sc.num_uav, self.sc.num_ugv);
        for u in 0..nu {
            let pu = self.vehicle_pos(u);
            let mut best = (f64::INFINITY, 0usize);
            for g in 0..ng {
                let d = channel::dist3(pu, self.vehicle_pos(nu + g));
                if d < best.0 {
                    best = (d, g);
                }
            }
            self.relay[u] = best.1;
        }
    }

    /// Step 3, the neighbour matrix: each UAV and its relay UGV, and same-kind pairs closer
    /// than the neighbour radius.
    fn mark_neighbours(&mut self) {
        let nu = self.sc.num_uav;
        let k_n = self.sc.num_agents();
        for u in 0..nu {
            let g = nu + self.relay[u];
            self.nei[u * k_n + g] = true;
            self.nei[g * k_n + u] = true;
        }
        for a in 0..k_n {
            for b in (a + 1)..k_n {
                let same_kind = (a < nu) == (b < nu);
                if same_kind
                    && channel::dist3(self.vehicle_pos(a), self.vehicle_pos(b)) < self.sc.nei_range
                {
                    self.nei[a * k_n + b] = true;
                    self.nei[b * k_n + a] = true;
                }
            }
        }
    }

    /// Step 2, the access lists of every vehicle, once, before any data changes: Z PoIs per
    /// vehicle, or Z + 1 (at most I) per UGV when a subchannel's UGV PoI must differ from the
    /// UAV's and from the earlier subchannels' (`distinct_pois_per_subchannel`).
    fn rank_all_access(&mut self) {
        let (nu, z_n, np) = (self.sc.num_uav, self.sc.num_subchannel, self.sc.num_poi);
        let distinct = self.sc.switches.distinct_pois_per_subchannel;
        self.vehicle_poi_distances();
        for k in 0..self.sc.num_agents() {
            let n = if distinct && k >= nu {
                (z_n + 1).min(np)
            } else {
                z_n
            };
            self.rank_access(k, n);
        }
    }

    /// Step 4, the events: per UAV u (relaying to g) and subchannel z in order, the UAV event on
    /// PoI i, then the UGV event on PoI j. Returns the successful UAV and UGV amounts.
    fn collection_events(&mut self) -> (Throughput, Throughput) {
        let (nu, z_n) = (self.sc.num_uav, self.sc.num_subchannel);
        let (mut uav, mut ugv) = (Throughput::default(), Throughput::default());
        for u in 0..nu {
            let g = self.relay[u];
            let d_ug = channel::dist3(self.vehicle_pos(u), self.vehicle_pos(nu + g));
            // The relay gain depends on the two positions only: once per UAV, not per subchannel.
            let g_ug = channel::g2a_gain(&self.sc.channel, d_ug);
            self.g2a_memo.clear();
            for z in 0..z_n {
                let i = self.access[u * (z_n + 1) + z];
                let j = self.ugv_poi(g, z, i);
                self.used_j[z] = j;
                let link = self.link(u, g, z, i, j, g_ug);
                let (ti, ok_i) = self.uav_event(u, i, &link);
                if ok_i {
                    uav.add(ti);
                }
                let (tj, ok_j) = self.ugv_event(g, j, &link);
                if ok_j {
                    ugv.add(tj);
                }
                #[cfg(feature = "test-support")]
                if let Some(tr) = &mut self.trace {
                    tr.push(CollectEvent {
                        u,
                        g,
                        z,
                        i,
                        j,
                        link,
                        ok_i,
                        ok_j,
                        ti,
                        tj,
                    });
                }
            }
        }
        (uav, ugv)
    }

    /// UGV g's PoI on subchannel z, where its relayed UAV takes PoI i: the z-th of its access
    /// list, or (distinct PoIs per subchannel) the first of its list that is neither i nor
    /// taken on an earlier subchannel, `usize::MAX` if none is left.
    fn ugv_poi(&self, g: usize, z: usize, i: usize) -> usize {
        let stride = self.sc.num_subchannel + 1;
        let kg = self.sc.num_uav + g;
        if self.sc.switches.distinct_pois_per_subchannel {
            let cand = &self.access[kg * stride..kg * stride + stride.min(self.sc.num_poi)];
            let used = &self.used_j[..z];
            cand.iter()
                .copied()
                .find(|&c| c != i && !used.contains(&c))
                .unwrap_or(usize::MAX)
        } else {
            self.access[kg * stride + z]
        }
    }

    /// The AG-NOMA link of UAV u (PoI i) relaying to UGV g (PoI j; i when g has none) on
    /// subchannel z, with the UAV–UGV gain `g_ug`: [`channel::noma_link`] of the slot's
    /// distances, from gains computed once per slot where they repeat ([`channel::noma_link_from_gains`]).
    fn link(&mut self, u: usize, g: usize, z: usize, i: usize, j: usize, g_ug: f64) -> NomaLink {
        let kg = self.sc.num_uav + g;
        let jj = if j == usize::MAX { i } else { j };
        let ch = self.sc.channel;
        let direct = self.sc.switches.relay_direct_term;
        let gains = LinkGains {
            g_iu: self.uav_poi_gain(u, i),
            g_ju: self.uav_poi_gain(u, jj),
            g_ug,
            g_jg: channel::g2g_gain(&ch, self.poi_dist(kg, jj), self.fading(jj, g, z)),
            // Only the paper's relay numerator reads the PoI i → UGV g link.
            g_ig: direct
                .then(|| channel::g2g_gain(&ch, self.poi_dist(kg, i), self.fading(i, g, z))),
        };
        channel::noma_link_from_gains(&ch, &gains)
    }

    /// `g2a_gain(d(UAV u, PoI i))`, memoised per UAV and slot in `g2a_memo`.
    fn uav_poi_gain(&mut self, u: usize, i: usize) -> f64 {
        if let Some(&(_, g)) = self.g2a_memo.iter().find(|&&(p, _)| p == i) {
            return g;
        }
        let g = channel::g2a_gain(&self.sc.channel, self.poi_dist(u, i));
        self.g2a_memo.push((i, g));
        g
    }

    /// UAV u's event on PoI i: the amount it would collect and whether it succeeds (applied).
    fn uav_event(&mut self, u: usize, i: usize, link: &NomaLink) -> (f64, bool) {
        let ti = (link.uav_rate() * self.sc.collect_seconds()).min(self.pois[i].data);
        let ok_i = link.uav_sinr() >= self.sc.sinr_threshold;
        self.apply_event(u, i, ti, ok_i, self.sc.total_data0());
        (ti, ok_i)
    }

    /// UGV g's event on PoI j, after the UAV event (so it sees the updated D_j when i = j);
    /// none (0, false) when g has no PoI on this subchannel.
    fn ugv_event(&mut self, g: usize, j: usize, link: &NomaLink) -> (f64, bool) {
        if j == usize::MAX {
            return (0.0, false);
        }
        let tj = (link.rate_g2g * self.sc.collect_seconds()).min(self.pois[j].data);
        let ok_j = link.sinr_g2g >= self.sc.sinr_threshold;
        self.apply_event(self.sc.num_uav + g, j, tj, ok_j, self.sc.total_data0());
        (tj, ok_j)
    }

    #[inline]
    fn apply_event(&mut self, agent: usize, poi: usize, amount: f64, ok: bool, total0: f64) {
        if ok {
            let p = &mut self.pois[poi];
            p.data -= amount;
            if p.data == 0.0 {
                self.drained[poi] = true;
            }
            self.rewards[agent] += amount / total0;
            self.totals[agent].collect_ratio += amount / total0;
        } else {
            self.rewards[agent] -= amount / total0;
            self.totals[agent].loss_count += 1;
        }
    }

    fn build_observations(&mut self) {
        let view = WorldView {
            uavs: &self.uavs,
            ugvs: &self.ugvs,
            pois: &self.pois,
        };
        // The buffers are sized from the same layout at construction, so this cannot fail.
        // After a step, `dist2` holds this state's PoI distances (vehicles do not move between
        // collection and observation); at reset they are computed first.
        let r = obs::build_all_observations_with_distances(
            &self.obs_params,
            &view,
            &self.dist2,
            &mut self.obs,
        );
        debug_assert!(r.is_ok());
    }

    fn build_masks(&mut self) {
        let k = self.sc.ugv_actions;
        for g in 0..self.sc.num_ugv {
            let row = &mut self.masks[g * k..(g + 1) * k];
            if self.trips[g].is_some() {
                // Paper profile, trip under way: only 0 ("continue").
                row.fill(false);
                row[0] = true;
            } else {
                for (m, c) in row
                    .iter_mut()
                    .zip(self.campus.candidates_of(self.ugv_node[g]))
                {
                    *m = c.valid();
                }
            }
        }
    }

    fn aux_streams(&mut self) {
        let nu = self.sc.num_uav;
        let k_n = self.sc.num_agents();
        let global = self.rewards.iter().sum::<f64>() / k_n as f64;
        self.aux.global = global;
        for k in 0..k_n {
            let (mut all, mut na, mut uavs, mut nu_, mut ugvs, mut nc) =
                (0.0, 0usize, 0.0, 0usize, 0.0, 0usize);
            for m in 0..k_n {
                if self.nei[k * k_n + m] {
                    let r = self.rewards[m];
                    all += r;
                    na += 1;
                    if m < nu {
                        uavs += r;
                        nu_ += 1;
                    } else {
                        ugvs += r;
                        nc += 1;
                    }
                }
            }
            let own = self.rewards[k];
            self.aux.nei[k] = if na > 0 { all / na as f64 } else { own };
            self.aux.uav[k] = if nu_ > 0 { uavs / nu_ as f64 } else { own };
            self.aux.ugv[k] = if nc > 0 { ugvs / nc as f64 } else { own };
            if na > 0 {
                self.nei_steps[k] += 1;
            }
        }
    }
}

#[inline]
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Sum and count of one vehicle kind's successful collection amounts in a step.
#[derive(Clone, Copy, Debug, Default)]
struct Throughput {
    sum: f64,
    n: usize,
}

impl Throughput {
    fn add(&mut self, amount: f64) {
        self.sum += amount;
        self.n += 1;
    }

    /// The mean amount, 0 without a success.
    fn mean(self) -> f64 {
        if self.n > 0 {
            self.sum / self.n as f64
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use agsc_core::channel::LinkGeometry;
    use agsc_core::params::{Campus, Profile};

    /// The environment's PoI distances are `obs::poi_distances_sq`'s, bit for bit, along
    /// random episodes of both campuses and profiles.
    #[test]
    fn poi_distances_are_the_observation_builders() {
        let mut x = 99u64;
        for campus in [Campus::Purdue, Campus::Ncsu] {
            for profile in [Profile::Reference, Profile::Paper] {
                let sc = Scenario::new(campus, profile);
                let data = CampusData::builtin(campus, sc.ugv_actions).unwrap();
                let mut env = Env::new(sc, Arc::new(data)).unwrap();
                let mut want = vec![0.0; env.dist2.len()];
                while !env.done() {
                    let uav: Vec<[f64; 2]> = (0..sc.num_uav)
                        .map(|_| {
                            x = splitmix64(x);
                            [(x & 0xffff) as f64 / 65535.0, (x >> 48) as f64 / 65535.0]
                        })
                        .collect();
                    let ugv: Vec<usize> = (0..sc.num_ugv)
                        .map(|g| {
                            x = splitmix64(x);
                            let ok: Vec<usize> =
                                (0..sc.ugv_actions).filter(|&c| env.mask(g)[c]).collect();
                            ok[x as usize % ok.len()]
                        })
                        .collect();
                    env.step(&uav, &ugv).unwrap();
                    let view = WorldView {
                        uavs: &env.uavs,
                        ugvs: &env.ugvs,
                        pois: &env.pois,
                    };
                    obs::poi_distances_sq(&view, &mut want).unwrap();
                    let bits = |v: &[f64]| v.iter().map(|d| d.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&want), bits(&env.dist2), "{campus:?} {profile:?}");
                }
            }
        }
    }

    /// `channel::noma_link_from_gains` on separately computed gains is `channel::noma_link` bit for bit, on both profiles' channels, with
    /// and without the direct relay term and fading, from near-coincident to far geometries.
    #[test]
    fn link_from_gains_is_noma_link_bit_for_bit() {
        let mut x = 0x1234_5678_9abc_def0u64;
        let mut next = move || {
            x = splitmix64(x);
            (x >> 11) as f64 / (1u64 << 53) as f64
        };
        for profile in [Profile::Reference, Profile::Paper] {
            for campus in [Campus::Purdue, Campus::Ncsu] {
                let ch = Scenario::new(campus, profile).channel;
                for n in 0..20_000 {
                    let scale = [1.0, 30.0, 300.0, 1500.0][n % 4];
                    let d: [f64; 5] = std::array::from_fn(|_| ch.uav_height * 0.5 + scale * next());
                    let fade: [f64; 2] = std::array::from_fn(|_| -next().max(1e-300).ln());
                    let faded = n % 3 != 0;
                    let geo = LinkGeometry {
                        d_iu: d[0],
                        d_ju: d[1],
                        d_ug: d[2],
                        d_jg: d[3],
                        d_ig: d[4],
                        fading_jg: if faded { fade[0] } else { 1.0 },
                        fading_ig: if faded { fade[1] } else { 1.0 },
                    };
                    for direct in [false, true] {
                        let want = channel::noma_link(&ch, &geo, direct);
                        let gains = LinkGains {
                            g_iu: channel::g2a_gain(&ch, geo.d_iu),
                            g_ju: channel::g2a_gain(&ch, geo.d_ju),
                            g_ug: channel::g2a_gain(&ch, geo.d_ug),
                            g_jg: channel::g2g_gain(&ch, geo.d_jg, geo.fading_jg),
                            g_ig: direct.then(|| channel::g2g_gain(&ch, geo.d_ig, geo.fading_ig)),
                        };
                        let got = channel::noma_link_from_gains(&ch, &gains);
                        let bits = |l: &NomaLink| {
                            [
                                l.sinr_g2a,
                                l.sinr_relay,
                                l.sinr_g2g,
                                l.rate_g2a,
                                l.rate_relay,
                                l.rate_g2g,
                            ]
                            .map(f64::to_bits)
                        };
                        assert_eq!(bits(&want), bits(&got), "{geo:?} direct {direct}");
                    }
                }
            }
        }
    }
}
