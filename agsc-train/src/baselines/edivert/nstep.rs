//! n-step returns (e-Divert uses n = 5) with episode cuts.
//!
//! Transitions of one agent arrive in time order. Each stored transition carries the
//! discounted sum of the next `m ≤ n` rewards, the observation `m` steps later and the factor
//! `γ^m` that multiplies the bootstrap value there:
//!
//! `G_t = Σ_{k<m} γ^k r_{t+k} + bootstrap · γ^m · Q'(o_{t+m}, μ'(o_{t+m}))`.
//!
//! `m = n` unless the episode ends first. At a **terminal** end nothing is bootstrapped
//! (`bootstrap = false`); at a **time-limit cut** (the 100-slot horizon, where the world would
//! go on) the value of the last observation is bootstrapped. Either way no return reaches
//! across the end of an episode.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// How an episode ended at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum End {
    /// It goes on.
    No,
    /// A terminal state: the value after it is 0.
    Terminal,
    /// Cut by the horizon: the value after it is estimated (bootstrapped).
    Truncated,
}

/// One step as observed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Step<O, A> {
    /// Observation before the step.
    pub obs: O,
    /// Action taken.
    pub action: A,
    /// Reward received.
    pub reward: f64,
    /// Observation after the step.
    pub next_obs: O,
    /// Whether the episode ended with this step.
    pub end: End,
}

/// An n-step transition ready for the replay buffer.
#[derive(Debug, Clone, PartialEq)]
pub struct NStep<O, A> {
    /// Observation at t.
    pub obs: O,
    /// Action at t.
    pub action: A,
    /// `Σ_{k<m} γ^k r_{t+k}`.
    pub ret: f64,
    /// Observation at t + m (for the bootstrap).
    pub next_obs: O,
    /// `γ^m`.
    pub discount: f64,
    /// Whether `Q'(next_obs)` enters the target.
    pub bootstrap: bool,
    /// Steps summed, m.
    pub steps: usize,
}

/// Turns a stream of steps into n-step transitions (serialisable with its pending window, for
/// checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NStepBuilder<O, A> {
    n: usize,
    gamma: f64,
    window: VecDeque<Step<O, A>>,
}

impl<O: Clone, A: Clone> NStepBuilder<O, A> {
    /// A builder for `n`-step returns (n ≥ 1) with discount `gamma`.
    pub fn new(n: usize, gamma: f64) -> Self {
        NStepBuilder {
            n: n.max(1),
            gamma,
            window: VecDeque::with_capacity(n.max(1)),
        }
    }

    fn emit_front(&mut self, out: &mut Vec<NStep<O, A>>) {
        let m = self.window.len();
        let mut ret = 0.0;
        let mut g = 1.0;
        for s in &self.window {
            ret += g * s.reward;
            g *= self.gamma;
        }
        let last = &self.window[m - 1];
        let bootstrap = last.end != End::Terminal;
        let next_obs = last.next_obs.clone();
        if let Some(first) = self.window.pop_front() {
            out.push(NStep {
                obs: first.obs,
                action: first.action,
                ret,
                next_obs,
                discount: g,
                bootstrap,
                steps: m,
            });
        }
    }

    /// Feeds one step; appends every transition that is now complete to `out` (one once the
    /// window holds n steps; all of the window when the episode ends).
    pub fn push(&mut self, step: Step<O, A>, out: &mut Vec<NStep<O, A>>) {
        let end = step.end;
        self.window.push_back(step);
        if end != End::No {
            while !self.window.is_empty() {
                self.emit_front(out);
            }
        } else if self.window.len() == self.n {
            self.emit_front(out);
        }
    }

    /// Steps waiting for their n-th successor.
    pub fn pending(&self) -> usize {
        self.window.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(t: usize, r: f64, end: End) -> Step<usize, usize> {
        Step {
            obs: t,
            action: 10 + t,
            reward: r,
            next_obs: t + 1,
            end,
        }
    }

    #[test]
    fn full_windows_sum_n_discounted_rewards() {
        let mut b = NStepBuilder::new(3, 0.5);
        let mut out = Vec::new();
        b.push(step(0, 1.0, End::No), &mut out);
        b.push(step(1, 2.0, End::No), &mut out);
        assert!(out.is_empty() && b.pending() == 2);
        b.push(step(2, 4.0, End::No), &mut out);
        b.push(step(3, 8.0, End::No), &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(
            out[0],
            NStep {
                obs: 0,
                action: 10,
                ret: 1.0 + 0.5 * 2.0 + 0.25 * 4.0,
                next_obs: 3,
                discount: 0.125,
                bootstrap: true,
                steps: 3
            }
        );
        assert_eq!(
            (out[1].obs, out[1].ret, out[1].next_obs),
            (1, 2.0 + 2.0 + 2.0, 4)
        );
    }

    #[test]
    fn episode_ends_flush_short_returns_without_crossing() {
        for (end, bootstrap) in [(End::Terminal, false), (End::Truncated, true)] {
            let mut b = NStepBuilder::new(5, 0.9);
            let mut out = Vec::new();
            for t in 0..3 {
                b.push(step(t, 1.0, End::No), &mut out);
            }
            b.push(step(3, 1.0, end), &mut out);
            assert_eq!(b.pending(), 0);
            assert_eq!(out.len(), 4);
            for (k, tr) in out.iter().enumerate() {
                let m = 4 - k;
                assert_eq!(tr.steps, m);
                assert_eq!(
                    tr.next_obs, 4,
                    "every return stops at the end of the episode"
                );
                assert!((tr.discount - 0.9f64.powi(m as i32)).abs() < 1e-15);
                let want: f64 = (0..m).map(|i| 0.9f64.powi(i as i32)).sum();
                assert!((tr.ret - want).abs() < 1e-12);
                assert_eq!(tr.bootstrap, bootstrap);
            }
            // The next episode starts from an empty window.
            b.push(step(100, 5.0, End::No), &mut out);
            assert_eq!((out.len(), b.pending()), (4, 1));
        }
    }

    #[test]
    fn one_step_is_plain_td() {
        let mut b = NStepBuilder::new(1, 0.99);
        let mut out = Vec::new();
        b.push(step(0, 3.0, End::No), &mut out);
        assert_eq!(
            (out[0].ret, out[0].discount, out[0].next_obs),
            (3.0, 0.99, 1)
        );
    }
}
