//! A campus prepared for simulation: PoIs, road-grid nodes in campus metres, candidate lists, the
//! UGV start node and (for the paper profile's road-following UGVs) the road graph.

use std::path::{Path, PathBuf};

use agsc_core::action::Candidate;
use agsc_core::frame::{haversine_m, CampusFrame};
use agsc_core::Campus;

use crate::data::{self, CampusFiles, DataError, GridTable, PoiRecord, RoadGraph};

/// Why a campus could not be prepared.
#[derive(Debug, thiserror::Error)]
pub enum CampusError {
    /// A data file is missing or malformed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The start node (nearest road node to the area centre) is not a node of the road grid.
    #[error("start node {osm_id} (nearest road node to the area centre) is not in the road-grid table {path}")]
    StartNotInGrid {
        /// OSM id of the start node.
        osm_id: u64,
        /// The grid table file.
        path: PathBuf,
    },
    /// The road graph has no nodes.
    #[error("road graph {0} has no nodes")]
    EmptyGraph(PathBuf),
    /// A road-grid node has no coordinates in the road graph.
    #[error("road-grid node {osm_id} of {path} is not a node of the road graph")]
    GridNodeNotInGraph {
        /// OSM id.
        osm_id: u64,
        /// The grid table file.
        path: PathBuf,
    },
    /// The files describe another area than the campus they are loaded for (e.g.
    /// `--campus ncsu --data-dir data/purdue`).
    #[error("{path}: not the {campus} dataset: {detail}")]
    WrongCampus {
        /// The campus asked for.
        campus: &'static str,
        /// The file whose content does not fit.
        path: PathBuf,
        /// What does not fit.
        detail: String,
    },
    /// Fewer PoIs in the file than the scenario needs.
    #[error("{path} has {got} PoIs, the scenario needs {need}")]
    TooFewPois {
        /// The PoI file.
        path: PathBuf,
        /// PoIs in the file.
        got: usize,
        /// PoIs the scenario asks for.
        need: usize,
    },
}

/// One road-grid node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridNode {
    /// OpenStreetMap id.
    pub osm_id: u64,
    /// Index in the road graph's node list.
    pub graph_index: usize,
    /// Campus x, m.
    pub x: f64,
    /// Campus y, m.
    pub y: f64,
}

/// The static data of one campus, shared (read-only) by every environment copy.
#[derive(Clone, Debug)]
pub struct CampusData {
    /// Which campus.
    pub campus: Campus,
    /// Its frame.
    pub frame: CampusFrame,
    /// All PoIs of the file, campus metres (x, y), in id order.
    pub pois: Vec<[f64; 2]>,
    /// Road-grid nodes in the order of the distance table.
    pub grid: Vec<GridNode>,
    /// Candidate lists: `candidates[node·k .. node·k + k]`, road length ascending, `+∞` = masked.
    /// Index 0 is the node itself (length 0, "stay").
    pub candidates: Vec<Candidate>,
    /// Candidates per node K.
    pub k: usize,
    /// Grid index of the UGV start node.
    pub start_node: usize,
    /// The full road graph (used by the paper profile's road-following UGVs).
    pub graph: RoadGraph,
    /// Directed road distances between grid nodes, row-major `[src·n + dst]`.
    pub grid_dist: Vec<f64>,
    /// Where the PoIs were read from (named in errors).
    pub poi_path: PathBuf,
}

/// The three files of a campus compiled into the binary, so `agsc` works from any directory.
fn builtin_texts(campus: Campus) -> [(&'static str, &'static str); 3] {
    match campus {
        Campus::Purdue => [
            (
                "data/purdue/human.csv",
                include_str!("../../../data/purdue/human.csv"),
            ),
            (
                "data/purdue/map.graphml",
                include_str!("../../../data/purdue/map.graphml"),
            ),
            (
                "data/purdue/pair_dis_dict_grid200.json",
                include_str!("../../../data/purdue/pair_dis_dict_grid200.json"),
            ),
        ],
        Campus::Ncsu => [
            (
                "data/ncsu/human.csv",
                include_str!("../../../data/ncsu/human.csv"),
            ),
            (
                "data/ncsu/map.graphml",
                include_str!("../../../data/ncsu/map.graphml"),
            ),
            (
                "data/ncsu/pair_dis_dict_grid200.json",
                include_str!("../../../data/ncsu/pair_dis_dict_grid200.json"),
            ),
        ],
    }
}

impl CampusData {
    /// The campus from the data compiled into the binary (copies of `data/<campus>/`).
    pub fn builtin(campus: Campus, k: usize) -> Result<CampusData, CampusError> {
        let [(pp, pt), (gp, gt), (tp, tt)] = builtin_texts(campus);
        let files = CampusFiles {
            pois: data::parse_pois(pt, Path::new(pp))?,
            graph: data::parse_graphml(gt, Path::new(gp))?,
            grid: data::parse_grid_table(tt, Path::new(tp))?,
        };
        let mut c = CampusData::from_files(campus, files, Path::new(tp), k)?;
        c.poi_path = PathBuf::from(pp);
        Ok(c)
    }

    /// The campus from a directory holding `human.csv`, `map.graphml` and
    /// `pair_dis_dict_grid200.json`.
    pub fn from_dir(campus: Campus, dir: &Path, k: usize) -> Result<CampusData, CampusError> {
        let files = data::load_campus_dir(dir)?;
        let mut c =
            CampusData::from_files(campus, files, &dir.join("pair_dis_dict_grid200.json"), k)?;
        c.poi_path = dir.join(data::POI_FILE);
        Ok(c)
    }

    /// Prepares parsed files. `grid_path` only names the table in errors.
    pub fn from_files(
        campus: Campus,
        files: CampusFiles,
        grid_path: &Path,
        k: usize,
    ) -> Result<CampusData, CampusError> {
        let frame = campus.frame();
        let CampusFiles { pois, graph, grid } = files;
        if graph.nodes.is_empty() {
            return Err(CampusError::EmptyGraph(
                grid_path.with_file_name("map.graphml"),
            ));
        }
        let nodes = grid_nodes(&grid, &graph, &frame, grid_path)?;
        check_inside_campus(campus, &frame, &nodes, &pois, grid_path)?;
        let candidates = candidate_lists(&grid, k);
        let grid_dist = grid_distances(&grid);
        let start_node = start_node(&graph, &frame, &grid, grid_path)?;
        Ok(CampusData {
            campus,
            frame,
            pois: pois.iter().map(|p| [p.x, p.y]).collect(),
            grid: nodes,
            candidates,
            k,
            start_node,
            graph,
            grid_dist,
            poi_path: grid_path.with_file_name("human.csv"),
        })
    }

    /// Candidate list of grid node `node`.
    #[inline]
    pub fn candidates_of(&self, node: usize) -> &[Candidate] {
        &self.candidates[node * self.k..(node + 1) * self.k]
    }

    /// Checks that the file has at least `need` PoIs.
    pub fn check_pois(&self, need: usize) -> Result<(), CampusError> {
        if self.pois.len() < need {
            return Err(CampusError::TooFewPois {
                path: self.poi_path.clone(),
                got: self.pois.len(),
                need,
            });
        }
        Ok(())
    }
}

/// The grid table's nodes in table order, placed in campus metres through the road graph.
fn grid_nodes(
    grid: &GridTable,
    graph: &RoadGraph,
    frame: &CampusFrame,
    grid_path: &Path,
) -> Result<Vec<GridNode>, CampusError> {
    let mut nodes = Vec::with_capacity(grid.len());
    for &osm_id in &grid.ids {
        let gi = graph
            .index_of(osm_id)
            .ok_or_else(|| CampusError::GridNodeNotInGraph {
                osm_id,
                path: grid_path.to_path_buf(),
            })?;
        let node = &graph.nodes[gi];
        let (x, y) = frame.lonlat_to_xy(node.lon, node.lat);
        nodes.push(GridNode {
            osm_id,
            graph_index: gi,
            x,
            y,
        });
    }
    Ok(nodes)
}

/// The data must describe this campus: road-grid nodes (lon/lat through the campus frame) and
/// PoIs (metres) inside its area, up to a margin of a quarter of the extent.
fn check_inside_campus(
    campus: Campus,
    frame: &CampusFrame,
    nodes: &[GridNode],
    pois: &[PoiRecord],
    grid_path: &Path,
) -> Result<(), CampusError> {
    let (mx, my) = (frame.max_x(), frame.max_y());
    let margin = 0.25 * mx.max(my);
    let inside = |x: f64, y: f64| {
        (-margin..=mx + margin).contains(&x) && (-margin..=my + margin).contains(&y)
    };
    let wrong = |path: PathBuf, detail: String| CampusError::WrongCampus {
        campus: campus.name(),
        path,
        detail,
    };
    if let Some(g) = nodes.iter().find(|g| !inside(g.x, g.y)) {
        return Err(wrong(
            grid_path.with_file_name("map.graphml"),
            format!(
                "road-grid node {} lies at ({:.0} m, {:.0} m), outside the campus area \
                 {mx:.0} m x {my:.0} m",
                g.osm_id, g.x, g.y
            ),
        ));
    }
    if let Some((i, p)) = pois.iter().enumerate().find(|(_, p)| !inside(p.x, p.y)) {
        return Err(wrong(
            grid_path.with_file_name("human.csv"),
            format!(
                "PoI {i} lies at ({:.0} m, {:.0} m), outside the campus area {mx:.0} m x {my:.0} m",
                p.x, p.y
            ),
        ));
    }
    Ok(())
}

/// The K candidates of every grid node, node-major. A node with fewer than K table entries
/// (tiny grids) pads with masked "stay".
fn candidate_lists(grid: &GridTable, k: usize) -> Vec<Candidate> {
    let n = grid.len();
    let mut candidates = Vec::with_capacity(n * k);
    for src in 0..n {
        let list = grid.candidates(src, k);
        for slot in 0..k {
            let (node, length) = list.get(slot).copied().unwrap_or((src, f64::INFINITY));
            candidates.push(Candidate {
                node: node as u32,
                length,
            });
        }
    }
    candidates
}

/// The grid table's road distances as a dense `[n · n]` matrix, row = source.
fn grid_distances(grid: &GridTable) -> Vec<f64> {
    let n = grid.len();
    let mut dist = Vec::with_capacity(n * n);
    for s in 0..n {
        for d in 0..n {
            dist.push(grid.dist(s, d));
        }
    }
    dist
}

/// The UGVs' start: the grid index of the road node nearest to the area centre.
fn start_node(
    graph: &RoadGraph,
    frame: &CampusFrame,
    grid: &GridTable,
    grid_path: &Path,
) -> Result<usize, CampusError> {
    let osm_id = nearest_node(graph, frame, frame.max_x() / 2.0, frame.max_y() / 2.0);
    grid.index_of(osm_id)
        .ok_or_else(|| CampusError::StartNotInGrid {
            osm_id,
            path: grid_path.to_path_buf(),
        })
}

/// OSM id of the road node nearest (great-circle distance, over **all** graph nodes) to campus
/// point (x, y). This is osmnx `nearest_nodes` on an unprojected graph (docs/environment.md §2.4, §11.13).
/// Ties go to the first node in file order.
pub fn nearest_node(graph: &RoadGraph, frame: &CampusFrame, x: f64, y: f64) -> u64 {
    let (lon, lat) = frame.xy_to_lonlat(x, y);
    let mut best = (f64::INFINITY, graph.nodes[0].osm_id);
    for n in &graph.nodes {
        let d = haversine_m(lon, lat, n.lon, n.lat);
        if d < best.0 {
            best = (d, n.osm_id);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(campus: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../data")
            .join(campus)
    }

    /// Issue 9 item 4: a dataset of the other campus is refused (it used to run with
    /// λ = ψ = κ = 0 and a UGV start 500+ km away).
    #[test]
    fn a_dataset_of_the_other_campus_is_refused() {
        for (campus, dir) in [(Campus::Ncsu, "purdue"), (Campus::Purdue, "ncsu")] {
            let e = CampusData::from_dir(campus, &data(dir), 10).unwrap_err();
            assert!(matches!(e, CampusError::WrongCampus { .. }), "{e:?}");
            let msg = e.to_string();
            assert!(
                msg.contains(&format!("not the {} dataset", campus.name()))
                    && msg.contains(dir)
                    && msg.contains("outside the campus area"),
                "{msg}"
            );
        }
        for c in Campus::ALL {
            CampusData::from_dir(c, &data(c.name()), 10).unwrap();
        }
    }

    /// Issue 9 item 16: a truncated `human.csv` under `--data-dir` is named by its real path
    /// (it used to be reported as `data/purdue/human.csv`).
    #[test]
    fn too_few_pois_name_the_file_read() {
        let dir = std::env::temp_dir().join(format!("agsc-campus-few-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for f in [data::GRAPH_FILE, data::GRID_FILE] {
            std::fs::copy(data("purdue").join(f), dir.join(f)).unwrap();
        }
        let csv = std::fs::read_to_string(data("purdue").join(data::POI_FILE)).unwrap();
        let short: Vec<&str> = csv.lines().take(11).collect();
        std::fs::write(dir.join(data::POI_FILE), short.join("\n") + "\n").unwrap();
        let c = CampusData::from_dir(Campus::Purdue, &dir, 10).unwrap();
        let msg = c.check_pois(100).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(
            msg.contains(&*dir.join(data::POI_FILE).to_string_lossy()),
            "{msg}"
        );
    }
}
