//! A robot's world: safe-side planes plus a scene of obstacles, with one version number that
//! every solution reports.
//!
//! Planes are given in the **world** frame (`n·x + d ≥ 0` is safe); the resolver maps them into
//! each robot's base frame. Obstacles are posed in the world frame too.

use crate::math::{Pose, Real};
use crate::redundancy::Plane;
use crate::world::{Obstacle, Scene, SceneError};

/// Planes and obstacles, world frame.
#[derive(Debug, Clone, Default)]
pub struct World {
    planes: Vec<Plane>,
    scene: Scene,
    version: u64,
}

impl World {
    /// An empty world at version 0.
    pub fn new() -> Self {
        World::default()
    }

    /// A world from planes and obstacles.
    ///
    /// # Errors
    /// The first [`SceneError`] of an obstacle.
    pub fn from_parts(
        planes: Vec<Plane>,
        obstacles: impl IntoIterator<Item = Obstacle>,
    ) -> Result<Self, SceneError> {
        Ok(World {
            planes,
            scene: Scene::from_obstacles(obstacles)?,
            version: 1,
        })
    }

    /// Safe-side planes, world frame.
    pub fn planes(&self) -> &[Plane] {
        &self.planes
    }

    /// The obstacles.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Bumped by every change (planes or obstacles); starts at 0 for an empty world.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Sets the version: a store of several worlds stamps each change with its own revision,
    /// so that a name's versions only grow across deletes and re-creations.
    pub fn set_version(&mut self, version: u64) {
        self.version = version;
    }

    /// Replaces the planes.
    pub fn set_planes(&mut self, planes: Vec<Plane>) {
        self.planes = planes;
        self.version += 1;
    }

    /// Replaces the scene of obstacles.
    pub fn set_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.version += 1;
    }

    /// Adds an obstacle, returning its index.
    ///
    /// # Errors
    /// [`SceneError`]; the world is unchanged on error.
    pub fn add_obstacle(&mut self, obstacle: Obstacle) -> Result<usize, SceneError> {
        let i = self.scene.add(obstacle)?;
        self.version += 1;
        Ok(i)
    }

    /// Replaces every obstacle.
    ///
    /// # Errors
    /// [`SceneError`]; the world is unchanged on error.
    pub fn set_obstacles(
        &mut self,
        obstacles: impl IntoIterator<Item = Obstacle>,
    ) -> Result<(), SceneError> {
        self.scene = Scene::from_obstacles(obstacles)?;
        self.version += 1;
        Ok(())
    }

    /// Mutable access to the scene for fine-grained edits; bumps the version.
    pub fn scene_mut(&mut self) -> &mut Scene {
        self.version += 1;
        &mut self.scene
    }

    /// Whether there is nothing to avoid.
    pub fn is_empty(&self) -> bool {
        self.planes.is_empty() && self.scene.is_empty()
    }
}

/// A world-frame plane expressed in a robot's base frame, given `world_from_base`.
///
/// With `x_w = R x_b + t`: `n·x_w + d = (Rᵀn)·x_b + (n·t + d)`.
pub fn plane_in_base(plane: &Plane, world_from_base: &Pose) -> Plane {
    let n_b = world_from_base.rotation.inverse() * plane.normal();
    let d_b = plane.normal().dot(&world_from_base.translation.vector) + plane.offset();
    Plane::new(n_b, d_b).expect("a rotated unit normal stays unit and finite")
}

/// Minimum over planes of a point's signed distance (world frame), metres; `+∞` with no planes.
pub fn min_plane_distance(planes: &[Plane], p: &crate::math::Vec3) -> Real {
    planes
        .iter()
        .map(|pl| pl.signed_distance(p))
        .fold(Real::INFINITY, Real::min)
}
