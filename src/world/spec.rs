//! How a world is described, whichever door it comes through: a world file, `Worlds.PutWorld`,
//! `Worlds.UpdateWorld` or a Teleoperate stream's `world_update`.
//!
//! Every door only parses its own syntax into these values; the meaning is fixed here, once.
//! A [`PlaneSpec`] keeps the numbers exactly as the user wrote them, and [`PlaneSpec::build`] is
//! the one place that turns them into a [`Plane`]. A [`WorldEdit`] is the one way a [`World`]
//! changes: a world file is an edit applied to the empty world, `PutWorld` an edit that
//! replaces everything, `UpdateWorld` and `world_update` partial edits. Obstacles are validated
//! by [`Scene::add`](crate::world::Scene::add), the one constructor of a scene entry.

use crate::math::{Real, Vec3};
use crate::redundancy::{Plane, PlaneError};
use crate::world::{Obstacle, SceneError, World};

/// A safe-side plane as a user gives it, world frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub enum PlaneSpec {
    /// The half-space `normal · x + offset ≥ 0`, exactly as written: `normal` need not be unit
    /// (only non-zero), so the plane lies `|offset| / ‖normal‖` metres from the world origin.
    /// `normal = (10, 1, 1)`, `offset = 0.2` is the plane `10x + y + z + 0.2 = 0`, 0.0198 m from
    /// the origin, with the origin on the safe side.
    NormalOffset {
        /// Any non-zero, finite vector pointing into the safe side.
        normal: Vec3,
        /// Metres times ‖normal‖.
        offset: Real,
    },
    /// The plane through three points (world frame, metres), with normal
    /// `(p2 − p1) × (p3 − p1)` oriented so that `safe_point` is on the safe side.
    Points {
        /// Three points that span a plane.
        points: [Vec3; 3],
        /// A point on the safe side (world frame, metres); `None` means the world origin
        /// ([`DEFAULT_SAFE_POINT`]), whichever robot uses the world.
        safe_point: Option<Vec3>,
    },
}

/// The safe point of a three-point plane that names none: the world origin. It is the same for
/// every door and every robot of a shared world; a cell whose origin is not on the safe side
/// must give `safe_point`.
pub const DEFAULT_SAFE_POINT: [Real; 3] = [0.0, 0.0, 0.0];

impl PlaneSpec {
    /// The plane, with a unit normal and its offset in metres.
    ///
    /// # Errors
    /// [`PlaneError`]: non-finite numbers, a zero normal, collinear points, or a safe point on
    /// the plane.
    ///
    /// # Examples
    /// ```
    /// use elbowroom::math::Vec3;
    /// use elbowroom::world::PlaneSpec;
    /// let p = PlaneSpec::NormalOffset { normal: Vec3::new(10.0, 1.0, 1.0), offset: 0.2 }
    ///     .build()
    ///     .unwrap();
    /// // 0.2 / ‖(10, 1, 1)‖ = 0.0198 m from the origin, the origin on the safe side.
    /// assert!((p.signed_distance(&Vec3::zeros()) - 0.2 / 102.0_f64.sqrt()).abs() < 1e-15);
    /// ```
    pub fn build(&self) -> Result<Plane, PlaneError> {
        match *self {
            PlaneSpec::NormalOffset { normal, offset } => Plane::new(normal, offset),
            PlaneSpec::Points {
                points: [a, b, c],
                safe_point,
            } => Plane::from_points(
                a,
                b,
                c,
                safe_point.unwrap_or(Vec3::from(DEFAULT_SAFE_POINT)),
            ),
        }
    }
}

/// Why an edit was refused; the world is unchanged. Indices count from 0 within the edit's own
/// lists, so each door can name the entry in its own syntax.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EditError {
    /// Plane `index` of the edit is malformed.
    #[error("plane {index}: {source}")]
    Plane {
        /// Position in [`WorldEdit::planes`].
        index: usize,
        /// Why.
        source: PlaneError,
    },
    /// Obstacle `index` of the edit is malformed.
    #[error("obstacle {index}: {source}")]
    Obstacle {
        /// Position in [`WorldEdit::add_obstacles`].
        index: usize,
        /// Its shape's key ([`ObstacleShape::key`](crate::world::ObstacleShape::key)).
        shape: &'static str,
        /// Why.
        source: SceneError,
    },
    /// Replacement `index` of the edit is malformed.
    #[error("replacement obstacle {index}: {source}")]
    Replacement {
        /// Position in [`WorldEdit::replace_obstacles`].
        index: usize,
        /// Its shape's key ([`ObstacleShape::key`](crate::world::ObstacleShape::key)).
        shape: &'static str,
        /// Why.
        source: SceneError,
    },
    /// Replacement `index` names an obstacle that several obstacles of the world share, so it
    /// is not clear which one to replace.
    #[error("replacement obstacle {index}: {count} obstacles are named {name:?}")]
    AmbiguousName {
        /// Position in [`WorldEdit::replace_obstacles`].
        index: usize,
        /// The name.
        name: String,
        /// How many obstacles have it.
        count: usize,
    },
}

/// One change to a world: the only way a [`World`] is built or changed from user input.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WorldEdit {
    /// `Some`: the world's planes are replaced by these (possibly none). `None`: kept.
    pub planes: Option<Vec<PlaneSpec>>,
    /// Remove every obstacle before adding [`WorldEdit::add_obstacles`].
    pub clear_obstacles: bool,
    /// Obstacles appended, in order (world frame).
    pub add_obstacles: Vec<Obstacle>,
    /// Applied after the above, in order: each replaces the obstacle of the same name, keeping
    /// its index, or is appended when there is none of that name. Only the replaced obstacle is
    /// prepared again (the others are shared with the world as it was), so a sensor's point
    /// cloud can be replaced at sensor rate whatever else the world holds.
    pub replace_obstacles: Vec<Obstacle>,
}

impl WorldEdit {
    /// The edit that makes a world hold exactly `planes` and `obstacles`.
    pub fn replace_all(planes: Vec<PlaneSpec>, obstacles: Vec<Obstacle>) -> Self {
        WorldEdit {
            planes: Some(planes),
            clear_obstacles: true,
            add_obstacles: obstacles,
            replace_obstacles: Vec::new(),
        }
    }

    /// How many obstacles `world` holds after this edit (a replacement whose name is nowhere
    /// before it counts as one more).
    pub fn obstacle_count_after(&self, world: &World) -> usize {
        let kept: &[_] = if self.clear_obstacles {
            &[]
        } else {
            world.scene().entries()
        };
        let mut n = kept.len() + self.add_obstacles.len();
        for (i, r) in self.replace_obstacles.iter().enumerate() {
            let known = kept.iter().any(|e| e.obstacle.name == r.name)
                || self.add_obstacles.iter().any(|o| o.name == r.name)
                || self.replace_obstacles[..i].iter().any(|o| o.name == r.name);
            if !known {
                n += 1;
            }
        }
        n
    }

    /// Applies the edit to `world`; every entry is validated before anything changes, so on
    /// error `world` is unchanged. Bumps the version once per changed part.
    ///
    /// # Errors
    /// [`EditError`] naming the first malformed entry.
    pub fn apply(self, world: &mut World) -> Result<(), EditError> {
        let planes = self
            .planes
            .map(|ps| {
                ps.iter()
                    .enumerate()
                    .map(|(index, p)| {
                        p.build()
                            .map_err(|source| EditError::Plane { index, source })
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .transpose()?;
        let scene = if self.clear_obstacles {
            crate::world::Scene::new()
        } else {
            world.scene().clone()
        };
        let mut scene = scene;
        let mut changed = self.clear_obstacles || !self.add_obstacles.is_empty();
        for (index, o) in self.add_obstacles.into_iter().enumerate() {
            let shape = o.shape.key();
            scene.add(o).map_err(|source| EditError::Obstacle {
                index,
                shape,
                source,
            })?;
        }
        for (index, o) in self.replace_obstacles.into_iter().enumerate() {
            let shape = o.shape.key();
            let mut named = scene
                .obstacles()
                .enumerate()
                .filter(|(_, x)| x.name == o.name)
                .map(|(i, _)| i);
            let (first, more) = (named.next(), named.count());
            let source = match (first, more) {
                (Some(i), 0) => scene.set(i, o).err(),
                (None, _) => scene.add(o).map(|_| ()).err(),
                (Some(_), more) => {
                    return Err(EditError::AmbiguousName {
                        index,
                        name: o.name,
                        count: more + 1,
                    });
                }
            };
            if let Some(source) = source {
                return Err(EditError::Replacement {
                    index,
                    shape,
                    source,
                });
            }
            changed = true;
        }
        if changed {
            world.set_scene(scene);
        }
        if let Some(planes) = planes {
            world.set_planes(planes);
        }
        Ok(())
    }

    /// A new world holding what this edit adds (a world file, a first `PutWorld`).
    ///
    /// # Errors
    /// As [`WorldEdit::apply`].
    pub fn into_world(self) -> Result<World, EditError> {
        let mut w = World::new();
        self.apply(&mut w)?;
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Pose;
    use crate::world::ObstacleShape;

    fn ball(r: Real) -> Obstacle {
        Obstacle::new("b", ObstacleShape::Ball { radius: r }, Pose::identity())
    }

    #[test]
    fn a_non_unit_normal_keeps_the_plane_the_user_wrote() {
        let spec = PlaneSpec::NormalOffset {
            normal: Vec3::new(10.0, 1.0, 1.0),
            offset: 0.2,
        };
        let p = spec.build().unwrap();
        // Every point of 10x + y + z + 0.2 = 0 is on the plane.
        for x in [Vec3::new(-0.02, 0.0, 0.0), Vec3::new(0.0, -0.2, 0.0)] {
            assert!(p.signed_distance(&x).abs() < 1e-15, "{x}");
        }
        assert!((p.normal().norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn three_points_default_to_the_world_origin_on_the_safe_side() {
        let points = [
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 0.0),
            Vec3::new(1.0, 0.0, 1.0),
        ];
        let p = PlaneSpec::Points {
            points,
            safe_point: None,
        }
        .build()
        .unwrap();
        assert!((p.signed_distance(&Vec3::zeros()) - 1.0).abs() < 1e-15);
        let q = PlaneSpec::Points {
            points,
            safe_point: Some(Vec3::new(3.0, 0.0, 0.0)),
        }
        .build()
        .unwrap();
        assert!((q.signed_distance(&Vec3::zeros()) + 1.0).abs() < 1e-15);
    }

    #[test]
    fn a_refused_edit_changes_nothing() {
        let mut w = WorldEdit::replace_all(vec![], vec![ball(0.1)])
            .into_world()
            .unwrap();
        let before = (w.version(), w.scene().len(), w.planes().len());
        let bad_plane = WorldEdit {
            planes: Some(vec![PlaneSpec::NormalOffset {
                normal: Vec3::zeros(),
                offset: 1.0,
            }]),
            clear_obstacles: true,
            add_obstacles: vec![ball(0.2)],
            ..WorldEdit::default()
        };
        assert!(matches!(
            bad_plane.apply(&mut w),
            Err(EditError::Plane { index: 0, .. })
        ));
        let bad_obstacle = WorldEdit {
            planes: None,
            clear_obstacles: false,
            add_obstacles: vec![ball(0.2), ball(-1.0)],
            ..WorldEdit::default()
        };
        assert!(matches!(
            bad_obstacle.apply(&mut w),
            Err(EditError::Obstacle { index: 1, .. })
        ));
        assert_eq!(before, (w.version(), w.scene().len(), w.planes().len()));
    }
}
