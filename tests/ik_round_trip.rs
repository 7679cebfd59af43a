//! FK(IK(FK(q), α_E(q))) = FK(q) on every branch; q's own branch gives back q; every solution's
//! α_E is the requested one. Presets and random SRS arms of every sign pattern.

use crate::util::{joint_error, joints, pose_error, srs_arm};
use elbowroom::kinematics::{Branch, IkTarget, elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, angle_diff};
use elbowroom::robot::{ArmModel, PRESET_NAMES, preset};
use proptest::prelude::*;

const TOL_POSITION: f64 = 1e-9; // metres
const TOL_ROTATION: f64 = 1e-9; // radians
const TOL_JOINT: f64 = 1e-9; // radians
const TOL_ALPHA: f64 = 1e-9; // radians
/// Largest conditioning κ = 1/|sin q2 sin q4 sin q6| at which q's own branch is claimed to give
/// back q to TOL_JOINT + 1e-15 κ.
const KAPPA_CAP: f64 = 1e6;

fn check(arm: &ArmModel, q: &JointVector) -> Result<(), TestCaseError> {
    let pose = forward_kinematics(arm, q);
    let alpha = elbow_angle(arm, q);
    let target = IkTarget::new(arm, &pose).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let sols = target.solve(arm, alpha);
    for (i, s) in sols.iter().enumerate() {
        prop_assert_eq!(s.branch.index() as usize, i);
        prop_assert!(s.q.iter().all(|v| v.is_finite()
            && *v > -std::f64::consts::PI - 1e-15
            && *v <= std::f64::consts::PI));
        let (dp, dr) = pose_error(&forward_kinematics(arm, &s.q), &pose);
        prop_assert!(
            dp < TOL_POSITION && dr < TOL_ROTATION,
            "branch {}: {} m, {} rad",
            i,
            dp,
            dr
        );
        if !s.singular.elbow && !s.singular.reference {
            let da = angle_diff(elbow_angle(arm, &s.q), alpha).abs();
            prop_assert!(da < TOL_ALPHA, "branch {}: alpha off by {}", i, da);
        }
        let signs = s.branch.signs();
        for (k, j) in [1usize, 3, 5].into_iter().enumerate() {
            // A hinge within rounding of 0 may carry either sign.
            prop_assert!(
                s.q[j] * signs[k] >= -1e-12,
                "branch {} joint {} has the wrong sign",
                i,
                j + 1
            );
        }
    }
    let own = sols[Branch::of(q).index() as usize];
    // Near (but outside SINGULAR_TOL of) a singularity the split between the coupled joints is
    // ill-conditioned: rounding of ~1e-16 in the target grows by 1/|sin| through each
    // decomposition (q4 from a nearly stretched arm, then q5/q7 at q6 ≈ π). The README states
    // the bound: 1e-9 + 1e-15 κ rad with κ = 1/|sin q2 sin q4 sin q6|, claimed for κ ≤ KAPPA_CAP
    // (so never looser than 2e-9 rad); closer, only the pose is claimed exact (checked above).
    let kappa = 1.0 / (q[1].sin().abs() * q[3].sin().abs() * q[5].sin().abs());
    if !own.singular.any() && kappa <= KAPPA_CAP {
        let tol = TOL_JOINT + 1e-15 * kappa;
        let e = joint_error(&own.q, q);
        prop_assert!(e < tol, "own branch off by {} rad (tolerance {})", e, tol);
    }
    // One-branch solving agrees with the all-branch solve.
    let one = target.solve_branch(arm, alpha, own.branch);
    prop_assert!(joint_error(&one.q, &own.q) < 1e-12);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn presets_round_trip(q in joints(), which in 0usize..3) {
        let arm = preset(PRESET_NAMES[which]).unwrap();
        check(&arm, &q)?;
    }

    #[test]
    fn random_srs_arms_round_trip(arm in srs_arm(), q in joints()) {
        check(&arm, &q)?;
    }
}
