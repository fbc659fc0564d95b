//! Building environments from a campus and a profile, and the scenario summary of `agsc info`.

use std::path::Path;
use std::sync::Arc;

use agsc_core::{Campus, Profile, Scenario};
use serde::{Deserialize, Serialize};

use crate::sim::{CampusData, Env, SimError};

/// The scenario parameters a study may change (the paper's sweeps and Table V): every field is
/// optional and `None` keeps the campus/profile default. It is the `[scenario]` table of a
/// training configuration, e.g.
/// ```toml
/// [scenario]
/// num_uav = 3
/// num_ugv = 1
/// sinr_threshold = 0.6
/// ```
///
/// The same fields are command-line flags (`--num-uav 3 --num-ugv 1 …`) of `agsc train`,
/// `eval`, `replay` and the other commands that build an environment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioOverrides {
    /// Scenario: number of UAVs U (default 2).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub num_uav: Option<usize>,
    /// Scenario: number of UGVs G (default 2).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub num_ugv: Option<usize>,
    /// Scenario: number of NOMA subchannels Z (default 3).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub num_subchannel: Option<usize>,
    /// Scenario: UAV altitude H in metres (reference 50, paper 60). Heights above the region
    /// cap (100 m) raise the cap.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub uav_height: Option<f64>,
    /// Scenario: SINR threshold γ_th, linear (default 1.0 = 0 dB).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub sinr_threshold: Option<f64>,
    /// Scenario: neighbour radius of CoPO / h-CoPO as a fraction of min(max_x, max_y) (the
    /// reference's `nei_dis_scale`, default 0.25; Table V's "25 % of the task area").
    #[serde(skip_serializing_if = "Option::is_none")]
    #[arg(long)]
    pub nei_scale: Option<f64>,
}

/// An override that does not give a usable scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("scenario override {field} = {value}: {reason}")]
pub struct OverrideError {
    /// The `[scenario]` key (and flag without the dashes).
    pub field: &'static str,
    /// The offending value.
    pub value: String,
    /// Why it is refused.
    pub reason: String,
}

impl ScenarioOverrides {
    /// True when nothing is overridden.
    pub fn is_empty(&self) -> bool {
        *self == ScenarioOverrides::default()
    }

    /// `self` with every field that `other` sets taken from `other`.
    pub fn merged(&self, other: &ScenarioOverrides) -> ScenarioOverrides {
        ScenarioOverrides {
            num_uav: other.num_uav.or(self.num_uav),
            num_ugv: other.num_ugv.or(self.num_ugv),
            num_subchannel: other.num_subchannel.or(self.num_subchannel),
            uav_height: other.uav_height.or(self.uav_height),
            sinr_threshold: other.sinr_threshold.or(self.sinr_threshold),
            nei_scale: other.nei_scale.or(self.nei_scale),
        }
    }

    /// Applies the overrides to `sc` and validates the result.
    ///
    /// # Errors
    /// [`OverrideError`] naming the first field that is zero, too large, or not positive and
    /// finite.
    pub fn apply(&self, sc: &mut Scenario) -> Result<(), OverrideError> {
        let count = |field: &'static str, v: Option<usize>, max: usize| match v {
            Some(n) if n == 0 || n > max => Err(OverrideError {
                field,
                value: n.to_string(),
                reason: format!("must be between 1 and {max}"),
            }),
            _ => Ok(()),
        };
        // The policy blob stores counts as u16 and the onboard agent addresses vehicles by
        // MAVLink system id (≤ 249 agents); 100 vehicles of a kind is far beyond any sweep.
        count("num_uav", self.num_uav, 100)?;
        count("num_ugv", self.num_ugv, 100)?;
        count("num_subchannel", self.num_subchannel, 100)?;
        let positive = |field: &'static str, v: Option<f64>| match v {
            Some(x) if !(x > 0.0 && x.is_finite()) => Err(OverrideError {
                field,
                value: x.to_string(),
                reason: "must be positive and finite".into(),
            }),
            _ => Ok(()),
        };
        positive("uav_height", self.uav_height)?;
        positive("sinr_threshold", self.sinr_threshold)?;
        positive("nei_scale", self.nei_scale)?;
        if let Some(n) = self.num_uav {
            sc.num_uav = n;
        }
        if let Some(n) = self.num_ugv {
            sc.num_ugv = n;
        }
        if let Some(n) = self.num_subchannel {
            sc.num_subchannel = n;
        }
        if let Some(h) = self.uav_height {
            // The paper sweeps H up to 150 m; the 100 m region cap appears only in the reference's
            // always-true z bounds check (docs/environment.md §1), so it is raised with the height.
            sc.max_z = sc.max_z.max(h);
            sc.set_uav_height(h);
        }
        if let Some(t) = self.sinr_threshold {
            sc.sinr_threshold = t;
        }
        if let Some(s) = self.nei_scale {
            sc.nei_range = s * sc.max_x.min(sc.max_y);
        }
        sc.validate().map_err(|e| OverrideError {
            field: "scenario",
            value: format!("{self:?}"),
            reason: e.to_string(),
        })
    }

    /// A short tag for file names and tables, e.g. `u3-g1-z3` (empty when nothing is set).
    pub fn tag(&self) -> String {
        let mut parts = Vec::new();
        if let Some(n) = self.num_uav {
            parts.push(format!("u{n}"));
        }
        if let Some(n) = self.num_ugv {
            parts.push(format!("g{n}"));
        }
        if let Some(n) = self.num_subchannel {
            parts.push(format!("z{n}"));
        }
        if let Some(h) = self.uav_height {
            parts.push(format!("h{h}"));
        }
        if let Some(t) = self.sinr_threshold {
            parts.push(format!("sinr{t}"));
        }
        if let Some(s) = self.nei_scale {
            parts.push(format!("nei{s}"));
        }
        parts.join("-")
    }
}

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

/// Why [`load_env_with`] failed.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// An override is out of range.
    #[error(transparent)]
    Override(#[from] OverrideError),
    /// The campus data or the environment could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// [`load_env`] with scenario overrides applied before the environment is built (observation
/// sizes follow the numbers of vehicles).
///
/// # Errors
/// [`LoadError::Override`] naming the field, or [`LoadError::Sim`].
pub fn load_env_with(
    campus: Campus,
    profile: Profile,
    data_dir: Option<&Path>,
    overrides: &ScenarioOverrides,
) -> Result<Env, LoadError> {
    let mut sc = Scenario::new(campus, profile);
    overrides.apply(&mut sc)?;
    let data = load_campus(campus, sc.ugv_actions, data_dir)?;
    Ok(Env::new(sc, Arc::new(data))?)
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
