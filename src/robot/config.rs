//! The robot catalogue: the built-in presets plus robots from a TOML file or a URDF.
//!
//! The file format is documented in the README ("Robot file format"). A `[[robot]]` entry is a
//! preset, seven `[[robot.joint]]` DH rows, or a URDF (`urdf = "arm.urdf"`, relative to the TOML
//! file, with optional `base_link`, `tip_link`, `tolerance`); see [`arm_from_urdf`]. Every error
//! names the file, the robot, the key and the reason; nothing in here panics on bad input.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{
    ArmModel, ArmSpec, DhRow, JointMap, LinkRadii, ModelError, PRESET_NAMES, ReferenceDirection,
    UrdfError, UrdfOptions, UrdfReport, UrdfSource, arm_from_urdf, preset,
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
    /// A URDF given directly (not through a TOML entry) does not give an SRS arm.
    #[error("{file}: {source}")]
    Urdf {
        /// The URDF's path.
        file: PathBuf,
        /// Why.
        source: UrdfError,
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

/// Whether a robot stands for one physical arm, which one session at a time may command, or is
/// a model any number of sessions may drive (simulation, planning).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommandMode {
    /// Any number of sessions at once (the built-in presets' default).
    Shared,
    /// One commanding session at a time, holding the robot's command lease (the default of a
    /// robot from a robots file or a URDF).
    Exclusive,
}

impl CommandMode {
    /// The name used in robots files.
    pub fn name(self) -> &'static str {
        match self {
            CommandMode::Shared => "shared",
            CommandMode::Exclusive => "exclusive",
        }
    }
}

/// The robots a process knows: the presets, then those from config files.
#[derive(Debug, Clone)]
pub struct Catalogue {
    robots: Vec<ArmModel>,
    /// How each robot that came from a URDF was derived, by robot name.
    urdf_reports: Vec<(String, UrdfReport)>,
    /// The robots whose command is exclusive.
    exclusive: Vec<String>,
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
            urdf_reports: Vec::new(),
            exclusive: Vec::new(),
        }
    }

    /// Whether the robot called `name` is commanded by one session at a time.
    pub fn command_mode(&self, name: &str) -> CommandMode {
        if self.exclusive.iter().any(|n| n == name) {
            CommandMode::Exclusive
        } else {
            CommandMode::Shared
        }
    }

    /// The presets plus the robots of a TOML file, or of a URDF when `path` ends in `.urdf`.
    ///
    /// A URDF given directly is one robot: its base link is the root of the URDF's tree, its tip
    /// the single leaf reached through seven revolute joints, its name the URDF's `<robot name>`,
    /// and it must be exactly SRS (to [`EXACT_TOLERANCE`](super::EXACT_TOLERANCE)); use a TOML
    /// entry to choose links, a name or a tolerance.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, robot, key and reason; [`ConfigError::Urdf`] for a URDF.
    pub fn with_file(path: &Path) -> Result<Self, ConfigError> {
        let mut cat = Self::builtin();
        let is_urdf = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("urdf"));
        if is_urdf {
            let arm = arm_from_urdf(UrdfSource::File(path), &UrdfOptions::default()).map_err(
                |source| ConfigError::Urdf {
                    file: path.to_owned(),
                    source,
                },
            )?;
            let name = arm.model.name().to_owned();
            cat.push(arm.model, Some(arm.report), CommandMode::Exclusive)
                .map_err(|reason| ConfigError::Invalid {
                    file: path.to_owned(),
                    robot: name,
                    key: "robot name".into(),
                    reason,
                })?;
            return Ok(cat);
        }
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.to_owned(),
            source,
        })?;
        cat.add_toml(&text, path)?;
        Ok(cat)
    }

    /// Adds a robot unless its name is taken; the error is the reason, for a message.
    fn push(
        &mut self,
        model: ArmModel,
        report: Option<UrdfReport>,
        command: CommandMode,
    ) -> Result<(), String> {
        if self.robots.iter().any(|m| m.name() == model.name()) {
            return Err(format!(
                "`{}` is already in the catalogue (built-in: {}); pick another name, \
                 or use `preset = \"{}\"` to start from it",
                model.name(),
                PRESET_NAMES.join(", "),
                model.name()
            ));
        }
        if let Some(r) = report {
            self.urdf_reports.push((model.name().to_owned(), r));
        }
        if command == CommandMode::Exclusive {
            self.exclusive.push(model.name().to_owned());
        }
        self.robots.push(model);
        Ok(())
    }

    /// How the robot called `name` was derived from its URDF (its SRS offset, model error and
    /// notes), or `None` when it did not come from a URDF.
    pub fn urdf_report(&self, name: &str) -> Option<&UrdfReport> {
        self.urdf_reports
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, r)| r)
    }

    /// Adds the robots of a TOML document; `file` is used in messages and to resolve `urdf`
    /// paths (relative to its directory).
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
            let dir = file.parent().unwrap_or(Path::new(""));
            let command = r.command.unwrap_or(CommandMode::Exclusive);
            let (model, report) = r.into_model(dir).map_err(|(k, why)| invalid(&k, why))?;
            self.push(model, report, command)
                .map_err(|reason| invalid("name", reason))?;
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
    /// `exclusive` (default: a physical arm, one commander) or `shared` (a model).
    command: Option<CommandMode>,
    preset: Option<String>,
    /// A URDF file, relative to the TOML file's directory.
    urdf: Option<PathBuf>,
    base_link: Option<String>,
    tip_link: Option<String>,
    /// Metres; only with `urdf`.
    tolerance: Option<Real>,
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

/// A pose as written in TOML/JSON files: `xyz` (m) and one of `rpy`, `rpy_deg`, `quat_xyzw`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PoseToml {
    pub(crate) xyz: Option<[Real; 3]>,
    pub(crate) rpy: Option<[Real; 3]>,
    pub(crate) rpy_deg: Option<[Real; 3]>,
    pub(crate) quat_xyzw: Option<[Real; 4]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReferenceToml {
    kind: String,
    e_t: Option<[Real; 3]>,
    e_r: Option<[Real; 3]>,
}

pub(crate) type KeyError = (String, String);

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
    pub(crate) fn to_pose(&self, key: &str) -> Result<Pose, KeyError> {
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
    /// The URDF-derived spec and its report, when `urdf` is given.
    fn urdf_spec(&self, dir: &Path) -> Result<Option<(ArmSpec, UrdfReport)>, KeyError> {
        let Some(rel) = &self.urdf else {
            for (key, given) in [
                ("base_link", self.base_link.is_some()),
                ("tip_link", self.tip_link.is_some()),
                ("tolerance", self.tolerance.is_some()),
            ] {
                if given {
                    return Err((key.into(), "only used with `urdf = \"path\"`".into()));
                }
            }
            return Ok(None);
        };
        if self.preset.is_some() || !self.joint.is_empty() {
            return Err((
                "urdf".into(),
                "a robot with `urdf` takes its joints from the URDF; drop `preset` and the \
                 [[robot.joint]] tables"
                    .into(),
            ));
        }
        let path = dir.join(rel);
        let options = UrdfOptions {
            base_link: self.base_link.clone(),
            tip_link: self.tip_link.clone(),
            tolerance: self.tolerance,
            name: self.name.clone(),
            link_radii: None,
            reference: None,
        };
        let arm = arm_from_urdf(UrdfSource::File(&path), &options).map_err(|e| {
            let key = match &e {
                UrdfError::MissingLink { role, .. } => role.replace(' ', "_"),
                UrdfError::Tip(_) => "tip_link".into(),
                UrdfError::Tolerance(_) | UrdfError::NotSrs { .. } => "urdf / tolerance".into(),
                _ => "urdf".into(),
            };
            (key, format!("{}: {e}", path.display()))
        })?;
        Ok(Some((arm.model.spec().clone(), arm.report)))
    }

    fn into_model(self, dir: &Path) -> Result<(ArmModel, Option<UrdfReport>), KeyError> {
        let from_urdf = self.urdf_spec(dir)?;
        let name = self
            .name
            .clone()
            .or_else(|| from_urdf.as_ref().map(|(s, _)| s.name.clone()))
            .ok_or_else(|| ("name".to_string(), "every robot needs a name".to_string()))?;
        let (mut spec, report) = match (from_urdf, &self.preset) {
            (Some((spec, report)), _) => (spec, Some(report)),
            (None, preset_name) => (self.dh_or_preset_spec(preset_name, &name)?, None),
        };
        spec.name = name;
        if let Some(r) = &self.link_radii {
            spec.link_radii = LinkRadii {
                upper_arm: r.upper_arm,
                forearm: r.forearm,
                hand: r.hand,
            };
        }
        // For a URDF robot `base` places the URDF base link in the world and `tool` is a frame on
        // the tip link, so both compose with what the URDF gives.
        if let Some(b) = &self.base {
            spec.world_from_base = b.to_pose("base")? * spec.world_from_base;
        }
        if let Some(t) = &self.tool {
            spec.flange_from_tool *= t.to_pose("tool")?;
        }
        if let Some(r) = &self.reference {
            spec.reference = r.to_reference()?;
        }
        let model = ArmModel::new(spec).map_err(model_error_key)?;
        Ok((model, report))
    }

    fn dh_or_preset_spec(
        &self,
        preset_name: &Option<String>,
        name: &str,
    ) -> Result<ArmSpec, KeyError> {
        let spec = match preset_name {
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
                    name: name.to_owned(),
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
        Ok(spec)
    }
}

impl ReferenceToml {
    fn to_reference(&self) -> Result<ReferenceDirection, KeyError> {
        Ok(match self.kind.as_str() {
            "conventional" => {
                if self.e_t.is_some() || self.e_r.is_some() {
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
                    e_t: self.e_t.map(Vec3::from).unwrap_or(dt),
                    e_r: self.e_r.map(Vec3::from).unwrap_or(dr),
                }
            }
            other => {
                return Err((
                    "reference.kind".into(),
                    format!("`{other}`: expected \"conventional\" or \"stereographic\""),
                ));
            }
        })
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

    fn data(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name)
    }

    /// Issue "Robots from URDF": TOML entries that point at URDFs.
    #[test]
    fn urdf_entries_load_relative_to_the_toml() {
        let toml = r#"
[[robot]]
name = "kuka"
urdf = "iiwa14.urdf"
base_link = "iiwa_link_0"
tip_link = "iiwa_link_ee"
link_radii = { upper_arm = 0.09, forearm = 0.08, hand = 0.07 }
base = { xyz = [0.0, 0.0, 0.8] }
tool = { xyz = [0.0, 0.0, 0.1] }

[[robot]]
urdf = "offset_wrist.urdf"
tolerance = 0.02
"#;
        let mut c = Catalogue::builtin();
        c.add_toml(toml, &data("robots.toml")).unwrap();
        let k = c.get("kuka").unwrap();
        assert!((k.d_se() - 0.42).abs() < 1e-12);
        assert_eq!(k.link_radii().hand, 0.07);
        // base and tool compose with the URDF's: straight up, the tool is 0.8 + 1.306 + 0.1 high.
        let up = crate::kinematics::world_from_tool(k, &k.joint_map().to_dh(&Default::default()));
        assert!((up.translation.vector - Vec3::new(0.0, 0.0, 2.206)).norm() < 1e-12);
        assert!(c.urdf_report("kuka").unwrap().residual < 1e-12);
        let w = c
            .urdf_report("offset_wrist")
            .expect("named after the URDF robot");
        assert!(w.offset > 0.01 && w.residual > 0.01, "{w}");
        assert!(c.urdf_report("paper").is_none());
    }

    #[test]
    fn urdf_file_loads_directly() {
        let c = Catalogue::with_file(&data("paper_arm.urdf")).unwrap();
        let m = c.get("paper_arm_urdf").unwrap();
        assert_eq!(m.alpha_signs(), c.get("paper").unwrap().alpha_signs());
        assert_eq!(c.urdf_report("paper_arm_urdf").unwrap().tip_link, "flange");
        let e = Catalogue::with_file(&data("offset_wrist.urdf"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("offset_wrist.urdf") && e.contains("axes 5, 6, 7") && e.contains(" m"),
            "{e}"
        );
        let e = Catalogue::with_file(Path::new("/no/such/arm.urdf"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/no/such/arm.urdf") && e.contains("cannot read"),
            "{e}"
        );
    }

    #[test]
    fn bad_urdf_entries_name_file_key_and_reason() {
        let toml_file = data("robots.toml");
        let err = |text: &str| {
            let mut c = Catalogue::builtin();
            c.add_toml(text, &toml_file).unwrap_err().to_string()
        };
        let e = err("[[robot]]\nurdf = \"offset_wrist.urdf\"\n");
        assert!(
            e.contains("robots.toml")
                && e.contains("offset_wrist")
                && e.contains("tolerance")
                && e.contains("0.0133 m"),
            "{e}"
        );
        let e = err("[[robot]]\nname = \"x\"\nurdf = \"missing.urdf\"\n");
        assert!(e.contains("robot `x`") && e.contains("missing.urdf"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\nurdf = \"iiwa14.urdf\"\ntip_link = \"hand\"\n");
        assert!(
            e.contains("tip_link") && e.contains("no link `hand`"),
            "{e}"
        );
        let e =
            err("[[robot]]\nname = \"x\"\nurdf = \"iiwa14.urdf\"\ntip_link = \"iiwa_link_6\"\n");
        assert!(e.contains("found 6 revolute joints"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\nurdf = \"iiwa14.urdf\"\npreset = \"iiwa14\"\n");
        assert!(e.contains("drop `preset`"), "{e}");
        let e = err("[[robot]]\nname = \"x\"\npreset = \"iiwa14\"\ntolerance = 0.1\n");
        assert!(
            e.contains("tolerance") && e.contains("only used with"),
            "{e}"
        );
        let e = err("[[robot]]\nurdf = \"paper_arm.urdf\"\n[[robot]]\nurdf = \"paper_arm.urdf\"\n");
        assert!(e.contains("already"), "{e}");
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
