//! Building environments from a campus and a profile, and the scenario summary of `agsc info`.

use std::path::Path;
use std::sync::Arc;

use agsc_core::{Campus, Profile, Scenario};
use serde::Serialize;

use crate::sim::{CampusData, Env, SimError};

/// An environment for `campus` with the defaults of `profile`, from the built-in data or from
/// `data_dir` (a directory with `human.csv`, `map.graphml`, `pair_dis_dict_grid200.json`).
pub fn load_env(
    campus: Campus,
    profile: Profile,
    data_dir: Option<&Path>,
) -> Result<Env, SimError> {
    let sc = Scenario::new(campus, profile);
    let data = load_campus(campus, sc.ugv_actions, data_dir)?;
    Env::new(sc, Arc::new(data))
}

/// The campus data with K candidates per node.
pub fn load_campus(
    campus: Campus,
    k: usize,
    data_dir: Option<&Path>,
) -> Result<CampusData, SimError> {
    Ok(match data_dir {
        Some(dir) => CampusData::from_dir(campus, dir, k)?,
        None => CampusData::builtin(campus, k)?,
    })
}

/// Agent names in agent order: `uav1..uavU, ugv1..ugvG`.
pub fn agent_names(sc: &Scenario) -> Vec<String> {
    (1..=sc.num_uav)
        .map(|u| format!("uav{u}"))
        .chain((1..=sc.num_ugv).map(|g| format!("ugv{g}")))
        .collect()
}

/// What `agsc info` prints.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Campus name.
    pub campus: &'static str,
    /// Profile name.
    pub profile: &'static str,
    /// Unrounded N–S extent, m.
    pub max_dis_x: f64,
    /// Unrounded E–W extent, m.
    pub max_dis_y: f64,
    /// Rounded extents, m.
    pub max_x: f64,
    /// Rounded extents, m.
    pub max_y: f64,
    /// UAVs.
    pub num_uav: usize,
    /// UGVs.
    pub num_ugv: usize,
    /// PoIs.
    pub num_poi: usize,
    /// Subchannels.
    pub num_subchannel: usize,
    /// Slots per episode.
    pub num_slots: usize,
    /// Observation dimension.
    pub obs_dim: usize,
    /// Observation radius, m.
    pub obs_range: f64,
    /// Neighbour radius, m.
    pub nei_range: f64,
    /// UAV altitude, m.
    pub uav_height: f64,
    /// UAV max speed, m/s.
    pub uav_speed_max: f64,
    /// D0, bits.
    pub poi_data0: f64,
    /// SINR threshold, linear.
    pub sinr_threshold: f64,
    /// Road nodes in the graph.
    pub road_nodes: usize,
    /// Road edges in the graph.
    pub road_edges: usize,
    /// Grid nodes (UGV positions).
    pub grid_nodes: usize,
    /// UGV actions per step.
    pub ugv_actions: usize,
    /// UAV start (x, y), m.
    pub uav_start: [f64; 2],
    /// UGV start node OSM id.
    pub ugv_start_node: u64,
    /// UGV start (x, y), m.
    pub ugv_start: [f64; 2],
    /// The training kernel set this process uses ([`crate::learn::kernels`]).
    pub kernels: &'static str,
    /// Every kernel set this CPU can run (all give the same bits).
    pub kernels_supported: Vec<&'static str>,
}

/// The summary of an environment's scenario.
pub fn summary(env: &Env) -> Summary {
    let sc = env.scenario();
    let c = env.campus();
    let start = c.grid[c.start_node];
    let (sx, sy) = sc.uav_start();
    Summary {
        campus: sc.campus.name(),
        profile: sc.profile.name(),
        max_dis_x: sc.frame.max_dis_x,
        max_dis_y: sc.frame.max_dis_y,
        max_x: sc.max_x,
        max_y: sc.max_y,
        num_uav: sc.num_uav,
        num_ugv: sc.num_ugv,
        num_poi: sc.num_poi,
        num_subchannel: sc.num_subchannel,
        num_slots: sc.num_slots,
        obs_dim: sc.obs_dim(),
        obs_range: sc.obs_range,
        nei_range: sc.nei_range,
        uav_height: sc.uav_height(),
        uav_speed_max: sc.uav_speed_max,
        poi_data0: sc.poi_data0,
        sinr_threshold: sc.sinr_threshold,
        road_nodes: c.graph.nodes.len(),
        road_edges: c.graph.edges.len(),
        grid_nodes: c.grid.len(),
        ugv_actions: sc.ugv_actions,
        uav_start: [sx, sy],
        ugv_start_node: start.osm_id,
        ugv_start: [start.x, start.y],
        kernels: crate::learn::kernels::active().name(),
        kernels_supported: crate::learn::kernels::KernelSet::all_supported()
            .iter()
            .map(|k| k.name())
            .collect(),
    }
}

/// The summary as aligned text.
pub fn summary_text(s: &Summary) -> String {
    format!(
        "campus          {} ({} profile)\n\
         extent          {} m (N-S) x {} m (E-W)  [unrounded {} x {}]\n\
         agents          {} UAVs + {} UGVs, {} PoIs, {} subchannels, {} slots\n\
         observation     {} floats, range {} m (3-D)\n\
         neighbour range {} m\n\
         UAV             start ({}, {}), altitude {} m, max {} m/s\n\
         UGV             start node {} at ({}, {}), {} actions\n\
         road            {} nodes, {} edges, {} grid nodes\n\
         PoI data        {} bits each, SINR threshold {} (linear)\n\
         kernels         {} (supported: {}; all give the same bits)\n",
        s.campus,
        s.profile,
        s.max_x,
        s.max_y,
        s.max_dis_x,
        s.max_dis_y,
        s.num_uav,
        s.num_ugv,
        s.num_poi,
        s.num_subchannel,
        s.num_slots,
        s.obs_dim,
        s.obs_range,
        s.nei_range,
        s.uav_start[0],
        s.uav_start[1],
        s.uav_height,
        s.uav_speed_max,
        s.ugv_start_node,
        s.ugv_start[0],
        s.ugv_start[1],
        s.ugv_actions,
        s.road_nodes,
        s.road_edges,
        s.grid_nodes,
        s.poi_data0,
        s.sinr_threshold,
        s.kernels,
        s.kernels_supported.join(", "),
    )
}
