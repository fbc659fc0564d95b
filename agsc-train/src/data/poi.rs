//! `human.csv`: the PoI positions.

use std::collections::HashMap;
use std::path::Path;

use super::error::{DataError, ValueIssue};

/// A PoI position in campus metres (x southward, y eastward), from `human.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoiRecord {
    /// PoI id (the `id` column); the ids of a parsed file are exactly `0..n`.
    pub id: usize,
    /// x in metres: the `px` cell of the id's `t = 0` row.
    pub x: f64,
    /// y in metres: the `py` cell of the id's `t = 0` row.
    pub y: f64,
}

/// The exact header line of `human.csv`.
pub const POI_HEADER: &str = "id,t,px,py,pz,theta";
const COLUMNS: [&str; 6] = ["id", "t", "px", "py", "pz", "theta"];

/// Largest id accepted (ids are written as floats, so keep them exactly representable and small
/// enough that the contiguity check cannot be asked to reason about absurd ranges).
const MAX_ID: f64 = 1.0e9;

/// Parses `human.csv`.
///
/// The header must be exactly `id,t,px,py,pz,theta` and every cell a finite float (the id written
/// as `0.0`). Only the rows with `t == 0` are kept, and each id's first row in the file must be
/// that row (the reference reads the first row per id). The ids must be exactly `0..n-1`; the
/// result is in id order. Blank lines are skipped (as pandas does), a UTF-8 BOM and `\r\n` line
/// ends are tolerated.
pub fn parse_pois(text: &str, path: &Path) -> Result<Vec<PoiRecord>, DataError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    if text.trim().is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let mut lines = numbered_lines(text);
    // The text is not blank, so there is a first non-blank line.
    if let Some((line, header)) = lines.next() {
        check_header(header, line, path)?;
    }
    let mut first_rows = FirstRows::default();
    for (line, row) in lines {
        let row = parse_row(row, line, path)?;
        first_rows.add(row, line, path)?;
    }
    first_rows.in_id_order(path)
}

/// The non-blank lines of `text` with their 1-based line numbers, `\r\n` ends tolerated.
fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.split('\n')
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty())
}

fn check_header(header: &str, line: usize, path: &Path) -> Result<(), DataError> {
    if header != POI_HEADER {
        return Err(DataError::CsvHeader {
            path: path.to_path_buf(),
            line,
            found: header.to_string(),
            expected: POI_HEADER,
        });
    }
    Ok(())
}

/// The cells of one data row that are used (`pz` and `theta` are only validated).
struct Row {
    id: usize,
    t: f64,
    px: f64,
    py: f64,
}

/// One data row: six finite floats, the id a non-negative integer up to [`MAX_ID`].
fn parse_row(row: &str, line: usize, path: &Path) -> Result<Row, DataError> {
    let cells: Vec<&str> = row.split(',').collect();
    if cells.len() != COLUMNS.len() {
        return Err(DataError::CsvColumnCount {
            path: path.to_path_buf(),
            line,
            expected: COLUMNS.len(),
            found: cells.len(),
            missing: COLUMNS.get(cells.len()).copied(),
        });
    }
    let mut values = [0.0f64; 6];
    for (k, cell) in cells.iter().enumerate() {
        values[k] = parse_cell(cell, COLUMNS[k], line, path)?;
    }
    let [id_f, t, px, py, _pz, _theta] = values;
    if id_f < 0.0 || id_f.fract() != 0.0 || id_f > MAX_ID {
        return Err(DataError::CsvValue {
            path: path.to_path_buf(),
            line,
            column: "id",
            value: cells[0].trim().to_string(),
            issue: ValueIssue::NotAnInteger,
        });
    }
    // Exact: 0 <= id_f <= 1e9 and integral.
    let id = id_f as usize;
    Ok(Row { id, t, px, py })
}

/// Each id's first row, which must be its `t = 0` row, with the line it is on.
#[derive(Default)]
struct FirstRows {
    /// id -> line of its first row.
    first_line: HashMap<usize, usize>,
    /// (line, PoI) of each id's `t = 0` row, in file order.
    records: Vec<(usize, PoiRecord)>,
    /// A data row was seen.
    any_row: bool,
}

impl FirstRows {
    /// Keeps `row` (on `line`) if it is its id's first; a later row of an id must not be at
    /// `t = 0`.
    fn add(&mut self, row: Row, line: usize, path: &Path) -> Result<(), DataError> {
        self.any_row = true;
        let Row { id, t, px, py } = row;
        match self.first_line.get(&id) {
            None => {
                self.first_line.insert(id, line);
                if t != 0.0 {
                    return Err(DataError::CsvFirstRowNotT0 {
                        path: path.to_path_buf(),
                        line,
                        id,
                        t,
                    });
                }
                self.records.push((line, PoiRecord { id, x: px, y: py }));
            }
            Some(&first) => {
                if t == 0.0 {
                    return Err(DataError::CsvDuplicateId {
                        path: path.to_path_buf(),
                        line,
                        id,
                        first_line: first,
                    });
                }
                // Later time steps of a known id: validated above, otherwise unused (PoIs are
                // static).
            }
        }
        Ok(())
    }

    /// The PoIs in id order, once every row is in: there is at least one, and the ids are
    /// exactly `0..n`.
    fn in_id_order(self, path: &Path) -> Result<Vec<PoiRecord>, DataError> {
        let FirstRows {
            mut records,
            any_row,
            ..
        } = self;
        if !any_row {
            return Err(DataError::CsvNoRows {
                path: path.to_path_buf(),
            });
        }
        records.sort_by_key(|(_, r)| r.id);
        // Ids are distinct and sorted, so they are 0..n-1 iff each sits at its own index.
        if let Some(pos) = records.iter().enumerate().position(|(i, (_, r))| r.id != i) {
            let (line, max) = records
                .iter()
                .map(|(l, r)| (*l, r.id))
                .max_by_key(|(_, id)| *id)
                .unwrap_or((0, 0));
            return Err(DataError::CsvNonContiguousIds {
                path: path.to_path_buf(),
                line,
                missing: pos,
                max_id: max,
            });
        }
        Ok(records.into_iter().map(|(_, r)| r).collect())
    }
}

fn parse_cell(
    cell: &str,
    column: &'static str,
    line: usize,
    path: &Path,
) -> Result<f64, DataError> {
    let value = cell.trim();
    let err = |issue| DataError::CsvValue {
        path: path.to_path_buf(),
        line,
        column,
        value: value.to_string(),
        issue,
    };
    match value.parse::<f64>() {
        Err(_) => Err(err(ValueIssue::NotANumber)),
        Ok(v) if !v.is_finite() => Err(err(ValueIssue::NonFinite)),
        Ok(v) => Ok(v),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PURDUE: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/purdue/human.csv"
    ));
    const NCSU: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/ncsu/human.csv"
    ));

    fn p() -> &'static Path {
        Path::new("campus/human.csv")
    }

    fn assert_names(err: &DataError, needles: &[&str]) {
        let msg = err.to_string();
        assert!(msg.contains("campus/human.csv"), "{msg}");
        for n in needles {
            assert!(msg.contains(n), "{msg:?} should contain {n:?}");
        }
    }

    fn min_max(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
        (
            v.clone().fold(f64::INFINITY, f64::min),
            v.fold(f64::NEG_INFINITY, f64::max),
        )
    }

    #[test]
    fn purdue_pois() {
        let pois = parse_pois(PURDUE, p()).unwrap();
        assert_eq!(pois.len(), 100);
        assert!(pois.iter().enumerate().all(|(i, r)| r.id == i));
        let (xmin, xmax) = min_max(pois.iter().map(|r| r.x));
        let (ymin, ymax) = min_max(pois.iter().map(|r| r.y));
        assert!(
            (xmin - 8.0).abs() < 0.05 && (xmax - 1192.3).abs() < 0.05,
            "{xmin} {xmax}"
        );
        assert!(
            (ymin - 132.3).abs() < 0.05 && (ymax - 1656.1).abs() < 0.05,
            "{ymin} {ymax}"
        );
        // First row, exactly as written.
        assert_eq!(pois[0].x, 1176.0069826927916);
        assert_eq!(pois[0].y, 1415.8861567471627);
    }

    #[test]
    fn ncsu_pois() {
        let pois = parse_pois(NCSU, p()).unwrap();
        assert_eq!(pois.len(), 100);
        let (xmin, xmax) = min_max(pois.iter().map(|r| r.x));
        let (ymin, ymax) = min_max(pois.iter().map(|r| r.y));
        assert!(
            (xmin - 49.2).abs() < 0.05 && (xmax - 2560.6).abs() < 0.05,
            "{xmin} {xmax}"
        );
        assert!(
            (ymin - 167.4).abs() < 0.05 && (ymax - 3147.0).abs() < 0.05,
            "{ymin} {ymax}"
        );
    }

    #[test]
    fn later_time_steps_are_ignored_and_order_is_by_id() {
        let text = "id,t,px,py,pz,theta\r\n1.0,0.0,10,11,0,0\r\n0.0,0.0,1,2,0,0\r\n\r\n1.0,1.0,99,99,0,0\r\n";
        let pois = parse_pois(text, p()).unwrap();
        assert_eq!(
            pois,
            vec![
                PoiRecord {
                    id: 0,
                    x: 1.0,
                    y: 2.0
                },
                PoiRecord {
                    id: 1,
                    x: 10.0,
                    y: 11.0
                }
            ]
        );
    }

    #[test]
    fn bad_header() {
        let err = parse_pois("id,t,px,py,pz\n0.0,0.0,1,2,0\n", p()).unwrap_err();
        assert!(
            matches!(err, DataError::CsvHeader { line: 1, .. }),
            "{err:?}"
        );
        assert_names(&err, &["line 1", "id,t,px,py,pz,theta"]);
    }

    #[test]
    fn non_numeric_cell() {
        let text = "id,t,px,py,pz,theta\n0.0,0.0,1,2,0,0\n1.0,0.0,3,abc,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        match &err {
            DataError::CsvValue {
                line: 3,
                column: "py",
                issue: ValueIssue::NotANumber,
                ..
            } => {}
            other => panic!("{other:?}"),
        }
        assert_names(&err, &["line 3", "`py`", "abc"]);
    }

    #[test]
    fn non_finite_cell() {
        let text = "id,t,px,py,pz,theta\n0.0,0.0,NaN,2,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::CsvValue {
                    line: 2,
                    column: "px",
                    issue: ValueIssue::NonFinite,
                    ..
                }
            ),
            "{err:?}"
        );
        let text = "id,t,px,py,pz,theta\n0.0,0.0,1,inf,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(matches!(
            err,
            DataError::CsvValue {
                column: "py",
                issue: ValueIssue::NonFinite,
                ..
            }
        ));
    }

    #[test]
    fn missing_column() {
        let text = "id,t,px,py,pz,theta\n0.0,0.0,1,2,0,0\n\n1.0,0.0,3,4,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::CsvColumnCount {
                    line: 4,
                    expected: 6,
                    found: 5,
                    missing: Some("theta"),
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["line 4", "`theta`"]);
        let err = parse_pois("id,t,px,py,pz,theta\n0.0,0.0,1,2,0,0,7\n", p()).unwrap_err();
        assert!(matches!(
            err,
            DataError::CsvColumnCount {
                line: 2,
                found: 7,
                missing: None,
                ..
            }
        ));
    }

    #[test]
    fn non_contiguous_ids() {
        let text = "id,t,px,py,pz,theta\n0.0,0.0,1,2,0,0\n3.0,0.0,1,2,0,0\n1.0,0.0,1,2,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::CsvNonContiguousIds {
                    line: 3,
                    missing: 2,
                    max_id: 3,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["line 3", "id 2 is missing"]);
    }

    #[test]
    fn bad_ids() {
        let text = "id,t,px,py,pz,theta\n0.5,0.0,1,2,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(matches!(
            err,
            DataError::CsvValue {
                line: 2,
                column: "id",
                issue: ValueIssue::NotAnInteger,
                ..
            }
        ));
        let text = "id,t,px,py,pz,theta\n-1.0,0.0,1,2,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(matches!(
            err,
            DataError::CsvValue {
                column: "id",
                issue: ValueIssue::NotAnInteger,
                ..
            }
        ));
    }

    #[test]
    fn duplicate_id() {
        let text = "id,t,px,py,pz,theta\n0.0,0.0,1,2,0,0\n1.0,0.0,1,2,0,0\n0.0,0.0,5,6,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::CsvDuplicateId {
                    line: 4,
                    id: 0,
                    first_line: 2,
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["line 4", "duplicate PoI id 0"]);
    }

    #[test]
    fn first_row_must_be_t0() {
        let text = "id,t,px,py,pz,theta\n0.0,1.0,1,2,0,0\n0.0,0.0,1,2,0,0\n";
        let err = parse_pois(text, p()).unwrap_err();
        assert!(
            matches!(err, DataError::CsvFirstRowNotT0 { line: 2, id: 0, .. }),
            "{err:?}"
        );
        assert_names(&err, &["line 2", "`t`"]);
    }

    #[test]
    fn empty_and_header_only() {
        let err = parse_pois("", p()).unwrap_err();
        assert!(matches!(err, DataError::Empty { .. }));
        assert_names(&err, &["empty"]);
        let err = parse_pois(" \n\n", p()).unwrap_err();
        assert!(matches!(err, DataError::Empty { .. }));
        let err = parse_pois("id,t,px,py,pz,theta\n", p()).unwrap_err();
        assert!(matches!(err, DataError::CsvNoRows { .. }));
        assert_names(&err, &["no data rows"]);
    }
}
