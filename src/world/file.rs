//! World files: planes and obstacles in TOML (or JSON, by the `.json` extension), world frame,
//! metres. The format is documented in the README ("World file format").

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::math::{Real, Vec3};
use crate::robot::config::PoseToml;
use crate::world::{EditError, Obstacle, ObstacleShape, PlaneSpec, World, WorldEdit};

/// Why a world file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum WorldFileError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The path given.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Malformed TOML/JSON, or unknown or mistyped keys.
    #[error("{file}: {message}")]
    Parse {
        /// The path given.
        file: PathBuf,
        /// The parser's message (with line and column).
        message: String,
    },
    /// A value is unusable.
    #[error("{file}: {key}: {reason}")]
    Invalid {
        /// The path given.
        file: PathBuf,
        /// e.g. `plane[2]` or `obstacle[0] (table)`.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct WorldToml {
    /// The robots the world belongs to (a cell's, or one robot's); none: every robot.
    #[serde(default)]
    robots: Vec<String>,
    #[serde(default)]
    plane: Vec<PlaneToml>,
    #[serde(default)]
    obstacle: Vec<ObstacleToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PlaneToml {
    normal: Option<[Real; 3]>,
    offset: Option<Real>,
    points: Option<[[Real; 3]; 3]>,
    safe_point: Option<[Real; 3]>,
}

/// One `[[obstacle]]` table: `shape` selects the variant; every variant also takes an optional
/// `name` and `pose`. (Serde's `flatten` cannot be combined with `deny_unknown_fields`, so the
/// common keys are repeated per variant to keep typos errors.)
#[derive(Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
enum ObstacleToml {
    Cuboid {
        name: Option<String>,
        pose: Option<PoseToml>,
        half_extents: [Real; 3],
    },
    Ball {
        name: Option<String>,
        pose: Option<PoseToml>,
        radius: Real,
    },
    Capsule {
        name: Option<String>,
        pose: Option<PoseToml>,
        half_height: Real,
        radius: Real,
    },
    Cylinder {
        name: Option<String>,
        pose: Option<PoseToml>,
        half_height: Real,
        radius: Real,
    },
    ConvexHull {
        name: Option<String>,
        pose: Option<PoseToml>,
        points: Vec<[Real; 3]>,
    },
    TriMesh {
        name: Option<String>,
        pose: Option<PoseToml>,
        vertices: Vec<[Real; 3]>,
        indices: Vec<[u32; 3]>,
    },
    HalfSpace {
        name: Option<String>,
        pose: Option<PoseToml>,
        normal: [Real; 3],
    },
    PointCloud {
        name: Option<String>,
        pose: Option<PoseToml>,
        points: Vec<[Real; 3]>,
        radius: Real,
    },
}

impl ObstacleToml {
    fn into_parts(self) -> (Option<String>, Option<PoseToml>, ObstacleShape) {
        let v = |p: [Real; 3]| Vec3::from(p);
        match self {
            ObstacleToml::Cuboid {
                name,
                pose,
                half_extents,
            } => (
                name,
                pose,
                ObstacleShape::Cuboid {
                    half_extents: v(half_extents),
                },
            ),
            ObstacleToml::Ball { name, pose, radius } => {
                (name, pose, ObstacleShape::Ball { radius })
            }
            ObstacleToml::Capsule {
                name,
                pose,
                half_height,
                radius,
            } => (
                name,
                pose,
                ObstacleShape::Capsule {
                    half_height,
                    radius,
                },
            ),
            ObstacleToml::Cylinder {
                name,
                pose,
                half_height,
                radius,
            } => (
                name,
                pose,
                ObstacleShape::Cylinder {
                    half_height,
                    radius,
                },
            ),
            ObstacleToml::ConvexHull { name, pose, points } => (
                name,
                pose,
                ObstacleShape::ConvexHull {
                    points: points.into_iter().map(v).collect(),
                },
            ),
            ObstacleToml::TriMesh {
                name,
                pose,
                vertices,
                indices,
            } => (
                name,
                pose,
                ObstacleShape::TriMesh {
                    vertices: vertices.into_iter().map(v).collect(),
                    indices,
                },
            ),
            ObstacleToml::HalfSpace { name, pose, normal } => {
                (name, pose, ObstacleShape::HalfSpace { normal: v(normal) })
            }
            ObstacleToml::PointCloud {
                name,
                pose,
                points,
                radius,
            } => (
                name,
                pose,
                ObstacleShape::PointCloud {
                    points: points.into_iter().map(v).collect(),
                    radius,
                },
            ),
        }
    }
}

/// Reads a world file. Its planes and obstacles mean exactly what the same numbers mean through
/// any other door ([`WorldEdit`]); a three-point plane without `safe_point` keeps the world
/// origin on its safe side.
///
/// # Errors
/// [`WorldFileError`] naming the file, the key and the reason.
pub fn load_world(path: &Path) -> Result<World, WorldFileError> {
    load_world_file(path).map(|f| f.world)
}

/// A world file's content: the world and the robots it declares it belongs to.
#[derive(Debug, Clone)]
pub struct WorldFile {
    /// Planes and obstacles, world frame.
    pub world: World,
    /// The `robots` key: the robots of the cell the world describes (empty: every robot).
    pub robots: Vec<String>,
}

/// [`load_world`] with the file's `robots` key.
///
/// # Errors
/// As [`load_world`].
pub fn load_world_file(path: &Path) -> Result<WorldFile, WorldFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| WorldFileError::Io {
        file: path.to_owned(),
        source,
    })?;
    let json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    parse_world_file(&text, json, path)
}

/// Parses a world document (`json` selects JSON, else TOML); `file` is used in messages.
///
/// # Errors
/// [`WorldFileError::Parse`] or [`WorldFileError::Invalid`].
pub fn parse_world(text: &str, json: bool, file: &Path) -> Result<World, WorldFileError> {
    parse_world_file(text, json, file).map(|f| f.world)
}

/// [`parse_world`] with the document's `robots` key.
///
/// # Errors
/// As [`parse_world`].
pub fn parse_world_file(text: &str, json: bool, file: &Path) -> Result<WorldFile, WorldFileError> {
    let parse_err = |message: String| WorldFileError::Parse {
        file: file.to_owned(),
        message,
    };
    let doc: WorldToml = if json {
        serde_json::from_str(text).map_err(|e| parse_err(e.to_string()))?
    } else {
        toml::from_str(text).map_err(|e| parse_err(e.to_string().trim_end().to_string()))?
    };
    let invalid = |key: String, reason: String| WorldFileError::Invalid {
        file: file.to_owned(),
        key,
        reason,
    };
    let mut planes = Vec::with_capacity(doc.plane.len());
    for (i, p) in doc.plane.into_iter().enumerate() {
        let spec = match (p.normal, p.offset, p.points) {
            (Some(n), Some(d), None) => {
                if p.safe_point.is_some() {
                    return Err(invalid(
                        format!("plane[{i}]"),
                        "safe_point goes with points; with normal and offset the safe side is n·x + d ≥ 0".into(),
                    ));
                }
                PlaneSpec::NormalOffset {
                    normal: Vec3::from(n),
                    offset: d,
                }
            }
            (None, None, Some(points)) => PlaneSpec::Points {
                points: points.map(Vec3::from),
                safe_point: p.safe_point.map(Vec3::from),
            },
            _ => {
                return Err(invalid(
                    format!("plane[{i}]"),
                    "give either `normal` and `offset`, or `points` (three points) with an optional `safe_point`".into(),
                ));
            }
        };
        planes.push(spec);
    }
    let mut obstacles = Vec::with_capacity(doc.obstacle.len());
    let mut keys = Vec::with_capacity(doc.obstacle.len());
    for (i, o) in doc.obstacle.into_iter().enumerate() {
        let (name, pose, shape) = o.into_parts();
        let name = name.unwrap_or_else(|| format!("obstacle{i}"));
        let key = format!("obstacle[{i}] ({name})");
        let pose = match &pose {
            Some(p) => p
                .to_pose("pose")
                .map_err(|(k, why)| invalid(format!("{key}.{k}"), why))?,
            None => crate::math::Pose::identity(),
        };
        obstacles.push(Obstacle::new(name, shape, pose));
        keys.push(key);
    }
    let robots = doc.robots;
    if let Some(r) = robots.iter().find(|r| r.is_empty() || r.as_str() == "*") {
        return Err(invalid(
            "robots".into(),
            format!("{r:?} is not a robot name; leave `robots` out for a world of every robot"),
        ));
    }
    let world = WorldEdit::replace_all(planes, obstacles)
        .into_world()
        .map_err(|e| match e {
            EditError::Plane { index, source } => {
                invalid(format!("plane[{index}]"), source.to_string())
            }
            EditError::Obstacle { index, source, .. } => {
                invalid(keys[index].clone(), source.to_string())
            }
            // A world file only adds; replacements come through world updates.
            e @ (EditError::Replacement { .. } | EditError::AmbiguousName { .. }) => {
                invalid("obstacle".into(), e.to_string())
            }
        })?;
    Ok(WorldFile { world, robots })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[[plane]]
normal = [10.0, 1.0, 1.0]
offset = 0.2

[[plane]]
points = [[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]

[[obstacle]]
name = "table"
shape = "cuboid"
half_extents = [0.4, 0.6, 0.02]
pose = { xyz = [0.7, 0.0, 0.4], rpy_deg = [0.0, 0.0, 30.0] }

[[obstacle]]
shape = "ball"
radius = 0.1
pose = { xyz = [0.3, 0.3, 1.0] }

[[obstacle]]
shape = "half_space"
normal = [0.0, 0.0, 1.0]
"#;

    fn parse(text: &str) -> Result<World, WorldFileError> {
        parse_world(text, false, Path::new("world.toml"))
    }

    #[test]
    fn good_world_parses_and_keeps_the_base_safe() {
        let w = parse(GOOD).unwrap();
        assert_eq!(w.planes().len(), 2);
        assert_eq!(w.scene().len(), 3);
        assert!(w.planes()[1].signed_distance(&Vec3::zeros()) > 0.0);
        assert!((w.planes()[1].signed_distance(&Vec3::new(2.0, 0.0, 0.0)) + 1.0).abs() < 1e-12);
        let json = r#"{"plane": [{"normal": [0, 0, 1], "offset": 0.1}],
                       "obstacle": [{"shape": "capsule", "half_height": 0.2, "radius": 0.05}]}"#;
        let w = parse_world(json, true, Path::new("w.json")).unwrap();
        assert_eq!((w.planes().len(), w.scene().len()), (1, 1));
    }

    #[test]
    fn bad_worlds_name_the_key() {
        let e = parse("[[plane]]\nnormal = [0.0, 0.0, 0.0]\noffset = 1.0\n").unwrap_err();
        assert!(e.to_string().contains("world.toml: plane[0]"), "{e}");
        let e =
            parse("[[plane]]\npoints = [[0.0,0.0,0.0],[1.0,0.0,0.0],[2.0,0.0,0.0]]\n").unwrap_err();
        assert!(e.to_string().contains("plane[0]"), "{e}");
        let e = parse("[[plane]]\nnormal = [0.0, 0.0, 1.0]\n").unwrap_err();
        assert!(e.to_string().contains("either"), "{e}");
        let e = parse("[[obstacle]]\nname = \"b\"\nshape = \"ball\"\nradius = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("obstacle[0] (b)"), "{e}");
        let e = parse("[[obstacle]]\nshape = \"blob\"\n").unwrap_err();
        assert!(e.to_string().contains("world.toml"), "{e}");
        let e = parse("[[obstacle]]\nshape = \"ball\"\nradius = 0.1\npose = { quat_xyzw = [0.0, 0.0, 0.0, 3.0] }\n").unwrap_err();
        assert!(e.to_string().contains("quat_xyzw"), "{e}");
    }
}
