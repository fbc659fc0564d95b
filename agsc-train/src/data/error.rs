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
        /// The file that could not be read.
        path: PathBuf,
        /// The underlying I/O error (`InvalidData` for a file larger than
        /// [`MAX_DATA_FILE_BYTES`](crate::data::MAX_DATA_FILE_BYTES) or not UTF-8).
        #[source]
        source: std::io::Error,
    },

    /// The file is empty or contains only whitespace.
    #[error("{}: file is empty", .path.display())]
    Empty {
        /// The empty file.
        path: PathBuf,
    },

    // ---- human.csv
    // ---------------------------------------------------------------------------------------
    /// The first line is not exactly the expected header.
    #[error("{}: line {line}: header is {}, expected {expected:?}", .path.display(), excerpt(.found))]
    CsvHeader {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the header, the first non-blank line (blank lines are counted).
        line: usize,
        /// The header line as found (line end and any BOM removed).
        found: String,
        /// The required header, [`POI_HEADER`](crate::data::POI_HEADER).
        expected: &'static str,
    },

    /// A data row has the wrong number of cells. `missing` names the first absent column, if any.
    #[error(
        "{}: line {line}: expected {expected} columns, found {found}{}",
        .path.display(),
        missing_note(*.missing)
    )]
    CsvColumnCount {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the row (blank lines are counted).
        line: usize,
        /// Number of columns of the header (6).
        expected: usize,
        /// Number of comma-separated cells in the row.
        found: usize,
        /// The first column the row lacks; `None` if it has too many cells.
        missing: Option<&'static str>,
    },

    /// A cell does not hold an acceptable value.
    #[error("{}: line {line}, column `{column}`: value {} {issue}", .path.display(), excerpt(.value))]
    CsvValue {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the row (blank lines are counted).
        line: usize,
        /// Header name of the cell's column (`id`, `t`, `px`, `py`, `pz` or `theta`).
        column: &'static str,
        /// The cell text, trimmed of surrounding whitespace.
        value: String,
        /// What is wrong with the value.
        issue: ValueIssue,
    },

    /// The header is present but there are no data rows.
    #[error("{}: no data rows after the header", .path.display())]
    CsvNoRows {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
    },

    /// A second `t = 0` row for an id that already had one.
    #[error("{}: line {line}, column `id`: duplicate PoI id {id} (first t=0 row at line {first_line})", .path.display())]
    CsvDuplicateId {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the second `t = 0` row (blank lines are counted).
        line: usize,
        /// The PoI id both rows carry.
        id: usize,
        /// 1-based line number of the id's first row (its `t = 0` row).
        first_line: usize,
    },

    /// The first row of an id does not have `t = 0`.
    #[error("{}: line {line}, column `t`: first row of PoI id {id} has t = {t}, expected 0", .path.display())]
    CsvFirstRowNotT0 {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the id's first row (blank lines are counted).
        line: usize,
        /// The PoI id of that row.
        id: usize,
        /// The `t` value that row holds.
        t: f64,
    },

    /// The ids are not `0..n-1`: `missing` is the smallest absent id, `max_id` the largest present
    /// one (first seen at `line`).
    #[error(
        "{}: line {line}, column `id`: PoI ids must be contiguous 0..n-1, but id {missing} is missing while id {max_id} is present",
        .path.display()
    )]
    CsvNonContiguousIds {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line number of the `t = 0` row of `max_id`.
        line: usize,
        /// The smallest id below the number of ids that has no row.
        missing: usize,
        /// The largest id present.
        max_id: usize,
    },

    // ---- map.graphml
    // -------------------------------------------------------------------------------------
    /// The text is not well-formed XML.
    #[error("{}: line {line}, column {column}: not valid XML: {message}", .path.display())]
    Xml {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line where the XML parser stopped (for a truncated document, the last line,
        /// or the one after a final line end).
        line: u32,
        /// 1-based column on that line, counted in characters (for a truncated document, one
        /// past the end of the text).
        column: u32,
        /// The XML parser's (roxmltree's) description of the problem.
        message: String,
    },

    /// The XML is well-formed but is not the GraphML layout expected from an osmnx export.
    #[error("{}: line {line}: {message}", .path.display())]
    GraphmlStructure {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the offending element (the root, the `<graph>`, or the second
        /// `<graph>`).
        line: u32,
        /// What is wrong, and what was expected.
        message: String,
    },

    /// No `<key>` declares the attribute `attr_name` for `for_what` elements.
    #[error("{}: no <key> with attr.name=\"{attr_name}\" for=\"{for_what}\"", .path.display())]
    GraphmlMissingKey {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The attribute sought: `x` or `y` (nodes) or `length` (edges).
        attr_name: &'static str,
        /// The element kind it is needed for, `node` or `edge` (a key with `for="all"`
        /// also counts).
        for_what: &'static str,
    },

    /// Two `<key>` elements declare the same attribute.
    #[error("{}: line {line}: second <key> with attr.name=\"{attr_name}\" for=\"{for_what}\"", .path.display())]
    GraphmlDuplicateKey {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the second matching `<key>`.
        line: u32,
        /// The attribute declared twice: `x`, `y` or `length`.
        attr_name: &'static str,
        /// The element kind sought, `node` or `edge` (keys with `for="all"` match too).
        for_what: &'static str,
    },

    /// A `<node>`, `<edge>` or matching `<key>` lacks a required XML attribute (`id`, `source`,
    /// `target`).
    #[error("{}: line {line}: <{element}> has no `{attribute}` attribute", .path.display())]
    GraphmlMissingAttribute {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the element.
        line: u32,
        /// The element's name: `node`, `edge` or `key`.
        element: &'static str,
        /// The absent attribute: `id` (nodes, keys), `source` or `target` (edges).
        attribute: &'static str,
    },

    /// A node id is not a (canonical decimal) OSM id.
    #[error("{}: line {line}: node id {id:?} is not an unsigned integer", .path.display())]
    GraphmlBadNodeId {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the `<node>`.
        line: u32,
        /// The node's `id` attribute as written.
        id: String,
    },

    /// The same node id appears twice.
    #[error("{}: line {line}: duplicate node id {osm_id} (first at line {first_line})", .path.display())]
    GraphmlDuplicateNode {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the second `<node>` with this id.
        line: u32,
        /// The repeated OSM id.
        osm_id: u64,
        /// 1-based line of the first `<node>` with this id.
        first_line: u32,
    },

    /// A node/edge has no `<data>` for a required attribute, or has it twice.
    #[error("{}: line {line}: {element} {id}: {problem} `{attr}` data", .path.display())]
    GraphmlData {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the node or edge lacking the `<data>`, or of the second `<data>`.
        line: u32,
        /// `node` or `edge`.
        element: &'static str,
        /// Which node or edge: the node's OSM id, or `source->target` for an edge (followed by
        /// ` (key K)` when the `<edge>` has an `id` attribute K, the multigraph key).
        id: String,
        /// The GraphML attribute name (`attr.name` of its `<key>`): `x`, `y` or `length`.
        attr: &'static str,
        /// `missing` or `duplicate`.
        problem: &'static str,
    },

    /// A node/edge `<data>` value is not acceptable.
    #[error("{}: line {line}: {element} {id}: `{attr}` value {value:?} {issue}", .path.display())]
    GraphmlValue {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the `<data>` element.
        line: u32,
        /// `node` or `edge`.
        element: &'static str,
        /// Which node or edge: the node's OSM id, or `source->target` for an edge (followed by
        /// ` (key K)` when the `<edge>` has an `id` attribute K, the multigraph key).
        id: String,
        /// The GraphML attribute name (`attr.name` of its `<key>`): `x`, `y` or `length`.
        attr: &'static str,
        /// The `<data>` text, trimmed of surrounding whitespace.
        value: String,
        /// What is wrong with the value.
        issue: ValueIssue,
    },

    /// An edge endpoint is not a declared node.
    #[error("{}: line {line}: edge {edge}: {end} {node:?} is not a node of the graph", .path.display())]
    GraphmlUnknownEndpoint {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the `<edge>`.
        line: u32,
        /// The edge as `source->target` (followed by ` (key K)` when the `<edge>` has an
        /// `id` attribute K), with the endpoints as written.
        edge: String,
        /// Which endpoint: `source` or `target`.
        end: &'static str,
        /// That endpoint's attribute text as written (not a canonical decimal id, or the
        /// id of no `<node>`).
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
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line where serde_json stopped.
        line: usize,
        /// 1-based byte column on that line.
        column: usize,
        /// Path of the value being read, `["src"]` or `["src"]["dst"]`; `None` outside every
        /// value of the outer object.
        key_path: Option<String>,
        /// serde_json's message without its trailing ` at line L column C`.
        message: String,
    },

    /// A bare token that is neither standard JSON nor the accepted `Infinity` (e.g. `NaN`,
    /// `-Infinity`) or `null` (never a valid length).
    #[error("{}: line {line}, column {column}: token `{token}` is not allowed here (only numbers and Infinity are lengths)", .path.display())]
    JsonToken {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// 1-based line of the token.
        line: usize,
        /// 1-based byte column of the token's first character.
        column: usize,
        /// The token as written (the whole run of letters, digits and `_ . + -`, e.g. `NaN`,
        /// `-Infinity`, `null`).
        token: String,
    },

    /// The outer object has no entries.
    #[error("{}: the grid table has no nodes", .path.display())]
    GridEmpty {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
    },

    /// A key is not a canonical decimal OSM id.
    #[error("{}: key {key_path}: {key:?} is not a node id", .path.display())]
    GridBadId {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// Where the key sits: `["src"]` for an outer key, `["src"]["dst"]` for an inner one.
        key_path: String,
        /// The offending key as written.
        key: String,
    },

    /// A key appears twice in the same object.
    #[error("{}: key {key_path}: duplicate key", .path.display())]
    GridDuplicateKey {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The second occurrence of the key: `["src"]` (outer) or `["src"]["dst"]` (inner); keys
        /// count as equal when they are the same id.
        key_path: String,
    },

    /// An inner object of `src` names a destination that is not an outer key.
    #[error("{}: key [{src:?}]: destination {dst:?} is not a node of the table", .path.display())]
    GridUnknownDst {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The outer key (source node id) of the row, as written.
        src: String,
        /// The inner key that is no outer key, as written.
        dst: String,
    },

    /// An inner object of `src` lacks the destination `dst`.
    #[error("{}: key [{src:?}]: destination {dst:?} is missing (each row must cover all {n} nodes)", .path.display())]
    GridMissingDst {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The outer key (source node id) of the row, as written.
        src: String,
        /// The first outer id, in file order, that the row lacks (decimal).
        dst: String,
        /// Number of grid nodes (outer keys).
        n: usize,
    },

    /// A length is negative.
    #[error("{}: key [{src:?}][{dst:?}]: length {value} is negative", .path.display())]
    GridNegativeLength {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The outer key (source node id) of the row, as written.
        src: String,
        /// The inner key (destination node id), as written.
        dst: String,
        /// The negative length.
        value: f64,
    },

    /// The src→src length is not 0.
    #[error("{}: key [{src:?}][{src:?}]: self distance is {value}, expected 0", .path.display())]
    GridSelfDistance {
        /// The file being parsed (the path given to the parser).
        path: PathBuf,
        /// The outer key (source node id) of the row, as written.
        src: String,
        /// The src→src length found (`inf` if the file has `Infinity`).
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
        /// The grid table (`pair_dis_dict_grid200.json` of the campus directory).
        grid_path: PathBuf,
        /// The road graph it was checked against (`map.graphml`).
        graph_path: PathBuf,
        /// The first grid node OSM id, in grid order, that is no node of the graph.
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
