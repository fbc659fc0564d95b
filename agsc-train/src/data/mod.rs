//! The campus datasets: PoIs (`human.csv`), road graph (`map.graphml`) and grid distance table
//! (`pair_dis_dict_grid200.json`). Formats are described in `data/README.md` and docs/environment.md §2.
//!
//! All parsers take the file text plus the path it came from (used only in error messages) and
//! never panic on malformed content: every problem is a [`DataError`] naming the file and the
//! line/column or key.

mod error;
mod graphml;
mod grid;
mod poi;

use std::path::Path;

pub use error::{excerpt, DataError, ValueIssue, EXCERPT_CHARS};
pub use graphml::{parse_graphml, RoadEdge, RoadGraph, RoadNode, GRAPHML_NS};
pub use grid::{parse_grid_table, GridTable};
pub use poi::{parse_pois, PoiRecord, POI_HEADER};

/// File names inside a campus directory.
pub const POI_FILE: &str = "human.csv";
pub const GRAPH_FILE: &str = "map.graphml";
pub const GRID_FILE: &str = "pair_dis_dict_grid200.json";

/// Everything for one campus directory.
#[derive(Debug, Clone, PartialEq)]
pub struct CampusFiles {
    pub pois: Vec<PoiRecord>,
    pub graph: RoadGraph,
    pub grid: GridTable,
}

/// Reads `<dir>/human.csv`, `<dir>/map.graphml` and `<dir>/pair_dis_dict_grid200.json`.
///
/// A missing or unreadable file is [`DataError::Io`] naming its path. Also checks that every grid
/// id is a node of the road graph ([`DataError::GridIdNotInGraph`]).
pub fn load_campus_dir(dir: &Path) -> Result<CampusFiles, DataError> {
    let poi_path = dir.join(POI_FILE);
    let graph_path = dir.join(GRAPH_FILE);
    let grid_path = dir.join(GRID_FILE);

    let pois = parse_pois(&read(&poi_path)?, &poi_path)?;
    let graph = parse_graphml(&read(&graph_path)?, &graph_path)?;
    let grid = parse_grid_table(&read(&grid_path)?, &grid_path)?;

    if let Some(&id) = grid.ids.iter().find(|&&id| graph.index_of(id).is_none()) {
        return Err(DataError::GridIdNotInGraph {
            grid_path,
            graph_path,
            id,
        });
    }
    Ok(CampusFiles { pois, graph, grid })
}

/// Largest campus data file read (the real ones are below 1 MB).
pub const MAX_DATA_FILE_BYTES: u64 = 256 << 20;

fn read(path: &Path) -> Result<String, DataError> {
    read_capped(path, MAX_DATA_FILE_BYTES).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a UTF-8 text file of at most `max` bytes; a longer one (or an endless one such as
/// `/dev/zero`) is an `InvalidData` error after reading `max + 1` bytes, not a memory blow-up.
pub fn read_capped(path: &Path, max: u64) -> std::io::Result<String> {
    use std::io::Read;
    let f = std::fs::File::open(path)?;
    let mut bytes = Vec::new();
    f.take(max.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("file is larger than {max} bytes"),
        ));
    }
    String::from_utf8(bytes).map_err(|_| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "stream did not contain valid UTF-8",
        )
    })
}

/// A canonical decimal OSM id: ASCII digits only, no sign, no leading zeros (except `"0"`), fits in
/// `u64`.
pub(crate) fn parse_osm_id(text: &str) -> Option<u64> {
    let canonical = !text.is_empty()
        && text.bytes().all(|b| b.is_ascii_digit())
        && (text == "0" || !text.starts_with('0'));
    if canonical {
        text.parse().ok()
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const PURDUE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/purdue");
    const NCSU_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/ncsu");

    #[test]
    fn load_purdue() {
        let c = load_campus_dir(Path::new(PURDUE_DIR)).unwrap();
        assert_eq!(c.pois.len(), 100);
        assert_eq!((c.graph.nodes.len(), c.graph.edges.len()), (374, 846));
        assert_eq!(c.grid.len(), 60);
        let start = c.graph.index_of(4764229184).unwrap();
        let node = c.graph.nodes[start];
        assert_eq!(node.osm_id, 4764229184);
        assert!(c.grid.index_of(4764229184).is_some());
    }

    #[test]
    fn load_ncsu() {
        let c = load_campus_dir(Path::new(NCSU_DIR)).unwrap();
        assert_eq!(c.pois.len(), 100);
        assert_eq!((c.graph.nodes.len(), c.graph.edges.len()), (394, 879));
        assert_eq!(c.grid.len(), 148);
        assert!(c.grid.index_of(195574308).is_some());
    }

    #[test]
    fn missing_file() {
        let dir = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/no-such-campus"
        ));
        let err = load_campus_dir(dir).unwrap_err();
        match &err {
            DataError::Io { path, source } => {
                assert_eq!(path, &dir.join(POI_FILE));
                assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(err.path(), dir.join(POI_FILE));
        let msg = err.to_string();
        assert!(
            msg.contains("no-such-campus/human.csv") && msg.contains("cannot read"),
            "{msg}"
        );
    }

    #[test]
    fn grid_id_not_in_graph() {
        let dir = std::env::temp_dir().join(format!("agsc-data-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [POI_FILE, GRAPH_FILE] {
            std::fs::copy(Path::new(PURDUE_DIR).join(f), dir.join(f)).unwrap();
        }
        std::fs::write(
            dir.join(GRID_FILE),
            r#"{"37968547": {"37968547": 0, "42": 1}, "42": {"42": 0, "37968547": 2}}"#,
        )
        .unwrap();
        let result = load_campus_dir(&dir);
        std::fs::remove_dir_all(&dir).unwrap();
        let err = result.unwrap_err();
        assert!(
            matches!(err, DataError::GridIdNotInGraph { id: 42, .. }),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains(GRID_FILE) && msg.contains(GRAPH_FILE) && msg.contains("42"),
            "{msg}"
        );
    }

    #[test]
    fn osm_ids() {
        assert_eq!(parse_osm_id("0"), Some(0));
        assert_eq!(parse_osm_id("4764229184"), Some(4764229184));
        assert_eq!(parse_osm_id(&u64::MAX.to_string()), Some(u64::MAX));
        for bad in [
            "",
            "01",
            "+1",
            "-1",
            "1.0",
            " 1",
            "18446744073709551616",
            "1e3",
        ] {
            assert_eq!(parse_osm_id(bad), None, "{bad:?}");
        }
    }

    fn p() -> &'static Path {
        Path::new("fuzz")
    }

    /// Damages `text` at a few places: truncation, byte replacement and insertion (at char
    /// boundaries).
    fn mutate(text: &str, cuts: &[(usize, u8, char)]) -> String {
        let mut s = text.to_string();
        for &(at, op, c) in cuts {
            let mut at = at % (s.len() + 1);
            while !s.is_char_boundary(at) {
                at -= 1;
            }
            match op % 3 {
                0 => s.truncate(at),
                1 => {
                    let end = s[at..].chars().next().map_or(at, |ch| at + ch.len_utf8());
                    s.replace_range(at..end, c.encode_utf8(&mut [0; 4]));
                }
                _ => s.insert(at, c),
            }
        }
        s
    }

    const SMALL_CSV: &str =
        "id,t,px,py,pz,theta\n0.0,0.0,1.5,2.5,0.0,0.0\n1.0,0.0,3.5,4.5,0.0,0.0\n";
    const SMALL_JSON: &str = r#"{"1": {"1": 0, "2": Infinity}, "2": {"1": 3.25, "2": 0}}"#;

    fn json_char() -> impl Strategy<Value = char> {
        prop_oneof![
            prop::sample::select(vec![
                '{', '}', '"', ':', ',', '\\', 'I', 'n', '-', '0', '9', '.', 'e', ' ', '\n'
            ]),
            any::<char>(),
        ]
    }

    proptest! {
        #[test]
        fn parsers_never_panic_on_arbitrary_strings(s in any::<String>()) {
            let _ = parse_pois(&s, p());
            let _ = parse_graphml(&s, p());
            let _ = parse_grid_table(&s, p());
        }

        #[test]
        fn parsers_never_panic_on_near_miss_strings(s in "[-{}\":,\\\\ \n0-9.eInfityaNl<>/=a-z]{0,64}") {
            let _ = parse_pois(&s, p());
            let _ = parse_graphml(&s, p());
            let _ = parse_grid_table(&s, p());
        }

        #[test]
        fn small_files_survive_mutation(cuts in prop::collection::vec((any::<usize>(), any::<u8>(), json_char()), 1..4)) {
            let _ = parse_pois(&mutate(SMALL_CSV, &cuts), p());
            let _ = parse_grid_table(&mutate(SMALL_JSON, &cuts), p());
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn real_files_survive_mutation(cuts in prop::collection::vec((any::<usize>(), any::<u8>(), json_char()), 1..3)) {
            let csv = std::fs::read_to_string(Path::new(PURDUE_DIR).join(POI_FILE)).unwrap();
            let xml = std::fs::read_to_string(Path::new(PURDUE_DIR).join(GRAPH_FILE)).unwrap();
            let json = std::fs::read_to_string(Path::new(PURDUE_DIR).join(GRID_FILE)).unwrap();
            let _ = parse_pois(&mutate(&csv, &cuts), p());
            let _ = parse_graphml(&mutate(&xml, &cuts), p());
            let _ = parse_grid_table(&mutate(&json, &cuts), p());
        }
    }
}
