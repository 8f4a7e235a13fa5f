//! Obstacle-aware travel distances for ground robots.
//!
//! Shortest paths around polygonal obstacles bend only at convex obstacle vertices, so the map
//! keeps a visibility graph over those vertices (pushed outward by a small margin so that paths
//! graze rather than touch the obstacles) with all-pairs shortest distances. The distance from
//! `p` to `q` is the straight segment when it crosses no obstacle edge, otherwise the best path
//! `p → u ⇝ w → q` through graph nodes visible from `p` and `q`.

use serde::Serialize;

/// Distance used for "unreachable" inside the visibility graph.
pub const FAR: f32 = 1.0e9;
/// Most visibility-graph nodes a map may hold (fixed-size buffers on both backends).
pub const MAX_NODES: usize = 64;

/// Obstacle edges plus the visibility graph with all-pairs shortest distances.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ObstacleMap {
    /// Obstacle edges as `[x0, y0, x1, y1]`.
    pub edges: Vec<[f32; 4]>,
    /// Graph nodes: convex obstacle vertices pushed outward by the margin.
    pub nodes: Vec<[f32; 2]>,
    /// Row-major `nodes × nodes` shortest distances through the graph (`FAR` if unreachable).
    pub dist: Vec<f32>,
    /// Per polygon, the bounding box `[min x, min y, max x, max y]` of its edges and the range
    /// of its edges in `edges`: a segment clear of the box crosses none of them.
    #[serde(skip)]
    boxes: Vec<([f32; 4], std::ops::Range<usize>)>,
    /// The bounding box of each edge, like `edges`.
    #[serde(skip)]
    edge_boxes: Vec<[f32; 4]>,
}

fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn cross(a: [f32; 2], b: [f32; 2]) -> f32 {
    a[0] * b[1] - a[1] * b[0]
}

fn norm(a: [f32; 2]) -> f32 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

/// Euclidean distance.
pub fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    norm(sub(a, b))
}

/// Whether segments `ab` and `cd` cross properly (touching does not count). Segments whose
/// bounding boxes do not overlap are rejected before any orientation test (the shader does
/// the same, so both backends agree even where rounding would blur the orientations).
pub fn segments_cross(a: [f32; 2], b: [f32; 2], c: [f32; 2], d: [f32; 2]) -> bool {
    !boxes_apart(bounds(a, b), bounds(c, d)) && orientations_cross(a, b, c, d)
}

/// The bounding box `[min x, min y, max x, max y]` of segment `ab`.
fn bounds(a: [f32; 2], b: [f32; 2]) -> [f32; 4] {
    [
        a[0].min(b[0]),
        a[1].min(b[1]),
        a[0].max(b[0]),
        a[1].max(b[1]),
    ]
}

/// Whether two bounding boxes are apart on some axis.
fn boxes_apart(u: [f32; 4], w: [f32; 4]) -> bool {
    u[2] < w[0] || w[2] < u[0] || u[3] < w[1] || w[3] < u[1]
}

/// Whether `c` and `d` lie strictly on opposite sides of line `ab`, and `a` and `b` of `cd`.
fn orientations_cross(a: [f32; 2], b: [f32; 2], c: [f32; 2], d: [f32; 2]) -> bool {
    let d1 = cross(sub(b, a), sub(c, a));
    let d2 = cross(sub(b, a), sub(d, a));
    let d3 = cross(sub(d, c), sub(a, c));
    let d4 = cross(sub(d, c), sub(b, c));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

impl ObstacleMap {
    /// Builds the map from simple polygons (any orientation); `margin` pushes graph nodes
    /// outward from their vertex, in metres.
    pub fn new(polygons: &[Vec<[f32; 2]>], margin: f32) -> ObstacleMap {
        let mut edges = Vec::new();
        let mut nodes = Vec::new();
        let mut boxes = Vec::new();
        for poly in polygons.iter().filter(|p| p.len() >= 3) {
            let n = poly.len();
            let first_edge = edges.len();
            let mut bbox = [
                f32::INFINITY,
                f32::INFINITY,
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
            ];
            for v in poly {
                bbox = [
                    bbox[0].min(v[0]),
                    bbox[1].min(v[1]),
                    bbox[2].max(v[0]),
                    bbox[3].max(v[1]),
                ];
            }
            boxes.push((bbox, first_edge..first_edge + n));
            let area: f32 = (0..n).map(|i| cross(poly[i], poly[(i + 1) % n])).sum();
            for i in 0..n {
                let (prev, v, next) = (poly[(i + n - 1) % n], poly[i], poly[(i + 1) % n]);
                edges.push([v[0], v[1], next[0], next[1]]);
                // Only convex vertices can be bends of a shortest path.
                if cross(sub(v, prev), sub(next, v)) * area <= 0.0 {
                    continue;
                }
                let (a, b) = (sub(prev, v), sub(next, v));
                let (la, lb) = (norm(a).max(1e-12), norm(b).max(1e-12));
                let bis = [-(a[0] / la + b[0] / lb), -(a[1] / la + b[1] / lb)];
                let lbis = norm(bis).max(1e-12);
                nodes.push([v[0] + margin * bis[0] / lbis, v[1] + margin * bis[1] / lbis]);
            }
        }
        let edge_boxes = edges
            .iter()
            .map(|e| bounds([e[0], e[1]], [e[2], e[3]]))
            .collect();
        let mut map = ObstacleMap {
            edges,
            nodes,
            dist: Vec::new(),
            boxes,
            edge_boxes,
        };
        map.dist = map.all_pairs();
        map
    }

    /// Whether the straight segment `ab` crosses no obstacle edge.
    ///
    /// Polygons whose box the segment's box misses are skipped whole: [`segments_cross`]
    /// would reject each of their edges on its own box anyway, so the answer is the same.
    pub fn visible(&self, a: [f32; 2], b: [f32; 2]) -> bool {
        if self.boxes.is_empty() {
            return !self
                .edges
                .iter()
                .any(|e| segments_cross(a, b, [e[0], e[1]], [e[2], e[3]]));
        }
        let ab = bounds(a, b);
        !self.boxes.iter().any(|(bbox, range)| {
            !boxes_apart(ab, *bbox)
                && range.clone().any(|i| {
                    let e = &self.edges[i];
                    !boxes_apart(ab, self.edge_boxes[i])
                        && orientations_cross(a, b, [e[0], e[1]], [e[2], e[3]])
                })
        })
    }

    /// The polygons' bounding boxes `[min x, min y, max x, max y]` with the range of their
    /// edges in [`ObstacleMap::edges`], as [`ObstacleMap::visible`] skips them. A map built
    /// without polygons (edges set by hand) has one box around every edge, which skips nothing.
    pub fn polygon_boxes(&self) -> Vec<([f32; 4], std::ops::Range<usize>)> {
        if self.boxes.is_empty() && !self.edges.is_empty() {
            let all = [
                f32::NEG_INFINITY,
                f32::NEG_INFINITY,
                f32::INFINITY,
                f32::INFINITY,
            ];
            return vec![(all, 0..self.edges.len())];
        }
        self.boxes.clone()
    }

    fn all_pairs(&self) -> Vec<f32> {
        let v = self.nodes.len();
        let mut d = vec![FAR; v * v];
        for i in 0..v {
            d[i * v + i] = 0.0;
            for j in (i + 1)..v {
                if self.visible(self.nodes[i], self.nodes[j]) {
                    let l = distance(self.nodes[i], self.nodes[j]);
                    d[i * v + j] = l;
                    d[j * v + i] = l;
                }
            }
        }
        for k in 0..v {
            for i in 0..v {
                for j in 0..v {
                    let via = d[i * v + k] + d[k * v + j];
                    if via < d[i * v + j] {
                        d[i * v + j] = via;
                    }
                }
            }
        }
        d
    }

    /// Precomputes, for a fixed start `p`, the shortest distance from `p` to every graph node.
    pub fn from_source(&self, p: [f32; 2]) -> SourceDistances {
        let v = self.nodes.len();
        let mut to_node = [FAR; MAX_NODES];
        for (u, &node) in self.nodes.iter().enumerate().take(MAX_NODES) {
            if self.visible(p, node) {
                let first = distance(p, node);
                let row = &self.dist[u * v..u * v + v.min(MAX_NODES)];
                for (best, via) in to_node.iter_mut().zip(row) {
                    *best = best.min(first + via);
                }
            }
        }
        SourceDistances { source: p, to_node }
    }

    /// Ground travel distance from the source of `from` to `q`.
    ///
    /// When `q` sees no graph node (it lies inside an obstacle), the last leg is taken straight:
    /// the robot gets as close as the obstacle lets it, which keeps the distance finite.
    pub fn distance_from(&self, from: &SourceDistances, q: [f32; 2]) -> f32 {
        if self.edges.is_empty() || self.visible(from.source, q) {
            return distance(from.source, q);
        }
        self.around(from.source, &from.to_node, q)
    }

    /// Ground travel distances from `p`, computed lazily: [`PathsFrom::distance`] gives what
    /// `distance_from(&from_source(p), q)` gives, but builds the node distances only at the
    /// first query the straight segment does not answer.
    pub fn paths_from(&self, p: [f32; 2]) -> PathsFrom<'_> {
        PathsFrom {
            map: self,
            source: p,
            to_node: std::cell::OnceCell::new(),
            last: std::cell::Cell::new(None),
        }
    }

    /// The best path from `source` to `q` through graph nodes (`to_node`: distances from
    /// `source` to each node), when the straight segment is blocked: the smallest
    /// `to_node[w] + |w q|` over nodes `w` that see `q`, else over all nodes.
    fn around(&self, source: [f32; 2], to_node: &[f32; MAX_NODES], q: [f32; 2]) -> f32 {
        let mut best = FAR;
        let mut fallback = FAR;
        for (w, &node) in self.nodes.iter().enumerate().take(MAX_NODES) {
            let total = to_node[w] + distance(node, q);
            if total < fallback {
                fallback = total;
            }
            if total < best && self.visible(node, q) {
                best = total;
            }
        }
        if best < FAR {
            best
        } else if fallback < FAR {
            fallback
        } else {
            distance(source, q)
        }
    }

    /// Whether `around(source, to_node, q) <= reach`, testing the visibility of as few nodes
    /// as it can: only nodes whose path is short enough, and the others only when none of
    /// those sees `q`.
    fn around_within(
        &self,
        source: [f32; 2],
        to_node: &[f32; MAX_NODES],
        q: [f32; 2],
        reach: f32,
    ) -> bool {
        let count = self.nodes.len().min(MAX_NODES);
        let mut total = [FAR; MAX_NODES];
        let (mut short, mut finite) = (0usize, false);
        for (w, &node) in self.nodes.iter().enumerate().take(count) {
            total[w] = to_node[w] + distance(node, q);
            finite |= total[w] < FAR;
            short += usize::from(total[w] < FAR && total[w] <= reach);
        }
        if !finite {
            return distance(source, q) <= reach;
        }
        if short == 0 {
            return false; // every path through a node is longer than reach
        }
        let sees = |w: usize| self.visible(self.nodes[w], q);
        if (0..count).any(|w| total[w] < FAR && total[w] <= reach && sees(w)) {
            return true;
        }
        // No short path's last leg is clear: the distance is the best clear one (too long),
        // or, when no node sees `q` at all, the shortest through any node (short enough).
        !(0..count).any(|w| total[w] < FAR && total[w] > reach && sees(w))
    }
}

/// Ground travel distances from one start point, with the node distances built on first need
/// (see [`ObstacleMap::paths_from`]).
#[derive(Debug, Clone)]
pub struct PathsFrom<'a> {
    map: &'a ObstacleMap,
    source: [f32; 2],
    to_node: std::cell::OnceCell<[f32; MAX_NODES]>,
    /// The last point [`PathsFrom::within`] was asked about, with its distance once a second
    /// query for the same point (a target at rest) made it worth finding.
    last: std::cell::Cell<Option<([f32; 2], Option<f32>)>>,
}

impl PathsFrom<'_> {
    /// The distances from the start point to every node, built on the first call.
    fn node_distances(&self) -> &[f32; MAX_NODES] {
        self.to_node
            .get_or_init(|| self.map.from_source(self.source).to_node)
    }

    /// Ground travel distance from the start point to `q`.
    pub fn distance(&self, q: [f32; 2]) -> f32 {
        let map = self.map;
        if map.edges.is_empty() || map.visible(self.source, q) {
            return distance(self.source, q);
        }
        map.around(self.source, self.node_distances(), q)
    }

    /// Whether [`PathsFrom::distance`] to `q` is at most `reach` (the same answer, often
    /// without finding the distance itself).
    pub fn within(&self, q: [f32; 2], reach: f32) -> bool {
        if let Some((seen, known)) = self.last.get()
            && seen == q
        {
            let d = known.unwrap_or_else(|| self.distance(q));
            self.last.set(Some((q, Some(d))));
            return d <= reach;
        }
        self.last.set(Some((q, None)));
        let map = self.map;
        if map.edges.is_empty() || map.visible(self.source, q) {
            return distance(self.source, q) <= reach;
        }
        map.around_within(self.source, self.node_distances(), q, reach)
    }
}

/// Distances from one start point to every node of an [`ObstacleMap`].
#[derive(Debug, Clone, PartialEq)]
pub struct SourceDistances {
    /// The start point.
    pub source: [f32; 2],
    /// Shortest distance from the start to each node (entries past the node count are `FAR`).
    pub to_node: [f32; MAX_NODES],
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(cx: f32, cy: f32, h: f32) -> Vec<[f32; 2]> {
        vec![
            [cx - h, cy - h],
            [cx + h, cy - h],
            [cx + h, cy + h],
            [cx - h, cy + h],
        ]
    }

    #[test]
    fn straight_when_nothing_blocks() {
        let map = ObstacleMap::new(&[square(50.0, 50.0, 10.0)], 0.5);
        let src = map.from_source([0.0, 0.0]);
        assert!((map.distance_from(&src, [100.0, 0.0]) - 100.0).abs() < 1e-3);
    }

    #[test]
    fn goes_around_a_square_never_through() {
        let map = ObstacleMap::new(&[square(50.0, 0.0, 10.0)], 0.5);
        let src = map.from_source([0.0, 0.0]);
        let d = map.distance_from(&src, [100.0, 0.0]);
        // Through the square would be 100; around it via two corners pushed out diagonally by
        // the margin (c = 0.5/√2) it is 2·sqrt((40 − c)² + (10 + c)²) + 20 + 2c ≈ 102.66.
        let c = 0.5 / 2f32.sqrt();
        let around =
            2.0 * ((40.0 - c) * (40.0 - c) + (10.0 + c) * (10.0 + c)).sqrt() + 20.0 + 2.0 * c;
        assert!(d > 100.5, "went through the obstacle: {d}");
        assert!((d - around).abs() < 0.05, "expected {around}, got {d}");
    }

    /// The distance with every node's visibility tested, from eager source distances.
    fn around_every_node(map: &ObstacleMap, src: &SourceDistances, q: [f32; 2]) -> f32 {
        if map.visible(src.source, q) {
            return distance(src.source, q);
        }
        let (mut best, mut fallback) = (FAR, FAR);
        for (w, &node) in map.nodes.iter().enumerate() {
            let total = src.to_node[w] + distance(node, q);
            fallback = fallback.min(total);
            if total < best && map.visible(node, q) {
                best = total;
            }
        }
        if best < FAR {
            best
        } else if fallback < FAR {
            fallback
        } else {
            distance(src.source, q)
        }
    }

    #[test]
    fn lazy_distances_and_reach_tests_equal_testing_every_node() {
        let mut blocked = 0;
        for seed in 0..20 {
            let map = crate::testgen::cluttered_map(seed);
            let mut r = crate::testgen::Rng::new(seed + 100);
            for _ in 0..40 {
                let p = [r.range(0.0, 200.0), r.range(0.0, 200.0)];
                let eager = map.from_source(p);
                let lazy = map.paths_from(p);
                for _ in 0..10 {
                    let q = [r.range(0.0, 200.0), r.range(0.0, 200.0)];
                    let want = around_every_node(&map, &eager, q);
                    assert_eq!(map.distance_from(&eager, q).to_bits(), want.to_bits());
                    assert_eq!(lazy.distance(q).to_bits(), want.to_bits(), "{p:?} → {q:?}");
                    // Reaches just below, at and above the distance, and far off.
                    // Asked again and again about one point, as for a target at rest.
                    for reach in [want * 0.5, want * 0.999, want, want * 1.001, want * 2.0] {
                        assert_eq!(lazy.within(q, reach), want <= reach, "{p:?} → {q:?}");
                    }
                    blocked += usize::from(!map.visible(p, q));
                }
            }
        }
        assert!(blocked > 500, "too few blocked segments to test: {blocked}");
    }

    #[test]
    fn skipping_polygons_by_their_box_changes_no_visibility() {
        let mut blocked = 0;
        for seed in 0..20 {
            let map = crate::testgen::cluttered_map(seed);
            let mut r = crate::testgen::Rng::new(seed + 7);
            for _ in 0..500 {
                let a = [r.range(0.0, 200.0), r.range(0.0, 200.0)];
                let b = [r.range(0.0, 200.0), r.range(0.0, 200.0)];
                let every_edge = !map
                    .edges
                    .iter()
                    .any(|e| segments_cross(a, b, [e[0], e[1]], [e[2], e[3]]));
                assert_eq!(map.visible(a, b), every_edge, "{a:?} → {b:?}");
                blocked += usize::from(!every_edge);
            }
        }
        assert!(blocked > 1000, "too few blocked segments: {blocked}");
    }

    #[test]
    fn concave_vertices_are_not_nodes() {
        // An L-shape has one reflex vertex.
        let l = vec![
            [0.0, 0.0],
            [20.0, 0.0],
            [20.0, 10.0],
            [10.0, 10.0],
            [10.0, 20.0],
            [0.0, 20.0],
        ];
        let map = ObstacleMap::new(&[l], 0.5);
        assert_eq!(map.nodes.len(), 5);
        assert_eq!(map.edges.len(), 6);
    }
}
