//! Scenario parameters: every constant of the environment, with units, and the two profiles.
//!
//! * [`Profile::Reference`] reproduces the authors' released code (github BIT-MCS/hi-MADRL, commit
//!   `dc07fcf`), quirks included. It produced the paper's reported numbers and is the default.
//! * [`Profile::Paper`] follows the paper's equations and Table II where they differ from the code.
//!
//! The profile sets the numeric defaults ([`Scenario::new`]) and the model [`Switches`]. Each switch can
//! also be flipped on its own, so any single paper/code difference can be studied in isolation.

use crate::frame::CampusFrame;

/// Which rule set the environment follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Profile {
    /// The authors' released code, exactly (default).
    Reference,
    /// The paper's equations and Table II.
    Paper,
}

impl Profile {
    /// The model switches of this profile.
    pub const fn switches(self) -> Switches {
        match self {
            Profile::Reference => Switches {
                los: LosModel::Shifted,
                relay_direct_term: false,
                g2g_fading: false,
                collect_for_tau: false,
                ugv_range_limit: false,
                metrics: MetricDefinition::Coded,
                distinct_pois_per_subchannel: false,
            },
            Profile::Paper => Switches {
                los: LosModel::Plain,
                relay_direct_term: true,
                g2g_fading: true,
                collect_for_tau: true,
                ugv_range_limit: true,
                metrics: MetricDefinition::Paper,
                distinct_pois_per_subchannel: true,
            },
        }
    }

    /// Lower-case name (`reference` or `paper`).
    pub const fn name(self) -> &'static str {
        match self {
            Profile::Reference => "reference",
            Profile::Paper => "paper",
        }
    }
}

/// Form of the line-of-sight probability.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LosModel {
    /// Code: `P_LoS = 1/(1 + a·exp(−b·(θ° − a)))` (the `−a` shift inside the exponent).
    Shifted,
    /// Paper: `P_LoS = 1/(1 + a·exp(−b·θ°))`.
    Plain,
}

/// Which definitions of σ, ξ and κ the metrics use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MetricDefinition {
    /// As coded (`DummyEnv.callback`): σ = losses/(2·T·Z·(U+G)), ξ = mean over all UVs,
    /// κ with `+0.01` in the denominator. The paper's reported numbers use these.
    Coded,
    /// Paper eqns (13)–(15): σ = losses/(Z·T·(U+G)), ξ = per-type means summed, κ without `+0.01`.
    Paper,
}

/// The individual model differences between the two profiles (docs/environment.md, "Profiles").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Switches {
    /// LoS probability formula.
    pub los: LosModel,
    /// Add the direct PoI i → UGV g term `ζ^{i,g}·ρ^i` to the numerator of the relay SINR.
    pub relay_direct_term: bool,
    /// Rayleigh fading on G2G links: `|h|²` ~ Exp(1), one independent draw per
    /// (slot, PoI, UGV, subchannel) from a counter-based stream keyed by the episode seed.
    pub g2g_fading: bool,
    /// Data per collection event is `min(C·τ_coll, D)` instead of `min(C·1 s, D)`.
    pub collect_for_tau: bool,
    /// A UGV moves at most `τ_move·v_max^UGV` metres of road per slot towards the chosen grid node
    /// (multi-slot moves); otherwise it teleports to any of the K nearest grid nodes.
    pub ugv_range_limit: bool,
    /// Definitions of σ, ξ and κ.
    pub metrics: MetricDefinition,
    /// The UAV and its relay UGV never access the same PoI on one subchannel (i ≠ i′): the UGV's
    /// ranked PoI list skips the PoI its relaying UAV uses on that subchannel.
    pub distinct_pois_per_subchannel: bool,
}

/// Which campus dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Campus {
    /// Purdue University (road graph `drive_service`).
    Purdue,
    /// North Carolina State University (road graph `drive`).
    Ncsu,
}

impl Campus {
    /// Both campuses, in a fixed order.
    pub const ALL: [Campus; 2] = [Campus::Purdue, Campus::Ncsu];

    /// Lower-case name as used on the command line and in data paths (`purdue`, `ncsu`).
    pub const fn name(self) -> &'static str {
        match self {
            Campus::Purdue => "purdue",
            Campus::Ncsu => "ncsu",
        }
    }

    /// Parses a campus name, case-insensitively (`purdue`, `ncsu`/`NCSU`).
    pub fn from_name(s: &str) -> Option<Campus> {
        if s.eq_ignore_ascii_case("purdue") {
            Some(Campus::Purdue)
        } else if s.eq_ignore_ascii_case("ncsu") {
            Some(Campus::Ncsu)
        } else {
            None
        }
    }

    /// The campus bounding box and metre frame (docs/environment.md §2.1).
    pub const fn frame(self) -> CampusFrame {
        match self {
            Campus::Purdue => CampusFrame::PURDUE,
            Campus::Ncsu => CampusFrame::NCSU,
        }
    }
}

/// Constants of the rotary-wing power model used for UAVs **and** UGVs (docs/environment.md §4.2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyModel {
    /// Blade profile power P0, W.
    pub p0: f64,
    /// Induced power P1, W.
    pub p1: f64,
    /// Rotor blade tip speed U_tip, m/s.
    pub u_tip: f64,
    /// Mean rotor induced velocity in hover v0, m/s.
    pub v0: f64,
    /// Fuselage drag ratio d0 (dimensionless).
    pub d0: f64,
    /// Air density ρ_air, kg/m³.
    pub rho_air: f64,
    /// Rotor solidity s (dimensionless).
    pub solidity: f64,
    /// Rotor disc area A, m².
    pub rotor_area: f64,
}

impl EnergyModel {
    /// The constants of the released code.
    pub const REFERENCE: EnergyModel = EnergyModel {
        p0: 79.8563,
        p1: 88.6279,
        u_tip: 120.0,
        v0: 4.03,
        d0: 0.6,
        rho_air: 1.225,
        solidity: 0.05,
        rotor_area: 0.503,
    };
}

/// Constants of the AG-NOMA channel (docs/environment.md §5). Identical in both profiles except the LoS form and
/// the UAV height.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ChannelParams {
    /// Subchannel bandwidth B, Hz (`2e7`, divided by `co_factor` = 1).
    pub bandwidth: f64,
    /// Noise power spectral density N0, W/Hz (`5e-20`; noise power N = N0·B = 1e-12 W).
    pub noise_psd: f64,
    /// PoI transmit power ρ^i, W.
    pub poi_power: f64,
    /// UAV relay transmit power ρ^u, W.
    pub uav_power: f64,
    /// G2A path-loss exponent α1.
    pub alpha_g2a: f64,
    /// G2G path-loss exponent α2.
    pub alpha_g2g: f64,
    /// LoS attenuation η_LoS as a linear factor (0 dB → 1).
    pub eta_los: f64,
    /// NLoS attenuation η_NLoS as a linear factor (−20 dB → 0.01).
    pub eta_nlos: f64,
    /// LoS logistic constant a (the code's `psi`, the paper's ω), 9.6.
    pub los_a: f64,
    /// LoS logistic constant b (`beta`), 0.16, per degree.
    pub los_b: f64,
    /// LoS formula.
    pub los: LosModel,
    /// UAV altitude H, m, used for every G2A elevation angle.
    pub uav_height: f64,
}

impl ChannelParams {
    /// Noise power N = N0·B, W.
    #[inline]
    pub fn noise_power(&self) -> f64 {
        self.noise_psd * self.bandwidth
    }
}

/// The full parameter set of one scenario.
///
/// Built by [`Scenario::new`] from a campus and a profile; every field is public so that sweeps
/// (number of UVs, subchannels, height, SINR threshold, D0) can change them. Call
/// [`Scenario::validate`] after editing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scenario {
    /// Campus.
    pub campus: Campus,
    /// Profile the defaults came from.
    pub profile: Profile,
    /// Model switches (initially `profile.switches()`).
    pub switches: Switches,
    /// Campus frame (bounding box, unrounded extents).
    pub frame: CampusFrame,
    /// Area extent along x (south), m: `round(max_dis_x)`. Bounds check, start point, normalisation.
    pub max_x: f64,
    /// Area extent along y (east), m: `round(max_dis_y)`.
    pub max_y: f64,
    /// Height cap of the region, m (only in the always-true UAV bounds check).
    pub max_z: f64,
    /// Number of UAVs U.
    pub num_uav: usize,
    /// Number of UGVs G.
    pub num_ugv: usize,
    /// Number of PoIs I.
    pub num_poi: usize,
    /// Number of NOMA subchannels Z.
    pub num_subchannel: usize,
    /// Time slots per episode T.
    pub num_slots: usize,
    /// Movement time per slot τ_move, s.
    pub tau_move: f64,
    /// Collection time per slot τ_coll, s (used only with `switches.collect_for_tau`).
    pub tau_coll: f64,
    /// Maximum UAV speed v_max^UAV, m/s (code 20, paper 18).
    pub uav_speed_max: f64,
    /// Maximum UGV speed v_max^UGV, m/s (paper 10; used only with `switches.ugv_range_limit`).
    pub ugv_speed_max: f64,
    /// Initial (and normalising) UAV energy E0^u, J.
    pub uav_energy0: f64,
    /// Initial (and normalising) UGV energy E0^g, J.
    pub ugv_energy0: f64,
    /// Initial data per PoI D0, bits (code 2e9, paper 3e9).
    pub poi_data0: f64,
    /// SINR threshold γ_th, linear (1.0 = 0 dB). `γ < γ_th` is a loss.
    pub sinr_threshold: f64,
    /// Observation radius, m, on 3-D distance: `min(max_x, max_y)/4`.
    pub obs_range: f64,
    /// Neighbour radius for CoPO / h-CoPO, m: `nei_dis_scale·min(max_x, max_y)`, scale 0.25.
    pub nei_range: f64,
    /// Weight of the energy penalty in the reward ω_move (`energy_factor` = 0.5).
    pub energy_weight: f64,
    /// Number of UGV actions K (top-K road-grid candidates; 10 for grid 200 m).
    pub ugv_actions: usize,
    /// Channel constants.
    pub channel: ChannelParams,
    /// Energy model constants.
    pub energy: EnergyModel,
}

/// Why a [`Scenario`] is not usable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ScenarioError {
    /// A count that must be at least one is zero.
    ZeroCount(&'static str),
    /// A quantity that must be positive and finite is not.
    NotPositive(&'static str),
    /// The UAV height is outside (0, max_z].
    HeightOutOfRange,
}

impl core::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            ScenarioError::ZeroCount(what) => write!(f, "scenario: {what} must be at least 1"),
            ScenarioError::NotPositive(what) => {
                write!(f, "scenario: {what} must be positive and finite")
            }
            ScenarioError::HeightOutOfRange => {
                write!(f, "scenario: UAV height must lie in (0, max_z]")
            }
        }
    }
}

impl core::error::Error for ScenarioError {}

impl Scenario {
    /// The 2 UAV + 2 UGV, 100-PoI scenario of `campus` with the defaults of `profile`.
    pub fn new(campus: Campus, profile: Profile) -> Scenario {
        let frame = campus.frame();
        let max_x = frame.max_x();
        let max_y = frame.max_y();
        let short = if max_x < max_y { max_x } else { max_y };
        let (uav_speed_max, uav_height, poi_data0) = match profile {
            Profile::Reference => (20.0, 50.0, 2e9),
            Profile::Paper => (18.0, 60.0, 3e9),
        };
        let switches = profile.switches();
        Scenario {
            campus,
            profile,
            switches,
            frame,
            max_x,
            max_y,
            max_z: 100.0,
            num_uav: 2,
            num_ugv: 2,
            num_poi: 100,
            num_subchannel: 3,
            num_slots: 100,
            tau_move: 10.0,
            tau_coll: 10.0,
            uav_speed_max,
            ugv_speed_max: 10.0,
            uav_energy0: 1.5e6,
            ugv_energy0: 2.0e6,
            poi_data0,
            sinr_threshold: 1.0,
            obs_range: short / 4.0,
            nei_range: short * 0.25,
            energy_weight: 0.5,
            ugv_actions: 10,
            channel: ChannelParams {
                bandwidth: 2e7,
                noise_psd: 5e-20,
                poi_power: 0.1,
                uav_power: 3.0,
                alpha_g2a: 2.0,
                alpha_g2g: 4.0,
                eta_los: 1.0,
                eta_nlos: 0.01,
                los_a: 9.6,
                los_b: 0.16,
                los: switches.los,
                uav_height,
            },
            energy: EnergyModel::REFERENCE,
        }
    }

    /// The reference profile of `campus`.
    pub fn reference(campus: Campus) -> Scenario {
        Scenario::new(campus, Profile::Reference)
    }

    /// Number of agents K = U + G.
    #[inline]
    pub fn num_agents(&self) -> usize {
        self.num_uav + self.num_ugv
    }

    /// UAV altitude H, m.
    #[inline]
    pub fn uav_height(&self) -> f64 {
        self.channel.uav_height
    }

    /// Sets the UAV altitude (the channel uses it for every elevation angle).
    pub fn set_uav_height(&mut self, h: f64) {
        self.channel.uav_height = h;
    }

    /// Sets the LoS model consistently in the switches and the channel constants.
    pub fn set_los(&mut self, los: LosModel) {
        self.switches.los = los;
        self.channel.los = los;
    }

    /// Total initial data ΣD0 = I·D0, bits (the reward normaliser).
    #[inline]
    pub fn total_data0(&self) -> f64 {
        self.num_poi as f64 * self.poi_data0
    }

    /// Maximum UAV displacement per slot, m (`v_max·τ_move`).
    #[inline]
    pub fn uav_step_max(&self) -> f64 {
        self.uav_speed_max * self.tau_move
    }

    /// Maximum UGV road distance per slot, m, when `switches.ugv_range_limit` is on.
    #[inline]
    pub fn ugv_step_max(&self) -> f64 {
        self.ugv_speed_max * self.tau_move
    }

    /// Seconds of transmission per collection event (1 s as coded, τ_coll with the paper switch).
    #[inline]
    pub fn collect_seconds(&self) -> f64 {
        if self.switches.collect_for_tau {
            self.tau_coll
        } else {
            1.0
        }
    }

    /// The UAV start point (max_x/2, max_y/2), m.
    #[inline]
    pub fn uav_start(&self) -> (f64, f64) {
        (self.max_x / 2.0, self.max_y / 2.0)
    }

    /// Observation dimension 4U + 4G + 3I.
    #[inline]
    pub fn obs_dim(&self) -> usize {
        crate::obs::ObsLayout::of(self).dim()
    }

    /// Checks counts and physical quantities.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let counts = [
            ("num_uav", self.num_uav),
            ("num_ugv", self.num_ugv),
            ("num_poi", self.num_poi),
            ("num_subchannel", self.num_subchannel),
            ("num_slots", self.num_slots),
            ("ugv_actions", self.ugv_actions),
        ];
        for (name, n) in counts {
            if n == 0 {
                return Err(ScenarioError::ZeroCount(name));
            }
        }
        let positive = [
            ("max_x", self.max_x),
            ("max_y", self.max_y),
            ("tau_move", self.tau_move),
            ("tau_coll", self.tau_coll),
            ("uav_speed_max", self.uav_speed_max),
            ("ugv_speed_max", self.ugv_speed_max),
            ("uav_energy0", self.uav_energy0),
            ("ugv_energy0", self.ugv_energy0),
            ("poi_data0", self.poi_data0),
            ("sinr_threshold", self.sinr_threshold),
            ("obs_range", self.obs_range),
            ("nei_range", self.nei_range),
            ("bandwidth", self.channel.bandwidth),
            ("noise_psd", self.channel.noise_psd),
            ("poi_power", self.channel.poi_power),
            ("uav_power", self.channel.uav_power),
        ];
        for (name, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(ScenarioError::NotPositive(name));
            }
        }
        let h = self.channel.uav_height;
        if !(h > 0.0 && h <= self.max_z) {
            return Err(ScenarioError::HeightOutOfRange);
        }
        Ok(())
    }
}
