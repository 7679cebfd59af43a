//! The JSON the live view draws from: a robot's geometry, a world's planes and obstacles, and a
//! session's latest [`Frame`]. SI units; points and poses in the world frame unless named
//! otherwise; rotations as row-major 3×3 matrices.
//!
//! Built on the viewer's side (per poll), never on the command path.

use serde_json::{Value, json};

use crate::math::{Pose, Real, Vec3};
use crate::robot::ArmModel;
use crate::web::live::Frame;
use crate::world::{Link, ObstacleShape, World};

/// Triangles of one mesh obstacle sent as triangles; a larger mesh is sent as its box.
pub const MAX_MESH_TRIANGLES: usize = 20_000;

/// Points of one point cloud or hull sent; a larger one is sent every k-th point.
pub const MAX_POINTS: usize = 5_000;

/// A finite number, or `null` (JSON has no infinities or NaN).
fn num(x: Real) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn vec3(v: &Vec3) -> Value {
    json!([num(v.x), num(v.y), num(v.z)])
}

/// A pose as `{"translation": [x, y, z], "rotation": [r11, r12, …, r33]}` (row-major).
pub fn pose_json(p: &Pose) -> Value {
    let r = p.rotation.to_rotation_matrix();
    let m = r.matrix();
    let rows: Vec<Real> = (0..3)
        .flat_map(|i| (0..3).map(move |j| m[(i, j)]))
        .collect();
    json!({ "translation": vec3(&p.translation.vector), "rotation": rows })
}

/// The name of a link as in messages and CSV output.
pub fn link_name(l: Link) -> &'static str {
    match l {
        Link::UpperArm => "upper_arm",
        Link::Forearm => "forearm",
        Link::Hand => "hand",
    }
}

/// A robot as the page draws and, offline, moves it: the DH rows (`T_i = Rz(q_i) Tz(d_i)
/// Rx(alpha_i)`, the chain's frame 1, 3, 5 and 7 origins being S, E, W and the flange), the
/// joint map from the robot's convention (`q_dh = sign·q + offset`), the base in the world,
/// the tool on the flange, the link radii and the joint limits (robot convention).
pub fn robot_json(m: &ArmModel) -> Value {
    let spec = m.spec();
    let r = m.link_radii();
    json!({
        "name": m.name(),
        "dh": spec.dh.iter().map(|row| json!({ "a": row.a, "alpha": row.alpha, "d": row.d })).collect::<Vec<_>>(),
        "joint_map": { "offset": spec.joint_map.offset, "sign": spec.joint_map.sign },
        "world_from_base": pose_json(m.world_from_base()),
        "flange_from_tool": pose_json(m.flange_from_tool()),
        "link_radii": { "upper_arm": r.upper_arm, "forearm": r.forearm, "hand": r.hand },
        "lower": m.lower().iter().map(|x| num(*x)).collect::<Vec<_>>(),
        "upper": m.upper().iter().map(|x| num(*x)).collect::<Vec<_>>(),
    })
}

fn points_json(points: &[Vec3]) -> Value {
    let step = points.len().div_ceil(MAX_POINTS).max(1);
    Value::Array(points.iter().step_by(step).map(vec3).collect())
}

/// A world: its version, its planes (`n·x + d ≥ 0` is the safe side, world frame) and its
/// obstacles with their names, kinds, poses, shapes (shape frame) and world boxes.
pub fn world_json(name: &str, w: &World) -> Value {
    let planes: Vec<Value> = w
        .planes()
        .iter()
        .enumerate()
        .map(|(i, p)| json!({ "index": i, "normal": vec3(p.normal()), "offset": p.offset() }))
        .collect();
    let obstacles: Vec<Value> = w
        .scene()
        .obstacles()
        .enumerate()
        .map(|(i, o)| {
            let shape = match &o.shape {
                ObstacleShape::Cuboid { half_extents } => {
                    json!({ "half_extents": vec3(half_extents) })
                }
                ObstacleShape::Ball { radius } => json!({ "radius": radius }),
                ObstacleShape::Capsule {
                    half_height,
                    radius,
                }
                | ObstacleShape::Cylinder {
                    half_height,
                    radius,
                } => json!({ "half_height": half_height, "radius": radius }),
                ObstacleShape::ConvexHull { points } => json!({ "points": points_json(points) }),
                ObstacleShape::TriMesh { vertices, indices } => {
                    if indices.len() <= MAX_MESH_TRIANGLES {
                        json!({ "vertices": points_json(vertices), "indices": indices })
                    } else {
                        // Too big to draw at 30 Hz: the page draws the box.
                        json!({ "triangles": indices.len() })
                    }
                }
                ObstacleShape::HalfSpace { normal } => json!({ "normal": vec3(normal) }),
                ObstacleShape::PointCloud { points, radius } => {
                    json!({ "points": points_json(points), "radius": radius })
                }
            };
            let aabb = w
                .scene()
                .aabb(i)
                .map(|b| json!({ "mins": vec3(&b.mins), "maxs": vec3(&b.maxs) }));
            json!({
                "index": i,
                "name": o.name,
                "kind": o.shape.key(),
                "pose": pose_json(&o.world_from_shape),
                "shape": shape,
                "aabb": aabb,
            })
        })
        .collect();
    json!({ "name": name, "version": w.version(), "planes": planes, "obstacles": obstacles })
}

/// A session's frame, with the names of what its indices point at taken from `world` when it
/// is the version the frame saw.
pub fn frame_json(f: &Frame, world: Option<&World>) -> Value {
    let same_world = world.filter(|w| w.version() == f.world_version);
    let obstacle_name = |i: usize| {
        same_world
            .and_then(|w| w.scene().get(i))
            .map(|o| o.name.clone())
    };
    let points = f
        .points
        .map(|p| json!({ "shoulder": p[0], "elbow": p[1], "wrist": p[2], "tool": p[3] }));
    let clearance = f.min_clearance.map(|c| {
        json!({
            "value": num(c.value),
            "link": link_name(c.link),
            "obstacle": c.obstacle,
            "obstacle_name": obstacle_name(c.obstacle),
        })
    });
    let binding = f.binding.map(|b| {
        let obstacle = match b {
            crate::redundancy::Binding::Clearance { obstacle, .. } => obstacle_name(obstacle),
            _ => None,
        };
        json!({ "text": b.to_string(), "obstacle_name": obstacle })
    });
    json!({
        "replies": f.replies,
        "seq": f.seq,
        "time": num(f.time),
        "outcome": f.outcome.name(),
        "q": f.q,
        "alpha": f.alpha,
        "branch": f.branch,
        "points": points,
        "band": f.band.map(|(lo, hi)| [num(lo), num(hi)]),
        "min_clearance": clearance,
        "binding": binding,
        "world_version": f.world_version,
        "position_error": num(f.position_error),
        "orientation_error": num(f.orientation_error),
    })
}
