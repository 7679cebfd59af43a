//! Shared test helpers.
//!
//! - [`geometry`]: independent forward kinematics, planes and capsule–obstacle distances.
//! - [`scenes`]: random worlds as users write them, spelled for every door.
//! - [`server`]: a served instance on an ephemeral port.
//! - [`walls`]: a wall closing in on the elbow, and which ways the elbow can escape it.

pub(crate) mod geometry;
pub(crate) mod redis;
pub(crate) mod scenes;
pub(crate) mod server;
pub(crate) mod walls;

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

pub(crate) use geometry::capsule_obstacle_clearance;
use geometry::{IndependentArm, RawPlane, array, check_configuration};

use elbowroom::redundancy::Plane;
use elbowroom::robot::preset;
use elbowroom::world::{Obstacle, World};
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

/// The points that bound the link capsules of `q` (DH), **world** frame: S, E, W, tool, by the
/// independent forward kinematics of [`geometry`].
pub(crate) fn world_points(model: &ArmModel, q: &JointVector) -> [Vec3; 4] {
    IndependentArm::new(model.spec()).points(&array(q))
}

/// The smallest clearance of the three link capsules of `q` (DH) against every obstacle,
/// computed independently; `None` with no obstacles.
pub(crate) fn independent_min_clearance(
    model: &ArmModel,
    world: &World,
    q: &JointVector,
) -> Option<Real> {
    let arm = IndependentArm::new(model.spec());
    let links = arm.capsules(&array(q));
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

/// What an `Ok` configuration must satisfy, checked with the independent geometry of
/// [`geometry`]: FK(q) is the commanded pose, q is within limits, every capsule is its radius
/// plus the safety distance inside every (world-frame) plane, and the exact clearance is at
/// least the safety distance. `q` in DH angles. Returns the independent minimum clearance.
pub(crate) fn check_safe(
    model: &ArmModel,
    world: &World,
    safety: Real,
    pose: &Pose,
    q: &JointVector,
) -> Result<Option<Real>, String> {
    let arm = IndependentArm::new(model.spec());
    let planes: Vec<RawPlane> = world
        .planes()
        .iter()
        .map(|p| RawPlane::NormalOffset {
            n: *p.normal(),
            d: p.offset(),
        })
        .collect();
    let obstacles: Vec<Obstacle> = world.scene().obstacles().cloned().collect();
    let q_user = array(&model.joint_map().from_dh(q));
    check_configuration(
        &arm,
        &planes,
        &obstacles,
        safety,
        &pose.to_homogeneous(),
        &q_user,
        TOL,
    )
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

/// Continuity of consecutive configurations: the continuous elbow coordinate and the elbow
/// displacement the wrist motion allows.
pub(crate) mod continuity;
