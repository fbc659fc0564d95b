//! e-Divert's replay memory: the episodes the workers played, and per agent a prioritized
//! buffer of n-step transitions that point into them.
//!
//! A transition of agent k is `(episode, t, m)` plus k's own n-step return: its inputs are the
//! observation windows ending at frames `t` and `t + m` and the joint action at `t`, all read
//! from the episode, so the observations of the K agents are stored once per step instead of
//! 2·H·K times per transition. The K buffers are filled in lockstep (slot i of every agent is
//! the same step), as in the MADDPG code, where each agent's buffer holds every agent's data;
//! each agent samples its own slots by its own priorities.
//!
//! An episode is dropped once no slot points into it any more and it has ended. Only the
//! actions of an episode are needed to rebuild it ([`EpisodeRecord`]: the reference dynamics
//! are deterministic), which is what checkpoints store.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::replay::PrioritizedReplay;
use crate::sim::replay::ActionRow;
use crate::sim::{Env, StepError};

/// Where an agent's action sits in the joint action vector the critics read.
///
/// # Layout
/// Agent order (uav1 … uavU, ugv1 … ugvG); a UAV's block is its two squashed actions
/// (heading, speed) in [0, 1], a UGV's block the one-hot of its candidate (`n` entries).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionLayout {
    /// Block widths per agent.
    pub widths: Vec<usize>,
    /// Block offsets per agent.
    pub offsets: Vec<usize>,
    /// Number of UAVs (the first agents).
    pub num_uav: usize,
}

impl ActionLayout {
    /// The layout for `num_uav` UAVs and `num_ugv` UGVs with `n` candidates each.
    pub fn new(num_uav: usize, num_ugv: usize, n: usize) -> Self {
        let widths: Vec<usize> = (0..num_uav)
            .map(|_| 2)
            .chain((0..num_ugv).map(|_| n))
            .collect();
        let mut offsets = Vec::with_capacity(widths.len());
        let mut o = 0;
        for w in &widths {
            offsets.push(o);
            o += w;
        }
        ActionLayout {
            widths,
            offsets,
            num_uav,
        }
    }

    /// Width of the joint action.
    pub fn total(&self) -> usize {
        self.widths.iter().sum()
    }

    /// Writes the joint action of one step into `out` (`total()` values).
    pub fn encode(&self, row: &ActionRow, out: &mut [f32]) {
        out.fill(0.0);
        for (u, a) in row.uav.iter().enumerate() {
            let o = self.offsets[u];
            out[o] = a[0] as f32;
            out[o + 1] = a[1] as f32;
        }
        for (g, &c) in row.ugv.iter().enumerate() {
            let k = self.num_uav + g;
            if c < self.widths[k] {
                out[self.offsets[k] + c] = 1.0;
            }
        }
    }
}

/// One played episode (possibly still running).
#[derive(Debug, Clone)]
pub struct Episode {
    /// Seed of the reset it started from.
    pub reset_seed: u64,
    /// Joint observation frames `0..=t`, each `[K·d]` (agent-major).
    pub frames: Vec<f32>,
    /// UGV masks per frame, each `[G·n]`.
    pub masks: Vec<bool>,
    /// Joint actions per step, each [`ActionLayout::total`] wide.
    pub actions: Vec<f32>,
    /// The actions as given to the environment.
    pub rows: Vec<ActionRow>,
    /// Slots pointing into it.
    pub live: usize,
    /// It has ended.
    pub done: bool,
}

/// What a checkpoint keeps of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Episode id.
    pub id: u64,
    /// Reset seed.
    pub reset_seed: u64,
    /// Actions `(uav, ugv)` per step.
    pub actions: Vec<(Vec<[f64; 2]>, Vec<usize>)>,
    /// Slots pointing into it.
    pub live: usize,
    /// It has ended.
    pub done: bool,
}

/// A transition's place, shared by the agents' buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Slot {
    /// Episode id.
    pub episode: u64,
    /// Frame of the observation.
    pub t: u32,
    /// Steps summed (the bootstrap frame is `t + m`).
    pub m: u32,
    /// Whether the target bootstraps from frame `t + m`.
    pub bootstrap: bool,
}

/// The replay memory (module docs).
#[derive(Debug, Clone)]
pub struct Store {
    /// Agents K.
    pub agents: usize,
    /// Observation width d.
    pub obs_dim: usize,
    /// UGVs G.
    pub num_ugv: usize,
    /// UGV candidates n.
    pub n_actions: usize,
    /// The joint action layout.
    pub layout: ActionLayout,
    /// Episodes by id.
    pub episodes: BTreeMap<u64, Episode>,
    /// Shared slot ring.
    pub slots: Vec<Slot>,
    /// Next slot to write.
    pub next: usize,
    /// Capacity.
    pub capacity: usize,
    /// Per agent: the prioritized buffer of its n-step returns.
    pub per: Vec<PrioritizedReplay<f64>>,
}

impl Store {
    /// An empty store for the scenario of `env`.
    pub fn new(env: &Env, capacity: usize, alpha: f64, eps: f64) -> Self {
        let sc = env.scenario();
        let k = sc.num_agents();
        Store {
            agents: k,
            obs_dim: env.obs_dim(),
            num_ugv: sc.num_ugv,
            n_actions: sc.ugv_actions,
            layout: ActionLayout::new(sc.num_uav, sc.num_ugv, sc.ugv_actions),
            episodes: BTreeMap::new(),
            slots: Vec::with_capacity(capacity.min(1 << 16)),
            next: 0,
            capacity,
            per: (0..k)
                .map(|_| PrioritizedReplay::new(capacity, alpha, eps))
                .collect(),
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Nothing stored.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Opens episode `id` at the current state of `env` (just reset with `reset_seed`).
    pub fn begin(&mut self, id: u64, reset_seed: u64, env: &Env) {
        self.episodes.insert(
            id,
            Episode {
                reset_seed,
                frames: env.observations().to_vec(),
                masks: env.masks().to_vec(),
                actions: Vec::new(),
                rows: Vec::new(),
                live: 0,
                done: false,
            },
        );
    }

    /// Appends a step of episode `id`: the action taken and the state of `env` after it.
    pub fn record(&mut self, id: u64, row: &ActionRow, env: &Env) {
        let a = self.layout.total();
        if let Some(ep) = self.episodes.get_mut(&id) {
            let at = ep.actions.len();
            ep.actions.resize(at + a, 0.0);
            self.layout.encode(row, &mut ep.actions[at..]);
            ep.rows.push(row.clone());
            ep.frames.extend_from_slice(env.observations());
            ep.masks.extend_from_slice(env.masks());
        }
    }

    /// Marks episode `id` as ended (after its last transitions were pushed); it is dropped
    /// as soon as no slot points into it.
    pub fn finish(&mut self, id: u64) {
        if let Some(ep) = self.episodes.get_mut(&id) {
            ep.done = true;
        }
        self.drop_if_unused(id);
    }

    fn drop_if_unused(&mut self, id: u64) {
        if self
            .episodes
            .get(&id)
            .is_some_and(|e| e.done && e.live == 0)
        {
            self.episodes.remove(&id);
        }
    }

    /// Stores one transition: its slot and every agent's n-step return (new transitions get
    /// the largest priority seen so far). Overwrites the oldest once full.
    pub fn push(&mut self, slot: Slot, returns: &[f64]) {
        let i = self.next;
        if i < self.slots.len() {
            let old = self.slots[i].episode;
            self.slots[i] = slot;
            if let Some(e) = self.episodes.get_mut(&old) {
                e.live -= 1;
            }
            self.drop_if_unused(old);
        } else {
            self.slots.push(slot);
        }
        if let Some(e) = self.episodes.get_mut(&slot.episode) {
            e.live += 1;
        }
        for (p, &r) in self.per.iter_mut().zip(returns) {
            p.push(r);
        }
        self.next = (i + 1) % self.capacity.max(1);
    }

    /// Agent `k`'s observation window of `history` frames ending at frame `t` of episode `id`
    /// (frames before 0 repeat frame 0), appended frame by frame to `out[h]`.
    pub fn window_into(&self, id: u64, t: usize, k: Option<usize>, out: &mut [Vec<f32>]) {
        let kd = self.agents * self.obs_dim;
        let Some(ep) = self.episodes.get(&id) else {
            return;
        };
        let h = out.len();
        for (j, o) in out.iter_mut().enumerate() {
            let f = (t + j + 1).saturating_sub(h);
            let frame = &ep.frames[f * kd..(f + 1) * kd];
            match k {
                Some(k) => o.extend_from_slice(&frame[k * self.obs_dim..(k + 1) * self.obs_dim]),
                None => o.extend_from_slice(frame),
            }
        }
    }

    /// The episodes as checkpoint records.
    pub fn records(&self) -> Vec<EpisodeRecord> {
        self.episodes
            .iter()
            .map(|(&id, e)| EpisodeRecord {
                id,
                reset_seed: e.reset_seed,
                actions: e
                    .rows
                    .iter()
                    .map(|r| (r.uav.clone(), r.ugv.clone()))
                    .collect(),
                live: e.live,
                done: e.done,
            })
            .collect()
    }

    /// Rebuilds an episode from its record by replaying its actions on `env` (which is left
    /// in the episode's last state).
    ///
    /// # Errors
    /// A recorded action the environment refuses (a corrupt checkpoint).
    pub fn rebuild(&mut self, rec: &EpisodeRecord, env: &mut Env) -> Result<(), StepError> {
        env.reset(rec.reset_seed);
        self.begin(rec.id, rec.reset_seed, env);
        for (u, g) in &rec.actions {
            let row = ActionRow {
                uav: u.clone(),
                ugv: g.clone(),
            };
            let done = env.step(&row.uav, &row.ugv)?;
            self.record(rec.id, &row, env);
            if done {
                break;
            }
        }
        if let Some(e) = self.episodes.get_mut(&rec.id) {
            e.live = rec.live;
            e.done = rec.done;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::load_env;
    use agsc_core::{Campus, Profile};

    fn row(t: usize) -> ActionRow {
        ActionRow {
            uav: vec![[0.1 * (t % 10) as f64, 0.5], [0.25, 0.75]],
            ugv: vec![0, t % 3],
        }
    }

    #[test]
    fn joint_action_layout() {
        let l = ActionLayout::new(2, 2, 10);
        assert_eq!(l.total(), 24);
        assert_eq!(l.offsets, vec![0, 2, 4, 14]);
        let mut out = vec![9.0; 24];
        l.encode(
            &ActionRow {
                uav: vec![[0.5, 0.25], [1.0, 0.0]],
                ugv: vec![3, 9],
            },
            &mut out,
        );
        let mut want = vec![0.0f32; 24];
        want[..4].copy_from_slice(&[0.5, 0.25, 1.0, 0.0]);
        want[4 + 3] = 1.0;
        want[14 + 9] = 1.0;
        assert_eq!(out, want);
    }

    #[test]
    fn windows_repeat_the_first_frame_and_episodes_are_dropped_when_unused() {
        let mut env = load_env(Campus::Purdue, Profile::Reference, None).unwrap();
        let d = env.obs_dim();
        let mut s = Store::new(&env, 4, 0.5, 1e-6);
        env.reset(3);
        s.begin(7, 3, &env);
        let f0 = env.observations().to_vec();
        for t in 0..3 {
            let r = row(t);
            env.step(&r.uav, &r.ugv).unwrap();
            s.record(7, &r, &env);
        }
        let ep = &s.episodes[&7];
        assert_eq!(ep.frames.len(), 4 * 4 * d);
        assert_eq!(ep.actions.len(), 3 * 24);
        let mut w = vec![Vec::new(); 3];
        s.window_into(7, 1, Some(2), &mut w);
        assert_eq!(w[0], f0[2 * d..3 * d], "frame −1 repeats frame 0");
        assert_eq!(w[1], f0[2 * d..3 * d]);
        assert_eq!(w[2], ep.frames[4 * d + 2 * d..4 * d + 3 * d]);
        let mut j = vec![Vec::new(); 3];
        s.window_into(7, 3, None, &mut j);
        assert_eq!(j[2], ep.frames[3 * 4 * d..4 * 4 * d]);
        assert_eq!(j[0], ep.frames[4 * d..2 * 4 * d]);

        // A rebuilt episode is the same episode.
        let rec = s.records().pop().unwrap();
        let mut other = Store::new(&env, 4, 0.5, 1e-6);
        let mut env2 = env.clone();
        other.rebuild(&rec, &mut env2).unwrap();
        assert_eq!(other.episodes[&7].frames, s.episodes[&7].frames);
        assert_eq!(other.episodes[&7].masks, s.episodes[&7].masks);
        assert_eq!(other.episodes[&7].actions, s.episodes[&7].actions);

        for t in 0..3 {
            s.push(
                Slot {
                    episode: 7,
                    t,
                    m: 1,
                    bootstrap: true,
                },
                &[t as f64; 4],
            );
        }
        assert_eq!(s.episodes[&7].live, 3);
        s.record(7, &row(3), &env);
        s.finish(7);
        assert!(s.episodes.contains_key(&7), "still referenced");
        s.begin(8, 0, &env);
        for t in 0..4 {
            s.push(
                Slot {
                    episode: 8,
                    t,
                    m: 1,
                    bootstrap: true,
                },
                &[0.0; 4],
            );
        }
        assert!(!s.episodes.contains_key(&7), "every slot overwritten");
        assert_eq!((s.len(), s.next, s.episodes[&8].live), (4, 3, 4));
        assert_eq!(s.per[1].len(), 4);
    }
}
