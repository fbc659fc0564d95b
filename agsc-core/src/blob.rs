//! Policy-blob schema: the only artefact that crosses from the trainer to a vehicle.
//!
//! A blob is the [postcard] encoding of a [`PolicyBlob`] followed by a little-endian CRC-32
//! (IEEE 802.3, reflected polynomial `0xEDB88320`, see [`crc32`]) over every preceding byte:
//!
//! ```text
//! +----------------------------- postcard(PolicyBlob) -----------------------------+-----------+
//! | "AGSC" | version | scenario | dims | agent | obs | frame | pois | actor | road | CRC-32 LE |
//! +--------------------------------------------------------------------------------+-----------+
//! ```
//!
//! The byte-level layout, the varint rules and the versioning rules are written down in
//! `docs/policy-format.md`.
//!
//! # Wire vs. logical representation
//!
//! [`PolicyBlob`] is the wire representation: plain public fields that borrow the large arrays
//! (weights, PoI positions, road grid) as `&'a [u8]` straight out of the blob, so decoding is
//! zero-copy and allocation-free. Little-endian `f32`/`f64` and `u16` arrays are stored as raw
//! bytes because serde cannot borrow typed slices; read them with [`le_f32s`], [`Layer::weight`],
//! [`PolicyBlob::poi`], [`RoadGrid::node`] and [`RoadGrid::candidate`].
//!
//! A `PolicyBlob` that came out of [`PolicyBlob::from_bytes`] has passed [`PolicyBlob::validate`]:
//! every length and index in it is consistent, so a runtime may index its arrays without further
//! checks. [`PolicyBlob::encode_into`] runs the same validation, so an inconsistent blob can
//! neither be written nor read.
//!
//! # Shapes
//!
//! * observation: `obs_dim = 4·num_uav + 4·num_ugv + 3·num_poi` (316 for 2 + 2 agents, 100 PoIs)
//! * dense layer: weights row-major `[out_dim][in_dim]`, bias `[out_dim]`
//! * UAV actor: trunk `obs_dim → … → h`, head [`Head::BetaMean`] with two `h → 2` layers (α and β)
//! * UGV actor: trunk `obs_dim → … → h`, head [`Head::MaskedArgmax`] with one `h → ugv_actions` layer
//! * road grid (UGV blobs only): `num_nodes` × `(x, y)` as `f64`, `num_nodes × k` candidates

use core::fmt;

use serde::{Deserialize, Serialize, Serializer};

/// The four bytes every blob starts with.
pub const MAGIC: [u8; 4] = *b"AGSC";

/// The format version this module writes. Version 2 added [`PolicyBlob::conditions`] (the
/// scenario conditions the policy was trained for); version 3 added the head
/// [`Head::BetaCircularMean`] (same layout as version 2 otherwise).
pub const FORMAT_VERSION: u16 = 3;

/// The oldest version this module still reads: a version-1 blob is version 2 without the
/// trailing [`PolicyBlob::conditions`]; it decodes with `conditions: None`.
pub const OLDEST_READABLE_VERSION: u16 = 1;

/// Maximum number of hidden (trunk) layers of an actor.
pub const MAX_TRUNK_LAYERS: usize = 4;

/// Length of the CRC-32 trailer in bytes.
pub const CRC_LEN: usize = 4;

/// Shortest byte string that can possibly be a blob: magic, a one-byte version varint, CRC.
pub const MIN_BLOB_LEN: usize = MAGIC.len() + 1 + CRC_LEN;

/// Maximum length of [`ScenarioId::campus`] in bytes.
pub const MAX_CAMPUS_NAME_LEN: usize = 32;

/// Number of continuous action components of a UAV (normalised heading and speed).
pub const UAV_ACTION_DIM: u8 = 2;

/// Bytes per road-grid node: `x` and `y` as little-endian `f64`.
pub const NODE_BYTES: usize = 16;

/// Bytes per candidate entry: grid index `u16` LE followed by road length `f32` LE.
pub const CANDIDATE_BYTES: usize = 6;

/// Bytes per PoI: `x` and `y` as little-endian `f32`.
pub const POI_BYTES: usize = 8;

// ---------------------------------------------------------------------------------------------
// CRC-32
// ---------------------------------------------------------------------------------------------

const CRC32_POLY: u32 = 0xEDB8_8320;

const fn crc32_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut bit = 0;
        while bit < 8 {
            c = if c & 1 != 0 {
                CRC32_POLY ^ (c >> 1)
            } else {
                c >> 1
            };
            bit += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
}

/// Byte-wise lookup table of the reflected IEEE polynomial, built at compile time.
static CRC32_TABLE: [u32; 256] = crc32_table();

/// CRC-32 (IEEE 802.3 / zlib / PNG): reflected polynomial `0xEDB88320`, initial value and final
/// XOR `0xFFFFFFFF`.
///
/// ```
/// assert_eq!(agsc_core::blob::crc32(b"123456789"), 0xCBF4_3926);
/// ```
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc = CRC32_TABLE[((crc ^ u32::from(byte)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a blob could not be decoded or encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum BlobError {
    /// Fewer than [`MIN_BLOB_LEN`] bytes.
    TooShort {
        /// Length of the input.
        len: usize,
    },
    /// The first four bytes are not [`MAGIC`].
    BadMagic,
    /// The CRC-32 trailer does not match the preceding bytes.
    CrcMismatch {
        /// CRC stored in the last four bytes.
        stored: u32,
        /// CRC computed over the preceding bytes.
        computed: u32,
    },
    /// The version field is outside [`OLDEST_READABLE_VERSION`]..=[`FORMAT_VERSION`] (decoding),
    /// or is not [`FORMAT_VERSION`] (encoding).
    UnsupportedVersion {
        /// Version found in the blob.
        found: u16,
    },
    /// The bytes between the header and the CRC are not a postcard `PolicyBlob` (truncated field,
    /// bad varint, unknown enum variant, invalid UTF-8, too many layers, …).
    Malformed,
    /// The postcard value ends before the CRC trailer.
    TrailingBytes {
        /// Number of unread bytes.
        extra: usize,
    },
    /// The blob decoded but its contents are inconsistent.
    Invalid(Invalid),
    /// The output buffer of [`PolicyBlob::encode_into`] is too small.
    BufferTooSmall,
}

/// Which consistency rule a decoded (or to-be-encoded) blob breaks.
///
/// Layer numbers count trunk layers from 0, then the head layers (α then β, or the logits).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Invalid {
    /// Campus name empty, longer than [`MAX_CAMPUS_NAME_LEN`] or not printable ASCII.
    CampusName,
    /// An observation normaliser is not finite and positive (`uav_height`: finite, ≥ 0).
    Normaliser,
    /// The campus frame has non-finite values, an empty box or non-positive extents.
    Frame,
    /// `num_uav + num_ugv == 0`, or UGVs exist but `ugv_actions == 0`.
    Agents,
    /// `obs_dim != 4·num_uav + 4·num_ugv + 3·num_poi`.
    ObsDim {
        /// `4·num_uav + 4·num_ugv + 3·num_poi`.
        expected: u32,
        /// The stored `obs_dim`.
        found: u16,
    },
    /// `agent.index >= num_uav + num_ugv`.
    AgentIndex,
    /// `agent.kind` does not match the index (UAVs come first), or the head / road grid does not
    /// match the kind.
    AgentKind,
    /// PoI byte length is not `num_poi · 8`, or a coordinate is not finite.
    Pois,
    /// A layer has a zero dimension.
    LayerDims {
        /// Layer number.
        layer: u8,
    },
    /// A layer's `in_dim` differs from the previous layer's `out_dim` (or from `obs_dim`).
    LayerChain {
        /// Layer number.
        layer: u8,
    },
    /// Weight bytes are not `out·in·4` (f32) or `out·in` (int8).
    WeightBytes {
        /// Layer number.
        layer: u8,
    },
    /// Bias bytes are not `out·4`.
    BiasBytes {
        /// Layer number.
        layer: u8,
    },
    /// Int8 scale bytes are not `out·4`.
    ScaleBytes {
        /// Layer number.
        layer: u8,
    },
    /// A weight, bias or scale is not finite (or a scale is negative).
    NonFinite {
        /// Layer number.
        layer: u8,
    },
    /// A head layer's activation is not [`Activation::Identity`].
    HeadActivation {
        /// Layer number.
        layer: u8,
    },
    /// `BetaMean::action_dim != 2`, `MaskedArgmax::n != dims.ugv_actions`, or a head layer's
    /// `out_dim` differs from them.
    HeadDims,
    /// UGV blob without a road grid, UAV blob with one, `k != ugv_actions`, `num_nodes == 0`, or
    /// node / candidate byte lengths wrong.
    RoadGrid,
    /// A road-grid node coordinate is not finite.
    NodeValue {
        /// Node index.
        node: u16,
    },
    /// A candidate's grid index is out of range.
    CandidateIndex {
        /// Node whose list holds the candidate.
        node: u16,
    },
    /// A candidate length is NaN or negative, the list is not sorted by length, or entry 0 is not
    /// the node itself at length 0 ("stay").
    CandidateLength {
        /// Node whose list holds the candidate.
        node: u16,
    },
    /// A version-2 blob without [`PolicyBlob::conditions`], or a condition that is not finite
    /// and positive.
    Conditions,
}

impl From<Invalid> for BlobError {
    fn from(value: Invalid) -> Self {
        BlobError::Invalid(value)
    }
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlobError::TooShort { len } => {
                write!(
                    f,
                    "policy blob too short: {len} bytes (minimum {MIN_BLOB_LEN})"
                )
            }
            BlobError::BadMagic => f.write_str("not a policy blob (bad magic)"),
            BlobError::CrcMismatch { stored, computed } => write!(
                f,
                "policy blob CRC mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            BlobError::UnsupportedVersion { found } => write!(
                f,
                "unsupported policy blob version {found} (supported: {OLDEST_READABLE_VERSION} to {FORMAT_VERSION}; re-export it with `agsc export`)"
            ),
            BlobError::Malformed => f.write_str("malformed policy blob encoding"),
            BlobError::TrailingBytes { extra } => {
                write!(f, "policy blob has {extra} unread bytes before the CRC")
            }
            BlobError::Invalid(what) => write!(f, "inconsistent policy blob: {what}"),
            BlobError::BufferTooSmall => f.write_str("output buffer too small for policy blob"),
        }
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Invalid::CampusName => f.write_str("bad campus name"),
            Invalid::Normaliser => f.write_str("observation normaliser not finite and positive"),
            Invalid::Frame => f.write_str("bad campus frame"),
            Invalid::Agents => f.write_str("bad agent counts"),
            Invalid::ObsDim { expected, found } => {
                write!(f, "obs_dim {found} != 4U+4G+3I = {expected}")
            }
            Invalid::AgentIndex => f.write_str("agent index out of range"),
            Invalid::AgentKind => f.write_str("agent kind does not match index, head or road grid"),
            Invalid::Pois => f.write_str("bad PoI positions"),
            Invalid::LayerDims { layer } => write!(f, "layer {layer} has a zero dimension"),
            Invalid::LayerChain { layer } => {
                write!(f, "layer {layer} input does not match previous output")
            }
            Invalid::WeightBytes { layer } => write!(f, "layer {layer} weight length wrong"),
            Invalid::BiasBytes { layer } => write!(f, "layer {layer} bias length wrong"),
            Invalid::ScaleBytes { layer } => write!(f, "layer {layer} scale length wrong"),
            Invalid::NonFinite { layer } => write!(f, "layer {layer} has non-finite values"),
            Invalid::HeadActivation { layer } => {
                write!(f, "head layer {layer} must have identity activation")
            }
            Invalid::HeadDims => f.write_str("head dimensions do not match the action space"),
            Invalid::RoadGrid => f.write_str("road grid missing, unexpected or wrongly sized"),
            Invalid::NodeValue { node } => write!(f, "road node {node} coordinate not finite"),
            Invalid::CandidateIndex { node } => {
                write!(f, "candidate of road node {node} out of range")
            }
            Invalid::CandidateLength { node } => {
                write!(f, "candidate lengths of road node {node} invalid")
            }
            Invalid::Conditions => f.write_str("scenario conditions missing or not positive"),
        }
    }
}

impl core::error::Error for BlobError {}
impl core::error::Error for Invalid {}

// ---------------------------------------------------------------------------------------------
// Schema
//
// The wire types are separate from the in-memory ones they mirror (`params::Profile`,
// `frame::CampusFrame`, `obs::ObsLayout`, `action::Candidate`), so a change to those cannot change
// the byte format silently; the `From` impls at the end convert. Their names say so: `Wire…`,
// `ScenarioId`, `ObsNormalisers`, `GridCandidate`.
// ---------------------------------------------------------------------------------------------

/// Environment profile the policy was trained in (see `docs/environment.md`, "Profiles").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WireProfile {
    /// Reproduces the authors' released code.
    Reference,
    /// Follows the paper's equations.
    Paper,
}

/// Which scenario the policy belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScenarioId<'a> {
    /// Campus name as used for the dataset directory (`"purdue"`, `"ncsu"`): 1 to
    /// [`MAX_CAMPUS_NAME_LEN`] printable ASCII bytes.
    pub campus: &'a str,
    /// Environment profile.
    pub profile: WireProfile,
}

/// Scenario dimensions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Number of UAVs `U`.
    pub num_uav: u16,
    /// Number of UGVs `G`.
    pub num_ugv: u16,
    /// Number of PoIs `I`.
    pub num_poi: u16,
    /// Number of NOMA subchannels `Z`.
    pub num_subchannel: u16,
    /// Observation length, must equal `4U + 4G + 3I`.
    pub obs_dim: u16,
    /// Number of discrete UGV actions (candidate list length `K`, 10 for the 200 m grid).
    pub ugv_actions: u8,
}

impl Dims {
    /// `4·num_uav + 4·num_ugv + 3·num_poi`, computed without overflow.
    pub const fn expected_obs_dim(&self) -> u32 {
        4 * self.num_uav as u32 + 4 * self.num_ugv as u32 + 3 * self.num_poi as u32
    }

    /// `num_uav + num_ugv`.
    pub const fn num_agents(&self) -> u32 {
        self.num_uav as u32 + self.num_ugv as u32
    }
}

/// The scenario conditions a policy was trained for that the dimensions do not show (format
/// version 2). A vehicle does not need them to act; they say where the policy is valid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conditions {
    /// SINR threshold γ_th, linear.
    pub sinr_threshold: f64,
    /// Neighbour radius of CoPO / h-CoPO in metres.
    pub nei_range: f64,
    /// Maximum UAV speed in m/s.
    pub uav_speed_max: f64,
    /// Movement time per slot τ_move in seconds.
    pub tau_move: f64,
}

impl Conditions {
    /// The conditions of a scenario.
    pub fn of(s: &crate::params::Scenario) -> Conditions {
        Conditions {
            sinr_threshold: s.sinr_threshold,
            nei_range: s.nei_range,
            uav_speed_max: s.uav_speed_max,
            tau_move: s.tau_move,
        }
    }
}

/// Vehicle type of an agent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum AgentKind {
    /// Unmanned aerial vehicle: continuous heading and speed.
    Uav,
    /// Unmanned ground vehicle: discrete choice among road-grid candidates.
    Ugv,
}

/// Which agent the policy drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct AgentId {
    /// Index in the agent order `[uav_0 .. uav_{U-1}, ugv_0 .. ugv_{G-1}]`.
    pub index: u16,
    /// Kind; must be `Uav` iff `index < num_uav`.
    pub kind: AgentKind,
}

/// Normalisers of the observation vector.
///
/// Slots in order: every UAV `(x/max_x, y/max_y, heading/2π, energy/e0_uav)`, every UGV the same
/// with `e0_ugv`, every PoI `(x/max_x, y/max_y, remaining/d0)`. An entity farther than
/// `obs_range` (3-D distance, UAVs at `uav_height`) from the observer has its slot zeroed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalisers {
    /// x normaliser in metres (`round(max_dis_x)`).
    pub max_x: f64,
    /// y normaliser in metres (`round(max_dis_y)`).
    pub max_y: f64,
    /// Initial UAV energy in joules.
    pub e0_uav: f64,
    /// Initial UGV energy in joules.
    pub e0_ugv: f64,
    /// Initial data per PoI in bits.
    pub d0: f64,
    /// Observation radius in metres.
    pub obs_range: f64,
    /// UAV flight altitude in metres.
    pub uav_height: f64,
}

/// A WGS-84 position in degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LonLat {
    /// Longitude in degrees.
    pub lon: f64,
    /// Latitude in degrees.
    pub lat: f64,
}

/// The campus metre frame: a linear scaling of the bounding box (`docs/environment.md` §2.1).
///
/// `x = −max_dis_x·(lat − ur.lat)/(ur.lat − ll.lat)`, `y = max_dis_y·(lon − ll.lon)/(ur.lon − ll.lon)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WireFrame {
    /// Lower-left corner of the bounding box.
    pub lower_left: LonLat,
    /// Upper-right corner of the bounding box.
    pub upper_right: LonLat,
    /// Unrounded north–south extent in metres.
    pub max_dis_x: f64,
    /// Unrounded east–west extent in metres.
    pub max_dis_y: f64,
}

/// Element-wise activation applied after a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// `y = x`.
    Identity,
    /// `y = tanh(x)`.
    Tanh,
    /// `y = max(x, 0)`.
    Relu,
}

/// Numeric format of a layer's weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit floats.
    F32,
    /// Symmetric int8 with per-output-channel scales.
    Int8,
}

/// Weights and bias of a dense layer, borrowed from the blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Weights<'a> {
    /// `y[o] = bias[o] + Σ_i w[o][i]·x[i]`.
    F32 {
        /// `out·in` little-endian `f32`, row-major `[out][in]`.
        #[serde(serialize_with = "as_bytes")]
        weights: &'a [u8],
        /// `out` little-endian `f32`.
        #[serde(serialize_with = "as_bytes")]
        bias: &'a [u8],
    },
    /// Symmetric per-output-channel int8: `w[o][i] ≈ scales[o]·q[o][i]`.
    ///
    /// The bias stays `f32`: activations are quantised at run time with a per-tensor scale
    /// `s_x`, so the accumulator scale `scales[o]·s_x` is unknown at export time and an `i32`
    /// bias could not be pre-scaled. The runtime computes
    /// `y[o] = bias[o] + scales[o]·s_x·Σ_i q[o][i]·q_x[i]`.
    Int8 {
        /// `out·in` bytes, each reinterpreted as `i8`, row-major `[out][in]`.
        #[serde(serialize_with = "as_bytes")]
        weights: &'a [u8],
        /// `out` little-endian `f32`, finite and ≥ 0.
        #[serde(serialize_with = "as_bytes")]
        scales: &'a [u8],
        /// `out` little-endian `f32`.
        #[serde(serialize_with = "as_bytes")]
        bias: &'a [u8],
    },
}

impl Weights<'_> {
    /// Numeric format.
    pub const fn precision(&self) -> Precision {
        match self {
            Weights::F32 { .. } => Precision::F32,
            Weights::Int8 { .. } => Precision::Int8,
        }
    }

    /// Bias bytes (`out` little-endian `f32`).
    pub const fn bias(&self) -> &[u8] {
        match self {
            Weights::F32 { bias, .. } | Weights::Int8 { bias, .. } => bias,
        }
    }
}

/// A fully connected layer `in_dim → out_dim` followed by an activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layer<'a> {
    /// Input width.
    pub in_dim: u16,
    /// Output width.
    pub out_dim: u16,
    /// Activation after the affine map.
    pub activation: Activation,
    /// Weights and bias.
    #[serde(borrow)]
    pub weights: Weights<'a>,
}

impl Layer<'_> {
    /// Input width as `usize`.
    pub const fn in_len(&self) -> usize {
        self.in_dim as usize
    }

    /// Output width as `usize`.
    pub const fn out_len(&self) -> usize {
        self.out_dim as usize
    }

    /// Weight `w[o][i]` as `f32` (dequantised for int8), or `None` out of range.
    pub fn weight(&self, o: usize, i: usize) -> Option<f32> {
        if o >= self.out_len() || i >= self.in_len() {
            return None;
        }
        let k = o * self.in_len() + i;
        match self.weights {
            Weights::F32 { weights, .. } => le_f32_at(weights, k),
            Weights::Int8 {
                weights, scales, ..
            } => {
                let q = *weights.get(k)? as i8;
                Some(f32::from(q) * le_f32_at(scales, o)?)
            }
        }
    }

    /// Bias `b[o]`, or `None` out of range.
    pub fn bias(&self, o: usize) -> Option<f32> {
        le_f32_at(self.weights.bias(), o)
    }
}

/// How the actor's last hidden activation becomes an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Head<'a> {
    /// Independent Beta distributions per action component (UAV): `α = softplus(h_α) + 1`,
    /// `β = softplus(h_β) + 1`; the deterministic action is the mean `α/(α+β)`.
    BetaMean {
        /// Number of action components; must be [`UAV_ACTION_DIM`].
        action_dim: u8,
        /// `h → action_dim` layer giving `h_α`, identity activation.
        #[serde(borrow)]
        alpha: Layer<'a>,
        /// `h → action_dim` layer giving `h_β`, identity activation.
        #[serde(borrow)]
        beta: Layer<'a>,
    },
    /// Categorical over `n` options (UGV); the deterministic action is the argmax of the logits
    /// over unmasked options.
    MaskedArgmax {
        /// Number of options; must equal `dims.ugv_actions`.
        n: u8,
        /// `h → n` logits layer, identity activation.
        #[serde(borrow)]
        logits: Layer<'a>,
    },
    /// As [`Head::BetaMean`], except that the deterministic heading (component 0, an angle
    /// `a₀·2π`) is the circular mean of its Beta distribution — the direction of
    /// `E[exp(i·2π·a₀)]` — instead of the mean `α/(α+β)`, which for a distribution near the
    /// wrap-around point `a₀ = 0 ≡ 1` points away from where the mass is. The speed (component
    /// 1) stays the mean. Version 3 and later; what `agsc export` writes.
    BetaCircularMean {
        /// Number of action components; must be [`UAV_ACTION_DIM`].
        action_dim: u8,
        /// `h → action_dim` layer giving `h_α`, identity activation.
        #[serde(borrow)]
        alpha: Layer<'a>,
        /// `h → action_dim` layer giving `h_β`, identity activation.
        #[serde(borrow)]
        beta: Layer<'a>,
    },
}

/// How a UAV head turns its Beta distributions into the deterministic action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BetaRule {
    /// Every component is the Beta mean `α/(α+β)` ([`Head::BetaMean`]).
    Mean,
    /// The heading is the circular mean, the speed the Beta mean ([`Head::BetaCircularMean`]).
    CircularHeading,
}

impl<'a> Head<'a> {
    /// A UAV head's `(action_dim, alpha, beta, rule)`; `None` for the UGV head.
    pub fn beta(&self) -> Option<(u8, &Layer<'a>, &Layer<'a>, BetaRule)> {
        match self {
            Head::BetaMean {
                action_dim,
                alpha,
                beta,
            } => Some((*action_dim, alpha, beta, BetaRule::Mean)),
            Head::BetaCircularMean {
                action_dim,
                alpha,
                beta,
            } => Some((*action_dim, alpha, beta, BetaRule::CircularHeading)),
            Head::MaskedArgmax { .. } => None,
        }
    }
}

/// Fixed-capacity list of an actor's hidden layers.
pub type Trunk<'a> = heapless::Vec<Layer<'a>, MAX_TRUNK_LAYERS>;

/// The actor network: hidden trunk then head.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Actor<'a> {
    /// Hidden layers, applied in order (`obs_dim → … → h`); may be empty.
    #[serde(borrow)]
    pub trunk: Trunk<'a>,
    /// Output head, reading the last trunk output (or the observation if the trunk is empty).
    #[serde(borrow)]
    pub head: Head<'a>,
}

impl<'a> Actor<'a> {
    /// All layers in evaluation order: trunk, then α and β (or the logits).
    pub fn layers(&self) -> impl Iterator<Item = &Layer<'a>> + '_ {
        let (first, second) = match &self.head {
            Head::BetaMean { alpha, beta, .. } | Head::BetaCircularMean { alpha, beta, .. } => {
                (alpha, Some(beta))
            }
            Head::MaskedArgmax { logits, .. } => (logits, None),
        };
        self.trunk
            .iter()
            .chain(core::iter::once(first))
            .chain(second)
    }
}

/// One entry of a road-grid node's candidate list.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridCandidate {
    /// Grid index of the destination node.
    pub node: u16,
    /// Shortest road-path length in metres; `+∞` means unreachable (the action is masked).
    pub length: f32,
}

impl GridCandidate {
    /// Whether the candidate may be chosen (finite path length).
    pub fn is_reachable(&self) -> bool {
        self.length.is_finite()
    }
}

/// Road grid of a UGV blob: grid-node coordinates and each node's ranked candidate list.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RoadGrid<'a> {
    /// Number of grid nodes (≥ 1).
    pub num_nodes: u16,
    /// Candidates per node; must equal `dims.ugv_actions`.
    pub k: u8,
    /// `num_nodes` × (`x`, `y`) campus metres as little-endian `f64` ([`NODE_BYTES`] per node).
    #[serde(serialize_with = "as_bytes")]
    pub nodes: &'a [u8],
    /// `num_nodes · k` entries of [`CANDIDATE_BYTES`]: grid index `u16` LE, length `f32` LE.
    /// Node `n`'s list is entries `n·k .. (n+1)·k`, sorted by length; entry 0 is `n` itself at
    /// length 0 ("stay").
    #[serde(serialize_with = "as_bytes")]
    pub candidates: &'a [u8],
}

impl RoadGrid<'_> {
    /// Position `[x, y]` (campus metres) of grid node `n`.
    pub fn node(&self, n: usize) -> Option<[f64; 2]> {
        let start = n.checked_mul(NODE_BYTES)?;
        let b = self.nodes.get(start..start.checked_add(NODE_BYTES)?)?;
        let (x, y) = b.split_at(8);
        Some([le_f64(x)?, le_f64(y)?])
    }

    /// Candidate `j` of node `n`.
    pub fn candidate(&self, n: usize, j: usize) -> Option<GridCandidate> {
        if j >= usize::from(self.k) {
            return None;
        }
        let entry = n.checked_mul(usize::from(self.k))?.checked_add(j)?;
        let start = entry.checked_mul(CANDIDATE_BYTES)?;
        let b = self
            .candidates
            .get(start..start.checked_add(CANDIDATE_BYTES)?)?;
        let (idx, len) = b.split_at(2);
        Some(GridCandidate {
            node: u16::from_le_bytes([*idx.first()?, *idx.get(1)?]),
            length: le_f32_at(len, 0)?,
        })
    }

    /// Writes node `n`'s action mask (`true` = reachable) into `mask[..k]`; returns `None` if `n`
    /// is out of range or `mask` is shorter than `k`.
    pub fn fill_mask(&self, n: usize, mask: &mut [bool]) -> Option<()> {
        let out = mask.get_mut(..usize::from(self.k))?;
        for (j, m) in out.iter_mut().enumerate() {
            *m = self.candidate(n, j)?.is_reachable();
        }
        Some(())
    }

    /// Index of the grid node nearest (Euclidean) to `(x, y)`, or `None` for an empty grid.
    pub fn nearest_node(&self, x: f64, y: f64) -> Option<u16> {
        let mut best: Option<(u16, f64)> = None;
        for n in 0..self.num_nodes {
            let [nx, ny] = self.node(usize::from(n))?;
            let d = (nx - x) * (nx - x) + (ny - y) * (ny - y);
            if best.is_none_or(|(_, bd)| d < bd) {
                best = Some((n, d));
            }
        }
        best.map(|(n, _)| n)
    }
}

/// A decoded policy blob (wire representation, borrowing from the input bytes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyBlob<'a> {
    /// Must be [`MAGIC`].
    pub magic: [u8; 4],
    /// Must be [`FORMAT_VERSION`].
    pub version: u16,
    /// Campus and profile.
    #[serde(borrow)]
    pub scenario: ScenarioId<'a>,
    /// Scenario dimensions.
    pub dims: Dims,
    /// Which agent this policy drives.
    pub agent: AgentId,
    /// Observation normalisers.
    pub obs: ObsNormalisers,
    /// Campus metre frame.
    pub frame: WireFrame,
    /// `num_poi` × (`x`, `y`) campus metres as little-endian `f32` ([`POI_BYTES`] per PoI).
    #[serde(serialize_with = "as_bytes")]
    pub pois: &'a [u8],
    /// The actor network.
    #[serde(borrow)]
    pub actor: Actor<'a>,
    /// Road grid: `Some` exactly for UGV blobs.
    #[serde(borrow)]
    pub road: Option<RoadGrid<'a>>,
    /// The scenario conditions the policy was trained for: `Some` in every version-2 blob,
    /// `None` when a version-1 blob (which ends after `road`) was read.
    pub conditions: Option<Conditions>,
}

/// The version-1 layout: [`PolicyBlob`] without `conditions`.
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct PolicyBlobV1<'a> {
    magic: [u8; 4],
    version: u16,
    #[serde(borrow)]
    scenario: ScenarioId<'a>,
    dims: Dims,
    agent: AgentId,
    obs: ObsNormalisers,
    frame: WireFrame,
    #[cfg_attr(test, serde(serialize_with = "as_bytes"))]
    pois: &'a [u8],
    #[serde(borrow)]
    actor: Actor<'a>,
    #[serde(borrow)]
    road: Option<RoadGrid<'a>>,
}

impl<'a> From<PolicyBlobV1<'a>> for PolicyBlob<'a> {
    fn from(b: PolicyBlobV1<'a>) -> Self {
        PolicyBlob {
            magic: b.magic,
            version: b.version,
            scenario: b.scenario,
            dims: b.dims,
            agent: b.agent,
            obs: b.obs,
            frame: b.frame,
            pois: b.pois,
            actor: b.actor,
            road: b.road,
            conditions: None,
        }
    }
}

/// Serialise a borrowed byte slice with `serialize_bytes` (varint length + raw bytes).
fn as_bytes<S: Serializer>(bytes: &&[u8], serializer: S) -> Result<S::Ok, S::Error> {
    serializer.serialize_bytes(bytes)
}

/// The part of the encoding that is stable across versions: magic and version.
#[derive(Deserialize)]
struct Header {
    magic: [u8; 4],
    version: u16,
}

impl<'a> PolicyBlob<'a> {
    /// Decodes and validates a blob, borrowing every array from `bytes`. Never panics.
    ///
    /// Checks, in order: length ([`BlobError::TooShort`]), magic ([`BlobError::BadMagic`]),
    /// CRC ([`BlobError::CrcMismatch`]), version ([`BlobError::UnsupportedVersion`]), postcard
    /// decoding ([`BlobError::Malformed`], [`BlobError::TrailingBytes`]), then
    /// [`PolicyBlob::validate`] ([`BlobError::Invalid`]).
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        if bytes.len() < MIN_BLOB_LEN {
            return Err(BlobError::TooShort { len: bytes.len() });
        }
        if bytes.get(..MAGIC.len()) != Some(&MAGIC[..]) {
            return Err(BlobError::BadMagic);
        }
        let (body, trailer) = bytes
            .split_last_chunk::<CRC_LEN>()
            .ok_or(BlobError::TooShort { len: bytes.len() })?;
        let stored = u32::from_le_bytes(*trailer);
        let computed = crc32(body);
        if stored != computed {
            return Err(BlobError::CrcMismatch { stored, computed });
        }
        let (header, _) =
            postcard::take_from_bytes::<Header>(body).map_err(|_| BlobError::Malformed)?;
        if header.magic != MAGIC {
            return Err(BlobError::BadMagic);
        }
        if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&header.version) {
            return Err(BlobError::UnsupportedVersion {
                found: header.version,
            });
        }
        let (blob, rest) = if header.version == 1 {
            let (v1, rest) = postcard::take_from_bytes::<PolicyBlobV1<'a>>(body)
                .map_err(|_| BlobError::Malformed)?;
            (PolicyBlob::from(v1), rest)
        } else {
            postcard::take_from_bytes::<PolicyBlob<'a>>(body).map_err(|_| BlobError::Malformed)?
        };
        if !rest.is_empty() {
            return Err(BlobError::TrailingBytes { extra: rest.len() });
        }
        blob.validate()?;
        Ok(blob)
    }

    /// Validates, encodes into `buf` and appends the CRC; returns the number of bytes written.
    /// Only [`FORMAT_VERSION`] is written.
    pub fn encode_into(&self, buf: &mut [u8]) -> Result<usize, BlobError> {
        if self.version != FORMAT_VERSION {
            return Err(BlobError::UnsupportedVersion {
                found: self.version,
            });
        }
        self.validate()?;
        self.encode_unchecked(buf)
    }

    /// Exact encoded length including the CRC trailer (does not validate).
    pub fn encoded_len(&self) -> Result<usize, BlobError> {
        let body = postcard::serialize_with_flavor(self, postcard::ser_flavors::Size::default())
            .map_err(|_| BlobError::Malformed)?;
        Ok(body + CRC_LEN)
    }

    /// Encodes without validation (used by the tests to produce inconsistent blobs).
    fn encode_unchecked(&self, buf: &mut [u8]) -> Result<usize, BlobError> {
        let cap = buf
            .len()
            .checked_sub(CRC_LEN)
            .ok_or(BlobError::BufferTooSmall)?;
        let body_len = match postcard::to_slice(self, buf.get_mut(..cap).unwrap_or_default()) {
            Ok(used) => used.len(),
            Err(postcard::Error::SerializeBufferFull) => return Err(BlobError::BufferTooSmall),
            Err(_) => return Err(BlobError::Malformed),
        };
        let crc = crc32(buf.get(..body_len).unwrap_or_default());
        buf.get_mut(body_len..body_len + CRC_LEN)
            .ok_or(BlobError::BufferTooSmall)?
            .copy_from_slice(&crc.to_le_bytes());
        Ok(body_len + CRC_LEN)
    }

    /// Checks every consistency rule listed in [`Invalid`] (and magic and version).
    pub fn validate(&self) -> Result<(), BlobError> {
        if self.magic != MAGIC {
            return Err(BlobError::BadMagic);
        }
        if !(OLDEST_READABLE_VERSION..=FORMAT_VERSION).contains(&self.version) {
            return Err(BlobError::UnsupportedVersion {
                found: self.version,
            });
        }
        match (self.version, self.conditions) {
            (1, None) => {}
            (1, Some(_)) => return Err(BlobError::Malformed),
            (_, None) => return Err(Invalid::Conditions.into()),
            (_, Some(c)) => {
                let ok = [c.sinr_threshold, c.nei_range, c.uav_speed_max, c.tau_move]
                    .into_iter()
                    .all(|v| v.is_finite() && v > 0.0);
                if !ok {
                    return Err(Invalid::Conditions.into());
                }
            }
        }
        if self.version < 3 && matches!(self.actor.head, Head::BetaCircularMean { .. }) {
            // Postcard tag 2 of `Head` did not exist before version 3.
            return Err(BlobError::Malformed);
        }
        let name = self.scenario.campus.as_bytes();
        if name.is_empty()
            || name.len() > MAX_CAMPUS_NAME_LEN
            || !name.iter().all(|b| b.is_ascii_graphic())
        {
            return Err(Invalid::CampusName.into());
        }
        let o = &self.obs;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let normalisers_ok = [o.max_x, o.max_y, o.e0_uav, o.e0_ugv, o.d0, o.obs_range]
            .into_iter()
            .all(positive);
        let height_ok = o.uav_height.is_finite() && o.uav_height >= 0.0;
        if !normalisers_ok || !height_ok {
            return Err(Invalid::Normaliser.into());
        }
        let fr = &self.frame;
        let (ll, ur) = (fr.lower_left, fr.upper_right);
        if ![ll.lon, ll.lat, ur.lon, ur.lat]
            .into_iter()
            .all(f64::is_finite)
            || ll.lon >= ur.lon
            || ll.lat >= ur.lat
            || !positive(fr.max_dis_x)
            || !positive(fr.max_dis_y)
        {
            return Err(Invalid::Frame.into());
        }

        let d = &self.dims;
        if d.num_agents() == 0 || (d.num_ugv > 0 && d.ugv_actions == 0) {
            return Err(Invalid::Agents.into());
        }
        if u32::from(d.obs_dim) != d.expected_obs_dim() {
            return Err(Invalid::ObsDim {
                expected: d.expected_obs_dim(),
                found: d.obs_dim,
            }
            .into());
        }
        if u32::from(self.agent.index) >= d.num_agents() {
            return Err(Invalid::AgentIndex.into());
        }
        let kind_from_index = if self.agent.index < d.num_uav {
            AgentKind::Uav
        } else {
            AgentKind::Ugv
        };
        if self.agent.kind != kind_from_index {
            return Err(Invalid::AgentKind.into());
        }
        if self.pois.len() != usize::from(d.num_poi) * POI_BYTES
            || !le_f32s(self.pois).all(f32::is_finite)
        {
            return Err(Invalid::Pois.into());
        }

        self.validate_actor()?;
        self.validate_road()
    }

    fn validate_actor(&self) -> Result<(), BlobError> {
        let mut width = self.dims.obs_dim;
        let mut layer_no = 0u8;
        for layer in &self.actor.trunk {
            check_layer(layer, layer_no, width)?;
            width = layer.out_dim;
            layer_no += 1;
        }
        match (&self.actor.head, self.agent.kind) {
            (
                Head::BetaMean {
                    action_dim,
                    alpha,
                    beta,
                }
                | Head::BetaCircularMean {
                    action_dim,
                    alpha,
                    beta,
                },
                AgentKind::Uav,
            ) => {
                for (layer, no) in [(alpha, layer_no), (beta, layer_no + 1)] {
                    check_layer(layer, no, width)?;
                    if layer.activation != Activation::Identity {
                        return Err(Invalid::HeadActivation { layer: no }.into());
                    }
                    if layer.out_dim != u16::from(*action_dim) {
                        return Err(Invalid::HeadDims.into());
                    }
                }
                if *action_dim != UAV_ACTION_DIM {
                    return Err(Invalid::HeadDims.into());
                }
            }
            (Head::MaskedArgmax { n, logits }, AgentKind::Ugv) => {
                check_layer(logits, layer_no, width)?;
                if logits.activation != Activation::Identity {
                    return Err(Invalid::HeadActivation { layer: layer_no }.into());
                }
                if *n != self.dims.ugv_actions || logits.out_dim != u16::from(*n) {
                    return Err(Invalid::HeadDims.into());
                }
            }
            _ => return Err(Invalid::AgentKind.into()),
        }
        Ok(())
    }

    fn validate_road(&self) -> Result<(), BlobError> {
        let road = match (&self.road, self.agent.kind) {
            (None, AgentKind::Uav) => return Ok(()),
            (Some(road), AgentKind::Ugv) => road,
            _ => return Err(Invalid::AgentKind.into()),
        };
        let nodes = usize::from(road.num_nodes);
        let k = usize::from(road.k);
        if road.k != self.dims.ugv_actions
            || nodes == 0
            || road.nodes.len() != nodes * NODE_BYTES
            || road.candidates.len() != nodes * k * CANDIDATE_BYTES
        {
            return Err(Invalid::RoadGrid.into());
        }
        for n in 0..road.num_nodes {
            let [x, y] = road.node(usize::from(n)).ok_or(Invalid::RoadGrid)?;
            if !x.is_finite() || !y.is_finite() {
                return Err(Invalid::NodeValue { node: n }.into());
            }
            let mut previous = 0.0f32;
            for j in 0..k {
                let c = road.candidate(usize::from(n), j).ok_or(Invalid::RoadGrid)?;
                if c.node >= road.num_nodes {
                    return Err(Invalid::CandidateIndex { node: n }.into());
                }
                // `!(a >= b)` also rejects NaN.
                let stay_ok = j != 0 || (c.node == n && c.length == 0.0);
                #[allow(clippy::neg_cmp_op_on_partial_ord)]
                if !(c.length >= previous) || !stay_ok {
                    return Err(Invalid::CandidateLength { node: n }.into());
                }
                previous = c.length;
            }
        }
        Ok(())
    }
}

/// Checks one dense layer against the width it reads.
fn check_layer(layer: &Layer<'_>, no: u8, expected_in: u16) -> Result<(), BlobError> {
    if layer.in_dim == 0 || layer.out_dim == 0 {
        return Err(Invalid::LayerDims { layer: no }.into());
    }
    if layer.in_dim != expected_in {
        return Err(Invalid::LayerChain { layer: no }.into());
    }
    let out = layer.out_len();
    // u16 · u16 fits in u32, so it fits in usize on every supported target; ·4 might not.
    let elems = out * layer.in_len();
    let f32_bytes = |n: usize| n.checked_mul(4);
    let finite = |b: &[u8]| le_f32s(b).all(f32::is_finite);
    match layer.weights {
        Weights::F32 { weights, bias } => {
            if Some(weights.len()) != f32_bytes(elems) {
                return Err(Invalid::WeightBytes { layer: no }.into());
            }
            if Some(bias.len()) != f32_bytes(out) {
                return Err(Invalid::BiasBytes { layer: no }.into());
            }
            if !finite(weights) || !finite(bias) {
                return Err(Invalid::NonFinite { layer: no }.into());
            }
        }
        Weights::Int8 {
            weights,
            scales,
            bias,
        } => {
            if weights.len() != elems {
                return Err(Invalid::WeightBytes { layer: no }.into());
            }
            if Some(scales.len()) != f32_bytes(out) {
                return Err(Invalid::ScaleBytes { layer: no }.into());
            }
            if Some(bias.len()) != f32_bytes(out) {
                return Err(Invalid::BiasBytes { layer: no }.into());
            }
            let scales_ok = le_f32s(scales).all(|s| s.is_finite() && s >= 0.0);
            if !scales_ok || !finite(bias) {
                return Err(Invalid::NonFinite { layer: no }.into());
            }
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Little-endian readers
// ---------------------------------------------------------------------------------------------

/// Iterates over `bytes` as little-endian `f32` (a trailing partial chunk is ignored).
pub fn le_f32s(bytes: &[u8]) -> impl Iterator<Item = f32> + '_ {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

/// The `index`-th little-endian `f32` of `bytes`, or `None` out of range.
pub fn le_f32_at(bytes: &[u8], index: usize) -> Option<f32> {
    let start = index.checked_mul(4)?;
    let b = bytes.get(start..start.checked_add(4)?)?;
    Some(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn le_f64(b: &[u8]) -> Option<f64> {
    let a: [u8; 8] = b.get(..8)?.try_into().ok()?;
    Some(f64::from_le_bytes(a))
}

impl PolicyBlob<'_> {
    /// Position `[x, y]` (campus metres) of PoI `i`.
    pub fn poi(&self, i: usize) -> Option<[f32; 2]> {
        let x = i.checked_mul(2)?;
        Some([
            le_f32_at(self.pois, x)?,
            le_f32_at(self.pois, x.checked_add(1)?)?,
        ])
    }

    /// Numeric format of the actor: `Some` if every layer uses the same one.
    pub fn precision(&self) -> Option<Precision> {
        let mut layers = self.actor.layers();
        let first = layers.next()?.weights.precision();
        layers
            .all(|l| l.weights.precision() == first)
            .then_some(first)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;
    use std::boxed::Box;
    use std::vec;
    use std::vec::Vec;

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        assert_eq!(crc32(b"a"), 0xE8B7_BE43);
    }

    /// Bit-at-a-time reference CRC, independent of the lookup table.
    fn crc32_bitwise(data: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in data {
            crc ^= u32::from(b);
            for _ in 0..8 {
                let mask = (crc & 1).wrapping_neg();
                crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
            }
        }
        !crc
    }

    #[test]
    fn crc32_table_matches_bitwise_definition() {
        let data: Vec<u8> = (0u32..1000)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        for len in [0, 1, 2, 3, 7, 64, 255, 1000] {
            assert_eq!(crc32(&data[..len]), crc32_bitwise(&data[..len]), "{len}");
        }
    }

    /// Owned arrays a small consistent blob borrows from.
    struct Parts {
        pois: Vec<u8>,
        w1: Vec<u8>,
        b1: Vec<u8>,
        wh: Vec<u8>,
        sh: Vec<u8>,
        bh: Vec<u8>,
        nodes: Vec<u8>,
        cands: Vec<u8>,
    }

    const HIDDEN: u16 = 3;

    fn f32_bytes(v: impl IntoIterator<Item = f32>) -> Vec<u8> {
        v.into_iter().flat_map(f32::to_le_bytes).collect()
    }

    /// 1 UAV + 1 UGV, 2 PoIs → obs_dim 14, UGV agent, 3 actions, 4 road nodes.
    fn parts() -> Parts {
        let obs = 14usize;
        let h = usize::from(HIDDEN);
        let mut cands = Vec::new();
        for n in 0u16..4 {
            for (j, len) in [0.0f32, 10.0, f32::INFINITY].into_iter().enumerate() {
                let idx = (n + j as u16) % 4;
                cands.extend_from_slice(&idx.to_le_bytes());
                cands.extend_from_slice(&len.to_le_bytes());
            }
        }
        Parts {
            pois: f32_bytes([1.0, 2.0, 3.0, 4.0]),
            w1: f32_bytes((0..obs * h).map(|i| i as f32 * 0.01)),
            b1: f32_bytes((0..h).map(|i| i as f32)),
            wh: (0..3 * h).map(|i| (i as i8 - 4) as u8).collect(),
            sh: f32_bytes([0.5; 3]),
            bh: f32_bytes([0.1, 0.2, 0.3]),
            nodes: (0..8).flat_map(|i| f64::to_le_bytes(i as f64)).collect(),
            cands,
        }
    }

    fn blob(p: &Parts) -> PolicyBlob<'_> {
        let mut trunk = Trunk::new();
        trunk
            .push(Layer {
                in_dim: 14,
                out_dim: HIDDEN,
                activation: Activation::Tanh,
                weights: Weights::F32 {
                    weights: &p.w1,
                    bias: &p.b1,
                },
            })
            .unwrap();
        PolicyBlob {
            magic: MAGIC,
            version: FORMAT_VERSION,
            scenario: ScenarioId {
                campus: "purdue",
                profile: WireProfile::Reference,
            },
            dims: Dims {
                num_uav: 1,
                num_ugv: 1,
                num_poi: 2,
                num_subchannel: 3,
                obs_dim: 14,
                ugv_actions: 3,
            },
            agent: AgentId {
                index: 1,
                kind: AgentKind::Ugv,
            },
            obs: ObsNormalisers {
                max_x: 1221.0,
                max_y: 1672.0,
                e0_uav: 1.5e6,
                e0_ugv: 2.0e6,
                d0: 2e9,
                obs_range: 305.25,
                uav_height: 50.0,
            },
            frame: WireFrame {
                lower_left: LonLat {
                    lon: -86.93,
                    lat: 40.4203,
                },
                upper_right: LonLat {
                    lon: -86.9103,
                    lat: 40.4313,
                },
                max_dis_x: 1_221.471_088_398_821_2,
                max_dis_y: 1_671.899_566_638_297_5,
            },
            pois: &p.pois,
            actor: Actor {
                trunk,
                head: Head::MaskedArgmax {
                    n: 3,
                    logits: Layer {
                        in_dim: HIDDEN,
                        out_dim: 3,
                        activation: Activation::Identity,
                        weights: Weights::Int8 {
                            weights: &p.wh,
                            scales: &p.sh,
                            bias: &p.bh,
                        },
                    },
                },
            },
            road: Some(RoadGrid {
                num_nodes: 4,
                k: 3,
                nodes: &p.nodes,
                candidates: &p.cands,
            }),
            conditions: Some(Conditions {
                sinr_threshold: 1.0,
                nei_range: 305.25,
                uav_speed_max: 20.0,
                tau_move: 10.0,
            }),
        }
    }

    fn encode(b: &PolicyBlob<'_>) -> Vec<u8> {
        let mut buf = vec![0u8; 4096];
        let n = b.encode_unchecked(&mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn roundtrip_small_blob() {
        let p = parts();
        let b = blob(&p);
        let mut buf = vec![0u8; 4096];
        let n = b.encode_into(&mut buf).unwrap();
        assert_eq!(n, b.encoded_len().unwrap());
        assert_eq!(&buf[..4], b"AGSC");
        assert_eq!(buf[4], 3, "version 3 is a one-byte varint");
        let decoded = PolicyBlob::from_bytes(&buf[..n]).unwrap();
        assert_eq!(decoded, b);
        assert_eq!(decoded.poi(1), Some([3.0, 4.0]));
        assert_eq!(decoded.poi(2), None);
        assert_eq!(decoded.poi(usize::MAX), None);
        let road = decoded.road.unwrap();
        assert_eq!(road.node(3), Some([6.0, 7.0]));
        assert_eq!(
            road.candidate(2, 1),
            Some(GridCandidate {
                node: 3,
                length: 10.0
            })
        );
        let mut mask = [true; 3];
        road.fill_mask(0, &mut mask).unwrap();
        assert_eq!(mask, [true, true, false]);
        assert_eq!(road.nearest_node(5.9, 7.2), Some(3));
        let logits = match decoded.actor.head {
            Head::MaskedArgmax { logits, .. } => logits,
            Head::BetaMean { .. } | Head::BetaCircularMean { .. } => unreachable!(),
        };
        assert_eq!(logits.weight(0, 0), Some(-2.0));
        assert_eq!(decoded.precision(), None);
        assert_eq!(decoded.actor.layers().count(), 2);
    }

    #[test]
    fn buffer_too_small() {
        let p = parts();
        let b = blob(&p);
        let n = b.encoded_len().unwrap();
        for len in [0, 3, 4, n - 5, n - 1] {
            let mut buf = vec![0u8; len];
            assert_eq!(b.encode_into(&mut buf), Err(BlobError::BufferTooSmall));
        }
        let mut buf = vec![0u8; n];
        assert_eq!(b.encode_into(&mut buf), Ok(n));
    }

    #[test]
    fn every_truncation_and_byte_flip_is_rejected() {
        let p = parts();
        let bytes = encode(&blob(&p));
        for len in 0..bytes.len() {
            let err = PolicyBlob::from_bytes(&bytes[..len]).unwrap_err();
            match len {
                0..MIN_BLOB_LEN => assert_eq!(err, BlobError::TooShort { len }),
                _ => assert!(matches!(err, BlobError::CrcMismatch { .. }), "{len}: {err}"),
            }
        }
        let mut corrupt = bytes.clone();
        for i in 0..bytes.len() {
            for flip in [0x01u8, 0x80, 0xFF] {
                corrupt[i] ^= flip;
                let err = PolicyBlob::from_bytes(&corrupt).unwrap_err();
                if i < 4 {
                    assert_eq!(err, BlobError::BadMagic);
                } else {
                    assert!(matches!(err, BlobError::CrcMismatch { .. }), "{i}: {err}");
                }
                corrupt[i] ^= flip;
            }
        }
        assert!(PolicyBlob::from_bytes(&corrupt).is_ok());
    }

    /// Re-seals `bytes` (without its CRC) with a fresh CRC.
    fn reseal(mut body: Vec<u8>) -> Vec<u8> {
        let crc = crc32(&body);
        body.extend_from_slice(&crc.to_le_bytes());
        body
    }

    #[test]
    fn version_and_trailing_bytes() {
        let p = parts();
        let bytes = encode(&blob(&p));
        let body = bytes[..bytes.len() - CRC_LEN].to_vec();
        let mut v4 = body.clone();
        v4[4] = 4;
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(v4)),
            Err(BlobError::UnsupportedVersion { found: 4 })
        );
        // Versions 2 and 3 share the layout: a body relabelled as version 2 still loads.
        let mut v2 = body.clone();
        v2[4] = 2;
        assert_eq!(PolicyBlob::from_bytes(&reseal(v2)).unwrap().version, 2);
        let mut v0 = body.clone();
        v0[4] = 0;
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(v0)),
            Err(BlobError::UnsupportedVersion { found: 0 })
        );
        // A version-2/3 body relabelled as version 1 has the conditions left over.
        let mut relabelled = body.clone();
        relabelled[4] = 1;
        assert!(matches!(
            PolicyBlob::from_bytes(&reseal(relabelled)),
            Err(BlobError::TrailingBytes { .. })
        ));
        let mut long = body.clone();
        long.extend_from_slice(&[0, 0]);
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(long)),
            Err(BlobError::TrailingBytes { extra: 2 })
        );
        let short = body[..body.len() - 1].to_vec();
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(short)),
            Err(BlobError::Malformed)
        );
        // A resealed blob whose magic is wrong still fails on the magic.
        let mut magic = body.clone();
        magic[0] = b'X';
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(magic)),
            Err(BlobError::BadMagic)
        );
        // An unknown profile variant is a decoding error.
        let campus_len = usize::from(body[5]);
        let mut profile = body;
        profile[6 + campus_len] = 7;
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(profile)),
            Err(BlobError::Malformed)
        );
    }

    #[test]
    fn version_1_blobs_still_load() {
        let p = parts();
        let b = blob(&p);
        let old = PolicyBlobV1 {
            magic: MAGIC,
            version: 1,
            scenario: b.scenario,
            dims: b.dims,
            agent: b.agent,
            obs: b.obs,
            frame: b.frame,
            pois: b.pois,
            actor: b.actor.clone(),
            road: b.road,
        };
        let mut buf = [0u8; 4096];
        let body_len = postcard::to_slice(&old, &mut buf).unwrap().len();
        let crc = crc32(&buf[..body_len]);
        buf[body_len..body_len + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        let bytes = &buf[..body_len + CRC_LEN];
        let v2 = encode(&b);
        assert_eq!(
            bytes.len() + 1 + 4 * 8,
            v2.len(),
            "v2 appends Some + four f64"
        );
        let decoded = PolicyBlob::from_bytes(bytes).unwrap();
        assert_eq!(decoded.version, 1);
        assert_eq!(decoded.conditions, None);
        assert_eq!(
            PolicyBlob {
                version: FORMAT_VERSION,
                conditions: b.conditions,
                ..decoded.clone()
            },
            b
        );
        // Version 1 is read, never written.
        let mut buf = [0u8; 4096];
        assert_eq!(
            decoded.encode_into(&mut buf),
            Err(BlobError::UnsupportedVersion { found: 1 })
        );
    }

    /// Encodes a deliberately inconsistent blob without validation and checks that both the
    /// decoder and the validating encoder report `expected`.
    fn assert_invalid(b: &PolicyBlob<'_>, expected: Invalid) {
        let bytes = encode(b);
        assert_eq!(
            PolicyBlob::from_bytes(&bytes),
            Err(BlobError::Invalid(expected))
        );
        let mut buf = vec![0u8; 4096];
        assert_eq!(b.encode_into(&mut buf), Err(BlobError::Invalid(expected)));
    }

    fn trunk0<'a, 'b>(b: &'b mut PolicyBlob<'a>) -> &'b mut Layer<'a> {
        &mut b.actor.trunk[0]
    }

    fn logits<'a, 'b>(b: &'b mut PolicyBlob<'a>) -> &'b mut Layer<'a> {
        match &mut b.actor.head {
            Head::MaskedArgmax { logits, .. } => logits,
            Head::BetaMean { alpha, .. } | Head::BetaCircularMean { alpha, .. } => alpha,
        }
    }

    type Edit<'a, 'c> = Box<dyn Fn(&mut PolicyBlob<'a>) + 'c>;

    /// Boxes an edit closure, fixing the blob lifetime for the whole case list.
    fn boxed<'a, 'c>(f: impl Fn(&mut PolicyBlob<'a>) + 'c) -> Edit<'a, 'c> {
        Box::new(f)
    }

    #[test]
    fn inconsistent_blobs_are_rejected() {
        let p = parts();
        let good = blob(&p);
        let short = &p.w1[..p.w1.len() - 4];
        let nan = f32_bytes([f32::NAN, 0.0, 0.0]);
        let neg_scale = f32_bytes([-1.0, 0.0, 0.0]);
        let three = f32_bytes([0.0; 3]);
        let bad_nodes = {
            let mut n = p.nodes.clone();
            n[8..16].copy_from_slice(&f64::NAN.to_le_bytes());
            n
        };
        let patch_cand = |entry: usize, idx: u16, len: f32| {
            let mut c = p.cands.clone();
            c[entry * 6..entry * 6 + 2].copy_from_slice(&idx.to_le_bytes());
            c[entry * 6 + 2..entry * 6 + 6].copy_from_slice(&len.to_le_bytes());
            c
        };
        let cand_oob = patch_cand(4, 9, 10.0);
        let cand_nan = patch_cand(4, 2, f32::NAN);
        let cand_unsorted = patch_cand(5, 0, 5.0);
        let cand_no_stay = patch_cand(3, 2, 0.0);

        let cases = vec![
            (Invalid::CampusName, boxed(|b| b.scenario.campus = "")),
            (
                Invalid::CampusName,
                boxed(|b| b.scenario.campus = "a campus"),
            ),
            (Invalid::Normaliser, boxed(|b| b.obs.d0 = 0.0)),
            (Invalid::Normaliser, boxed(|b| b.obs.max_x = f64::NAN)),
            (Invalid::Frame, boxed(|b| b.frame.max_dis_y = -1.0)),
            (
                Invalid::Frame,
                boxed(|b| b.frame.upper_right.lat = b.frame.lower_left.lat),
            ),
            (
                Invalid::ObsDim {
                    expected: 17,
                    found: 14,
                },
                boxed(|b| b.dims.num_poi = 3),
            ),
            (Invalid::Agents, boxed(|b| b.dims.ugv_actions = 0)),
            (Invalid::AgentIndex, boxed(|b| b.agent.index = 2)),
            (Invalid::AgentKind, boxed(|b| b.agent.index = 0)),
            (Invalid::Pois, boxed(|b| b.pois = &p.pois[..8])),
            (Invalid::Pois, boxed(|b| b.pois = &nan[..8])),
            (
                Invalid::LayerChain { layer: 0 },
                boxed(|b| trunk0(b).in_dim = 13),
            ),
            (
                Invalid::LayerDims { layer: 1 },
                boxed(|b| logits(b).in_dim = 0),
            ),
            (
                Invalid::LayerChain { layer: 1 },
                boxed(|b| logits(b).in_dim = 4),
            ),
            (
                Invalid::WeightBytes { layer: 0 },
                boxed(|b| {
                    trunk0(b).weights = Weights::F32 {
                        weights: short,
                        bias: &p.b1,
                    }
                }),
            ),
            (
                Invalid::BiasBytes { layer: 0 },
                boxed(|b| {
                    trunk0(b).weights = Weights::F32 {
                        weights: &p.w1,
                        bias: &p.b1[..8],
                    }
                }),
            ),
            (
                Invalid::NonFinite { layer: 0 },
                boxed(|b| {
                    trunk0(b).weights = Weights::F32 {
                        weights: &p.w1,
                        bias: &nan,
                    }
                }),
            ),
            (
                Invalid::WeightBytes { layer: 1 },
                boxed(|b| {
                    logits(b).weights = Weights::Int8 {
                        weights: &p.wh[1..],
                        scales: &p.sh,
                        bias: &p.bh,
                    }
                }),
            ),
            (
                Invalid::ScaleBytes { layer: 1 },
                boxed(|b| {
                    logits(b).weights = Weights::Int8 {
                        weights: &p.wh,
                        scales: &p.sh[4..],
                        bias: &p.bh,
                    }
                }),
            ),
            (
                Invalid::NonFinite { layer: 1 },
                boxed(|b| {
                    logits(b).weights = Weights::Int8 {
                        weights: &p.wh,
                        scales: &neg_scale,
                        bias: &p.bh,
                    }
                }),
            ),
            (
                Invalid::HeadActivation { layer: 1 },
                boxed(|b| logits(b).activation = Activation::Relu),
            ),
            (
                Invalid::HeadDims,
                boxed(|b| {
                    if let Head::MaskedArgmax { n, .. } = &mut b.actor.head {
                        *n = 2;
                    }
                }),
            ),
            (
                Invalid::AgentKind,
                boxed(|b| {
                    let l = *logits(b);
                    b.actor.head = Head::BetaMean {
                        action_dim: 3,
                        alpha: l,
                        beta: l,
                    };
                }),
            ),
            (Invalid::AgentKind, boxed(|b| b.road = None)),
            (
                Invalid::RoadGrid,
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.num_nodes = 3;
                    }
                }),
            ),
            (
                Invalid::RoadGrid,
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.candidates = &r.candidates[6..];
                    }
                }),
            ),
            (
                Invalid::NodeValue { node: 0 },
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.nodes = &bad_nodes;
                    }
                }),
            ),
            (
                Invalid::CandidateIndex { node: 1 },
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.candidates = &cand_oob;
                    }
                }),
            ),
            (
                Invalid::CandidateLength { node: 1 },
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.candidates = &cand_nan;
                    }
                }),
            ),
            (
                Invalid::CandidateLength { node: 1 },
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.candidates = &cand_unsorted;
                    }
                }),
            ),
            (
                Invalid::CandidateLength { node: 1 },
                boxed(|b| {
                    if let Some(r) = &mut b.road {
                        r.candidates = &cand_no_stay;
                    }
                }),
            ),
            (Invalid::Conditions, boxed(|b| b.conditions = None)),
            (
                Invalid::Conditions,
                boxed(|b| {
                    if let Some(c) = &mut b.conditions {
                        c.sinr_threshold = f64::NAN;
                    }
                }),
            ),
            (
                Invalid::Conditions,
                boxed(|b| {
                    if let Some(c) = &mut b.conditions {
                        c.nei_range = 0.0;
                    }
                }),
            ),
        ];
        for (expected, edit) in cases {
            let mut b = good.clone();
            edit(&mut b);
            assert_invalid(&b, expected);
        }
        // The three-element buffer is also a valid f32 bias of the logits layer.
        let mut b = good.clone();
        logits(&mut b).weights = Weights::Int8 {
            weights: &p.wh,
            scales: &p.sh,
            bias: &three,
        };
        assert!(b.validate().is_ok());
    }

    #[test]
    fn uav_blob_roundtrip_and_head_rules() {
        let p = parts();
        let alpha_w = f32_bytes((0..6).map(|i| i as f32));
        let bias2 = f32_bytes([0.0, 1.0]);
        let mut b = blob(&p);
        b.agent = AgentId {
            index: 0,
            kind: AgentKind::Uav,
        };
        b.road = None;
        let head_layer = Layer {
            in_dim: HIDDEN,
            out_dim: 2,
            activation: Activation::Identity,
            weights: Weights::F32 {
                weights: &alpha_w,
                bias: &bias2,
            },
        };
        b.actor.head = Head::BetaMean {
            action_dim: 2,
            alpha: head_layer,
            beta: head_layer,
        };
        let bytes = encode(&b);
        assert_eq!(PolicyBlob::from_bytes(&bytes).unwrap(), b);
        assert_eq!(b.precision(), Some(Precision::F32));
        let mut three = b.clone();
        three.actor.head = Head::BetaMean {
            action_dim: 3,
            alpha: head_layer,
            beta: head_layer,
        };
        assert_invalid(&three, Invalid::HeadDims);
        let mut with_road = b.clone();
        with_road.road = blob(&p).road;
        assert_invalid(&with_road, Invalid::AgentKind);

        // The circular-heading head round-trips, states its rule, and is refused in a blob
        // that claims a version from before it existed.
        let mut circ = b.clone();
        circ.actor.head = Head::BetaCircularMean {
            action_dim: 2,
            alpha: head_layer,
            beta: head_layer,
        };
        let bytes = encode(&circ);
        assert_eq!(PolicyBlob::from_bytes(&bytes).unwrap(), circ);
        assert_eq!(
            circ.actor.head.beta().map(|h| h.3),
            Some(BetaRule::CircularHeading)
        );
        assert_eq!(b.actor.head.beta().map(|h| h.3), Some(BetaRule::Mean));
        let mut old = bytes[..bytes.len() - CRC_LEN].to_vec();
        old[4] = 2;
        assert_eq!(
            PolicyBlob::from_bytes(&reseal(old)),
            Err(BlobError::Malformed)
        );
        let mut three = circ.clone();
        three.actor.head = Head::BetaCircularMean {
            action_dim: 3,
            alpha: head_layer,
            beta: head_layer,
        };
        assert_invalid(&three, Invalid::HeadDims);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..512)) {
            let _ = PolicyBlob::from_bytes(&bytes);
        }

        #[test]
        fn arbitrary_body_with_valid_crc_never_panics(
            tail in proptest::collection::vec(proptest::num::u8::ANY, 0..512),
        ) {
            let mut body = MAGIC.to_vec();
            body.push(1);
            body.extend_from_slice(&tail);
            let _ = PolicyBlob::from_bytes(&reseal(body));
        }

        #[test]
        fn mutated_valid_body_never_panics(
            edits in proptest::collection::vec((0usize..4096, proptest::num::u8::ANY), 1..8),
        ) {
            let p = parts();
            let bytes = encode(&blob(&p));
            let mut body = bytes[..bytes.len() - CRC_LEN].to_vec();
            for (pos, val) in edits {
                let i = pos % body.len();
                body[i] = val;
            }
            let _ = PolicyBlob::from_bytes(&reseal(body));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Wire ↔ logical representation
// ---------------------------------------------------------------------------------------------
//
// The schema types above are the *wire* representation (what postcard writes). The logical types
// the simulator and the agent compute with live in `params`, `frame` and `obs`; these conversions
// are the only bridge, so both sides read a blob the same way.

impl From<crate::params::Profile> for WireProfile {
    fn from(p: crate::params::Profile) -> Self {
        match p {
            crate::params::Profile::Reference => WireProfile::Reference,
            crate::params::Profile::Paper => WireProfile::Paper,
        }
    }
}

impl From<WireProfile> for crate::params::Profile {
    fn from(p: WireProfile) -> Self {
        match p {
            WireProfile::Reference => crate::params::Profile::Reference,
            WireProfile::Paper => crate::params::Profile::Paper,
        }
    }
}

impl From<crate::frame::CampusFrame> for WireFrame {
    fn from(f: crate::frame::CampusFrame) -> Self {
        WireFrame {
            lower_left: LonLat {
                lon: f.ll_lon,
                lat: f.ll_lat,
            },
            upper_right: LonLat {
                lon: f.ur_lon,
                lat: f.ur_lat,
            },
            max_dis_x: f.max_dis_x,
            max_dis_y: f.max_dis_y,
        }
    }
}

impl From<WireFrame> for crate::frame::CampusFrame {
    fn from(f: WireFrame) -> Self {
        crate::frame::CampusFrame {
            ll_lon: f.lower_left.lon,
            ll_lat: f.lower_left.lat,
            ur_lon: f.upper_right.lon,
            ur_lat: f.upper_right.lat,
            max_dis_x: f.max_dis_x,
            max_dis_y: f.max_dis_y,
        }
    }
}

impl ObsNormalisers {
    /// The wire normalisers of a scenario.
    pub fn of(s: &crate::params::Scenario) -> ObsNormalisers {
        ObsNormalisers {
            max_x: s.max_x,
            max_y: s.max_y,
            e0_uav: s.uav_energy0,
            e0_ugv: s.ugv_energy0,
            d0: s.poi_data0,
            obs_range: s.obs_range,
            uav_height: s.uav_height(),
        }
    }
}

impl PolicyBlob<'_> {
    /// The observation parameters this policy was trained with, for
    /// [`crate::obs::build_observation`].
    pub fn obs_params(&self) -> crate::obs::ObsParams {
        crate::obs::ObsParams {
            layout: crate::obs::ObsLayout {
                num_uav: self.dims.num_uav as usize,
                num_ugv: self.dims.num_ugv as usize,
                num_poi: self.dims.num_poi as usize,
            },
            max_x: self.obs.max_x,
            max_y: self.obs.max_y,
            uav_energy0: self.obs.e0_uav,
            ugv_energy0: self.obs.e0_ugv,
            poi_data0: self.obs.d0,
            obs_range: self.obs.obs_range,
        }
    }
}

#[cfg(test)]
mod wire_tests {
    use super::*;
    use crate::params::{Campus, Scenario as Logical};

    #[test]
    fn logical_wire_roundtrips() {
        for campus in Campus::ALL {
            let f = campus.frame();
            assert_eq!(crate::frame::CampusFrame::from(WireFrame::from(f)), f);
            for p in [
                crate::params::Profile::Reference,
                crate::params::Profile::Paper,
            ] {
                assert_eq!(crate::params::Profile::from(WireProfile::from(p)), p);
                let sc = Logical::new(campus, p);
                let wire = ObsNormalisers::of(&sc);
                assert_eq!(
                    (wire.max_x, wire.obs_range, wire.uav_height),
                    (sc.max_x, sc.obs_range, sc.uav_height())
                );
            }
        }
    }
}
