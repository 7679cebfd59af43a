//! Raw protobuf messages → validated library values (once, at the boundary), and back.
//!
//! Every check names the field it refused. Joint values cross the boundary in the robot's own
//! convention and are mapped to DH angles here with the model's [`JointMap`](crate::robot::JointMap).

use nalgebra::{Quaternion, Translation3, UnitQuaternion};

use super::error::Error;
use super::pb;
use crate::kinematics::Branch;
use crate::math::{JointVector, Pose, Real, Vec3};
use crate::redundancy::{
    ArcSet, Diagnostics, MinClearance, Outcome, Plane, ResolverSettings, SessionState, Solution,
    TrackingPath,
};
use crate::robot::ArmModel;
use crate::world::{
    EditError, Link, Obstacle, ObstacleShape, PlaneSpec, SceneError, World, WorldEdit,
};

/// How far a quaternion's norm may be from 1 before it is rejected.
pub const QUATERNION_TOL: Real = 1e-6;

/// A finite scalar.
pub fn finite(field: &str, x: Real) -> Result<Real, Error> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(not_finite(field, x))
    }
}

/// The refusal of a non-finite `x` in `field`.
fn not_finite(field: impl std::fmt::Display, x: Real) -> Error {
    Error::invalid(field.to_string(), format!("must be finite, got {x}"))
}

/// A finite vector; `None` (an unset message field) is refused.
pub fn vec3(field: &str, v: Option<&pb::Vec3>) -> Result<Vec3, Error> {
    vec3_named(|| field.to_owned(), v)
}

/// [`vec3`] for a part that may be left out, meaning zero (a twist's `linear` or `angular`).
pub fn vec3_or_zero(field: &str, v: Option<&pb::Vec3>) -> Result<Vec3, Error> {
    match v {
        None => Ok(Vec3::zeros()),
        Some(_) => vec3(field, v),
    }
}

/// [`vec3`] with the field's name made only on the error path: this runs for every command.
fn vec3_named(field: impl Fn() -> String, v: Option<&pb::Vec3>) -> Result<Vec3, Error> {
    let v = v.ok_or_else(|| Error::invalid(field(), "is required"))?;
    for (c, x) in [("x", v.x), ("y", v.y), ("z", v.z)] {
        if !x.is_finite() {
            return Err(not_finite(format_args!("{}.{c}", field()), x));
        }
    }
    Ok(Vec3::new(v.x, v.y, v.z))
}

/// A pose with a unit quaternion (normalised within [`QUATERNION_TOL`], refused beyond).
pub fn pose(field: &str, p: Option<&pb::Pose>) -> Result<Pose, Error> {
    let p = p.ok_or_else(|| Error::invalid(field, "is required"))?;
    // Field names are formatted only on the error paths: this runs for every command.
    let t = vec3_named(|| format!("{field}.translation"), p.translation.as_ref())?;
    let rf = || format!("{field}.rotation");
    let r = p
        .rotation
        .as_ref()
        .ok_or_else(|| Error::invalid(rf(), "is required"))?;
    for (c, x) in [("x", r.x), ("y", r.y), ("z", r.z), ("w", r.w)] {
        if !x.is_finite() {
            return Err(not_finite(format_args!("{}.{c}", rf()), x));
        }
    }
    let q = Quaternion::new(r.w, r.x, r.y, r.z);
    let n = q.norm();
    if (n - 1.0).abs() > QUATERNION_TOL {
        return Err(Error::invalid(
            rf(),
            format!("quaternion (x, y, z, w) must be unit to within {QUATERNION_TOL}, norm is {n}"),
        ));
    }
    Ok(Pose::from_parts(
        Translation3::from(t),
        UnitQuaternion::new_normalize(q),
    ))
}

/// Seven finite joint values in the robot's convention → DH angles.
pub fn joints(field: &str, model: &ArmModel, q: &[Real]) -> Result<JointVector, Error> {
    if q.len() != 7 {
        return Err(Error::invalid(
            field,
            format!(
                "needs 7 joint values for robot {:?}, got {}",
                model.name(),
                q.len()
            ),
        ));
    }
    for (i, x) in q.iter().enumerate() {
        if !x.is_finite() {
            return Err(not_finite(format_args!("{field}[{i}]"), *x));
        }
    }
    Ok(model.joint_map().to_dh(&JointVector::from_column_slice(q)))
}

/// DH angles → the robot's convention, as a list.
pub fn joints_out(model: &ArmModel, q_dh: &JointVector) -> Vec<Real> {
    model.joint_map().from_dh(q_dh).iter().copied().collect()
}

/// A library pose as a message.
pub fn pose_out(p: &Pose) -> pb::Pose {
    let t = p.translation.vector;
    let q = p.rotation.coords; // (x, y, z, w)
    pb::Pose {
        translation: Some(vec3_out(&t)),
        rotation: Some(pb::Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    }
}

/// A vector as a message.
pub fn vec3_out(v: &Vec3) -> pb::Vec3 {
    pb::Vec3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// A branch number 0..7.
pub fn branch(field: &str, b: u32) -> Result<Branch, Error> {
    u8::try_from(b)
        .ok()
        .and_then(Branch::new)
        .ok_or_else(|| Error::invalid(field, format!("branch must be in 0..=7, got {b}")))
}

/// Request options over the server's default settings, validated.
pub fn settings(
    defaults: &ResolverSettings,
    options: Option<&pb::ResolverOptions>,
) -> Result<ResolverSettings, Error> {
    let mut s = defaults.clone();
    if let Some(o) = options {
        if let Some(d) = o.safety_distance {
            if !(d.is_finite() && d >= 0.0) {
                return Err(Error::invalid(
                    "options.safety_distance",
                    format!("must be finite and >= 0 m, got {d}"),
                ));
            }
            s.safety_distance = d;
        }
        if let Some(r) = o.alpha_rate {
            if !(r.is_finite() && r > 0.0) {
                return Err(Error::invalid(
                    "options.alpha_rate",
                    format!("must be finite and > 0 rad/s, got {r}"),
                ));
            }
            s.alpha_rate = r;
        }
        for (field, value, slot) in [
            (
                "options.speed_margin_weight",
                o.speed_margin_weight,
                &mut s.speed_margin_weight,
            ),
            (
                "options.speed_lookahead",
                o.speed_lookahead,
                &mut s.speed_lookahead,
            ),
            (
                "options.swing_horizon",
                o.swing_horizon,
                &mut s.swing_horizon,
            ),
            (
                "options.singular_margin_scale",
                o.singular_margin_scale,
                &mut s.singular_margin_scale,
            ),
            (
                "options.descent_rotation_weight",
                o.descent_rotation_weight,
                &mut s.descent_rotation_weight,
            ),
        ] {
            if let Some(x) = value {
                if !(x.is_finite() && x >= 0.0) {
                    return Err(Error::invalid(
                        field,
                        format!("must be finite and >= 0, got {x}"),
                    ));
                }
                *slot = x;
            }
        }
    }
    s.validate()
        .map_err(|e| Error::invalid("options", e.to_string()))?;
    Ok(s)
}

/// A world-frame plane as the user wrote it: only its form is checked here; what it means is
/// fixed by [`PlaneSpec::build`], the same for every door.
pub fn plane(field: &str, p: &pb::Plane) -> Result<PlaneSpec, Error> {
    if p.points.is_empty() {
        let normal = vec3(&format!("{field}.normal"), p.normal.as_ref())?;
        if p.safe_point.is_some() {
            return Err(Error::invalid(
                format!("{field}.safe_point"),
                "goes with `points`; with `normal` and `offset` the safe side is normal·x + offset ≥ 0",
            ));
        }
        let offset = finite(&format!("{field}.offset"), p.offset)?;
        return Ok(PlaneSpec::NormalOffset { normal, offset });
    }
    if p.normal.is_some() || p.offset != 0.0 {
        return Err(Error::invalid(
            field,
            "give either `normal` and `offset`, or three `points` (with an optional `safe_point`), not both",
        ));
    }
    if p.points.len() != 3 {
        return Err(Error::invalid(
            format!("{field}.points"),
            format!("needs exactly 3 points, got {}", p.points.len()),
        ));
    }
    let mut points = [Vec3::zeros(); 3];
    for (i, (dst, src)) in points.iter_mut().zip(&p.points).enumerate() {
        *dst = vec3(&format!("{field}.points[{i}]"), Some(src))?;
    }
    let safe_point = p
        .safe_point
        .as_ref()
        .map(|s| vec3(&format!("{field}.safe_point"), Some(s)))
        .transpose()?;
    Ok(PlaneSpec::Points { points, safe_point })
}

/// A plane as the server holds it: unit normal, offset in metres.
pub fn plane_out(p: &Plane) -> pb::Plane {
    pb::Plane {
        normal: Some(vec3_out(p.normal())),
        offset: p.offset(),
        points: Vec::new(),
        safe_point: None,
    }
}

/// The points of a hull, mesh or cloud in either of their two encodings, through one
/// conversion: `vec3s` (one `Vec3` message a point, field `{field}.{shape}.{name}`) or `xyz`
/// (packed x0, y0, z0, x1, …, field `{field}.{shape}.xyz`). At most one may be non-empty; both
/// empty give no points (the scene refuses an empty cloud or mesh with its own error).
///
/// # Errors
/// Both encodings given, a packed length not a multiple of 3, or a non-finite coordinate (the
/// field names its index; the message names its point).
pub fn shape_points(
    field: &str,
    shape: &str,
    name: &str,
    vec3s: &[pb::Vec3],
    xyz: &[Real],
) -> Result<Vec<Vec3>, Error> {
    if xyz.is_empty() {
        return vec3s
            .iter()
            .enumerate()
            // The name only on the error path: a cloud or mesh has up to millions of points.
            .map(|(i, p)| vec3_named(|| format!("{field}.{shape}.{name}[{i}]"), Some(p)))
            .collect();
    }
    if !vec3s.is_empty() {
        return Err(Error::invalid(
            format!("{field}.{shape}.xyz"),
            format!("give the points either as `{name}` or packed in `xyz`, not both"),
        ));
    }
    if !xyz.len().is_multiple_of(3) {
        return Err(Error::invalid(
            format!("{field}.{shape}.xyz"),
            format!(
                "holds three coordinates per point, so a multiple of 3; got {}",
                xyz.len()
            ),
        ));
    }
    // One pass that the compiler can vectorise; the index is looked for only on failure.
    if !xyz.iter().fold(true, |ok, x| ok & x.is_finite()) {
        let k = xyz
            .iter()
            .position(|x| !x.is_finite())
            .expect("a value failed the check above");
        return Err(Error::invalid(
            format!("{field}.{shape}.xyz[{k}]"),
            format!(
                "must be finite (point {}, {}), got {}",
                k / 3,
                ["x", "y", "z"][k % 3],
                xyz[k]
            ),
        ));
    }
    Ok(xyz
        .chunks_exact(3)
        .map(|c| Vec3::new(c[0], c[1], c[2]))
        .collect())
}

/// Points as the packed `xyz` field of a hull, mesh or cloud (the inverse of
/// [`shape_points`]).
pub fn xyz_out(points: &[Vec3]) -> Vec<Real> {
    let mut xyz = Vec::with_capacity(points.len() * 3);
    for p in points {
        xyz.extend_from_slice(&[p.x, p.y, p.z]);
    }
    xyz
}

/// An obstacle as the user wrote it: fields present and finite. Sizes, hulls and meshes are
/// validated by the scene on insertion ([`Scene::add`](crate::world::Scene::add)), the one
/// constructor every door goes through.
pub fn obstacle(field: &str, o: &pb::Obstacle) -> Result<Obstacle, Error> {
    use pb::obstacle::Shape;
    let pose = pose(
        &format!("{field}.world_from_shape"),
        o.world_from_shape.as_ref(),
    )?;
    let num = |f: &str, x: Real| finite(&format!("{field}.{f}"), x);
    let shape = match o.shape.as_ref() {
        None => return Err(Error::invalid(format!("{field}.shape"), "is required")),
        Some(Shape::Cuboid(c)) => ObstacleShape::Cuboid {
            half_extents: vec3(
                &format!("{field}.cuboid.half_extents"),
                c.half_extents.as_ref(),
            )?,
        },
        Some(Shape::Ball(b)) => ObstacleShape::Ball {
            radius: num("ball.radius", b.radius)?,
        },
        Some(Shape::Capsule(c)) => ObstacleShape::Capsule {
            half_height: num("capsule.half_height", c.half_height)?,
            radius: num("capsule.radius", c.radius)?,
        },
        Some(Shape::Cylinder(c)) => ObstacleShape::Cylinder {
            half_height: num("cylinder.half_height", c.half_height)?,
            radius: num("cylinder.radius", c.radius)?,
        },
        Some(Shape::ConvexHull(h)) => ObstacleShape::ConvexHull {
            points: shape_points(field, "convex_hull", "points", &h.points, &h.xyz)?,
        },
        Some(Shape::HalfSpace(h)) => ObstacleShape::HalfSpace {
            normal: vec3(&format!("{field}.half_space.normal"), h.normal.as_ref())?,
        },
        Some(Shape::TriMesh(m)) => {
            if m.indices.len() % 3 != 0 {
                return Err(Error::invalid(
                    format!("{field}.tri_mesh.indices"),
                    format!(
                        "holds three indices per triangle, so a multiple of 3; got {}",
                        m.indices.len()
                    ),
                ));
            }
            ObstacleShape::TriMesh {
                vertices: shape_points(field, "tri_mesh", "vertices", &m.vertices, &m.xyz)?,
                indices: m
                    .indices
                    .chunks_exact(3)
                    .map(|t| [t[0], t[1], t[2]])
                    .collect(),
            }
        }
        Some(Shape::PointCloud(c)) => ObstacleShape::PointCloud {
            points: shape_points(field, "point_cloud", "points", &c.points, &c.xyz)?,
            radius: num("point_cloud.radius", c.radius)?,
        },
    };
    Ok(Obstacle::new(o.name.clone(), shape, pose))
}

/// An obstacle as a message (the inverse of [`obstacle`]). Hulls, meshes and clouds come in
/// the packed form (`xyz`), whichever form they arrived in: what they mean is the same, and
/// a large one is decoded and encoded without a message per point.
pub fn obstacle_out(o: &Obstacle) -> pb::Obstacle {
    use pb::obstacle::{self as po, Shape};
    let shape = match &o.shape {
        ObstacleShape::Cuboid { half_extents } => Shape::Cuboid(po::Cuboid {
            half_extents: Some(vec3_out(half_extents)),
        }),
        ObstacleShape::Ball { radius } => Shape::Ball(po::Ball { radius: *radius }),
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
            points: Vec::new(),
            xyz: xyz_out(points),
        }),
        ObstacleShape::TriMesh { vertices, indices } => Shape::TriMesh(po::TriMesh {
            vertices: Vec::new(),
            indices: indices.iter().flatten().copied().collect(),
            xyz: xyz_out(vertices),
        }),
        ObstacleShape::HalfSpace { normal } => Shape::HalfSpace(po::HalfSpace {
            normal: Some(vec3_out(normal)),
        }),
        ObstacleShape::PointCloud { points, radius } => Shape::PointCloud(po::PointCloud {
            points: Vec::new(),
            radius: *radius,
            xyz: xyz_out(points),
        }),
    };
    pb::Obstacle {
        name: o.name.clone(),
        world_from_shape: Some(pose_out(&o.world_from_shape)),
        shape: Some(shape),
    }
}

/// An update message as a [`WorldEdit`], every entry checked for form; `prefix` (e.g.
/// `world_update.`) goes before each field name in errors.
pub fn world_edit(prefix: &str, u: &pb::UpdateWorldRequest) -> Result<WorldEdit, Error> {
    if !u.replace_planes && !u.planes.is_empty() {
        return Err(Error::invalid(
            format!("{prefix}planes"),
            "given without replace_planes = true",
        ));
    }
    let planes = u
        .planes
        .iter()
        .enumerate()
        .map(|(i, p)| plane(&format!("{prefix}planes[{i}]"), p))
        .collect::<Result<Vec<_>, _>>()?;
    let add_obstacles = u
        .add_obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| obstacle(&format!("{prefix}add_obstacles[{i}]"), o))
        .collect::<Result<Vec<_>, _>>()?;
    let replace_obstacles = u
        .replace_obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| obstacle(&format!("{prefix}replace_obstacles[{i}]"), o))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(WorldEdit {
        planes: u.replace_planes.then_some(planes),
        clear_obstacles: u.clear_obstacles,
        add_obstacles,
        replace_obstacles,
    })
}

/// A refused edit of update `u` as the field it names; `prefix` as in [`world_edit`].
pub fn edit_error(prefix: &str, e: EditError, u: &pb::UpdateWorldRequest) -> Error {
    match e {
        EditError::Plane { index, source } => {
            Error::invalid(format!("{prefix}planes[{index}]"), source.to_string())
        }
        EditError::Obstacle {
            index,
            shape,
            source,
        } => obstacle_error(
            &format!("{prefix}add_obstacles[{index}]"),
            shape,
            is_packed(u.add_obstacles.get(index)),
            &source,
        ),
        EditError::Replacement {
            index,
            shape,
            source,
        } => obstacle_error(
            &format!("{prefix}replace_obstacles[{index}]"),
            shape,
            is_packed(u.replace_obstacles.get(index)),
            &source,
        ),
        e @ EditError::AmbiguousName { index, .. } => Error::invalid(
            format!("{prefix}replace_obstacles[{index}].name"),
            e.to_string(),
        ),
    }
}

/// Whether an obstacle's points came in the packed form (`xyz`).
fn is_packed(o: Option<&pb::Obstacle>) -> bool {
    use pb::obstacle::Shape;
    match o.and_then(|o| o.shape.as_ref()) {
        Some(Shape::ConvexHull(h)) => !h.xyz.is_empty(),
        Some(Shape::TriMesh(m)) => !m.xyz.is_empty(),
        Some(Shape::PointCloud(c)) => !c.xyz.is_empty(),
        _ => false,
    }
}

/// A refused obstacle as the field that holds the offending quantity, under `field` (the
/// obstacle's own field, e.g. `add_obstacles[2]`); `packed` when its points came in `xyz`.
fn obstacle_error(field: &str, shape: &str, packed: bool, source: &SceneError) -> Error {
    let points = |given: &str| {
        if packed {
            format!("{shape}.xyz")
        } else {
            format!("{shape}.{given}")
        }
    };
    // The scene names the quantity; the message names the field that holds it.
    let within = match source {
        SceneError::NotFinite { what, .. } | SceneError::NonPositive { what, .. } => match *what {
            "world_from_shape" => "world_from_shape".to_owned(),
            "hull point" | "cloud point" => points("points"),
            "mesh vertex" => points("vertices"),
            w => format!("{shape}.{w}"),
        },
        SceneError::DegenerateHull { .. } | SceneError::EmptyCloud { .. } => points("points"),
        SceneError::ZeroNormal { .. } => format!("{shape}.normal"),
        SceneError::EmptyMesh { .. }
        | SceneError::MeshIndexOutOfRange { .. }
        | SceneError::BadMesh { .. }
        | SceneError::NoSuchObstacle { .. } => shape.to_owned(),
    };
    Error::invalid(format!("{field}.{within}"), source.to_string())
}

/// A world's content as a message.
pub fn geometry_out(w: &World) -> pb::WorldGeometry {
    pb::WorldGeometry {
        planes: w.planes().iter().map(plane_out).collect(),
        obstacles: w.scene().obstacles().map(obstacle_out).collect(),
    }
}

/// Arcs as messages.
pub fn arcs_out(set: &ArcSet) -> Vec<pb::Arc> {
    set.arcs()
        .map(|(start, end)| pb::Arc { start, end })
        .collect()
}

/// An outcome as the proto enum.
pub fn outcome_out(o: Outcome) -> pb::Outcome {
    match o {
        Outcome::Ok => pb::Outcome::Ok,
        Outcome::Tracking => pb::Outcome::Tracking,
        Outcome::Unreachable => pb::Outcome::Unreachable,
        Outcome::WristUnsafe => pb::Outcome::WristUnsafe,
        Outcome::NoSafeElbow => pb::Outcome::NoSafeElbow,
        Outcome::JointLimits => pb::Outcome::JointLimits,
        Outcome::RateLimited => pb::Outcome::RateLimited,
        Outcome::VelocityLimited => pb::Outcome::VelocityLimited,
        Outcome::SolverFailed => pb::Outcome::SolverFailed,
    }
}

/// A clearance figure as a message.
pub fn min_clearance_out(m: &MinClearance) -> pb::MinClearance {
    pb::MinClearance {
        value: m.value,
        link: match m.link {
            Link::UpperArm => "upper_arm",
            Link::Forearm => "forearm",
            Link::Hand => "hand",
        }
        .to_owned(),
        obstacle: u32::try_from(m.obstacle).unwrap_or(u32::MAX),
    }
}

/// Diagnostics as a message.
pub fn diagnostics_out(d: &Diagnostics) -> pb::Diagnostics {
    pb::Diagnostics {
        plane_arcs: arcs_out(&d.plane_arcs),
        joint_arcs: arcs_out(&d.joint_arcs),
        safe_arcs: arcs_out(&d.safe_arcs),
        chosen_arc: d.chosen_arc.map(|(start, end)| pb::Arc { start, end }),
        min_clearance: d.min_clearance.as_ref().map(min_clearance_out),
        joint_margins: d.joint_margins.to_vec(),
        qp_iterations: d.qp_iterations,
        qp_status: d.qp_status.map(|s| s.name().to_owned()).unwrap_or_default(),
        used_fallback: d.used_fallback,
        world_version: d.world_version,
        qp_solves: d.linearisations,
        qp_certified: d.qp_certified,
        tracking_path: match d.tracking_path {
            None => "",
            Some(TrackingPath::Geodesic) => "geodesic",
            Some(TrackingPath::ElbowOnly) => "elbow_only",
            Some(TrackingPath::JointLine) => "joint_line",
            Some(TrackingPath::FirstOrder) => "first_order",
        }
        .to_owned(),
        tracking_probes: d.tracking_probes,
    }
}

/// A solution as a message, joints in the robot's convention.
pub fn solution_out(model: &ArmModel, s: &Solution) -> pb::Solution {
    pb::Solution {
        outcome: outcome_out(s.outcome) as i32,
        q: s.q.map(|q| joints_out(model, &q)).unwrap_or_default(),
        alpha: s.alpha,
        branch: s.branch.map(|b| u32::from(b.index())),
        diagnostics: Some(diagnostics_out(&s.diagnostics)),
        reached: s.reached.as_ref().map(pose_out),
        position_error: s.position_error,
        orientation_error: s.orientation_error,
        binding: s.binding.map(|b| b.to_string()).unwrap_or_default(),
        chose_start: s.chose_start,
    }
}

/// Optional measured joints (robot convention): empty for none, else as [`joints`].
pub fn measured(field: &str, model: &ArmModel, q: &[Real]) -> Result<Option<JointVector>, Error> {
    if q.is_empty() {
        Ok(None)
    } else {
        joints(field, model, q).map(Some)
    }
}

/// A session state from a message (joints in the robot's convention).
pub fn state(field: &str, model: &ArmModel, s: &pb::SessionState) -> Result<SessionState, Error> {
    Ok(SessionState {
        branch: branch(&format!("{field}.branch"), s.branch)?,
        alpha: finite(&format!("{field}.alpha"), s.alpha)?,
        q: joints(&format!("{field}.q"), model, &s.q)?,
        elbow: vec3(&format!("{field}.elbow"), s.elbow.as_ref())?,
        world_version: s.world_version,
    })
}

/// A session state as a message.
pub fn state_out(model: &ArmModel, s: &SessionState) -> pb::SessionState {
    pb::SessionState {
        branch: u32::from(s.branch.index()),
        alpha: s.alpha,
        q: joints_out(model, &s.q),
        elbow: Some(vec3_out(&s.elbow)),
        world_version: s.world_version,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64, w: f64) -> pb::Pose {
        pb::Pose {
            translation: Some(pb::Vec3 {
                x: 0.1,
                y: 0.2,
                z: 0.3,
            }),
            rotation: Some(pb::Quaternion { x, y, z, w }),
        }
    }

    #[test]
    fn quaternion_off_unit_beyond_tolerance_is_refused_naming_the_field() {
        let e = pose("target", Some(&p(0.0, 0.0, 0.0, 1.0 + 2e-6))).unwrap_err();
        assert!(e.to_string().starts_with("target.rotation:"), "{e}");
        assert!(pose("target", Some(&p(0.0, 0.0, 0.0, 1.0 + 5e-7))).is_ok());
    }

    #[test]
    fn pose_round_trips_through_the_message() {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let q = pose("p", Some(&p(0.0, s, 0.0, s))).unwrap();
        let back = pose("p", Some(&pose_out(&q))).unwrap();
        assert!((back.to_homogeneous() - q.to_homogeneous()).norm() < 1e-12);
        assert!((q.rotation.coords[1] - s).abs() < 1e-12, "y stays y");
    }

    #[test]
    fn every_resolver_option_reaches_its_setting_and_bad_values_are_named() {
        let d = ResolverSettings::default();
        let o = pb::ResolverOptions {
            safety_distance: Some(0.031),
            alpha_rate: Some(1.7),
            speed_margin_weight: Some(0.25),
            speed_lookahead: Some(2.5),
            swing_horizon: Some(0.125),
            singular_margin_scale: Some(0.75),
            descent_rotation_weight: Some(0.45),
        };
        let s = settings(&d, Some(&o)).unwrap();
        assert_eq!(
            (
                s.safety_distance,
                s.alpha_rate,
                s.speed_margin_weight,
                s.speed_lookahead,
                s.swing_horizon,
                s.singular_margin_scale,
                s.descent_rotation_weight
            ),
            (0.031, 1.7, 0.25, 2.5, 0.125, 0.75, 0.45)
        );
        let none = settings(&d, Some(&pb::ResolverOptions::default())).unwrap();
        assert_eq!(
            none.swing_horizon, d.swing_horizon,
            "unset keeps the default"
        );
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let e = settings(
                &d,
                Some(&pb::ResolverOptions {
                    swing_horizon: Some(bad),
                    ..Default::default()
                }),
            )
            .unwrap_err();
            assert!(e.to_string().starts_with("options.swing_horizon:"), "{e}");
        }
    }

    #[test]
    fn a_bad_point_of_a_cloud_is_named_by_its_index() {
        let identity = Some(p(0.0, 0.0, 0.0, 1.0));
        let mut points: Vec<pb::Vec3> = (0..1000)
            .map(|i| pb::Vec3 {
                x: f64::from(i) * 1e-3,
                y: 0.0,
                z: 0.5,
            })
            .collect();
        let cloud = |points: Vec<pb::Vec3>| pb::Obstacle {
            name: "scan".into(),
            world_from_shape: identity,
            shape: Some(pb::obstacle::Shape::PointCloud(pb::obstacle::PointCloud {
                points,
                radius: 0.005,
                xyz: Vec::new(),
            })),
        };
        assert!(obstacle("o", &cloud(points.clone())).is_ok());
        points[737].y = f64::NAN;
        let e = obstacle("o", &cloud(points)).unwrap_err();
        assert!(
            e.to_string().starts_with("o.point_cloud.points[737].y:"),
            "{e}"
        );
    }

    /// A hull, a mesh and a cloud of the same numbers, one message each way.
    fn bulk_shapes(points: &[pb::Vec3], packed: bool) -> Vec<pb::Obstacle> {
        use pb::obstacle::{ConvexHull, PointCloud, Shape, TriMesh};
        let (vec3s, xyz) = if packed {
            (
                Vec::new(),
                points.iter().flat_map(|p| [p.x, p.y, p.z]).collect(),
            )
        } else {
            (points.to_vec(), Vec::new())
        };
        let pose = Some(p(0.0, 0.6, 0.0, 0.8));
        [
            Shape::ConvexHull(ConvexHull {
                points: vec3s.clone(),
                xyz: xyz.clone(),
            }),
            Shape::TriMesh(TriMesh {
                vertices: vec3s.clone(),
                indices: vec![0, 1, 2, 2, 1, 3],
                xyz: xyz.clone(),
            }),
            Shape::PointCloud(PointCloud {
                points: vec3s,
                radius: 0.005,
                xyz,
            }),
        ]
        .into_iter()
        .map(|shape| pb::Obstacle {
            name: "bulk".into(),
            world_from_shape: pose,
            shape: Some(shape),
        })
        .collect()
    }

    fn some_points(n: usize) -> Vec<pb::Vec3> {
        (0..n)
            .map(|i| {
                let t = i as f64;
                pb::Vec3 {
                    x: (0.37 * t).sin(),
                    y: (0.11 * t).cos() * 0.5,
                    z: 1e-3 * t - 0.2,
                }
            })
            .collect()
    }

    #[test]
    fn packed_and_vec3_points_build_the_same_obstacles() {
        let points = some_points(500);
        let a = bulk_shapes(&points, false);
        let b = bulk_shapes(&points, true);
        for (x, y) in a.iter().zip(&b) {
            let (x, y) = (obstacle("o", x).unwrap(), obstacle("o", y).unwrap());
            assert_eq!(x, y);
            // The domain value holds the numbers as sent, in order.
            let held = match &x.shape {
                ObstacleShape::ConvexHull { points } => points,
                ObstacleShape::TriMesh { vertices, .. } => vertices,
                ObstacleShape::PointCloud { points, .. } => points,
                other => panic!("{other:?}"),
            };
            assert_eq!(held.len(), points.len());
            for (h, p) in held.iter().zip(&points) {
                assert_eq!((h.x, h.y, h.z), (p.x, p.y, p.z));
            }
        }
    }

    #[test]
    fn an_obstacle_round_trips_through_its_message_in_the_packed_form() {
        use pb::obstacle::Shape;
        for m in bulk_shapes(&some_points(64), false) {
            let o = obstacle("o", &m).unwrap();
            let out = obstacle_out(&o);
            match out.shape.as_ref().unwrap() {
                Shape::ConvexHull(h) => assert!(h.points.is_empty() && h.xyz.len() == 192),
                Shape::TriMesh(t) => assert!(t.vertices.is_empty() && t.xyz.len() == 192),
                Shape::PointCloud(c) => assert!(c.points.is_empty() && c.xyz.len() == 192),
                other => panic!("{other:?}"),
            }
            assert_eq!(obstacle("o", &out).unwrap(), o);
        }
    }

    #[test]
    fn bad_packed_points_are_refused_naming_the_field_and_the_point() {
        use pb::obstacle::Shape;
        let points = some_points(1000);
        let field = |m: &pb::Obstacle| match m.shape.as_ref().unwrap() {
            Shape::ConvexHull(_) => "convex_hull",
            Shape::TriMesh(_) => "tri_mesh",
            _ => "point_cloud",
        };
        fn xyz(m: &mut pb::Obstacle) -> &mut Vec<Real> {
            match m.shape.as_mut().unwrap() {
                Shape::ConvexHull(h) => &mut h.xyz,
                Shape::TriMesh(t) => &mut t.xyz,
                Shape::PointCloud(c) => &mut c.xyz,
                _ => unreachable!("bulk shapes only"),
            }
        }
        let both = bulk_shapes(&points, false)
            .into_iter()
            .zip(bulk_shapes(&points, true));
        for (mut m, packed) in both {
            let f = field(&m);
            // Both encodings at once.
            *xyz(&mut m) = xyz(&mut packed.clone()).clone();
            let e = obstacle("o", &m).unwrap_err().to_string();
            assert!(e.starts_with(&format!("o.{f}.xyz: ")), "{e}");
            assert!(e.contains("not both"), "{e}");
            // A length that is not a multiple of 3.
            let mut m = packed.clone();
            xyz(&mut m).pop();
            let e = obstacle("o", &m).unwrap_err().to_string();
            assert!(e.starts_with(&format!("o.{f}.xyz: ")), "{e}");
            assert!(e.contains("2999"), "{e}");
            // A bad value: its index in `xyz` and its point's.
            for (k, bad) in [
                (2212, f64::NAN),
                (0, f64::INFINITY),
                (2999, f64::NEG_INFINITY),
            ] {
                let mut m = packed.clone();
                xyz(&mut m)[k] = bad;
                let e = obstacle("o", &m).unwrap_err().to_string();
                let axis = ["x", "y", "z"][k % 3];
                assert!(
                    e.starts_with(&format!(
                        "o.{f}.xyz[{k}]: must be finite (point {}, {axis})",
                        k / 3
                    )),
                    "{e}"
                );
            }
        }
    }

    #[test]
    fn a_scene_refusal_names_the_encoding_the_points_came_in() {
        let flat: Vec<pb::Vec3> = (0..8)
            .map(|i| pb::Vec3 {
                x: f64::from(i),
                y: f64::from(i % 3),
                z: 0.0,
            })
            .collect();
        for packed in [false, true] {
            let hull = bulk_shapes(&flat, packed).swap_remove(0);
            let u = pb::UpdateWorldRequest {
                add_obstacles: vec![hull],
                ..Default::default()
            };
            let e = world_edit("", &u)
                .unwrap()
                .apply(&mut World::new())
                .map_err(|e| edit_error("", e, &u))
                .unwrap_err()
                .to_string();
            let want = if packed { "xyz" } else { "points" };
            assert!(
                e.starts_with(&format!("add_obstacles[0].convex_hull.{want}: ")),
                "{e}"
            );
        }
    }

    #[test]
    fn nan_and_missing_fields_are_named() {
        let e = pose("a", Some(&p(f64::NAN, 0.0, 0.0, 1.0))).unwrap_err();
        assert!(e.to_string().starts_with("a.rotation.x:"), "{e}");
        let e = pose("a", None).unwrap_err();
        assert!(e.to_string().starts_with("a:"), "{e}");
    }

    fn any_f64() -> impl proptest::strategy::Strategy<Value = f64> {
        use proptest::prelude::*;
        prop_oneof![
            any::<f64>(),
            -2.0..2.0f64,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(0.0)
        ]
    }

    proptest::proptest! {
        /// The validators never panic, and whatever they accept is finite and unit.
        #[test]
        fn validators_never_panic(v in proptest::collection::vec(any_f64(), 7..=9)) {
            let raw = pb::Pose {
                translation: Some(pb::Vec3 { x: v[0], y: v[1], z: v[2] }),
                rotation: Some(pb::Quaternion { x: v[3], y: v[4], z: v[5], w: v[6] }),
            };
            if let Ok(p) = pose("p", Some(&raw)) {
                proptest::prop_assert!(p.to_homogeneous().iter().all(|x| x.is_finite()));
                proptest::prop_assert!((p.rotation.norm() - 1.0).abs() < 1e-12);
            }
            let m = crate::robot::Catalogue::builtin();
            let _ = joints("q", &m.robots()[0], &v);
            let plane_msg = pb::Plane { normal: raw.translation, offset: v[6], ..Default::default() };
            let _ = plane("plane", &plane_msg);
            // Packed points of any length and value: refused or accepted as finite points.
            if let Ok(ps) = shape_points("o", "point_cloud", "points", &[], &v) {
                proptest::prop_assert_eq!(ps.len() * 3, v.len());
                proptest::prop_assert!(ps.iter().all(|p| p.iter().all(|x| x.is_finite())));
            }
        }
    }
}
