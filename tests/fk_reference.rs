//! FK of the paper's arm against `tests/data/fk_reference_paper_arm.csv` (roboticstoolbox-python,
//! cross-checked with pinocchio, ikpy and the `k` crate; see shared/data/README.md).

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
