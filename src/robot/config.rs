//! The robot catalogue: the built-in presets plus robots from a TOML file.
//!
//! The file format is documented in the README ("Robot file format"). Every error names the file,
//! the robot, the key and the reason; nothing in here panics on bad input.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    ArmModel, ArmSpec, DhRow, JointMap, LinkRadii, ModelError, PRESET_NAMES, ReferenceDirection,
    preset,
};
use crate::math::{PI, Pose, Real, Vec3};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

const DEG: Real = PI / 180.0;

/// Why a robot file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The path given.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown or mistyped keys.
    #[error("{file}: {message}")]
    Parse {
        /// The path given.
        file: PathBuf,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A key's value is unusable.
    #[error("{file}: robot `{robot}`: {key}: {reason}")]
    Invalid {
        /// The path given.
        file: PathBuf,
        /// The robot's name (or its index when it has none).
        robot: String,
        /// The offending key, e.g. `joint[3].d`.
        key: String,
        /// What is wrong and how to fix it.
        reason: String,
    },
    /// The name asked for is not in the catalogue.
    #[error("unknown robot `{name}` (known: {known})")]
    UnknownRobot {
        /// The name asked for.
        name: String,
        /// The catalogue's names, comma-separated.
        known: String,
    },
}

/// The robots a process knows: the presets, then those from config files.
#[derive(Debug, Clone)]
pub struct Catalogue {
    robots: Vec<ArmModel>,
}

impl Default for Catalogue {
    fn default() -> Self {
        Self::builtin()
    }
}

impl Catalogue {
    /// Just the built-in presets.
    pub fn builtin() -> Self {
        Catalogue {
            robots: PRESET_NAMES
                .iter()
                .map(|n| preset(n).expect("every preset name has a preset"))
                .collect(),
        }
    }

    /// The presets plus the robots of a TOML file.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, robot, key and reason.
    pub fn with_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.to_owned(),
            source,
        })?;
        let mut cat = Self::builtin();
        cat.add_toml(&text, path)?;
        Ok(cat)
    }

    /// Adds the robots of a TOML document; `file` is only used in messages.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] or [`ConfigError::Invalid`].
    pub fn add_toml(&mut self, text: &str, file: &Path) -> Result<(), ConfigError> {
        let doc: FileToml = toml::from_str(text).map_err(|e| ConfigError::Parse {
            file: file.to_owned(),
            message: e.to_string().trim_end().replace('\n', "\n  "),
        })?;
        for (i, r) in doc.robot.into_iter().enumerate() {
            let label = r.name.clone().unwrap_or_else(|| format!("#{i}"));
            let invalid = |key: &str, reason: String| ConfigError::Invalid {
                file: file.to_owned(),
                robot: label.clone(),
                key: key.to_owned(),
                reason,
            };
            let model = r.into_model().map_err(|(k, why)| invalid(&k, why))?;
            if self.robots.iter().any(|m| m.name() == model.name()) {
                return Err(invalid(
                    "name",
                    format!(
                        "`{}` is already in the catalogue (built-in: {}); pick another name, \
                         or use `preset = \"{}\"` to start from it",
                        model.name(),
                        PRESET_NAMES.join(", "),
                        model.name()
                    ),
                ));
            }
            self.robots.push(model);
        }
        Ok(())
    }

    /// Every robot, presets first.
    pub fn robots(&self) -> &[ArmModel] {
        &self.robots
    }

    /// The robot called `name`.
    ///
    /// # Errors
    /// [`ConfigError::UnknownRobot`] listing the known names.
    pub fn get(&self, name: &str) -> Result<&ArmModel, ConfigError> {
        self.robots
            .iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| ConfigError::UnknownRobot {
                name: name.into(),
                known: self
                    .robots
                    .iter()
                    .map(|m| m.name())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileToml {
    #[serde(default)]
    robot: Vec<RobotToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotToml {
    name: Option<String>,
    preset: Option<String>,
    #[serde(default)]
    joint: Vec<JointToml>,
    link_radii: Option<RadiiToml>,
    base: Option<PoseToml>,
    tool: Option<PoseToml>,
    reference: Option<ReferenceToml>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointToml {
    a: Option<Real>,
    alpha: Option<Real>,
    alpha_deg: Option<Real>,
    alpha_sign: Option<i64>,
    d: Option<Real>,
    lower: Option<Real>,
    lower_deg: Option<Real>,
    upper: Option<Real>,
    upper_deg: Option<Real>,
    velocity: Option<Real>,
    velocity_deg_s: Option<Real>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RadiiToml {
    upper_arm: Real,
    forearm: Real,
    hand: Real,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseToml {
    xyz: Option<[Real; 3]>,
    rpy: Option<[Real; 3]>,
    rpy_deg: Option<[Real; 3]>,
    quat_xyzw: Option<[Real; 4]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceToml {
    kind: String,
    e_t: Option<[Real; 3]>,
    e_r: Option<[Real; 3]>,
}

type KeyError = (String, String);

/// Exactly one of a radian key and a degree key (or neither, then `default`).
fn angle(
    rad: Option<Real>,
    deg: Option<Real>,
    key_rad: &str,
    key_deg: &str,
    factor: Real,
) -> Result<Option<Real>, KeyError> {
    match (rad, deg) {
        (Some(_), Some(_)) => Err((
            format!("{key_rad} / {key_deg}"),
            "give one of the two, not both".into(),
        )),
        (Some(r), None) => Ok(Some(r)),
        (None, Some(d)) => Ok(Some(d * factor)),
        (None, None) => Ok(None),
    }
}

impl PoseToml {
    fn to_pose(&self, key: &str) -> Result<Pose, KeyError> {
        let xyz = self.xyz.unwrap_or([0.0; 3]);
        let t = Translation3::new(xyz[0], xyz[1], xyz[2]);
        let given = [
            self.rpy.is_some(),
            self.rpy_deg.is_some(),
            self.quat_xyzw.is_some(),
        ];
        if given.iter().filter(|g| **g).count() > 1 {
            return Err((
                key.into(),
                "give one of rpy, rpy_deg, quat_xyzw, not several".into(),
            ));
        }
        let rot = if let Some(r) = self.rpy {
            UnitQuaternion::from_euler_angles(r[0], r[1], r[2])
        } else if let Some(r) = self.rpy_deg {
            UnitQuaternion::from_euler_angles(r[0] * DEG, r[1] * DEG, r[2] * DEG)
        } else if let Some([x, y, z, w]) = self.quat_xyzw {
            let q = Quaternion::new(w, x, y, z);
            let n = q.norm();
            if !n.is_finite() || (n - 1.0).abs() > 1e-6 {
                return Err((
                    format!("{key}.quat_xyzw"),
                    format!("must be a unit quaternion (x, y, z, w); its norm is {n}"),
                ));
            }
            UnitQuaternion::from_quaternion(q)
        } else {
            UnitQuaternion::identity()
        };
        let pose = Isometry3::from_parts(t, rot);
        if !pose.to_homogeneous().iter().all(|x| x.is_finite()) {
            return Err((key.into(), "entries must be finite".into()));
        }
        Ok(pose)
    }
}

impl RobotToml {
    fn into_model(self) -> Result<ArmModel, KeyError> {
        let name = self
            .name
            .clone()
            .ok_or_else(|| ("name".to_string(), "every robot needs a name".to_string()))?;
        let mut spec = match &self.preset {
            Some(p) => {
                let base = preset(p).ok_or_else(|| {
                    (
                        "preset".to_string(),
                        format!("unknown preset `{p}` (known: {})", PRESET_NAMES.join(", ")),
                    )
                })?;
                if !self.joint.is_empty() {
                    return Err((
                        "joint".into(),
                        "a robot with `preset` takes its joints from the preset; drop the [[robot.joint]] tables or the preset".into(),
                    ));
                }
                base.spec().clone()
            }
            None => {
                if self.joint.len() != 7 {
                    return Err((
                        "joint".into(),
                        format!(
                            "an SRS arm has 7 joints, found {} [[robot.joint]] tables",
                            self.joint.len()
                        ),
                    ));
                }
                if self.link_radii.is_none() {
                    return Err((
                        "link_radii".into(),
                        "needed (upper_arm, forearm, hand, metres) unless `preset` is given".into(),
                    ));
                }
                let mut dh = [DhRow {
                    a: 0.0,
                    alpha: 0.0,
                    d: 0.0,
                }; 7];
                let mut lower = [-PI; 7];
                let mut upper = [PI; 7];
                let mut velocity = [Real::INFINITY; 7];
                for (i, j) in self.joint.iter().enumerate() {
                    let k = |s: &str| format!("joint[{}].{s}", i + 1);
                    let forms = [
                        j.alpha.is_some(),
                        j.alpha_deg.is_some(),
                        j.alpha_sign.is_some(),
                    ];
                    let alpha = match forms.iter().filter(|f| **f).count() {
                        0 if i == 6 => 0.0,
                        0 => {
                            return Err((
                                k("alpha_sign"),
                                "give the DH twist as alpha_sign (±1), alpha_deg or alpha (rad)"
                                    .into(),
                            ));
                        }
                        1 => {
                            if let Some(s) = j.alpha_sign {
                                if s != 1 && s != -1 && !(i == 6 && s == 0) {
                                    return Err((
                                        k("alpha_sign"),
                                        format!("must be 1 or -1, found {s}"),
                                    ));
                                }
                                s as Real * PI / 2.0
                            } else {
                                j.alpha.or(j.alpha_deg.map(|x| x * DEG)).unwrap_or(0.0)
                            }
                        }
                        _ => {
                            return Err((
                                k("alpha"),
                                "give one of alpha_sign, alpha_deg, alpha".into(),
                            ));
                        }
                    };
                    dh[i] = DhRow {
                        a: j.a.unwrap_or(0.0),
                        alpha,
                        d: j.d
                            .ok_or_else(|| (k("d"), "missing (metres)".to_string()))?,
                    };
                    if let Some(v) = angle(j.lower, j.lower_deg, &k("lower"), &k("lower_deg"), DEG)?
                    {
                        lower[i] = v;
                    }
                    if let Some(v) = angle(j.upper, j.upper_deg, &k("upper"), &k("upper_deg"), DEG)?
                    {
                        upper[i] = v;
                    }
                    if let Some(v) = angle(
                        j.velocity,
                        j.velocity_deg_s,
                        &k("velocity"),
                        &k("velocity_deg_s"),
                        DEG,
                    )? {
                        velocity[i] = v;
                    }
                }
                ArmSpec {
                    name: name.clone(),
                    dh,
                    lower,
                    upper,
                    velocity,
                    link_radii: LinkRadii {
                        upper_arm: 0.0,
                        forearm: 0.0,
                        hand: 0.0,
                    },
                    world_from_base: Pose::identity(),
                    flange_from_tool: Pose::identity(),
                    reference: ReferenceDirection::into_mount(),
                    joint_map: JointMap::default(),
                }
            }
        };
        spec.name = name;
        if let Some(r) = &self.link_radii {
            spec.link_radii = LinkRadii {
                upper_arm: r.upper_arm,
                forearm: r.forearm,
                hand: r.hand,
            };
        }
        if let Some(b) = &self.base {
            spec.world_from_base = b.to_pose("base")?;
        }
        if let Some(t) = &self.tool {
            spec.flange_from_tool = t.to_pose("tool")?;
        }
        if let Some(r) = &self.reference {
            spec.reference = match r.kind.as_str() {
                "conventional" => {
                    if r.e_t.is_some() || r.e_r.is_some() {
                        return Err(("reference".into(), "conventional takes no e_t / e_r".into()));
                    }
                    ReferenceDirection::Conventional
                }
                "stereographic" => {
                    let ReferenceDirection::Stereographic {
                        e_t: dt, e_r: dr, ..
                    } = ReferenceDirection::into_mount()
                    else {
                        unreachable!("into_mount is stereographic")
                    };
                    ReferenceDirection::Stereographic {
                        e_t: r.e_t.map(Vec3::from).unwrap_or(dt),
                        e_r: r.e_r.map(Vec3::from).unwrap_or(dr),
                    }
                }
                other => {
                    return Err((
                        "reference.kind".into(),
                        format!("`{other}`: expected \"conventional\" or \"stereographic\""),
                    ));
                }
            };
        }
        ArmModel::new(spec).map_err(model_error_key)
    }
}

/// Maps a model error to the TOML key a user edits.
fn model_error_key(e: ModelError) -> KeyError {
    let key = match &e {
        ModelError::NotSrs { parameter, .. } => {
            let (p, j) = parameter.split_once('_').unwrap_or((parameter, "?"));
            format!("joint[{j}].{p}")
        }
        ModelError::Length { parameter, .. } => {
            format!("joint[{}].d", parameter.trim_start_matches("d_"))
        }
        ModelError::Limits { joint, .. } => format!("joint[{joint}].lower/upper"),
        ModelError::Velocity { joint, .. } => format!("joint[{joint}].velocity"),
        ModelError::Radius { link, .. } => format!("link_radii.{link}"),
        ModelError::Reference(_) => "reference".into(),
        ModelError::Pose(p) => (*p).into(),
        ModelError::Name => "name".into(),
    };
    (key, e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[[robot]]
name = "lab-arm"
link_radii = { upper_arm = 0.06, forearm = 0.05, hand = 0.04 }
base = { xyz = [0.5, 0.0, 0.8], rpy_deg = [0.0, 0.0, 90.0] }
tool = { xyz = [0.0, 0.0, 0.1] }
reference = { kind = "stereographic", e_t = [0.0, 0.0, -1.0], e_r = [1.0, 0.0, 0.0] }
[[robot.joint]]
alpha_sign = -1
d = 0.34
lower_deg = -170
upper_deg = 170
velocity_deg_s = 98
[[robot.joint]]
alpha_deg = 90
d = 0.0
[[robot.joint]]
alpha = 1.5707963267948966
d = 0.4
[[robot.joint]]
alpha_sign = -1
d = 0.0
[[robot.joint]]
alpha_sign = -1
d = 0.4
[[robot.joint]]
alpha_sign = 1
d = 0.0
[[robot.joint]]
d = 0.126
lower = -3.0
upper = 3.0
velocity = 3.14

[[robot]]
name = "iiwa14-gripper"
preset = "iiwa14"
tool = { xyz = [0.0, 0.0, 0.15], quat_xyzw = [0.0, 0.0, 0.0, 1.0] }
"#;

    fn load(text: &str) -> Result<Catalogue, ConfigError> {
        let mut c = Catalogue::builtin();
        c.add_toml(text, Path::new("robots.toml"))?;
        Ok(c)
    }

    #[test]
    fn good_file_loads() {
        let c = load(GOOD).unwrap();
        let m = c.get("lab-arm").unwrap();
        assert_eq!(m.alpha_signs(), [-1.0, 1.0, 1.0, -1.0, -1.0, 1.0]);
        assert!((m.upper()[0] - 170.0 * DEG).abs() < 1e-15);
        assert_eq!(m.upper()[1], PI);
        assert_eq!(m.velocity_limits()[1], Real::INFINITY);
        assert!(m.has_tool());
        let g = c.get("iiwa14-gripper").unwrap();
        assert_eq!(g.d_se(), 0.42);
        assert!((g.flange_from_tool().translation.z - 0.15).abs() < 1e-15);
        assert!(c.get("nope").unwrap_err().to_string().contains("iiwa14"));
    }

    fn err(text: &str) -> String {
        load(text).unwrap_err().to_string()
    }

    #[test]
    fn bad_files_name_file_key_and_reason() {
        let e = err(&GOOD.replace(
            "d = 0.4\n[[robot.joint]]\nalpha_sign = -1\nd = 0.0",
            "d = 0.4\n[[robot.joint]]\nalpha_sign = -1\nd = 0.05",
        ));
        assert!(
            e.contains("robots.toml") && e.contains("lab-arm") && e.contains("joint[4].d"),
            "{e}"
        );
        let e = err(&GOOD.replace("alpha_sign = 1\n", "alpha_sign = 2\n"));
        assert!(e.contains("joint[6].alpha_sign"), "{e}");
        let e = err(&GOOD.replace("lower_deg = -170", "lower_deg = -170\nlower = -2.0"));
        assert!(e.contains("both"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\nbogus = 1\n");
        assert!(e.contains("robots.toml") && e.contains("bogus"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\npreset = \"ur5\"\n");
        assert!(e.contains("preset") && e.contains("ur5"), "{e}");
        let e = err("[[robot]]\nname = \"paper\"\npreset = \"paper\"\n");
        assert!(e.contains("already"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\n[[robot.joint]]\nd = 1.0\n");
        assert!(e.contains("7 joints"), "{e}");
        let e = err(
            "[[robot]]\nname = \"x\"\npreset = \"iiwa7\"\ntool = { quat_xyzw = [0.0, 0.0, 0.0, 2.0] }\n",
        );
        assert!(e.contains("tool.quat_xyzw"), "{e}");
        let e = err("[[robot]\n");
        assert!(e.contains("robots.toml"), "{e}");
        let e = err(&GOOD.replace("kind = \"stereographic\"", "kind = \"polar\""));
        assert!(e.contains("reference.kind"), "{e}");
    }
}
