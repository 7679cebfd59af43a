//! Triangle meshes as obstacles: world-frame triangles in a bounding-box tree, the exact distance
//! from a link's core segment to the nearest triangle, and the inside test of closed meshes.
//!
//! **Open and closed.** A mesh is *closed* when it is watertight and consistently oriented:
//! every edge is shared by exactly two triangles that run along it in opposite directions.
//! A closed mesh bounds a solid on the side its triangle normals point away from (the normal of
//! triangle `(v0, v1, v2)` is `(v1 − v0) × (v2 − v0)`, right-hand rule), like a half-space's
//! outward normal; a link inside it is penetrating. Any other mesh is an *open* surface (a thin
//! shell): only its triangles are obstacles. Which of the two a mesh is, is decided once, on
//! insertion.
//!
//! **Signed distance of a core segment** `σ` to the mesh, `sd(σ)` (the link's clearance is
//! `sd(σ) − r`):
//! - `σ` apart from every triangle, outside (or the mesh open): the exact distance `D` from `σ`
//!   to the nearest triangle, with the closest points;
//! - `σ` apart from every triangle, inside a closed mesh: `−D`, minus the distance from the core
//!   to the surface (the depth of its shallowest point; the deepest point is deeper still);
//! - `σ` touching or crossing a triangle (`D` ≤ [`TOUCH`]): 0, so the clearance is `−r`.
//!
//! The inside test of a closed mesh uses the angle-weighted pseudo-normal at the nearest
//! surface point (Bærentzen and Aanæs): the face normal when that point is inside a triangle,
//! the sum of the two face normals on an edge, the angle-weighted sum around a vertex. It is
//! exact for a closed, oriented mesh and needs only the nearest point the distance search has
//! already found.

use crate::math::{Real, Vec3};
use crate::world::bvh::{BoxTree, OrientedBox, PRUNE_SLACK, morton_order, segment_box_lower_bound};
use crate::world::scene::WorldAabb;

/// Core-to-triangle distance (metres) at or below which a core segment is taken as touching
/// the mesh: its sign is not decided by the side it is on.
pub const TOUCH: Real = 1e-12;

/// Where on a triangle a closest point lies: at vertex `k`, on edge `k` (from vertex `k` to
/// vertex `k + 1 mod 3`) between its ends, or inside the face.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Feature {
    Vertex(u8),
    Edge(u8),
    Face,
}

/// The point of triangle `v` nearest `p`, with the feature it lies on (the Voronoi regions of
/// the triangle, tested in turn; Ericson, *Real-Time Collision Detection*, §5.1.5).
pub(crate) fn closest_on_triangle(p: &Vec3, v: &[Vec3; 3]) -> (Vec3, Feature) {
    let (a, b, c) = (v[0], v[1], v[2]);
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, Feature::Vertex(0));
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (b, Feature::Vertex(1));
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let t = d1 / (d1 - d3);
        return (a + ab * t, Feature::Edge(0));
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (c, Feature::Vertex(2));
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let t = d2 / (d2 - d6);
        return (a + ac * t, Feature::Edge(2));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (b + (c - b) * t, Feature::Edge(1));
    }
    let denom = va + vb + vc;
    if denom.is_nan() || denom == 0.0 {
        // A degenerate (zero-area) triangle whose regions above did not settle: its nearest
        // point is on one of its edges.
        return degenerate_closest(p, v);
    }
    let (v_, w_) = (vb / denom, vc / denom);
    (a + ab * v_ + ac * w_, Feature::Face)
}

/// The nearest point of a zero-area triangle, as the nearest of its three edges.
fn degenerate_closest(p: &Vec3, v: &[Vec3; 3]) -> (Vec3, Feature) {
    let mut best = (Real::INFINITY, v[0], Feature::Vertex(0));
    for k in 0..3 {
        let (s, e) = (v[k], v[(k + 1) % 3]);
        let d = e - s;
        let dd = d.norm_squared();
        let t = if dd > 0.0 {
            ((p - s).dot(&d) / dd).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = s + d * t;
        let dist = (p - q).norm_squared();
        if dist < best.0 {
            best = (dist, q, edge_feature(k, t));
        }
    }
    (best.1, best.2)
}

/// The feature of the point at parameter `t` of edge `k`.
#[inline]
fn edge_feature(k: usize, t: Real) -> Feature {
    if t <= 0.0 {
        Feature::Vertex(k as u8)
    } else if t >= 1.0 {
        Feature::Vertex(((k + 1) % 3) as u8)
    } else {
        Feature::Edge(k as u8)
    }
}

/// The closest points of a segment and a triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SegmentTriangle {
    /// Squared distance, m².
    pub(crate) dist2: Real,
    /// Parameter of the segment's closest point, in [0, 1].
    pub(crate) s: Real,
    /// The triangle's closest point, world frame.
    pub(crate) q: Vec3,
    /// The feature of the triangle `q` lies on.
    pub(crate) feature: Feature,
}

/// The exact closest points of segment `a`–`b` and triangle `v`: zero when the segment
/// crosses the triangle, else the nearest of the two end points against the triangle and the
/// segment against the three edges (two disjoint convex sets are closest either at an end of
/// the segment or between the segment and the triangle's boundary).
pub(crate) fn segment_triangle(a: &Vec3, b: &Vec3, v: &[Vec3; 3]) -> SegmentTriangle {
    let d = b - a;
    let n = (v[1] - v[0]).cross(&(v[2] - v[0]));
    let da = n.dot(&(a - v[0]));
    let db = n.dot(&(b - v[0]));
    if (da <= 0.0 && db >= 0.0) || (da >= 0.0 && db <= 0.0) {
        let denom = da - db;
        if denom != 0.0 {
            let s = da / denom;
            let x = a + d * s;
            // Inside iff x is on the inner side of every edge, measured against n.
            let inside = (0..3).all(|k| {
                let (e0, e1) = (v[k], v[(k + 1) % 3]);
                (e1 - e0).cross(&(x - e0)).dot(&n) >= 0.0
            });
            if inside {
                return SegmentTriangle {
                    dist2: 0.0,
                    s,
                    q: x,
                    feature: Feature::Face,
                };
            }
        }
    }
    let mut best = {
        let (q, feature) = closest_on_triangle(a, v);
        SegmentTriangle {
            dist2: (a - q).norm_squared(),
            s: 0.0,
            q,
            feature,
        }
    };
    let (q, feature) = closest_on_triangle(b, v);
    let d2 = (b - q).norm_squared();
    if d2 < best.dist2 {
        best = SegmentTriangle {
            dist2: d2,
            s: 1.0,
            q,
            feature,
        };
    }
    for k in 0..3 {
        let (e0, e1) = (v[k], v[(k + 1) % 3]);
        let (s, t) = crate::world::clearance::closest_segment_segment(a, b, &e0, &e1);
        let q = e0 + (e1 - e0) * t;
        let d2 = (a + d * s - q).norm_squared();
        if d2 < best.dist2 {
            best = SegmentTriangle {
                dist2: d2,
                s,
                q,
                feature: edge_feature(k, t),
            };
        }
    }
    best
}

/// Triangles up to which a tree node's oriented box is fitted to the vertices themselves.
const SMALL_NODE: usize = 16;

/// The box that contains nothing.
const EMPTY_AABB: WorldAabb = WorldAabb {
    mins: Vec3::new(Real::INFINITY, Real::INFINITY, Real::INFINITY),
    maxs: Vec3::new(Real::NEG_INFINITY, Real::NEG_INFINITY, Real::NEG_INFINITY),
};

/// Pseudo-normals of a closed mesh, indexed like the sorted triangles (unnormalised: only
/// their direction is used, in a sign test).
#[derive(Debug, Clone)]
struct PseudoNormals {
    /// Per sorted triangle: the unit face normal, then the pseudo-normals of edges 0, 1, 2.
    faces: Vec<[Vec3; 4]>,
    /// Per sorted triangle, its vertices' indices into `vertices`.
    corners: Vec<[u32; 3]>,
    /// Per vertex, the angle-weighted sum of the unit normals of the triangles around it.
    vertices: Vec<Vec3>,
}

/// A triangle mesh ready for clearance queries: world-frame triangles stored in the tree's
/// order, the tree, and for a closed mesh its pseudo-normals.
#[derive(Debug, Clone)]
pub(crate) struct MeshTree {
    triangles: Vec<[Vec3; 3]>,
    tree: BoxTree,
    /// Per tree node, the box along the node's mean normal that the search prunes with.
    oriented: Vec<OrientedBox>,
    pseudo: Option<PseudoNormals>,
}

/// The nearest triangle of a mesh to a core segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MeshHit {
    /// Signed distance of the core segment, metres (see the module documentation).
    pub(crate) distance: Real,
    /// Unit direction, world frame, in which moving the core increases `distance`; zero when
    /// the core touches the surface.
    pub(crate) normal: Vec3,
    /// Parameter of the core's closest point, in [0, 1].
    pub(crate) t: Real,
}

impl MeshTree {
    /// The mesh of world-frame `vertices` and `indices` (validated by the caller: every index
    /// in range, at least one triangle).
    pub(crate) fn new(vertices: &[Vec3], indices: &[[u32; 3]]) -> Self {
        let tri = |i: usize| indices[i].map(|k| vertices[k as usize]);
        let tri_box = |[a, b, c]: [Vec3; 3]| WorldAabb {
            mins: a.inf(&b).inf(&c),
            maxs: a.sup(&b).sup(&c),
        };
        let order = morton_order(indices.len(), |i| {
            let b = tri_box(tri(i));
            (b.mins + b.maxs) * 0.5
        });
        let triangles: Vec<[Vec3; 3]> = order.iter().map(|&i| tri(i as usize)).collect();
        let tree = BoxTree::over_sorted(triangles.len(), |k| tri_box(triangles[k]));
        // Bottom up, per node: the sum of its triangles' area normals, its world box, its
        // sorted range, and the box it prunes with. That box lies along the normal sum, around
        // the node's vertices for small nodes and around its children's corners above (linear
        // in the node count, but looser with every level); whichever of it and the world box
        // is the smaller is kept, so that the looseness does not compound up the tree.
        let vertex_box = |ts: &[[Vec3; 3]]| {
            ts.iter().flatten().fold(EMPTY_AABB, |b, p| WorldAabb {
                mins: b.mins.inf(p),
                maxs: b.maxs.sup(p),
            })
        };
        let smaller = |o: OrientedBox, b: &WorldAabb| {
            let w = OrientedBox::from_aabb(b);
            if o.volume() < w.volume() { o } else { w }
        };
        let oriented = tree
            .fold(
                |range| {
                    let ts = &triangles[range.clone()];
                    let n = ts
                        .iter()
                        .map(|t| (t[1] - t[0]).cross(&(t[2] - t[0])))
                        .fold(Vec3::zeros(), |s, n| s + n);
                    let b = vertex_box(ts);
                    let o = OrientedBox::around(&n, ts.iter().flatten().copied());
                    (n, b, range.start, range.end, smaller(o, &b))
                },
                |&(nl, bl, start, _, l), &(nr, br, _, end, r)| {
                    let n = nl + nr;
                    let b = WorldAabb {
                        mins: bl.mins.inf(&br.mins),
                        maxs: bl.maxs.sup(&br.maxs),
                    };
                    let o = if end - start <= SMALL_NODE {
                        OrientedBox::around(&n, triangles[start..end].iter().flatten().copied())
                    } else {
                        OrientedBox::around(&n, l.corners().chain(r.corners()))
                    };
                    (n, b, start, end, smaller(o, &b))
                },
            )
            .into_iter()
            .map(|(.., o)| o)
            .collect();
        let pseudo = closed_pseudo_normals(vertices, indices, &order);
        MeshTree {
            triangles,
            tree,
            oriented,
            pseudo,
        }
    }

    /// Whether the mesh is closed (watertight and consistently oriented), so that its inside
    /// is solid.
    pub(crate) fn is_closed(&self) -> bool {
        self.pseudo.is_some()
    }

    /// The world box around every triangle, metres.
    pub(crate) fn aabb(&self) -> WorldAabb {
        self.tree.root()
    }

    /// The distance (metres, unsigned) from core segment `a`–`b` to sorted triangle `k`, or
    /// `None` when `k` is out of range: an upper bound on the distance to the mesh, and so on
    /// its signed distance, whichever side the core is on.
    pub(crate) fn distance_to(&self, a: &Vec3, b: &Vec3, k: u32) -> Option<Real> {
        let tri = self.triangles.get(k as usize)?;
        Some(segment_triangle(a, b, tri).dist2.sqrt())
    }

    /// The signed distance from core segment `a`–`b` to the mesh when it is ≤ `max`
    /// (metres; may be infinite), else `None`.
    ///
    /// For a closed mesh whose box the segment's box meets, the search is unbounded (a core
    /// deep inside may be far from every triangle); elsewhere it prunes at `max`.
    ///
    /// `hint` names a sorted triangle (any value; out of range means none) whose distance
    /// starts the search as its best so far, so that a query near the previous one prunes most
    /// of the tree from the root; it is only a starting bound, the answer is the same for any
    /// hint. On return it names the nearest triangle when one was found.
    pub(crate) fn signed_distance(
        &self,
        a: &Vec3,
        b: &Vec3,
        max: Real,
        hint: &mut u32,
    ) -> Option<MeshHit> {
        let seg_box = WorldAabb {
            mins: a.inf(b),
            maxs: a.sup(b),
        };
        let may_be_inside = self.pseudo.is_some() && seg_box.distance(&self.tree.root()) == 0.0;
        let limit = if may_be_inside { Real::INFINITY } else { max };
        // The best squared distance so far and its triangle; the tree works in distances.
        let mut found: Option<(usize, SegmentTriangle)> = None;
        let mut best2 = limit * limit;
        if let Some(tri) = self.triangles.get(*hint as usize) {
            let st = segment_triangle(a, b, tri);
            if st.dist2 <= best2 {
                best2 = st.dist2;
                found = Some((*hint as usize, st));
            }
        }
        let start = if found.is_some() { best2.sqrt() } else { limit };
        self.tree.nearest(
            start,
            |i| self.oriented[i].lower_bound(a, b),
            |range, best| {
                let mut improved = false;
                // The prefilters below prune only beyond the best so far plus the search's
                // slack, as the tree does: their bounds are rounded too.
                let mut reach2 = (best2.sqrt() + PRUNE_SLACK).powi(2);
                for k in range {
                    let tri = &self.triangles[k];
                    // Cheap bounds first: the distance to the triangle's plane when the
                    // segment is wholly on one side (tight beneath the segment), then the
                    // triangle's own box (tight beside it).
                    let n = (tri[1] - tri[0]).cross(&(tri[2] - tri[0]));
                    let (da, db) = (n.dot(&(a - tri[0])), n.dot(&(b - tri[0])));
                    if da * db > 0.0 && da.abs().min(db.abs()).powi(2) > reach2 * n.norm_squared() {
                        continue;
                    }
                    let tri_box = WorldAabb {
                        mins: tri[0].inf(&tri[1]).inf(&tri[2]),
                        maxs: tri[0].sup(&tri[1]).sup(&tri[2]),
                    };
                    let bound = segment_box_lower_bound(a, b, &seg_box, &tri_box);
                    if bound * bound > reach2 {
                        continue;
                    }
                    let st = segment_triangle(a, b, tri);
                    if st.dist2 < best2 || (found.is_none() && st.dist2 <= best2) {
                        best2 = st.dist2;
                        reach2 = (best2.sqrt() + PRUNE_SLACK).powi(2);
                        found = Some((k, st));
                        improved = true;
                    }
                }
                if improved { best2.sqrt() } else { best }
            },
        );
        let (k, st) = found?;
        *hint = k as u32;
        let dist = st.dist2.sqrt();
        let p = a + (b - a) * st.s;
        if dist <= TOUCH {
            return Some(MeshHit {
                distance: 0.0,
                normal: Vec3::zeros(),
                t: st.s,
            });
        }
        let away = (p - st.q) / dist;
        let inside = self
            .pseudo
            .as_ref()
            .is_some_and(|pn| pn.normal_at(k, st.feature).dot(&away) <= 0.0);
        let hit = if inside {
            MeshHit {
                distance: -dist,
                normal: -away,
                t: st.s,
            }
        } else {
            MeshHit {
                distance: dist,
                normal: away,
                t: st.s,
            }
        };
        (hit.distance <= max).then_some(hit)
    }
}

impl PseudoNormals {
    /// The pseudo-normal at `feature` of sorted triangle `k`.
    #[inline]
    fn normal_at(&self, k: usize, feature: Feature) -> Vec3 {
        match feature {
            Feature::Face => self.faces[k][0],
            Feature::Edge(e) => self.faces[k][1 + e as usize],
            Feature::Vertex(v) => self.vertices[self.corners[k][v as usize] as usize],
        }
    }
}

/// The pseudo-normals of the mesh when it is closed (every undirected edge used by exactly
/// two triangles, in opposite directions), in the sorted order `order`; `None` when it is not.
fn closed_pseudo_normals(
    vertices: &[Vec3],
    indices: &[[u32; 3]],
    order: &[u32],
) -> Option<PseudoNormals> {
    // Directed edges as (low, high, reversed, triangle, edge): sorting brings the two uses of
    // an undirected edge together.
    let mut edges: Vec<(u64, u32)> = Vec::with_capacity(indices.len() * 3);
    for (t, tri) in indices.iter().enumerate() {
        for e in 0..3 {
            let (i, j) = (tri[e], tri[(e + 1) % 3]);
            if i == j {
                return None;
            }
            let key = (u64::from(i.min(j)) << 32) | u64::from(i.max(j));
            // Low bit of the payload: whether the edge runs high → low.
            edges.push((key, ((t as u32) << 2 | e as u32) << 1 | u32::from(i > j)));
        }
    }
    edges.sort_unstable();
    let unit_normal = |tri: &[u32; 3]| {
        let [a, b, c] = tri.map(|k| vertices[k as usize]);
        let n = (b - a).cross(&(c - a));
        let len = n.norm();
        if len > 0.0 { n / len } else { Vec3::zeros() }
    };
    // Per original triangle: the other triangle across each edge.
    let mut across = vec![[0u32; 3]; indices.len()];
    let mut k = 0;
    while k < edges.len() {
        let (key, first) = edges[k];
        if k + 1 >= edges.len() || edges[k + 1].0 != key {
            return None;
        }
        let (_, second) = edges[k + 1];
        if k + 2 < edges.len() && edges[k + 2].0 == key {
            return None;
        }
        if (first & 1) == (second & 1) {
            return None;
        }
        let (t1, e1) = ((first >> 3) as usize, ((first >> 1) & 3) as usize);
        let (t2, e2) = ((second >> 3) as usize, ((second >> 1) & 3) as usize);
        across[t1][e1] = t2 as u32;
        across[t2][e2] = t1 as u32;
        k += 2;
    }
    let normals: Vec<Vec3> = indices.iter().map(unit_normal).collect();
    let mut vertex_normals = vec![Vec3::zeros(); vertices.len()];
    for (t, tri) in indices.iter().enumerate() {
        for c in 0..3 {
            let p = vertices[tri[c] as usize];
            let u = vertices[tri[(c + 1) % 3] as usize] - p;
            let w = vertices[tri[(c + 2) % 3] as usize] - p;
            let (lu, lw) = (u.norm(), w.norm());
            if lu > 0.0 && lw > 0.0 {
                let angle = (u.dot(&w) / (lu * lw)).clamp(-1.0, 1.0).acos();
                vertex_normals[tri[c] as usize] += normals[t] * angle;
            }
        }
    }
    let faces = order
        .iter()
        .map(|&t| {
            let t = t as usize;
            let n = normals[t];
            let a = across[t];
            [
                n,
                n + normals[a[0] as usize],
                n + normals[a[1] as usize],
                n + normals[a[2] as usize],
            ]
        })
        .collect();
    let corners = order.iter().map(|&t| indices[t as usize]).collect();
    Some(PseudoNormals {
        faces,
        corners,
        vertices: vertex_normals,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator.
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> Real {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as Real / (1u64 << 53) as Real
        }
        fn vec(&mut self, s: Real) -> Vec3 {
            Vec3::new(
                (2.0 * self.next() - 1.0) * s,
                (2.0 * self.next() - 1.0) * s,
                (2.0 * self.next() - 1.0) * s,
            )
        }
    }

    /// The distance from `p` to triangle `v` by minimising over a fine barycentric grid and
    /// then the edges: an independent, approximate check of the Voronoi-region code.
    fn grid_distance(p: &Vec3, v: &[Vec3; 3]) -> Real {
        let n = 200;
        let mut best = Real::INFINITY;
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (u, w) = (i as Real / n as Real, j as Real / n as Real);
                let q = v[0] + (v[1] - v[0]) * u + (v[2] - v[0]) * w;
                best = best.min((p - q).norm());
            }
        }
        best
    }

    #[test]
    fn closest_on_triangle_is_on_the_triangle_and_no_farther_than_a_grid() {
        let mut rng = Lcg(1);
        for _ in 0..200 {
            let v = [rng.vec(1.0), rng.vec(1.0), rng.vec(1.0)];
            let p = rng.vec(1.5);
            let (q, feature) = closest_on_triangle(&p, &v);
            let d = (p - q).norm();
            let grid = grid_distance(&p, &v);
            assert!(d <= grid + 1e-12, "{d} > grid {grid}");
            // The grid's spacing bounds how far above the truth it can be.
            let edge = (0..3)
                .map(|k| (v[(k + 1) % 3] - v[k]).norm())
                .fold(0.0, Real::max);
            assert!(grid - d <= edge / 200.0 + 1e-12);
            match feature {
                Feature::Vertex(k) => assert_eq!(q, v[k as usize]),
                Feature::Edge(k) => {
                    let (s, e) = (v[k as usize], v[(k as usize + 1) % 3]);
                    assert!((q - s).cross(&(e - s)).norm() < 1e-12);
                }
                Feature::Face => {
                    // p − q is along the normal.
                    let n = (v[1] - v[0]).cross(&(v[2] - v[0])).normalize();
                    assert!((p - q).cross(&n).norm() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn a_cube_is_closed_and_its_inside_is_negative() {
        let corners: Vec<Vec3> = (0..8)
            .map(|k| {
                Vec3::new(
                    (k & 1) as Real * 2.0 - 1.0,
                    ((k >> 1) & 1) as Real * 2.0 - 1.0,
                    ((k >> 2) & 1) as Real * 2.0 - 1.0,
                )
            })
            .collect();
        // Faces wound counter-clockwise seen from outside.
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let tris: Vec<[u32; 3]> = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        let mesh = MeshTree::new(&corners, &tris);
        assert!(mesh.is_closed());
        let hit = |a: Vec3, b: Vec3| {
            mesh.signed_distance(&a, &b, Real::INFINITY, &mut u32::MAX.clone())
                .unwrap()
        };
        // Wholly inside: minus the distance to the nearest face.
        let h = hit(Vec3::new(-0.2, 0.1, 0.3), Vec3::new(0.4, 0.1, 0.3));
        assert!((h.distance + 0.6).abs() < 1e-12, "{h:?}");
        assert!((h.normal - Vec3::x()).norm() < 1e-12);
        // Outside beside a face, an edge and a corner.
        let h = hit(Vec3::new(1.5, 0.0, -0.2), Vec3::new(1.5, 0.0, 0.2));
        assert!((h.distance - 0.5).abs() < 1e-12);
        let h = hit(Vec3::new(1.3, 1.4, -0.2), Vec3::new(1.3, 1.4, 0.2));
        assert!((h.distance - 0.5).abs() < 1e-12);
        let h = hit(Vec3::new(2.0, 2.0, 2.0), Vec3::new(4.0, 4.0, 4.0));
        assert!((h.distance - (3.0 as Real).sqrt()).abs() < 1e-12);
        // Crossing a face: touching.
        let h = hit(Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 3.0));
        assert_eq!(h.distance, 0.0);
        // The same triangles with one flipped are not closed: an open surface.
        let mut open = tris.clone();
        open[0].swap(1, 2);
        let mesh = MeshTree::new(&corners, &open);
        assert!(!mesh.is_closed());
        let h = mesh
            .signed_distance(
                &Vec3::new(-0.2, 0.1, 0.3),
                &Vec3::new(0.4, 0.1, 0.3),
                Real::INFINITY,
                &mut 0,
            )
            .unwrap();
        assert!((h.distance - 0.6).abs() < 1e-12);
        // With a bound below the distance, nothing.
        assert!(
            mesh.signed_distance(
                &Vec3::new(3.0, 0.0, 0.0),
                &Vec3::new(4.0, 0.0, 0.0),
                1.5,
                &mut 3
            )
            .is_none()
        );
    }
}
