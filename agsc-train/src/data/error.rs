//! The single error type of [`crate::data`].
//!
//! Every variant names the file it is about and where in it the problem was found: a 1-based line
//! (and the column name) for `human.csv`, a line/column and/or key path for the JSON table, and the
//! node/edge id plus line for the GraphML file.

use std::fmt;
use std::path::PathBuf;

/// What is wrong with a single textual value (a CSV cell, a GraphML `<data>` text, a JSON length).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueIssue {
    /// The text does not parse as a number.
    NotANumber,
    /// The number parses but is NaN or infinite where a finite value is required.
    NonFinite,
    /// The number should be a non-negative integer (ids) but is not.
    NotAnInteger,
    /// The number is negative where it must not be (road lengths).
    Negative,
    /// The number is finite but outside the allowed range (e.g. a longitude beyond ±180°).
    OutOfRange,
}

impl fmt::Display for ValueIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ValueIssue::NotANumber => "is not a number",
            ValueIssue::NonFinite => "is not a finite number",
            ValueIssue::NotAnInteger => "is not a non-negative integer",
            ValueIssue::Negative => "is negative",
            ValueIssue::OutOfRange => "is out of range",
        })
    }
}

/// Longest excerpt of a file's text quoted in a message.
pub const EXCERPT_CHARS: usize = 120;

/// `text` quoted for a message, cut to [`EXCERPT_CHARS`] characters (with the full length
/// stated) so that a huge one-line file does not end up whole on stderr.
pub fn excerpt(text: &str) -> String {
    let n = text.chars().count();
    if n <= EXCERPT_CHARS {
        format!("{text:?}")
    } else {
        let head: String = text.chars().take(EXCERPT_CHARS).collect();
        format!("{head:?}… ({n} characters)")
    }
}

fn missing_note(missing: Option<&str>) -> String {
    match missing {
        Some(c) => format!(" (column `{c}` is missing)"),
        None => " (too many cells)".to_string(),
    }
}

fn key_note(key_path: Option<&str>) -> String {
    match key_path {
        Some(k) => format!(" (at key {k})"),
        None => String::new(),
    }
}

/// Errors raised while reading or parsing the campus data files.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    // ---- any file
    // ----------------------------------------------------------------------------------------
    /// The file could not be read (missing, unreadable, not UTF-8).
    #[error("{}: cannot read file: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The file is empty or contains only whitespace.
    #[error("{}: file is empty", .path.display())]
    Empty { path: PathBuf },

    // ---- human.csv
    // ---------------------------------------------------------------------------------------
    /// The first line is not exactly the expected header.
    #[error("{}: line {line}: header is {}, expected {expected:?}", .path.display(), excerpt(.found))]
    CsvHeader {
        path: PathBuf,
        line: usize,
        found: String,
        expected: &'static str,
    },

    /// A data row has the wrong number of cells. `missing` names the first absent column, if any.
    #[error(
        "{}: line {line}: expected {expected} columns, found {found}{}",
        .path.display(),
        missing_note(*.missing)
    )]
    CsvColumnCount {
        path: PathBuf,
        line: usize,
        expected: usize,
        found: usize,
        missing: Option<&'static str>,
    },

    /// A cell does not hold an acceptable value.
    #[error("{}: line {line}, column `{column}`: value {} {issue}", .path.display(), excerpt(.value))]
    CsvValue {
        path: PathBuf,
        line: usize,
        column: &'static str,
        value: String,
        issue: ValueIssue,
    },

    /// The header is present but there are no data rows.
    #[error("{}: no data rows after the header", .path.display())]
    CsvNoRows { path: PathBuf },

    /// A second `t = 0` row for an id that already had one.
    #[error("{}: line {line}, column `id`: duplicate PoI id {id} (first t=0 row at line {first_line})", .path.display())]
    CsvDuplicateId {
        path: PathBuf,
        line: usize,
        id: usize,
        first_line: usize,
    },

    /// The first row of an id does not have `t = 0`.
    #[error("{}: line {line}, column `t`: first row of PoI id {id} has t = {t}, expected 0", .path.display())]
    CsvFirstRowNotT0 {
        path: PathBuf,
        line: usize,
        id: usize,
        t: f64,
    },

    /// The ids are not `0..n-1`: `missing` is the smallest absent id, `max_id` the largest present
    /// one (first seen at `line`).
    #[error(
        "{}: line {line}, column `id`: PoI ids must be contiguous 0..n-1, but id {missing} is missing while id {max_id} is present",
        .path.display()
    )]
    CsvNonContiguousIds {
        path: PathBuf,
        line: usize,
        missing: usize,
        max_id: usize,
    },

    // ---- map.graphml
    // -------------------------------------------------------------------------------------
    /// The text is not well-formed XML.
    #[error("{}: line {line}, column {column}: not valid XML: {message}", .path.display())]
    Xml {
        path: PathBuf,
        line: u32,
        column: u32,
        message: String,
    },

    /// The XML is well-formed but is not the GraphML layout expected from an osmnx export.
    #[error("{}: line {line}: {message}", .path.display())]
    GraphmlStructure {
        path: PathBuf,
        line: u32,
        message: String,
    },

    /// No `<key>` declares the attribute `attr_name` for `for_what` elements.
    #[error("{}: no <key> with attr.name=\"{attr_name}\" for=\"{for_what}\"", .path.display())]
    GraphmlMissingKey {
        path: PathBuf,
        attr_name: &'static str,
        for_what: &'static str,
    },

    /// Two `<key>` elements declare the same attribute.
    #[error("{}: line {line}: second <key> with attr.name=\"{attr_name}\" for=\"{for_what}\"", .path.display())]
    GraphmlDuplicateKey {
        path: PathBuf,
        line: u32,
        attr_name: &'static str,
        for_what: &'static str,
    },

    /// A `<node>` or `<edge>` lacks a required XML attribute (`id`, `source`, `target`).
    #[error("{}: line {line}: <{element}> has no `{attribute}` attribute", .path.display())]
    GraphmlMissingAttribute {
        path: PathBuf,
        line: u32,
        element: &'static str,
        attribute: &'static str,
    },

    /// A node id is not a (canonical decimal) OSM id.
    #[error("{}: line {line}: node id {id:?} is not an unsigned integer", .path.display())]
    GraphmlBadNodeId {
        path: PathBuf,
        line: u32,
        id: String,
    },

    /// The same node id appears twice.
    #[error("{}: line {line}: duplicate node id {osm_id} (first at line {first_line})", .path.display())]
    GraphmlDuplicateNode {
        path: PathBuf,
        line: u32,
        osm_id: u64,
        first_line: u32,
    },

    /// A node/edge has no `<data>` for a required attribute, or has it twice.
    #[error("{}: line {line}: {element} {id}: {problem} `{attr}` data", .path.display())]
    GraphmlData {
        path: PathBuf,
        line: u32,
        element: &'static str,
        id: String,
        attr: &'static str,
        problem: &'static str,
    },

    /// A node/edge `<data>` value is not acceptable.
    #[error("{}: line {line}: {element} {id}: `{attr}` value {value:?} {issue}", .path.display())]
    GraphmlValue {
        path: PathBuf,
        line: u32,
        element: &'static str,
        id: String,
        attr: &'static str,
        value: String,
        issue: ValueIssue,
    },

    /// An edge endpoint is not a declared node.
    #[error("{}: line {line}: edge {edge}: {end} {node:?} is not a node of the graph", .path.display())]
    GraphmlUnknownEndpoint {
        path: PathBuf,
        line: u32,
        edge: String,
        end: &'static str,
        node: String,
    },

    // ---- pair_dis_dict_grid200.json
    // ----------------------------------------------------------------------
    /// serde_json rejected the (Infinity-substituted) text. `line`/`column` (1-based, byte column)
    /// are where serde_json detected the problem (the substitution keeps them valid for the
    /// original text); `key_path` is the innermost key whose value was being read, if any.
    #[error(
        "{}: line {line}, column {column}{}: {message}",
        .path.display(),
        key_note(.key_path.as_deref())
    )]
    Json {
        path: PathBuf,
        line: usize,
        column: usize,
        key_path: Option<String>,
        message: String,
    },

    /// A bare token that is neither standard JSON nor the accepted `Infinity` (e.g. `NaN`,
    /// `-Infinity`) or `null` (never a valid length).
    #[error("{}: line {line}, column {column}: token `{token}` is not allowed here (only numbers and Infinity are lengths)", .path.display())]
    JsonToken {
        path: PathBuf,
        line: usize,
        column: usize,
        token: String,
    },

    /// The outer object has no entries.
    #[error("{}: the grid table has no nodes", .path.display())]
    GridEmpty { path: PathBuf },

    /// A key is not a canonical decimal OSM id.
    #[error("{}: key {key_path}: {key:?} is not a node id", .path.display())]
    GridBadId {
        path: PathBuf,
        key_path: String,
        key: String,
    },

    /// A key appears twice in the same object.
    #[error("{}: key {key_path}: duplicate key", .path.display())]
    GridDuplicateKey { path: PathBuf, key_path: String },

    /// An inner object of `src` names a destination that is not an outer key.
    #[error("{}: key [{src:?}]: destination {dst:?} is not a node of the table", .path.display())]
    GridUnknownDst {
        path: PathBuf,
        src: String,
        dst: String,
    },

    /// An inner object of `src` lacks the destination `dst`.
    #[error("{}: key [{src:?}]: destination {dst:?} is missing (each row must cover all {n} nodes)", .path.display())]
    GridMissingDst {
        path: PathBuf,
        src: String,
        dst: String,
        n: usize,
    },

    /// A length is negative.
    #[error("{}: key [{src:?}][{dst:?}]: length {value} is negative", .path.display())]
    GridNegativeLength {
        path: PathBuf,
        src: String,
        dst: String,
        value: f64,
    },

    /// The src→src length is not 0.
    #[error("{}: key [{src:?}][{src:?}]: self distance is {value}, expected 0", .path.display())]
    GridSelfDistance {
        path: PathBuf,
        src: String,
        value: f64,
    },

    // ---- cross-file
    // --------------------------------------------------------------------------------------
    /// A grid node is not a node of the road graph.
    #[error(
        "{}: grid node {id} is not a node of the road graph {}",
        .grid_path.display(),
        .graph_path.display()
    )]
    GridIdNotInGraph {
        grid_path: PathBuf,
        graph_path: PathBuf,
        id: u64,
    },
}

impl DataError {
    /// The file this error is about (for [`DataError::GridIdNotInGraph`], the grid table).
    pub fn path(&self) -> &std::path::Path {
        use DataError::*;
        match self {
            Io { path, .. }
            | Empty { path }
            | CsvHeader { path, .. }
            | CsvColumnCount { path, .. }
            | CsvValue { path, .. }
            | CsvNoRows { path }
            | CsvDuplicateId { path, .. }
            | CsvFirstRowNotT0 { path, .. }
            | CsvNonContiguousIds { path, .. }
            | Xml { path, .. }
            | GraphmlStructure { path, .. }
            | GraphmlMissingKey { path, .. }
            | GraphmlDuplicateKey { path, .. }
            | GraphmlMissingAttribute { path, .. }
            | GraphmlBadNodeId { path, .. }
            | GraphmlDuplicateNode { path, .. }
            | GraphmlData { path, .. }
            | GraphmlValue { path, .. }
            | GraphmlUnknownEndpoint { path, .. }
            | Json { path, .. }
            | JsonToken { path, .. }
            | GridEmpty { path }
            | GridBadId { path, .. }
            | GridDuplicateKey { path, .. }
            | GridUnknownDst { path, .. }
            | GridMissingDst { path, .. }
            | GridNegativeLength { path, .. }
            | GridSelfDistance { path, .. } => path,
            GridIdNotInGraph { grid_path, .. } => grid_path,
        }
    }
}
