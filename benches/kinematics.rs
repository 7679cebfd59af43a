//! Kinematics benches: FK, IK on one branch and on all eight, α_E of a configuration, the
//! augmented Jacobian; and, in the same run, the `k` crate's FK and numerical IK on the same
//! targets for the ratio (`python3 benches/summary.py` prints the table).
//!
//! Pool: 128 configurations drawn uniformly from [−π, π]^7 (seed 7) on the iiwa 14, cycled.

use std::hint::black_box;

use k::InverseKinematicsSolver as _;

use criterion::{Criterion, criterion_group, criterion_main};
use elbowroom::kinematics::{
    augmented_jacobian, elbow_angle, forward_kinematics, solve_ik, solve_ik_branch,
};
use elbowroom::math::Pose;
use elbowroom::robot::{ArmModel, preset};

mod common;

use common::{POOL, pool};

/// The same arm as a `k` chain: joint i turns about z after the fixed `Tz(d) Rx(α)` of link i−1.
fn k_chain(arm: &ArmModel) -> k::SerialChain<f64> {
    use k::nalgebra as kna;
    let dh = arm.spec().dh;
    let mut nodes = Vec::new();
    for i in 0..7 {
        let (d, alpha) = if i == 0 {
            (0.0, 0.0)
        } else {
            (dh[i - 1].d, dh[i - 1].alpha)
        };
        let node = k::NodeBuilder::new()
            .name(&format!("j{}", i + 1))
            .translation(kna::Translation3::new(0.0, 0.0, d))
            .rotation(kna::UnitQuaternion::from_euler_angles(alpha, 0.0, 0.0))
            .joint_type(k::JointType::Rotational {
                axis: kna::Vector3::z_axis(),
            })
            .into_node();
        nodes.push(node);
    }
    let flange = k::NodeBuilder::new()
        .name("flange")
        .translation(kna::Translation3::new(0.0, 0.0, dh[6].d))
        .joint_type(k::JointType::Fixed)
        .into_node();
    for i in 1..7 {
        nodes[i].set_parent(&nodes[i - 1]);
    }
    flange.set_parent(&nodes[6]);
    k::SerialChain::from_end(&flange)
}

fn to_k(p: &Pose) -> k::nalgebra::Isometry3<f64> {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    k::nalgebra::Isometry3::from_parts(
        k::nalgebra::Translation3::new(t.x, t.y, t.z),
        k::nalgebra::UnitQuaternion::from_quaternion(k::nalgebra::Quaternion::new(
            q.w, q.i, q.j, q.k,
        )),
    )
}

fn kinematics(c: &mut Criterion) {
    let arm = preset("iiwa14").unwrap();
    let p = pool(&arm);
    let mut g = c.benchmark_group("kinematics");
    let mut i = 0;
    g.bench_function("fk", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(forward_kinematics(&arm, black_box(&p.q[i])))
        })
    });
    g.bench_function("ik_one_branch", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(solve_ik_branch(
                &arm,
                black_box(&p.pose[i]),
                p.alpha[i],
                p.branch[i],
            ))
        })
    });
    g.bench_function("ik_all_eight", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(solve_ik(&arm, black_box(&p.pose[i]), p.alpha[i]))
        })
    });
    g.bench_function("elbow_angle", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(elbow_angle(&arm, black_box(&p.q[i])))
        })
    });
    g.bench_function("jacobian", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(augmented_jacobian(&arm, black_box(&p.q[i])))
        })
    });

    // The peer: `k` 0.32 on the same arm and targets.
    let chain = k_chain(&arm);
    let k_targets: Vec<_> = p.pose.iter().map(to_k).collect();
    {
        // Same model: k's FK agrees with ours on the pool.
        for (q, t) in p.q.iter().zip(&p.pose) {
            chain.set_joint_positions_unchecked(q.as_slice());
            let e = chain.end_transform();
            let d = (e.translation.vector - to_k(t).translation.vector).norm();
            assert!(d < 1e-12, "k chain differs from the model by {d} m");
        }
    }
    g.bench_function("k_fk", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            chain.set_joint_positions_unchecked(black_box(p.q[i].as_slice()));
            black_box(chain.end_transform())
        })
    });
    // k's Jacobian IK, warm-started 0.1 rad from the answer as in a tracking loop, to 1e-6 m
    // and 1e-6 rad (our closed form is exact to ~1e-12). Misses are counted below.
    let solver = k::JacobianIkSolver::new(1e-6, 1e-6, 0.5, 100);
    let starts: Vec<Vec<f64>> =
        p.q.iter()
            .map(|q| q.iter().map(|v| v + 0.1).collect())
            .collect();
    let mut misses = 0usize;
    let mut tries = 0usize;
    g.bench_function("k_ik_warm", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            chain.set_joint_positions_unchecked(&starts[i]);
            tries += 1;
            if solver.solve(&chain, black_box(&k_targets[i])).is_err() {
                misses += 1;
            }
        })
    });
    g.finish();
    eprintln!("k_ik_warm: {misses} of {tries} solves did not converge to 1e-6 within 100 steps");
}

criterion_group!(benches, kinematics);
criterion_main!(benches);
