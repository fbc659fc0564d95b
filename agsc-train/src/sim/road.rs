//! Road-following UGV trips for the `paper` profile's speed limit (`Switches::ugv_range_limit`).
//!
//! **Decision** (docs/environment.md "Profiles" leaves it open): with the grid-200 candidate set a 100 m cap on
//! the candidate list would freeze the UGVs almost everywhere, so instead a chosen candidate starts
//! a *trip* along the shortest road path (Dijkstra on the graphml edges, weight `length`, parallel
//! edges → the shortest). Each slot the UGV advances at most `τ_move·v_max^UGV` metres of road;
//! positions between graph nodes are interpolated linearly along the straight segment between the
//! two nodes, by the fraction of the edge's road length. While a trip is under way only action 0
//! ("continue") is valid; on arrival the UGV is at the grid node and chooses again.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::data::RoadGraph;
use agsc_core::frame::CampusFrame;

/// A trip in progress: a polyline of road points with road lengths per segment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trip {
    /// Destination grid index.
    pub dst: usize,
    /// Points (campus x, y) from the start node to the destination node.
    points: Vec<[f64; 2]>,
    /// Road length of segment s (points[s] → points[s+1]).
    seg_len: Vec<f64>,
    /// Current segment.
    seg: usize,
    /// Road metres already driven on the current segment.
    along: f64,
}

impl Trip {
    /// Advances by at most `budget` road metres. Returns the new position, the road metres driven
    /// and whether the destination was reached.
    pub fn advance(&mut self, budget: f64) -> ([f64; 2], f64, bool) {
        let mut left = budget;
        let mut driven = 0.0;
        while self.seg < self.seg_len.len() {
            let rest = self.seg_len[self.seg] - self.along;
            if rest <= left {
                left -= rest;
                driven += rest;
                self.seg += 1;
                self.along = 0.0;
            } else {
                self.along += left;
                driven += left;
                left = 0.0;
                break;
            }
        }
        let _ = left;
        let arrived = self.seg >= self.seg_len.len();
        (self.position(), driven, arrived)
    }

    /// The road polyline (campus x, y) from the start point to the destination node.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    /// Current interpolated position.
    pub fn position(&self) -> [f64; 2] {
        if self.seg >= self.seg_len.len() {
            return *self.points.last().unwrap_or(&[0.0, 0.0]);
        }
        let a = self.points[self.seg];
        let b = self.points[self.seg + 1];
        let len = self.seg_len[self.seg];
        let f = if len > 0.0 { self.along / len } else { 1.0 };
        [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
    }
}

#[derive(Copy, Clone, PartialEq)]
struct Item(f64, usize);
impl Eq for Item {}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// Shortest-path router over the road graph, with reusable scratch.
#[derive(Clone, Debug)]
pub struct Router {
    /// Outgoing adjacency: (to, length), shortest of parallel edges.
    adj: Vec<Vec<(usize, f64)>>,
    xy: Vec<[f64; 2]>,
    dist: Vec<f64>,
    prev: Vec<usize>,
}

impl Router {
    /// Builds the adjacency of `graph` and its node coordinates in `frame`.
    pub fn new(graph: &RoadGraph, frame: &CampusFrame) -> Router {
        let n = graph.nodes.len();
        let mut adj: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
        for e in &graph.edges {
            let list = &mut adj[e.from];
            match list.iter_mut().find(|(to, _)| *to == e.to) {
                Some(entry) => entry.1 = entry.1.min(e.length),
                None => list.push((e.to, e.length)),
            }
        }
        let xy = graph
            .nodes
            .iter()
            .map(|nd| {
                let (x, y) = frame.lonlat_to_xy(nd.lon, nd.lat);
                [x, y]
            })
            .collect();
        Router {
            adj,
            xy,
            dist: vec![f64::INFINITY; n],
            prev: vec![usize::MAX; n],
        }
    }

    /// The trip from graph node `from` to graph node `to` (destination grid index `dst`), or
    /// `None` if unreachable. The start point is `start` (the UGV's current exact position).
    pub fn trip(&mut self, from: usize, to: usize, dst: usize, start: [f64; 2]) -> Option<Trip> {
        self.dist.fill(f64::INFINITY);
        self.prev.fill(usize::MAX);
        self.dist[from] = 0.0;
        let mut heap = BinaryHeap::new();
        heap.push(Item(0.0, from));
        while let Some(Item(d, v)) = heap.pop() {
            if d > self.dist[v] {
                continue;
            }
            if v == to {
                break;
            }
            for &(w, len) in &self.adj[v] {
                let nd = d + len;
                if nd < self.dist[w] {
                    self.dist[w] = nd;
                    self.prev[w] = v;
                    heap.push(Item(nd, w));
                }
            }
        }
        if !self.dist[to].is_finite() {
            return None;
        }
        let mut nodes = vec![to];
        let mut v = to;
        while v != from {
            v = self.prev[v];
            nodes.push(v);
        }
        nodes.reverse();
        let mut points = Vec::with_capacity(nodes.len());
        let mut seg_len = Vec::with_capacity(nodes.len());
        points.push(start);
        for w in nodes.windows(2) {
            seg_len.push(self.dist[w[1]] - self.dist[w[0]]);
            points.push(self.xy[w[1]]);
        }
        Some(Trip {
            dst,
            points,
            seg_len,
            seg: 0,
            along: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn advance_interpolates_and_arrives() {
        let mut t = Trip {
            dst: 7,
            points: vec![[0.0, 0.0], [0.0, 100.0], [50.0, 100.0]],
            seg_len: vec![120.0, 60.0],
            seg: 0,
            along: 0.0,
        };
        let (p, d, arrived) = t.advance(60.0);
        assert_eq!((d, arrived), (60.0, false));
        assert!((p[1] - 50.0).abs() < 1e-12);
        let (p, d, arrived) = t.advance(100.0);
        assert_eq!((d, arrived), (100.0, false));
        // 160 m of road driven: 40 m into the 60 m second segment.
        assert!((p[0] - 50.0 * 40.0 / 60.0).abs() < 1e-12 && p[1] == 100.0);
        let (p, d, arrived) = t.advance(100.0);
        assert_eq!((d, arrived, p), (20.0, true, [50.0, 100.0]));
    }
}
