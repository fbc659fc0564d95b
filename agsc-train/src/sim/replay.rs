//! Action files and their replay.
//!
//! Format (data/episodes/README.md): CSV, header exactly
//! `t,uav1_heading,uav1_speed,…,uavU_heading,uavU_speed,ugv1_choice,…,ugvG_choice`, then one row
//! per slot `t = 0..T−1` in order. Row t holds the actions of the step from slot t to t+1. UAV
//! columns are the raw actions in `[0,1]` (heading fraction of 2π, speed fraction of v_max);
//! UGV columns are integer candidate indices into the UGV's current node's list.
//!
//! Floats are written with Rust's shortest round-trip formatting, so a written file replays to
//! exactly the same numbers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use agsc_core::metrics::Metrics;

use super::env::{Env, StepError};

/// Why an action file cannot be read or replayed. Every variant names the file; row numbers are
/// 1-based file lines (the header is line 1).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The header line is not the expected one.
    #[error("{path}: line 1: header must be `{expected}`, found {}", crate::data::excerpt(.found))]
    Header {
        /// The file.
        path: PathBuf,
        /// Expected header.
        expected: String,
        /// Header found.
        found: String,
    },
    /// A row has the wrong number of fields.
    #[error("{path}: line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        /// The file.
        path: PathBuf,
        /// Line number.
        line: usize,
        /// Expected count.
        expected: usize,
        /// Count found.
        found: usize,
    },
    /// A field is not a valid number for its column.
    #[error("{path}: line {line}, column `{column}`: {} is not {what}", crate::data::excerpt(.value))]
    Value {
        /// The file.
        path: PathBuf,
        /// Line number.
        line: usize,
        /// Column name.
        column: String,
        /// Field text.
        value: String,
        /// What was expected.
        what: &'static str,
    },
    /// Fewer or more rows than slots.
    #[error("{path}: expected {expected} action rows (t = 0..{}), found {found}", .expected.saturating_sub(1))]
    RowCount {
        /// The file.
        path: PathBuf,
        /// Slots T.
        expected: usize,
        /// Rows found.
        found: usize,
    },
    /// The environment refused a row's actions (e.g. a masked UGV choice).
    #[error("{path}: line {line}, column `{column}`: {source}")]
    Step {
        /// The file.
        path: PathBuf,
        /// Line number.
        line: usize,
        /// Column of the offending action.
        column: String,
        /// The refusal.
        source: StepError,
    },
}

/// One slot's actions.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionRow {
    /// UAV actions `(heading, speed)` in `[0,1]`.
    pub uav: Vec<[f64; 2]>,
    /// UGV candidate indices.
    pub ugv: Vec<usize>,
}

/// A parsed action file.
#[derive(Clone, Debug, PartialEq)]
pub struct ActionFile {
    /// Number of UAVs U.
    pub num_uav: usize,
    /// Number of UGVs G.
    pub num_ugv: usize,
    /// Rows in slot order.
    pub rows: Vec<ActionRow>,
}

/// Column names of an action file for U UAVs and G UGVs.
pub fn header(num_uav: usize, num_ugv: usize) -> Vec<String> {
    let mut h = vec!["t".to_string()];
    for u in 1..=num_uav {
        h.push(format!("uav{u}_heading"));
        h.push(format!("uav{u}_speed"));
    }
    for g in 1..=num_ugv {
        h.push(format!("ugv{g}_choice"));
    }
    h
}

/// Reads an action file for U UAVs and G UGVs with exactly `slots` rows.
/// Largest action file read (an episode of 100 rows is about 10 KB).
pub const MAX_ACTION_FILE_BYTES: u64 = 16 << 20;

/// Reads and parses an action file (at most [`MAX_ACTION_FILE_BYTES`]).
pub fn read_action_file(
    path: &Path,
    num_uav: usize,
    num_ugv: usize,
    slots: usize,
) -> Result<ActionFile, ReplayError> {
    let text = crate::data::read_capped(path, MAX_ACTION_FILE_BYTES).map_err(|source| {
        ReplayError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    parse_action_file(&text, path, num_uav, num_ugv, slots)
}

/// Parses action-file text (`path` only names the file in errors).
pub fn parse_action_file(
    text: &str,
    path: &Path,
    num_uav: usize,
    num_ugv: usize,
    slots: usize,
) -> Result<ActionFile, ReplayError> {
    let parser = RowParser {
        path,
        cols: header(num_uav, num_ugv),
        num_uav,
        num_ugv,
    };
    // A UTF-8 byte-order mark (spreadsheet exports) is not part of the header.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    parser.check_header(lines.next().map(|(_, l)| l))?;
    let mut rows = Vec::with_capacity(slots);
    for (line, raw) in lines {
        let raw = raw.trim_end_matches('\r');
        if raw.trim().is_empty() {
            continue;
        }
        rows.push(parser.row(raw, line, rows.len())?);
    }
    if rows.len() != slots {
        return Err(ReplayError::RowCount {
            path: path.to_path_buf(),
            expected: slots,
            found: rows.len(),
        });
    }
    Ok(ActionFile {
        num_uav,
        num_ugv,
        rows,
    })
}

/// The columns of an action file for U UAVs and G UGVs, and the file they are read from.
struct RowParser<'p> {
    path: &'p Path,
    cols: Vec<String>,
    num_uav: usize,
    num_ugv: usize,
}

impl RowParser<'_> {
    /// The first line must be the header (a trailing `\r` and surrounding blanks aside).
    fn check_header(&self, first: Option<&str>) -> Result<(), ReplayError> {
        let expected = self.cols.join(",");
        let found = first.map(|l| l.trim_end_matches('\r')).unwrap_or("");
        if found.trim() != expected {
            return Err(ReplayError::Header {
                path: self.path.to_path_buf(),
                expected,
                found: found.to_string(),
            });
        }
        Ok(())
    }

    /// Row `raw` on `line`, which must be slot `t`: the slot index, then U pairs of numbers in
    /// [0, 1], then G candidate indices.
    fn row(&self, raw: &str, line: usize, t: usize) -> Result<ActionRow, ReplayError> {
        let fields: Vec<&str> = raw.split(',').map(str::trim).collect();
        if fields.len() != self.cols.len() {
            return Err(ReplayError::FieldCount {
                path: self.path.to_path_buf(),
                line,
                expected: self.cols.len(),
                found: fields.len(),
            });
        }
        let bad = |c: usize, what: &'static str| ReplayError::Value {
            path: self.path.to_path_buf(),
            line,
            column: self.cols[c].clone(),
            value: fields[c].to_string(),
            what,
        };
        let slot: usize = fields[0]
            .parse()
            .map_err(|_| bad(0, "a slot index (integer)"))?;
        if slot != t {
            return Err(ReplayError::Value {
                path: self.path.to_path_buf(),
                line,
                column: "t".into(),
                value: fields[0].to_string(),
                what: "the next slot index (rows must be t = 0, 1, 2, … in order)",
            });
        }
        let mut uav = Vec::with_capacity(self.num_uav);
        for u in 0..self.num_uav {
            let mut a = [0.0; 2];
            for (c, slot) in a.iter_mut().enumerate() {
                let col = 1 + 2 * u + c;
                let v: f64 = fields[col]
                    .parse()
                    .map_err(|_| bad(col, "a number in [0, 1]"))?;
                if !(0.0..=1.0).contains(&v) {
                    return Err(bad(col, "a number in [0, 1]"));
                }
                *slot = v;
            }
            uav.push(a);
        }
        let mut ugv = Vec::with_capacity(self.num_ugv);
        for g in 0..self.num_ugv {
            let col = 1 + 2 * self.num_uav + g;
            let v: usize = fields[col]
                .parse()
                .map_err(|_| bad(col, "a candidate index (non-negative integer)"))?;
            ugv.push(v);
        }
        Ok(ActionRow { uav, ugv })
    }
}

/// Saves an action file to `path` atomically ([`format_action_file`], then
/// [`crate::atomic::write`]): the one writer of `--save-actions` for learners and baselines.
///
/// # Errors
/// The file cannot be written (the caller names `path`).
pub fn save_action_file(path: &std::path::Path, file: &ActionFile) -> std::io::Result<()> {
    crate::atomic::write(path, format_action_file(file).as_bytes())
}

/// Writes an action file (header + rows) with round-trip-exact floats.
pub fn format_action_file(file: &ActionFile) -> String {
    let mut s = header(file.num_uav, file.num_ugv).join(",");
    s.push('\n');
    for (t, row) in file.rows.iter().enumerate() {
        let _ = write!(s, "{t}");
        for a in &row.uav {
            let _ = write!(s, ",{:?},{:?}", a[0], a[1]);
        }
        for c in &row.ugv {
            let _ = write!(s, ",{c}");
        }
        s.push('\n');
    }
    s
}

/// What a replayed episode produced.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayOutcome {
    /// Final metrics.
    pub metrics: Metrics,
    /// Per-agent episode returns (UAVs then UGVs).
    pub returns: Vec<f64>,
}

/// Resets `env` and replays `file` through it. `path` names the file in errors.
pub fn replay(env: &mut Env, file: &ActionFile, path: &Path) -> Result<ReplayOutcome, ReplayError> {
    env.reset(0);
    let sc = *env.scenario();
    for (t, row) in file.rows.iter().enumerate() {
        env.step(&row.uav, &row.ugv).map_err(|source| {
            let column = match &source {
                StepError::Ugv { ugv, .. } => format!("ugv{}_choice", ugv + 1),
                _ => "t".to_string(),
            };
            ReplayError::Step {
                path: path.to_path_buf(),
                line: t + 2,
                column,
                source,
            }
        })?;
    }
    debug_assert_eq!(env.t(), sc.num_slots);
    Ok(ReplayOutcome {
        metrics: env.metrics(),
        returns: env.returns().to_vec(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ActionFile, ReplayError> {
        parse_action_file(text, Path::new("x.csv"), 2, 2, 2)
    }

    const HEAD: &str = "t,uav1_heading,uav1_speed,uav2_heading,uav2_speed,ugv1_choice,ugv2_choice";

    #[test]
    fn parses_and_roundtrips() {
        let text = format!("{HEAD}\n0,0.5,1,0.25,0.89999997615814209,3,0\n1,0,0,1,1,0,9\n");
        let f = parse(&text).unwrap();
        assert_eq!(f.rows[0].uav[1], [0.25, 0.9f32 as f64]);
        assert_eq!(f.rows[1].ugv, vec![0, 9]);
        assert_eq!(parse(&format_action_file(&f)).unwrap(), f);
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse("t,uav1_heading\n").unwrap_err();
        assert!(matches!(e, ReplayError::Header { .. }), "{e}");
        let e = parse(&format!("{HEAD}\n0,0.5,abc,0.25,0.9,3,0\n")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("line 2") && msg.contains("uav1_speed") && msg.contains("abc"),
            "{msg}"
        );
        let e = parse(&format!(
            "{HEAD}\n0,0.5,1,0.25,0.9,3,0\n1,0.5,1,0.25,0.9,-1,0\n"
        ))
        .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("line 3") && msg.contains("ugv1_choice"),
            "{msg}"
        );
        let e = parse(&format!("{HEAD}\n0,0.5,1,0.25,0.9,3,0\n")).unwrap_err();
        assert!(
            matches!(
                e,
                ReplayError::RowCount {
                    expected: 2,
                    found: 1,
                    ..
                }
            ),
            "{e}"
        );
        let e = parse(&format!("{HEAD}\n0,0.5,1,0.25,0.9,3\n")).unwrap_err();
        assert!(matches!(e, ReplayError::FieldCount { line: 2, .. }), "{e}");
        let e = parse(&format!("{HEAD}\n1,0.5,1,0.25,0.9,3,0\n")).unwrap_err();
        assert!(e.to_string().contains("column `t`"), "{e}");
        let e = parse(&format!("{HEAD}\n0,1.5,1,0.25,0.9,3,0\n1,0,0,0,0,0,0\n")).unwrap_err();
        assert!(e.to_string().contains("uav1_heading"), "{e}");
        let e = parse(&format!("{HEAD}\n0,NaN,1,0.25,0.9,3,0\n1,0,0,0,0,0,0\n")).unwrap_err();
        assert!(e.to_string().contains("uav1_heading"), "{e}");
    }
}
