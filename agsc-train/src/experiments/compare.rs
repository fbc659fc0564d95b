//! `agsc study compare`: one method of one study against one method of another (or of the
//! same) study — e.g. a setting at twice the budget against the same setting at the paper's,
//! which live in different study files because their budgets differ. The statistics are
//! [`super::stats`]'s, the same code and seeded streams as `agsc study collect`: each side's
//! IQM with its interval per task, and the probability of improvement on λ on both protocols,
//! pooled over the tasks both sides have (stratified) and per task.

use std::path::Path;

use serde::Serialize;

use super::stats::{self, CellStat, Improvement, Protocol, StatsOptions};
use super::study::{gather, RunRecord};
use super::StudyError;

/// One side of a comparison: a study directory and one of its methods (`<method>-validated`
/// for the validated policies of its runs).
#[derive(Debug, Clone, Copy)]
pub struct Side<'a> {
    /// Study directory (from `agsc study plan`).
    pub dir: &'a Path,
    /// Method name as in the study file.
    pub method: &'a str,
}

/// What [`compare`] computed. Each side is labelled `<study name>/<method>`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// Label of X.
    pub x: String,
    /// Label of Y.
    pub y: String,
    /// Each side's λ per task on both protocols: IQM, interval, mean, std, seeds.
    pub cells: Vec<CellStat>,
    /// P(X > Y) on λ, both protocols, pooled (`task` = null) and per task.
    pub improvements: Vec<Improvement>,
}

/// The finished runs of one side, relabelled `<study>/<method>`.
fn side_records(side: Side<'_>) -> Result<(String, Vec<RunRecord>), StudyError> {
    let (study, c) = gather(side.dir)?;
    let label = format!("{}/{}", study.name, side.method);
    let all: Vec<RunRecord> = c.records.into_iter().chain(c.validated).collect();
    let mut methods: Vec<&str> = all.iter().map(|r| r.method.as_str()).collect();
    methods.sort_unstable();
    methods.dedup();
    if !methods.contains(&side.method) {
        return Err(StudyError::Invalid(format!(
            "{}: no finished run of method `{}` (finished: {})",
            side.dir.display(),
            side.method,
            if methods.is_empty() {
                "none".to_string()
            } else {
                methods.join(", ")
            }
        )));
    }
    let records = all
        .iter()
        .filter(|r| r.method == side.method)
        .cloned()
        .map(|mut r| {
            r.method = label.clone();
            r
        })
        .collect();
    Ok((label, records))
}

/// Compares method `x` with method `y` (see the module). Runs that are trained but not yet
/// evaluated are evaluated first, as `agsc study collect` does.
///
/// # Errors
/// A study directory that cannot be read, a method without finished runs (naming the methods
/// that have some), or both sides naming the same runs.
pub fn compare(x: Side<'_>, y: Side<'_>, opt: &StatsOptions) -> Result<Comparison, StudyError> {
    let (lx, rx) = side_records(x)?;
    let (ly, ry) = side_records(y)?;
    if lx == ly {
        return Err(StudyError::Invalid(format!(
            "both sides are {lx}: compare two methods, or one method of two studies"
        )));
    }
    let all: Vec<RunRecord> = rx.into_iter().chain(ry).collect();
    let report = stats::aggregate(&all, opt);
    let cells = report
        .cells
        .into_iter()
        .filter(|c| {
            c.metric == "lambda"
                && matches!(c.protocol, Protocol::Stochastic | Protocol::Deterministic)
        })
        .collect();
    let improvements = report
        .improvements
        .into_iter()
        .filter(|i| i.x == lx && i.y == ly)
        .collect();
    Ok(Comparison {
        x: lx,
        y: ly,
        cells,
        improvements,
    })
}

/// The comparison as Markdown: the cells, then P(X > Y).
pub fn markdown(c: &Comparison) -> String {
    let mut s = String::from(
        "| task | method | protocol | seeds | λ IQM [95 % CI] | λ mean ± std |\n|---|---|---|---|---|---|\n",
    );
    for cell in &c.cells {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.2} [{:.2}, {:.2}] | {:.2} ± {:.2} |\n",
            cell.task,
            cell.method,
            cell.protocol.name(),
            cell.n,
            cell.iqm,
            cell.ci_low,
            cell.ci_high,
            cell.mean,
            cell.std
        ));
    }
    s.push_str(&format!(
        "\nP({} > {}) on λ:\n\n| protocol | tasks | P | 95 % CI |\n|---|---|---|---|\n",
        c.x, c.y
    ));
    for i in &c.improvements {
        let scope = match &i.task {
            Some(t) => t.clone(),
            None => format!("pooled ({})", i.tasks),
        };
        s.push_str(&format!(
            "| {} | {scope} | {:.2} | [{:.2}, {:.2}] |\n",
            i.protocol.name(),
            i.p,
            i.ci_low,
            i.ci_high
        ));
    }
    s
}
