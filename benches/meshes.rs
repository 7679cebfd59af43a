//! Large meshes and point clouds: one online resolver step of iiwa 14 along a smooth path with a
//! world holding one wavy sheet of 10³, 10⁴, 10⁵ or 10⁶ triangles (or a 10⁵-point cloud on the
//! same sheet) 5–20 cm from the nearest link over the whole path; inserting a 10⁶-triangle mesh
//! into a world; and replacing a 10⁵-point cloud by name in a world that also holds the
//! 10⁶-triangle mesh (the copy of the world a service update makes, plus the edit), also from
//! the bytes of its UpdateWorld message with the points packed or one message each.
//!
//! The sheet is a height field over a 2 m square centred under the base, with smooth relief
//! (3 cm, wavelength about 0.4 m), lifted so that the path's smallest link clearance is ~6.5 cm;
//! the setup prints the clearance range over the path, which must lie in [5, 20] cm.

use std::hint::black_box;

use prost::Message as _;

use criterion::{BatchSize, Criterion, criterion_group};
use elbowroom::kinematics::{arm_points, base_from_tool, forward_kinematics};
use elbowroom::math::{JointVector, Pose, Real, Vec3};
use elbowroom::redundancy::{Command, Outcome, Resolver, ResolverSettings};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::service::{convert, pb};
use elbowroom::world::{LinkCapsules, Obstacle, ObstacleShape, World, WorldEdit, clearance_into};

/// The relief of the sheet at (x, y), metres.
fn relief(x: Real, y: Real) -> Real {
    0.03 * ((x * 15.0).sin() * (y * 13.0).cos())
}

/// A height-field mesh of about `triangles` triangles over [−1, 1]² at height `z0 + relief`.
fn sheet(triangles: usize, z0: Real) -> ObstacleShape {
    let n = ((triangles as Real / 2.0).sqrt().round() as usize).max(1);
    let step = 2.0 / n as Real;
    let mut vertices = Vec::with_capacity((n + 1) * (n + 1));
    for i in 0..=n {
        for j in 0..=n {
            let (x, y) = (-1.0 + step * i as Real, -1.0 + step * j as Real);
            vertices.push(Vec3::new(x, y, z0 + relief(x, y)));
        }
    }
    let at = |i: usize, j: usize| (i * (n + 1) + j) as u32;
    let mut indices = Vec::with_capacity(2 * n * n);
    for i in 0..n {
        for j in 0..n {
            indices.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            indices.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    ObstacleShape::TriMesh { vertices, indices }
}

/// `count` points on the same sheet (a seeded scatter), balls of 5 mm.
fn cloud(count: usize, z0: Real, seed: u64) -> ObstacleShape {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as Real / (1u64 << 53) as Real * 2.0 - 1.0
    };
    let points = (0..count)
        .map(|_| {
            let (x, y) = (next(), next());
            Vec3::new(x, y, z0 + relief(x, y))
        })
        .collect();
    ObstacleShape::PointCloud {
        points,
        radius: 0.005,
    }
}

/// The resolver bench's smooth path (joints on slow sines around a mid configuration), with
/// the configurations.
fn smooth_path(arm: &ArmModel, n: usize, dt: Real) -> Vec<(JointVector, Pose)> {
    let mid = JointVector::from([0.2, 0.6, -0.3, -1.3, 0.4, 0.9, 0.1]);
    (0..n)
        .map(|k| {
            let t = k as Real * dt;
            let q = JointVector::from_fn(|j, _| mid[j] + 0.3 * (0.7 * t + j as Real).sin());
            (q, forward_kinematics(arm, &q))
        })
        .collect()
}

/// The smallest and largest over the path of the least link clearance to `world`.
fn clearance_range(arm: &ArmModel, world: &World, path: &[(JointVector, Pose)]) -> (Real, Real) {
    let mut buf = Vec::new();
    let (mut lo, mut hi) = (Real::INFINITY, Real::NEG_INFINITY);
    for (q, _) in path.iter().step_by(20) {
        let p = arm_points(arm, q);
        let tool = base_from_tool(arm, q).translation.vector;
        let links = LinkCapsules::from_points(arm, &p.shoulder, &p.elbow, &p.wrist, &tool);
        buf.clear();
        let m = clearance_into(world.scene(), &links, Real::INFINITY, &mut buf)
            .min
            .expect("one obstacle")
            .value;
        lo = lo.min(m);
        hi = hi.max(m);
    }
    (lo, hi)
}

/// The height that puts the path's least clearance to the sheet at about 6.5 cm (meshes of
/// other resolutions follow the relief to within a centimetre).
fn sheet_height(arm: &ArmModel, path: &[(JointVector, Pose)]) -> Real {
    let probe = World::from_parts(
        vec![],
        [Obstacle::new("probe", sheet(2_000, 0.0), Pose::identity())],
    )
    .expect("the probe sheet is valid");
    let (lo, _) = clearance_range(arm, &probe, path);
    lo - 0.065
}

fn step_bench(
    c: &mut Criterion,
    name: &str,
    arm: &ArmModel,
    world: &World,
    path: &[(JointVector, Pose)],
    dt: Real,
) {
    let (lo, hi) = clearance_range(arm, world, path);
    eprintln!("{name}: link clearance over the path {lo:.3} .. {hi:.3} m");
    assert!(
        lo >= 0.05 && hi <= 0.2,
        "{name}: the sheet is not 5–20 cm from the arm ({lo} .. {hi})"
    );
    let mut r = Resolver::new(arm, ResolverSettings::default()).expect("iiwa14 is valid");
    // The whole path once, untimed (also under `cargo test --benches`, where criterion runs the
    // timed routine only once): every step of it is exact.
    for (k, (_, pose)) in path.iter().enumerate().skip(1) {
        let sol = r
            .step(world, &Command::new(*pose, dt))
            .expect("a valid command");
        assert_eq!(sol.outcome, Outcome::Ok, "{name}: step {k} of the path");
    }
    r.set_state(None);
    let (mut k, mut ok, mut total) = (0usize, 0usize, 0usize);
    c.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % path.len();
            if k == 0 {
                r.set_state(None);
            }
            let sol = r
                .step(world, &Command::new(path[k].1, dt))
                .expect("a valid command");
            total += 1;
            ok += usize::from(sol.outcome == Outcome::Ok);
            black_box(sol)
        })
    });
    // A filter that leaves this bench out leaves it at 0 of 0; the whole path above was Ok.
    eprintln!("{name}: {ok} of {total} steps Ok");
    assert_eq!(ok, total, "{name}: only {ok} of {total} steps Ok");
}

fn meshes(c: &mut Criterion) {
    let arm = preset("iiwa14").expect("the iiwa14 preset exists");
    let dt = 0.001;
    let path = smooth_path(&arm, 4000, dt);
    let z0 = sheet_height(&arm, &path);
    for (label, n) in [
        ("1e3", 1_000),
        ("1e4", 10_000),
        ("1e5", 100_000),
        ("1e6", 1_000_000),
    ] {
        let world = World::from_parts(
            vec![],
            [Obstacle::new("sheet", sheet(n, z0), Pose::identity())],
        )
        .expect("the sheet is valid");
        step_bench(
            c,
            &format!("meshes/step_mesh_{label}"),
            &arm,
            &world,
            &path,
            dt,
        );
    }
    let world = World::from_parts(
        vec![],
        [Obstacle::new(
            "scan",
            cloud(100_000, z0, 5),
            Pose::identity(),
        )],
    )
    .expect("the cloud is valid");
    step_bench(c, "meshes/step_cloud_1e5", &arm, &world, &path, dt);

    let mut g = c.benchmark_group("meshes");
    g.sample_size(10);
    let big = Obstacle::new("sheet", sheet(1_000_000, z0), Pose::identity());
    g.bench_function("insert_mesh_1e6", |b| {
        b.iter_batched(
            || WorldEdit {
                add_obstacles: vec![big.clone()],
                ..WorldEdit::default()
            },
            |edit| {
                let mut w = World::new();
                edit.apply(&mut w).expect("the sheet is valid");
                black_box(w)
            },
            BatchSize::LargeInput,
        )
    });
    let mut world = World::from_parts(
        vec![],
        [
            big.clone(),
            Obstacle::new("scan", cloud(100_000, z0, 6), Pose::identity()),
        ],
    )
    .expect("the world is valid");
    let mut seed = 7;
    g.sample_size(30);
    g.bench_function("replace_cloud_1e5", |b| {
        b.iter_batched(
            || {
                seed += 1;
                WorldEdit {
                    replace_obstacles: vec![Obstacle::new(
                        "scan",
                        cloud(100_000, z0, seed),
                        Pose::identity(),
                    )],
                    ..WorldEdit::default()
                }
            },
            |edit| {
                // What a service update does: copy the current world, edit the copy.
                let mut next = World::clone(&world);
                edit.apply(&mut next).expect("the cloud is valid");
                world = black_box(next);
            },
            BatchSize::LargeInput,
        )
    });
    // The same replacement from the bytes of its UpdateWorld message, its points packed or
    // one Vec3 message each: what the server does with it short of the transport (decode,
    // convert and check, copy the world and edit it).
    for (label, packed) in [("packed", true), ("vec3", false)] {
        g.bench_function(format!("update_message_cloud_1e5_{label}"), |b| {
            b.iter_batched(
                || {
                    seed += 1;
                    let o = Obstacle::new("scan", cloud(100_000, z0, seed), Pose::identity());
                    let mut m = convert::obstacle_out(&o);
                    if let Some(pb::obstacle::Shape::PointCloud(c)) = m.shape.as_mut()
                        && !packed
                    {
                        c.points = c
                            .xyz
                            .chunks_exact(3)
                            .map(|p| pb::Vec3 {
                                x: p[0],
                                y: p[1],
                                z: p[2],
                            })
                            .collect();
                        c.xyz.clear();
                    }
                    pb::UpdateWorldRequest {
                        world: "w".into(),
                        replace_obstacles: vec![m],
                        ..Default::default()
                    }
                    .encode_to_vec()
                },
                |bytes| {
                    let u = pb::UpdateWorldRequest::decode(&bytes[..]).expect("it was encoded");
                    let edit = convert::world_edit("", &u).expect("the message is valid");
                    let mut next = World::clone(&world);
                    edit.apply(&mut next).expect("the cloud is valid");
                    world = black_box(next);
                },
                BatchSize::LargeInput,
            )
        });
    }
    g.finish();
}

/// `meshes steps WORLD N` (WORLD one of `mesh_1e3`, `mesh_1e4`, `mesh_1e5`, `mesh_1e6`,
/// `cloud_1e5`): N resolver steps along the path, without criterion, for instruction counts
/// under callgrind (run at two N and take the difference per step, so the set-up cancels).
fn steps(world: &str, n: usize) {
    let arm = preset("iiwa14").expect("the iiwa14 preset exists");
    let dt = 0.001;
    let path = smooth_path(&arm, 4000, dt);
    let z0 = sheet_height(&arm, &path);
    let shape = match world {
        "mesh_1e3" => sheet(1_000, z0),
        "mesh_1e4" => sheet(10_000, z0),
        "mesh_1e5" => sheet(100_000, z0),
        "mesh_1e6" => sheet(1_000_000, z0),
        "cloud_1e5" => cloud(100_000, z0, 5),
        other => {
            eprintln!("meshes steps: unknown world {other:?}");
            std::process::exit(2);
        }
    };
    let world = World::from_parts(vec![], [Obstacle::new("sheet", shape, Pose::identity())])
        .expect("the sheet is valid");
    let mut r = Resolver::new(&arm, ResolverSettings::default()).expect("iiwa14 is valid");
    let mut ok = 0;
    for k in 0..n {
        let sol = r
            .step(&world, &Command::new(path[k % path.len()].1, dt))
            .expect("a valid command");
        ok += usize::from(sol.outcome == Outcome::Ok);
        black_box(sol);
    }
    eprintln!("{ok} of {n} steps Ok");
}

criterion_group!(benches, meshes);

fn main() {
    // cargo passes `--bench` to every bench; a first free argument `steps` selects the loop.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if args.first().map(String::as_str) == Some("steps") {
        match (args.get(1), args.get(2).map(|n| n.parse::<usize>())) {
            (Some(w), Some(Ok(n))) => steps(w, n),
            _ => {
                eprintln!("meshes steps WORLD N");
                std::process::exit(2);
            }
        }
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
