//! FK of the paper's arm against `tests/data/fk_reference_paper_arm.csv` (roboticstoolbox-python,
//! cross-checked with pinocchio, ikpy and the `k` crate; see tests/data/README.md).

use elbowroom::kinematics::forward_kinematics;
use elbowroom::math::JointVector;
use elbowroom::robot::preset;

const TOL_POSITION: f64 = 1e-12; // metres
const TOL_ROTATION: f64 = 1e-12; // matrix entries

#[test]
fn paper_arm_matches_reference_data() {
    let text = include_str!("data/fk_reference_paper_arm.csv");
    let arm = preset("paper").unwrap();
    let mut rows = 0;
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|f| f.parse().unwrap()).collect();
        assert_eq!(v.len(), 23);
        let q = JointVector::from_column_slice(&v[..7]);
        let t = forward_kinematics(&arm, &q).to_homogeneous();
        for r in 0..4 {
            for c in 0..4 {
                let want = v[7 + 4 * r + c];
                let tol = if c == 3 { TOL_POSITION } else { TOL_ROTATION };
                assert!(
                    (t[(r, c)] - want).abs() < tol,
                    "row {rows}: T{}{} = {} vs {want}",
                    r + 1,
                    c + 1,
                    t[(r, c)]
                );
            }
        }
        rows += 1;
    }
    assert_eq!(rows, 200);
}

mod every_sign_pattern {
    //! The FK shortcuts (signs carried apart from the columns, the chain split in two halves)
    //! against the textbook product of 4×4 DH matrices, on random SRS arms of all 64 twist-sign
    //! patterns: the reference data above covers only the paper's.

    use crate::util::{joints, srs_arm};
    use elbowroom::kinematics::{arm_points, forward_kinematics, joint_frames};
    use elbowroom::math::{JointVector, rot_x, rot_z};
    use elbowroom::robot::ArmModel;
    use nalgebra::Matrix4;
    use proptest::prelude::*;

    fn dh_frames(model: &ArmModel, q: &JointVector) -> [Matrix4<f64>; 8] {
        let mut out = [Matrix4::identity(); 8];
        for (i, row) in model.spec().dh.iter().enumerate() {
            let mut a = Matrix4::identity();
            a.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(rot_z(q[i]) * rot_x(row.alpha)));
            a[(2, 3)] = row.d;
            out[i + 1] = out[i] * a;
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn fk_matches_the_plain_dh_product(arm in srs_arm(), q in joints()) {
            let want = dh_frames(&arm, &q);
            let fk = forward_kinematics(&arm, &q).to_homogeneous();
            prop_assert!((fk - want[7]).abs().max() < 1e-14, "{}", arm.name());
            let frames = joint_frames(&arm, &q);
            for i in 0..8 {
                prop_assert!((frames[i].to_homogeneous() - want[i]).abs().max() < 1e-14);
            }
            let p = arm_points(&arm, &q);
            let at = |i: usize| want[i].fixed_view::<3, 1>(0, 3).into_owned();
            for (got, i) in [(p.shoulder, 1), (p.elbow, 3), (p.wrist, 5), (p.flange, 7)] {
                prop_assert!((got - at(i)).norm() < 1e-14, "point of frame {}", i);
            }
        }
    }
}
