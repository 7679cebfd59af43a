//! Geometry written here, independently of the library, for checking what it answers: forward
//! kinematics as the textbook product of 4×4 DH matrices, planes from the numbers a user typed
//! (any normal length, or three points), and the signed distance from a link capsule to every
//! obstacle shape. Nothing here calls the library's kinematics, planes or clearance code; the
//! only things read from the library are plain data (DH rows, limits, radii, poses, shapes).

use elbowroom::math::{JointVector, Real, Vec3};
use elbowroom::robot::ArmSpec;
use elbowroom::world::{Obstacle, ObstacleShape};
use nalgebra::{Matrix4, Point3};

/// Golden-section iterations: 0.618⁹⁰ ≈ 1e-19, below rounding on [0, 1].
const GOLDEN_ITERATIONS: usize = 90;

/// An arm as plain numbers, with its own forward kinematics.
#[derive(Debug, Clone)]
pub(crate) struct IndependentArm {
    /// (a, α, d) per joint, metres and radians.
    dh: [(Real, Real, Real); 7],
    /// `q_dh = sign · q_user + offset`.
    sign: [Real; 7],
    offset: [Real; 7],
    /// Limits (user convention) and speeds.
    pub(crate) lower: [Real; 7],
    pub(crate) upper: [Real; 7],
    pub(crate) velocity: [Real; 7],
    /// Capsule radii: upper arm, forearm, hand.
    pub(crate) radii: [Real; 3],
    world_from_base: Matrix4<Real>,
    flange_from_tool: Matrix4<Real>,
}

fn dh_matrix(theta: Real, (a, alpha, d): (Real, Real, Real)) -> Matrix4<Real> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        ct,
        -st * ca,
        st * sa,
        a * ct,
        st,
        ct * ca,
        -ct * sa,
        a * st,
        0.0,
        sa,
        ca,
        d,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn origin(t: &Matrix4<Real>) -> Vec3 {
    Vec3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)])
}

impl IndependentArm {
    /// The arm of `spec`, read as data.
    pub(crate) fn new(spec: &ArmSpec) -> Self {
        IndependentArm {
            dh: spec.dh.map(|r| (r.a, r.alpha, r.d)),
            sign: spec.joint_map.sign,
            offset: spec.joint_map.offset,
            lower: spec.lower,
            upper: spec.upper,
            velocity: spec.velocity,
            radii: [
                spec.link_radii.upper_arm,
                spec.link_radii.forearm,
                spec.link_radii.hand,
            ],
            world_from_base: spec.world_from_base.to_homogeneous(),
            flange_from_tool: spec.flange_from_tool.to_homogeneous(),
        }
    }

    /// User joint values → DH joint angles (not wrapped: the DH product does not care).
    pub(crate) fn dh_angles(&self, q_user: &[Real; 7]) -> [Real; 7] {
        std::array::from_fn(|i| self.sign[i] * q_user[i] + self.offset[i])
    }

    /// `base_from_frame_i` for i = 1..7 (index 0 is frame 1), from DH angles.
    fn frames(&self, q_dh: &[Real; 7]) -> [Matrix4<Real>; 7] {
        let mut t = Matrix4::identity();
        std::array::from_fn(|i| {
            t *= dh_matrix(q_dh[i], self.dh[i]);
            t
        })
    }

    /// `base_from_flange` of DH angles.
    pub(crate) fn flange_in_base(&self, q_dh: &[Real; 7]) -> Matrix4<Real> {
        self.frames(q_dh)[6]
    }

    /// The capsule end points S, E, W, T (shoulder, elbow, wrist, tool), **world** frame, of DH
    /// angles. S is frame 1's origin (axes 1–3 meet there), E frame 3's, W frame 5's, T the tool
    /// origin on the flange.
    pub(crate) fn points(&self, q_dh: &[Real; 7]) -> [Vec3; 4] {
        let f = self.frames(q_dh);
        let tool = f[6] * self.flange_from_tool;
        [f[0], f[2], f[4], tool].map(|t| origin(&(self.world_from_base * t)))
    }

    /// The three link capsules (a, b, radius), world frame, of DH angles.
    pub(crate) fn capsules(&self, q_dh: &[Real; 7]) -> [(Vec3, Vec3, Real); 3] {
        let [s, e, w, t] = self.points(q_dh);
        [
            (s, e, self.radii[0]),
            (e, w, self.radii[1]),
            (w, t, self.radii[2]),
        ]
    }
}

/// A plane as a user wrote it, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum RawPlane {
    /// `n · x + d ≥ 0` is safe, `n` of any non-zero length.
    NormalOffset { n: Vec3, d: Real },
    /// Through three points; `safe` (default the world origin) on the safe side.
    Points { p: [Vec3; 3], safe: Option<Vec3> },
}

impl RawPlane {
    /// Signed distance of `x` (world, metres), positive on the safe side.
    pub(crate) fn signed_distance(&self, x: &Vec3) -> Real {
        match *self {
            RawPlane::NormalOffset { n, d } => (n.dot(x) + d) / n.norm(),
            RawPlane::Points { p, safe } => {
                let n = (p[1] - p[0]).cross(&(p[2] - p[0]));
                let n = n / n.norm();
                let s = safe.unwrap_or_else(Vec3::zeros);
                let side = n.dot(&(s - p[0])).signum();
                side * n.dot(&(x - p[0]))
            }
        }
    }
}

fn segment_point_distance(a: &Vec3, b: &Vec3, c: &Vec3) -> Real {
    let ab = b - a;
    let l2 = ab.norm_squared();
    let t = if l2 <= 1e-24 {
        0.0
    } else {
        ((c - a).dot(&ab) / l2).clamp(0.0, 1.0)
    };
    (a + ab * t - c).norm()
}

/// The minimum over t ∈ [0, 1] of a convex function, by golden section, both ends included.
pub(crate) fn golden_min(f: impl Fn(Real) -> Real) -> Real {
    let g = (5.0_f64.sqrt() - 1.0) / 2.0;
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..GOLDEN_ITERATIONS {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = f(x2);
        }
    }
    f(0.0).min(f(1.0)).min(f1).min(f2)
}

/// Distance between segments (the distance from a point of one to the other is convex along it).
fn segment_segment_distance(a0: &Vec3, a1: &Vec3, b0: &Vec3, b1: &Vec3) -> Real {
    golden_min(|t| segment_point_distance(b0, b1, &(a0 + (a1 - a0) * t)))
}

/// Signed distance to a box of half extents `h` centred at the origin.
fn box_sdf(p: &Vec3, h: &Vec3) -> Real {
    let d = p.abs() - h;
    d.sup(&Vec3::zeros()).norm() + d.max().min(0.0)
}

/// Signed distance to a solid cylinder (axis z, half height `h`, radius `r`).
fn cylinder_sdf(p: &Vec3, h: Real, r: Real) -> Real {
    let dr = (p.x * p.x + p.y * p.y).sqrt() - r;
    let dz = p.z.abs() - h;
    let outside = (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
    outside + dr.max(dz).min(0.0)
}

/// Distance from `p` to the triangle `t` (closest point on the plane if it projects inside,
/// else the nearest edge).
pub(crate) fn point_triangle_distance(p: &Vec3, t: &[Vec3; 3]) -> Real {
    let n = (t[1] - t[0]).cross(&(t[2] - t[0]));
    let nn = n.norm_squared();
    if nn > 1e-30 {
        let h = n.dot(&(p - t[0])) / nn;
        let q = p - n * h;
        // Inside iff q is on the inner side of every edge.
        let inside = (0..3).all(|i| {
            let (a, b) = (t[i], t[(i + 1) % 3]);
            (b - a).cross(&(q - a)).dot(&n) >= 0.0
        });
        if inside {
            return (p - q).norm();
        }
    }
    (0..3)
        .map(|i| segment_point_distance(&t[i], &t[(i + 1) % 3], p))
        .fold(Real::INFINITY, Real::min)
}

/// The distance from segment `a`–`b` to the nearest triangle of a mesh, by golden section
/// along the segment for every triangle (the distance to one triangle is convex along a line).
fn mesh_distance(a: &Vec3, b: &Vec3, vertices: &[Vec3], indices: &[[u32; 3]]) -> Real {
    indices
        .iter()
        .map(|ix| {
            let tri = ix.map(|i| vertices[i as usize]);
            golden_min(|t| point_triangle_distance(&(a + (b - a) * t), &tri))
        })
        .fold(Real::INFINITY, Real::min)
}

/// Whether every directed edge of the mesh occurs once and its reverse once (watertight and
/// consistently oriented).
pub(crate) fn closed_mesh(indices: &[[u32; 3]]) -> bool {
    let mut edges = std::collections::HashMap::new();
    for t in indices {
        for k in 0..3 {
            *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0u32) += 1;
        }
    }
    edges
        .iter()
        .all(|(&(i, j), &n)| n == 1 && i != j && edges.get(&(j, i)) == Some(&1))
}

/// The generalised winding number of a closed mesh about `p`: the sum of the solid angles of
/// its triangles seen from `p` (Van Oosterom and Strackee) over 4π; 1 inside a mesh whose
/// normals point outward, 0 outside.
pub(crate) fn winding_number(p: &Vec3, vertices: &[Vec3], indices: &[[u32; 3]]) -> Real {
    let mut sum = 0.0;
    for t in indices {
        let [a, b, c] = t.map(|i| vertices[i as usize] - p);
        let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
        let num = a.dot(&b.cross(&c));
        let den = la * lb * lc + a.dot(&b) * lc + b.dot(&c) * la + c.dot(&a) * lb;
        sum += 2.0 * num.atan2(den);
    }
    sum / (4.0 * std::f64::consts::PI)
}

/// A convex polytope as the triangles of its boundary and its facet planes (outward unit normal
/// `n`, offset `c`: inside is `n · x ≤ c`), found by brute force over every triple of points.
pub(crate) struct Polytope {
    triangles: Vec<[Vec3; 3]>,
    planes: Vec<(Vec3, Real)>,
}

impl Polytope {
    pub(crate) fn hull(points: &[Vec3]) -> Polytope {
        let scale = points
            .iter()
            .map(|p| p.norm())
            .fold(0.0, Real::max)
            .max(1e-3);
        let tol = 1e-9 * scale;
        let mut triangles = Vec::new();
        let mut planes = Vec::new();
        let k = points.len();
        for i in 0..k {
            for j in i + 1..k {
                for l in j + 1..k {
                    let (a, b, c) = (points[i], points[j], points[l]);
                    let n = (b - a).cross(&(c - a));
                    if n.norm() <= 1e-12 * scale * scale {
                        continue;
                    }
                    let n = n.normalize();
                    let off = n.dot(&a);
                    let above = points.iter().any(|p| n.dot(p) > off + tol);
                    let below = points.iter().any(|p| n.dot(p) < off - tol);
                    let outward = match (above, below) {
                        (false, _) => n,
                        (true, false) => -n,
                        (true, true) => continue,
                    };
                    triangles.push([a, b, c]);
                    planes.push((outward, outward.dot(&a)));
                }
            }
        }
        Polytope { triangles, planes }
    }

    /// Signed distance of `p`: minus the depth inside (the nearest facet plane is the nearest
    /// boundary point for a convex body), the distance to the nearest boundary triangle outside.
    pub(crate) fn sdf(&self, p: &Vec3) -> Real {
        let worst = self
            .planes
            .iter()
            .map(|(n, c)| n.dot(p) - c)
            .fold(Real::NEG_INFINITY, Real::max);
        if worst <= 0.0 {
            return worst;
        }
        self.triangles
            .iter()
            .map(|t| point_triangle_distance(p, t))
            .fold(Real::INFINITY, Real::min)
    }
}

/// An obstacle with what its distance needs worked out once (a hull's facets).
pub(crate) struct Solid<'a> {
    obstacle: &'a Obstacle,
    hull: Option<Polytope>,
}

impl<'a> Solid<'a> {
    pub(crate) fn new(obstacle: &'a Obstacle) -> Self {
        let hull = match &obstacle.shape {
            ObstacleShape::ConvexHull { points } => Some(Polytope::hull(points)),
            _ => None,
        };
        Solid { obstacle, hull }
    }

    /// The signed clearance (metres) between a capsule (core `a`–`b`, radius `r`, world
    /// frame) and the obstacle: the smallest signed distance from the core segment to the
    /// shape, minus `r`. Every signed distance used is that of a convex set (so convex along
    /// the segment) except the triangle mesh, a thin surface handled triangle by triangle.
    pub(crate) fn clearance(&self, a: &Vec3, b: &Vec3, r: Real) -> Real {
        let o = self.obstacle;
        let inv = o.world_from_shape.inverse();
        let la = (inv * Point3::from(*a)).coords;
        let lb = (inv * Point3::from(*b)).coords;
        let along = |t: Real| la + (lb - la) * t;
        let d = match &o.shape {
            ObstacleShape::Ball { radius } => {
                segment_point_distance(&la, &lb, &Vec3::zeros()) - radius
            }
            ObstacleShape::Capsule {
                half_height,
                radius,
            } => {
                let (c0, c1) = (
                    Vec3::new(0.0, 0.0, -half_height),
                    Vec3::new(0.0, 0.0, *half_height),
                );
                segment_segment_distance(&la, &lb, &c0, &c1) - radius
            }
            ObstacleShape::HalfSpace { normal } => {
                let n = normal / normal.norm();
                n.dot(&la).min(n.dot(&lb))
            }
            ObstacleShape::Cuboid { half_extents } => {
                golden_min(|t| box_sdf(&along(t), half_extents))
            }
            ObstacleShape::Cylinder {
                half_height,
                radius,
            } => golden_min(|t| cylinder_sdf(&along(t), *half_height, *radius)),
            ObstacleShape::ConvexHull { .. } => {
                let hull = self.hull.as_ref().expect("built for hulls");
                golden_min(|t| hull.sdf(&along(t)))
            }
            ObstacleShape::TriMesh { vertices, indices } => {
                let d = mesh_distance(&la, &lb, vertices, indices);
                // A core apart from every triangle is wholly inside or wholly outside; inside a
                // closed mesh it counts as penetrating by its distance to the surface.
                if d > 0.0 && closed_mesh(indices) && winding_number(&la, vertices, indices) > 0.5 {
                    -d
                } else {
                    d
                }
            }
            ObstacleShape::PointCloud { points, radius } => {
                points
                    .iter()
                    .map(|c| segment_point_distance(&la, &lb, c))
                    .fold(Real::INFINITY, Real::min)
                    - radius
            }
        };
        d - r
    }
}

/// [`Solid::clearance`] of one capsule and one obstacle.
pub(crate) fn capsule_obstacle_clearance(a: &Vec3, b: &Vec3, r: Real, o: &Obstacle) -> Real {
    Solid::new(o).clearance(a, b, r)
}

/// Everything a configuration that moves the arm must satisfy, checked with the geometry of
/// this file only: its flange pose is `pose_base` (4×4, base frame) to `tol`, it is inside the
/// limits, each capsule is its radius plus `safety` inside every plane, and its clearance to
/// every obstacle is at least `safety`. Returns the smallest obstacle clearance.
pub(crate) fn check_configuration(
    arm: &IndependentArm,
    planes: &[RawPlane],
    obstacles: &[Obstacle],
    safety: Real,
    pose_base: &Matrix4<Real>,
    q_user: &[Real; 7],
    tol: Real,
) -> Result<Option<Real>, String> {
    let q_dh = arm.dh_angles(q_user);
    let f = arm.flange_in_base(&q_dh);
    let dp = (origin(&f) - origin(pose_base)).norm();
    let dr = (f.fixed_view::<3, 3>(0, 0) - pose_base.fixed_view::<3, 3>(0, 0)).amax();
    if dp > tol || dr > tol {
        return Err(format!(
            "FK(q) is {dp:e} m and {dr:e} (rotation entries) off the pose"
        ));
    }
    for (j, q) in q_user.iter().enumerate() {
        let (lo, hi) = (arm.lower[j], arm.upper[j]);
        if !(*q >= lo && *q <= hi) {
            return Err(format!("q{} = {q} is outside [{lo}, {hi}]", j + 1));
        }
    }
    let links = arm.capsules(&q_dh);
    let names = ["upper arm", "forearm", "hand"];
    for (k, plane) in planes.iter().enumerate() {
        for (i, (a, b, r)) in links.iter().enumerate() {
            let d = plane.signed_distance(a).min(plane.signed_distance(b));
            if d < r + safety - tol {
                return Err(format!(
                    "{} is {d} m from plane {k}, needs {}",
                    names[i],
                    r + safety
                ));
            }
        }
    }
    let mut min: Option<Real> = None;
    for (k, o) in obstacles.iter().enumerate() {
        let solid = Solid::new(o);
        for (i, (a, b, r)) in links.iter().enumerate() {
            let c = solid.clearance(a, b, *r);
            if c < safety - tol {
                return Err(format!(
                    "{} is {c} m from obstacle {k} ({} {:?}), needs {safety}",
                    names[i],
                    o.shape.kind(),
                    o.name
                ));
            }
            min = Some(min.map_or(c, |m: Real| m.min(c)));
        }
    }
    Ok(min)
}

/// `JointVector` → array.
pub(crate) fn array(q: &JointVector) -> [Real; 7] {
    std::array::from_fn(|i| q[i])
}
