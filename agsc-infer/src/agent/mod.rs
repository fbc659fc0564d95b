//! The onboard MAVLink agent: telemetry in, one setpoint per slot out (`docs/mavlink.md`).
//!
//! # Layers
//!
//! * [`Agent`] is the state machine of one vehicle and does no I/O ("sans-IO"): feed it every
//!   decoded message with [`Agent::handle`] and call [`Agent::poll`] regularly; it returns the
//!   slot decisions and the heartbeats to send. Its clock is a caller-supplied monotonic time in
//!   milliseconds, so the same code runs on the firmware (a tick counter) and on a host.
//! * [`Link`] is the transport: something that yields checked frames, decoded to [`Inbound`]
//!   (only the fields the agent reads), when it has one, and sends the agent's [`Outbound`]
//!   messages. [`SerialLink`] runs MAVLink over any `embedded_io::{Read, Write}` byte stream (a
//!   UART, a TCP socket, a test buffer) with mavlink's `MavlinkReader`; with feature `std`,
//!   `udp::UdpLink` is the UDP companion-computer mode (mavlink's std UDP transport).
//! * [`Agent::step`] glues the two: one received message (if any), the decision it triggers, the
//!   heartbeat if due.
//!
//! ```text
//!  bytes ──► Link::recv ──► Agent::handle ──► world view ──► obs::build_observation
//!                               │                                 │
//!                               │                      Policy::act (f32 / int8)
//!                               ▼                                 ▼
//!  bytes ◄── Link::send ◄── Decision ◄── action codec (UAV velocity / UGV grid node)
//! ```
//!
//! # Protocol
//!
//! The agent drives agent index `k` of its blob: it listens to sysid `1 + k` (compid 1) for its
//! own telemetry, to sysids `1 + j` for teammate `j`, and to sysid 250 for the PoI state and the
//! slot clock. A slot's burst ends with `SYSTEM_TIME`; on the `SYSTEM_TIME` of a slot it has not
//! acted on, the agent builds the observation from the latest data it holds and emits one
//! `SET_POSITION_TARGET_LOCAL_NED` (UAV: velocity, `type_mask` 3527; UGV: position of the chosen
//! grid node, `type_mask` 3576). Its own `HEARTBEAT` goes out once per second of its clock.
//!
//! # World view and staleness
//!
//! * **Own state**: the latest `LOCAL_POSITION_NED`, `ATTITUDE` and `BATTERY_STATUS` of its own
//!   sysid, whatever slot they belong to (it is the best estimate it has). Until all three have
//!   arrived the agent is [`AgentState::WaitingForTelemetry`] and sends no setpoint.
//! * **Teammates**: an entry counts only if its position and attitude carry the current slot's
//!   `time_boot_ms` and its `BATTERY_STATUS` (which has no timestamp) arrived after the previous
//!   slot's `SYSTEM_TIME`; otherwise, or if any value is NaN, its position becomes NaN in the
//!   world view and the observation builder zeroes the entry ("not visible"), exactly as for an
//!   out-of-range vehicle in the simulator.
//! * **PoIs**: positions come from the blob; the remaining data fraction from the `POI_DATA`
//!   `DEBUG_FLOAT_ARRAY` chunks. A PoI whose chunk is not of the current slot
//!   (`time_usec ≠ time_boot_ms·1000`) or whose value is NaN is not visible.
//!
//! # Failsafe
//!
//! * Own `LOCAL_POSITION_NED` not received for more than [`AgentConfig::telemetry_timeout_ms`]
//!   (default 1 s): the agent is [`AgentState::TelemetryLost`], sends **no setpoint** at slot ends
//!   and keeps heartbeating (with `MAV_STATE_CRITICAL`). The autopilot's own offboard-loss
//!   failsafe then takes over (PX4 `COM_OF_LOSS_T`, ArduPilot GUIDED timeout; `agsc sitl` hovers /
//!   stays). It commands again as soon as its own position arrives again.
//! * A policy error ([`InferError`], e.g. a non-finite observation because the own heading is
//!   NaN) gives the **safe action** — UAV zero velocity, UGV "stay" (its current grid node) — and
//!   counts a fault in [`Stats`].
//! * Garbage bytes, unknown or undecodable messages, other component ids and unknown sysids are
//!   ignored (counted).
//!
//! Nothing here panics or allocates, whatever the input.
//!
//! # Memory
//!
//! `Agent<'a, A, P, W>` holds everything inline: `A` vehicle tracks, `P` PoI tracks, the world
//! view, an observation buffer and a [`Scratch<W>`]. For the 2 + 2 agent, 100 PoI purdue
//! scenario ([`DefaultAgent`]) that is 10,456 bytes on `thumbv7em` (measured by the firmware
//! self-test); the firmware keeps it on the stack.

use agsc_core::action::UavLimits;
use agsc_core::blob::{AgentKind, PolicyBlob, RoadGrid};
use agsc_core::contract;
use agsc_core::frame::NedFrame;
use agsc_core::obs::{build_observation, ObsError, ObsParams, PoiState, VehicleState, WorldView};
use agsc_core::params::{Campus, Scenario};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavState, MavType,
    PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;

use crate::sample::{self, Pcg32};
use crate::{Action, ActionRule, InferError, Policy, Scratch};

pub mod inbound;
mod link;
#[cfg(feature = "std")]
pub mod udp;

pub use inbound::Inbound;
pub use link::{Link, SerialError, SerialLink};
/// The mavlink crate the agent is built with (its `MavMessage`, `MavHeader`, readers), so callers
/// use the same version and features.
pub use mavlink;

/// `MAV_CMD_DO_SET_MODE`.
const CMD_DO_SET_MODE: u16 = 176;
/// `MAV_CMD_COMPONENT_ARM_DISARM`.
const CMD_ARM_DISARM: u16 = 400;

pub use agsc_core::contract::{
    heading_from_yaw, Setpoint, AUTOPILOT_COMPID, ONBOARD_COMPID, POI_CHUNK, TASK_SERVER_COMPID,
    TASK_SERVER_SYSID, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY,
};
/// `DEBUG_FLOAT_ARRAY.name` of the PoI state chunks ([`contract::POI_DATA_NAME`]).
pub const POI_DATA_NAME: &[u8] = contract::POI_DATA_NAME.as_bytes();
/// Longest UGV action mask (`ugv_actions` is a `u8`).
pub const MAX_UGV_ACTIONS: usize = 255;

/// The agent for the default scenario: 4 agents, 100 PoIs, scratch width 316.
pub type DefaultAgent<'a> = Agent<'a, 4, 100, 316>;

/// Settings that are not in the policy blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentConfig {
    /// Area and speed limits of the UAV action codec ([`agsc_core::action::uav_velocity`]).
    pub uav_limits: UavLimits,
    /// Own telemetry older than this (ms of the caller's clock) stops the setpoints.
    pub telemetry_timeout_ms: u64,
    /// Heartbeat period, ms.
    pub heartbeat_period_ms: u64,
    /// Local NED frame of the telemetry (the campus corner in `docs/mavlink.md`).
    pub ned: NedFrame,
    /// Deterministic, or sampled with this vehicle's stream of an episode seed
    /// ([`crate::sample`]): one draw sequence per decided slot, so a lockstep flight with seed
    /// `s` flies `agsc eval --runtime f32`'s sampled episode `s`.
    pub rule: ActionRule,
}

impl AgentConfig {
    /// Defaults for `blob`: area `max_x × max_y` from the blob; `v_max` and `τ_move` from the
    /// blob's conditions (format version 2), or for a version-1 blob from the scenario defaults
    /// of its campus and profile (unknown campus names fall back to purdue's, which has the same
    /// speed and slot length); 1 s telemetry timeout, 1 Hz heartbeat, NED origin at the campus
    /// corner.
    pub fn for_blob(blob: &PolicyBlob<'_>) -> Self {
        let (speed_max, tau_move) = match blob.conditions {
            Some(c) => (c.uav_speed_max, c.tau_move),
            None => {
                let campus = Campus::from_name(blob.scenario.campus).unwrap_or(Campus::Purdue);
                let sc = Scenario::new(campus, blob.scenario.profile.into());
                (sc.uav_speed_max, sc.tau_move)
            }
        };
        AgentConfig {
            uav_limits: UavLimits {
                max_x: blob.obs.max_x,
                max_y: blob.obs.max_y,
                speed_max,
                tau_move,
            },
            telemetry_timeout_ms: 1000,
            heartbeat_period_ms: 1000,
            ned: NedFrame::CAMPUS_CORNER,
            rule: ActionRule::Deterministic,
        }
    }
}

/// Why an [`Agent`] cannot be built for a policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum AgentError {
    /// The scenario has more agents than the agent's capacity `A`, or its sysid would exceed 249.
    TooManyAgents {
        /// Agents in the blob.
        agents: usize,
        /// Capacity.
        capacity: usize,
    },
    /// The scenario has more PoIs than the capacity `P`.
    TooManyPois {
        /// PoIs in the blob.
        pois: usize,
        /// Capacity.
        capacity: usize,
    },
    /// The scratch width `W` is below the policy's [`Policy::required_width`].
    ScratchTooSmall {
        /// Required width.
        required: usize,
        /// Capacity.
        capacity: usize,
    },
}

impl core::fmt::Display for AgentError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            AgentError::TooManyAgents { agents, capacity } => {
                write!(
                    f,
                    "{agents} agents exceed the capacity {capacity} (or sysid 249)"
                )
            }
            AgentError::TooManyPois { pois, capacity } => {
                write!(f, "{pois} PoIs exceed the capacity {capacity}")
            }
            AgentError::ScratchTooSmall { required, capacity } => {
                write!(f, "scratch width {capacity} below the policy's {required}")
            }
        }
    }
}

impl core::error::Error for AgentError {}

/// What the agent is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgentState {
    /// Own position, attitude and battery have not all arrived yet: no setpoints.
    WaitingForTelemetry,
    /// Deciding and sending one setpoint per slot.
    Commanding,
    /// Own position older than the timeout: no setpoints, heartbeat only.
    TelemetryLost,
    /// The task server announced another mission (campus, scenario) than the policy's: no
    /// setpoints ever, heartbeat only ([`Agent::mission`] says what differs).
    WrongMission,
}

/// `DEBUG_FLOAT_ARRAY.name` of the task server's mission announcement
/// ([`contract::MISSION_NAME`]).
pub const MISSION_NAME: &[u8] = contract::MISSION_NAME.as_bytes();

/// What the agent knows about the server's mission.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MissionCheck {
    /// No announcement received (an autopilot that does not send one).
    Unknown,
    /// The announcement matches the policy blob.
    Matches,
    /// A field differs: the agent refuses to command.
    Differs {
        /// The field (`campus`, `num_poi`, `max_x`, …).
        field: &'static str,
        /// The server's value.
        announced: f32,
        /// The blob's value.
        policy: f32,
    },
}

impl core::fmt::Display for MissionCheck {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            MissionCheck::Unknown => f.write_str("no mission announced"),
            MissionCheck::Matches => f.write_str("the mission matches the policy"),
            MissionCheck::Differs {
                field,
                announced,
                policy,
            } => write!(
                f,
                "the server's mission differs from the policy's: {field} is {announced} on the \
                 server, {policy} in the policy blob (campus 1 = purdue, 2 = ncsu; profile 0 = \
                 reference, 1 = paper); refusing to fly it"
            ),
        }
    }
}

/// Counters since start-up (all wrap around).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Messages given to [`Agent::handle`].
    pub messages: u32,
    /// Messages ignored (unknown sysid/compid/type, invalid values).
    pub ignored: u32,
    /// Slot decisions made (setpoints produced).
    pub decisions: u32,
    /// Decisions that fell back to the safe action because the policy failed.
    pub faults: u32,
    /// The last policy error.
    pub last_fault: Option<InferError>,
    /// Slot ends without a setpoint because own telemetry was missing or lost.
    pub skipped: u32,
    /// `SYSTEM_TIME`s of a slot already acted on.
    pub duplicate_slots: u32,
    /// Setpoints sent (the slot's decision re-sent every [`contract::SETPOINT_PERIOD_MS`]).
    pub setpoints_sent: u32,
    /// `COMMAND_LONG`s sent (OFFBOARD and arming requests, with their retries).
    pub commands_sent: u32,
    /// Requests the autopilot refused [`contract::COMMAND_ATTEMPTS`] times: the agent stopped
    /// asking (the setpoints keep streaming; the autopilot decides what they do).
    pub commands_given_up: u32,
}

/// The state of one request to the autopilot (OFFBOARD, arming).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    /// Not sent yet, or sent and not acknowledged: `attempts` so far.
    Pending {
        /// Times sent.
        attempts: u8,
    },
    /// Acknowledged with `MAV_RESULT_ACCEPTED` (or the heartbeat shows it).
    Done,
    /// Refused or unanswered [`contract::COMMAND_ATTEMPTS`] times; the last `MAV_RESULT`.
    GaveUp {
        /// The last result (`None`: never answered).
        result: Option<u8>,
    },
}

/// One slot's decision.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The slot's `time_boot_ms`.
    pub slot_ms: u32,
    /// The policy's action, or why it failed (then `setpoint` is the safe action).
    pub action: Result<Action, InferError>,
    /// What is sent.
    pub setpoint: Setpoint,
}

/// A message the agent sends (kept apart from `MavMessage` so that a firmware links the encoders
/// of these two messages only, not of the whole dialect).
#[derive(Clone, Debug, PartialEq)]
pub enum Outbound {
    /// The agent's `HEARTBEAT`.
    Heartbeat(HEARTBEAT_DATA),
    /// A slot's `SET_POSITION_TARGET_LOCAL_NED`.
    Setpoint(SET_POSITION_TARGET_LOCAL_NED_DATA),
    /// A `COMMAND_LONG` to the own autopilot (OFFBOARD, arming).
    Command(COMMAND_LONG_DATA),
}

impl Outbound {
    /// As a dialect message (for `MavConnection::send` and friends).
    pub fn to_message(&self) -> MavMessage {
        match self {
            Outbound::Heartbeat(h) => MavMessage::HEARTBEAT(h.clone()),
            Outbound::Setpoint(s) => MavMessage::SET_POSITION_TARGET_LOCAL_NED(s.clone()),
            Outbound::Command(c) => MavMessage::COMMAND_LONG(c.clone()),
        }
    }
}

/// Telemetry of one vehicle, as last received.
#[derive(Clone, Copy, Debug)]
struct Track {
    /// `(time_boot_ms, [north, east, down])`.
    pos: Option<(u32, [f32; 3])>,
    /// `(time_boot_ms, yaw)`.
    yaw: Option<(u32, f32)>,
    /// `(burst window, energy_consumed hJ)`.
    battery: Option<(u32, i32)>,
    /// Own clock when the position arrived.
    pos_rx_ms: u64,
}

impl Track {
    const EMPTY: Track = Track {
        pos: None,
        yaw: None,
        battery: None,
        pos_rx_ms: 0,
    };
}

const EMPTY_VEHICLE: VehicleState = VehicleState {
    x: 0.0,
    y: 0.0,
    z: 0.0,
    heading: 0.0,
    energy: 0.0,
};

const EMPTY_POI: PoiState = PoiState {
    x: 0.0,
    y: 0.0,
    data: 0.0,
};

/// The vehicle state machine; see the [module docs](self).
///
/// `A`: capacity in agents, `P`: in PoIs, `W`: scratch width (≥ the policy's
/// [`Policy::required_width`], which includes `obs_dim`).
#[derive(Clone, Debug)]
pub struct Agent<'a, const A: usize, const P: usize, const W: usize> {
    policy: Policy<'a>,
    config: AgentConfig,
    params: ObsParams,
    me: usize,
    num_uav: usize,
    num_agents: usize,
    num_poi: usize,
    state: AgentState,
    stats: Stats,
    tracks: [Track; A],
    /// `(time_usec, remaining fraction)` per PoI.
    poi_data: [Option<(u64, f32)>; P],
    /// Number of `SYSTEM_TIME`s seen: the burst a `BATTERY_STATUS` belongs to.
    window: u32,
    last_slot: Option<u32>,
    last_heartbeat_ms: Option<u64>,
    sequence: u8,
    mission: MissionCheck,
    /// The decision being streamed, and when it was last sent.
    streaming: Option<(Decision, u64)>,
    /// OFFBOARD, then arming: state and when last sent.
    requests: [(Request, Option<u64>); 2],
    vehicles: [VehicleState; A],
    pois: [PoiState; P],
    obs: [f32; W],
    mask: [bool; MAX_UGV_ACTIONS],
    scratch: Scratch<W>,
    /// The vehicle's stream under [`ActionRule::Sampled`].
    rng: Option<Pcg32>,
}

impl<'a, const A: usize, const P: usize, const W: usize> Agent<'a, A, P, W> {
    /// An agent for `policy`'s vehicle, checking the capacities.
    pub fn new(policy: Policy<'a>, config: AgentConfig) -> Result<Self, AgentError> {
        let blob = policy.blob();
        let num_uav = usize::from(blob.dims.num_uav);
        let num_agents = num_uav + usize::from(blob.dims.num_ugv);
        let num_poi = usize::from(blob.dims.num_poi);
        if num_agents > A || num_agents > usize::from(TASK_SERVER_SYSID - 1) {
            return Err(AgentError::TooManyAgents {
                agents: num_agents,
                capacity: A,
            });
        }
        if num_poi > P {
            return Err(AgentError::TooManyPois {
                pois: num_poi,
                capacity: P,
            });
        }
        if policy.required_width() > W {
            return Err(AgentError::ScratchTooSmall {
                required: policy.required_width(),
                capacity: W,
            });
        }
        let me = usize::from(blob.agent.index);
        Ok(Agent {
            params: blob.obs_params(),
            me,
            policy,
            config,
            num_uav,
            num_agents,
            num_poi,
            state: AgentState::WaitingForTelemetry,
            stats: Stats::default(),
            tracks: [Track::EMPTY; A],
            poi_data: [None; P],
            window: 0,
            last_slot: None,
            last_heartbeat_ms: None,
            sequence: 0,
            mission: MissionCheck::Unknown,
            streaming: None,
            requests: [(Request::Pending { attempts: 0 }, None); 2],
            vehicles: [EMPTY_VEHICLE; A],
            pois: [EMPTY_POI; P],
            obs: [0.0; W],
            mask: [false; MAX_UGV_ACTIONS],
            scratch: Scratch::new(),
            rng: match config.rule {
                ActionRule::Deterministic => None,
                ActionRule::Sampled { seed } => Some(sample::vehicle_rng(seed, me)),
            },
        })
    }

    /// The policy being flown.
    pub fn policy(&self) -> &Policy<'a> {
        &self.policy
    }

    /// The settings.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// Current state.
    pub fn state(&self) -> AgentState {
        self.state
    }

    /// Counters.
    pub fn stats(&self) -> &Stats {
        &self.stats
    }

    /// The OFFBOARD and arming requests.
    pub fn requests(&self) -> [Request; 2] {
        [self.requests[0].0, self.requests[1].0]
    }

    /// What the task server's mission announcement said, if it sent one.
    pub fn mission(&self) -> MissionCheck {
        self.mission
    }

    /// Own MAVLink system id, `1 + agent index`.
    pub fn system_id(&self) -> u8 {
        // `new` keeps the agent count below 250.
        u8::try_from(1 + self.me).unwrap_or(u8::MAX)
    }

    /// The observation of the last decision (zeros before the first).
    pub fn observation(&self) -> &[f32] {
        &self.obs[..self.policy.obs_dim()]
    }

    /// The UGV action mask of the last decision (empty for a UAV).
    pub fn mask(&self) -> &[bool] {
        &self.mask[..self.policy.mask_len()]
    }

    /// The header for the next outgoing message (own sysid, compid 191, next sequence number).
    pub fn next_header(&mut self) -> MavHeader {
        let sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        MavHeader {
            system_id: u32::from(self.system_id()),
            component_id: ONBOARD_COMPID,
            sequence,
        }
    }

    /// Feeds one received message (`now_ms`: the caller's monotonic clock). Returns the slot's
    /// decision when `msg` is the `SYSTEM_TIME` that ends a burst the agent has not acted on and
    /// it is allowed to command.
    pub fn handle(&mut self, header: &MavHeader, msg: &Inbound, now_ms: u64) -> Option<Decision> {
        self.stats.messages = self.stats.messages.wrapping_add(1);
        if header.system_id == u32::from(TASK_SERVER_SYSID) {
            if header.component_id != TASK_SERVER_COMPID {
                return self.ignore();
            }
            return match *msg {
                Inbound::SystemTime { time_boot_ms } => self.end_of_slot(time_boot_ms, now_ms),
                Inbound::DebugFloatArray {
                    time_usec,
                    array_id,
                    ref name,
                    ref data,
                } => {
                    self.poi_chunk(time_usec, array_id, name, data);
                    None
                }
                _ => self.ignore(),
            };
        }
        if header.component_id != AUTOPILOT_COMPID {
            return self.ignore();
        }
        let k = match usize::try_from(header.system_id) {
            Ok(s) if (1..=self.num_agents).contains(&s) => s - 1,
            _ => return self.ignore(),
        };
        let window = self.window;
        let Some(track) = self.tracks.get_mut(k) else {
            return self.ignore();
        };
        match *msg {
            Inbound::LocalPosition { time_boot_ms, ned } => {
                if k == self.me && !ned.iter().all(|v| v.is_finite()) {
                    // An own position we cannot use does not count as telemetry.
                    return self.ignore();
                }
                track.pos = Some((time_boot_ms, ned));
                if k == self.me {
                    track.pos_rx_ms = now_ms;
                }
            }
            Inbound::Attitude { time_boot_ms, yaw } => track.yaw = Some((time_boot_ms, yaw)),
            Inbound::Heartbeat {
                custom_mode,
                base_mode,
            } if k == self.me => {
                // The autopilot's own word: in OFFBOARD / armed means the request took.
                if contract::Px4Mode::from_custom_mode(custom_mode)
                    == Some(contract::Px4Mode::Offboard)
                {
                    self.requests[0].0 = Request::Done;
                }
                if base_mode & contract::MODE_FLAG_ARMED != 0 {
                    self.requests[1].0 = Request::Done;
                }
            }
            Inbound::CommandAck { command, result } if k == self.me => {
                let i = match command {
                    CMD_DO_SET_MODE => 0,
                    CMD_ARM_DISARM => 1,
                    _ => return self.ignore(),
                };
                match (result, self.requests[i].0) {
                    (0, _) => self.requests[i].0 = Request::Done,
                    (r, Request::Pending { attempts })
                        if attempts >= contract::COMMAND_ATTEMPTS =>
                    {
                        self.requests[i].0 = Request::GaveUp { result: Some(r) };
                        self.stats.commands_given_up = self.stats.commands_given_up.wrapping_add(1);
                    }
                    // Refused: retried after COMMAND_RETRY_MS (PX4 denies OFFBOARD until the
                    // setpoints have streamed a moment).
                    _ => {}
                }
            }
            Inbound::Battery { energy_consumed } => {
                // −1 is MAVLink's "no consumption estimate".
                track.battery = (energy_consumed != -1).then_some((window, energy_consumed));
            }
            _ => return self.ignore(),
        }
        self.update_state(now_ms);
        None
    }

    /// Advances the clock and returns the next message that is due, `None` when nothing is:
    /// call it until it returns `None`. In order: the `HEARTBEAT` (the first call, then every
    /// [`AgentConfig::heartbeat_period_ms`]); the current slot's setpoint again every
    /// [`contract::SETPOINT_PERIOD_MS`] while the agent is [`AgentState::Commanding`] — this is
    /// the loop that checks the inputs, so the stream stops the moment own telemetry goes stale
    /// and the autopilot's own failsafe fires; then, once setpoints stream, the OFFBOARD and
    /// arming requests (`COMMAND_LONG`), each repeated every [`contract::COMMAND_RETRY_MS`]
    /// until acknowledged, at most [`contract::COMMAND_ATTEMPTS`] times.
    pub fn poll(&mut self, now_ms: u64) -> Option<Outbound> {
        self.update_state(now_ms);
        let due = |last: Option<u64>, period: u64| match last {
            None => true,
            // A clock that went backwards restarts the period.
            Some(t) => now_ms < t || now_ms - t >= period,
        };
        if due(self.last_heartbeat_ms, self.config.heartbeat_period_ms) {
            self.last_heartbeat_ms = Some(now_ms);
            return Some(self.heartbeat());
        }
        if self.state != AgentState::Commanding {
            return None;
        }
        if let Some((d, last)) = self.streaming {
            if due(Some(last), contract::SETPOINT_PERIOD_MS) {
                self.streaming = Some((d, now_ms));
                self.stats.setpoints_sent = self.stats.setpoints_sent.wrapping_add(1);
                return Some(self.setpoint_message(&d));
            }
        } else {
            return None;
        }
        for i in 0..2 {
            let (req, last) = self.requests[i];
            let Request::Pending { attempts } = req else {
                continue;
            };
            if !due(last, contract::COMMAND_RETRY_MS) {
                continue;
            }
            if attempts >= contract::COMMAND_ATTEMPTS {
                self.requests[i].0 = Request::GaveUp { result: None };
                self.stats.commands_given_up = self.stats.commands_given_up.wrapping_add(1);
                continue;
            }
            self.requests[i] = (
                Request::Pending {
                    attempts: attempts + 1,
                },
                Some(now_ms),
            );
            self.stats.commands_sent = self.stats.commands_sent.wrapping_add(1);
            return Some(self.command(i));
        }
        None
    }

    /// Request `i` (0: OFFBOARD via `MAV_CMD_DO_SET_MODE`, 1: arm) as a `COMMAND_LONG`.
    fn command(&self, i: usize) -> Outbound {
        let (main, sub) = contract::Px4Mode::Offboard.main_sub();
        let (command, p1, p2, p3) = if i == 0 {
            (
                MavCmd::MAV_CMD_DO_SET_MODE,
                f32::from(contract::MODE_FLAG_CUSTOM),
                f32::from(main),
                f32::from(sub),
            )
        } else {
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0)
        };
        let attempts = match self.requests[i].0 {
            Request::Pending { attempts } => attempts,
            _ => 1,
        };
        Outbound::Command(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: p3,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command,
            target_system: self.system_id(),
            target_component: AUTOPILOT_COMPID,
            // 0 for the first transmission, then counting the retries (MAVLink's rule).
            confirmation: attempts.saturating_sub(1),
        })
    }

    /// The agent's `HEARTBEAT` (onboard controller; `system_status` `STANDBY` while waiting,
    /// `ACTIVE` while commanding, `CRITICAL` with telemetry lost).
    pub fn heartbeat(&self) -> Outbound {
        Outbound::Heartbeat(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: match self.state {
                AgentState::WaitingForTelemetry => MavState::MAV_STATE_STANDBY,
                AgentState::Commanding => MavState::MAV_STATE_ACTIVE,
                AgentState::TelemetryLost | AgentState::WrongMission => {
                    MavState::MAV_STATE_CRITICAL
                }
            },
            mavlink_version: 3,
        })
    }

    /// The `SET_POSITION_TARGET_LOCAL_NED` of a decision, addressed to the own autopilot.
    pub fn setpoint_message(&self, d: &Decision) -> Outbound {
        let (x, y, vx, vy, mask) = match d.setpoint {
            Setpoint::Velocity { north, east } => (0.0, 0.0, north, east, TYPE_MASK_VELOCITY),
            Setpoint::Position { north, east } => (north, east, 0.0, 0.0, TYPE_MASK_POSITION),
        };
        Outbound::Setpoint(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: d.slot_ms,
            x,
            y,
            z: 0.0,
            vx,
            vy,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(mask),
            target_system: self.system_id(),
            target_component: AUTOPILOT_COMPID,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        })
    }

    /// One round over a link: receive at most one message, handle it, send the decision's
    /// setpoint if there is one, then the heartbeat if due. Returns the decision.
    pub fn step<L: Link>(
        &mut self,
        link: &mut L,
        now_ms: u64,
    ) -> Result<Option<Decision>, L::Error> {
        let mut decision = None;
        if let Some((header, msg)) = link.recv()? {
            decision = self.handle(&header, &msg, now_ms);
            if let Some(d) = &decision {
                let msg = self.setpoint_message(d);
                let header = self.next_header();
                link.send(header, &msg)?;
            }
        }
        while let Some(m) = self.poll(now_ms) {
            let header = self.next_header();
            link.send(header, &m)?;
        }
        Ok(decision)
    }

    fn ignore(&mut self) -> Option<Decision> {
        self.stats.ignored = self.stats.ignored.wrapping_add(1);
        None
    }

    fn own_ready(&self) -> bool {
        self.tracks
            .get(self.me)
            .is_some_and(|t| t.pos.is_some() && t.yaw.is_some() && t.battery.is_some())
    }

    fn update_state(&mut self, now_ms: u64) {
        self.state = if matches!(self.mission, MissionCheck::Differs { .. }) {
            AgentState::WrongMission
        } else if !self.own_ready() {
            AgentState::WaitingForTelemetry
        } else {
            let rx = self.tracks.get(self.me).map_or(0, |t| t.pos_rx_ms);
            if now_ms.saturating_sub(rx) > self.config.telemetry_timeout_ms {
                AgentState::TelemetryLost
            } else {
                AgentState::Commanding
            }
        };
    }

    fn poi_chunk(&mut self, time_usec: u64, array_id: u16, name: &[u8], data: &[f32]) {
        let end = name.iter().position(|&b| b == 0).unwrap_or(name.len());
        if &name[..end] == MISSION_NAME {
            self.check_mission(data);
            return;
        }
        if &name[..end] != POI_DATA_NAME {
            self.ignore();
            return;
        }
        let first = usize::from(array_id) * POI_CHUNK;
        for (j, &v) in data.iter().enumerate() {
            let i = first + j;
            if i >= self.num_poi {
                break;
            }
            if let Some(slot) = self.poi_data.get_mut(i) {
                *slot = Some((time_usec, v));
            }
        }
    }

    /// Compares the announcement with the blob. A mismatch is final: the agent never commands.
    fn check_mission(&mut self, data: &[f32]) {
        if matches!(self.mission, MissionCheck::Differs { .. }) {
            return;
        }
        let blob = self.policy.blob();
        let campus = Campus::from_name(blob.scenario.campus)
            .map_or(f32::NAN, |c| f32::from(contract::campus_code(c)));
        let profile = f32::from(contract::profile_code(blob.scenario.profile.into()));
        let ours = [
            (1, campus, 0.0f32),
            (2, profile, 0.0),
            (3, f32::from(blob.dims.num_uav), 0.0),
            (4, f32::from(blob.dims.num_ugv), 0.0),
            (5, f32::from(blob.dims.num_poi), 0.0),
            // The area to within half a metre (the announcement is f32).
            (7, blob.obs.max_x as f32, 0.5),
            (8, blob.obs.max_y as f32, 0.5),
        ];
        if data.first().copied() != Some(contract::MISSION_FORMAT) {
            // Another format of announcement: not understood, not trusted either way.
            self.ignore();
            return;
        }
        for (i, policy, tol) in ours {
            let announced = data.get(i).copied().unwrap_or(f32::NAN);
            let same = libm::fabsf(announced - policy) <= tol;
            if !same {
                self.mission = MissionCheck::Differs {
                    field: contract::MISSION_FIELDS[i],
                    announced,
                    policy,
                };
                self.state = AgentState::WrongMission;
                return;
            }
        }
        self.mission = MissionCheck::Matches;
    }

    fn end_of_slot(&mut self, slot_ms: u32, now_ms: u64) -> Option<Decision> {
        let window = self.window;
        self.window = self.window.wrapping_add(1);
        if self.last_slot == Some(slot_ms) {
            self.stats.duplicate_slots = self.stats.duplicate_slots.wrapping_add(1);
            return None;
        }
        self.update_state(now_ms);
        if self.state != AgentState::Commanding {
            self.stats.skipped = self.stats.skipped.wrapping_add(1);
            return None;
        }
        self.last_slot = Some(slot_ms);
        let decision = self.decide(slot_ms, window);
        self.stats.decisions = self.stats.decisions.wrapping_add(1);
        // `step` sends it now; `poll` re-sends it from then on.
        self.streaming = Some((decision, now_ms));
        self.stats.setpoints_sent = self.stats.setpoints_sent.wrapping_add(1);
        if let Err(e) = decision.action {
            self.stats.faults = self.stats.faults.wrapping_add(1);
            self.stats.last_fault = Some(e);
        }
        Some(decision)
    }

    /// Vehicle `k`'s state in campus coordinates; NaN position if a teammate's data is stale.
    fn vehicle_state(&self, k: usize, slot_ms: u32, window: u32) -> VehicleState {
        let Some(t) = self.tracks.get(k) else {
            return VehicleState {
                x: f64::NAN,
                ..EMPTY_VEHICLE
            };
        };
        let fresh = k == self.me
            || (t.pos.is_some_and(|(ts, _)| ts == slot_ms)
                && t.yaw.is_some_and(|(ts, _)| ts == slot_ms)
                && t.battery.is_some_and(|(w, _)| w == window));
        let (Some((_, [n, e, d])), Some((_, yaw)), Some((_, hj)), true) =
            (t.pos, t.yaw, t.battery, fresh)
        else {
            return VehicleState {
                x: f64::NAN,
                ..EMPTY_VEHICLE
            };
        };
        let [x, y, z] = self
            .config
            .ned
            .ned_to_campus(f64::from(n), f64::from(e), f64::from(d));
        let e0 = if k < self.num_uav {
            self.params.uav_energy0
        } else {
            self.params.ugv_energy0
        };
        let s = VehicleState {
            x,
            y,
            z,
            heading: heading_from_yaw(yaw),
            energy: e0 - 100.0 * f64::from(hj),
        };
        let finite = [s.x, s.y, s.z, s.heading, s.energy]
            .iter()
            .all(|v| v.is_finite());
        if finite || k == self.me {
            // Own non-finite values reach the policy, which rejects them (→ safe action).
            s
        } else {
            VehicleState { x: f64::NAN, ..s }
        }
    }

    fn build(&mut self, slot_ms: u32, window: u32) -> Result<(), ObsError> {
        for k in 0..self.num_agents {
            let s = self.vehicle_state(k, slot_ms, window);
            if let Some(v) = self.vehicles.get_mut(k) {
                *v = s;
            }
        }
        let want = u64::from(slot_ms) * 1000;
        let d0 = self.params.poi_data0;
        for (i, p) in self.pois.iter_mut().enumerate().take(self.num_poi) {
            let [x, y] = self
                .policy
                .blob()
                .poi(i)
                .map_or([f64::NAN; 2], |[x, y]| [f64::from(x), f64::from(y)]);
            match self.poi_data.get(i).copied().flatten() {
                Some((t, frac)) if t == want && frac.is_finite() => {
                    *p = PoiState {
                        x,
                        y,
                        data: f64::from(frac) * d0,
                    };
                }
                _ => {
                    *p = PoiState {
                        x: f64::NAN,
                        y,
                        data: 0.0,
                    }
                }
            }
        }
        let n = self.num_agents;
        let (uavs, rest) = self.vehicles[..n].split_at(self.num_uav);
        let view = WorldView {
            uavs,
            ugvs: rest,
            pois: &self.pois[..self.num_poi],
        };
        let dim = self.policy.obs_dim();
        build_observation(&self.params, &view, self.me, &mut self.obs[..dim])
    }

    fn decide(&mut self, slot_ms: u32, window: u32) -> Decision {
        let built = self.build(slot_ms, window);
        let me = self.vehicles.get(self.me).copied().unwrap_or(EMPTY_VEHICLE);
        let dim = self.policy.obs_dim();
        match self.policy.kind() {
            AgentKind::Uav => {
                let action = match built {
                    // Unreachable after `new`'s checks; report it as the policy refusing.
                    Err(_) => Err(InferError::ObsLength {
                        expected: dim,
                        found: 0,
                    }),
                    Ok(()) => self.policy.decide(
                        &self.obs[..dim],
                        &[],
                        &mut self.scratch,
                        self.rng.as_mut(),
                    ),
                };
                let setpoint = match action {
                    Ok(Action::Uav { heading, speed }) => contract::uav_velocity_setpoint(
                        &self.config.uav_limits,
                        [f64::from(heading), f64::from(speed)],
                    ),
                    _ => Setpoint::Velocity {
                        north: 0.0,
                        east: 0.0,
                    },
                };
                Decision {
                    slot_ms,
                    action,
                    setpoint,
                }
            }
            AgentKind::Ugv => {
                let road = self.policy.blob().road;
                let node = road.and_then(|r| r.nearest_node(me.x, me.y));
                let n = self.policy.mask_len();
                let mask_ok = match (road, node) {
                    (Some(r), Some(node)) => r
                        .fill_mask(usize::from(node), &mut self.mask[..n])
                        .is_some(),
                    _ => false,
                };
                if !mask_ok {
                    self.mask[..n].fill(false);
                }
                let action = match built {
                    Err(_) => Err(InferError::ObsLength {
                        expected: dim,
                        found: 0,
                    }),
                    Ok(()) => self.policy.decide(
                        &self.obs[..dim],
                        &self.mask[..n],
                        &mut self.scratch,
                        self.rng.as_mut(),
                    ),
                };
                let choice = match action {
                    Ok(Action::Ugv { choice }) => usize::from(choice),
                    _ => 0,
                };
                let target = ugv_target(road.as_ref(), node, choice).unwrap_or([me.x, me.y]);
                let [north, east, _] = self.config.ned.campus_to_ned(target[0], target[1], 0.0);
                Decision {
                    slot_ms,
                    action,
                    setpoint: Setpoint::Position {
                        north: north as f32,
                        east: east as f32,
                    },
                }
            }
        }
    }
}

/// Campus position of candidate `choice` of `node` (falling back to the node itself, "stay").
fn ugv_target(road: Option<&RoadGrid<'_>>, node: Option<u16>, choice: usize) -> Option<[f64; 2]> {
    let road = road?;
    let node = usize::from(node?);
    let dest = road
        .candidate(node, choice)
        .map_or(node, |c| usize::from(c.node));
    road.node(dest).or_else(|| road.node(node))
}
