//! The presets' joint conventions against public robot descriptions: the iiwa presets' joint
//! values are KUKA's A1..A7 (same zeros, same directions), their limits and speeds are KUKA's,
//! and their flange is the description's flange frame. The descriptions' chains are multiplied
//! out here (origin, then rotation about the axis, joint by joint), not by the URDF loader.

use elbowroom::kinematics::forward_kinematics;
use elbowroom::math::{JointVector, PI};
use elbowroom::robot::preset;
use nalgebra::{Matrix4, Rotation3, Unit, Vector3};

use crate::util::Rng;

/// The chain `base` → `tip` of a URDF as 4×4 products, joint values in chain order.
fn chain_fk(robot: &urdf_rs::Robot, tip: &str, q: &[f64]) -> Matrix4<f64> {
    let mut chain = Vec::new();
    let mut link = tip.to_owned();
    while let Some(j) = robot.joints.iter().find(|j| j.child.link == link) {
        chain.push(j);
        link = j.parent.link.clone();
    }
    chain.reverse();
    let mut t = Matrix4::identity();
    let mut k = 0;
    for j in chain {
        let [x, y, z] = *j.origin.xyz;
        let [r, p, w] = *j.origin.rpy;
        let mut o = Rotation3::from_euler_angles(r, p, w).to_homogeneous();
        o[(0, 3)] = x;
        o[(1, 3)] = y;
        o[(2, 3)] = z;
        t *= o;
        if j.joint_type == urdf_rs::JointType::Revolute {
            let [ax, ay, az] = *j.axis.xyz;
            let axis = Unit::new_normalize(Vector3::new(ax, ay, az));
            t *= Rotation3::from_axis_angle(&axis, q[k]).to_homogeneous();
            k += 1;
        }
    }
    assert_eq!(k, q.len(), "the chain has {k} joints");
    t
}

fn check_preset_against(name: &str, file: &str) {
    let robot =
        urdf_rs::read_file(format!("{}/tests/data/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let model = preset(name).unwrap();
    // Limits and speeds: A1..A7 in order.
    let joints: Vec<_> = robot
        .joints
        .iter()
        .filter(|j| j.joint_type == urdf_rs::JointType::Revolute)
        .collect();
    for (i, j) in joints.iter().enumerate() {
        assert_eq!(j.name, format!("A{}", i + 1));
        assert!(
            (j.limit.lower - model.lower()[i]).abs() < 1e-12,
            "{name} A{} lower",
            i + 1
        );
        assert!(
            (j.limit.upper - model.upper()[i]).abs() < 1e-12,
            "{name} A{} upper",
            i + 1
        );
        assert!(
            (j.limit.velocity - model.velocity_limits()[i]).abs() < 1e-12,
            "{name} A{} speed",
            i + 1
        );
    }
    // The same joint values give the same flange pose, position and orientation.
    let mut rng = Rng::new(0xC0DE);
    for _ in 0..500 {
        let q: Vec<f64> = (0..7).map(|_| rng.range(-PI, PI)).collect();
        let want = chain_fk(&robot, "link_ee", &q);
        let q_model = model.joint_map().to_dh(&JointVector::from_column_slice(&q));
        let got = forward_kinematics(&model, &q_model).to_homogeneous();
        assert!(
            (got - want).amax() < 1e-12,
            "{name} at q = {q:?}: preset\n{got}\ndescription\n{want}"
        );
    }
}

#[test]
fn iiwa14_joints_limits_and_flange_are_kukas() {
    check_preset_against("iiwa14", "lbr_iiwa14.urdf");
}

#[test]
fn iiwa7_joints_limits_and_flange_are_kukas() {
    check_preset_against("iiwa7", "lbr_iiwa7.urdf");
}
