//! Random worlds as a user would write them (planes with normals of any length, three-point
//! planes, every obstacle kind with rotated poses), and the same world spelled for each door:
//! a TOML or JSON world file, and the gRPC messages of `PutWorld`, `UpdateWorld` and a stream's
//! `world_update`.

use std::fmt::Write as _;

use elbowroom::math::{Pose, Real, Vec3};
use elbowroom::service::pb;
use elbowroom::world::{Obstacle, ObstacleShape, PlaneSpec, World, WorldEdit};

use super::Rng;
use super::geometry::{IndependentArm, RawPlane, capsule_obstacle_clearance};

/// Every obstacle kind a world may hold, by its world-file name.
pub(crate) const OBSTACLE_KINDS: [&str; 8] = [
    "ball",
    "cuboid",
    "capsule",
    "cylinder",
    "convex_hull",
    "tri_mesh",
    "half_space",
    "point_cloud",
];

/// A world as the user wrote it, world frame.
#[derive(Debug, Clone, Default)]
pub(crate) struct RawWorld {
    pub(crate) planes: Vec<RawPlane>,
    pub(crate) obstacles: Vec<Obstacle>,
}

/// A random shape of kind `kind` (an index into [`OBSTACLE_KINDS`]) of about `size` metres.
pub(crate) fn random_shape(rng: &mut Rng, kind: usize, size: Real) -> ObstacleShape {
    let s = |rng: &mut Rng| size * rng.range(0.3, 1.0);
    match kind {
        0 => ObstacleShape::Ball { radius: s(rng) },
        1 => ObstacleShape::Cuboid {
            half_extents: Vec3::new(s(rng), s(rng), s(rng)),
        },
        2 => ObstacleShape::Capsule {
            half_height: s(rng),
            radius: 0.5 * s(rng),
        },
        3 => ObstacleShape::Cylinder {
            half_height: s(rng),
            radius: s(rng),
        },
        4 => ObstacleShape::ConvexHull {
            points: (0..6 + rng.below(5))
                .map(|_| rng.direction() * s(rng))
                .collect(),
        },
        5 if rng.below(2) == 0 => {
            let levels = 1 + rng.below(2);
            closed_blob(rng, size, levels)
        }
        5 => {
            // A small patch of a bumpy surface: an n × n grid of quads, two triangles each.
            let n = 1 + rng.below(3);
            let step = 2.0 * size / n as Real;
            let mut vertices = Vec::new();
            for i in 0..=n {
                for j in 0..=n {
                    vertices.push(Vec3::new(
                        -size + step * i as Real,
                        -size + step * j as Real,
                        0.3 * size * rng.range(-1.0, 1.0),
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
        6 => ObstacleShape::HalfSpace {
            // Any length: the scene normalises a half-space's normal.
            normal: rng.direction() * rng.range(0.2, 5.0),
        },
        _ => ObstacleShape::PointCloud {
            // A scanned patch: points scattered over a bumpy disc, with a small radius.
            points: (0..5 + rng.below(60))
                .map(|_| {
                    let d = rng.direction();
                    Vec3::new(d.x * size, d.y * size, 0.2 * d.z * size)
                })
                .collect(),
            radius: 0.1 * s(rng),
        },
    }
}

/// A closed, outward-oriented triangle mesh of about `size` metres: an octahedron subdivided
/// `levels` times, each vertex pushed out along its direction by a random factor (star-shaped
/// about the origin, so it bounds a solid and does not cross itself).
pub(crate) fn closed_blob(rng: &mut Rng, size: Real, levels: usize) -> ObstacleShape {
    let mut vertices = vec![
        Vec3::x(),
        -Vec3::x(),
        Vec3::y(),
        -Vec3::y(),
        Vec3::z(),
        -Vec3::z(),
    ];
    // Counter-clockwise seen from outside.
    let mut indices: Vec<[u32; 3]> = vec![
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    for _ in 0..levels {
        let mut mid = std::collections::HashMap::new();
        let mut next = Vec::new();
        for t in &indices {
            let mut m = [0u32; 3];
            for k in 0..3 {
                let (i, j) = (t[k], t[(k + 1) % 3]);
                m[k] = *mid.entry((i.min(j), i.max(j))).or_insert_with(|| {
                    vertices
                        .push(((vertices[i as usize] + vertices[j as usize]) * 0.5).normalize());
                    (vertices.len() - 1) as u32
                });
            }
            next.push([t[0], m[0], m[2]]);
            next.push([m[0], t[1], m[1]]);
            next.push([m[2], m[1], t[2]]);
            next.push([m[0], m[1], m[2]]);
        }
        indices = next;
    }
    let vertices = vertices
        .into_iter()
        .map(|v| v * size * rng.range(0.6, 1.0))
        .collect();
    ObstacleShape::TriMesh { vertices, indices }
}

impl RawWorld {
    /// A random world around configuration `q_dh` of `arm`: 0–3 planes (half with a normal of
    /// random length, half through three points; the base at least 5 cm on the safe side) and
    /// 0–6 obstacles of every kind within about 0.4 m of the links. Most scenes keep the
    /// shoulder, wrist and hand clear at `q_dh`, so that they are about the elbow.
    pub(crate) fn random_near(
        arm: &IndependentArm,
        base: &Vec3,
        q_dh: &[Real; 7],
        rng: &mut Rng,
    ) -> RawWorld {
        let pts = arm.points(q_dh);
        let on_arm = |rng: &mut Rng| {
            let i = rng.below(3);
            pts[i] + (pts[i + 1] - pts[i]) * rng.unit()
        };
        let mut planes = Vec::new();
        for _ in 0..rng.below(4) {
            let p = on_arm(rng) + rng.direction() * rng.range(0.0, 0.3);
            let u = rng.direction();
            // The unit normal pointing to the base's side.
            let u = if u.dot(&(base - p)) >= 0.0 { u } else { -u };
            let plane = if rng.below(2) == 0 {
                let scale = rng.range(0.1, 10.0);
                RawPlane::NormalOffset {
                    n: u * scale,
                    d: -scale * u.dot(&p),
                }
            } else {
                // Three points on the plane, in random order: the cross product's sign is
                // the door's job to sort out from the safe point.
                let e1 = u.cross(&rng.direction()).normalize();
                let e2 = u.cross(&e1);
                let mut corners = [
                    p + e1 * rng.range(0.05, 0.5),
                    p + e2 * rng.range(0.05, 0.5),
                    p - (e1 + e2) * rng.range(0.05, 0.5),
                ];
                if rng.below(2) == 0 {
                    corners.swap(0, 1);
                }
                let safe = if u.dot(&(Vec3::zeros() - p)) > 0.05 && rng.below(2) == 0 {
                    None
                } else {
                    Some(*base)
                };
                RawPlane::Points { p: corners, safe }
            };
            let fixed_clear = [0, 2, 3]
                .iter()
                .all(|&i| plane.signed_distance(&pts[i]) >= 0.15);
            if plane.signed_distance(base) >= 0.05 && (fixed_clear || rng.below(8) == 0) {
                planes.push(plane);
            }
        }
        let mut obstacles = Vec::new();
        for k in 0..rng.below(7) {
            let c = on_arm(rng) + rng.direction() * rng.range(0.0, 0.4);
            let pose = Pose::from_parts(c.into(), rng.rotation());
            let kind = rng.below(OBSTACLE_KINDS.len());
            let size = rng.range(0.03, 0.15);
            let mut shape = random_shape(rng, kind, size);
            if let ObstacleShape::HalfSpace { normal } = &mut shape {
                // Outward (free side) towards the base.
                let n_world = pose.rotation * *normal;
                if n_world.dot(&(base - c)) < 0.0 {
                    *normal = -*normal;
                }
            }
            let o = Obstacle::new(format!("{}{k}", OBSTACLE_KINDS[kind]), shape, pose);
            let r = arm.radii;
            let hand = capsule_obstacle_clearance(&pts[2], &pts[3], r[2], &o);
            let shoulder = capsule_obstacle_clearance(&pts[0], &pts[0], r[0], &o);
            if (hand > 0.05 && shoulder > 0.05) || rng.below(8) == 0 {
                obstacles.push(o);
            }
        }
        RawWorld { planes, obstacles }
    }

    /// The planes as the library's input values.
    pub(crate) fn plane_specs(&self) -> Vec<PlaneSpec> {
        self.planes
            .iter()
            .map(|p| match *p {
                RawPlane::NormalOffset { n, d } => PlaneSpec::NormalOffset {
                    normal: n,
                    offset: d,
                },
                RawPlane::Points { p, safe } => PlaneSpec::Points {
                    points: p,
                    safe_point: safe,
                },
            })
            .collect()
    }

    /// The world built by the library from this description.
    pub(crate) fn build(&self) -> World {
        WorldEdit::replace_all(self.plane_specs(), self.obstacles.clone())
            .into_world()
            .expect("a random world is valid")
    }

    /// The world file (TOML) of this world.
    pub(crate) fn to_toml(&self) -> String {
        let v = |x: &Vec3| format!("[{:?}, {:?}, {:?}]", x.x, x.y, x.z);
        let mut s = String::new();
        for p in &self.planes {
            s.push_str("[[plane]]\n");
            match p {
                RawPlane::NormalOffset { n, d } => {
                    writeln!(s, "normal = {}\noffset = {d:?}", v(n)).unwrap();
                }
                RawPlane::Points { p, safe } => {
                    writeln!(s, "points = [{}, {}, {}]", v(&p[0]), v(&p[1]), v(&p[2])).unwrap();
                    if let Some(sp) = safe {
                        writeln!(s, "safe_point = {}", v(sp)).unwrap();
                    }
                }
            }
        }
        for o in &self.obstacles {
            let t = o.world_from_shape.translation.vector;
            let q = o.world_from_shape.rotation.coords;
            writeln!(
                s,
                "[[obstacle]]\nname = {:?}\npose = {{ xyz = {}, quat_xyzw = [{:?}, {:?}, {:?}, {:?}] }}",
                o.name,
                v(&t),
                q[0],
                q[1],
                q[2],
                q[3]
            )
            .unwrap();
            let list = |ps: &[Vec3]| ps.iter().map(v).collect::<Vec<_>>().join(", ");
            match &o.shape {
                ObstacleShape::Ball { radius } => {
                    writeln!(s, "shape = \"ball\"\nradius = {radius:?}").unwrap()
                }
                ObstacleShape::Cuboid { half_extents } => {
                    writeln!(s, "shape = \"cuboid\"\nhalf_extents = {}", v(half_extents)).unwrap()
                }
                ObstacleShape::Capsule {
                    half_height,
                    radius,
                } => writeln!(
                    s,
                    "shape = \"capsule\"\nhalf_height = {half_height:?}\nradius = {radius:?}"
                )
                .unwrap(),
                ObstacleShape::Cylinder {
                    half_height,
                    radius,
                } => writeln!(
                    s,
                    "shape = \"cylinder\"\nhalf_height = {half_height:?}\nradius = {radius:?}"
                )
                .unwrap(),
                ObstacleShape::ConvexHull { points } => {
                    writeln!(s, "shape = \"convex_hull\"\npoints = [{}]", list(points)).unwrap()
                }
                ObstacleShape::TriMesh { vertices, indices } => {
                    let ix: Vec<String> = indices
                        .iter()
                        .map(|t| format!("[{}, {}, {}]", t[0], t[1], t[2]))
                        .collect();
                    writeln!(
                        s,
                        "shape = \"tri_mesh\"\nvertices = [{}]\nindices = [{}]",
                        list(vertices),
                        ix.join(", ")
                    )
                    .unwrap()
                }
                ObstacleShape::HalfSpace { normal } => {
                    writeln!(s, "shape = \"half_space\"\nnormal = {}", v(normal)).unwrap()
                }
                ObstacleShape::PointCloud { points, radius } => writeln!(
                    s,
                    "shape = \"point_cloud\"\npoints = [{}]\nradius = {radius:?}",
                    list(points)
                )
                .unwrap(),
            }
        }
        s
    }

    /// The world file (JSON) of this world, the same document as [`RawWorld::to_toml`].
    pub(crate) fn to_json(&self) -> String {
        let doc: toml::Table = toml::from_str(&self.to_toml()).expect("our TOML parses");
        serde_json::to_string(&doc).expect("a TOML table is JSON")
    }

    /// The planes as messages.
    pub(crate) fn pb_planes(&self) -> Vec<pb::Plane> {
        self.planes
            .iter()
            .map(|p| match p {
                RawPlane::NormalOffset { n, d } => pb::Plane {
                    normal: Some(pb_vec(n)),
                    offset: *d,
                    ..Default::default()
                },
                RawPlane::Points { p, safe } => pb::Plane {
                    points: p.iter().map(pb_vec).collect(),
                    safe_point: safe.as_ref().map(pb_vec),
                    ..Default::default()
                },
            })
            .collect()
    }

    /// The obstacles as messages, points packed (the form GetWorld returns).
    pub(crate) fn pb_obstacles(&self) -> Vec<pb::Obstacle> {
        self.obstacles.iter().map(pb_obstacle).collect()
    }

    /// The obstacles as messages, points as one `Vec3` message each.
    pub(crate) fn pb_obstacles_vec3(&self) -> Vec<pb::Obstacle> {
        self.obstacles.iter().map(pb_obstacle_vec3).collect()
    }
}

/// A vector as a message.
pub(crate) fn pb_vec(v: &Vec3) -> pb::Vec3 {
    pb::Vec3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// A pose as a message.
pub(crate) fn pb_pose(p: &Pose) -> pb::Pose {
    let q = p.rotation.coords;
    pb::Pose {
        translation: Some(pb_vec(&p.translation.vector)),
        rotation: Some(pb::Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    }
}

/// An obstacle as a message with its points packed (`xyz`: x0, y0, z0, x1, …), written here
/// from the proto's documentation (not with the service's own conversion).
pub(crate) fn pb_obstacle(o: &Obstacle) -> pb::Obstacle {
    use pb::obstacle::Shape;
    let pack = |ps: &mut Vec<pb::Vec3>| -> Vec<Real> {
        std::mem::take(ps)
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .collect()
    };
    let mut m = pb_obstacle_vec3(o);
    match m.shape.as_mut() {
        Some(Shape::ConvexHull(h)) => h.xyz = pack(&mut h.points),
        Some(Shape::TriMesh(t)) => t.xyz = pack(&mut t.vertices),
        Some(Shape::PointCloud(c)) => c.xyz = pack(&mut c.points),
        _ => {}
    }
    m
}

/// An obstacle as a message with one `Vec3` message a point, written here from the proto's
/// documentation (not with the service's own conversion).
pub(crate) fn pb_obstacle_vec3(o: &Obstacle) -> pb::Obstacle {
    use pb::obstacle::{self as po, Shape};
    let shape = match &o.shape {
        ObstacleShape::Ball { radius } => Shape::Ball(po::Ball { radius: *radius }),
        ObstacleShape::Cuboid { half_extents } => Shape::Cuboid(po::Cuboid {
            half_extents: Some(pb_vec(half_extents)),
        }),
        ObstacleShape::Capsule {
            half_height,
            radius,
        } => Shape::Capsule(po::Capsule {
            half_height: *half_height,
            radius: *radius,
        }),
        ObstacleShape::Cylinder {
            half_height,
            radius,
        } => Shape::Cylinder(po::Cylinder {
            half_height: *half_height,
            radius: *radius,
        }),
        ObstacleShape::ConvexHull { points } => Shape::ConvexHull(po::ConvexHull {
            points: points.iter().map(pb_vec).collect(),
            xyz: Vec::new(),
        }),
        ObstacleShape::TriMesh { vertices, indices } => Shape::TriMesh(po::TriMesh {
            vertices: vertices.iter().map(pb_vec).collect(),
            indices: indices.iter().flat_map(|t| *t).collect(),
            xyz: Vec::new(),
        }),
        ObstacleShape::HalfSpace { normal } => Shape::HalfSpace(po::HalfSpace {
            normal: Some(pb_vec(normal)),
        }),
        ObstacleShape::PointCloud { points, radius } => Shape::PointCloud(po::PointCloud {
            points: points.iter().map(pb_vec).collect(),
            radius: *radius,
            xyz: Vec::new(),
        }),
    };
    pb::Obstacle {
        name: o.name.clone(),
        world_from_shape: Some(pb_pose(&o.world_from_shape)),
        shape: Some(shape),
    }
}
