//! Host-side helpers (feature `host`): build blobs from plain `f32` weights and quantise them to
//! int8. The trainer's exporter (`agsc-train`'s `export`) fills in a [`BlobSpec`] — the
//! scenario fields, and each layer's weights (`[out][in]`, row-major, as PyTorch stores a
//! `Linear`) and bias as a [`DenseSpec`] — and calls [`BlobSpec::encode`] with a [`Precision`].
//!
//! With feature `test-support` (tests, benchmarks, examples, the firmware example's self-test)
//! also synthetic content: `SplitMix64`, `DenseSpec::uniform_init`, `ActorSpec::random` and
//! `BlobSpec::example`, a purdue-like scenario with a randomly initialised actor.

#[cfg(feature = "test-support")]
use agsc_core::blob::AgentKind;
use agsc_core::blob::{
    Activation, Actor, AgentId, BlobError, Conditions, Dims, Head, Layer, ObsNormalisers,
    PolicyBlob, Precision, RoadGrid, ScenarioId, Trunk, Weights, WireFrame, WireProfile,
    FORMAT_VERSION, MAGIC,
};

/// SplitMix64: a tiny deterministic generator for synthetic weights and inputs.
#[cfg(feature = "test-support")]
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

#[cfg(feature = "test-support")]
impl SplitMix64 {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 24 random bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }
}

/// A dense layer as plain `f32` arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseSpec {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// Activation after the affine map.
    pub activation: Activation,
    /// `out_dim · in_dim` weights, row-major `[out][in]`.
    pub weights: Vec<f32>,
    /// `out_dim` biases.
    pub bias: Vec<f32>,
}

impl DenseSpec {
    /// PyTorch / dfdx default initialisation: weights and bias `~ U(−1/√in, 1/√in)`.
    #[cfg(feature = "test-support")]
    pub fn uniform_init(
        in_dim: usize,
        out_dim: usize,
        activation: Activation,
        rng: &mut SplitMix64,
    ) -> Self {
        let bound = 1.0 / (in_dim as f32).sqrt();
        DenseSpec {
            in_dim,
            out_dim,
            activation,
            weights: (0..in_dim * out_dim)
                .map(|_| rng.uniform(-bound, bound))
                .collect(),
            bias: (0..out_dim).map(|_| rng.uniform(-bound, bound)).collect(),
        }
    }

    /// Row `o` of the weight matrix.
    pub fn row(&self, o: usize) -> &[f32] {
        &self.weights[o * self.in_dim..(o + 1) * self.in_dim]
    }
}

/// Output head as plain layers.
#[derive(Clone, Debug, PartialEq)]
pub enum HeadSpec {
    /// UAV Beta head: α and β pre-activations, identity activation.
    BetaMean {
        /// `h → 2` layer for α.
        alpha: DenseSpec,
        /// `h → 2` layer for β.
        beta: DenseSpec,
    },
    /// UAV Beta head whose deterministic heading is the circular mean
    /// ([`Head::BetaCircularMean`]); what `agsc export` writes.
    BetaCircularMean {
        /// `h → 2` layer for α.
        alpha: DenseSpec,
        /// `h → 2` layer for β.
        beta: DenseSpec,
    },
    /// UGV categorical head: logits, identity activation.
    MaskedArgmax {
        /// `h → n` logits layer.
        logits: DenseSpec,
    },
}

/// An actor as plain layers.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorSpec {
    /// Hidden layers in order.
    pub trunk: Vec<DenseSpec>,
    /// Output head.
    pub head: HeadSpec,
}

impl ActorSpec {
    /// `obs_dim → hidden[0] → … (tanh)`, then `BetaMean` (UAV, two `h → 2` heads) or
    /// `MaskedArgmax` (UGV, `h → ugv_actions`), PyTorch-initialised (docs/algorithms.md §3.1).
    #[cfg(feature = "test-support")]
    pub fn random(
        kind: AgentKind,
        obs_dim: usize,
        hidden: &[usize],
        ugv_actions: usize,
        rng: &mut SplitMix64,
    ) -> Self {
        let mut trunk = Vec::new();
        let mut width = obs_dim;
        for &h in hidden {
            trunk.push(DenseSpec::uniform_init(width, h, Activation::Tanh, rng));
            width = h;
        }
        let head = match kind {
            AgentKind::Uav => HeadSpec::BetaMean {
                alpha: DenseSpec::uniform_init(width, 2, Activation::Identity, rng),
                beta: DenseSpec::uniform_init(width, 2, Activation::Identity, rng),
            },
            AgentKind::Ugv => HeadSpec::MaskedArgmax {
                logits: DenseSpec::uniform_init(width, ugv_actions, Activation::Identity, rng),
            },
        };
        ActorSpec { trunk, head }
    }

    /// All layers in evaluation order (trunk, α, β or logits).
    pub fn layers(&self) -> Vec<&DenseSpec> {
        let mut v: Vec<&DenseSpec> = self.trunk.iter().collect();
        match &self.head {
            HeadSpec::BetaMean { alpha, beta } | HeadSpec::BetaCircularMean { alpha, beta } => {
                v.extend([alpha, beta])
            }
            HeadSpec::MaskedArgmax { logits } => v.push(logits),
        }
        v
    }
}

/// A road grid as plain arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct RoadSpec {
    /// Grid-node positions `[x, y]` in campus metres.
    pub nodes: Vec<[f64; 2]>,
    /// Per node, `k` candidates `(grid index, road length)`, sorted by length, entry 0 =
    /// `(node, 0.0)`; `f32::INFINITY` marks an unreachable (masked) candidate.
    pub candidates: Vec<Vec<(u16, f32)>>,
}

/// Everything a blob holds, as owned plain data.
#[derive(Clone, Debug, PartialEq)]
pub struct BlobSpec {
    /// Campus name.
    pub campus: String,
    /// Environment profile.
    pub profile: WireProfile,
    /// Scenario dimensions.
    pub dims: Dims,
    /// Which agent.
    pub agent: AgentId,
    /// Observation normalisers.
    pub obs: ObsNormalisers,
    /// Campus frame.
    pub frame: WireFrame,
    /// PoI positions `[x, y]`.
    pub pois: Vec<[f32; 2]>,
    /// Actor network.
    pub actor: ActorSpec,
    /// Road grid (UGV only).
    pub road: Option<RoadSpec>,
    /// Scenario conditions the policy was trained for.
    pub conditions: Conditions,
}

/// Symmetric per-output-channel int8 quantisation of a row-major `[out][in]` matrix.
///
/// `scale[o] = max_i |w[o][i]| / 127` (1.0 for an all-zero row) and
/// `q[o][i] = round(w[o][i] / scale[o])` (half away from zero), so `q ∈ [−127, 127]`.
pub fn quantize_per_channel(weights: &[f32], out_dim: usize, in_dim: usize) -> (Vec<i8>, Vec<f32>) {
    let mut q = Vec::with_capacity(out_dim * in_dim);
    let mut scales = Vec::with_capacity(out_dim);
    for row in weights.chunks(in_dim.max(1)).take(out_dim) {
        let amax = row.iter().fold(0.0f32, |m, w| m.max(w.abs()));
        let scale = if amax > 0.0 { amax / 127.0 } else { 1.0 };
        scales.push(scale);
        q.extend(
            row.iter()
                .map(|w| (w / scale).round().clamp(-127.0, 127.0) as i8),
        );
    }
    (q, scales)
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Owned byte arrays of one layer, borrowed by the `PolicyBlob` during encoding.
struct LayerBytes {
    spec_in: u16,
    spec_out: u16,
    activation: Activation,
    weights: Vec<u8>,
    scales: Option<Vec<u8>>,
    bias: Vec<u8>,
}

impl LayerBytes {
    fn new(spec: &DenseSpec, precision: Precision) -> Result<Self, BlobError> {
        let dim = |v: usize| u16::try_from(v).map_err(|_| BlobError::Malformed);
        let (weights, scales) = match precision {
            Precision::F32 => (f32_bytes(&spec.weights), None),
            Precision::Int8 => {
                let (q, s) = quantize_per_channel(&spec.weights, spec.out_dim, spec.in_dim);
                (q.iter().map(|&v| v as u8).collect(), Some(f32_bytes(&s)))
            }
        };
        Ok(LayerBytes {
            spec_in: dim(spec.in_dim)?,
            spec_out: dim(spec.out_dim)?,
            activation: spec.activation,
            weights,
            scales,
            bias: f32_bytes(&spec.bias),
        })
    }

    fn layer(&self) -> Layer<'_> {
        Layer {
            in_dim: self.spec_in,
            out_dim: self.spec_out,
            activation: self.activation,
            weights: match &self.scales {
                None => Weights::F32 {
                    weights: &self.weights,
                    bias: &self.bias,
                },
                Some(scales) => Weights::Int8 {
                    weights: &self.weights,
                    scales,
                    bias: &self.bias,
                },
            },
        }
    }
}

/// The head's layers as bytes: α and β for a Beta head, the logits for a categorical one.
fn head_layer_bytes(head: &HeadSpec, precision: Precision) -> Result<Vec<LayerBytes>, BlobError> {
    Ok(match head {
        HeadSpec::BetaMean { alpha, beta } | HeadSpec::BetaCircularMean { alpha, beta } => {
            vec![
                LayerBytes::new(alpha, precision)?,
                LayerBytes::new(beta, precision)?,
            ]
        }
        HeadSpec::MaskedArgmax { logits } => vec![LayerBytes::new(logits, precision)?],
    })
}

/// The blob's head over the layer bytes of [`head_layer_bytes`].
fn head_layers<'a>(head: &HeadSpec, bytes: &'a [LayerBytes]) -> Result<Head<'a>, BlobError> {
    let small = |v: usize| u8::try_from(v).map_err(|_| BlobError::Malformed);
    Ok(match (head, bytes) {
        (HeadSpec::BetaMean { alpha, .. }, [a, b]) => Head::BetaMean {
            action_dim: small(alpha.out_dim)?,
            alpha: a.layer(),
            beta: b.layer(),
        },
        (HeadSpec::BetaCircularMean { alpha, .. }, [a, b]) => Head::BetaCircularMean {
            action_dim: small(alpha.out_dim)?,
            alpha: a.layer(),
            beta: b.layer(),
        },
        (HeadSpec::MaskedArgmax { logits }, [l]) => Head::MaskedArgmax {
            n: small(logits.out_dim)?,
            logits: l.layer(),
        },
        _ => return Err(BlobError::Malformed),
    })
}

/// Owned byte arrays of a road grid, borrowed by the `PolicyBlob` during encoding.
struct RoadBytes {
    /// Node positions, `f64` little-endian, `[x, y]` per node.
    nodes: Vec<u8>,
    /// Per node its candidates, `(u16 index, f32 length)` little-endian.
    candidates: Vec<u8>,
    num_nodes: usize,
    /// Candidates per node (the first node's count).
    k: usize,
}

impl RoadBytes {
    fn new(r: &RoadSpec) -> Self {
        let nodes: Vec<u8> = r
            .nodes
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let mut candidates = Vec::new();
        for list in &r.candidates {
            for &(idx, len) in list {
                candidates.extend_from_slice(&idx.to_le_bytes());
                candidates.extend_from_slice(&len.to_le_bytes());
            }
        }
        RoadBytes {
            nodes,
            candidates,
            num_nodes: r.nodes.len(),
            k: r.candidates.first().map_or(0, Vec::len),
        }
    }

    fn grid(&self) -> Result<RoadGrid<'_>, BlobError> {
        Ok(RoadGrid {
            num_nodes: u16::try_from(self.num_nodes).map_err(|_| BlobError::Malformed)?,
            k: u8::try_from(self.k).map_err(|_| BlobError::Malformed)?,
            nodes: &self.nodes,
            candidates: &self.candidates,
        })
    }
}

impl BlobSpec {
    /// Encodes the spec as a blob with every layer in `precision` (int8: per-channel scales from
    /// [`quantize_per_channel`], `f32` biases). Validates like [`PolicyBlob::encode_into`].
    pub fn encode(&self, precision: Precision) -> Result<Vec<u8>, BlobError> {
        let trunk_bytes = self
            .actor
            .trunk
            .iter()
            .map(|l| LayerBytes::new(l, precision))
            .collect::<Result<Vec<_>, _>>()?;
        let head_bytes = head_layer_bytes(&self.actor.head, precision)?;
        let mut trunk = Trunk::new();
        for l in &trunk_bytes {
            trunk.push(l.layer()).map_err(|_| BlobError::Malformed)?;
        }
        let head = head_layers(&self.actor.head, &head_bytes)?;
        let pois: Vec<u8> = self
            .pois
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let road_bytes = self.road.as_ref().map(RoadBytes::new);
        let road = road_bytes.as_ref().map(RoadBytes::grid).transpose()?;
        let blob = PolicyBlob {
            magic: MAGIC,
            version: FORMAT_VERSION,
            scenario: ScenarioId {
                campus: &self.campus,
                profile: self.profile,
            },
            dims: self.dims,
            agent: self.agent,
            obs: self.obs,
            frame: self.frame,
            pois: &pois,
            actor: Actor { trunk, head },
            road,
            conditions: Some(self.conditions),
        };
        let mut buf = vec![0u8; blob.encoded_len()?];
        let n = blob.encode_into(&mut buf)?;
        buf.truncate(n);
        Ok(buf)
    }

    /// A synthetic purdue-like scenario (frame and normalisers of `docs/environment.md` §2.1, reference
    /// profile, 2 UAVs + 2 UGVs, 100 pseudo-random PoIs, 10 UGV actions) with a random
    /// `316 → 150 → 150` actor for agent 0 (UAV) or agent 2 (UGV). UGV blobs get a synthetic
    /// 60-node road grid whose candidates are the nearest nodes by 1.3 × Euclidean distance; on
    /// every third node the last two candidates are unreachable.
    #[cfg(feature = "test-support")]
    pub fn example(kind: AgentKind, seed: u64) -> Self {
        let mut rng = SplitMix64(seed);
        let purdue = agsc_core::Scenario::reference(agsc_core::Campus::Purdue);
        let (max_x, max_y) = (purdue.max_x, purdue.max_y);
        let dims = Dims {
            num_uav: 2,
            num_ugv: 2,
            num_poi: 100,
            num_subchannel: 3,
            obs_dim: 316,
            ugv_actions: 10,
        };
        let pois = (0..100)
            .map(|_| {
                [
                    rng.uniform(0.0, max_x as f32),
                    rng.uniform(0.0, max_y as f32),
                ]
            })
            .collect();
        let actor = ActorSpec::random(kind, 316, &[150, 150], 10, &mut rng);
        let road = (kind == AgentKind::Ugv).then(|| synthetic_road(60, 10, max_x, max_y));
        BlobSpec {
            campus: "purdue".into(),
            profile: WireProfile::Reference,
            dims,
            agent: AgentId {
                index: if kind == AgentKind::Uav { 0 } else { 2 },
                kind,
            },
            obs: ObsNormalisers::of(&purdue),
            frame: purdue.frame.into(),
            pois,
            actor,
            road,
            conditions: Conditions::of(&purdue),
        }
    }
}

/// A `cols × rows` lattice of `n` nodes over the campus with nearest-neighbour candidate lists.
#[cfg(feature = "test-support")]
fn synthetic_road(n: usize, k: usize, max_x: f64, max_y: f64) -> RoadSpec {
    let cols = 6;
    let rows = n.div_ceil(cols);
    let nodes: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let (c, r) = ((i % cols) as f64, (i / cols) as f64);
            [
                (c + 0.5) * max_x / cols as f64,
                (r + 0.5) * max_y / rows as f64,
            ]
        })
        .collect();
    let candidates = (0..n)
        .map(|i| {
            let mut others: Vec<(u16, f32)> = (0..n)
                .map(|j| {
                    let d = ((nodes[i][0] - nodes[j][0]).powi(2)
                        + (nodes[i][1] - nodes[j][1]).powi(2))
                    .sqrt();
                    (j as u16, (1.3 * d) as f32)
                })
                .collect();
            others.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
            others.truncate(k);
            if i % 3 == 0 {
                for c in others.iter_mut().skip(k.saturating_sub(2)) {
                    c.1 = f32::INFINITY;
                }
            }
            others
        })
        .collect();
    RoadSpec { nodes, candidates }
}
