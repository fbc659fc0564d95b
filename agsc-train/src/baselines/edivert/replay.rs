//! Prioritized experience replay on a sum tree (Schaul et al.; e-Divert keeps one buffer of
//! 200k transitions per agent, priority exponent α = 0.5).
//!
//! A transition's priority is `p = (|δ| + ε)^α`; it is drawn with probability `p / Σp`. New
//! transitions enter at the largest priority seen so far, so each is replayed at least about
//! as often as the most urgent one until its first update. Sampling is stratified: the total
//! mass is cut into `n` equal segments and one point is drawn uniformly in each.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// A binary tree whose leaves hold non-negative weights and whose inner nodes hold the sums
/// of their children: O(log n) updates and prefix-sum searches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SumTree {
    /// Leaves in use (capacity).
    cap: usize,
    /// Leaves start at `base` (a power of two ≥ cap); node i has children 2i, 2i+1; root 1.
    base: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` zero weights (capacity ≥ 1).
    pub fn new(capacity: usize) -> SumTree {
        let cap = capacity.max(1);
        let base = cap.next_power_of_two();
        SumTree {
            cap,
            base,
            nodes: vec![0.0; 2 * base],
        }
    }

    /// Number of leaves.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Sum of every weight.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Weight of leaf `i`.
    ///
    /// # Panics
    /// If `i ≥ capacity`.
    pub fn get(&self, i: usize) -> f64 {
        assert!(i < self.cap, "leaf {i} out of range {}", self.cap);
        self.nodes[self.base + i]
    }

    /// Sets leaf `i` to `w` (non-negative and finite; anything else is stored as 0).
    ///
    /// # Panics
    /// If `i ≥ capacity`.
    pub fn set(&mut self, i: usize, w: f64) {
        assert!(i < self.cap, "leaf {i} out of range {}", self.cap);
        let w = if w.is_finite() && w > 0.0 { w } else { 0.0 };
        let mut n = self.base + i;
        self.nodes[n] = w;
        while n > 1 {
            n /= 2;
            self.nodes[n] = self.nodes[2 * n] + self.nodes[2 * n + 1];
        }
    }

    /// The leaf whose cumulative interval `[prefix, prefix + w)` contains `mass`, for
    /// `0 ≤ mass < total`; masses outside are clamped, and zero-weight leaves are never
    /// returned while the total is positive.
    pub fn find(&self, mass: f64) -> usize {
        let mut m = mass.max(0.0);
        let mut n = 1;
        while n < self.base {
            let left = self.nodes[2 * n];
            // Go right only if the right child has weight (rounding can leave m ≥ left with an
            // empty right subtree at the top end).
            if m >= left && self.nodes[2 * n + 1] > 0.0 {
                m -= left;
                n = 2 * n + 1;
            } else {
                n *= 2;
            }
        }
        (n - self.base).min(self.cap - 1)
    }
}

/// A drawn transition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampled {
    /// Slot in the buffer (to update its priority).
    pub index: usize,
    /// Its probability `p / Σp` at the time of drawing (for importance weights).
    pub probability: f64,
}

/// A ring buffer of transitions with sum-tree priorities (serialisable, for checkpoints).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrioritizedReplay<T> {
    tree: SumTree,
    data: Vec<T>,
    next: usize,
    alpha: f64,
    eps: f64,
    max_priority: f64,
}

impl<T> PrioritizedReplay<T> {
    /// A buffer of `capacity` transitions with priority exponent `alpha` and offset `eps`.
    pub fn new(capacity: usize, alpha: f64, eps: f64) -> Self {
        PrioritizedReplay {
            tree: SumTree::new(capacity),
            data: Vec::with_capacity(capacity.min(1 << 16)),
            next: 0,
            alpha,
            eps,
            max_priority: 1.0,
        }
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// No transition stored.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Stores `t` at the largest priority so far, overwriting the oldest once full. Returns
    /// its slot.
    pub fn push(&mut self, t: T) -> usize {
        let i = self.next;
        if i < self.data.len() {
            self.data[i] = t;
        } else {
            self.data.push(t);
        }
        self.tree.set(i, self.max_priority);
        self.next = (i + 1) % self.tree.capacity();
        i
    }

    /// Transition in slot `i`.
    pub fn get(&self, i: usize) -> Option<&T> {
        self.data.get(i)
    }

    /// Current priority of slot `i`.
    pub fn priority(&self, i: usize) -> f64 {
        self.tree.get(i)
    }

    /// Draws `n` transitions, stratified over the priority mass (empty if the buffer is).
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Vec<Sampled> {
        let total = self.tree.total();
        if self.is_empty() || n == 0 || total <= 0.0 {
            return Vec::new();
        }
        let seg = total / n as f64;
        (0..n)
            .map(|k| {
                let mass = seg * (k as f64 + rng.gen::<f64>());
                let index = self.tree.find(mass).min(self.data.len() - 1);
                Sampled {
                    index,
                    probability: self.tree.get(index) / total,
                }
            })
            .collect()
    }

    /// Sets slot `i`'s priority from its new TD error: `(|δ| + ε)^α`.
    pub fn update(&mut self, i: usize, td_error: f64) {
        if i >= self.data.len() {
            return;
        }
        let p = (td_error.abs() + self.eps).powf(self.alpha);
        if p.is_finite() {
            self.max_priority = self.max_priority.max(p);
        }
        self.tree.set(i, p);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn sums_and_prefix_search() {
        let mut t = SumTree::new(5);
        for (i, w) in [1.0, 0.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            t.set(i, w);
        }
        assert_eq!(t.total(), 10.0);
        assert_eq!(t.find(0.0), 0);
        assert_eq!(t.find(0.999), 0);
        assert_eq!(t.find(1.0), 2, "a zero-weight leaf is skipped");
        assert_eq!(t.find(2.999), 2);
        assert_eq!(t.find(3.0), 3);
        assert_eq!(t.find(6.0), 4);
        assert_eq!(t.find(9.999), 4);
        assert_eq!(t.find(50.0), 4, "clamped");
        t.set(4, 0.0);
        assert_eq!(t.total(), 6.0);
        assert_eq!(t.find(5.9999), 3);
        t.set(3, f64::NAN);
        assert_eq!(t.get(3), 0.0);
    }

    #[test]
    fn sampling_follows_priorities_and_their_updates() {
        let mut buf = PrioritizedReplay::new(4, 1.0, 0.0);
        for k in 0..4 {
            buf.push(k);
        }
        // α = 1, ε = 0: priorities equal the TD errors.
        for (i, td) in [1.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            buf.update(i, td);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let draws = 40_000;
        let count = |buf: &PrioritizedReplay<i32>, rng: &mut ChaCha8Rng| {
            let mut c = [0usize; 4];
            for _ in 0..draws / 32 {
                for s in buf.sample(32, rng) {
                    c[s.index] += 1;
                }
            }
            c
        };
        let c = count(&buf, &mut rng);
        let chi2 = |c: [usize; 4], p: [f64; 4]| -> f64 {
            let n: usize = c.iter().sum();
            c.iter()
                .zip(p)
                .map(|(&o, p)| (o as f64 - n as f64 * p).powi(2) / (n as f64 * p))
                .sum()
        };
        // 3 degrees of freedom: P(chi2 > 16.27) = 0.001.
        assert!(chi2(c, [0.1, 0.2, 0.3, 0.4]) < 16.27, "{c:?}");
        buf.update(0, 6.0);
        let c = count(&buf, &mut rng);
        assert!(
            chi2(c, [6.0 / 15.0, 2.0 / 15.0, 3.0 / 15.0, 4.0 / 15.0]) < 16.27,
            "{c:?}"
        );
        let s = buf.sample(1, &mut rng)[0];
        assert_eq!(s.probability, buf.priority(s.index) / 15.0);
    }

    #[test]
    fn new_transitions_enter_at_max_priority_and_overwrite_the_oldest() {
        let mut buf = PrioritizedReplay::new(3, 0.5, 0.01);
        assert!(buf.sample(4, &mut ChaCha8Rng::seed_from_u64(1)).is_empty());
        buf.push("a");
        buf.push("b");
        assert_eq!(buf.priority(0), 1.0);
        buf.update(1, 8.99); // (8.99 + 0.01)^0.5 = 3
        assert!((buf.priority(1) - 3.0).abs() < 1e-12);
        let i = buf.push("c");
        assert_eq!(i, 2);
        assert!((buf.priority(2) - 3.0).abs() < 1e-12, "max priority so far");
        assert_eq!(buf.push("d"), 0, "ring: the oldest slot is reused");
        assert_eq!((buf.len(), buf.get(0)), (3, Some(&"d")));
        buf.update(2, 0.0);
        assert!((buf.priority(2) - 0.1).abs() < 1e-12, "ε keeps it drawable");
        // The sample only returns stored slots.
        let s = buf.sample(30, &mut ChaCha8Rng::seed_from_u64(2));
        assert!(s.iter().all(|x| x.index < 3));
    }
}
