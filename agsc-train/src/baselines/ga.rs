//! A genetic algorithm for closed tours (the Shortest Path baseline's planner).
//!
//! The tour starts and ends at a fixed depot (index 0 of the cost matrix) and visits the
//! stops `1..=n` once each; an individual is a permutation of the stops. The operators follow
//! the published description of the baseline's GA:
//!
//! * population `population` (300), the `elites` (50) shortest tours copied unchanged into
//!   the next generation;
//! * every other child: two parents drawn with probability proportional to `1 / length`
//!   (roulette wheel), [`order_crossover`] (a slice of parent 1 kept in place, the remaining
//!   stops in parent 2's order), then [`swap_mutation`] at `mutation_rate` (0.01) per gene;
//! * at most `max_generations` (3000) generations, stopping early once the variance of the
//!   last `patience` (50) best lengths is below `tolerance` (1e-5).
//!
//! Costs may be asymmetric (road distances are directed). Everything is drawn from one
//! ChaCha8 stream, so a seed fixes the result.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// GA parameters (the published baseline's values by default). Readable from TOML by
/// `agsc eval --algo shortest-path --config FILE`; unknown keys are refused.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GaConfig {
    /// Individuals per generation. Default 300.
    pub population: usize,
    /// Shortest tours copied unchanged into the next generation. Default 50.
    pub elites: usize,
    /// Probability per gene of swapping it with a uniformly chosen position. Default 0.01.
    pub mutation_rate: f64,
    /// Generation limit. Default 3000.
    pub max_generations: usize,
    /// Window of best lengths for the early stop. Default 50.
    pub patience: usize,
    /// Early stop when the variance (population variance, m²) of the last `patience` best
    /// lengths is below this. Default 1e-5.
    pub tolerance: f64,
}

impl Default for GaConfig {
    fn default() -> Self {
        GaConfig {
            population: 300,
            elites: 50,
            mutation_rate: 0.01,
            max_generations: 3000,
            patience: 50,
            tolerance: 1e-5,
        }
    }
}

/// A GA parameter out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("GA parameter `{key}` = {value}: {rule}")]
pub struct GaConfigError {
    /// The parameter's key (as in the TOML file).
    pub key: &'static str,
    /// Its value, as text.
    pub value: String,
    /// What it must satisfy.
    pub rule: &'static str,
}

impl GaConfig {
    /// Checks every parameter's range.
    ///
    /// # Errors
    /// The first parameter out of range, naming its key.
    pub fn validate(&self) -> Result<(), GaConfigError> {
        let bad = |key, value: String, rule| Err(GaConfigError { key, value, rule });
        if self.population < 2 {
            return bad(
                "population",
                self.population.to_string(),
                "must be at least 2",
            );
        }
        if self.elites == 0 || self.elites >= self.population {
            return bad(
                "elites",
                self.elites.to_string(),
                "must be at least 1 and below `population`",
            );
        }
        if !(0.0..=1.0).contains(&self.mutation_rate) {
            return bad(
                "mutation_rate",
                self.mutation_rate.to_string(),
                "must be a probability in [0, 1]",
            );
        }
        if self.max_generations == 0 {
            return bad(
                "max_generations",
                self.max_generations.to_string(),
                "must be at least 1",
            );
        }
        if self.patience < 2 {
            return bad("patience", self.patience.to_string(), "must be at least 2");
        }
        if !(self.tolerance >= 0.0 && self.tolerance.is_finite()) {
            return bad(
                "tolerance",
                self.tolerance.to_string(),
                "must be a finite number ≥ 0",
            );
        }
        Ok(())
    }
}

/// A square cost matrix over the depot (index 0) and the stops `1..=n`.
#[derive(Debug, Clone, PartialEq)]
pub struct CostMatrix {
    n: usize,
    cost: Vec<f64>,
}

impl CostMatrix {
    /// `size × size` costs, row-major (`cost[from·size + to]`), index 0 the depot.
    ///
    /// # Panics
    /// If `cost.len() != size²` or `size == 0` (callers build the matrix themselves).
    pub fn new(size: usize, cost: Vec<f64>) -> CostMatrix {
        assert!(size > 0 && cost.len() == size * size, "cost matrix shape");
        CostMatrix { n: size, cost }
    }

    /// Number of stops (size − 1).
    pub fn stops(&self) -> usize {
        self.n - 1
    }

    /// Cost from `a` to `b`.
    #[inline]
    pub fn get(&self, a: usize, b: usize) -> f64 {
        self.cost[a * self.n + b]
    }

    /// Length of the closed tour depot → `order[0]` → … → `order[last]` → depot.
    pub fn tour_length(&self, order: &[usize]) -> f64 {
        let mut prev = 0;
        let mut len = 0.0;
        for &s in order {
            len += self.get(prev, s);
            prev = s;
        }
        len + self.get(prev, 0)
    }
}

/// What [`solve`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct GaResult {
    /// Best visiting order of the stops (a permutation of `1..=n`).
    pub order: Vec<usize>,
    /// Its closed-tour length.
    pub length: f64,
    /// Generations run.
    pub generations: usize,
    /// Best length of each generation (non-increasing: elitism keeps the best).
    pub best_history: Vec<f64>,
}

/// Order crossover: `child[a..b]` = `p1[a..b]`; the other positions, left to right, take the
/// genes not in that slice in the order they appear in `p2`. `used` is scratch of at least
/// `max gene + 1` entries.
///
/// # Panics
/// If the parents differ in length or `a > b` or `b > len`.
pub fn order_crossover(
    p1: &[usize],
    p2: &[usize],
    a: usize,
    b: usize,
    child: &mut Vec<usize>,
    used: &mut [bool],
) {
    assert!(p1.len() == p2.len() && a <= b && b <= p1.len());
    child.clear();
    child.extend_from_slice(p1);
    for &g in &p1[a..b] {
        used[g] = true;
    }
    let mut rest = p2.iter().copied().filter(|&g| !used[g]);
    for (i, slot) in child.iter_mut().enumerate() {
        if i < a || i >= b {
            // `rest` holds exactly len − (b − a) genes: one per free position.
            if let Some(g) = rest.next() {
                *slot = g;
            }
        }
    }
    for &g in &p1[a..b] {
        used[g] = false;
    }
}

/// Swap mutation: each position, with probability `rate`, swaps with a uniformly chosen
/// position.
pub fn swap_mutation(tour: &mut [usize], rate: f64, rng: &mut ChaCha8Rng) {
    let n = tour.len();
    if n < 2 {
        return;
    }
    for i in 0..n {
        if rng.gen::<f64>() < rate {
            let j = rng.gen_range(0..n);
            tour.swap(i, j);
        }
    }
}

/// Index drawn with probability proportional to `weights[i]`, given their running sums
/// `cum` (`cum[i] = weights[0] + … + weights[i]`).
fn roulette(cum: &[f64], rng: &mut ChaCha8Rng) -> usize {
    let total = cum[cum.len() - 1];
    let r = rng.gen::<f64>() * total;
    cum.partition_point(|&c| c <= r).min(cum.len() - 1)
}

/// Runs the GA on `costs` with `seed`. With fewer than 3 stops every order is equivalent up
/// to direction, so the identity (or the shorter direction) is returned without generations.
///
/// # Errors
/// `cfg` out of range.
pub fn solve(costs: &CostMatrix, cfg: &GaConfig, seed: u64) -> Result<GaResult, GaConfigError> {
    cfg.validate()?;
    let n = costs.stops();
    if n < 3 {
        return Ok(best_of_few(costs, n));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pop_n = cfg.population;
    let mut pop: Vec<Vec<usize>> = (0..pop_n)
        .map(|_| {
            let mut t: Vec<usize> = (1..=n).collect();
            t.shuffle(&mut rng);
            t
        })
        .collect();
    let mut next: Vec<Vec<usize>> = vec![Vec::with_capacity(n); pop_n];
    let mut lengths = vec![0.0; pop_n];
    let mut rank: Vec<usize> = (0..pop_n).collect();
    let mut cum = vec![0.0; pop_n];
    let mut used = vec![false; n + 1];
    let mut history = Vec::new();
    let mut generations = 0;
    loop {
        for (l, t) in lengths.iter_mut().zip(&pop) {
            *l = costs.tour_length(t);
        }
        rank.sort_by(|&a, &b| lengths[a].total_cmp(&lengths[b]).then(a.cmp(&b)));
        history.push(lengths[rank[0]]);
        if settled(&history, cfg) || generations == cfg.max_generations {
            break;
        }
        generations += 1;
        cumulative_fitness(&lengths, &mut cum);
        for (slot, &r) in next.iter_mut().zip(&rank).take(cfg.elites) {
            slot.clear();
            slot.extend_from_slice(&pop[r]);
        }
        for slot in next.iter_mut().skip(cfg.elites) {
            let p1 = roulette(&cum, &mut rng);
            let p2 = roulette(&cum, &mut rng);
            let mut a = rng.gen_range(0..n);
            let mut b = rng.gen_range(0..n);
            if a > b {
                std::mem::swap(&mut a, &mut b);
            }
            order_crossover(&pop[p1], &pop[p2], a, b + 1, slot, &mut used);
            swap_mutation(slot, cfg.mutation_rate, &mut rng);
        }
        std::mem::swap(&mut pop, &mut next);
    }
    let best = rank[0];
    Ok(GaResult {
        order: pop[best].clone(),
        length: lengths[best],
        generations,
        best_history: history,
    })
}

/// The best tour over at most two stops, by trying both orders.
fn best_of_few(costs: &CostMatrix, n: usize) -> GaResult {
    let mut order: Vec<usize> = (1..=n).collect();
    let mut length = costs.tour_length(&order);
    if n == 2 {
        let rev = vec![2, 1];
        let l2 = costs.tour_length(&rev);
        if l2 < length {
            order = rev;
            length = l2;
        }
    }
    GaResult {
        order,
        length,
        generations: 0,
        best_history: vec![length],
    }
}

/// The best length has settled: its variance over the last `patience` generations is below
/// `tolerance`.
fn settled(history: &[f64], cfg: &GaConfig) -> bool {
    history.len() >= cfg.patience && {
        let w = &history[history.len() - cfg.patience..];
        let mean = w.iter().sum::<f64>() / w.len() as f64;
        let var = w.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / w.len() as f64;
        var < cfg.tolerance
    }
}

/// `cum[i]` ← the sum of the fitnesses 1/length of tours 0..=i, the roulette's wheel.
fn cumulative_fitness(lengths: &[f64], cum: &mut [f64]) {
    let mut acc = 0.0;
    for (c, &l) in cum.iter_mut().zip(lengths) {
        // Zero-length tours (all stops at the depot) get the largest finite weight.
        acc += if l > 0.0 {
            1.0 / l
        } else {
            f64::MAX / lengths.len() as f64
        };
        *c = acc;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::{any, prop_assert, prop_assert_eq, proptest};

    fn is_perm(t: &[usize], n: usize) -> bool {
        let mut s = t.to_vec();
        s.sort_unstable();
        s == (1..=n).collect::<Vec<_>>()
    }

    /// Euclidean costs over a depot and `pts`.
    fn euclid(depot: [f64; 2], pts: &[[f64; 2]]) -> CostMatrix {
        let all: Vec<[f64; 2]> = std::iter::once(depot).chain(pts.iter().copied()).collect();
        let m = all.len();
        let mut c = Vec::with_capacity(m * m);
        for a in &all {
            for b in &all {
                c.push(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt());
            }
        }
        CostMatrix::new(m, c)
    }

    fn random_points(n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| [rng.gen::<f64>() * 1000.0, rng.gen::<f64>() * 1000.0])
            .collect()
    }

    proptest! {
        #[test]
        fn crossover_and_mutation_preserve_permutations(
            n in 2usize..40, seed in any::<u64>(), rate in 0.0f64..1.0
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut p1: Vec<usize> = (1..=n).collect();
            let mut p2 = p1.clone();
            p1.shuffle(&mut rng);
            p2.shuffle(&mut rng);
            let mut a = rng.gen_range(0..=n);
            let mut b = rng.gen_range(0..=n);
            if a > b { std::mem::swap(&mut a, &mut b); }
            let mut child = Vec::new();
            let mut used = vec![false; n + 1];
            order_crossover(&p1, &p2, a, b, &mut child, &mut used);
            prop_assert!(is_perm(&child, n), "{:?}", child);
            prop_assert_eq!(&child[a..b], &p1[a..b]);
            // The genes outside the slice keep parent 2's relative order.
            let outside: Vec<usize> = child.iter().enumerate()
                .filter(|(i, _)| *i < a || *i >= b).map(|(_, &g)| g).collect();
            let in_p2: Vec<usize> = p2.iter().copied().filter(|g| outside.contains(g)).collect();
            prop_assert_eq!(outside, in_p2);
            prop_assert!(used.iter().all(|&u| !u), "scratch must be left clean");
            swap_mutation(&mut child, rate, &mut rng);
            prop_assert!(is_perm(&child, n), "{:?}", child);
        }
    }

    #[test]
    fn crossover_example() {
        let p1 = [1, 2, 3, 4, 5, 6, 7, 8];
        let p2 = [8, 6, 4, 2, 7, 5, 3, 1];
        let mut child = Vec::new();
        let mut used = vec![false; 9];
        order_crossover(&p1, &p2, 2, 5, &mut child, &mut used);
        assert_eq!(child, vec![8, 6, 3, 4, 5, 2, 7, 1]);
    }

    #[test]
    fn mutation_rate_zero_and_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut t: Vec<usize> = (1..=50).collect();
        swap_mutation(&mut t, 0.0, &mut rng);
        assert_eq!(t, (1..=50).collect::<Vec<_>>());
        swap_mutation(&mut t, 1.0, &mut rng);
        assert!(is_perm(&t, 50));
        assert_ne!(t, (1..=50).collect::<Vec<_>>());
    }

    #[test]
    fn elitism_never_loses_the_best_and_is_seeded() {
        let pts = random_points(30, 11);
        let costs = euclid([500.0, 500.0], &pts);
        let cfg = GaConfig {
            max_generations: 400,
            ..GaConfig::default()
        };
        let r = solve(&costs, &cfg, 4).unwrap();
        assert!(is_perm(&r.order, 30));
        assert_eq!(r.length, costs.tour_length(&r.order));
        assert_eq!(r.best_history.len(), r.generations + 1);
        for w in r.best_history.windows(2) {
            assert!(w[1] <= w[0], "best length rose: {} -> {}", w[0], w[1]);
        }
        assert_eq!(*r.best_history.last().unwrap(), r.length);
        assert!(
            r.best_history[0] > r.length,
            "the GA did not improve at all"
        );
        assert_eq!(solve(&costs, &cfg, 4).unwrap(), r, "same seed, same result");
        assert_ne!(solve(&costs, &cfg, 5).unwrap().best_history, r.best_history);
    }

    #[test]
    fn ga_beats_random_tours_on_length() {
        let pts = random_points(40, 2);
        let costs = euclid([500.0, 500.0], &pts);
        let r = solve(&costs, &GaConfig::default(), 0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let mut t: Vec<usize> = (1..=40).collect();
        let mut random_lengths = Vec::new();
        for _ in 0..1000 {
            t.shuffle(&mut rng);
            random_lengths.push(costs.tour_length(&t));
        }
        let best_random = random_lengths.iter().copied().fold(f64::INFINITY, f64::min);
        let mean_random = random_lengths.iter().sum::<f64>() / 1000.0;
        assert!(
            r.length < 0.5 * best_random,
            "GA {} vs best of 1000 random tours {best_random} (mean {mean_random})",
            r.length
        );
    }

    #[test]
    fn asymmetric_costs_are_respected() {
        // Going 1 → 2 → 3 is cheap, the other way round expensive.
        let mut c = vec![10.0; 16];
        for i in 0..4 {
            c[i * 4 + i] = 0.0;
        }
        c[1] = 1.0; // 0 → 1
        c[4 + 2] = 1.0; // 1 → 2
        c[2 * 4 + 3] = 1.0; // 2 → 3
        c[3 * 4] = 1.0; // 3 → 0
        let costs = CostMatrix::new(4, c);
        let r = solve(&costs, &GaConfig::default(), 0).unwrap();
        assert_eq!((r.order.as_slice(), r.length), (&[1, 2, 3][..], 4.0));
    }

    #[test]
    fn small_instances_and_early_stop() {
        let costs = euclid([0.0, 0.0], &[[3.0, 4.0]]);
        let r = solve(&costs, &GaConfig::default(), 0).unwrap();
        assert_eq!((r.order, r.length, r.generations), (vec![1], 10.0, 0));
        let costs = euclid([0.0, 0.0], &[]);
        assert_eq!(solve(&costs, &GaConfig::default(), 0).unwrap().length, 0.0);
        // Four stops: the optimum is found fast and the early stop ends the run long before
        // the generation limit, after exactly `patience` equal bests at the end.
        let costs = euclid(
            [0.0, 0.0],
            &[[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [2.0, 2.0]],
        );
        let r = solve(&costs, &GaConfig::default(), 0).unwrap();
        assert!(r.generations < 200, "{} generations", r.generations);
        let tail = &r.best_history[r.best_history.len() - 50..];
        assert!(tail.iter().all(|&x| x == r.length));
    }

    #[test]
    fn out_of_range_parameters_are_named() {
        let cases = [
            (
                GaConfig {
                    population: 1,
                    ..GaConfig::default()
                },
                "population",
            ),
            (
                GaConfig {
                    elites: 300,
                    ..GaConfig::default()
                },
                "elites",
            ),
            (
                GaConfig {
                    elites: 0,
                    ..GaConfig::default()
                },
                "elites",
            ),
            (
                GaConfig {
                    mutation_rate: 1.5,
                    ..GaConfig::default()
                },
                "mutation_rate",
            ),
            (
                GaConfig {
                    mutation_rate: f64::NAN,
                    ..GaConfig::default()
                },
                "mutation_rate",
            ),
            (
                GaConfig {
                    max_generations: 0,
                    ..GaConfig::default()
                },
                "max_generations",
            ),
            (
                GaConfig {
                    patience: 1,
                    ..GaConfig::default()
                },
                "patience",
            ),
            (
                GaConfig {
                    tolerance: -1.0,
                    ..GaConfig::default()
                },
                "tolerance",
            ),
        ];
        for (cfg, key) in cases {
            let e = cfg.validate().unwrap_err();
            assert_eq!(e.key, key);
            assert!(e.to_string().contains(key), "{e}");
            let costs = euclid([0.0, 0.0], &random_points(5, 0));
            assert!(solve(&costs, &cfg, 0).is_err());
        }
        assert!(GaConfig::default().validate().is_ok());
    }
}
