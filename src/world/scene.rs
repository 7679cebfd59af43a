//! Obstacles and the scene that holds them.
//!
//! An [`Obstacle`] is a shape in its own frame plus the pose `world_from_shape`. The
//! [`Scene`] validates each obstacle once, builds its parry3d-f64 shape once, and precomputes
//! everything a clearance query needs in the *world* frame: the world axis-aligned bounding box
//! (for the cheap influence test) and, for balls, capsules and half-spaces, the world-frame
//! centre / core segment / plane used by the analytic paths of [`clearance`](mod@crate::world::clearance).
//!
//! Every change (add, replace, remove, clear) bumps [`Scene::version`], so a caller can cache
//! results keyed on it.

use std::borrow::Cow;
use std::sync::Arc;

use parry3d_f64::math::{Pose as PPose, Rotation as PRotation, Vector as PVector};
use parry3d_f64::shape::SharedShape;

use crate::world::cloud::CloudTree;
use crate::world::mesh::MeshTree;

use crate::math::{Mat3, Pose, Real, Vec3};

/// Relative size, against the hull's extent, below which the points of a convex hull are
/// taken to lie on a line or plane (a degenerate hull with no volume).
pub const HULL_DEGENERACY_TOL: Real = 1e-9;

/// A half-space normal shorter than this (dimensionless) is rejected as zero; any longer
/// one is normalised on insertion.
pub const MIN_NORMAL_LENGTH: Real = 1e-9;

/// The geometry of an obstacle in its own frame (`shape` frame), metres.
#[derive(Debug, Clone, PartialEq)]
pub enum ObstacleShape {
    /// A box centred on the shape origin, axes along the shape axes.
    Cuboid {
        /// Half side lengths along x, y, z, metres; each finite and > 0.
        half_extents: Vec3,
    },
    /// A sphere centred on the shape origin.
    Ball {
        /// Radius, metres; finite and > 0.
        radius: Real,
    },
    /// A capsule whose core segment runs from `(0, 0, −half_height)` to `(0, 0, half_height)`.
    Capsule {
        /// Half length of the core segment along z, metres; finite and ≥ 0 (0 is a ball).
        half_height: Real,
        /// Radius, metres; finite and > 0.
        radius: Real,
    },
    /// A solid cylinder with its axis along z, centred on the shape origin.
    Cylinder {
        /// Half height along z, metres; finite and > 0.
        half_height: Real,
        /// Radius, metres; finite and > 0.
        radius: Real,
    },
    /// The convex hull of points given in the shape frame, metres. At least four points that
    /// span a volume.
    ConvexHull {
        /// The points, shape frame, metres; finite.
        points: Vec<Vec3>,
    },
    /// A triangle mesh. A *closed* mesh (watertight and consistently oriented: every edge
    /// shared by exactly two triangles running along it in opposite directions) bounds a solid
    /// on the side its triangle normals `(v1 − v0) × (v2 − v0)` point away from, and a link
    /// inside it is penetrating; any other mesh is an open surface (thin shell), and only its
    /// triangles are obstacles. See [`mesh`](mod@crate::world::mesh).
    TriMesh {
        /// Vertices, shape frame, metres; finite, at least one.
        vertices: Vec<Vec3>,
        /// Triangles as indices into `vertices`; at least one, each index in range.
        indices: Vec<[u32; 3]>,
    },
    /// The half-space bounded by the plane through the shape origin with normal `normal`.
    ///
    /// As in parry, `normal` is the *outward* normal: the **solid** side is the one the normal
    /// points away from, `{x : normal · x ≤ 0}` in the shape frame, and the free side is
    /// `normal · x > 0`. A floor at z = 0 with free space above is `normal = (0, 0, 1)`.
    HalfSpace {
        /// Outward normal, shape frame; finite and non-zero (normalised on insertion).
        normal: Vec3,
    },
    /// Sensor points, each the centre of a ball of radius `radius`: the obstacle is the union
    /// of the balls. Meant to be replaced by name at sensor rate
    /// ([`WorldEdit::replace_obstacles`](crate::world::WorldEdit::replace_obstacles)).
    PointCloud {
        /// The points, shape frame, metres; finite, at least one.
        points: Vec<Vec3>,
        /// Radius of every point's ball, metres; finite and > 0 (the sensor's resolution or
        /// noise, so that the balls cover the surface they sample).
        radius: Real,
    },
}

impl ObstacleShape {
    /// The kind's key in world files and the proto (`cuboid`, `ball`, `capsule`, `cylinder`,
    /// `convex_hull`, `tri_mesh`, `half_space`, `point_cloud`).
    pub fn key(&self) -> &'static str {
        match self {
            ObstacleShape::Cuboid { .. } => "cuboid",
            ObstacleShape::Ball { .. } => "ball",
            ObstacleShape::Capsule { .. } => "capsule",
            ObstacleShape::Cylinder { .. } => "cylinder",
            ObstacleShape::ConvexHull { .. } => "convex_hull",
            ObstacleShape::TriMesh { .. } => "tri_mesh",
            ObstacleShape::HalfSpace { .. } => "half_space",
            ObstacleShape::PointCloud { .. } => "point_cloud",
        }
    }

    /// A short name of the kind of shape, for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            ObstacleShape::Cuboid { .. } => "cuboid",
            ObstacleShape::Ball { .. } => "ball",
            ObstacleShape::Capsule { .. } => "capsule",
            ObstacleShape::Cylinder { .. } => "cylinder",
            ObstacleShape::ConvexHull { .. } => "convex hull",
            ObstacleShape::TriMesh { .. } => "triangle mesh",
            ObstacleShape::HalfSpace { .. } => "half-space",
            ObstacleShape::PointCloud { .. } => "point cloud",
        }
    }
}

/// One obstacle: a named shape placed in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// A caller-chosen name, reported in errors (need not be unique).
    pub name: String,
    /// The geometry, shape frame.
    pub shape: ObstacleShape,
    /// The shape frame in the world (metres).
    pub world_from_shape: Pose,
}

impl Obstacle {
    /// An obstacle named `name` with geometry `shape` placed at `world_from_shape`.
    pub fn new(name: impl Into<String>, shape: ObstacleShape, world_from_shape: Pose) -> Self {
        Obstacle {
            name: name.into(),
            shape,
            world_from_shape,
        }
    }
}

/// Why an obstacle was refused, or a scene index was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    /// A size, point, normal or pose entry is NaN or infinite.
    #[error("obstacle {name:?}: {what} is not finite")]
    NotFinite {
        /// The obstacle's name.
        name: String,
        /// Which quantity.
        what: &'static str,
    },
    /// A size that must be positive is zero or negative (or negative where 0 is allowed).
    #[error("obstacle {name:?}: {what} = {value} m must be positive")]
    NonPositive {
        /// The obstacle's name.
        name: String,
        /// Which quantity.
        what: &'static str,
        /// The value given, metres.
        value: Real,
    },
    /// A convex hull with fewer than four points, or points on a line or plane.
    #[error(
        "obstacle {name:?}: convex hull of {points} points is degenerate (needs ≥ 4 points spanning a volume)"
    )]
    DegenerateHull {
        /// The obstacle's name.
        name: String,
        /// How many points were given.
        points: usize,
    },
    /// A triangle mesh without vertices or without triangles.
    #[error(
        "obstacle {name:?}: triangle mesh has {vertices} vertices and {triangles} triangles; needs at least one of each"
    )]
    EmptyMesh {
        /// The obstacle's name.
        name: String,
        /// How many vertices were given.
        vertices: usize,
        /// How many triangles were given.
        triangles: usize,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error(
        "obstacle {name:?}: triangle {triangle} uses vertex {index}, but there are only {vertices} vertices"
    )]
    MeshIndexOutOfRange {
        /// The obstacle's name.
        name: String,
        /// 0-based triangle number.
        triangle: usize,
        /// The offending index.
        index: u32,
        /// How many vertices there are.
        vertices: usize,
    },
    /// A mesh too large to index (more than 2²⁹ triangles), or another structural reason.
    #[error("obstacle {name:?}: triangle mesh rejected: {reason}")]
    BadMesh {
        /// The obstacle's name.
        name: String,
        /// Why.
        reason: String,
    },
    /// A point cloud without points.
    #[error("obstacle {name:?}: point cloud has no points; needs at least one")]
    EmptyCloud {
        /// The obstacle's name.
        name: String,
    },
    /// A half-space normal of (near) zero length.
    #[error("obstacle {name:?}: half-space normal has length {length:e}; it must be non-zero")]
    ZeroNormal {
        /// The obstacle's name.
        name: String,
        /// Its length.
        length: Real,
    },
    /// A scene index past the end.
    #[error("obstacle index {index} out of range: the scene has {len} obstacles")]
    NoSuchObstacle {
        /// The index given.
        index: usize,
        /// How many obstacles there are.
        len: usize,
    },
}

/// An axis-aligned box in the world frame, metres. Unbounded boxes (half-spaces) have infinite
/// coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldAabb {
    /// Lower corner, world frame, metres.
    pub mins: Vec3,
    /// Upper corner, world frame, metres.
    pub maxs: Vec3,
}

impl WorldAabb {
    /// The Euclidean distance between two boxes, metres (0 when they overlap). A lower bound
    /// on the distance between anything inside them.
    #[inline]
    pub fn distance(&self, other: &WorldAabb) -> Real {
        let mut s = 0.0;
        for k in 0..3 {
            let gap = (self.mins[k] - other.maxs[k]).max(other.mins[k] - self.maxs[k]);
            if gap > 0.0 {
                s += gap * gap;
            }
        }
        s.sqrt()
    }
}

/// World-frame data for the analytic clearance paths, computed once per obstacle.
#[derive(Debug, Clone)]
pub(crate) enum Prepared {
    /// A sphere: centre (world) and radius.
    Ball { center: Vec3, radius: Real },
    /// A capsule: world core segment `a`–`b` and radius.
    Capsule { a: Vec3, b: Vec3, radius: Real },
    /// A box: world centre, `world_from_box` rotation, half extents, plus parry's shape for
    /// the penetrating case.
    Cuboid {
        center: Vec3,
        rotation: Mat3,
        half_extents: Vec3,
        shape: SharedShape,
        pose: PPose,
    },
    /// A solid cylinder: world centre, unit world axis, half height, radius, plus parry's
    /// shape for the penetrating case.
    Cylinder {
        center: Vec3,
        axis: Vec3,
        half_height: Real,
        radius: Real,
        shape: SharedShape,
        pose: PPose,
    },
    /// A half-space: unit outward world normal `n` and offset `d`, signed distance of `x` is
    /// `n · x − d` (negative inside the solid).
    HalfSpace { normal: Vec3, offset: Real },
    /// A triangle mesh: world-frame triangles in a box tree.
    Mesh(MeshTree),
    /// A point cloud: world-frame ball centres in a box tree.
    Cloud(CloudTree),
    /// Anything else: parry's shape at its parry pose.
    General { shape: SharedShape, pose: PPose },
}

/// One validated obstacle with its derived data.
#[derive(Debug, Clone)]
pub(crate) struct Entry {
    pub(crate) obstacle: Obstacle,
    pub(crate) prepared: Prepared,
    pub(crate) aabb: WorldAabb,
}

/// The obstacles of a work cell, validated, with parry shapes built once and world AABBs
/// precomputed.
///
/// Obstacles are addressed by index (insertion order); [`Scene::remove`] shifts later indices
/// down by one.
///
/// # Examples
/// ```
/// use elbowroom::math::{Pose, Vec3};
/// use elbowroom::world::{Obstacle, ObstacleShape, Scene};
/// let mut scene = Scene::new();
/// let v0 = scene.version();
/// let floor = Obstacle::new(
///     "floor",
///     ObstacleShape::HalfSpace { normal: Vec3::z() },
///     Pose::identity(),
/// );
/// assert_eq!(scene.add(floor).unwrap(), 0);
/// assert!(scene.version() > v0);
/// assert!(scene.add(Obstacle::new("bad", ObstacleShape::Ball { radius: -1.0 }, Pose::identity())).is_err());
/// assert_eq!(scene.len(), 1);
/// ```
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// Shared, so that copying a scene to change one obstacle (a world update) copies pointers,
    /// not meshes.
    entries: Vec<Arc<Entry>>,
    version: u64,
}

impl Scene {
    /// An empty scene at version 0.
    pub fn new() -> Self {
        Scene::default()
    }

    /// A scene holding `obstacles`, in order.
    ///
    /// # Errors
    /// The first [`SceneError`] of [`Scene::add`].
    pub fn from_obstacles(
        obstacles: impl IntoIterator<Item = Obstacle>,
    ) -> Result<Self, SceneError> {
        let mut scene = Scene::new();
        for o in obstacles {
            scene.add(o)?;
        }
        Ok(scene)
    }

    /// Validates and adds an obstacle, returning its index. The scene is unchanged on error.
    ///
    /// # Errors
    /// [`SceneError`] for a non-finite pose, size or point, a non-positive size, a degenerate
    /// hull, an empty mesh or one with out-of-range indices, or a zero half-space normal.
    pub fn add(&mut self, obstacle: Obstacle) -> Result<usize, SceneError> {
        let entry = prepare(obstacle)?;
        self.entries.push(Arc::new(entry));
        self.version += 1;
        Ok(self.entries.len() - 1)
    }

    /// Replaces obstacle `index`, keeping its index. The scene is unchanged on error.
    ///
    /// # Errors
    /// [`SceneError::NoSuchObstacle`], or any error of [`Scene::add`].
    pub fn replace(&mut self, index: usize, obstacle: Obstacle) -> Result<Obstacle, SceneError> {
        let len = self.entries.len();
        if index >= len {
            return Err(SceneError::NoSuchObstacle { index, len });
        }
        let entry = prepare(obstacle)?;
        let old = std::mem::replace(&mut self.entries[index], Arc::new(entry));
        self.version += 1;
        Ok(Arc::unwrap_or_clone(old).obstacle)
    }

    /// [`Scene::replace`] without handing back the old obstacle, which other versions of the
    /// scene may still share (handing it back would copy it).
    pub(crate) fn set(&mut self, index: usize, obstacle: Obstacle) -> Result<(), SceneError> {
        let len = self.entries.len();
        if index >= len {
            return Err(SceneError::NoSuchObstacle { index, len });
        }
        self.entries[index] = Arc::new(prepare(obstacle)?);
        self.version += 1;
        Ok(())
    }

    /// Removes obstacle `index` and returns it; later obstacles move down one index.
    ///
    /// # Errors
    /// [`SceneError::NoSuchObstacle`].
    pub fn remove(&mut self, index: usize) -> Result<Obstacle, SceneError> {
        let len = self.entries.len();
        if index >= len {
            return Err(SceneError::NoSuchObstacle { index, len });
        }
        let old = self.entries.remove(index);
        self.version += 1;
        Ok(Arc::unwrap_or_clone(old).obstacle)
    }

    /// Removes every obstacle (the version is bumped even if the scene was empty).
    pub fn clear(&mut self) {
        self.entries.clear();
        self.version += 1;
    }

    /// A counter bumped by every change; equal versions of the same scene hold the same
    /// obstacles.
    #[inline]
    pub fn version(&self) -> u64 {
        self.version
    }

    /// How many obstacles there are.
    #[inline]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no obstacles.
    #[inline]
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Obstacle `index`, as given (the half-space normal not yet normalised).
    #[inline]
    pub fn get(&self, index: usize) -> Option<&Obstacle> {
        self.entries.get(index).map(|e| &e.obstacle)
    }

    /// The obstacles in index order.
    pub fn obstacles(&self) -> impl ExactSizeIterator<Item = &Obstacle> + '_ {
        self.entries.iter().map(|e| &e.obstacle)
    }

    /// The world AABB of obstacle `index` (infinite for half-spaces), metres.
    #[inline]
    pub fn aabb(&self, index: usize) -> Option<WorldAabb> {
        self.entries.get(index).map(|e| e.aabb)
    }

    /// Whether obstacle `index` is a closed triangle mesh (a solid whose inside is penetration);
    /// `Some(false)` for an open one, `None` for other shapes or a bad index.
    pub fn mesh_is_closed(&self, index: usize) -> Option<bool> {
        match &self.entries.get(index)?.prepared {
            Prepared::Mesh(m) => Some(m.is_closed()),
            _ => None,
        }
    }

    /// The prepared entries, for the clearance queries.
    #[inline]
    pub(crate) fn entries(&self) -> &[Arc<Entry>] {
        &self.entries
    }
}

/// nalgebra vector → parry (glam) vector, by components.
#[inline]
pub(crate) fn to_parry_vector(v: &Vec3) -> PVector {
    PVector::new(v.x, v.y, v.z)
}

/// parry (glam) vector → nalgebra vector, by components.
#[inline]
pub(crate) fn from_parry_vector(v: PVector) -> Vec3 {
    Vec3::new(v.x, v.y, v.z)
}

/// nalgebra pose → parry pose, by components.
#[inline]
pub(crate) fn to_parry_pose(p: &Pose) -> PPose {
    let q = p.rotation.quaternion();
    PPose::from_parts(
        to_parry_vector(&p.translation.vector),
        PRotation::from_xyzw(q.i, q.j, q.k, q.w),
    )
}

/// A shape-frame point in the world frame.
#[inline]
fn to_world(pose: &Pose, v: &Vec3) -> Vec3 {
    pose.rotation * v + pose.translation.vector
}

/// `points` (shape frame) in the world frame: the points themselves when `pose` is the
/// identity, as a sensor's points (after the sensor pipeline's own transforms) or a cell's CAD
/// export often are, so that a large cloud or mesh is not copied for nothing.
fn in_world<'a>(pose: &Pose, points: &'a [Vec3]) -> Cow<'a, [Vec3]> {
    if *pose == Pose::identity() {
        Cow::Borrowed(points)
    } else {
        Cow::Owned(points.iter().map(|v| to_world(pose, v)).collect())
    }
}

/// Whether every coordinate is finite, in one pass without early exit (it vectorises; the
/// points of a cloud or mesh are almost always all finite).
fn all_finite(points: &[Vec3]) -> bool {
    points.iter().fold(true, |ok, v| {
        ok & v.x.is_finite() & v.y.is_finite() & v.z.is_finite()
    })
}

fn finite3(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Validates an obstacle and derives its world data.
fn prepare(obstacle: Obstacle) -> Result<Entry, SceneError> {
    let name = || obstacle.name.clone();
    let not_finite = |what| SceneError::NotFinite { name: name(), what };
    let positive = |what: &'static str, value: Real| -> Result<(), SceneError> {
        if !value.is_finite() {
            Err(not_finite(what))
        } else if value <= 0.0 {
            Err(SceneError::NonPositive {
                name: name(),
                what,
                value,
            })
        } else {
            Ok(())
        }
    };
    let pose = &obstacle.world_from_shape;
    let q = pose.rotation.quaternion();
    if !finite3(&pose.translation.vector) || !q.coords.iter().all(|x| x.is_finite()) {
        return Err(not_finite("world_from_shape"));
    }
    let ppose = to_parry_pose(pose);
    let general = |shape: SharedShape| {
        let aabb = shape.compute_aabb(&ppose);
        (
            Prepared::General { shape, pose: ppose },
            WorldAabb {
                mins: from_parry_vector(aabb.mins),
                maxs: from_parry_vector(aabb.maxs),
            },
        )
    };
    let around = |a: Vec3, b: Vec3, r: Real| WorldAabb {
        mins: a.inf(&b).add_scalar(-r),
        maxs: a.sup(&b).add_scalar(r),
    };
    let (prepared, aabb) = match &obstacle.shape {
        ObstacleShape::Cuboid { half_extents } => {
            for k in 0..3 {
                positive("half_extents", half_extents[k])?;
            }
            let (general, aabb) = general(SharedShape::cuboid(
                half_extents.x,
                half_extents.y,
                half_extents.z,
            ));
            let Prepared::General { shape, pose: ppose } = general else {
                unreachable!("general() builds Prepared::General")
            };
            (
                Prepared::Cuboid {
                    center: pose.translation.vector,
                    rotation: pose.rotation.to_rotation_matrix().into_inner(),
                    half_extents: *half_extents,
                    shape,
                    pose: ppose,
                },
                aabb,
            )
        }
        ObstacleShape::Ball { radius } => {
            positive("radius", *radius)?;
            let center = pose.translation.vector;
            (
                Prepared::Ball {
                    center,
                    radius: *radius,
                },
                around(center, center, *radius),
            )
        }
        ObstacleShape::Capsule {
            half_height,
            radius,
        } => {
            positive("radius", *radius)?;
            if !half_height.is_finite() {
                return Err(not_finite("half_height"));
            }
            if *half_height < 0.0 {
                return Err(SceneError::NonPositive {
                    name: name(),
                    what: "half_height",
                    value: *half_height,
                });
            }
            let a = pose * nalgebra::Point3::new(0.0, 0.0, -half_height);
            let b = pose * nalgebra::Point3::new(0.0, 0.0, *half_height);
            (
                Prepared::Capsule {
                    a: a.coords,
                    b: b.coords,
                    radius: *radius,
                },
                around(a.coords, b.coords, *radius),
            )
        }
        ObstacleShape::Cylinder {
            half_height,
            radius,
        } => {
            positive("half_height", *half_height)?;
            positive("radius", *radius)?;
            // parry's cylinders run along y; ours along z. Rx(π/2) maps y to z.
            let y_to_z = Pose::from_parts(
                nalgebra::Translation3::identity(),
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::x_axis(),
                    std::f64::consts::FRAC_PI_2,
                ),
            );
            let cylinder_pose = to_parry_pose(&(pose * y_to_z));
            let shape = SharedShape::cylinder(*half_height, *radius);
            let aabb = shape.compute_aabb(&cylinder_pose);
            (
                Prepared::Cylinder {
                    center: pose.translation.vector,
                    axis: pose.rotation * Vec3::z(),
                    half_height: *half_height,
                    radius: *radius,
                    shape,
                    pose: cylinder_pose,
                },
                WorldAabb {
                    mins: from_parry_vector(aabb.mins),
                    maxs: from_parry_vector(aabb.maxs),
                },
            )
        }
        ObstacleShape::ConvexHull { points } => {
            if !all_finite(points) {
                return Err(not_finite("hull point"));
            }
            let degenerate = || SceneError::DegenerateHull {
                name: name(),
                points: points.len(),
            };
            if !spans_volume(points) {
                return Err(degenerate());
            }
            let pts: Vec<PVector> = points.iter().map(to_parry_vector).collect();
            let shape = SharedShape::convex_hull(&pts).ok_or_else(degenerate)?;
            general(shape)
        }
        ObstacleShape::TriMesh { vertices, indices } => {
            if vertices.is_empty() || indices.is_empty() {
                return Err(SceneError::EmptyMesh {
                    name: name(),
                    vertices: vertices.len(),
                    triangles: indices.len(),
                });
            }
            if !all_finite(vertices) {
                return Err(not_finite("mesh vertex"));
            }
            for (triangle, tri) in indices.iter().enumerate() {
                for &index in tri {
                    if index as usize >= vertices.len() {
                        return Err(SceneError::MeshIndexOutOfRange {
                            name: name(),
                            triangle,
                            index,
                            vertices: vertices.len(),
                        });
                    }
                }
            }
            if indices.len() >= 1 << 29 {
                return Err(SceneError::BadMesh {
                    name: name(),
                    reason: format!("{} triangles; at most 2^29 are supported", indices.len()),
                });
            }
            let mesh = MeshTree::new(&in_world(pose, vertices), indices);
            let aabb = mesh.aabb();
            (Prepared::Mesh(mesh), aabb)
        }
        ObstacleShape::PointCloud { points, radius } => {
            positive("radius", *radius)?;
            if points.is_empty() {
                return Err(SceneError::EmptyCloud { name: name() });
            }
            if !all_finite(points) {
                return Err(not_finite("cloud point"));
            }
            let cloud = CloudTree::new(&in_world(pose, points), *radius);
            let aabb = cloud.aabb();
            (Prepared::Cloud(cloud), aabb)
        }
        ObstacleShape::HalfSpace { normal } => {
            if !finite3(normal) {
                return Err(not_finite("normal"));
            }
            let length = normal.norm();
            if length < MIN_NORMAL_LENGTH {
                return Err(SceneError::ZeroNormal {
                    name: name(),
                    length,
                });
            }
            let n = pose.rotation * (normal / length);
            let offset = n.dot(&pose.translation.vector);
            let inf = Vec3::repeat(Real::INFINITY);
            (
                Prepared::HalfSpace { normal: n, offset },
                WorldAabb {
                    mins: -inf,
                    maxs: inf,
                },
            )
        }
    };
    Ok(Entry {
        obstacle,
        prepared,
        aabb,
    })
}

/// Whether finite points span a volume: a line through the two farthest-apart of a first
/// sweep, the point farthest from it, and the point farthest from that plane must all be
/// farther than [`HULL_DEGENERACY_TOL`] × extent. Cheap (three passes) and never panics,
/// unlike feeding a flat set to a hull algorithm.
fn spans_volume(points: &[Vec3]) -> bool {
    if points.len() < 4 {
        return false;
    }
    let p0 = points[0];
    let far = |from: &dyn Fn(&Vec3) -> Real| {
        points
            .iter()
            .map(|p| (from(p), *p))
            .fold((-1.0, p0), |acc, x| if x.0 > acc.0 { x } else { acc })
    };
    let (_, a) = far(&|p| (p - p0).norm());
    let (extent, b) = far(&|p| (p - a).norm());
    if extent <= 0.0 {
        return false;
    }
    let tol = HULL_DEGENERACY_TOL * extent;
    let u = (b - a) / extent;
    let (d_line, c) = far(&|p| {
        let v = p - a;
        (v - u * v.dot(&u)).norm()
    });
    if d_line <= tol {
        return false;
    }
    let n = u.cross(&(c - a)).normalize();
    let (d_plane, _) = far(&|p| (p - a).dot(&n).abs());
    d_plane > tol
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::pose_from_xyz_rpy;

    fn ob(shape: ObstacleShape) -> Obstacle {
        Obstacle::new(
            "o",
            shape,
            pose_from_xyz_rpy([0.1, 0.2, 0.3], [0.3, -0.2, 0.1]),
        )
    }

    fn cube_points() -> Vec<Vec3> {
        let mut v = Vec::new();
        for k in 0..8 {
            v.push(Vec3::new(
                (k & 1) as Real,
                ((k >> 1) & 1) as Real,
                ((k >> 2) & 1) as Real,
            ));
        }
        v
    }

    #[test]
    fn every_good_shape_is_accepted() {
        let shapes = [
            ObstacleShape::Cuboid {
                half_extents: Vec3::new(0.1, 0.2, 0.3),
            },
            ObstacleShape::Ball { radius: 0.1 },
            ObstacleShape::Capsule {
                half_height: 0.0,
                radius: 0.1,
            },
            ObstacleShape::Cylinder {
                half_height: 0.2,
                radius: 0.1,
            },
            ObstacleShape::ConvexHull {
                points: cube_points(),
            },
            ObstacleShape::TriMesh {
                vertices: vec![Vec3::zeros(), Vec3::x(), Vec3::y()],
                indices: vec![[0, 1, 2]],
            },
            ObstacleShape::HalfSpace {
                normal: Vec3::new(0.0, 0.0, 2.0),
            },
        ];
        let scene = Scene::from_obstacles(shapes.into_iter().map(ob)).unwrap();
        assert_eq!(scene.len(), 7);
        assert_eq!(scene.version(), 7);
        for i in 0..scene.len() {
            let b = scene.aabb(i).unwrap();
            assert!((0..3).all(|k| b.mins[k] <= b.maxs[k]), "{i}");
        }
        // The normal is kept as given but the prepared one is unit.
        match &scene.entries()[6].prepared {
            Prepared::HalfSpace { normal, .. } => assert!((normal.norm() - 1.0).abs() < 1e-15),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn every_bad_shape_is_rejected_with_its_error() {
        use ObstacleShape as S;
        let nan = Real::NAN;
        /// A bad shape and the check that its error is the expected one.
        type Case = (ObstacleShape, fn(&SceneError) -> bool);
        let cases: Vec<Case> = vec![
            (
                S::Cuboid {
                    half_extents: Vec3::new(0.1, 0.0, 0.1),
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NonPositive {
                            what: "half_extents",
                            ..
                        }
                    )
                },
            ),
            (
                S::Cuboid {
                    half_extents: Vec3::new(0.1, nan, 0.1),
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NotFinite {
                            what: "half_extents",
                            ..
                        }
                    )
                },
            ),
            (S::Ball { radius: -0.1 }, |e| {
                matches!(e, SceneError::NonPositive { what: "radius", .. })
            }),
            (
                S::Ball {
                    radius: Real::INFINITY,
                },
                |e| matches!(e, SceneError::NotFinite { what: "radius", .. }),
            ),
            (
                S::Capsule {
                    half_height: -0.1,
                    radius: 0.1,
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NonPositive {
                            what: "half_height",
                            ..
                        }
                    )
                },
            ),
            (
                S::Capsule {
                    half_height: 0.1,
                    radius: 0.0,
                },
                |e| matches!(e, SceneError::NonPositive { what: "radius", .. }),
            ),
            (
                S::Cylinder {
                    half_height: 0.0,
                    radius: 0.1,
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NonPositive {
                            what: "half_height",
                            ..
                        }
                    )
                },
            ),
            (
                S::ConvexHull {
                    points: cube_points()[..3].to_vec(),
                },
                |e| matches!(e, SceneError::DegenerateHull { points: 3, .. }),
            ),
            (
                // Eight points on the plane z = 0.
                S::ConvexHull {
                    points: cube_points()
                        .iter()
                        .map(|p| Vec3::new(p.x, p.y, 0.0))
                        .collect(),
                },
                |e| matches!(e, SceneError::DegenerateHull { points: 8, .. }),
            ),
            (
                S::ConvexHull {
                    points: (0..6)
                        .map(|k| Vec3::new(k as Real, 2.0 * k as Real, 0.5))
                        .collect(),
                },
                |e| matches!(e, SceneError::DegenerateHull { .. }),
            ),
            (
                S::ConvexHull {
                    points: vec![Vec3::zeros(); 5],
                },
                |e| matches!(e, SceneError::DegenerateHull { .. }),
            ),
            (
                S::ConvexHull {
                    points: {
                        let mut p = cube_points();
                        p[2].y = nan;
                        p
                    },
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NotFinite {
                            what: "hull point",
                            ..
                        }
                    )
                },
            ),
            (
                S::TriMesh {
                    vertices: vec![Vec3::zeros(), Vec3::x(), Vec3::y()],
                    indices: vec![],
                },
                |e| matches!(e, SceneError::EmptyMesh { triangles: 0, .. }),
            ),
            (
                S::TriMesh {
                    vertices: vec![],
                    indices: vec![[0, 0, 0]],
                },
                |e| matches!(e, SceneError::EmptyMesh { vertices: 0, .. }),
            ),
            (
                S::TriMesh {
                    vertices: vec![Vec3::zeros(), Vec3::x(), Vec3::y()],
                    indices: vec![[0, 1, 2], [2, 3, 0]],
                },
                |e| {
                    matches!(
                        e,
                        SceneError::MeshIndexOutOfRange {
                            triangle: 1,
                            index: 3,
                            vertices: 3,
                            ..
                        }
                    )
                },
            ),
            (
                S::HalfSpace {
                    normal: Vec3::zeros(),
                },
                |e| matches!(e, SceneError::ZeroNormal { .. }),
            ),
            (
                S::HalfSpace {
                    normal: Vec3::new(0.0, nan, 1.0),
                },
                |e| matches!(e, SceneError::NotFinite { what: "normal", .. }),
            ),
            (
                S::PointCloud {
                    points: vec![],
                    radius: 0.01,
                },
                |e| matches!(e, SceneError::EmptyCloud { .. }),
            ),
            (
                S::PointCloud {
                    points: vec![Vec3::zeros()],
                    radius: 0.0,
                },
                |e| matches!(e, SceneError::NonPositive { what: "radius", .. }),
            ),
            (
                S::PointCloud {
                    points: vec![Vec3::zeros(), Vec3::new(0.1, nan, 0.0)],
                    radius: 0.01,
                },
                |e| {
                    matches!(
                        e,
                        SceneError::NotFinite {
                            what: "cloud point",
                            ..
                        }
                    )
                },
            ),
        ];
        let mut scene = Scene::new();
        for (shape, is_expected) in cases {
            let kind = shape.kind();
            let err = scene.add(ob(shape)).expect_err(kind);
            assert!(is_expected(&err), "{kind}: {err}");
            // Messages name the obstacle.
            assert!(err.to_string().contains("\"o\""), "{err}");
        }
        // A cloud already in the world frame (identity pose) is read in place: checked all the
        // same.
        let err = scene
            .add(Obstacle::new(
                "o",
                S::PointCloud {
                    points: vec![Vec3::zeros(), Vec3::new(0.1, 0.0, Real::INFINITY)],
                    radius: 0.01,
                },
                Pose::identity(),
            ))
            .expect_err("a non-finite point");
        assert!(
            matches!(
                err,
                SceneError::NotFinite {
                    what: "cloud point",
                    ..
                }
            ),
            "{err}"
        );
        assert!(scene.is_empty());
        assert_eq!(scene.version(), 0, "failed adds must not bump the version");

        let mut bad_pose = ob(ObstacleShape::Ball { radius: 0.1 });
        bad_pose.world_from_shape.translation.vector.x = nan;
        assert!(matches!(
            scene.add(bad_pose),
            Err(SceneError::NotFinite {
                what: "world_from_shape",
                ..
            })
        ));
    }

    #[test]
    fn version_bumps_on_every_change_and_indices_are_checked() {
        let mut s = Scene::new();
        let ball = || ob(ObstacleShape::Ball { radius: 0.1 });
        s.add(ball()).unwrap();
        s.add(ball()).unwrap();
        assert_eq!(s.version(), 2);
        s.replace(1, ob(ObstacleShape::Ball { radius: 0.2 }))
            .unwrap();
        assert_eq!(s.version(), 3);
        assert_eq!(s.get(1).unwrap().shape, ObstacleShape::Ball { radius: 0.2 });
        assert_eq!(
            s.replace(2, ball()),
            Err(SceneError::NoSuchObstacle { index: 2, len: 2 })
        );
        assert!(
            s.replace(0, ob(ObstacleShape::Ball { radius: 0.0 }))
                .is_err()
        );
        assert_eq!(s.version(), 3);
        s.remove(0).unwrap();
        assert_eq!(s.version(), 4);
        assert_eq!(s.len(), 1);
        assert!(s.remove(5).is_err());
        s.clear();
        assert_eq!(s.version(), 5);
        assert!(s.is_empty());
    }

    #[test]
    fn aabb_distance_is_euclidean_gap() {
        let a = WorldAabb {
            mins: Vec3::zeros(),
            maxs: Vec3::repeat(1.0),
        };
        let b = WorldAabb {
            mins: Vec3::new(4.0, 5.0, 0.5),
            maxs: Vec3::new(6.0, 6.0, 0.7),
        };
        assert!((a.distance(&b) - 5.0).abs() < 1e-15);
        assert_eq!(a.distance(&a), 0.0);
    }
}
