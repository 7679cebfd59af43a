//! Near every singularity the answers stay finite and say so: hinges q2, q4, q6 at and near 0 and
//! ±π, and the wrist at and near the reference direction's singular line (conventional) or
//! half-line (stereographic).

use crate::util::pose_error;
use elbowroom::kinematics::{
    IkTarget, SINGULAR_TOL, Unreachable, augmented_jacobian, elbow_angle, forward_kinematics,
};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, pose_from_parts, rot_x, rot_y};
use elbowroom::robot::{ArmModel, PRESET_NAMES, ReferenceDirection, preset};

const TOL: Real = 1e-9;

/// Offsets from an exact singular value, both sides.
const NEAR: [Real; 9] = [0.0, 1e-15, -1e-15, 1e-9, -1e-9, 1e-7, -1e-7, 1e-4, -1e-4];

fn assert_finite_and_exact(arm: &ArmModel, pose: &Pose, alpha: Real, what: &str) -> [bool; 4] {
    let target = match IkTarget::new(arm, pose) {
        Ok(t) => t,
        // With d_se = d_ew the fully folded arm puts the wrist on the shoulder: the elbow may
        // be anywhere on a sphere, so this is a typed outcome rather than a solution.
        Err(Unreachable::WristAtShoulder) if arm.d_se() == arm.d_ew() => {
            return [false, true, false, false];
        }
        Err(e) => panic!("{what}: {e}"),
    };
    let mut any = [false; 4];
    for s in target.solve(arm, alpha) {
        assert!(
            s.q.iter().all(|v| v.is_finite()),
            "{what}: NaN in {:?}",
            s.q
        );
        let (dp, dr) = pose_error(&forward_kinematics(arm, &s.q), pose);
        assert!(
            dp < TOL && dr < TOL,
            "{what}: branch {} off by {dp} m, {dr} rad",
            s.branch
        );
        let j = augmented_jacobian(arm, &s.q);
        assert!(
            j.iter().all(|v| v.is_finite()),
            "{what}: Jacobian not finite"
        );
        any[0] |= s.singular.shoulder;
        any[1] |= s.singular.elbow;
        any[2] |= s.singular.wrist;
        any[3] |= s.singular.reference;
    }
    any
}

#[test]
fn hinges_at_and_near_zero_and_pi() {
    for name in PRESET_NAMES {
        let arm = preset(name).unwrap();
        let base = JointVector::from([0.3, 0.7, -0.4, 1.1, 0.5, -0.9, 0.2]);
        for (k, joint) in [1usize, 3, 5].into_iter().enumerate() {
            for centre in [0.0, PI, -PI] {
                for e in NEAR {
                    let mut q = base;
                    q[joint] = centre + e;
                    let pose = forward_kinematics(&arm, &q);
                    let alpha = elbow_angle(&arm, &q);
                    let flags = assert_finite_and_exact(
                        &arm,
                        &pose,
                        alpha,
                        &format!("{name} q{} = {}", joint + 1, q[joint]),
                    );
                    if e.abs() < SINGULAR_TOL {
                        assert!(
                            flags[k],
                            "{name} q{} = {}: not flagged",
                            joint + 1,
                            q[joint]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn wrist_on_the_conventional_line_above_and_below_the_shoulder() {
    let arm = preset("paper").unwrap();
    assert_eq!(*arm.reference(), ReferenceDirection::Conventional);
    let s = arm.shoulder();
    let l = 0.45;
    for up in [1.0, -1.0] {
        for e in NEAR {
            let dir = Vec3::new(e, 0.3 * e, up).normalize();
            let wrist = s + dir * l;
            let r = rot_x(0.4) * rot_y(-0.7);
            let flange = wrist + r.column(2) * arm.d_wf();
            let pose = pose_from_parts(&r, &flange);
            for alpha in [-3.0, -1.0, 0.0, 0.5, 2.9] {
                let flags = assert_finite_and_exact(&arm, &pose, alpha, &format!("line e = {e}"));
                if e.abs() < SINGULAR_TOL / 2.0 {
                    assert!(flags[3], "e = {e}: reference singularity not flagged");
                }
            }
        }
    }
}

#[test]
fn wrist_on_the_stereographic_half_line() {
    for name in ["iiwa7", "iiwa14"] {
        let arm = preset(name).unwrap();
        let ReferenceDirection::Stereographic { e_t, .. } = *arm.reference() else {
            panic!("{name} should be stereographic");
        };
        let s = arm.shoulder();
        for e in NEAR {
            let dir = (e_t + Vec3::new(e, -e, 0.0)).normalize();
            let wrist = s + dir * 0.5;
            let r = rot_y(PI) * rot_x(0.2);
            let flange = wrist + r.column(2) * arm.d_wf();
            let pose = pose_from_parts(&r, &flange);
            for alpha in [-2.0, 0.0, 1.5] {
                let flags = assert_finite_and_exact(&arm, &pose, alpha, &format!("{name} e = {e}"));
                if e.abs() < SINGULAR_TOL / 2.0 {
                    assert!(flags[3], "{name} e = {e}: not flagged");
                }
            }
            // The opposite direction (straight up) is regular for stereographic.
            let wrist_up = s - dir * 0.5;
            let flange_up = wrist_up + r.column(2) * arm.d_wf();
            let flags = assert_finite_and_exact(&arm, &pose_from_parts(&r, &flange_up), 0.3, "up");
            assert!(!flags[3]);
        }
    }
}

#[test]
fn stretched_and_folded_arm() {
    for name in PRESET_NAMES {
        let arm = preset(name).unwrap();
        let s = arm.shoulder();
        let dir = Vec3::new(0.6, -0.3, 0.5).normalize();
        let r = rot_x(1.0) * rot_y(0.3);
        // Stretched (approached from inside) and folded (approached from outside).
        for (l, inward) in [
            (arm.d_se() + arm.d_ew(), -1.0),
            ((arm.d_se() - arm.d_ew()).abs().max(1e-3), 1.0),
        ] {
            for e in [0.0, 1e-12, 1e-9] {
                let wrist = s + dir * (l + inward * e);
                let flange = wrist + r.column(2) * arm.d_wf();
                let pose = pose_from_parts(&r, &flange);
                let flags = assert_finite_and_exact(&arm, &pose, 0.7, &format!("{name} l = {l}"));
                // Only the exact boundary is within SINGULAR_TOL: 1e-12 m inside it already gives
                // |sin q4| ≈ √(2e/d) ≈ 2e-6.
                if e == 0.0 && (inward < 0.0 || arm.d_se() != arm.d_ew()) {
                    assert!(flags[1], "{name} l = {l}: elbow singularity not flagged");
                }
            }
        }
    }
}
