//! `map.graphml`: the osmnx road graph.

use std::collections::HashMap;
use std::path::Path;

use roxmltree::{Document, Node};

use super::error::{DataError, ValueIssue};
use super::parse_osm_id;

/// The GraphML namespace used by osmnx exports.
pub const GRAPHML_NS: &str = "http://graphml.graphdrawing.org/xmlns";

/// One graphml node: OSM id and (lon, lat) in degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadNode {
    /// OSM node id (the `<node>`'s `id` attribute).
    pub osm_id: u64,
    /// Longitude in degrees (the node's `x` data), within ±180.
    pub lon: f64,
    /// Latitude in degrees (the node's `y` data), within ±90.
    pub lat: f64,
}

/// One directed edge (indices into [`RoadGraph::nodes`]) with its `length` in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadEdge {
    /// Index into [`RoadGraph::nodes`] of the edge's `source` node.
    pub from: usize,
    /// Index into [`RoadGraph::nodes`] of the edge's `target` node.
    pub to: usize,
    /// Road length in metres (the edge's `length` data), finite and ≥ 0.
    pub length: f64,
}

/// The road graph of one campus.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadGraph {
    /// Nodes in file order.
    pub nodes: Vec<RoadNode>,
    /// Edges in file order (a multigraph: parallel edges are kept).
    pub edges: Vec<RoadEdge>,
    index: HashMap<u64, usize>,
}

impl RoadGraph {
    /// Index into [`RoadGraph::nodes`] of the node with this OSM id.
    pub fn index_of(&self, osm_id: u64) -> Option<usize> {
        self.index.get(&osm_id).copied()
    }
}

/// Parses an osmnx `map.graphml` export.
///
/// The `<key>` ids are looked up by `attr.name` (`x`, `y` for nodes, `length` for edges), never
/// hard-coded. Node `x` is the longitude and `y` the latitude, both required, finite and within
/// ±180° / ±90°. Every edge needs a `length` (finite, ≥ 0) and endpoints that are declared nodes.
/// Node ids must be unique canonical decimal integers.
pub fn parse_graphml(text: &str, path: &Path) -> Result<RoadGraph, DataError> {
    if text.trim().is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let doc = Document::parse(text).map_err(|e| xml_error(text, path, &e))?;
    let cx = Cx { doc: &doc, path };
    let root = cx.graphml_root()?;
    let keys = cx.data_keys(root)?;
    let graph = cx.single_graph(root)?;
    let (nodes, index) = cx.nodes(graph, &keys)?;
    let edges = cx.edges(graph, &index, &keys)?;
    Ok(RoadGraph {
        nodes,
        edges,
        index,
    })
}

/// roxmltree's error as [`DataError::Xml`], at the line and column where the problem is.
fn xml_error(text: &str, path: &Path, e: &roxmltree::Error) -> DataError {
    // roxmltree reports a truncated document at 1:1; the problem is at its end.
    let (line, column) = if matches!(e, roxmltree::Error::UnexpectedEndOfStream) {
        let line = text.lines().count().max(1);
        let last = if text.ends_with('\n') {
            ""
        } else {
            text.lines().last().unwrap_or("")
        };
        let line = if text.ends_with('\n') { line + 1 } else { line };
        (line, last.chars().count() + 1)
    } else {
        (e.pos().row as usize, e.pos().col as usize)
    };
    DataError::Xml {
        path: path.to_path_buf(),
        line: u32::try_from(line).unwrap_or(u32::MAX),
        column: u32::try_from(column).unwrap_or(u32::MAX),
        message: e.to_string(),
    }
}

/// The `<key>` ids of the data the parser reads.
struct DataKeys<'d> {
    /// Node longitude (`attr.name="x"`).
    x: &'d str,
    /// Node latitude (`attr.name="y"`).
    y: &'d str,
    /// Edge length (`attr.name="length"`); only an error when there is an edge to read it for.
    length: Option<&'d str>,
}

/// Shared context for error construction.
struct Cx<'d, 'i, 'p> {
    doc: &'d Document<'i>,
    path: &'p Path,
}

impl<'d, 'i> Cx<'d, 'i, '_> {
    /// The root element, which must be `<graphml>` in the GraphML namespace.
    fn graphml_root(&self) -> Result<Node<'d, 'i>, DataError> {
        let root = self.doc.root_element();
        if !self.is(root, "graphml") {
            return Err(self.structure(
                root,
                format!(
                    "root element is <{}> (namespace {:?}), expected <graphml> in namespace {GRAPHML_NS}",
                    root.tag_name().name(),
                    root.tag_name().namespace().unwrap_or("")
                ),
            ));
        }
        Ok(root)
    }

    /// The keys of node `x`, `y` and edge `length`, each declared at most once; `x` and `y` are
    /// required.
    fn data_keys(&self, root: Node<'d, 'i>) -> Result<DataKeys<'d>, DataError> {
        let x = self.find_key(root, "x", "node")?;
        let y = self.find_key(root, "y", "node")?;
        let length = self.find_key(root, "length", "edge")?;
        Ok(DataKeys {
            x: x.ok_or_else(|| self.missing_key("x", "node"))?,
            y: y.ok_or_else(|| self.missing_key("y", "node"))?,
            length,
        })
    }

    /// The one `<graph>` element, which must not be undirected.
    fn single_graph(&self, root: Node<'d, 'i>) -> Result<Node<'d, 'i>, DataError> {
        let mut graphs = root.children().filter(|n| self.is(*n, "graph"));
        let graph = graphs
            .next()
            .ok_or_else(|| self.structure(root, "no <graph> element".to_string()))?;
        if let Some(second) = graphs.next() {
            return Err(self.structure(second, "more than one <graph> element".to_string()));
        }
        if graph.attribute("edgedefault") == Some("undirected") {
            return Err(self.structure(
                graph,
                "edgedefault=\"undirected\": expected a directed graph".to_string(),
            ));
        }
        Ok(graph)
    }

    /// Every `<node>` of `graph` in file order, and the index of each OSM id. Nodes are read
    /// before the edges: GraphML allows edges to precede the nodes they reference.
    fn nodes(
        &self,
        graph: Node<'d, 'i>,
        keys: &DataKeys<'_>,
    ) -> Result<(Vec<RoadNode>, HashMap<u64, usize>), DataError> {
        let mut nodes = Vec::new();
        let mut index = HashMap::new();
        // The XML element of each accepted node, to report the first occurrence of a duplicate
        // id. Line numbers are computed only on error (`text_pos_at` scans from the start of
        // the text).
        let mut elements = Vec::new();
        for node in graph.children().filter(|n| self.is(*n, "node")) {
            let id_text = node
                .attribute("id")
                .ok_or_else(|| self.missing_attribute(node, "node", "id"))?;
            let osm_id = parse_osm_id(id_text).ok_or_else(|| DataError::GraphmlBadNodeId {
                path: self.path.to_path_buf(),
                line: self.line(node),
                id: id_text.to_string(),
            })?;
            if let Some(&first) = index.get(&osm_id) {
                return Err(DataError::GraphmlDuplicateNode {
                    path: self.path.to_path_buf(),
                    line: self.line(node),
                    osm_id,
                    first_line: self.line(elements[first]),
                });
            }
            let what = osm_id.to_string();
            let lon = self.data_value(node, "node", &what, keys.x, "x", (-180.0, 180.0))?;
            let lat = self.data_value(node, "node", &what, keys.y, "y", (-90.0, 90.0))?;
            index.insert(osm_id, nodes.len());
            nodes.push(RoadNode { osm_id, lon, lat });
            elements.push(node);
        }
        Ok((nodes, index))
    }

    /// Every `<edge>` of `graph` in file order, its endpoints resolved through `index`.
    fn edges(
        &self,
        graph: Node<'d, 'i>,
        index: &HashMap<u64, usize>,
        keys: &DataKeys<'_>,
    ) -> Result<Vec<RoadEdge>, DataError> {
        let mut edges = Vec::new();
        for edge in graph.children().filter(|n| self.is(*n, "edge")) {
            let source = edge
                .attribute("source")
                .ok_or_else(|| self.missing_attribute(edge, "edge", "source"))?;
            let target = edge
                .attribute("target")
                .ok_or_else(|| self.missing_attribute(edge, "edge", "target"))?;
            let what = match edge.attribute("id") {
                Some(key) => format!("{source}->{target} (key {key})"),
                None => format!("{source}->{target}"),
            };
            let from = self.endpoint(edge, &what, index, "source", source)?;
            let to = self.endpoint(edge, &what, index, "target", target)?;
            let length_key = keys
                .length
                .ok_or_else(|| self.missing_key("length", "edge"))?;
            let length = self.data_value(
                edge,
                "edge",
                &what,
                length_key,
                "length",
                (0.0, f64::INFINITY),
            )?;
            edges.push(RoadEdge { from, to, length });
        }
        Ok(edges)
    }

    /// The node index of edge `what`'s `end` (`source` / `target`), whose text is `text`: a
    /// canonical OSM id of a declared node.
    fn endpoint(
        &self,
        edge: Node<'_, '_>,
        what: &str,
        index: &HashMap<u64, usize>,
        end: &'static str,
        text: &str,
    ) -> Result<usize, DataError> {
        parse_osm_id(text)
            .and_then(|id| index.get(&id).copied())
            .ok_or_else(|| DataError::GraphmlUnknownEndpoint {
                path: self.path.to_path_buf(),
                line: self.line(edge),
                edge: what.to_string(),
                end,
                node: text.to_string(),
            })
    }

    fn line(&self, node: Node<'_, '_>) -> u32 {
        self.doc.text_pos_at(node.range().start).row
    }

    /// Is `node` the GraphML element `<name>`?
    fn is(&self, node: Node<'_, '_>, name: &str) -> bool {
        node.is_element()
            && node.tag_name().name() == name
            && node.tag_name().namespace() == Some(GRAPHML_NS)
    }

    fn structure(&self, node: Node<'_, '_>, message: String) -> DataError {
        DataError::GraphmlStructure {
            path: self.path.to_path_buf(),
            line: self.line(node),
            message,
        }
    }

    fn missing_key(&self, attr_name: &'static str, for_what: &'static str) -> DataError {
        DataError::GraphmlMissingKey {
            path: self.path.to_path_buf(),
            attr_name,
            for_what,
        }
    }

    fn missing_attribute(
        &self,
        node: Node<'_, '_>,
        element: &'static str,
        attribute: &'static str,
    ) -> DataError {
        DataError::GraphmlMissingAttribute {
            path: self.path.to_path_buf(),
            line: self.line(node),
            element,
            attribute,
        }
    }

    /// The id of the unique `<key>` declaring `attr_name` for `for_what` (or `for="all"`).
    fn find_key(
        &self,
        root: Node<'d, 'i>,
        attr_name: &'static str,
        for_what: &'static str,
    ) -> Result<Option<&'d str>, DataError> {
        let mut found: Option<&'d str> = None;
        for key in root.children().filter(|n| self.is(*n, "key")) {
            let target = key.attribute("for").unwrap_or("all");
            if key.attribute("attr.name") != Some(attr_name)
                || (target != for_what && target != "all")
            {
                continue;
            }
            let id = key
                .attribute("id")
                .ok_or_else(|| self.missing_attribute(key, "key", "id"))?;
            if found.is_some() {
                return Err(DataError::GraphmlDuplicateKey {
                    path: self.path.to_path_buf(),
                    line: self.line(key),
                    attr_name,
                    for_what,
                });
            }
            found = Some(id);
        }
        Ok(found)
    }

    /// The finite value of the single `<data key=key>` child of `elem`, within `lo..=hi` (below a
    /// lower bound of 0 is reported as [`ValueIssue::Negative`]).
    fn data_value(
        &self,
        elem: Node<'_, '_>,
        element: &'static str,
        what: &str,
        key: &str,
        attr: &'static str,
        (lo, hi): (f64, f64),
    ) -> Result<f64, DataError> {
        let mut datas = elem
            .children()
            .filter(|n| self.is(*n, "data") && n.attribute("key") == Some(key));
        let data_err = |node: Node<'_, '_>, problem| DataError::GraphmlData {
            path: self.path.to_path_buf(),
            line: self.line(node),
            element,
            id: what.to_string(),
            attr,
            problem,
        };
        let data = datas.next().ok_or_else(|| data_err(elem, "missing"))?;
        if let Some(second) = datas.next() {
            return Err(data_err(second, "duplicate"));
        }
        let text = data.text().unwrap_or("").trim();
        let value_err = |issue| DataError::GraphmlValue {
            path: self.path.to_path_buf(),
            line: self.line(data),
            element,
            id: what.to_string(),
            attr,
            value: text.to_string(),
            issue,
        };
        match text.parse::<f64>() {
            Err(_) => Err(value_err(ValueIssue::NotANumber)),
            Ok(v) if !v.is_finite() => Err(value_err(ValueIssue::NonFinite)),
            Ok(v) if v < 0.0 && lo == 0.0 => Err(value_err(ValueIssue::Negative)),
            Ok(v) if v < lo || v > hi => Err(value_err(ValueIssue::OutOfRange)),
            Ok(v) => Ok(v),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PURDUE: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/purdue/map.graphml"
    ));
    const NCSU: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/ncsu/map.graphml"
    ));

    fn p() -> &'static Path {
        Path::new("campus/map.graphml")
    }

    fn assert_names(err: &DataError, needles: &[&str]) {
        let msg = err.to_string();
        assert!(msg.contains("campus/map.graphml"), "{msg}");
        for n in needles {
            assert!(msg.contains(n), "{msg:?} should contain {n:?}");
        }
    }

    /// A small valid document; `{KEYS}` and `{NODES}` are substituted by the tests.
    const TEMPLATE: &str = r#"<?xml version='1.0' encoding='utf-8'?>
<graphml xmlns="http://graphml.graphdrawing.org/xmlns">
  <key id="k1" for="edge" attr.name="length" attr.type="string" />
  {KEYS}
  <graph edgedefault="directed">
    {NODES}
    <edge source="2" target="1" id="0">
      <data key="k1">12.5</data>
    </edge>
    <edge source="1" target="2" id="0"><data key="k1">7</data></edge>
    <data key="g">ignored</data>
  </graph>
</graphml>
"#;
    const KEYS: &str =
        r#"<key id="a" for="node" attr.name="y" /><key id="b" for="node" attr.name="x" />"#;
    const NODES: &str = r#"<node id="1"><data key="a">40.5</data><data key="b">-86.9</data></node>
    <node id="2">
      <data key="b">-86.8</data>
      <data key="a">40.25</data>
    </node>"#;

    fn doc(keys: &str, nodes: &str) -> String {
        TEMPLATE.replace("{KEYS}", keys).replace("{NODES}", nodes)
    }

    #[test]
    fn small_document() {
        let g = parse_graphml(&doc(KEYS, NODES), p()).unwrap();
        assert_eq!(
            g.nodes,
            vec![
                RoadNode {
                    osm_id: 1,
                    lon: -86.9,
                    lat: 40.5
                },
                RoadNode {
                    osm_id: 2,
                    lon: -86.8,
                    lat: 40.25
                }
            ]
        );
        assert_eq!(
            g.edges,
            vec![
                RoadEdge {
                    from: 1,
                    to: 0,
                    length: 12.5
                },
                RoadEdge {
                    from: 0,
                    to: 1,
                    length: 7.0
                }
            ]
        );
        assert_eq!(g.index_of(2), Some(1));
        assert_eq!(g.index_of(3), None);
    }

    #[test]
    fn purdue_graph() {
        let g = parse_graphml(PURDUE, p()).unwrap();
        assert_eq!(g.nodes.len(), 374);
        assert_eq!(g.edges.len(), 846);
        assert_eq!(
            g.nodes[0],
            RoadNode {
                osm_id: 37968547,
                lon: -86.9149965,
                lat: 40.4220781
            }
        );
        assert_eq!(g.edges[0].from, 0);
        assert_eq!(g.nodes[g.edges[0].to].osm_id, 37968552);
        assert_eq!(g.edges[0].length, 34.864);
        let start = g.index_of(4764229184).unwrap();
        assert_eq!(g.nodes[start].osm_id, 4764229184);
        assert!(g
            .edges
            .iter()
            .all(|e| e.length.is_finite() && e.length >= 0.0));
    }

    #[test]
    fn ncsu_graph() {
        let g = parse_graphml(NCSU, p()).unwrap();
        assert_eq!(g.nodes.len(), 394);
        assert_eq!(g.edges.len(), 879);
        assert!(g.index_of(195574308).is_some());
    }

    #[test]
    fn not_xml() {
        let err = parse_graphml("<graphml>\n  <graph>\n</graphml>", p()).unwrap_err();
        assert!(matches!(err, DataError::Xml { line: 3, .. }), "{err:?}");
        assert_names(&err, &["line 3", "not valid XML"]);
        let err = parse_graphml("hello", p()).unwrap_err();
        assert!(matches!(err, DataError::Xml { line: 1, .. }), "{err:?}");
    }

    /// Issue 9 item 16: a truncated file is reported where it ends, not at line 1, column 1.
    #[test]
    fn truncated_graphml_is_reported_at_its_end() {
        let full = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/purdue/map.graphml"
        ))
        .unwrap();
        let mut cut = full.len() / 2;
        while !full.is_char_boundary(cut) {
            cut -= 1;
        }
        let text = &full[..cut];
        let err = parse_graphml(text, p()).unwrap_err();
        let want_line = text.lines().count() as u32;
        assert!(
            matches!(err, DataError::Xml { line, .. } if line == want_line),
            "{err:?} (the text has {want_line} lines)"
        );
    }

    #[test]
    fn wrong_root_or_namespace() {
        let err = parse_graphml("<graphml><graph/></graphml>", p()).unwrap_err();
        assert!(
            matches!(err, DataError::GraphmlStructure { line: 1, .. }),
            "{err:?}"
        );
        assert_names(&err, &["line 1", GRAPHML_NS]);
    }

    #[test]
    fn missing_x_key() {
        let keys =
            r#"<key id="a" for="node" attr.name="y" /><key id="b" for="edge" attr.name="x" />"#;
        let err = parse_graphml(&doc(keys, NODES), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlMissingKey {
                    attr_name: "x",
                    for_what: "node",
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["attr.name=\"x\"", "for=\"node\""]);
    }

    #[test]
    fn duplicate_key() {
        let keys = format!(r#"{KEYS}<key id="c" for="node" attr.name="x" />"#);
        let err = parse_graphml(&doc(&keys, NODES), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlDuplicateKey {
                    line: 4,
                    attr_name: "x",
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn unparsable_lon() {
        let nodes = NODES.replace("-86.8", "-86.8W");
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        match &err {
            DataError::GraphmlValue {
                line: 8,
                element: "node",
                attr: "x",
                issue: ValueIssue::NotANumber,
                id,
                ..
            } if id == "2" => {}
            other => panic!("{other:?}"),
        }
        assert_names(&err, &["line 8", "node 2", "-86.8W"]);
    }

    #[test]
    fn out_of_range_or_non_finite_lat() {
        let nodes = NODES.replace("40.25", "140.25");
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlValue {
                    attr: "y",
                    issue: ValueIssue::OutOfRange,
                    ..
                }
            ),
            "{err:?}"
        );
        let nodes = NODES.replace("40.25", "NaN");
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlValue {
                    attr: "y",
                    issue: ValueIssue::NonFinite,
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn missing_and_duplicate_node_data() {
        let nodes = NODES.replace(r#"<data key="a">40.5</data>"#, "");
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlData {
                    line: 6,
                    attr: "y",
                    problem: "missing",
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["line 6", "node 1", "missing `y`"]);
        let nodes = NODES.replace(
            r#"<data key="a">40.5</data>"#,
            r#"<data key="a">1</data><data key="a">2</data>"#,
        );
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlData {
                    problem: "duplicate",
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn bad_and_duplicate_node_ids() {
        let nodes = NODES.replace(r#"id="2""#, r#"id="n2""#);
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(err, DataError::GraphmlBadNodeId { line: 7, .. }),
            "{err:?}"
        );
        assert_names(&err, &["line 7", "n2"]);
        let nodes = NODES.replace(r#"id="2""#, r#"id="1""#);
        let err = parse_graphml(&doc(KEYS, &nodes), p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlDuplicateNode {
                    line: 7,
                    osm_id: 1,
                    first_line: 6,
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn edge_problems() {
        let text = doc(KEYS, NODES).replace(r#"source="2""#, r#"source="3""#);
        let err = parse_graphml(&text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlUnknownEndpoint {
                    line: 11,
                    end: "source",
                    ..
                }
            ),
            "{err:?}"
        );
        assert_names(&err, &["line 11", "3->1"]);
        let text = doc(KEYS, NODES).replace(">12.5<", ">-1<");
        let err = parse_graphml(&text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlValue {
                    line: 12,
                    attr: "length",
                    issue: ValueIssue::Negative,
                    ..
                }
            ),
            "{err:?}"
        );
        let text = doc(KEYS, NODES).replace(r#"attr.name="length""#, r#"attr.name="len""#);
        let err = parse_graphml(&text, p()).unwrap_err();
        assert!(
            matches!(
                err,
                DataError::GraphmlMissingKey {
                    attr_name: "length",
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn empty() {
        let err = parse_graphml("  \n", p()).unwrap_err();
        assert!(matches!(err, DataError::Empty { .. }));
        assert_names(&err, &["empty"]);
    }
}
