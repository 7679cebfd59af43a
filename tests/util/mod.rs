//! Shared test helpers.

use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::robot::{ArmModel, ArmSpec, DhRow, JointMap, LinkRadii, ReferenceDirection};
use proptest::prelude::*;

/// Largest |Δ| between two poses: translation in metres, rotation as the angle of
/// `a⁻¹ b` in radians.
pub(crate) fn pose_error(a: &Pose, b: &Pose) -> (Real, Real) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = (a.rotation.inverse() * b.rotation).angle();
    (dp, dr)
}

/// Largest wrapped joint difference, radians.
pub(crate) fn joint_error(a: &JointVector, b: &JointVector) -> Real {
    (0..7)
        .map(|i| angle_diff(a[i], b[i]).abs())
        .fold(0.0, Real::max)
}

/// Seven joint angles uniform in [−π, π].
pub(crate) fn joints() -> impl Strategy<Value = JointVector> {
    proptest::array::uniform7(-PI..=PI).prop_map(JointVector::from)
}

fn unit_vector() -> impl Strategy<Value = Vec3> {
    (0.0..2.0 * PI, -1.0..=1.0f64).prop_map(|(phi, z): (Real, Real)| {
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    })
}

/// A random SRS arm: any of the 64 twist-sign patterns, random lengths, either reference
/// direction (stereographic with a random e_t, e_r).
pub(crate) fn srs_arm() -> impl Strategy<Value = ArmModel> {
    (
        0u8..64,
        0.0..0.5f64,
        0.1..0.6f64,
        0.1..0.6f64,
        0.0..0.3f64,
        prop::bool::ANY,
        unit_vector(),
        unit_vector(),
    )
        .prop_filter_map(
            "e_r parallel to e_t",
            |(signs, d1, d3, d5, d7, conventional, e_t, v)| {
                let e_r = v - e_t * e_t.dot(&v);
                if e_r.norm() < 1e-3 {
                    return None;
                }
                let sign = |i: usize| if signs & (1 << i) != 0 { -1.0 } else { 1.0 };
                let d = [d1, 0.0, d3, 0.0, d5, 0.0, d7];
                let dh = std::array::from_fn(|i| DhRow {
                    a: 0.0,
                    alpha: if i < 6 { sign(i) * PI / 2.0 } else { 0.0 },
                    d: d[i],
                });
                let reference = if conventional {
                    ReferenceDirection::Conventional
                } else {
                    ReferenceDirection::Stereographic {
                        e_t,
                        e_r: e_r.normalize(),
                    }
                };
                Some(
                    ArmModel::new(ArmSpec {
                        name: format!("random-{signs}"),
                        dh,
                        lower: [-PI; 7],
                        upper: [PI; 7],
                        velocity: [1.0; 7],
                        link_radii: LinkRadii {
                            upper_arm: 0.05,
                            forearm: 0.05,
                            hand: 0.05,
                        },
                        world_from_base: Pose::identity(),
                        flange_from_tool: Pose::identity(),
                        reference,
                        joint_map: JointMap::default(),
                    })
                    .expect("a random SRS spec is valid"),
                )
            },
        )
}

// ---------------------------------------------------------------------------------------------
// Seeded randomness and the independent safety check shared by `resolver` and `path`.
// ---------------------------------------------------------------------------------------------

use elbowroom::kinematics::{arm_points, forward_kinematics};
use elbowroom::redundancy::Plane;
use elbowroom::robot::preset;
use elbowroom::world::{Obstacle, ObstacleShape, World};
use nalgebra::{Translation3, UnitQuaternion};

/// A small seeded generator (SplitMix64): reproducible scenes without depending on an RNG
/// crate's value stability.
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub(crate) fn unit(&mut self) -> Real {
        (self.next_u64() >> 11) as Real / (1u64 << 53) as Real
    }

    /// Uniform in [lo, hi).
    pub(crate) fn range(&mut self, lo: Real, hi: Real) -> Real {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in 0..n.
    pub(crate) fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// A uniformly random unit vector.
    pub(crate) fn direction(&mut self) -> Vec3 {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, 2.0 * PI);
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }

    /// A random rotation (axis uniform, angle uniform in [0, π)).
    pub(crate) fn rotation(&mut self) -> UnitQuaternion<Real> {
        let axis = self.direction();
        UnitQuaternion::from_scaled_axis(axis * self.range(0.0, PI))
    }
}

/// A joint vector (DH angles) strictly inside the model's limits, `inset` radians from each
/// limit (limits are in the user's convention; the presets and test arms use the identity map).
pub(crate) fn random_q(model: &ArmModel, rng: &mut Rng, inset: Real) -> JointVector {
    let q_user = JointVector::from_fn(|j, _| {
        let (lo, hi) = (model.lower()[j], model.upper()[j]);
        rng.range(lo + inset, hi - inset)
    });
    model.joint_map().to_dh(&q_user)
}

/// The test arms: the three presets, and iiwa14 mounted with a rotated, translated base and a
/// 0.1 m tool, so that the world→base conversion and the tool point are exercised.
pub(crate) fn test_arms() -> Vec<ArmModel> {
    let mut arms: Vec<ArmModel> = ["paper", "iiwa7", "iiwa14"]
        .iter()
        .map(|n| preset(n).expect("preset exists"))
        .collect();
    let mut spec = preset("iiwa14").expect("preset exists").spec().clone();
    spec.name = "iiwa14-mounted".into();
    spec.world_from_base = Pose::from_parts(
        Translation3::new(0.4, -0.3, 0.8),
        UnitQuaternion::from_euler_angles(0.3, -0.5, 1.2),
    );
    spec.flange_from_tool = Pose::from_parts(
        Translation3::new(0.0, 0.02, 0.1),
        UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0),
    );
    arms.push(ArmModel::new(spec).expect("a mounted iiwa14 is valid"));
    arms
}

/// Tolerance of every "same pose" and "at least the margin" comparison, metres or radians.
pub(crate) const TOL: Real = 1e-9;

/// The points that bound the link capsules of `q` (DH), **world** frame: S, E, W, tool.
pub(crate) fn world_points(model: &ArmModel, q: &JointVector) -> [Vec3; 4] {
    let p = arm_points(model, q);
    let tool = (forward_kinematics(model, q) * model.flange_from_tool())
        .translation
        .vector;
    let wb = model.world_from_base();
    [p.shoulder, p.elbow, p.wrist, tool].map(|x| wb.rotation * x + wb.translation.vector)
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

/// Distance between segments a0–a1 and b0–b1 by golden-section on the (convex) distance from
/// a point of the first segment to the second.
fn segment_segment_distance(a0: &Vec3, a1: &Vec3, b0: &Vec3, b1: &Vec3) -> Real {
    golden_min(|t| segment_point_distance(b0, b1, &(a0 + (a1 - a0) * t)))
}

/// The minimum over t ∈ [0, 1] of a convex function, by golden-section to rounding, checking
/// both ends too.
fn golden_min(f: impl Fn(Real) -> Real) -> Real {
    let g = (5.0_f64.sqrt() - 1.0) / 2.0;
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..200 {
        if hi - lo < 1e-15 {
            break;
        }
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

/// Signed distance from a point (shape frame) to a box of half extents `h`: positive outside,
/// minus the depth inside.
fn box_signed_distance(p: &Vec3, h: &Vec3) -> Real {
    let d = p.abs() - h;
    let outside = d.sup(&Vec3::zeros()).norm();
    let inside = d.max().min(0.0);
    outside + inside
}

/// The signed clearance (metres) between a capsule (core a–b, radius r, world frame) and an
/// obstacle, computed here from first principles (not by the library): ball, capsule and
/// half-space in closed form, cuboid by golden-section on the convex signed distance.
pub(crate) fn capsule_obstacle_clearance(a: &Vec3, b: &Vec3, r: Real, o: &Obstacle) -> Real {
    let inv = o.world_from_shape.inverse();
    let (la, lb) = (
        inv * nalgebra::Point3::from(*a),
        inv * nalgebra::Point3::from(*b),
    );
    let (la, lb) = (la.coords, lb.coords);
    match &o.shape {
        ObstacleShape::Ball { radius } => {
            segment_point_distance(&la, &lb, &Vec3::zeros()) - radius - r
        }
        ObstacleShape::Capsule {
            half_height,
            radius,
        } => {
            let (c0, c1) = (
                Vec3::new(0.0, 0.0, -half_height),
                Vec3::new(0.0, 0.0, *half_height),
            );
            segment_segment_distance(&la, &lb, &c0, &c1) - radius - r
        }
        ObstacleShape::HalfSpace { normal } => {
            let n = normal.normalize();
            n.dot(&la).min(n.dot(&lb)) - r
        }
        ObstacleShape::Cuboid { half_extents } => {
            golden_min(|t| box_signed_distance(&(la + (lb - la) * t), half_extents)) - r
        }
        other => panic!("no independent clearance for a {}", other.kind()),
    }
}

/// The smallest clearance of the three link capsules of `q` against every obstacle, computed
/// independently; `None` with no obstacles.
pub(crate) fn independent_min_clearance(
    model: &ArmModel,
    world: &World,
    q: &JointVector,
) -> Option<Real> {
    let [s, e, w, t] = world_points(model, q);
    let r = model.link_radii();
    let links = [(s, e, r.upper_arm), (e, w, r.forearm), (w, t, r.hand)];
    world
        .scene()
        .obstacles()
        .flat_map(|o| {
            links
                .iter()
                .map(move |(a, b, rad)| capsule_obstacle_clearance(a, b, *rad, o))
        })
        .reduce(Real::min)
}

/// What an `Ok` configuration must satisfy, checked without the resolver's own code paths:
/// FK(q) is the commanded pose, q is within limits, every capsule end point is its radius plus
/// the safety distance inside every (world-frame) plane, and the exact clearance is at least
/// the safety distance. Returns the independent minimum clearance.
pub(crate) fn check_safe(
    model: &ArmModel,
    world: &World,
    safety: Real,
    pose: &Pose,
    q: &JointVector,
) -> Result<Option<Real>, String> {
    let (dp, dr) = pose_error(&forward_kinematics(model, q), pose);
    if dp > TOL || dr > TOL {
        return Err(format!("FK(q) is {dp} m, {dr} rad off the commanded pose"));
    }
    if !model.within_limits(q) {
        return Err(format!("q = {q:?} is outside the joint limits"));
    }
    let pts = world_points(model, q);
    let r = model.link_radii();
    // A capsule is on the safe side iff both ends are its radius inside, so each point needs
    // the largest radius of the capsules ending there.
    let need = [
        r.upper_arm,
        r.upper_arm.max(r.forearm),
        r.forearm.max(r.hand),
        r.hand,
    ];
    let names = ["shoulder", "elbow", "wrist", "tool"];
    for (k, plane) in world.planes().iter().enumerate() {
        for i in 0..4 {
            let d = plane.signed_distance(&pts[i]);
            if d < need[i] + safety - TOL {
                return Err(format!(
                    "{} is {d} m from plane {k}, needs {}",
                    names[i],
                    need[i] + safety
                ));
            }
        }
    }
    let c = independent_min_clearance(model, world, q);
    if let Some(c) = c
        && c < safety - TOL
    {
        return Err(format!("clearance {c} m < safety {safety} m"));
    }
    Ok(c)
}

/// A world-frame plane through `point` with unit normal ±`n`, oriented so that `safe` (world)
/// is on the safe side.
pub(crate) fn plane_through(point: &Vec3, n: &Vec3, safe: &Vec3) -> Plane {
    let n = n.normalize();
    let sign = if n.dot(&(safe - point)) >= 0.0 {
        1.0
    } else {
        -1.0
    };
    Plane::new(n * sign, -sign * n.dot(point)).expect("unit normal")
}

/// A pose at world position `p` with random orientation.
pub(crate) fn pose_at(p: &Vec3, rot: UnitQuaternion<Real>) -> Pose {
    Pose::from_parts(Translation3::new(p.x, p.y, p.z), rot)
}
