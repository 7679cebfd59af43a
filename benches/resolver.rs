//! Resolver benches: plane arcs, joint-limit arcs on all branches, a full online step with 0, 16
//! and 64 obstacles, and a 1000-waypoint path. The QP alone is in `benches/qp.rs`.
//!
//! Pools: 128 reachable iiwa 14 poses from configurations inside the joint limits (seed 11),
//! cycled; the online steps follow a smooth path so the session state stays meaningful.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use elbowroom::kinematics::{IkTarget, forward_kinematics};
use elbowroom::math::{JointVector, Pose, Vec3};
use elbowroom::redundancy::{
    Command, JointLimitSettings, PathSettings, Plane, Resolver, ResolverSettings,
    joint_limit_arcs_all, plan_path, plane_safe_arcs,
};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{Obstacle, ObstacleShape, World};
use rand::{RngExt, SeedableRng, rngs::StdRng};

const POOL: usize = 128;

fn limited_q(arm: &ArmModel, rng: &mut StdRng) -> JointVector {
    JointVector::from_fn(|j, _| rng.random_range(arm.lower()[j] * 0.8..arm.upper()[j] * 0.8))
}

/// A smooth path: joints moving on slow sines around a mid configuration, FK'd.
fn smooth_path(arm: &ArmModel, n: usize, dt: f64) -> Vec<Pose> {
    let mid = JointVector::from([0.2, 0.6, -0.3, -1.3, 0.4, 0.9, 0.1]);
    (0..n)
        .map(|k| {
            let t = k as f64 * dt;
            let q = JointVector::from_fn(|j, _| mid[j] + 0.3 * (0.7 * t + j as f64).sin());
            forward_kinematics(arm, &q)
        })
        .collect()
}

/// `count` obstacles (balls and boxes) scattered around the workspace but away from the path.
fn world_with(count: usize, rng: &mut StdRng) -> World {
    let mut w = World::new();
    w.set_planes(vec![Plane::new(Vec3::z(), 0.0).unwrap()]);
    for i in 0..count {
        let p = Vec3::new(
            rng.random_range(-1.2..1.2),
            rng.random_range(-1.2..1.2),
            rng.random_range(0.1..1.4),
        );
        // Keep the obstacles out of the arm's immediate reach so steps stay Ok.
        let p = if p.norm() < 1.0 {
            p.normalize() * 1.0
        } else {
            p
        };
        let shape = if i % 2 == 0 {
            ObstacleShape::Ball { radius: 0.05 }
        } else {
            ObstacleShape::Cuboid {
                half_extents: Vec3::new(0.05, 0.04, 0.03),
            }
        };
        w.add_obstacle(Obstacle::new(
            format!("o{i}"),
            shape,
            Pose::translation(p.x, p.y, p.z),
        ))
        .unwrap();
    }
    w
}

fn resolver(c: &mut Criterion) {
    let arm = preset("iiwa14").unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    let targets: Vec<IkTarget> = (0..POOL)
        .map(|_| {
            IkTarget::new(&arm, &forward_kinematics(&arm, &limited_q(&arm, &mut rng))).unwrap()
        })
        .collect();
    let planes = vec![
        Plane::new(Vec3::new(1.0, 0.2, 0.1), 0.6).unwrap(),
        Plane::new(Vec3::new(-0.3, 1.0, 0.2), 0.7).unwrap(),
        Plane::new(Vec3::z(), 0.3).unwrap(),
    ];
    let mut g = c.benchmark_group("resolver");
    let mut i = 0;
    g.bench_function("plane_arcs_3_planes", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            let t = &targets[i];
            black_box(plane_safe_arcs(
                &arm,
                &t.circle,
                t.circle.wrist,
                black_box(&planes),
                0.02,
            ))
        })
    });
    let js = JointLimitSettings::default();
    g.bench_function("joint_limit_arcs_8_branches", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(joint_limit_arcs_all(&arm, black_box(&targets[i]), &js))
        })
    });

    let dt = 0.001;
    let path = smooth_path(&arm, 4000, dt);
    for count in [0usize, 16, 64] {
        let world = world_with(count, &mut rng);
        let mut r = Resolver::new(&arm, ResolverSettings::default()).unwrap();
        // The whole path once, untimed (also under `cargo test --benches`, where criterion runs
        // the timed routine only once): every step of it is exact.
        for (k, pose) in path.iter().enumerate().skip(1) {
            let sol = r.step(&world, &Command::new(*pose, dt)).unwrap();
            assert_eq!(
                sol.outcome,
                elbowroom::redundancy::Outcome::Ok,
                "step_{count}_obstacles: step {k} of the path"
            );
        }
        r.set_state(None);
        let mut k = 0;
        let mut ok = 0usize;
        let mut total = 0usize;
        g.bench_function(format!("step_{count}_obstacles"), |b| {
            b.iter(|| {
                k = (k + 1) % path.len();
                if k == 0 {
                    r.set_state(None);
                }
                let sol = r
                    .step(
                        &world,
                        &Command {
                            base_from_flange: path[k],
                            dt,
                            preferred_alpha: None,
                            measured: None,
                        },
                    )
                    .unwrap();
                total += 1;
                ok += usize::from(sol.outcome == elbowroom::redundancy::Outcome::Ok);
                black_box(sol)
            })
        });
        eprintln!("step_{count}_obstacles: {ok} of {total} steps Ok");
        // The README's step figures are for a path on which every step is exact: a step that
        // was not would time a different code path.
        assert!(
            total > 0 && ok == total,
            "step_{count}_obstacles: only {ok} of {total} steps Ok"
        );
    }

    let world = world_with(0, &mut rng);
    let commands: Vec<(Pose, f64)> = smooth_path(&arm, 1000, 0.01)
        .into_iter()
        .map(|p| (p, 0.01))
        .collect();
    let settings = ResolverSettings::default();
    let ps = PathSettings::default();
    g.sample_size(10);
    g.bench_function("path_1000_waypoints", |b| {
        b.iter_batched(
            || (),
            |()| black_box(plan_path(&arm, &world, &commands, &settings, &ps, None).unwrap()),
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, resolver);
criterion_main!(benches);
