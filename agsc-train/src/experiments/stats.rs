//! Statistics across seeds, after Agarwal et al. 2021 ("Deep RL at the edge of the statistical
//! precipice", the `rliable` library that marl-eval and BenchMARL use):
//!
//! * mean ± sample standard deviation per cell (method × task);
//! * the interquartile mean (IQM): the mean of the middle 50 % of the scores, i.e. with
//!   ⌊n/4⌋ scores cut from each end of the sorted list (`scipy.stats.trim_mean(x, 0.25)`);
//! * 95 % stratified-bootstrap confidence intervals: runs are resampled with replacement within
//!   each task (stratum), the statistic is recomputed, and the 2.5 % / 97.5 % percentiles of
//!   the replicates are the interval;
//! * the probability of improvement P(X > Y): per task the fraction of run pairs (x, y) with
//!   x > y (ties count ½, the Mann–Whitney U statistic over n·m), averaged over tasks, with a
//!   bootstrap interval resampling both methods' runs within each task;
//! * sample-efficiency curves: the IQM across seeds of the training λ at each transition count,
//!   with a bootstrap band.
//!
//! Every bootstrap draws from a ChaCha8 stream seeded from the `collect` seed and the cell's
//! name, so the output does not depend on the order or number of cells.

use std::collections::{BTreeMap, BTreeSet};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use serde_json::{json, Map, Value};

use super::study::{MetricSet, RunRecord, StudyFile, Sweep};

/// Arithmetic mean (NaN for an empty slice).
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// Sample standard deviation (n − 1 in the denominator; 0 for a single value, NaN for none).
pub fn std_dev(xs: &[f64]) -> f64 {
    match xs.len() {
        0 => f64::NAN,
        1 => 0.0,
        n => {
            let m = mean(xs);
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        }
    }
}

/// Interquartile mean: sorts, cuts ⌊n/4⌋ values from each end, averages the rest.
pub fn iqm(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return f64::NAN;
    }
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// The `q` quantile (0 ≤ q ≤ 1) of sorted values with linear interpolation between order
/// statistics (numpy's default).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// FNV-1a of a string, to derive per-cell bootstrap seeds.
fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The bootstrap stream of a named cell.
pub fn cell_rng(seed: u64, key: &str) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ fnv(key))
}

fn resample(xs: &[f64], rng: &mut ChaCha8Rng, out: &mut Vec<f64>) {
    out.clear();
    for _ in 0..xs.len() {
        out.push(xs[rng.gen_range(0..xs.len())]);
    }
}

/// Percentile confidence interval (level `conf`, e.g. 0.95) of `stat` over the strata, by
/// `reps` stratified-bootstrap replicates. `stat` sees the resampled strata.
pub fn bootstrap_ci(
    strata: &[Vec<f64>],
    stat: impl Fn(&[Vec<f64>]) -> f64,
    reps: usize,
    conf: f64,
    rng: &mut ChaCha8Rng,
) -> (f64, f64) {
    if strata.iter().all(|s| s.is_empty()) || reps == 0 {
        return (f64::NAN, f64::NAN);
    }
    let mut draws = Vec::with_capacity(reps);
    let mut buf: Vec<Vec<f64>> = strata.iter().map(|s| Vec::with_capacity(s.len())).collect();
    for _ in 0..reps {
        for (b, s) in buf.iter_mut().zip(strata) {
            if s.is_empty() {
                b.clear();
            } else {
                resample(s, rng, b);
            }
        }
        draws.push(stat(&buf));
    }
    draws.sort_by(f64::total_cmp);
    let a = (1.0 - conf) / 2.0;
    (quantile_sorted(&draws, a), quantile_sorted(&draws, 1.0 - a))
}

/// IQM over all runs of all strata (rliable's aggregate IQM).
pub fn iqm_strata(strata: &[Vec<f64>]) -> f64 {
    let all: Vec<f64> = strata.iter().flatten().copied().collect();
    iqm(&all)
}

/// P(X > Y) for one task: the fraction of pairs with x > y, ties counting ½.
pub fn prob_greater(x: &[f64], y: &[f64]) -> f64 {
    if x.is_empty() || y.is_empty() {
        return f64::NAN;
    }
    let mut s = 0.0;
    for a in x {
        for b in y {
            s += if a > b {
                1.0
            } else if a == b {
                0.5
            } else {
                0.0
            };
        }
    }
    s / (x.len() * y.len()) as f64
}

/// Probability of improvement of X over Y averaged over tasks (`x[t]`, `y[t]`: the runs of
/// task t), with a stratified-bootstrap interval.
pub fn probability_of_improvement(
    x: &[Vec<f64>],
    y: &[Vec<f64>],
    reps: usize,
    conf: f64,
    rng: &mut ChaCha8Rng,
) -> (f64, f64, f64) {
    let point = mean(
        &x.iter()
            .zip(y)
            .map(|(a, b)| prob_greater(a, b))
            .collect::<Vec<_>>(),
    );
    let mut draws = Vec::with_capacity(reps);
    let (mut bx, mut by) = (Vec::new(), Vec::new());
    for _ in 0..reps {
        let mut per = Vec::with_capacity(x.len());
        for (a, b) in x.iter().zip(y) {
            resample(a, rng, &mut bx);
            resample(b, rng, &mut by);
            per.push(prob_greater(&bx, &by));
        }
        draws.push(mean(&per));
    }
    draws.sort_by(f64::total_cmp);
    let a = (1.0 - conf) / 2.0;
    (
        point,
        quantile_sorted(&draws, a),
        quantile_sorted(&draws, 1.0 - a),
    )
}

/// How a run's score is taken from its evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Protocol {
    /// The mean over the run's stochastic test episodes (the paper's "test 50 times").
    Stochastic,
    /// The deterministic episode (what flies).
    Deterministic,
    /// The best training episode's λ (the reference's summary metric; λ only): not an
    /// evaluation of one policy, shown for the comparison with the paper.
    BestTrainingEpisode,
}

impl Protocol {
    /// Name in tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Stochastic => "stochastic",
            Protocol::Deterministic => "deterministic",
            Protocol::BestTrainingEpisode => "best-training-episode",
        }
    }

    /// The run's score for `metric`, `None` without stochastic episodes.
    pub fn score(self, r: &RunRecord, metric: &str) -> Option<f64> {
        match self {
            Protocol::Deterministic => r.eval.deterministic.get(metric),
            Protocol::BestTrainingEpisode => r.best_training_lambda.filter(|_| metric == "lambda"),
            Protocol::Stochastic => {
                let v: Vec<f64> = r
                    .eval
                    .stochastic
                    .iter()
                    .filter_map(|m| m.get(metric))
                    .collect();
                (!v.is_empty()).then(|| mean(&v))
            }
        }
    }
}

/// The statistics of one cell, metric and protocol.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellStat {
    /// Method.
    pub method: String,
    /// Task.
    pub task: String,
    /// Swept value, if any.
    pub sweep_value: Option<f64>,
    /// Metric name.
    pub metric: String,
    /// Protocol.
    pub protocol: Protocol,
    /// Seeds.
    pub n: usize,
    /// Mean across seeds.
    pub mean: f64,
    /// Sample standard deviation across seeds.
    pub std: f64,
    /// IQM across seeds.
    pub iqm: f64,
    /// Lower end of the 95 % bootstrap interval of the IQM.
    pub ci_low: f64,
    /// Upper end.
    pub ci_high: f64,
}

/// A probability-of-improvement comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Improvement {
    /// Method X.
    pub x: String,
    /// Method Y.
    pub y: String,
    /// Metric.
    pub metric: String,
    /// Which score of a run: the stochastic episodes' mean or the deterministic episode.
    pub protocol: Protocol,
    /// The one task compared, or `None` for all tasks both methods have runs on (stratified).
    pub task: Option<String>,
    /// Tasks both methods have runs on.
    pub tasks: usize,
    /// P(X > Y).
    pub p: f64,
    /// Interval low.
    pub ci_low: f64,
    /// Interval high.
    pub ci_high: f64,
}

/// One point of a sample-efficiency curve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurvePoint {
    /// Method.
    pub method: String,
    /// Task.
    pub task: String,
    /// Transitions.
    pub steps: u64,
    /// Seeds with a value at this step.
    pub n: usize,
    /// IQM of training λ across seeds.
    pub iqm: f64,
    /// Band low (95 % bootstrap).
    pub ci_low: f64,
    /// Band high.
    pub ci_high: f64,
}

/// Settings of the aggregation.
#[derive(Debug, Clone, Copy)]
pub struct StatsOptions {
    /// Bootstrap replicates.
    pub reps: usize,
    /// Seed of every bootstrap stream.
    pub seed: u64,
    /// Interval level.
    pub conf: f64,
}

impl Default for StatsOptions {
    fn default() -> Self {
        StatsOptions {
            reps: 2000,
            seed: 0,
            conf: 0.95,
        }
    }
}

/// Everything `collect` reports.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Per-cell statistics.
    pub cells: Vec<CellStat>,
    /// Probability of improvement of every ordered method pair on λ (stochastic protocol).
    pub improvements: Vec<Improvement>,
    /// Sample-efficiency curves.
    pub curves: Vec<CurvePoint>,
}

/// A cell: method, task, sweep value — its key sorts tasks and sweep values in file order.
type CellKey = (String, String, Option<u64>);

fn key_of(r: &RunRecord) -> CellKey {
    (
        r.method.clone(),
        r.task.clone(),
        r.sweep_value.map(f64::to_bits),
    )
}

/// Methods in the order they first appear.
pub fn method_order(records: &[RunRecord]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in records {
        if !out.contains(&r.method) {
            out.push(r.method.clone());
        }
    }
    out
}

/// Tasks in the order they first appear.
pub fn task_order(records: &[RunRecord]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for r in records {
        if !out.contains(&r.task) {
            out.push(r.task.clone());
        }
    }
    out
}

/// Computes every statistic of a study.
pub fn aggregate(records: &[RunRecord], opt: &StatsOptions) -> Report {
    Report {
        cells: cell_stats(records, opt),
        improvements: improvements(records, opt),
        curves: curves(records, opt),
    }
}

/// Per cell (method × task × sweep value, in the order their first record appears), protocol
/// and metric: mean ± std, IQM and its stratified-bootstrap interval across the cell's seeds.
fn cell_stats(records: &[RunRecord], opt: &StatsOptions) -> Vec<CellStat> {
    let mut groups: BTreeMap<CellKey, Vec<&RunRecord>> = BTreeMap::new();
    let mut order: Vec<CellKey> = Vec::new();
    for r in records {
        let k = key_of(r);
        if !groups.contains_key(&k) {
            order.push(k.clone());
        }
        groups.entry(k).or_default().push(r);
    }
    let mut cells = Vec::new();
    for k in &order {
        let runs = &groups[k];
        for protocol in [
            Protocol::Stochastic,
            Protocol::Deterministic,
            Protocol::BestTrainingEpisode,
        ] {
            for metric in MetricSet::NAMES {
                let xs: Vec<f64> = runs
                    .iter()
                    .filter_map(|r| protocol.score(r, metric))
                    .collect();
                if xs.is_empty() {
                    continue;
                }
                let name = format!(
                    "cell/{}/{}/{:?}/{metric}/{}",
                    k.0,
                    k.1,
                    k.2,
                    protocol.name()
                );
                let mut rng = cell_rng(opt.seed, &name);
                let (lo, hi) = bootstrap_ci(
                    std::slice::from_ref(&xs),
                    iqm_strata,
                    opt.reps,
                    opt.conf,
                    &mut rng,
                );
                cells.push(CellStat {
                    method: k.0.clone(),
                    task: k.1.clone(),
                    sweep_value: runs[0].sweep_value,
                    metric: metric.to_string(),
                    protocol,
                    n: xs.len(),
                    mean: mean(&xs),
                    std: std_dev(&xs),
                    iqm: iqm(&xs),
                    ci_low: lo,
                    ci_high: hi,
                });
            }
        }
    }
    cells
}

/// The probability of improvement on λ of every ordered method pair, on both protocols: over
/// all the tasks where both have runs (stratified by task), and, when there are several such
/// tasks, on each of them alone.
fn improvements(records: &[RunRecord], opt: &StatsOptions) -> Vec<Improvement> {
    let methods = method_order(records);
    let tasks = task_order(records);
    let mut improvements = Vec::new();
    for protocol in [Protocol::Stochastic, Protocol::Deterministic] {
        for x in &methods {
            for y in &methods {
                if x == y {
                    continue;
                }
                let mut per_task = Vec::new();
                for t in &tasks {
                    let pick = |m: &str| -> Vec<f64> {
                        records
                            .iter()
                            .filter(|r| r.method == m && &r.task == t)
                            .filter_map(|r| protocol.score(r, "lambda"))
                            .collect()
                    };
                    let (a, b) = (pick(x), pick(y));
                    if !a.is_empty() && !b.is_empty() {
                        per_task.push((t, a, b));
                    }
                }
                if per_task.is_empty() {
                    continue;
                }
                let mut scopes: Vec<Option<&String>> = vec![None];
                if per_task.len() > 1 {
                    scopes.extend(per_task.iter().map(|(t, _, _)| Some(*t)));
                }
                for scope in scopes {
                    let (xs, ys): (Vec<Vec<f64>>, Vec<Vec<f64>>) = per_task
                        .iter()
                        .filter(|(t, _, _)| scope.is_none_or(|s| s == *t))
                        .map(|(_, a, b)| (a.clone(), b.clone()))
                        .unzip();
                    // The pooled stochastic comparison keeps its historical stream name, so
                    // its numbers do not change with the added scopes.
                    let name = match (protocol, scope) {
                        (Protocol::Stochastic, None) => format!("poi/{x}/{y}/lambda"),
                        (p, None) => format!("poi/{x}/{y}/lambda/{}", p.name()),
                        (p, Some(t)) => format!("poi/{x}/{y}/lambda/{}/{t}", p.name()),
                    };
                    let mut rng = cell_rng(opt.seed, &name);
                    let (p, lo, hi) =
                        probability_of_improvement(&xs, &ys, opt.reps, opt.conf, &mut rng);
                    improvements.push(Improvement {
                        x: x.clone(),
                        y: y.clone(),
                        metric: "lambda".into(),
                        protocol,
                        task: scope.cloned(),
                        tasks: xs.len(),
                        p,
                        ci_low: lo,
                        ci_high: hi,
                    });
                }
            }
        }
    }
    improvements
}

/// Sample-efficiency curves: per method and task, the steps every seed logged, the IQM of the
/// seeds' training λ there and a bootstrap band (seeds resampled jointly over the steps).
pub fn curves(records: &[RunRecord], opt: &StatsOptions) -> Vec<CurvePoint> {
    let mut out = Vec::new();
    for m in method_order(records) {
        for t in task_order(records) {
            let runs: Vec<&RunRecord> = records
                .iter()
                .filter(|r| r.method == m && r.task == t && !r.curve.is_empty())
                .collect();
            if runs.is_empty() {
                continue;
            }
            let mut common: BTreeSet<u64> = runs[0].curve.iter().map(|p| p.0).collect();
            for r in &runs[1..] {
                let s: BTreeSet<u64> = r.curve.iter().map(|p| p.0).collect();
                common = common.intersection(&s).copied().collect();
            }
            let steps: Vec<u64> = common.into_iter().collect();
            // values[seed][step]
            let values: Vec<Vec<f64>> = runs
                .iter()
                .map(|r| {
                    let map: BTreeMap<u64, f64> = r.curve.iter().copied().collect();
                    steps.iter().map(|s| map[s]).collect()
                })
                .collect();
            let n = values.len();
            let mut rng = cell_rng(opt.seed, &format!("curve/{m}/{t}"));
            let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(opt.reps); steps.len()];
            let mut col = Vec::with_capacity(n);
            for _ in 0..opt.reps {
                let pick: Vec<usize> = (0..n).map(|_| rng.gen_range(0..n)).collect();
                for (j, d) in draws.iter_mut().enumerate() {
                    col.clear();
                    col.extend(pick.iter().map(|&i| values[i][j]));
                    d.push(iqm(&col));
                }
            }
            let a = (1.0 - opt.conf) / 2.0;
            for (j, &s) in steps.iter().enumerate() {
                let col: Vec<f64> = values.iter().map(|v| v[j]).collect();
                draws[j].sort_by(f64::total_cmp);
                out.push(CurvePoint {
                    method: m.clone(),
                    task: t.clone(),
                    steps: s,
                    n,
                    iqm: iqm(&col),
                    ci_low: quantile_sorted(&draws[j], a),
                    ci_high: quantile_sorted(&draws[j], 1.0 - a),
                });
            }
        }
    }
    out
}

/// The marl-eval layout: environment → task → algorithm → run → `step_i` → metric lists (and
/// `step_count`), plus `absolute_metrics` (the evaluation: every stochastic episode's metrics,
/// and the deterministic episode's as `deterministic_<metric>`).
pub fn marl_eval_json(records: &[RunRecord]) -> Value {
    let mut tasks: Map<String, Value> = Map::new();
    for r in records {
        let mut run = Map::new();
        for (i, (steps, lam)) in r.curve.iter().enumerate() {
            run.insert(
                format!("step_{i}"),
                json!({ "step_count": steps, "lambda": [lam] }),
            );
        }
        let mut abs = Map::new();
        for m in MetricSet::NAMES {
            let v: Vec<f64> = r.eval.stochastic.iter().filter_map(|e| e.get(m)).collect();
            abs.insert(m.to_string(), json!(v));
            abs.insert(
                format!("deterministic_{m}"),
                json!([r.eval.deterministic.get(m)]),
            );
        }
        run.insert("absolute_metrics".into(), Value::Object(abs));
        let task = tasks
            .entry(r.task.clone())
            .or_insert_with(|| Value::Object(Map::new()));
        if let Value::Object(algos) = task {
            let algo = algos
                .entry(r.method.clone())
                .or_insert_with(|| Value::Object(Map::new()));
            if let Value::Object(runs) = algo {
                runs.insert(format!("seed_{}", r.seed), Value::Object(run));
            }
        }
    }
    json!({ "agsc": Value::Object(tasks) })
}

fn num(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        format!("{v}")
    }
}

/// Cell statistics as CSV.
pub fn cells_csv(cells: &[CellStat]) -> String {
    let mut s =
        String::from("method,task,sweep_value,metric,protocol,n,mean,std,iqm,ci_low,ci_high\n");
    for c in cells {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            c.method,
            c.task,
            c.sweep_value.map(num).unwrap_or_default(),
            c.metric,
            c.protocol.name(),
            c.n,
            num(c.mean),
            num(c.std),
            num(c.iqm),
            num(c.ci_low),
            num(c.ci_high)
        ));
    }
    s
}

/// Curves as CSV.
pub fn curves_csv(points: &[CurvePoint]) -> String {
    let mut s = String::from("method,task,steps,n,iqm_lambda,ci_low,ci_high\n");
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            p.method,
            p.task,
            p.steps,
            p.n,
            num(p.iqm),
            num(p.ci_low),
            num(p.ci_high)
        ));
    }
    s
}

/// Probability-of-improvement pairs as CSV.
pub fn improvements_csv(imp: &[Improvement]) -> String {
    let mut s = String::from("x,y,metric,protocol,task,tasks,p,ci_low,ci_high\n");
    for i in imp {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            i.x,
            i.y,
            i.metric,
            i.protocol.name(),
            i.task.as_deref().unwrap_or("all"),
            i.tasks,
            num(i.p),
            num(i.ci_low),
            num(i.ci_high)
        ));
    }
    s
}

fn find<'a>(
    cells: &'a [CellStat],
    method: &str,
    task: &str,
    metric: &str,
    protocol: Protocol,
) -> Option<&'a CellStat> {
    cells.iter().find(|c| {
        c.method == method && c.task == task && c.metric == metric && c.protocol == protocol
    })
}

fn pm(c: Option<&CellStat>) -> String {
    match c {
        Some(c) => format!("{:.3} ± {:.3}", c.mean, c.std),
        None => "–".into(),
    }
}

/// The Markdown report: per task a table like the paper's (ψ σ ξ κ λ, mean ± std across
/// seeds of the per-seed stochastic means; λ IQM with its interval; deterministic λ, mean ± std
/// and IQM with its interval; the best training episode's λ), the probability of improvement of the first method over each
/// other (both protocols, pooled and per task), a sweep table if the study sweeps.
pub fn markdown(
    study: &StudyFile,
    report: &Report,
    records: &[RunRecord],
    missing: usize,
    opt: &StatsOptions,
) -> String {
    let methods = method_order(records);
    let mut s = markdown_intro(study, records, missing, opt);
    for t in task_order(records) {
        push_task_table(&mut s, study, report, &methods, &t);
        push_seed_table(&mut s, records, &methods, &t);
    }
    if let Some(first) = methods.first() {
        push_improvements(&mut s, report, first);
    }
    if let Some(sw) = &study.sweep {
        for c in campus_order(records) {
            push_sweep_table(&mut s, report, &methods, sw, &c);
        }
    }
    s
}

/// The report's title, the study's description and what was evaluated how.
fn markdown_intro(
    study: &StudyFile,
    records: &[RunRecord],
    missing: usize,
    opt: &StatsOptions,
) -> String {
    let mut s = format!("# Study `{}`\n\n", study.name);
    if !study.description.is_empty() {
        s.push_str(&format!("{}\n\n", study.description));
    }
    let validated = records
        .iter()
        .filter(|r| r.method.ends_with(super::study::VALIDATED_SUFFIX))
        .count();
    s.push_str(&format!(
        "{} evaluated runs ({} not finished), {} transitions each (baselines do not train). \
         Evaluation: the `{}` policy, {} stochastic test episodes per run (a seed's score is \
         their mean) plus the deterministic episode; a baseline's seed picks its block of \
         episodes / GA seeds. Cells: mean ± std across seeds; IQM with a {:.0} % \
         stratified-bootstrap interval ({} resamples, seed {}).\n\n",
        records.len() - validated,
        missing,
        study.steps,
        study.eval.policy,
        study.eval.episodes,
        opt.conf * 100.0,
        opt.reps,
        opt.seed
    ));
    if validated > 0 {
        s.push_str(&format!(
            "The `<method>-validated` cells are the validated policies of {validated} of these \
             runs (`validated-policy.bin`: the actors that validated best during training, \
             evaluated the same way).\n\n"
        ));
    }
    s
}

/// Task `t`'s table: one row per method with a λ cell, and the paper's λ where the study file
/// gives it (`[[method]] paper`).
fn push_task_table(
    s: &mut String,
    study: &StudyFile,
    report: &Report,
    methods: &[String],
    t: &str,
) {
    let paper = |m: &str| {
        study
            .methods
            .iter()
            .find(|x| x.name == m)
            .and_then(|x| x.paper.get(t).copied())
    };
    let with_paper = methods.iter().any(|m| paper(m).is_some());
    s.push_str(&format!("## {t}\n\n"));
    s.push_str(
        "| method | seeds | ψ | σ | ξ | κ | λ | λ IQM [95 % CI] | λ deterministic | \
         λ det. IQM [95 % CI] | λ best training episode |",
    );
    s.push_str(if with_paper { " paper λ |\n" } else { "\n" });
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|");
    s.push_str(if with_paper { "---|\n" } else { "\n" });
    for m in methods {
        let lam = find(&report.cells, m, t, "lambda", Protocol::Stochastic)
            .or_else(|| find(&report.cells, m, t, "lambda", Protocol::Deterministic));
        let Some(l) = lam else { continue };
        let st = |metric: &str| pm(find(&report.cells, m, t, metric, Protocol::Stochastic));
        let det = find(&report.cells, m, t, "lambda", Protocol::Deterministic);
        let det_iqm = det.map_or("–".to_string(), |d| {
            format!("{:.3} [{:.3}, {:.3}]", d.iqm, d.ci_low, d.ci_high)
        });
        s.push_str(&format!(
            "| {m} | {} | {} | {} | {} | {} | {} | {:.3} [{:.3}, {:.3}] | {} | {det_iqm} | {} |",
            l.n,
            st("psi"),
            st("sigma"),
            st("xi"),
            st("kappa"),
            st("lambda"),
            l.iqm,
            l.ci_low,
            l.ci_high,
            pm(det),
            pm(find(
                &report.cells,
                m,
                t,
                "lambda",
                Protocol::BestTrainingEpisode
            )),
        ));
        if with_paper {
            s.push_str(&paper(m).map_or(" – |".to_string(), |v| format!(" {v:.3} |")));
        }
        s.push('\n');
    }
    s.push('\n');
}

/// Task `t`'s runs one by one: per method, each seed's λ (mean of its stochastic episodes, and
/// its deterministic episode in brackets), seeds in ascending order.
fn push_seed_table(s: &mut String, records: &[RunRecord], methods: &[String], t: &str) {
    let mut rows = Vec::new();
    for m in methods {
        let mut runs: Vec<&RunRecord> = records
            .iter()
            .filter(|r| &r.method == m && r.task == t && r.sweep_value.is_none())
            .collect();
        if runs.is_empty() {
            continue;
        }
        runs.sort_by_key(|r| r.seed);
        let cells: Vec<String> = runs
            .iter()
            .map(|r| {
                let stoch = Protocol::Stochastic
                    .score(r, "lambda")
                    .map_or("–".to_string(), |v| format!("{v:.2}"));
                format!("{}: {stoch} ({:.2})", r.seed, r.eval.deterministic.lambda)
            })
            .collect();
        rows.push(format!("| {m} | {} |\n", cells.join(" · ")));
    }
    if rows.is_empty() {
        return;
    }
    s.push_str(&format!(
        "Per seed on {t}, seed: λ of the stochastic episodes' mean (λ of the deterministic \
         episode):\n\n| method | seeds |\n|---|---|\n"
    ));
    for r in rows {
        s.push_str(&r);
    }
    s.push('\n');
}

/// The probability of improvement of method `first` over each other, if there is another: on
/// both protocols, over all tasks and per task.
fn push_improvements(s: &mut String, report: &Report, first: &str) {
    let rows: Vec<&Improvement> = report
        .improvements
        .iter()
        .filter(|i| i.x == first)
        .collect();
    if rows.is_empty() {
        return;
    }
    s.push_str(&format!(
        "## Probability of improvement of {first} (λ)\n\n\
         Stochastic: the runs' 50-episode means; deterministic: their deterministic episodes. \
         \"all\" pools the tasks (stratified bootstrap).\n\n\
         | over | protocol | task | P({first} > other) | 95 % CI |\n|---|---|---|---|---|\n"
    ));
    for i in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.3} | [{:.3}, {:.3}] |\n",
            i.y,
            i.protocol.name(),
            i.task
                .clone()
                .unwrap_or_else(|| format!("all ({})", i.tasks)),
            i.p,
            i.ci_low,
            i.ci_high
        ));
    }
    s.push('\n');
}

/// Campuses in the order their first record appears.
fn campus_order(records: &[RunRecord]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for r in records {
        if !v.contains(&r.campus) {
            v.push(r.campus.clone());
        }
    }
    v
}

/// λ against the swept parameter on campus `c`: one row per method, one column per value.
fn push_sweep_table(s: &mut String, report: &Report, methods: &[String], sw: &Sweep, c: &str) {
    s.push_str(&format!(
        "## λ against {} on {c} (stochastic protocol, mean ± std)\n\n| method |",
        sw.parameter
    ));
    for v in &sw.values {
        s.push_str(&format!(" {v} |"));
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(sw.values.len()));
    s.push('\n');
    for m in methods {
        s.push_str(&format!("| {m} |"));
        for v in &sw.values {
            let cell = report.cells.iter().find(|x| {
                &x.method == m
                    && x.metric == "lambda"
                    && x.protocol == Protocol::Stochastic
                    && x.sweep_value == Some(*v)
                    && x.task.split('/').next() == Some(c)
            });
            s.push_str(&format!(" {} |", pm(cell)));
        }
        s.push('\n');
    }
    s.push('\n');
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::study::JobEval;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn mean_std_iqm_by_hand() {
        let x = [1.0, 2.0, 3.0, 4.0];
        assert!(close(mean(&x), 2.5));
        // Σ(x − 2.5)² = 2.25 + 0.25 + 0.25 + 2.25 = 5; 5 / 3.
        assert!(close(std_dev(&x), (5.0f64 / 3.0).sqrt()));
        // n = 4: one value cut from each end → mean(2, 3).
        assert!(close(iqm(&x), 2.5));
        // n = 8, unsorted: cut 2 from each end of 1..8 → mean(3, 4, 5, 6) = 4.5.
        assert!(close(iqm(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]), 4.5));
        // n = 3: ⌊3/4⌋ = 0, plain mean; an outlier moves it.
        assert!(close(iqm(&[1.0, 2.0, 30.0]), 11.0));
        // n = 5: cut 1 from each end of (0, 1, 2, 3, 100) → mean(1, 2, 3) = 2.
        assert!(close(iqm(&[100.0, 0.0, 3.0, 1.0, 2.0]), 2.0));
        assert_eq!(std_dev(&[7.0]), 0.0);
        assert!(mean(&[]).is_nan());
    }

    #[test]
    fn quantiles_interpolate() {
        let v = [0.0, 10.0, 20.0, 30.0, 40.0];
        assert!(close(quantile_sorted(&v, 0.5), 20.0));
        assert!(close(quantile_sorted(&v, 0.125), 5.0));
        assert!(close(quantile_sorted(&v, 0.0), 0.0));
        assert!(close(quantile_sorted(&v, 1.0), 40.0));
    }

    #[test]
    fn probability_of_improvement_by_hand() {
        // Pairs: (3 vs 1, 3 vs 3, 5 vs 1, 5 vs 3) = 1 + ½ + 1 + 1 → 3.5 / 4.
        assert!(close(prob_greater(&[3.0, 5.0], &[1.0, 3.0]), 0.875));
        assert!(close(prob_greater(&[1.0], &[2.0]), 0.0));
        // Two tasks: 1 and 0 → 0.5 overall.
        let mut rng = cell_rng(0, "t");
        let (p, lo, hi) = probability_of_improvement(
            &[vec![2.0], vec![0.0]],
            &[vec![1.0], vec![1.0]],
            100,
            0.95,
            &mut rng,
        );
        // One run per task: every resample is the same, so the interval collapses.
        assert!(close(p, 0.5) && close(lo, 0.5) && close(hi, 0.5));
    }

    #[test]
    fn bootstrap_is_seeded_and_brackets_the_statistic() {
        let xs = vec![1.3, 2.9, 3.1, 4.7, 5.2, 6.8, 7.4, 8.9];
        let ci = |seed| {
            bootstrap_ci(
                std::slice::from_ref(&xs),
                iqm_strata,
                1000,
                0.95,
                &mut cell_rng(seed, "c"),
            )
        };
        let (lo, hi) = ci(1);
        assert_eq!(ci(1), (lo, hi), "same seed, same interval");
        assert_ne!(ci(2), (lo, hi), "another seed resamples differently");
        assert!(lo < iqm(&xs) && iqm(&xs) < hi);
        assert!(lo >= 1.3 && hi <= 8.9);
        // Constant data: a zero-width interval.
        let (a, b) = bootstrap_ci(&[vec![2.0; 5]], iqm_strata, 50, 0.95, &mut cell_rng(0, "k"));
        assert!(close(a, 2.0) && close(b, 2.0));
        // Stratified: each stratum keeps its size, so a stratum of one constant run always
        // contributes exactly one value.
        let strata = vec![vec![10.0], vec![0.0, 0.0, 0.0]];
        let (a, b) = bootstrap_ci(
            &strata,
            |s| s[0].len() as f64 + s[0][0],
            20,
            0.95,
            &mut cell_rng(0, "s"),
        );
        assert!(close(a, 11.0) && close(b, 11.0));
    }

    fn rec(
        method: &str,
        task: &str,
        seed: u64,
        lam: &[f64],
        det: f64,
        curve: &[(u64, f64)],
    ) -> RunRecord {
        let m = |l: f64| MetricSet {
            psi: l / 10.0,
            sigma: 0.0,
            xi: 0.1,
            kappa: 0.5,
            lambda: l,
        };
        RunRecord {
            method: method.into(),
            task: task.into(),
            campus: task.into(),
            sweep_value: None,
            seed,
            eval: JobEval {
                policy: "final".into(),
                deterministic: m(det),
                stochastic: lam.iter().map(|&l| m(l)).collect(),
            },
            curve: curve.to_vec(),
            best_training_lambda: None,
        }
    }

    #[test]
    fn aggregate_cells_curves_and_layout() {
        let records = vec![
            rec(
                "a",
                "purdue",
                0,
                &[1.0, 3.0],
                2.5,
                &[(2048, 1.0), (4096, 2.0)],
            ),
            rec(
                "a",
                "purdue",
                1,
                &[5.0, 7.0],
                6.0,
                &[(2048, 3.0), (4096, 4.0)],
            ),
            rec("b", "purdue", 0, &[0.0, 0.0], 1.0, &[(2048, 0.5)]),
            rec("a", "ncsu", 0, &[1.0, 1.0], 3.5, &[]),
            rec("b", "ncsu", 0, &[2.0, 2.0], 3.0, &[]),
        ];
        let opt = StatsOptions {
            reps: 200,
            seed: 3,
            conf: 0.95,
        };
        let r = aggregate(&records, &opt);
        let c = find(&r.cells, "a", "purdue", "lambda", Protocol::Stochastic).unwrap();
        // Seed scores are the episode means 2 and 6.
        assert_eq!(c.n, 2);
        assert!(close(c.mean, 4.0) && close(c.std, 8f64.sqrt()) && close(c.iqm, 4.0));
        assert!(c.ci_low >= 2.0 && c.ci_high <= 6.0);
        let d = find(&r.cells, "a", "purdue", "lambda", Protocol::Deterministic).unwrap();
        assert!(close(d.mean, 4.25));
        let ab = r
            .improvements
            .iter()
            .find(|i| i.x == "a" && i.y == "b")
            .unwrap();
        // Pooled over both campuses, stochastic: a wins on Purdue, loses on NCSU.
        assert_eq!(
            (ab.protocol, ab.task.as_deref(), ab.tasks),
            (Protocol::Stochastic, None, 2)
        );
        assert!(close(ab.p, 0.5));
        let p_ab = |protocol: Protocol, task: Option<&str>| {
            r.improvements
                .iter()
                .find(|i| {
                    i.x == "a" && i.y == "b" && i.protocol == protocol && i.task.as_deref() == task
                })
                .unwrap()
                .p
        };
        assert!(close(p_ab(Protocol::Stochastic, Some("purdue")), 1.0));
        assert!(close(p_ab(Protocol::Stochastic, Some("ncsu")), 0.0));
        // Deterministically a wins on both.
        assert!(close(p_ab(Protocol::Deterministic, None), 1.0));
        assert!(close(p_ab(Protocol::Deterministic, Some("ncsu")), 1.0));
        let pts: Vec<&CurvePoint> = r.curves.iter().filter(|p| p.method == "a").collect();
        assert_eq!(pts.len(), 2);
        assert_eq!((pts[1].steps, pts[1].n), (4096, 2));
        assert!(close(pts[1].iqm, 3.0));
        // Same inputs and seed: identical report.
        let again = aggregate(&records, &opt);
        assert_eq!(r.cells, again.cells);
        assert_eq!(r.curves, again.curves);
        let j = marl_eval_json(&records);
        let run = &j["agsc"]["purdue"]["a"]["seed_1"];
        assert_eq!(run["step_1"]["step_count"], 4096);
        assert_eq!(run["step_1"]["lambda"][0], 4.0);
        assert_eq!(run["absolute_metrics"]["lambda"], json!([5.0, 7.0]));
        assert_eq!(
            run["absolute_metrics"]["deterministic_lambda"],
            json!([6.0])
        );
        let csv = cells_csv(&r.cells);
        assert!(csv
            .lines()
            .any(|l| l.starts_with("a,purdue,,lambda,stochastic,2,4,")));
    }

    #[test]
    fn the_markdown_lists_every_seed_and_the_papers_value() {
        let mut records = vec![
            rec("a", "purdue", 1, &[5.0, 7.0], 6.5, &[]),
            rec("a", "purdue", 0, &[1.0, 3.0], 2.5, &[]),
            rec("b", "purdue", 0, &[0.0, 0.0], 1.0, &[]),
        ];
        records[0].best_training_lambda = Some(9.0);
        records[1].best_training_lambda = Some(8.0);
        let study: StudyFile = toml::from_str(
            r#"
name = "t"
campuses = ["purdue"]
seeds = [0, 1]
steps = 2048
[[method]]
name = "a"
algo = "ippo"
paper = { purdue = 7.872 }
[[method]]
name = "b"
algo = "ippo"
"#,
        )
        .unwrap();
        let opt = StatsOptions {
            reps: 100,
            seed: 0,
            conf: 0.95,
        };
        let report = aggregate(&records, &opt);
        let md = markdown(&study, &report, &records, 0, &opt);
        assert!(
            md.contains("| a | 0: 2.00 (2.50) · 1: 6.00 (6.50) |"),
            "{md}"
        );
        assert!(md.contains("| b | 0: 0.00 (1.00) |"), "{md}");
        let row_a = md.lines().find(|l| l.starts_with("| a | 2 |")).unwrap();
        assert!(row_a.ends_with("| 8.500 ± 0.707 | 7.872 |"), "{row_a}");
        let row_b = md.lines().find(|l| l.starts_with("| b | 1 |")).unwrap();
        assert!(row_b.ends_with("| – | – |"), "{row_b}");
        let best = find(
            &report.cells,
            "a",
            "purdue",
            "lambda",
            Protocol::BestTrainingEpisode,
        );
        assert_eq!(best.map(|c| c.n), Some(2));
        assert!(find(
            &report.cells,
            "a",
            "purdue",
            "psi",
            Protocol::BestTrainingEpisode
        )
        .is_none());
    }
}
