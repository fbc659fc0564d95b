//! `pair_dis_dict_grid200.json`: all-pairs road distances among the grid nodes.
//!
//! The file is Python `json` output and holds bare `Infinity` tokens for unreachable pairs, which
//! standard JSON does not allow. `substitute_infinity` replaces each bare `Infinity` outside
//! strings by `null` padded to the same width (so serde_json's line/column positions still refer to
//! the original text), after rejecting any original `null`, `NaN` or `-Infinity`; the value
//! deserializer then reads `null` as `f64::INFINITY`. The JSON is read with a hand-written serde
//! visitor so that the key order of the file is preserved.

use std::cell::RefCell;
use std::cmp::Ordering;
use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use serde::de::{DeserializeSeed, Deserializer, MapAccess, Visitor};

use super::error::DataError;
use super::parse_osm_id;

/// Road distances among the grid nodes, in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct GridTable {
    /// Grid node OSM ids, in the order of the outer JSON object.
    pub ids: Vec<u64>,
    /// `n*n` row-major: `dist[src*n + dst]`, `f64::INFINITY` if unreachable.
    pub dist: Vec<f64>,
    index: HashMap<u64, usize>,
    /// `n*n` row-major: `order[src*n + j]` is the grid index of the `j`-th entry of row `src` in
    /// the file.
    order: Vec<usize>,
}

impl GridTable {
    /// Number of grid nodes.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// `true` if there are no grid nodes (never the case for a parsed table).
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Grid index of the node with this OSM id.
    pub fn index_of(&self, osm_id: u64) -> Option<usize> {
        self.index.get(&osm_id).copied()
    }

    /// Road distance from grid node `src` to `dst` (`f64::INFINITY` if unreachable).
    ///
    /// # Panics
    /// If `src` or `dst` is not below [`GridTable::len`].
    pub fn dist(&self, src: usize, dst: usize) -> f64 {
        let n = self.len();
        assert!(
            src < n && dst < n,
            "grid index out of range: ({src}, {dst}) with {n} nodes"
        );
        self.dist[src * n + dst]
    }

    /// Candidate list of grid node `src`: the entries of its row as listed in the file
    /// (inner-object order), stable-sorted by length ascending (ties keep file order), first `k`.
    /// Returns (grid index, length) pairs; index 0 is `src` itself (length 0) unless another node
    /// is also at distance 0 and listed before it (not the case in the campus files).
    ///
    /// # Panics
    /// If `src` is not below [`GridTable::len`].
    pub fn candidates(&self, src: usize, k: usize) -> Vec<(usize, f64)> {
        let n = self.len();
        assert!(src < n, "grid index out of range: {src} with {n} nodes");
        let mut row: Vec<(usize, f64)> = self.order[src * n..(src + 1) * n]
            .iter()
            .map(|&dst| (dst, self.dist[src * n + dst]))
            .collect();
        // Lengths are never NaN (checked at parse time); `sort_by` is stable.
        row.sort_by(|a, b| a.1.partial_cmp(&b.1).unwrap_or(Ordering::Equal));
        row.truncate(k);
        row
    }
}

/// Parses `pair_dis_dict_grid*.json` (see the module docs for the `Infinity` handling).
///
/// The outer keys become [`GridTable::ids`] in file order. Every inner object must list exactly the
/// outer ids (any order, no duplicates), every length must be a non-negative number or `Infinity`,
/// and src→src must be 0.
pub fn parse_grid_table(text: &str, path: &Path) -> Result<GridTable, DataError> {
    if text.trim().is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let standard = substitute_infinity(text, path)?;
    let rows = read_rows(&standard, path)?;
    build_table(rows, path)
}

/// Formats a JSON key path such as `["8597176564"]["2871626129"]`.
fn key_path(src: &str, dst: Option<&str>) -> String {
    match dst {
        Some(dst) => format!("[{src:?}][{dst:?}]"),
        None => format!("[{src:?}]"),
    }
}

type Rows = Vec<(String, Vec<(String, f64)>)>;

/// The padded replacement for a bare `Infinity` (same byte length).
const INFINITY_STANDIN: &str = "null    ";

/// Replaces every bare `Infinity` token outside JSON strings by [`INFINITY_STANDIN`]. Other bare
/// tokens that Python's `json` may write (`NaN`, `-Infinity`) and `null` are rejected with their
/// position; everything else is left for serde_json to judge.
pub(crate) fn substitute_infinity(text: &str, path: &Path) -> Result<String, DataError> {
    let bytes = text.as_bytes();
    let is_word = |b: u8| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'+' | b'-');
    let mut out = String::with_capacity(text.len());
    let mut copied = 0; // bytes of `text` already in `out`
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        if b == b'"' {
            // Skip the string, honouring backslash escapes. Unterminated strings are serde_json's
            // to report.
            i += 1;
            while i < bytes.len() {
                match bytes[i] {
                    b'\\' => i += 2,
                    b'"' => {
                        i += 1;
                        break;
                    }
                    _ => i += 1,
                }
            }
        } else if is_word(b) {
            let start = i;
            while i < bytes.len() && is_word(bytes[i]) {
                i += 1;
            }
            // `start` and `i` sit on ASCII bytes (or the end), so these are char boundaries.
            let word = &text[start..i];
            if word == "Infinity" {
                out.push_str(&text[copied..start]);
                out.push_str(INFINITY_STANDIN);
                copied = i;
            } else if word == "null" || word.contains("Infinity") || word.contains("NaN") {
                let (line, column) = position(text, start);
                return Err(DataError::JsonToken {
                    path: path.to_path_buf(),
                    line,
                    column,
                    token: word.to_string(),
                });
            }
        } else {
            i += 1;
        }
    }
    out.push_str(&text[copied..]);
    Ok(out)
}

/// 1-based line and byte column of byte `offset` (same convention as serde_json).
fn position(text: &str, offset: usize) -> (usize, usize) {
    let before = &text.as_bytes()[..offset.min(text.len())];
    let line = 1 + before.iter().filter(|&&b| b == b'\n').count();
    let line_start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |p| p + 1);
    (line, offset - line_start + 1)
}

/// Innermost key whose value is being read, for error messages.
#[derive(Default)]
struct KeyCtx {
    src: RefCell<Option<String>>,
    dst: RefCell<Option<String>>,
}

impl KeyCtx {
    fn path(&self) -> Option<String> {
        let src = self.src.borrow();
        let dst = self.dst.borrow();
        src.as_deref().map(|s| key_path(s, dst.as_deref()))
    }
}

fn read_rows(text: &str, path: &Path) -> Result<Rows, DataError> {
    let ctx = KeyCtx::default();
    let mut de = serde_json::Deserializer::from_str(text);
    let result = OuterSeed(&ctx)
        .deserialize(&mut de)
        .and_then(|rows| de.end().map(|()| rows));
    result.map_err(|e| {
        let full = e.to_string();
        let suffix = format!(" at line {} column {}", e.line(), e.column());
        let message = full.strip_suffix(&suffix).unwrap_or(&full).to_string();
        DataError::Json {
            path: path.to_path_buf(),
            line: e.line(),
            // serde_json reports type errors at the 0-based index of the value it peeked; keep
            // columns 1-based.
            column: e.column().max(1),
            key_path: ctx.path(),
            message,
        }
    })
}

struct OuterSeed<'c>(&'c KeyCtx);

impl<'de> DeserializeSeed<'de> for OuterSeed<'_> {
    type Value = Rows;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Rows, D::Error> {
        deserializer.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for OuterSeed<'_> {
    type Value = Rows;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an object mapping source node ids to rows")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Rows, A::Error> {
        let mut rows = Vec::new();
        while let Some(src) = map.next_key::<String>()? {
            *self.0.src.borrow_mut() = Some(src.clone());
            let row = map.next_value_seed(RowSeed(self.0))?;
            *self.0.src.borrow_mut() = None;
            rows.push((src, row));
        }
        Ok(rows)
    }
}

struct RowSeed<'c>(&'c KeyCtx);

impl<'de> DeserializeSeed<'de> for RowSeed<'_> {
    type Value = Vec<(String, f64)>;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<Self::Value, D::Error> {
        deserializer.deserialize_map(self)
    }
}

impl<'de> Visitor<'de> for RowSeed<'_> {
    type Value = Vec<(String, f64)>;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an object mapping destination node ids to lengths")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
        let mut row = Vec::new();
        while let Some(dst) = map.next_key::<String>()? {
            *self.0.dst.borrow_mut() = Some(dst.clone());
            let length = map.next_value_seed(LengthSeed)?;
            *self.0.dst.borrow_mut() = None;
            row.push((dst, length));
        }
        Ok(row)
    }
}

/// A length: any JSON number, or `null` (the stand-in for `Infinity`).
struct LengthSeed;

impl<'de> DeserializeSeed<'de> for LengthSeed {
    type Value = f64;

    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<f64, D::Error> {
        deserializer.deserialize_any(self)
    }
}

impl Visitor<'_> for LengthSeed {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a road length (a number or Infinity)")
    }

    fn visit_u64<E>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_i64<E>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_f64<E>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }

    fn visit_unit<E>(self) -> Result<f64, E> {
        Ok(f64::INFINITY)
    }
}

fn build_table(rows: Rows, path: &Path) -> Result<GridTable, DataError> {
    if rows.is_empty() {
        return Err(DataError::GridEmpty {
            path: path.to_path_buf(),
        });
    }
    let (ids, index) = source_ids(&rows, path)?;
    let order = destination_order(&rows, &ids, &index, path)?;
    let dist = distance_matrix(&rows, &order);
    Ok(GridTable {
        ids,
        dist,
        index,
        order,
    })
}

fn bad_id(path: &Path, src: &str, dst: Option<&str>) -> DataError {
    DataError::GridBadId {
        path: path.to_path_buf(),
        key_path: key_path(src, dst),
        key: dst.unwrap_or(src).to_string(),
    }
}

/// The source ids in table order (the grid order) and the grid index of each: canonical OSM
/// ids, each once.
fn source_ids(rows: &Rows, path: &Path) -> Result<(Vec<u64>, HashMap<u64, usize>), DataError> {
    let mut ids = Vec::with_capacity(rows.len());
    let mut index = HashMap::with_capacity(rows.len());
    for (src, _) in rows {
        let id = parse_osm_id(src).ok_or_else(|| bad_id(path, src, None))?;
        if index.insert(id, ids.len()).is_some() {
            return Err(DataError::GridDuplicateKey {
                path: path.to_path_buf(),
                key_path: key_path(src, None),
            });
        }
        ids.push(id);
    }
    Ok((ids, index))
}

/// The grid index of every entry, row after row, once every row is valid: each lists each of
/// the n ids exactly once with a length ≥ 0, and its own id at length 0. Checking this before
/// the n·n matrix is allocated bounds the allocation by the entries actually in the text.
fn destination_order(
    rows: &Rows,
    ids: &[u64],
    index: &HashMap<u64, usize>,
    path: &Path,
) -> Result<Vec<usize>, DataError> {
    let n = ids.len();
    let mut order = Vec::new();
    let mut seen = vec![false; n];
    for (i, (src, row)) in rows.iter().enumerate() {
        let row_start = order.len();
        let self_dist = row_order(i, src, row, index, &mut seen, &mut order, path)?;
        // No duplicates and no unknown ids: the row is complete iff it has n entries.
        if row.len() < n {
            let j = seen.iter().position(|s| !s).unwrap_or(0);
            return Err(DataError::GridMissingDst {
                path: path.to_path_buf(),
                src: src.clone(),
                dst: ids[j].to_string(),
                n,
            });
        }
        // A complete row always has its self entry, so the NaN fallback is never used.
        let self_dist = self_dist.unwrap_or(f64::NAN);
        if self_dist != 0.0 {
            return Err(DataError::GridSelfDistance {
                path: path.to_path_buf(),
                src: src.clone(),
                value: self_dist,
            });
        }
        for &j in &order[row_start..] {
            seen[j] = false;
        }
    }
    Ok(order)
}

/// Appends the grid index of each entry of row `i` (source `src`) to `order`, marking it in
/// `seen`; refuses a bad, unknown or repeated destination and a negative length. Returns the
/// row's length to itself, if it has one.
fn row_order(
    i: usize,
    src: &str,
    row: &[(String, f64)],
    index: &HashMap<u64, usize>,
    seen: &mut [bool],
    order: &mut Vec<usize>,
    path: &Path,
) -> Result<Option<f64>, DataError> {
    let mut self_dist = None;
    for (dst, length) in row {
        let id = parse_osm_id(dst).ok_or_else(|| bad_id(path, src, Some(dst)))?;
        let j = index
            .get(&id)
            .copied()
            .ok_or_else(|| DataError::GridUnknownDst {
                path: path.to_path_buf(),
                src: src.to_string(),
                dst: dst.clone(),
            })?;
        if seen[j] {
            return Err(DataError::GridDuplicateKey {
                path: path.to_path_buf(),
                key_path: key_path(src, Some(dst)),
            });
        }
        seen[j] = true;
        if *length < 0.0 {
            return Err(DataError::GridNegativeLength {
                path: path.to_path_buf(),
                src: src.to_string(),
                dst: dst.clone(),
                value: *length,
            });
        }
        if j == i {
            self_dist = Some(*length);
        }
        order.push(j);
    }
    Ok(self_dist)
}

/// The `[n · n]` length matrix (row = source) of valid rows, entry k at `order[k]` of row k / n.
fn distance_matrix(rows: &Rows, order: &[usize]) -> Vec<f64> {
    let n = rows.len();
    let mut dist = vec![f64::INFINITY; n * n];
    let entries = rows.iter().flat_map(|(_, row)| row.iter().map(|(_, l)| *l));
    for (k, (&j, length)) in order.iter().zip(entries).enumerate() {
        // `+ 0.0` folds a written `-0.0` into `0.0`.
        dist[(k / n) * n + j] = length + 0.0;
    }
    dist
}

#[cfg(test)]
mod tests {
    use super::*;

    const PURDUE: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/purdue/pair_dis_dict_grid200.json"
    ));
    const NCSU: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/ncsu/pair_dis_dict_grid200.json"
    ));

    fn p() -> &'static Path {
        Path::new("campus/grid.json")
    }

    fn assert_names(err: &DataError, needles: &[&str]) {
        let msg = err.to_string();
        assert!(msg.contains("campus/grid.json"), "{msg}");
        for n in needles {
            assert!(msg.contains(n), "{msg:?} should contain {n:?}");
        }
    }

    fn sinks(t: &GridTable) -> Vec<u64> {
        (0..t.len())
            .filter(|&s| (0..t.len()).all(|d| d == s || t.dist(s, d).is_infinite()))
            .map(|s| t.ids[s])
            .collect()
    }

    fn infinities(t: &GridTable) -> usize {
        t.dist.iter().filter(|d| d.is_infinite()).count()
    }

    fn candidate_ids(t: &GridTable, osm_id: u64) -> (Vec<u64>, Vec<f64>) {
        let src = t.index_of(osm_id).unwrap();
        let c = t.candidates(src, 10);
        (
            c.iter().map(|&(g, _)| t.ids[g]).collect(),
            c.iter().map(|&(_, l)| l).collect(),
        )
    }

    /// Every decimal number token of `text`, parsed by Rust's correctly rounded `str::parse`.
    fn number_tokens(text: &str) -> Vec<f64> {
        let mut out = Vec::new();
        let mut in_str = false;
        let mut cur = String::new();
        for c in text.chars() {
            if in_str {
                in_str = c != '"';
            } else if c == '"' {
                in_str = true;
            } else if c.is_ascii_digit() || matches!(c, '.' | 'e' | 'E' | '-' | '+') {
                cur.push(c);
            } else if !cur.is_empty() {
                out.push(cur.parse().unwrap());
                cur.clear();
            }
        }
        out
    }

    #[test]
    fn purdue_table() {
        let t = parse_grid_table(PURDUE, p()).unwrap();
        assert_eq!(t.len(), 60);
        assert_eq!(t.dist.len(), 3600);
        assert_eq!(infinities(&t), 231);
        assert_eq!(sinks(&t), vec![891726802, 5030761238]);
        assert_eq!(t.ids[0], 8597176564);
        assert_eq!(t.index_of(8597176564), Some(0));
        assert_eq!(t.dist(0, 1), 389.075);
        assert_eq!(t.dist(0, t.index_of(2871626129).unwrap()), f64::INFINITY);
        assert!((0..60).all(|i| t.dist(i, i) == 0.0));
    }

    #[test]
    fn ncsu_table() {
        let t = parse_grid_table(NCSU, p()).unwrap();
        assert_eq!(t.len(), 148);
        assert_eq!(infinities(&t), 293);
        assert_eq!(sinks(&t), vec![3451407133]);
    }

    /// serde_json's default float parsing is off by one ulp for ~20% of these values; the crate
    /// enables `float_roundtrip`, which this test guards.
    #[test]
    fn lengths_are_parsed_exactly() {
        for text in [PURDUE, NCSU] {
            let t = parse_grid_table(text, p()).unwrap();
            let expected = number_tokens(text);
            let n = t.len();
            let got: Vec<f64> = (0..n)
                .flat_map(|s| t.order[s * n..(s + 1) * n].iter().map(move |&d| (s, d)))
                .map(|(s, d)| t.dist(s, d))
                .filter(|d| d.is_finite())
                .collect();
            assert_eq!(got.len(), expected.len());
            for (g, e) in got.iter().zip(&expected) {
                assert_eq!(g.to_bits(), e.to_bits(), "{g} vs {e}");
            }
        }
    }

    #[test]
    fn inner_order_equals_outer_order_in_campus_files() {
        for text in [PURDUE, NCSU] {
            let t = parse_grid_table(text, p()).unwrap();
            let n = t.len();
            for s in 0..n {
                assert!(t.order[s * n..(s + 1) * n].iter().copied().eq(0..n));
                // No other node at distance 0, so candidate 0 is always the node itself.
                assert_eq!(t.candidates(s, 1), vec![(s, 0.0)]);
            }
        }
    }

    #[test]
    fn purdue_candidates() {
        let t = parse_grid_table(PURDUE, p()).unwrap();
        let (ids, lengths) = candidate_ids(&t, 4764229184);
        assert_eq!(
            ids,
            vec![
                4764229184, 4764229175, 37982010, 37998868, 37987667, 5030761272, 37982013,
                37998869, 6665092448, 6774435122
            ]
        );
        for (got, want) in lengths.iter().zip([0.0, 105.753, 313.193]) {
            assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        }
        assert!(lengths.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn ncsu_candidates() {
        let t = parse_grid_table(NCSU, p()).unwrap();
        let (ids, _) = candidate_ids(&t, 195574308);
        assert_eq!(
            ids,
            vec![
                195574308, 195574306, 195576642, 1145490145, 195563512, 195489460, 195410419,
                195511184, 1153222739, 1756767559
            ]
        );
    }

    #[test]
    fn candidates_use_inner_order_for_ties_and_mask_nothing() {
        // Row "1" lists 3 before 2; both unreachable: the tie keeps file order. Row order differs
        // from outer order.
        let text = r#"{"1": {"3": Infinity, "1": 0, "2": Infinity},
                       "2": {"1": 5.5, "2": 0, "3": 1},
                       "3": {"3": -0.0, "2": 2, "1": 2}}"#;
        let t = parse_grid_table(text, p()).unwrap();
        assert_eq!(t.ids, vec![1, 2, 3]);
        assert_eq!(
            t.candidates(0, 10),
            vec![(0, 0.0), (2, f64::INFINITY), (1, f64::INFINITY)]
        );
        assert_eq!(t.candidates(1, 2), vec![(1, 0.0), (2, 1.0)]);
        assert_eq!(t.candidates(2, 3), vec![(2, 0.0), (1, 2.0), (0, 2.0)]);
        assert_eq!(t.candidates(2, 0), vec![]);
        assert_eq!(t.dist(1, 0), 5.5);
        assert!(t.dist(2, 2).is_sign_positive());
    }

    #[test]
    fn truncated() {
        let cut = &PURDUE[..PURDUE.len() / 2];
        let err = parse_grid_table(cut, p()).unwrap_err();
        match &err {
            DataError::Json {
                line: 1,
                column,
                key_path: Some(_),
                ..
            } => assert_eq!(*column, cut.len()),
            other => panic!("{other:?}"),
        }
        assert_names(&err, &["line 1", "EOF"]);
        let err = parse_grid_table(r#"{"1": {"1": 0}"#, p()).unwrap_err();
        assert!(
            matches!(err, DataError::Json { key_path: None, .. }),
            "{err:?}"
        );
    }

    #[test]
    fn unknown_inner_id() {
        let text = r#"{"1": {"1": 0, "2": 4}, "2": {"1": 3, "2": 0, "7": 9}}"#;
        let err = parse_grid_table(text, p()).unwrap_err();
        match &err {
            DataError::GridUnknownDst { src, dst, .. } => {
                assert_eq!((src.as_str(), dst.as_str()), ("2", "7"))
            }
            other => panic!("{other:?}"),
        }
        assert_names(&err, &[r#"["2"]"#, r#""7""#]);
    }

    #[test]
    fn missing_inner_id() {
        let text = r#"{"1": {"1": 0, "2": 4}, "2": {"2": 0}}"#;
        let err = parse_grid_table(text, p()).unwrap_err();
        match &err {
            DataError::GridMissingDst { src, dst, .. } => {
                assert_eq!((src.as_str(), dst.as_str()), ("2", "1"))
            }
            other => panic!("{other:?}"),
        }
        assert_names(&err, &[r#"["2"]"#, r#""1" is missing"#]);
    }

    #[test]
    fn many_incomplete_rows_fail_fast_without_an_n_squared_allocation() {
        // 200k ids would need a 320 GB matrix; the first (empty) row is reported instead.
        let body: Vec<String> = (1..=200_000).map(|i| format!("\"{i}\": {{}}")).collect();
        let text = format!("{{{}}}", body.join(","));
        let err = parse_grid_table(&text, p()).unwrap_err();
        assert!(
            matches!(&err, DataError::GridMissingDst { src, dst, n: 200_000, .. } if src == "1" && dst == "1"),
            "{err:?}"
        );
    }

    #[test]
    fn string_instead_of_number() {
        let text = "{\"1\": {\"1\": 0, \"2\": 4},\n \"2\": {\"1\": \"3.5\", \"2\": 0}}";
        let err = parse_grid_table(text, p()).unwrap_err();
        match &err {
            DataError::Json {
                line: 2,
                key_path: Some(k),
                ..
            } => assert_eq!(k, r#"["2"]["1"]"#),
            other => panic!("{other:?}"),
        }
        assert_names(&err, &["line 2", r#"["2"]["1"]"#, "invalid type"]);
    }

    #[test]
    fn infinity_inside_strings_is_not_replaced() {
        // A key spelled Infinity stays a string key (and is then not a node id).
        let text = r#"{"1": {"1": 0, "Infinity": Infinity}}"#;
        let err = parse_grid_table(text, p()).unwrap_err();
        match &err {
            DataError::GridBadId { key_path, key, .. } => {
                assert_eq!(key, "Infinity");
                assert_eq!(key_path, r#"["1"]["Infinity"]"#);
            }
            other => panic!("{other:?}"),
        }
        assert_names(&err, &[r#"["1"]["Infinity"]"#]);
        // A string value "Infinity" is a string, not a length.
        let err = parse_grid_table(r#"{"1": {"1": "Infinity"}}"#, p()).unwrap_err();
        assert!(
            matches!(&err, DataError::Json { key_path: Some(_), message, .. } if message.contains("\"Infinity\""))
        );
        // Escaped quotes do not end the string early.
        let s = substitute_infinity(r#"{"a\"Infinity": Infinity, "\\": Infinity}"#, p()).unwrap();
        assert_eq!(s, r#"{"a\"Infinity": null    , "\\": null    }"#);
    }

    #[test]
    fn non_standard_tokens_are_rejected() {
        for (token, col) in [("NaN", 13), ("-Infinity", 13), ("null", 13)] {
            let text = format!("{{\"1\": {{\"1\": {token}}}}}");
            let err = parse_grid_table(&text, p()).unwrap_err();
            match &err {
                DataError::JsonToken {
                    line: 1,
                    column,
                    token: t,
                    ..
                } => {
                    assert_eq!((t.as_str(), *column), (token, col));
                }
                other => panic!("{other:?}"),
            }
            assert_names(&err, &["line 1, column 13", token]);
        }
    }

    #[test]
    fn semantic_errors() {
        let err = parse_grid_table(r#"{"1": {"1": 0, "2": -4}, "2": {"1": 3, "2": 0}}"#, p())
            .unwrap_err();
        assert!(
            matches!(&err, DataError::GridNegativeLength { src, dst, .. } if src == "1" && dst == "2")
        );
        assert_names(&err, &[r#"["1"]["2"]"#, "negative"]);
        let err =
            parse_grid_table(r#"{"1": {"1": 0, "2": 4}, "2": {"1": 3, "2": 1}}"#, p()).unwrap_err();
        assert!(matches!(&err, DataError::GridSelfDistance { src, .. } if src == "2"));
        assert_names(&err, &[r#"["2"]["2"]"#]);
        let err = parse_grid_table(r#"{"1": {"1": 0}, "1": {"1": 0}}"#, p()).unwrap_err();
        assert!(
            matches!(&err, DataError::GridDuplicateKey { key_path, .. } if key_path == r#"["1"]"#)
        );
        let err = parse_grid_table(r#"{"1": {"1": 0, "1": 0}}"#, p()).unwrap_err();
        assert!(
            matches!(&err, DataError::GridDuplicateKey { key_path, .. } if key_path == r#"["1"]["1"]"#)
        );
        let err = parse_grid_table(r#"{"01": {"01": 0}}"#, p()).unwrap_err();
        assert!(matches!(&err, DataError::GridBadId { key, .. } if key == "01"));
        let err = parse_grid_table("{}", p()).unwrap_err();
        assert!(matches!(err, DataError::GridEmpty { .. }));
        let err = parse_grid_table("[1, 2]", p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::Json {
                    line: 1,
                    column: 1,
                    key_path: None,
                    ..
                }
            ),
            "{err:?}"
        );
        let err = parse_grid_table(r#"{"1": 5}"#, p()).unwrap_err();
        assert!(
            matches!(&err, DataError::Json { key_path: Some(k), .. } if k == r#"["1"]"#),
            "{err:?}"
        );
        let err = parse_grid_table(r#"{"1": {"1": 1e999}}"#, p()).unwrap_err();
        assert!(matches!(err, DataError::Json { .. }), "{err:?}");
        let err = parse_grid_table(r#"{"1": {"1": 0}} x"#, p()).unwrap_err();
        assert!(matches!(err, DataError::Json { column: 17, .. }), "{err:?}");
        let err = parse_grid_table(" \n", p()).unwrap_err();
        assert!(matches!(err, DataError::Empty { .. }));
    }
}
