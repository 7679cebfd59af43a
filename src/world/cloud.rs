//! Point clouds as obstacles: sensor points, each the centre of a ball of one radius, in a
//! bounding-box tree (a Morton-ordered implicit binary tree) so that the nearest point to a link costs logarithmically many distance
//! evaluations, and a cloud of 10⁵ points is built in a few milliseconds (a Morton sort and two
//! linear passes), fast enough to replace one at sensor rate.
//!
//! The clearance of a core segment `σ` and radius `r` to the cloud is
//! `min_i ‖p*_i − c_i‖ − ρ − r` (the union of balls of radius `ρ` about the points `c_i`), exact,
//! with `p*_i` the point of `σ` nearest `c_i`.

use crate::math::{Real, Vec3};
use crate::world::bvh::{BoxTree, morton_order, segment_box_lower_bound};
use crate::world::scene::WorldAabb;

/// A point cloud ready for clearance queries: world-frame points in the tree's order.
#[derive(Debug, Clone)]
pub(crate) struct CloudTree {
    points: Vec<Vec3>,
    tree: BoxTree,
    radius: Real,
}

/// The nearest ball of a cloud to a core segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CloudHit {
    /// Distance from the core segment to the nearest point, minus the balls' radius, metres.
    pub(crate) distance: Real,
    /// The nearest point (a ball centre), world frame.
    pub(crate) centre: Vec3,
    /// Parameter of the core's closest point, in [0, 1].
    pub(crate) t: Real,
}

impl CloudTree {
    /// The cloud of world-frame `points` (at least one, finite) with ball radius `radius`
    /// (metres, > 0).
    pub(crate) fn new(points: &[Vec3], radius: Real) -> Self {
        let order = morton_order(points.len(), |i| points[i]);
        let points: Vec<Vec3> = order.iter().map(|&i| points[i as usize]).collect();
        // The points in the curve's order, so that the leaf boxes are read in sequence.
        let tree = BoxTree::over_sorted(points.len(), |k| WorldAabb {
            mins: points[k],
            maxs: points[k],
        });
        CloudTree {
            points,
            tree,
            radius,
        }
    }

    /// The world box around every ball, metres.
    pub(crate) fn aabb(&self) -> WorldAabb {
        let r = self.tree.root();
        WorldAabb {
            mins: r.mins.add_scalar(-self.radius),
            maxs: r.maxs.add_scalar(self.radius),
        }
    }

    /// The distance (metres) from core segment `a`–`b` to the ball about sorted point `k`, or
    /// `None` when `k` is out of range: an upper bound on the distance to the cloud.
    pub(crate) fn distance_to(&self, a: &Vec3, b: &Vec3, k: u32) -> Option<Real> {
        let c = self.points.get(k as usize)?;
        Some((a + (b - a) * segment_t(a, b, c) - c).norm() - self.radius)
    }

    /// The nearest ball to core segment `a`–`b` when its distance is ≤ `max` (metres; may be
    /// infinite), else `None`.
    ///
    /// `hint` names a sorted point (any value; out of range means none) whose distance starts
    /// the search as its best so far; the answer is the same for any hint. On return it names
    /// the nearest point when one was found.
    pub(crate) fn nearest(
        &self,
        a: &Vec3,
        b: &Vec3,
        max: Real,
        hint: &mut u32,
    ) -> Option<CloudHit> {
        let seg_box = WorldAabb {
            mins: a.inf(b),
            maxs: a.sup(b),
        };
        let d = b - a;
        // The tree searches centre distances; the radius is added back at the end.
        let limit = max + self.radius;
        let mut found: Option<(usize, Real)> = None;
        let mut best2 = limit * limit;
        if let Some(c) = self.points.get(*hint as usize) {
            let t = segment_t(a, b, c);
            let d2 = (a + d * t - c).norm_squared();
            if d2 <= best2 {
                best2 = d2;
                found = Some((*hint as usize, t));
            }
        }
        let start = if found.is_some() { best2.sqrt() } else { limit };
        self.tree.nearest(
            start,
            |i| segment_box_lower_bound(a, b, &seg_box, self.tree.node_box(i)),
            |range, best| {
                let mut improved = false;
                for k in range {
                    let c = self.points[k];
                    let t = segment_t(a, b, &c);
                    let d2 = (a + d * t - c).norm_squared();
                    if d2 < best2 || (found.is_none() && d2 <= best2) {
                        best2 = d2;
                        found = Some((k, t));
                        improved = true;
                    }
                }
                if improved { best2.sqrt() } else { best }
            },
        );
        let (k, t) = found?;
        *hint = k as u32;
        let centre = self.points[k];
        let distance = (a + d * t - centre).norm() - self.radius;
        (distance <= max).then_some(CloudHit {
            distance,
            centre,
            t,
        })
    }
}

/// The parameter in [0, 1] of the point of segment `a`–`b` nearest `c` (0 for a point segment).
#[inline]
fn segment_t(a: &Vec3, b: &Vec3, c: &Vec3) -> Real {
    let d = b - a;
    let dd = d.norm_squared();
    if dd > 0.0 {
        ((c - a).dot(&d) / dd).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_ball_matches_brute_force() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as Real / (1u64 << 53) as Real - 0.5
        };
        let points: Vec<Vec3> = (0..3000)
            .map(|_| Vec3::new(next(), next(), next()))
            .collect();
        let cloud = CloudTree::new(&points, 0.01);
        for _ in 0..200 {
            let a = Vec3::new(next(), next(), next()) * 3.0;
            let b = a + Vec3::new(next(), next(), next()) * 0.8;
            let dd = (b - a).norm_squared();
            let want = points
                .iter()
                .map(|c| {
                    let t = ((c - a).dot(&(b - a)) / dd).clamp(0.0, 1.0);
                    (a + (b - a) * t - c).norm() - 0.01
                })
                .fold(Real::INFINITY, Real::min);
            let mut hint = u32::MAX;
            let got = cloud.nearest(&a, &b, Real::INFINITY, &mut hint).unwrap();
            assert_eq!(cloud.points[hint as usize], got.centre);
            // Any hint (the last answer's, a stale one, one out of range) gives the same answer.
            for h in [hint, (hint * 7 + 1) % 3000, u32::MAX - 1] {
                assert_eq!(
                    cloud.nearest(&a, &b, Real::INFINITY, &mut h.clone()),
                    Some(got)
                );
            }
            assert!(
                (got.distance - want).abs() < 1e-15,
                "{} vs {want}",
                got.distance
            );
            assert!(
                (((a + (b - a) * got.t) - got.centre).norm() - 0.01 - got.distance).abs() < 1e-15
            );
            assert_eq!(cloud.nearest(&a, &b, want - 1e-9, &mut hint.clone()), None);
            assert!(
                cloud
                    .nearest(&a, &b, want + 1e-9, &mut hint.clone())
                    .is_some()
            );
        }
    }
}
