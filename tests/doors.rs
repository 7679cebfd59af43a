//! A world means the same whichever door it comes through, and nothing the product calls `OK`
//! is unsafe, checked where users meet it.
//!
//! - The independent geometry of `util::geometry` is itself checked first: its forward
//!   kinematics against the reference data, its distances against each other on shapes two of
//!   them describe (a cube as a box, as the hull of its corners and as a closed mesh).
//! - The same random worlds (planes with normals of any length and through three points, every
//!   obstacle kind, rotated poses) built from a TOML and a JSON world file, by the library, and
//!   over gRPC through `PutWorld` (points packed and one message each), `UpdateWorld` (whole,
//!   in parts, and by replacing obstacles by name), a stream's
//!   `world_update` and `serve`'s `[worlds]` files are the same world: the same unit planes
//!   (against a normalisation written here), the same obstacles, the same `SafeArcs` and the
//!   same `Resolve` answers on random poses.
//! - Streams of poses against a served instance, and `elbowroom resolve`, on random worlds near
//!   the arm: every `OK` is checked with the independent geometry, from the numbers the user
//!   wrote (not from the world the service built).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use elbowroom::kinematics::IkTarget;
use elbowroom::math::{PI, Pose, Real, Vec3};
use elbowroom::redundancy::{PlaneArcs, plane_safe_arcs};
use elbowroom::robot::{ArmModel, Catalogue};
use elbowroom::service::pb;
use elbowroom::service::pb::redundancy_client::RedundancyClient;
use elbowroom::service::pb::worlds_client::WorldsClient;
use elbowroom::service::{Limits, ServiceConfig};
use elbowroom::world::{Obstacle, ObstacleShape, World, parse_world, plane_in_base};
use nalgebra::{Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use tonic::transport::Channel;

use crate::util::Rng;
use crate::util::geometry::{
    IndependentArm, Polytope, RawPlane, capsule_obstacle_clearance, check_configuration,
};
use crate::util::scenes::{OBSTACLE_KINDS, RawWorld, pb_pose, random_shape};
use crate::util::server::{Session, TestServer, pose_cmd, spawn_serve, start};

/// Agreement of two doors' worlds and answers (metres, radians, dimensionless).
const SAME: Real = 1e-12;
/// Tolerance of the independent safety check (metres, radians).
const CHECK_TOL: Real = 1e-9;
/// The default safety distance (`ResolverSettings::default`), metres.
const SAFETY: Real = 0.02;

/// A mounted iiwa14 with a tool, so that the world → base conversion and the tool point are
/// exercised at every door (the same arm as `util::test_arms`).
const MOUNTED: &str = r#"
[[robot]]
name = "iiwa14-mounted"
preset = "iiwa14"
base = { xyz = [0.4, -0.3, 0.8], rpy = [0.3, -0.5, 1.2] }
tool = { xyz = [0.0, 0.02, 0.1], rpy = [0.0, 0.2, 0.0] }
"#;

fn catalogue() -> Catalogue {
    let mut c = Catalogue::builtin();
    c.add_toml(MOUNTED, Path::new("mounted.toml"))
        .expect("the mounted arm is valid");
    c
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("elbowroom-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

// ---------------------------------------------------------------------------------------------
// The checker, checked
// ---------------------------------------------------------------------------------------------

#[test]
fn the_independent_fk_matches_the_reference_data() {
    let text = include_str!("data/fk_reference_paper_arm.csv");
    let arm = IndependentArm::new(catalogue().get("paper").unwrap().spec());
    let mut rows = 0;
    for line in text.lines().skip(1) {
        let v: Vec<Real> = line.split(',').map(|f| f.parse().unwrap()).collect();
        let q: [Real; 7] = std::array::from_fn(|i| v[i]);
        let t = arm.flange_in_base(&arm.dh_angles(&q));
        for k in 0..16 {
            let want = v[7 + k];
            let got = t[(k / 4, k % 4)];
            assert!(
                (got - want).abs() < 1e-12,
                "row {rows}, T[{k}]: {got} vs {want}"
            );
        }
        rows += 1;
    }
    assert_eq!(rows, 200);
}

#[test]
fn the_independent_distances_agree_on_shapes_two_of_them_describe() {
    let mut rng = Rng::new(0xD00_0001);
    let h = Vec3::new(0.1, 0.2, 0.3);
    let corners: Vec<Vec3> = (0..8)
        .map(|k| {
            Vec3::new(
                if k & 1 == 0 { -h.x } else { h.x },
                if k & 2 == 0 { -h.y } else { h.y },
                if k & 4 == 0 { -h.z } else { h.z },
            )
        })
        .collect();
    // The cube's surface as 12 triangles (two per face).
    let faces: [[usize; 4]; 6] = [
        [0, 1, 3, 2],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 3, 7, 6],
        [0, 2, 6, 4],
        [1, 3, 7, 5],
    ];
    let indices: Vec<[u32; 3]> = faces
        .iter()
        .flat_map(|f| {
            [
                [f[0] as u32, f[1] as u32, f[2] as u32],
                [f[0] as u32, f[2] as u32, f[3] as u32],
            ]
        })
        .collect();
    let pose = Pose::from_parts(Translation3::new(0.3, -0.2, 0.5), rng.rotation());
    let cube = Obstacle::new("box", ObstacleShape::Cuboid { half_extents: h }, pose);
    let hull = Obstacle::new(
        "hull",
        ObstacleShape::ConvexHull {
            points: corners.clone(),
        },
        pose,
    );
    let mesh = Obstacle::new(
        "mesh",
        ObstacleShape::TriMesh {
            vertices: corners.clone(),
            indices,
        },
        pose,
    );
    let ball = Obstacle::new("ball", ObstacleShape::Ball { radius: 0.15 }, pose);
    let point_capsule = Obstacle::new(
        "capsule",
        ObstacleShape::Capsule {
            half_height: 0.0,
            radius: 0.15,
        },
        pose,
    );
    let polytope = Polytope::hull(&corners);
    for _ in 0..300 {
        let a = pose.translation.vector + rng.direction() * rng.range(0.0, 0.8);
        let b = a + rng.direction() * rng.range(0.0, 0.4);
        let r = rng.range(0.0, 0.05);
        let d_box = capsule_obstacle_clearance(&a, &b, r, &cube);
        let d_hull = capsule_obstacle_clearance(&a, &b, r, &hull);
        assert!(
            (d_box - d_hull).abs() < 1e-9,
            "box {d_box} vs hull {d_hull}"
        );
        if d_box > 0.0 {
            // Outside, the distance to a solid and to its surface are the same.
            let d_mesh = capsule_obstacle_clearance(&a, &b, r, &mesh);
            assert!(
                (d_box - d_mesh).abs() < 1e-9,
                "box {d_box} vs mesh {d_mesh}"
            );
        }
        let (d1, d2) = (
            capsule_obstacle_clearance(&a, &b, r, &ball),
            capsule_obstacle_clearance(&a, &b, r, &point_capsule),
        );
        assert!((d1 - d2).abs() < 1e-12, "ball {d1} vs capsule {d2}");
        // A point's signed distance to the hull, against the box formula written out.
        let p = (pose.inverse() * nalgebra::Point3::from(a)).coords;
        let q = p.abs() - h;
        let want = q.sup(&Vec3::zeros()).norm() + q.max().min(0.0);
        assert!((polytope.sdf(&p) - want).abs() < 1e-12);
    }
    // A cylinder by hand: above the cap, beside the wall, off the rim, inside.
    let cyl = Obstacle::new(
        "cyl",
        ObstacleShape::Cylinder {
            half_height: 0.2,
            radius: 0.1,
        },
        Pose::identity(),
    );
    let at = |x: Real, y: Real, z: Real| {
        let p = Vec3::new(x, y, z);
        capsule_obstacle_clearance(&p, &p, 0.0, &cyl)
    };
    assert!((at(0.05, 0.0, 0.5) - 0.3).abs() < 1e-12);
    assert!((at(0.0, 0.4, 0.1) - 0.3).abs() < 1e-12);
    assert!((at(0.4, 0.0, 0.6) - (0.3f64.powi(2) + 0.4f64.powi(2)).sqrt()).abs() < 1e-12);
    assert!((at(0.0, 0.0, 0.15) + 0.05).abs() < 1e-12);
    // A half-space of any normal length, and a plane of any normal length.
    let floor = Obstacle::new(
        "floor",
        ObstacleShape::HalfSpace {
            normal: Vec3::new(0.0, 0.0, 7.0),
        },
        Pose::identity(),
    );
    let p = Vec3::new(1.0, 2.0, 0.25);
    assert!((capsule_obstacle_clearance(&p, &p, 0.05, &floor) - 0.2).abs() < 1e-12);
    let plane = RawPlane::NormalOffset {
        n: Vec3::new(10.0, 1.0, 1.0),
        d: 0.2,
    };
    assert!((plane.signed_distance(&Vec3::zeros()) - 0.2 / 102f64.sqrt()).abs() < 1e-15);
}

// ---------------------------------------------------------------------------------------------
// Every door builds the same world
// ---------------------------------------------------------------------------------------------

/// A world holding every entity kind: two planes given by normals of random length (0.1–10),
/// two through three points (one naming its safe point, one leaving the world origin safe),
/// and one obstacle of each kind at a random rotated pose within a metre of the origin.
pub(crate) fn every_kind(rng: &mut Rng) -> RawWorld {
    let mut planes = Vec::new();
    for _ in 0..2 {
        let u = rng.direction();
        let s = rng.range(0.1, 10.0);
        planes.push(RawPlane::NormalOffset {
            n: u * s,
            d: s * rng.range(0.1, 1.0),
        });
    }
    for named in [true, false] {
        let u = rng.direction();
        let p = u * rng.range(0.3, 1.0);
        let e1 = u.cross(&rng.direction()).normalize();
        let e2 = u.cross(&e1);
        planes.push(RawPlane::Points {
            p: [p, p + e1 * 0.3, p + e2 * 0.4],
            safe: named.then(|| -u * rng.range(0.1, 1.0)),
        });
    }
    let obstacles = (0..OBSTACLE_KINDS.len())
        .map(|k| {
            let c = rng.direction() * rng.range(0.0, 1.0);
            let size = rng.range(0.05, 0.2);
            let shape = random_shape(rng, k, size);
            Obstacle::new(
                format!("{}-{k}", OBSTACLE_KINDS[k]),
                shape,
                Pose::from_parts(c.into(), rng.rotation()),
            )
        })
        .collect();
    RawWorld { planes, obstacles }
}

/// The unit normal and offset (metres) of a plane as a user wrote it, worked out here.
fn unit_plane(p: &RawPlane) -> (Vec3, Real) {
    match *p {
        RawPlane::NormalOffset { n, d } => (n / n.norm(), d / n.norm()),
        RawPlane::Points { p, safe } => {
            let n = (p[1] - p[0]).cross(&(p[2] - p[0])).normalize();
            let s = safe.unwrap_or_else(Vec3::zeros);
            let n = if n.dot(&(s - p[0])) > 0.0 { n } else { -n };
            (n, -n.dot(&p[0]))
        }
    }
}

/// A world from a message, decoded here (the inverse of `util::scenes::pb_obstacle`).
fn decode_geometry(g: &pb::WorldGeometry) -> (Vec<(Vec3, Real)>, Vec<pb::Obstacle>) {
    let v = |x: &Option<pb::Vec3>| {
        let x = x.as_ref().expect("set");
        Vec3::new(x.x, x.y, x.z)
    };
    let planes = g.planes.iter().map(|p| (v(&p.normal), p.offset)).collect();
    (planes, g.obstacles.clone())
}

/// `a` and `b` hold the same obstacles: equal shapes and names, poses within [`SAME`].
fn same_obstacles(a: &[pb::Obstacle], b: &[pb::Obstacle]) -> Result<(), String> {
    if a.len() != b.len() {
        return Err(format!("{} vs {} obstacles", a.len(), b.len()));
    }
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        if x.name != y.name || x.shape != y.shape {
            return Err(format!("obstacle {k}: {x:?} vs {y:?}"));
        }
        let pose = |o: &pb::Obstacle| {
            let p = o.world_from_shape.as_ref().unwrap();
            let (t, r) = (p.translation.unwrap(), p.rotation.unwrap());
            // q and −q are the same rotation.
            let s = if r.w < 0.0 { -1.0 } else { 1.0 };
            [t.x, t.y, t.z, s * r.x, s * r.y, s * r.z, s * r.w]
        };
        let (px, py) = (pose(x), pose(y));
        if px.iter().zip(&py).any(|(u, w)| (u - w).abs() > SAME) {
            return Err(format!("obstacle {k}: pose {px:?} vs {py:?}"));
        }
    }
    Ok(())
}

async fn put_world(ch: &Channel, name: &str, planes: Vec<pb::Plane>, obstacles: Vec<pb::Obstacle>) {
    WorldsClient::new(ch.clone())
        .put_world(pb::PutWorldRequest {
            world: name.into(),
            planes,
            obstacles,
            ..Default::default()
        })
        .await
        .unwrap_or_else(|e| panic!("PutWorld {name}: {e}"));
}

async fn update_world(ch: &Channel, u: pb::UpdateWorldRequest) {
    WorldsClient::new(ch.clone())
        .update_world(u)
        .await
        .unwrap_or_else(|e| panic!("UpdateWorld: {e}"));
}

async fn geometry(ch: &Channel, name: &str) -> pb::WorldGeometry {
    WorldsClient::new(ch.clone())
        .get_world(pb::GetWorldRequest {
            world: name.into(),
            include_geometry: true,
        })
        .await
        .unwrap_or_else(|e| panic!("GetWorld {name}: {e}"))
        .into_inner()
        .geometry
        .expect("asked for the geometry")
}

/// Builds `raw` as world `name` through door `door` of the served instance: 0 `PutWorld`,
/// 1 `UpdateWorld` of an empty world, 2 two `UpdateWorld`s (half the obstacles, then the rest
/// with the planes), 3 a Teleoperate stream's `world_update`, 4 `PutWorld` of small balls
/// under the obstacles' names, each then replaced by name (`replace_obstacles`), 5 `PutWorld`
/// with the points of hulls, meshes and clouds as one `Vec3` message each (every other door
/// sends them packed).
async fn build_through(ch: &Channel, door: usize, name: &str, raw: &RawWorld) {
    let (planes, obstacles) = (raw.pb_planes(), raw.pb_obstacles());
    if door == 0 {
        return put_world(ch, name, planes, obstacles).await;
    }
    if door == 5 {
        return put_world(ch, name, planes, raw.pb_obstacles_vec3()).await;
    }
    if door == 4 {
        let placeholders = obstacles
            .iter()
            .map(|o| pb::Obstacle {
                shape: Some(pb::obstacle::Shape::Ball(pb::obstacle::Ball {
                    radius: 0.01,
                })),
                ..o.clone()
            })
            .collect();
        put_world(ch, name, planes, placeholders).await;
        return update_world(
            ch,
            pb::UpdateWorldRequest {
                world: name.into(),
                replace_obstacles: obstacles,
                ..Default::default()
            },
        )
        .await;
    }
    put_world(ch, name, vec![], vec![]).await;
    let all = pb::UpdateWorldRequest {
        world: name.into(),
        add_obstacles: obstacles.clone(),
        replace_planes: true,
        planes: planes.clone(),
        clear_obstacles: false,
        replace_obstacles: Vec::new(),
    };
    match door {
        1 => update_world(ch, all).await,
        2 => {
            let half = obstacles.len() / 2;
            update_world(
                ch,
                pb::UpdateWorldRequest {
                    world: name.into(),
                    add_obstacles: obstacles[..half].to_vec(),
                    ..Default::default()
                },
            )
            .await;
            update_world(
                ch,
                pb::UpdateWorldRequest {
                    add_obstacles: obstacles[half..].to_vec(),
                    ..all
                },
            )
            .await;
        }
        _ => {
            let mut s = Session::open(ch, start("iiwa14", name, &[])).await.unwrap();
            s.send(pb::teleop_request::Msg::WorldUpdate(
                pb::UpdateWorldRequest {
                    world: String::new(),
                    ..all
                },
            ))
            .await;
            match s.next().await {
                pb::teleop_response::Msg::WorldApplied(a) => {
                    assert!(a.error.is_empty(), "world_update refused: {}", a.error)
                }
                other => panic!("world_applied expected, got {other:?}"),
            }
        }
    }
}

/// A random reachable flange pose of `model` (base frame), by the independent FK.
fn random_pose(model: &ArmModel, rng: &mut Rng) -> Pose {
    let arm = IndependentArm::new(model.spec());
    let q: [Real; 7] = std::array::from_fn(|j| rng.range(model.lower()[j], model.upper()[j]));
    matrix_pose(&arm.flange_in_base(&arm.dh_angles(&q)))
}

fn matrix_pose(t: &Matrix4<Real>) -> Pose {
    let r: Matrix3<Real> = t.fixed_view::<3, 3>(0, 0).into_owned();
    Pose::from_parts(
        Translation3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_door_builds_the_same_world() {
    let mut rng = Rng::new(0xD00_0002);
    let srv = TestServer::start_with(catalogue(), ServiceConfig::default()).await;
    let ch = srv.channel().await;
    let dir = temp_dir("doors");
    let worlds: Vec<RawWorld> = (0..6).map(|_| every_kind(&mut rng)).collect();
    // The `[worlds]` door: the same files, served by the binary.
    std::fs::write(dir.join("robots.toml"), MOUNTED).unwrap();
    let mut cfg = String::from("robots = \"robots.toml\"\n[worlds]\n");
    for (i, raw) in worlds.iter().enumerate() {
        std::fs::write(dir.join(format!("w{i}.toml")), raw.to_toml()).unwrap();
        cfg.push_str(&format!("file{i} = \"w{i}.toml\"\n"));
    }
    std::fs::write(dir.join("serve.toml"), cfg).unwrap();
    let (mut child, addr) = spawn_serve(&dir.join("serve.toml"));
    let served = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let model = catalogue().get("iiwa14").unwrap().clone();
    let mounted = catalogue().get("iiwa14-mounted").unwrap().clone();
    for (i, raw) in worlds.iter().enumerate() {
        // File and library doors, in-process.
        let toml_world = parse_world(&raw.to_toml(), false, Path::new("w.toml")).unwrap();
        let json_world = parse_world(&raw.to_json(), true, Path::new("w.json")).unwrap();
        let lib_world = raw.build();
        let want: Vec<(Vec3, Real)> = raw.planes.iter().map(unit_plane).collect();
        let want_obstacles = raw.pb_obstacles();
        for (door, w) in [
            ("toml", &toml_world),
            ("json", &json_world),
            ("library", &lib_world),
        ] {
            let got: Vec<(Vec3, Real)> = w
                .planes()
                .iter()
                .map(|p| (*p.normal(), p.offset()))
                .collect();
            assert_same_planes(&format!("world {i} via {door}"), &got, &want);
            let obs: Vec<pb::Obstacle> = w
                .scene()
                .obstacles()
                .map(crate::util::scenes::pb_obstacle)
                .collect();
            same_obstacles(&obs, &want_obstacles)
                .unwrap_or_else(|e| panic!("world {i} via {door}: {e}"));
        }
        // gRPC doors.
        let mut names = vec![(served.clone(), format!("file{i}"))];
        for door in 0..6 {
            let name = format!("w{i}-door{door}");
            build_through(&ch, door, &name, raw).await;
            names.push((ch.clone(), name));
        }
        for (c, name) in &names {
            let (planes, obstacles) = decode_geometry(&geometry(c, name).await);
            assert_same_planes(&format!("world {name}"), &planes, &want);
            same_obstacles(&obstacles, &want_obstacles)
                .unwrap_or_else(|e| panic!("world {name}: {e}"));
        }
        // The same answers on random poses, from every door, and the library's plane arcs.
        for k in 0..8 {
            let m = if k % 2 == 0 { &model } else { &mounted };
            let pose = random_pose(m, &mut rng);
            let mut first: Option<(pb::SafeArcsResponse, pb::ResolveResponse)> = None;
            for (c, name) in &names {
                let mut client = RedundancyClient::new(c.clone());
                let arcs = client
                    .safe_arcs(pb::SafeArcsRequest {
                        robot: m.name().into(),
                        base_from_flange: Some(pb_pose(&pose)),
                        world: name.clone(),
                        options: None,
                    })
                    .await
                    .unwrap()
                    .into_inner();
                let resolved = client
                    .resolve(pb::ResolveRequest {
                        robot: m.name().into(),
                        base_from_flange: Some(pb_pose(&pose)),
                        dt: 0.01,
                        world: name.clone(),
                        ..Default::default()
                    })
                    .await
                    .unwrap()
                    .into_inner();
                match &first {
                    None => {
                        assert_library_plane_arcs(m, &toml_world, &pose, &arcs);
                        first = Some((arcs, resolved));
                    }
                    Some((a0, r0)) => {
                        assert_same_arcs(name, a0, &arcs);
                        assert_same_resolve(name, r0, &resolved);
                    }
                }
            }
        }
    }
    child.kill().unwrap();
    let _ = child.wait();
    std::fs::remove_dir_all(&dir).unwrap();
    srv.stop().await;
}

fn assert_same_planes(what: &str, got: &[(Vec3, Real)], want: &[(Vec3, Real)]) {
    assert_eq!(got.len(), want.len(), "{what}: plane count");
    for (k, ((n, d), (wn, wd))) in got.iter().zip(want).enumerate() {
        assert!(
            (n - wn).amax() < SAME && (d - wd).abs() < SAME,
            "{what}: plane {k} is ({n:?}, {d}), the user's numbers mean ({wn:?}, {wd})"
        );
    }
}

fn arcs_of(a: &[pb::Arc]) -> Vec<(Real, Real)> {
    a.iter().map(|x| (x.start, x.end)).collect()
}

fn close(a: &[(Real, Real)], b: &[(Real, Real)]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x.0 - y.0).abs() < SAME && (x.1 - y.1).abs() < SAME)
}

fn assert_same_arcs(name: &str, a: &pb::SafeArcsResponse, b: &pb::SafeArcsResponse) {
    assert_eq!(a.outcome, b.outcome, "{name}: SafeArcs outcome");
    assert!(
        close(&arcs_of(&a.plane_arcs), &arcs_of(&b.plane_arcs)),
        "{name}: plane arcs {:?} vs {:?}",
        a.plane_arcs,
        b.plane_arcs
    );
    for (x, y) in a.branches.iter().zip(&b.branches) {
        assert!(
            close(&arcs_of(&x.safe_arcs), &arcs_of(&y.safe_arcs)),
            "{name}"
        );
    }
}

fn assert_same_resolve(name: &str, a: &pb::ResolveResponse, b: &pb::ResolveResponse) {
    let (sa, sb) = (a.solution.as_ref().unwrap(), b.solution.as_ref().unwrap());
    assert_eq!(sa.outcome, sb.outcome, "{name}: Resolve outcome");
    assert_eq!(sa.q.len(), sb.q.len(), "{name}");
    assert!(
        sa.q.iter().zip(&sb.q).all(|(x, y)| (x - y).abs() < SAME),
        "{name}: {:?} vs {:?}",
        sa.q,
        sb.q
    );
    let mc = |s: &pb::Solution| {
        s.diagnostics
            .as_ref()
            .and_then(|d| d.min_clearance.clone())
            .map(|m| (m.value, m.link, m.obstacle))
    };
    match (mc(sa), mc(sb)) {
        (None, None) => {}
        (Some(x), Some(y)) => assert!(
            (x.0 - y.0).abs() < SAME && x.1 == y.1 && x.2 == y.2,
            "{name}: {x:?} vs {y:?}"
        ),
        (x, y) => panic!("{name}: {x:?} vs {y:?}"),
    }
}

/// The library's plane arcs on the file's world, against the service's answer.
fn assert_library_plane_arcs(m: &ArmModel, w: &World, pose: &Pose, got: &pb::SafeArcsResponse) {
    let Ok(target) = IkTarget::new(m, pose) else {
        assert_eq!(got.outcome, pb::Outcome::Unreachable as i32);
        return;
    };
    let planes: Vec<_> = w
        .planes()
        .iter()
        .map(|p| plane_in_base(p, m.world_from_base()))
        .collect();
    let tool = (pose * m.flange_from_tool()).translation.vector;
    match plane_safe_arcs(m, &target.circle, tool, &planes, SAFETY).unwrap() {
        PlaneArcs::Arcs(set) => {
            let want: Vec<(Real, Real)> = set.arcs().collect();
            assert!(
                close(&want, &arcs_of(&got.plane_arcs)),
                "{want:?} vs {:?}",
                got.plane_arcs
            );
        }
        PlaneArcs::FixedPointUnsafe(_) => {
            assert_eq!(got.outcome, pb::Outcome::WristUnsafe as i32)
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Nothing OK is unsafe, where users meet it
// ---------------------------------------------------------------------------------------------

/// One random scene: a robot, where it starts, a world near it, and a smooth joint-space
/// motion whose flange poses are commanded.
struct Scene {
    robot: String,
    model: ArmModel,
    arm: IndependentArm,
    q0: [Real; 7],
    raw: RawWorld,
    poses: Vec<Matrix4<Real>>,
}

const STEPS: usize = 40;

/// Scenes of the library soak: `default`, or `ELBOWROOM_TEST_SCENES` (the soak run of
/// `.ci/run` sets it, in a release build); the gRPC and CLI tests run a tenth of that.
fn soak_scenes(default: usize) -> usize {
    std::env::var("ELBOWROOM_TEST_SCENES")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .map_or(default, |n| n.max(default))
}

fn scene_count(default: usize) -> usize {
    (soak_scenes(0) / 10).max(default)
}
const DT: Real = 0.01;

fn random_scene(cat: &Catalogue, rng: &mut Rng, steps: usize) -> Scene {
    let names = ["iiwa14", "iiwa7", "paper", "iiwa14-mounted"];
    let model = cat.get(names[rng.below(names.len())]).unwrap();
    let arm = IndependentArm::new(model.spec());
    let q0: [Real; 7] = std::array::from_fn(|j| {
        let (lo, hi) = (model.lower()[j].max(-PI), model.upper()[j].min(PI));
        rng.range(lo + 0.3, hi - 0.3)
    });
    let base = model.world_from_base().translation.vector;
    let raw = RawWorld::random_near(&arm, &base, &arm.dh_angles(&q0), rng);
    // Joint speeds up to 0.9 rad/s, inside every preset's limits: the scenes are about
    // obstacles and planes, not about speed.
    let amp: [Real; 7] = std::array::from_fn(|_| rng.range(-0.3, 0.3));
    let w = rng.range(1.0, 3.0);
    let poses = (0..steps)
        .map(|k| {
            let t = k as Real * DT;
            let q: [Real; 7] = std::array::from_fn(|j| q0[j] + amp[j] * (w * t).sin());
            arm.flange_in_base(&arm.dh_angles(&q))
        })
        .collect();
    Scene {
        robot: model.name().to_owned(),
        model: model.clone(),
        arm,
        q0,
        raw,
        poses,
    }
}

/// What one scene's replies showed.
#[derive(Default)]
struct Tally {
    outcomes: BTreeMap<String, usize>,
    /// `OK` replies whose arm came within 5 cm of what a plane or obstacle requires.
    tight: usize,
    failures: Vec<String>,
}

impl Tally {
    /// Checks one reply (`q` in the robot's convention) following `prev`, the configuration
    /// commanded before it.
    /// A `tracking` reply is checked like an `OK` one at the pose it reports having reached
    /// (`reached`, base frame; `None` for the CLI, which prints none: there the test's own FK of
    /// q stands for it).
    #[allow(clippy::too_many_arguments)]
    fn reply(
        &mut self,
        scene: &Scene,
        step: usize,
        outcome: &str,
        q: &[Real],
        prev: Option<&[Real; 7]>,
        reported_clearance: Option<Real>,
        reached: Option<Matrix4<Real>>,
    ) -> Option<[Real; 7]> {
        *self.outcomes.entry(outcome.to_owned()).or_default() += 1;
        let at = format!("{} step {step} ({outcome})", scene.robot);
        if outcome == "tracking" {
            let Ok(qa) = <[Real; 7]>::try_from(q) else {
                self.failures
                    .push(format!("{at}: tracking without 7 joints"));
                return prev.copied();
            };
            let pose =
                reached.unwrap_or_else(|| scene.arm.flange_in_base(&scene.arm.dh_angles(&qa)));
            return self
                .check_at(scene, &pose, &at, q, prev, reported_clearance)
                .or(prev.copied());
        }
        if outcome != "ok" {
            let carried = (q.len() == 7).then(|| std::array::from_fn(|j| q[j]));
            if carried.as_ref() != prev {
                self.failures
                    .push(format!("{at}: does not carry the last commanded q"));
            }
            return prev.copied();
        }
        self.check_ok(scene, step, &at, q, prev, reported_clearance)
            .or(prev.copied())
    }

    /// Checks one waypoint of a plan: an `OK` one like a commanded configuration, its joint
    /// speeds against the previous waypoint when that one is `OK` too; others carry nothing.
    fn waypoint(
        &mut self,
        scene: &Scene,
        step: usize,
        outcome: &str,
        q: &[Real],
        prev_ok: Option<&[Real; 7]>,
        reported_clearance: Option<Real>,
    ) -> Option<[Real; 7]> {
        *self.outcomes.entry(outcome.to_owned()).or_default() += 1;
        let at = format!("{} waypoint {step} ({outcome})", scene.robot);
        if outcome != "ok" {
            return None;
        }
        self.check_ok(scene, step, &at, q, prev_ok, reported_clearance)
    }

    /// The checks of an `OK` configuration `q` (robot convention) reached from `prev` in one
    /// step; `None` when `q` is not 7 joints.
    fn check_ok(
        &mut self,
        scene: &Scene,
        step: usize,
        at: &str,
        q: &[Real],
        prev: Option<&[Real; 7]>,
        reported_clearance: Option<Real>,
    ) -> Option<[Real; 7]> {
        let pose = scene.poses[step];
        self.check_at(scene, &pose, at, q, prev, reported_clearance)
    }

    /// [`Tally::check_ok`] at the flange pose `pose` (base frame).
    fn check_at(
        &mut self,
        scene: &Scene,
        pose: &Matrix4<Real>,
        at: &str,
        q: &[Real],
        prev: Option<&[Real; 7]>,
        reported_clearance: Option<Real>,
    ) -> Option<[Real; 7]> {
        let Ok(q) = <[Real; 7]>::try_from(q) else {
            self.failures.push(format!("{at}: OK without 7 joints"));
            return None;
        };
        match check_configuration(
            &scene.arm,
            &scene.raw.planes,
            &scene.raw.obstacles,
            SAFETY,
            pose,
            &q,
            CHECK_TOL,
        ) {
            Ok(c) => {
                if let (Some(c), Some(r)) = (c, reported_clearance)
                    && (c - r).abs() > 1e-6
                {
                    self.failures.push(format!(
                        "{at}: reported clearance {r} m, independently {c} m"
                    ));
                }
                if c.is_some() != reported_clearance.is_some() {
                    self.failures.push(format!(
                        "{at}: clearance {c:?} vs reported {reported_clearance:?}"
                    ));
                }
                let links = scene.arm.capsules(&scene.arm.dh_angles(&q));
                let plane_room = scene
                    .raw
                    .planes
                    .iter()
                    .flat_map(|p| {
                        links.iter().map(move |(a, b, r)| {
                            p.signed_distance(a).min(p.signed_distance(b)) - r - SAFETY
                        })
                    })
                    .fold(Real::INFINITY, Real::min);
                if plane_room < 0.05 || c.is_some_and(|c| c < SAFETY + 0.05) {
                    self.tight += 1;
                }
            }
            Err(e) => self.failures.push(format!("{at}: {e}")),
        }
        if let Some(p) = prev {
            for j in 0..7 {
                let dq = (q[j] - p[j]).rem_euclid(2.0 * PI);
                let dq = dq.min(2.0 * PI - dq);
                if dq > scene.arm.velocity[j] * DT + CHECK_TOL {
                    self.failures.push(format!(
                        "{at}: joint {} moved {dq} rad in {DT} s, limit {} rad/s",
                        j + 1,
                        scene.arm.velocity[j]
                    ));
                }
            }
        }
        Some(q)
    }

    fn assert_sound(&self, what: &str) {
        assert!(
            self.failures.is_empty(),
            "{what}: {} failures, first: {:#?}",
            self.failures.len(),
            &self.failures[..self.failures.len().min(8)]
        );
        let total: usize = self.outcomes.values().sum();
        let ok = self.outcomes.get("ok").copied().unwrap_or(0);
        eprintln!(
            "{what}: {total} replies {:?}, {} tight OKs",
            self.outcomes, self.tight
        );
        // Not vacuous: many OKs were checked, many of them close to what a plane or obstacle
        // requires, and the service also refused.
        assert!(ok * 4 >= total, "{what}: too few OK: {:?}", self.outcomes);
        assert!(
            self.tight * 10 >= ok,
            "{what}: too few tight OKs ({})",
            self.tight
        );
        assert!(ok < total, "{what}: nothing refused: {:?}", self.outcomes);
    }
}

/// A pose message as a homogeneous matrix, read here (translation, unit quaternion x, y, z, w).
fn matrix_of(p: &pb::Pose) -> Matrix4<Real> {
    let t = p.translation.unwrap_or_default();
    let r = p.rotation.unwrap_or_default();
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z));
    Pose::from_parts(Translation3::new(t.x, t.y, t.z), q).to_homogeneous()
}

fn outcome_name(o: i32) -> String {
    pb::Outcome::try_from(o)
        .map(|o| {
            o.as_str_name()
                .trim_start_matches("OUTCOME_")
                .to_ascii_lowercase()
        })
        .unwrap_or_else(|_| format!("outcome {o}"))
}

/// The library door, at length: worlds read from TOML or JSON world files or built by
/// [`WorldEdit`](elbowroom::world::WorldEdit), a second of motion at 100 Hz per scene.
#[test]
fn no_ok_from_the_library_is_unsafe() {
    use elbowroom::redundancy::{Command, Resolver, ResolverSettings};
    let cat = catalogue();
    let mut rng = Rng::new(0xD00_0025);
    let mut tally = Tally::default();
    for case in 0..soak_scenes(8) {
        let scene = random_scene(&cat, &mut rng, 100);
        let world = match case % 3 {
            0 => parse_world(&scene.raw.to_toml(), false, Path::new("w.toml")).unwrap(),
            1 => parse_world(&scene.raw.to_json(), true, Path::new("w.json")).unwrap(),
            _ => scene.raw.build(),
        };
        let model = &scene.model;
        let mut resolver = Resolver::new(model, ResolverSettings::default()).unwrap();
        let q0_dh = model.joint_map().to_dh(&scene.q0.into());
        resolver.seed(&q0_dh, world.version());
        let mut prev = Some(scene.q0);
        for (k, t) in scene.poses.iter().enumerate() {
            let sol = resolver
                .step(
                    &world,
                    &Command {
                        base_from_flange: matrix_pose(t),
                        dt: DT,
                        preferred_alpha: None,
                        measured: None,
                    },
                )
                .unwrap();
            let q: Vec<Real> = sol
                .q
                .map(|q| model.joint_map().from_dh(&q).iter().copied().collect())
                .unwrap_or_default();
            let clearance = sol.diagnostics.min_clearance.map(|m| m.value);
            prev = tally.reply(
                &scene,
                k,
                sol.outcome.name(),
                &q,
                prev.as_ref(),
                clearance,
                sol.reached.map(|p| p.to_homogeneous()),
            );
        }
    }
    tally.assert_sound("library");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_ok_over_grpc_is_unsafe() {
    let cat = catalogue();
    let srv = TestServer::start_with(
        catalogue(),
        ServiceConfig {
            limits: Limits::default(),
            ..ServiceConfig::default()
        },
    )
    .await;
    let ch = srv.channel().await;
    let mut rng = Rng::new(0xD00_0013);
    let mut tally = Tally::default();
    for case in 0..scene_count(24) {
        let scene = random_scene(&cat, &mut rng, STEPS);
        let name = format!("scene{case}");
        // Door by door: PutWorld, UpdateWorld, two UpdateWorlds, a stream's world_update.
        build_through(&ch, case % 5, &name, &scene.raw).await;
        let mut s = Session::open(&ch, start(&scene.robot, &name, &scene.q0))
            .await
            .unwrap();
        for (k, t) in scene.poses.iter().enumerate() {
            s.send(pose_cmd(k as u64, pb_pose(&matrix_pose(t)), DT))
                .await;
        }
        let mut prev = Some(scene.q0);
        for k in 0..STEPS {
            let r = s.solution().await;
            assert_eq!(r.seq, k as u64);
            let sol = r.solution.unwrap();
            let clearance = sol
                .diagnostics
                .as_ref()
                .and_then(|d| d.min_clearance.as_ref())
                .map(|m| m.value);
            let reached = sol.reached.as_ref().map(matrix_of);
            prev = tally.reply(
                &scene,
                k,
                &outcome_name(sol.outcome),
                &sol.q,
                prev.as_ref(),
                clearance,
                reached,
            );
        }
    }
    tally.assert_sound("gRPC streams");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_planned_ok_is_unsafe() {
    let cat = catalogue();
    let srv = TestServer::start_with(catalogue(), ServiceConfig::default()).await;
    let ch = srv.channel().await;
    let mut rng = Rng::new(0xD00_0006);
    let mut tally = Tally::default();
    for case in 0..scene_count(16) {
        let scene = random_scene(&cat, &mut rng, STEPS);
        let name = format!("plan{case}");
        build_through(&ch, case % 5, &name, &scene.raw).await;
        let plan = RedundancyClient::new(ch.clone())
            .plan_path(pb::PlanPathRequest {
                robot: scene.robot.clone(),
                waypoints: scene
                    .poses
                    .iter()
                    .map(|t| pb::PathPoint {
                        base_from_flange: Some(pb_pose(&matrix_pose(t))),
                        dt: DT,
                        preferred_alpha: None,
                    })
                    .collect(),
                start: if case % 2 == 0 {
                    scene.q0.to_vec()
                } else {
                    vec![]
                },
                world: name,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(plan.waypoints.len(), STEPS);
        let mut prev = None;
        for (k, w) in plan.waypoints.iter().enumerate() {
            let clearance = w.min_clearance.as_ref().map(|m| m.value);
            prev = tally.waypoint(
                &scene,
                k,
                &outcome_name(w.outcome),
                &w.q,
                prev.as_ref(),
                clearance,
            );
        }
    }
    tally.assert_sound("PlanPath");
    srv.stop().await;
}

/// `elbowroom resolve` or `path` on a scene: its output rows after the header. The first
/// input row is the start pose, so that the run starts where the scene does.
fn run_cli(command: &str, scene: &Scene, dir: &Path, case: usize) -> Vec<String> {
    let world = dir.join(format!("world{case}.toml"));
    std::fs::write(&world, scene.raw.to_toml()).unwrap();
    let arm = &scene.arm;
    let mut rows = String::new();
    let start = arm.flange_in_base(&arm.dh_angles(&scene.q0));
    for t in std::iter::once(&start).chain(&scene.poses) {
        let v: Vec<String> = (0..16)
            .map(|k| format!("{:?}", t[(k / 4, k % 4)]))
            .collect();
        rows.push_str(&v.join(","));
        rows.push('\n');
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_elbowroom"))
        .args([command, "--robot", &scene.robot, "--dt", "0.01", "--config"])
        .arg(dir.join("robots.toml"))
        .arg("--world")
        .arg(&world)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut c| {
            use std::io::Write as _;
            c.stdin.take().unwrap().write_all(rows.as_bytes())?;
            c.wait_with_output()
        })
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with("row,outcome,"));
    lines.map(str::to_owned).collect()
}

/// The outcome, joints and clearance of a CLI output row.
fn cli_row(line: &str) -> (String, Vec<Real>, Option<Real>) {
    let f: Vec<&str> = line.split(',').collect();
    let q = f[4..11].iter().filter_map(|x| x.parse().ok()).collect();
    (f[1].to_owned(), q, f.get(11).and_then(|x| x.parse().ok()))
}

#[test]
fn no_planned_ok_from_the_cli_is_unsafe() {
    let cat = catalogue();
    let dir = temp_dir("cli-path-doors");
    std::fs::write(dir.join("robots.toml"), MOUNTED).unwrap();
    let mut rng = Rng::new(0xD00_0017);
    let mut tally = Tally::default();
    for case in 0..scene_count(8) {
        let scene = random_scene(&cat, &mut rng, STEPS);
        let mut prev = None;
        for (k, line) in run_cli("path", &scene, &dir, case)
            .iter()
            .enumerate()
            .skip(1)
        {
            let (outcome, q, clearance) = cli_row(line);
            prev = tally.waypoint(&scene, k - 1, &outcome, &q, prev.as_ref(), clearance);
        }
    }
    tally.assert_sound("CLI path");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn no_ok_from_the_cli_is_unsafe() {
    let cat = catalogue();
    let dir = temp_dir("cli-doors");
    std::fs::write(dir.join("robots.toml"), MOUNTED).unwrap();
    let mut rng = Rng::new(0xD00_0004);
    let mut tally = Tally::default();
    for case in 0..scene_count(12) {
        let scene = random_scene(&cat, &mut rng, STEPS);
        // Row 0 (the start pose) only sets the start: an unseeded run picks its own.
        let mut prev: Option<[Real; 7]> = None;
        for (k, line) in run_cli("resolve", &scene, &dir, case).iter().enumerate() {
            let (outcome, q, clearance) = cli_row(line);
            if k == 0 {
                prev = <[Real; 7]>::try_from(q.as_slice()).ok();
                continue;
            }
            prev = tally.reply(&scene, k - 1, &outcome, &q, prev.as_ref(), clearance, None);
        }
    }
    tally.assert_sound("CLI resolve");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The robot file of these tests describes the same mounted arm as `util::test_arms`.
#[test]
fn the_mounted_arm_here_is_the_mounted_test_arm() {
    let cat = catalogue();
    let m = cat.get("iiwa14-mounted").unwrap();
    let t = crate::util::test_arms()
        .into_iter()
        .find(|a| a.name() == "iiwa14-mounted")
        .unwrap();
    let (a, b) = (m.spec(), t.spec());
    let h = |p: &Pose| p.to_homogeneous();
    assert!((h(&a.world_from_base) - h(&b.world_from_base)).amax() < 1e-12);
    assert!((h(&a.flange_from_tool) - h(&b.flange_from_tool)).amax() < 1e-12);
}
