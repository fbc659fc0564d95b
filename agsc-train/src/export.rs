//! Export of trained actors as policy blobs (the writer side of `agsc_core::blob`). Flying the
//! exported blobs in-process is [`crate::onboard`].
//!
//! A blob carries everything a vehicle needs: the scenario id and dims, the observation
//! normalisers, the campus frame and PoI positions, the actor's layers (f32, or int8 with
//! symmetric per-output-channel scales), and for a UGV the road-grid node coordinates with each
//! node's top-K candidate list, and (format version 2) the scenario conditions it was trained for
//! (SINR threshold, neighbour range, UAV speed and slot length). The byte format is documented in `docs/policy-format.md`.

use agsc_core::blob::{AgentId, AgentKind, BlobError, Conditions, Dims, ObsNormalisers, Precision};
use agsc_core::Scenario;
use agsc_infer::host::{ActorSpec, BlobSpec, DenseSpec, HeadSpec, RoadSpec};
use agsc_infer::InferError;

use crate::learn::mlp::LayerExport;
use crate::run::{RunError, TrainedRun};
use crate::sim::{CampusData, StepError};

/// Why an actor could not be exported or flown.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The agent index is not an agent of the scenario.
    #[error("agent {agent} does not exist (the scenario has {agents} agents)")]
    NoSuchAgent {
        /// Requested agent.
        agent: usize,
        /// Agents in the scenario.
        agents: usize,
    },
    /// The actor's layers do not have the expected structure.
    #[error("actor of agent {agent}: {what}")]
    Layers {
        /// Learner index.
        agent: usize,
        /// What is wrong.
        what: String,
    },
    /// A dimension does not fit the blob's integer fields.
    #[error("{what} = {value} does not fit the policy-blob format")]
    TooLarge {
        /// Which dimension.
        what: &'static str,
        /// Its value.
        value: usize,
    },
    /// The blob encoder refused the result.
    #[error("encoding the policy blob: {0}")]
    Blob(#[from] BlobError),
    /// A blob could not be loaded as a policy.
    #[error("policy of agent {agent}: {source}")]
    Load {
        /// Learner index.
        agent: usize,
        /// The error.
        source: BlobError,
    },
    /// A policy could not act.
    #[error("policy of agent {agent}: {source}")]
    Infer {
        /// Learner index.
        agent: usize,
        /// The error.
        source: InferError,
    },
    /// The environment refused an action.
    #[error(transparent)]
    Step(#[from] StepError),
    /// The policies do not match the environment.
    #[error("{0}")]
    Mismatch(String),
}

fn dense(l: &LayerExport) -> DenseSpec {
    DenseSpec {
        in_dim: l.inp,
        out_dim: l.out,
        activation: l.activation,
        weights: l.weight.clone(),
        bias: l.bias.clone(),
    }
}

fn fit_u16(what: &'static str, value: usize) -> Result<u16, ExportError> {
    u16::try_from(value).map_err(|_| ExportError::TooLarge { what, value })
}

/// The plain-data description of agent `agent`'s blob.
///
/// `layers` is the actor's export ([`actor_layers`]): for a UAV the trunk layers then the `alpha`
/// and `beta` heads; for a UGV the trunk layers then the logits head.
pub fn blob_spec(
    sc: &Scenario,
    campus: &CampusData,
    agent: usize,
    layers: &[LayerExport],
) -> Result<BlobSpec, ExportError> {
    let k = sc.num_agents();
    if agent >= k {
        return Err(ExportError::NoSuchAgent { agent, agents: k });
    }
    let kind = if agent < sc.num_uav {
        AgentKind::Uav
    } else {
        AgentKind::Ugv
    };
    let heads = if kind == AgentKind::Uav { 2 } else { 1 };
    if layers.len() <= heads {
        return Err(ExportError::Layers {
            agent,
            what: format!("{} layers, need a trunk and {heads} head(s)", layers.len()),
        });
    }
    let (trunk, head) = layers.split_at(layers.len() - heads);
    let head = match kind {
        AgentKind::Uav => HeadSpec::BetaCircularMean {
            alpha: dense(&head[0]),
            beta: dense(&head[1]),
        },
        AgentKind::Ugv => HeadSpec::MaskedArgmax {
            logits: dense(&head[0]),
        },
    };
    let road = (kind == AgentKind::Ugv).then(|| RoadSpec {
        nodes: campus.grid.iter().map(|n| [n.x, n.y]).collect(),
        candidates: (0..campus.grid.len())
            .map(|n| {
                campus
                    .candidates_of(n)
                    .iter()
                    .map(|c| (c.node as u16, c.length as f32))
                    .collect()
            })
            .collect(),
    });
    if campus.grid.len() > u16::MAX as usize {
        return Err(ExportError::TooLarge {
            what: "road-grid nodes",
            value: campus.grid.len(),
        });
    }
    Ok(BlobSpec {
        campus: sc.campus.name().to_string(),
        profile: sc.profile.into(),
        dims: Dims {
            num_uav: fit_u16("num_uav", sc.num_uav)?,
            num_ugv: fit_u16("num_ugv", sc.num_ugv)?,
            num_poi: fit_u16("num_poi", sc.num_poi)?,
            num_subchannel: fit_u16("num_subchannel", sc.num_subchannel)?,
            obs_dim: fit_u16("obs_dim", sc.obs_dim())?,
            ugv_actions: u8::try_from(sc.ugv_actions).map_err(|_| ExportError::TooLarge {
                what: "ugv_actions",
                value: sc.ugv_actions,
            })?,
        },
        agent: AgentId {
            index: fit_u16("agent", agent)?,
            kind,
        },
        obs: ObsNormalisers::of(sc),
        frame: sc.frame.into(),
        pois: campus.pois[..sc.num_poi]
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32])
            .collect(),
        actor: ActorSpec {
            trunk: trunk.iter().map(dense).collect(),
            head,
        },
        road,
        conditions: Conditions::of(sc),
    })
}

/// Learner `agent`'s policy blob in `precision`.
pub fn policy_blob(
    sc: &Scenario,
    campus: &CampusData,
    agent: usize,
    layers: &[LayerExport],
    precision: Precision,
) -> Result<Vec<u8>, ExportError> {
    Ok(blob_spec(sc, campus, agent, layers)?.encode(precision)?)
}

/// A trained agent's actor as exported layers in the order [`blob_spec`] expects, read straight
/// from its fused MLP ([`MlpBank::export_layers`](crate::learn::mlp::MlpBank::export_layers)):
/// the trunk, then for a UAV the α and β heads (the learner keeps them stacked as one
/// `[α…, β…]` head), for a UGV the logits head.
pub fn actor_layers(agent: &crate::learn::agent::Learner) -> Vec<LayerExport> {
    let mut layers = agent.actor.export_layers(0);
    if agent.kind == crate::learn::agent::AgentKind::Uav {
        if let Some(head) = layers.pop() {
            let half = head.out / 2;
            let rows = |r: std::ops::Range<usize>, name| LayerExport {
                name,
                inp: head.inp,
                out: r.len(),
                activation: head.activation,
                weight: head.weight[r.start * head.inp..r.end * head.inp].to_vec(),
                bias: head.bias[r.clone()].to_vec(),
            };
            layers.push(rows(0..half, "alpha"));
            layers.push(rows(half..head.out, "beta"));
        }
    }
    layers
}

/// Folds a constant one-hot input into the first layer: a shared-parameter actor
/// (`share_params`) reads `[o; e_m]`, the observation followed by the vehicle's one-hot id `m`
/// among the vehicles of its type, and since `e_m` never changes on a vehicle,
/// `W·[o; e_m] + b = W_o·o + (b + W_{:,obs_dim+m})`. The returned layers read the observation
/// alone, which is what the onboard observation builder produces (a blob's first layer must
/// have `obs_dim` inputs). Layers that already read `obs_dim` inputs are returned unchanged.
///
/// # Errors
/// [`ExportError::Layers`] when the first layer is narrower than the observation or `m` is not
/// one of its extra inputs.
pub fn bake_agent_id(
    mut layers: Vec<LayerExport>,
    obs_dim: usize,
    agent: usize,
    index: usize,
) -> Result<Vec<LayerExport>, ExportError> {
    let Some(first) = layers.first_mut() else {
        return Ok(layers);
    };
    if first.inp == obs_dim {
        return Ok(layers);
    }
    if first.inp < obs_dim || index >= first.inp - obs_dim {
        return Err(ExportError::Layers {
            agent,
            what: format!(
                "first layer reads {} inputs: not the {obs_dim} observation values plus a one-hot id that has position {index}",
                first.inp
            ),
        });
    }
    let mut weight = Vec::with_capacity(first.out * obs_dim);
    for (j, b) in first.bias.iter_mut().enumerate() {
        let row = &first.weight[j * first.inp..(j + 1) * first.inp];
        weight.extend_from_slice(&row[..obs_dim]);
        *b += row[obs_dim + index];
    }
    first.weight = weight;
    first.inp = obs_dim;
    Ok(layers)
}

/// One exported blob of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportedBlob {
    /// Learner index.
    pub agent: usize,
    /// Learner name (`uav1`, `ugv2`, …).
    pub name: String,
    /// Blob bytes.
    pub bytes: Vec<u8>,
}

/// Blobs of the agents `agents` (all if `None`) of a loaded run ([`crate::run::load()`], from its
/// actors `best-policy.bin`, `final-policy.bin` or `checkpoint.bin`), for the run's scenario and
/// campus.
///
/// # Errors
/// [`RunError::Mismatch`] for an agent the run does not have, or actors that do not export
/// (naming the run's file).
pub fn export_run(
    run: &TrainedRun,
    agents: Option<usize>,
    precision: Precision,
) -> Result<Vec<ExportedBlob>, RunError> {
    let path = &run.path;
    let sc = *run.env.scenario();
    let names = crate::scenario::agent_names(&sc);
    let which: Vec<usize> = match agents {
        Some(k) if k < sc.num_agents() => vec![k],
        Some(k) => {
            return Err(RunError::Mismatch(format!(
                "agent {k} does not exist (the run has agents 0..{})",
                sc.num_agents()
            )))
        }
        None => (0..sc.num_agents()).collect(),
    };
    which
        .into_iter()
        .map(|k| {
            // Shared-parameter actors get their vehicle's one-hot id folded into the bias.
            let index = crate::learn::agent::kind_of(&sc, k).1;
            let layers = bake_agent_id(actor_layers(&run.agents[k]), sc.obs_dim(), k, index)
                .map_err(|e| RunError::Mismatch(format!("{}: {e}", path.display())))?;
            let bytes = policy_blob(&sc, run.env.campus(), k, &layers, precision)
                .map_err(|e| RunError::Mismatch(format!("{}: {e}", path.display())))?;
            Ok(ExportedBlob {
                agent: k,
                name: names[k].clone(),
                bytes,
            })
        })
        .collect()
}
