//! Mesh and point-cloud clearance against brute force over every triangle and every point
//! (`util::geometry`, which shares no code with the library): the value to 1e-9 m, the closest
//! points (the reported link point and the obstacle point behind it along the normal), and the
//! sign inside closed meshes, on random open and closed meshes, random clouds and random link
//! poses (proptest). Influence pruning never changes a pair within it; nor do the nearest-
//! primitive hints the resolver keeps, nor the bounded search of the least clearance.

use elbowroom::math::{Pose, Real, Vec3};
use elbowroom::world::{
    Link, LinkCapsule, LinkCapsules, NearestHints, Obstacle, ObstacleShape, PairClearance, Scene,
    clearance, hinted_clearance_into, min_clearance,
};
use proptest::prelude::*;

use crate::util::Rng;
use crate::util::geometry::{
    capsule_obstacle_clearance, closed_mesh, point_triangle_distance, winding_number,
};
use crate::util::scenes::closed_blob;

/// Agreement with brute force, metres.
const TOL: Real = 1e-9;

/// A random triangle soup: `n` triangles of about `size` metres in a box of `spread` metres.
fn soup(rng: &mut Rng, n: usize, size: Real, spread: Real) -> ObstacleShape {
    let mut vertices = Vec::new();
    let mut indices = Vec::new();
    for k in 0..n {
        let c = Vec3::new(
            rng.range(-spread, spread),
            rng.range(-spread, spread),
            rng.range(-spread, spread),
        );
        for _ in 0..3 {
            vertices.push(c + rng.direction() * size * rng.range(0.2, 1.0));
        }
        let b = 3 * k as u32;
        indices.push([b, b + 1, b + 2]);
    }
    ObstacleShape::TriMesh { vertices, indices }
}

/// A bumpy height field of `n × n` quads over a `2 size` square (an open surface).
fn terrain(rng: &mut Rng, n: usize, size: Real) -> ObstacleShape {
    let step = 2.0 * size / n as Real;
    let mut vertices = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            vertices.push(Vec3::new(
                -size + step * i as Real,
                -size + step * j as Real,
                0.2 * size * rng.range(-1.0, 1.0),
            ));
        }
    }
    let at = |i: usize, j: usize| (i * (n + 1) + j) as u32;
    let mut indices = Vec::new();
    for i in 0..n {
        for j in 0..n {
            indices.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            indices.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    ObstacleShape::TriMesh { vertices, indices }
}

/// The pair of the upper arm and obstacle 0 (the other links far away), all influence.
fn upper_arm_pair(scene: &Scene, c: LinkCapsule) -> Option<PairClearance> {
    let far = LinkCapsule {
        a: Vec3::repeat(1e3),
        b: Vec3::repeat(1e3),
        radius: 0.01,
    };
    let links = LinkCapsules {
        links: [c, far, far],
    };
    clearance(scene, &links, Real::INFINITY)
        .pairs
        .iter()
        .find(|p| p.link == Link::UpperArm && p.obstacle == 0)
        .copied()
}

/// Shape-frame coordinates of a world point.
fn local(o: &Obstacle, p: &Vec3) -> Vec3 {
    (o.world_from_shape.inverse() * nalgebra::Point3::from(*p)).coords
}

/// Checks one link against one mesh obstacle; returns whether the link was inside.
fn check_mesh(o: &Obstacle, c: LinkCapsule) -> Result<bool, TestCaseError> {
    let ObstacleShape::TriMesh { vertices, indices } = &o.shape else {
        unreachable!()
    };
    let scene = Scene::from_obstacles([o.clone()]).unwrap();
    let got = upper_arm_pair(&scene, c).expect("infinite influence reports every pair");
    let la = local(o, &c.a);
    let want = capsule_obstacle_clearance(&c.a, &c.b, c.radius, o);
    // The brute-force distance to the surface, whichever side the core is on.
    let d = (want + c.radius).abs();
    let closed = closed_mesh(indices);
    prop_assert_eq!(scene.mesh_is_closed(0), Some(closed));
    let inside = closed && d > 1e-9 && winding_number(&la, vertices, indices) > 0.5;
    prop_assert!(
        (got.value - want).abs() <= TOL,
        "value {} vs brute force {} (distance {}, closed {}, inside {})",
        got.value,
        want,
        d,
        closed,
        inside
    );
    if inside {
        prop_assert!(got.value < -c.radius, "inside a closed mesh is penetration");
    }
    if d > 1e-9 {
        // The link point is the core point at t, and it is as far from the mesh as reported.
        prop_assert!((got.point - c.point_at(got.t)).norm() <= 1e-12);
        let lp = local(o, &got.point);
        let at_point = indices
            .iter()
            .map(|ix| point_triangle_distance(&lp, &ix.map(|i| vertices[i as usize])))
            .fold(Real::INFINITY, Real::min);
        prop_assert!((at_point - d).abs() <= TOL, "link point {at_point} vs {d}");
        // Back along the normal by |value + r| lies a point of the surface.
        prop_assert!((got.normal.norm() - 1.0).abs() <= 1e-12);
        let witness = got.point - got.normal * (got.value + c.radius);
        let lw = local(o, &witness);
        let off = indices
            .iter()
            .map(|ix| point_triangle_distance(&lw, &ix.map(|i| vertices[i as usize])))
            .fold(Real::INFINITY, Real::min);
        prop_assert!(off <= TOL, "obstacle witness {off} m off the surface");
    }
    Ok(inside)
}

/// A random link segment of up to `len` metres whose middle is within `reach` of `centre`.
fn segment_near(rng: &mut Rng, centre: Vec3, reach: Real, len: Real) -> LinkCapsule {
    let m = centre + rng.direction() * rng.range(0.0, reach);
    let h = rng.direction() * rng.range(0.0, len) * 0.5;
    LinkCapsule {
        a: m - h,
        b: m + h,
        radius: rng.range(0.01, 0.08),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn mesh_clearance_equals_brute_force_over_every_triangle(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let pose = Pose::from_parts(
            (rng.direction() * rng.range(0.0, 0.5)).into(),
            rng.rotation(),
        );
        let (kind, n, size) = (rng.below(3), rng.below(60), rng.range(0.1, 0.4));
        let shape = match kind {
            0 => soup(&mut rng, 1 + n, 0.1, 0.3),
            1 => terrain(&mut rng, 1 + n % 8, 0.4),
            _ => closed_blob(&mut rng, size, n % 3),
        };
        let o = Obstacle::new("mesh", shape, pose);
        let centre = pose.translation.vector;
        for _ in 0..12 {
            let c = segment_near(&mut rng, centre, 0.6, 0.6);
            check_mesh(&o, c)?;
        }
    }

    #[test]
    fn cloud_clearance_equals_brute_force_over_every_point(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let pose = Pose::from_parts(
            (rng.direction() * rng.range(0.0, 0.5)).into(),
            rng.rotation(),
        );
        // A quarter of the clouds in the world frame already (read in place by the scene).
        let pose = if rng.below(4) == 0 { Pose::identity() } else { pose };
        let n = 1 + rng.below(400);
        let points: Vec<Vec3> = (0..n).map(|_| rng.direction() * rng.range(0.0, 0.4)).collect();
        let radius = rng.range(0.001, 0.03);
        let o = Obstacle::new("cloud", ObstacleShape::PointCloud { points: points.clone(), radius }, pose);
        let scene = Scene::from_obstacles([o.clone()]).unwrap();
        for _ in 0..12 {
            let c = segment_near(&mut rng, pose.translation.vector, 0.6, 0.6);
            let got = upper_arm_pair(&scene, c).unwrap();
            let want = capsule_obstacle_clearance(&c.a, &c.b, c.radius, &o);
            prop_assert!((got.value - want).abs() <= TOL, "{} vs {}", got.value, want);
            // The witness behind the link point is a point of the cloud, ρ inside its ball.
            let witness = got.point - got.normal * (got.value + c.radius + radius);
            let lw = local(&o, &witness);
            let off = points.iter().map(|p| (p - lw).norm()).fold(Real::INFINITY, Real::min);
            prop_assert!(off <= TOL, "witness {off} m from every point");
        }
    }
}

#[test]
fn links_inside_closed_meshes_are_found_and_measured() {
    // Enough cases to see links wholly inside, wholly outside, and crossing the surface.
    let mut rng = Rng::new(0x3E5_0001);
    let (mut inside, mut total) = (0, 0);
    for _ in 0..16 {
        let size = rng.range(0.2, 0.5);
        let pose = Pose::from_parts((rng.direction() * 0.3).into(), rng.rotation());
        let levels = 1 + rng.below(2);
        let o = Obstacle::new("blob", closed_blob(&mut rng, size, levels), pose);
        for _ in 0..10 {
            let c = segment_near(&mut rng, pose.translation.vector, size, size * 0.6);
            if check_mesh(&o, c).unwrap() {
                inside += 1;
            }
            total += 1;
        }
    }
    assert!(
        inside * 5 > total && inside * 10 < 9 * total,
        "{inside} of {total}"
    );
}

#[test]
fn influence_pruning_keeps_every_mesh_and_cloud_pair_within_it() {
    let mut rng = Rng::new(0x3E5_0002);
    for round in 0..30 {
        let obstacles = vec![
            Obstacle::new("terrain", terrain(&mut rng, 12, 0.5), Pose::identity()),
            Obstacle::new(
                "blob",
                closed_blob(&mut rng, 0.2, 2),
                Pose::translation(0.3, 0.2, 0.3),
            ),
            Obstacle::new(
                "cloud",
                ObstacleShape::PointCloud {
                    points: (0..300).map(|_| rng.direction() * 0.3).collect(),
                    radius: 0.01,
                },
                Pose::translation(-0.3, 0.0, 0.4),
            ),
        ];
        let scene = Scene::from_obstacles(obstacles).unwrap();
        let links = LinkCapsules {
            links: std::array::from_fn(|_| segment_near(&mut rng, Vec3::zeros(), 0.8, 0.5)),
        };
        let all = clearance(&scene, &links, Real::INFINITY);
        assert_eq!(all.pairs.len(), 9);
        for influence in [0.0, 0.02, 0.1, 0.3] {
            let some = clearance(&scene, &links, influence);
            let inside: Vec<_> = all.pairs.iter().filter(|p| p.value <= influence).collect();
            assert_eq!(some.pairs.len(), inside.len(), "round {round}, {influence}");
            for (p, q) in some.pairs.iter().zip(inside) {
                assert_eq!((p.link, p.obstacle), (q.link, q.obstacle));
                assert_eq!(p.value, q.value);
                assert_eq!(p.normal, q.normal);
            }
            assert_eq!(some.summary.beyond_influence, 9 - some.pairs.len());
        }
    }
}

/// A scene of a random terrain, a closed blob and a cloud (and a ball: an analytic shape among
/// them), placed so that random links come near all of them.
fn mixed_scene(rng: &mut Rng) -> Vec<Obstacle> {
    let n = 4 + rng.below(12);
    let terrain = terrain(rng, n, 0.5);
    let (size, levels) = (rng.range(0.1, 0.3), rng.below(3));
    let blob = closed_blob(rng, size, levels);
    let blob_pose = Pose::from_parts(Vec3::new(0.3, 0.2, 0.3).into(), rng.rotation());
    let count = 1 + rng.below(500);
    let points = (0..count)
        .map(|_| rng.direction() * rng.range(0.0, 0.3))
        .collect();
    let radius = rng.range(0.001, 0.02);
    vec![
        Obstacle::new("terrain", terrain, Pose::identity()),
        Obstacle::new("blob", blob, blob_pose),
        Obstacle::new(
            "cloud",
            ObstacleShape::PointCloud { points, radius },
            Pose::translation(-0.3, 0.0, 0.4),
        ),
        Obstacle::new(
            "ball",
            ObstacleShape::Ball { radius: 0.05 },
            Pose::translation(0.0, -0.4, 0.3),
        ),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Along a random walk of the links (small steps, as a resolver's queries make, and jumps),
    /// with the world changed under the hints now and then (stale hints), the hinted queries
    /// give exactly the pairs of the unhinted ones, and `min_clearance` exactly their minimum.
    #[test]
    fn hints_and_the_bounded_minimum_never_change_an_answer(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let mut obstacles = mixed_scene(&mut rng);
        let mut scene = Scene::from_obstacles(obstacles.clone()).unwrap();
        let mut hints = NearestHints::default();
        let mut links = LinkCapsules {
            links: std::array::from_fn(|_| segment_near(&mut rng, Vec3::zeros(), 0.8, 0.5)),
        };
        for k in 0..40 {
            if k % 13 == 12 {
                // A changed world: the same names, new shapes, so every hint is stale.
                obstacles = mixed_scene(&mut rng);
                obstacles.rotate_left(1 + rng.below(3));
                scene = Scene::from_obstacles(obstacles.clone()).unwrap();
            }
            if rng.below(5) == 0 {
                links.links = std::array::from_fn(|_| segment_near(&mut rng, Vec3::zeros(), 0.8, 0.5));
            } else {
                for l in &mut links.links {
                    l.a += rng.direction() * rng.range(0.0, 0.01);
                    l.b += rng.direction() * rng.range(0.0, 0.01);
                }
            }
            let influence = [0.02, 0.1, 0.3, Real::INFINITY][rng.below(4)];
            let want = clearance(&scene, &links, influence);
            let mut got = Vec::new();
            let summary = hinted_clearance_into(&scene, &links, &Link::ALL, influence, &mut hints, &mut got);
            prop_assert_eq!(got.len(), want.pairs.len());
            prop_assert_eq!(summary.beyond_influence, want.summary.beyond_influence);
            for (p, q) in got.iter().zip(&want.pairs) {
                prop_assert_eq!((p.link, p.obstacle), (q.link, q.obstacle));
                prop_assert_eq!(p.value, q.value, "step {}", k);
            }
            let all = clearance(&scene, &links, Real::INFINITY).summary.min.unwrap();
            let min = min_clearance(&scene, &links, &mut hints).expect("a scene with obstacles");
            prop_assert_eq!(min.value, all.value, "step {}", k);
            prop_assert_eq!((min.link, min.obstacle), (all.link, all.obstacle));
        }
        prop_assert!(min_clearance(&Scene::new(), &links, &mut hints).is_none());
    }
}
