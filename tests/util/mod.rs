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
