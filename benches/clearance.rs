//! Clearance and α-slope of the iiwa 14's three link capsules against scenes of 16 and 64 mixed
//! obstacles, and the cost of one link–obstacle pair per shape kind.
//!
//! A seeded pool of 128 arm poses (elbow circle, α, tool point) is cycled; scenes are built
//! outside the timed loop.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use elbowroom::kinematics::{
    ElbowCircle, arm_points, base_from_tool, elbow_circle, forward_kinematics,
};
use elbowroom::math::{JointVector, PI, Real, Vec3, pose_from_xyz_rpy};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{
    LinkCapsules, Obstacle, ObstacleShape, Scene, clearance_and_slope_into, clearance_into,
};

/// A small deterministic generator, so every run times the same inputs.
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> Real {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as Real / (1u64 << 53) as Real
    }
    fn uniform(&mut self, lo: Real, hi: Real) -> Real {
        lo + (hi - lo) * self.next()
    }
    fn vec(&mut self, s: Real) -> Vec3 {
        Vec3::new(
            self.uniform(-s, s),
            self.uniform(-s, s),
            self.uniform(-s, s),
        )
    }
}

/// One pose of the pool: the circle, α on it and the tool point (base frame).
struct Sample {
    circle: ElbowCircle,
    alpha: Real,
    tool: Vec3,
    elbow: Vec3,
}

fn pool(model: &ArmModel, rng: &mut Lcg) -> Vec<Sample> {
    let mut out = Vec::new();
    while out.len() < 128 {
        let q = JointVector::from_fn(|_, _| rng.uniform(-2.0, 2.0));
        let Ok(circle) = elbow_circle(model, &forward_kinematics(model, &q)) else {
            continue;
        };
        out.push(Sample {
            circle,
            alpha: rng.uniform(-PI, PI),
            tool: base_from_tool(model, &q).translation.vector,
            elbow: arm_points(model, &q).elbow,
        });
    }
    out
}

fn shape(kind: usize, rng: &mut Lcg) -> ObstacleShape {
    match kind % 6 {
        0 => ObstacleShape::Ball {
            radius: rng.uniform(0.03, 0.1),
        },
        1 => ObstacleShape::Capsule {
            half_height: rng.uniform(0.05, 0.2),
            radius: rng.uniform(0.03, 0.08),
        },
        2 => ObstacleShape::Cuboid {
            half_extents: Vec3::new(
                rng.uniform(0.03, 0.12),
                rng.uniform(0.03, 0.12),
                rng.uniform(0.03, 0.12),
            ),
        },
        3 => ObstacleShape::Cylinder {
            half_height: rng.uniform(0.05, 0.15),
            radius: rng.uniform(0.03, 0.08),
        },
        4 => ObstacleShape::ConvexHull {
            points: (0..16).map(|_| rng.vec(0.1)).collect(),
        },
        _ => ObstacleShape::HalfSpace {
            normal: Vec3::new(rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), 1.0),
        },
    }
}

/// `n` obstacles spread over the arm's workspace (a 1.6 m cube around the shoulder), one
/// floor 0.5 m below the base and the rest mixed.
fn scene(model: &ArmModel, n: usize, rng: &mut Lcg) -> Scene {
    let mut s = Scene::new();
    s.add(Obstacle::new(
        "floor",
        ObstacleShape::HalfSpace { normal: Vec3::z() },
        pose_from_xyz_rpy([0.0, 0.0, -0.5], [0.0; 3]),
    ))
    .expect("a floor is valid");
    let centre = model.shoulder();
    let mut k = 0;
    while s.len() < n {
        let p = centre + rng.vec(0.8);
        let pose = pose_from_xyz_rpy(p.into(), rng.vec(PI).into());
        k += 1;
        // Half-spaces beyond the floor would swamp the scene; use the slot for a ball.
        let kind = if k % 6 == 5 { 0 } else { k };
        let _ = s.add(Obstacle::new("o", shape(kind, rng), pose));
    }
    s
}

fn bench(c: &mut Criterion) {
    let model = preset("iiwa14").expect("the iiwa14 preset exists");
    let mut rng = Lcg(42);
    let samples = pool(&model, &mut rng);
    for n in [16, 64] {
        let scene = scene(&model, n, &mut rng);
        for (label, influence) in [("influence_0.2", 0.2), ("influence_inf", Real::INFINITY)] {
            let mut buf = Vec::with_capacity(3 * n);
            let mut i = 0;
            c.bench_function(&format!("clearance_and_slope/{n}/{label}"), |b| {
                b.iter(|| {
                    let s = &samples[i % samples.len()];
                    i += 1;
                    buf.clear();
                    black_box(clearance_and_slope_into(
                        &scene,
                        &model,
                        &s.circle,
                        black_box(s.alpha),
                        &s.tool,
                        influence,
                        &mut buf,
                    ))
                })
            });
        }
    }
    // One pair per shape kind: the capsule pool against a lone obstacle near the arm.
    let kinds = [
        "ball",
        "capsule",
        "cuboid",
        "cylinder",
        "convex_hull",
        "half_space",
    ];
    for (kind, name) in kinds.iter().enumerate() {
        let mut s = Scene::new();
        let at = model.shoulder() + Vec3::new(0.3, 0.2, 0.1);
        s.add(Obstacle::new(
            *name,
            shape(kind, &mut rng),
            pose_from_xyz_rpy(at.into(), [0.3, 0.2, 0.1]),
        ))
        .expect("benchmark shapes are valid");
        let links: Vec<LinkCapsules> = samples
            .iter()
            .map(|p| {
                LinkCapsules::from_points(
                    &model,
                    &p.circle.shoulder,
                    &p.elbow,
                    &p.circle.wrist,
                    &p.tool,
                )
            })
            .collect();
        let mut buf = Vec::with_capacity(3);
        let mut i = 0;
        c.bench_function(&format!("three_links_vs/{name}"), |b| {
            b.iter(|| {
                let l = &links[i % links.len()];
                i += 1;
                buf.clear();
                black_box(clearance_into(&s, l, Real::INFINITY, &mut buf))
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
