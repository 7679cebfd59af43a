//! SRS arms from URDF: find the seven revolute joints between a base link and a tip link, check
//! that they form a spherical shoulder, a revolute elbow and a spherical wrist, and derive the DH
//! [`ArmModel`] together with the map between the URDF's joint convention and the DH one.
//!
//! # The maths
//!
//! At `q = 0` every joint `k` of the URDF chain is a line in the base link's frame: a point
//! `p_k` (the joint frame's origin) and a unit direction `u_k` (the joint frame's rotation applied
//! to `<axis xyz>`). The URDF forward kinematics is then the product of exponentials
//! `base_link_from_tip(q) = exp([S_1] q_1) ⋯ exp([S_7] q_7) · M` with `S_k` the screw of line `k`
//! and `M` the tip pose at `q = 0` (Lynch & Park, *Modern Robotics*, eq. 4.14).
//!
//! An SRS arm in the standard DH form of [`ArmModel`] (all `a_i = 0`, `d_2 = d_4 = d_6 = 0`,
//! `|α_i| = π/2`) has three points where its axes meet:
//! - the shoulder centre S, on axes 1, 2, 3;
//! - the elbow E, on axes 3, 4, 5 (the upper arm lies along axis 3, the forearm along axis 5);
//! - the wrist centre W, on axes 5, 6, 7;
//!
//! and consecutive axes are perpendicular (axis 4 perpendicular to the upper arm S→E and to the
//! forearm E→W). Each point is found as the least-squares point of its three lines; the largest
//! distance of one of those lines from it is the *offset* of that check, in metres. A twist that is
//! not 90° is turned into metres by multiplying its error (radians) by the arm's reach
//! `|SE| + |EW| + |W tip|`: the first-order displacement of the tip it causes at full stretch.
//!
//! The DH frames are then built on the ideal SRS geometry through S, E, W, with S and W moved to
//! their feet on axes 3 and 5 (a no-op for an exact arm; for an approximate one it keeps the
//! upper arm and forearm on their measured axes): `z_2 = (E − S)/|E − S|`,
//! `z_4 = (W − E)/|W − E|`, `z_0 = ±u_1` and `z_6 = ±u_7` (signs chosen so `d_1, d_7 ≥ 0`),
//! `z_1, z_3, z_5` perpendicular to their neighbours and nearest `u_2, u_4, u_6`; each `x_i` is
//! `±z_{i−1} × z_i` with the sign that keeps `x_i` within 90° of `x_{i−1}` (so a URDF written at
//! its DH zero gets zero offsets). This is a configuration `q_0` of the DH chain whose joint lines
//! coincide with the URDF's at `q = 0`, so for every `q`
//!
//! ```text
//! base_link_from_tip(q_urdf) = world_from_base · base_from_flange(q_dh) · flange_from_tool
//! q_dh = sign · q_urdf + q_0          (JointMap: sign_k = z_{k−1} · u_k = ±1, offset = q_0)
//! ```
//!
//! with `world_from_base` the DH base frame in the base link's frame (origin: the foot of the base
//! link's origin on axis 1, so `d_1` is the shoulder's height along axis 1 from there; x: the base
//! link's x projected perpendicular to axis 1), and `flange_from_tool` the tip link in the DH
//! flange frame (the DH flange origin is the foot of the tip link's origin on axis 7). For a
//! URDF robot the model's *world* is the URDF base link.
//!
//! For an arm that is only approximately SRS (a Kinova Gen3, a Franka) the same construction gives
//! the nearest SRS model; it is exact at `q_urdf = 0` and its error elsewhere is measured on a fixed
//! sample of joint values and reported as the *residual*.
//!
//! # Choices
//! - Joint limits are the URDF's `<limit lower upper>` in the URDF's own convention (radians).
//!   Continuous joints get ±π. A revolute limit beyond ±π is clamped to ±π with a note in the
//!   report: the model wraps joint values into (−π, π], so ±π already allows every angle.
//! - Speed limits are `<limit velocity>` (rad/s); a missing or non-positive one means unlimited,
//!   with a note.
//! - Link radii are not read from the URDF's geometry: they come from
//!   [`UrdfOptions::link_radii`], else [`DEFAULT_LINK_RADII`].

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::{SymmetricEigen, Unit, UnitQuaternion};

use super::{ArmModel, ArmSpec, DhRow, JointMap, LinkRadii, ModelError, ReferenceDirection};
use crate::kinematics::world_from_tool;
use crate::math::{JointVector, Mat3, PI, Pose, Real, Vec3, pose_from_parts, pose_from_xyz_rpy};

/// The offset (metres) below which an arm counts as exactly SRS when no tolerance is given:
/// a micrometre, far below any arm's repeatability but above the rounding of a URDF written with
/// full-precision numbers.
pub const EXACT_TOLERANCE: Real = 1e-6;

/// Link capsule radii used when [`UrdfOptions::link_radii`] is not given, metres: 0.06 upper arm,
/// 0.05 forearm, 0.04 hand (a medium-size cobot).
pub const DEFAULT_LINK_RADII: LinkRadii = LinkRadii {
    upper_arm: 0.06,
    forearm: 0.05,
    hand: 0.04,
};

/// How many joint configurations the residual of an approximate model is measured on.
const RESIDUAL_SAMPLES: usize = 512;

/// Where the URDF comes from.
#[derive(Debug, Clone, Copy)]
pub enum UrdfSource<'a> {
    /// A file on disk (messages name it).
    File(&'a Path),
    /// The XML text itself.
    Text(&'a str),
}

/// What to derive from a URDF, and how strictly.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct UrdfOptions {
    /// The link whose frame is the model's world; `None`: the root of the URDF's tree.
    pub base_link: Option<String>,
    /// The link whose frame is the model's tool; `None`: the single leaf below the base that is
    /// reached through exactly seven revolute joints.
    pub tip_link: Option<String>,
    /// How far, in metres, the axes may miss the SRS geometry (see the module docs for how twist
    /// errors are converted to metres). `None`: [`EXACT_TOLERANCE`], i.e. the arm must be SRS.
    pub tolerance: Option<Real>,
    /// The catalogue name; `None`: the URDF's `<robot name>`.
    pub name: Option<String>,
    /// Link capsule radii, metres; `None`: [`DEFAULT_LINK_RADII`].
    pub link_radii: Option<LinkRadii>,
    /// What `α_E = 0` means; `None`: [`ReferenceDirection::into_mount`] (in the DH base frame,
    /// whose z is axis 1 pointing from the base link towards the shoulder).
    pub reference: Option<ReferenceDirection>,
}

/// An arm derived from a URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfArm {
    /// The SRS model. Its world frame is the URDF base link, its tool frame the tip link, and its
    /// joint map converts URDF joint values to DH angles.
    pub model: ArmModel,
    /// How the model was derived and how well it fits.
    pub report: UrdfReport,
}

impl UrdfArm {
    /// The largest measured departure from SRS geometry, metres.
    pub fn offset(&self) -> Real {
        self.report.offset
    }
    /// The largest tip position error of the model against the URDF over the sample of joint
    /// values, metres (rounding, ~1e-15, for an exact SRS arm).
    pub fn residual(&self) -> Real {
        self.report.residual
    }
}

/// One geometric check of the SRS structure.
#[derive(Debug, Clone, PartialEq)]
pub struct SrsCheck {
    /// The axes involved, 1-based.
    pub axes: Vec<usize>,
    /// What is checked.
    pub kind: SrsCheckKind,
    /// How far off it is, metres.
    pub offset: Real,
}

/// What an [`SrsCheck`] checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SrsCheckKind {
    /// Three axes meet in one point (`"shoulder centre"`, `"elbow"`, `"wrist centre"`).
    Meet(&'static str),
    /// Two consecutive axes are perpendicular.
    Perpendicular {
        /// `|angle − 90°|`, radians.
        angle_error: Real,
    },
}

fn fmt_metres(x: Real) -> String {
    if x >= 1e-3 {
        format!("{x:.4} m")
    } else {
        format!("{x:.2e} m")
    }
}

fn fmt_axes(axes: &[usize]) -> String {
    axes.iter()
        .map(|a| a.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

impl fmt::Display for SrsCheck {
    /// e.g. `axes 5, 6, 7 miss a common point (the wrist centre) by 0.0133 m`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let axes = fmt_axes(&self.axes);
        let off = fmt_metres(self.offset);
        match self.kind {
            SrsCheckKind::Meet(point) => {
                write!(f, "axes {axes} miss a common point (the {point}) by {off}")
            }
            SrsCheckKind::Perpendicular { angle_error } => write!(
                f,
                "axes {axes} are {:.4}° off perpendicular ({off} at the tip at full reach)",
                angle_error.to_degrees()
            ),
        }
    }
}

/// How a model was derived from a URDF.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfReport {
    /// The base link (the model's world frame).
    pub base_link: String,
    /// The tip link (the model's tool frame).
    pub tip_link: String,
    /// The seven revolute joints, base to tip.
    pub joints: [String; 7],
    /// Shoulder centre S at `q = 0`, base link frame, metres.
    pub shoulder: Vec3,
    /// Elbow E at `q = 0`, base link frame, metres.
    pub elbow: Vec3,
    /// Wrist centre W at `q = 0`, base link frame, metres.
    pub wrist: Vec3,
    /// Every check, passed or not.
    pub checks: Vec<SrsCheck>,
    /// The largest check offset, metres.
    pub offset: Real,
    /// The tolerance the offset was held to, metres.
    pub tolerance: Real,
    /// Largest tip position error of the model against the URDF over the sample, metres.
    pub residual: Real,
    /// Largest tip rotation error over the same sample, radians.
    pub residual_angle: Real,
    /// How many joint configurations the residual was measured on.
    pub samples: usize,
    /// Things adjusted on the way (clamped limits, missing speeds).
    pub notes: Vec<String>,
}

impl fmt::Display for UrdfReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "chain {} → {} through {}",
            self.base_link,
            self.tip_link,
            self.joints.join(", ")
        )?;
        writeln!(
            f,
            "SRS offset {} (tolerance {}); model error over {} samples: {} , {:.2e} rad",
            fmt_metres(self.offset),
            fmt_metres(self.tolerance),
            self.samples,
            fmt_metres(self.residual),
            self.residual_angle
        )?;
        for c in self.checks.iter().filter(|c| c.offset > EXACT_TOLERANCE) {
            writeln!(f, "  accepted within tolerance: {c}")?;
        }
        for n in &self.notes {
            writeln!(f, "  note: {n}")?;
        }
        Ok(())
    }
}

/// Why a URDF does not give an SRS arm.
#[derive(Debug, thiserror::Error)]
pub enum UrdfError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Read {
        /// The path given.
        file: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The XML is malformed or not a URDF.
    #[error("malformed URDF: {0}")]
    Parse(String),
    /// A link named in the options (or by a joint) is not in the URDF.
    #[error("no link `{link}` (the {role}) in the URDF (links: {known})")]
    MissingLink {
        /// The name asked for.
        link: String,
        /// `base link` or `tip link`.
        role: &'static str,
        /// Up to a dozen link names.
        known: String,
    },
    /// The kinematic tree is not a tree, or the tip is not below the base.
    #[error("kinematic tree: {0}")]
    Tree(String),
    /// A joint on the chain is neither revolute, continuous nor fixed.
    #[error(
        "joint `{joint}` between the base and the tip is {kind}: only revolute, continuous and fixed joints are allowed"
    )]
    JointType {
        /// The joint's name.
        joint: String,
        /// Its type, e.g. `prismatic`.
        kind: String,
    },
    /// Not seven revolute joints between base and tip.
    #[error(
        "found {found} revolute joints between `{base}` and `{tip}` ({joints}); an SRS arm has 7"
    )]
    JointCount {
        /// How many.
        found: usize,
        /// The base link.
        base: String,
        /// The tip link.
        tip: String,
        /// Their names, comma-separated.
        joints: String,
    },
    /// Every chain below the base has fewer than seven moving joints: not a 7-DOF arm.
    #[error(
        "no chain below `{base}` has 7 joints (the longest has {most}): elbowroom resolves 7-DOF SRS arms only"
    )]
    TooFewJoints {
        /// The base link.
        base: String,
        /// The most moving (non-fixed) joints on any chain below it.
        most: usize,
    },
    /// No tip link was given and none (or several) can be picked.
    #[error("no tip link given and {0}; name one with `tip_link`")]
    Tip(String),
    /// A number in a joint is unusable.
    #[error("joint `{joint}`: {reason}")]
    Joint {
        /// The joint's name.
        joint: String,
        /// What is wrong.
        reason: String,
    },
    /// The axes are too far from an SRS arm.
    #[error(
        "not an SRS arm: {} (largest offset {} > tolerance {}; hint: set `tolerance` in metres to accept the nearest SRS model and report its error)",
        .failures.iter().map(|c| c.to_string()).collect::<Vec<_>>().join("; "),
        fmt_metres(*.offset),
        fmt_metres(*.tolerance)
    )]
    NotSrs {
        /// The largest offset, metres.
        offset: Real,
        /// The tolerance, metres.
        tolerance: Real,
        /// The checks that failed.
        failures: Vec<SrsCheck>,
    },
    /// The geometry is degenerate (parallel axes where they must cross, coincident centres).
    #[error("not an SRS arm: {0}")]
    Degenerate(String),
    /// The tolerance option is not a finite non-negative length.
    #[error("tolerance = {0} m must be finite and ≥ 0")]
    Tolerance(Real),
    /// The derived model does not validate (limits, name, radii).
    #[error("derived model: {0}")]
    Model(#[from] ModelError),
}

/// One joint of the chain from base to tip: a fixed origin, then a rotation about `axis`.
#[derive(Debug, Clone)]
struct Segment {
    /// `parent_link_from_joint_frame`.
    origin: Pose,
    /// Unit axis in the joint frame, `None` for a fixed joint.
    axis: Option<Unit<Vec3>>,
}

/// The chain base → tip, with the seven revolute joints' URDF data.
#[derive(Debug, Clone)]
struct Chain {
    segments: Vec<Segment>,
    names: [String; 7],
    limits: [(urdf_rs::JointType, urdf_rs::JointLimit); 7],
}

impl Chain {
    /// `base_link_from_tip(q)`, the URDF's own forward kinematics.
    fn pose(&self, q: &JointVector) -> Pose {
        let mut t = Pose::identity();
        let mut k = 0;
        for s in &self.segments {
            t *= s.origin;
            if let Some(axis) = &s.axis {
                t *= UnitQuaternion::from_axis_angle(axis, q[k]);
                k += 1;
            }
        }
        t
    }
}

/// Reads a URDF and derives the SRS arm between its base and tip links.
///
/// # Examples
/// ```
/// use elbowroom::robot::{arm_from_urdf, UrdfOptions, UrdfSource};
/// let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/iiwa14.urdf");
/// let arm = arm_from_urdf(UrdfSource::File(path.as_ref()), &UrdfOptions::default()).unwrap();
/// assert!((arm.model.d_se() - 0.42).abs() < 1e-12);
/// assert!(arm.residual() < 1e-12);
/// ```
///
/// # Errors
/// [`UrdfError`]: unreadable file, malformed XML, missing links, a chain that is not seven
/// revolute joints, axes that miss the SRS geometry by more than the tolerance (with the offset
/// in metres and the failing axes), or limits the model rejects.
pub fn arm_from_urdf(source: UrdfSource<'_>, options: &UrdfOptions) -> Result<UrdfArm, UrdfError> {
    let text = match source {
        UrdfSource::Text(t) => t.to_owned(),
        UrdfSource::File(p) => std::fs::read_to_string(p).map_err(|source| UrdfError::Read {
            file: p.to_owned(),
            source,
        })?,
    };
    let tolerance = options.tolerance.unwrap_or(EXACT_TOLERANCE);
    if !tolerance.is_finite() || tolerance < 0.0 {
        return Err(UrdfError::Tolerance(tolerance));
    }
    let robot = urdf_rs::read_from_string(&text).map_err(|e| UrdfError::Parse(e.to_string()))?;
    let tree = Tree::new(&robot)?;
    let base = match &options.base_link {
        Some(b) => tree.link(b, "base link")?,
        None => tree.root()?,
    };
    let tip = match &options.tip_link {
        Some(t) => tree.link(t, "tip link")?,
        None => tree.tip_below(&base)?,
    };
    let chain = tree.chain(&base, &tip)?;
    derive(&robot, chain, base, tip, tolerance, options)
}

/// The URDF's links and joints indexed for walking.
struct Tree<'a> {
    robot: &'a urdf_rs::Robot,
    /// child link → index of the joint that has it as child.
    parent_joint: HashMap<&'a str, usize>,
}

fn joint_kind(t: &urdf_rs::JointType) -> &'static str {
    use urdf_rs::JointType as J;
    match t {
        J::Revolute => "revolute",
        J::Continuous => "continuous",
        J::Prismatic => "prismatic",
        J::Fixed => "fixed",
        J::Floating => "floating",
        J::Planar => "planar",
        J::Spherical => "spherical",
    }
}

fn is_revolute(t: &urdf_rs::JointType) -> bool {
    matches!(
        t,
        urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
    )
}

impl<'a> Tree<'a> {
    fn new(robot: &'a urdf_rs::Robot) -> Result<Self, UrdfError> {
        let mut parent_joint = HashMap::new();
        for (i, j) in robot.joints.iter().enumerate() {
            if let Some(prev) = parent_joint.insert(j.child.link.as_str(), i) {
                return Err(UrdfError::Tree(format!(
                    "link `{}` is the child of both `{}` and `{}`",
                    j.child.link, robot.joints[prev].name, j.name
                )));
            }
        }
        Ok(Tree {
            robot,
            parent_joint,
        })
    }

    fn known_links(&self) -> String {
        let mut names: Vec<&str> = self
            .robot
            .links
            .iter()
            .take(12)
            .map(|l| l.name.as_str())
            .collect();
        if self.robot.links.len() > 12 {
            names.push("…");
        }
        names.join(", ")
    }

    fn link(&self, name: &str, role: &'static str) -> Result<String, UrdfError> {
        if self.robot.links.iter().any(|l| l.name == name) {
            Ok(name.to_owned())
        } else {
            Err(UrdfError::MissingLink {
                link: name.to_owned(),
                role,
                known: self.known_links(),
            })
        }
    }

    fn root(&self) -> Result<String, UrdfError> {
        let roots: Vec<&str> = self
            .robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .filter(|n| !self.parent_joint.contains_key(n))
            .collect();
        match roots.as_slice() {
            [one] => Ok((*one).to_owned()),
            [] => Err(UrdfError::Tree(
                "every link has a parent joint (a cycle?); name the base with `base_link`".into(),
            )),
            many => Err(UrdfError::Tree(format!(
                "{} root links ({}); name the base with `base_link`",
                many.len(),
                many.join(", ")
            ))),
        }
    }

    /// Joint indices from `base` down to `tip`.
    fn path(&self, base: &str, tip: &str) -> Result<Vec<usize>, UrdfError> {
        let mut path = Vec::new();
        let mut cur = tip;
        while cur != base {
            let Some(&j) = self.parent_joint.get(cur) else {
                return Err(UrdfError::Tree(format!(
                    "the tip link `{tip}` is not below the base link `{base}`"
                )));
            };
            if path.len() > self.robot.joints.len() {
                return Err(UrdfError::Tree(format!(
                    "the joints above `{tip}` form a cycle"
                )));
            }
            path.push(j);
            cur = self.robot.joints[j].parent.link.as_str();
        }
        path.reverse();
        Ok(path)
    }

    fn tip_below(&self, base: &str) -> Result<String, UrdfError> {
        let mut found = Vec::new();
        let mut other = Vec::new();
        let mut most = 0;
        for link in &self.robot.links {
            let name = link.name.as_str();
            let is_leaf = !self.robot.joints.iter().any(|j| j.parent.link == name);
            if !is_leaf || name == base {
                continue;
            }
            let Ok(path) = self.path(base, name) else {
                continue;
            };
            let joints = || path.iter().map(|&j| &self.robot.joints[j].joint_type);
            let revolute = joints().filter(|t| is_revolute(t)).count();
            // Joints that move, of any kind: a prismatic joint in a 7-joint chain is worth
            // naming, a chain of six revolute joints is not an arm elbowroom resolves.
            let moving = joints()
                .filter(|t| **t != urdf_rs::JointType::Fixed)
                .count();
            most = most.max(moving);
            let other_kind = path
                .iter()
                .map(|&j| &self.robot.joints[j])
                .find(|j| !is_revolute(&j.joint_type) && j.joint_type != urdf_rs::JointType::Fixed);
            match other_kind {
                None if revolute == 7 => found.push(name),
                None => other.push(format!("`{name}` ({revolute} revolute)")),
                Some(j) => other.push(format!(
                    "`{name}` ({revolute} revolute, `{}` is {})",
                    j.name,
                    joint_kind(&j.joint_type)
                )),
            }
        }
        match found.as_slice() {
            [one] => Ok((*one).to_owned()),
            // No choice of tip can help an arm with fewer joints.
            [] if most < 7 => Err(UrdfError::TooFewJoints {
                base: base.to_owned(),
                most,
            }),
            [] => Err(UrdfError::Tip(format!(
                "no leaf below `{base}` is reached through exactly 7 revolute joints (leaves: {})",
                if other.is_empty() {
                    "none".to_string()
                } else {
                    other.join(", ")
                }
            ))),
            many => Err(UrdfError::Tip(format!(
                "{} leaves below `{base}` qualify ({})",
                many.len(),
                many.join(", ")
            ))),
        }
    }

    fn chain(&self, base: &str, tip: &str) -> Result<Chain, UrdfError> {
        let path = self.path(base, tip)?;
        let mut segments = Vec::with_capacity(path.len());
        let mut revolute = Vec::new();
        for &ji in &path {
            let j = &self.robot.joints[ji];
            let xyz = *j.origin.xyz;
            let rpy = *j.origin.rpy;
            if !xyz.iter().chain(rpy.iter()).all(|x| x.is_finite()) {
                return Err(UrdfError::Joint {
                    joint: j.name.clone(),
                    reason: format!("origin xyz {xyz:?} rpy {rpy:?} must be finite"),
                });
            }
            let origin = pose_from_xyz_rpy(xyz, rpy);
            let axis = if is_revolute(&j.joint_type) {
                let a = Vec3::from(*j.axis.xyz);
                let n = a.norm();
                if !n.is_finite() || n < 1e-9 {
                    return Err(UrdfError::Joint {
                        joint: j.name.clone(),
                        reason: format!("axis xyz {:?} is not a direction", *j.axis.xyz),
                    });
                }
                revolute.push(ji);
                Some(Unit::new_normalize(a))
            } else if j.joint_type == urdf_rs::JointType::Fixed {
                None
            } else {
                return Err(UrdfError::JointType {
                    joint: j.name.clone(),
                    kind: joint_kind(&j.joint_type).into(),
                });
            };
            segments.push(Segment { origin, axis });
        }
        if revolute.len() != 7 {
            return Err(UrdfError::JointCount {
                found: revolute.len(),
                base: base.into(),
                tip: tip.into(),
                joints: if revolute.is_empty() {
                    "none".into()
                } else {
                    revolute
                        .iter()
                        .map(|&j| self.robot.joints[j].name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                },
            });
        }
        let joint = |k: usize| &self.robot.joints[revolute[k]];
        Ok(Chain {
            segments,
            names: std::array::from_fn(|k| joint(k).name.clone()),
            limits: std::array::from_fn(|k| (joint(k).joint_type.clone(), joint(k).limit.clone())),
        })
    }
}

/// The least-squares common point of lines `(point, unit direction)` and the largest distance of a
/// line from it; `None` when the lines are (nearly) parallel.
fn common_point(lines: &[(Vec3, Vec3)]) -> Option<(Vec3, Real)> {
    let mut a = Mat3::zeros();
    let mut b = Vec3::zeros();
    for (p, u) in lines {
        let m = Mat3::identity() - u * u.transpose();
        a += m;
        b += m * p;
    }
    if SymmetricEigen::new(a).eigenvalues.min() < 1e-6 {
        return None;
    }
    let x = a.cholesky()?.solve(&b);
    let worst = lines
        .iter()
        .map(|(p, u)| distance_to_line(&x, p, u))
        .fold(0.0, Real::max);
    Some((x, worst))
}

fn distance_to_line(x: &Vec3, p: &Vec3, u: &Vec3) -> Real {
    let d = x - p;
    (d - u * u.dot(&d)).norm()
}

/// The unit direction perpendicular to `a` and `b` nearest `u` (only perpendicular to `a` when
/// `a ∥ b`).
fn perpendicular_to(u: &Vec3, a: &Vec3, b: &Vec3, axis: usize) -> Result<Vec3, UrdfError> {
    let c = a.cross(b);
    let v = if c.norm() > 1e-6 {
        let c = c.normalize();
        if c.dot(u) >= 0.0 { c } else { -c }
    } else {
        u - a * a.dot(u)
    };
    let n = v.norm();
    if n < 1e-6 {
        return Err(UrdfError::Degenerate(format!(
            "axis {axis} is parallel to a neighbour it must be perpendicular to"
        )));
    }
    Ok(v / n)
}

fn sign_of(x: Real) -> Real {
    if x >= 0.0 { 1.0 } else { -1.0 }
}

fn derive(
    robot: &urdf_rs::Robot,
    chain: Chain,
    base: String,
    tip: String,
    tolerance: Real,
    options: &UrdfOptions,
) -> Result<UrdfArm, UrdfError> {
    // Joint lines at q = 0, base link frame.
    let mut lines = [(Vec3::zeros(), Vec3::zeros()); 7];
    let mut t = Pose::identity();
    let mut k = 0;
    for s in &chain.segments {
        t *= s.origin;
        if let Some(axis) = &s.axis {
            lines[k] = (t.translation.vector, t.rotation * axis.into_inner());
            k += 1;
        }
    }
    let base_link_from_tip0 = t;
    let u: [Vec3; 7] = std::array::from_fn(|k| lines[k].1);

    let meet = |axes: [usize; 3], point: &'static str| {
        let ls: Vec<_> = axes.iter().map(|&a| lines[a - 1]).collect();
        common_point(&ls)
            .map(|(x, off)| {
                (
                    x,
                    SrsCheck {
                        axes: axes.to_vec(),
                        kind: SrsCheckKind::Meet(point),
                        offset: off,
                    },
                )
            })
            .ok_or_else(|| {
                UrdfError::Degenerate(format!(
                    "axes {} are parallel, so they have no {point}",
                    fmt_axes(&axes)
                ))
            })
    };
    let (s, c_s) = meet([1, 2, 3], "shoulder centre")?;
    let (e, c_e) = meet([3, 4, 5], "elbow")?;
    let (w, c_w) = meet([5, 6, 7], "wrist centre")?;
    // Keep the upper arm on axis 3 and the forearm on axis 5: for an approximate arm this keeps
    // the long links' directions exact, and an exact arm is unchanged.
    let foot = |x: &Vec3, (p, u): (Vec3, Vec3)| p + u * u.dot(&(x - p));
    let (s, w) = (foot(&s, lines[2]), foot(&w, lines[4]));
    let d_se = (e - s).norm();
    let d_ew = (w - e).norm();
    if d_se < 1e-6 || d_ew < 1e-6 {
        return Err(UrdfError::Degenerate(format!(
            "the elbow is {} from the shoulder and {} from the wrist; both must be apart",
            fmt_metres(d_se),
            fmt_metres(d_ew)
        )));
    }
    let p_tip = base_link_from_tip0.translation.vector;
    let reach = d_se + d_ew + (p_tip - w).norm();
    let mut checks = vec![c_s, c_e, c_w];
    for k in 0..6 {
        let angle_error = u[k].dot(&u[k + 1]).abs().min(1.0).asin();
        checks.push(SrsCheck {
            axes: vec![k + 1, k + 2],
            kind: SrsCheckKind::Perpendicular { angle_error },
            offset: angle_error * reach,
        });
    }
    let offset = checks.iter().map(|c| c.offset).fold(0.0, Real::max);
    if offset > tolerance {
        return Err(UrdfError::NotSrs {
            offset,
            tolerance,
            failures: checks
                .into_iter()
                .filter(|c| c.offset > tolerance)
                .collect(),
        });
    }

    // The ideal SRS geometry through S, E, W (module docs).
    let t1 = s.dot(&u[0]); // S − (foot of the base link origin on axis 1) = t1 · u_1
    let z0 = u[0] * sign_of(t1);
    let d1 = t1.abs();
    let o0 = s - z0 * d1;
    let z2 = (e - s) / d_se;
    let z4 = (w - e) / d_ew;
    let t7 = (p_tip - w).dot(&u[6]);
    let z6 = u[6] * sign_of(t7);
    let d7 = t7.abs();
    let z1 = perpendicular_to(&u[1], &z0, &z2, 2)?;
    let z3 = perpendicular_to(&u[3], &z2, &z4, 4)?;
    let z5 = perpendicular_to(&u[5], &z4, &z6, 6)?;
    let z = [z0, z1, z2, z3, z4, z5, z6];

    let mut x0 = Vec3::x() - z0 * z0.x;
    if x0.norm() < 0.1 {
        x0 = Vec3::y() - z0 * z0.y;
    }
    let x0 = x0.normalize();
    let world_from_base = pose_from_parts(&Mat3::from_columns(&[x0, z0.cross(&x0), z0]), &o0);

    let mut alpha = [0.0; 7];
    let mut q0 = JointVector::zeros();
    let mut x_prev = x0;
    for i in 1..=6 {
        let c = z[i - 1].cross(&z[i]).normalize();
        let along = c.dot(&x_prev);
        let x = if along.abs() > 1e-9 {
            c * sign_of(along)
        } else {
            // A quarter turn: take the +90° one so the choice does not hang on rounding.
            c * sign_of(c.dot(&z[i - 1].cross(&x_prev)))
        };
        alpha[i - 1] = sign_of(x.dot(&c)) * PI / 2.0;
        q0[i - 1] = x_prev.cross(&x).dot(&z[i - 1]).atan2(x_prev.dot(&x));
        x_prev = x;
    }
    // Offsets that are a quarter-turn multiple up to rounding are made exact, so a URDF written
    // in the DH convention gets the identity map (a change of < 1e-14 rad).
    let snap = |x: Real| {
        let quarter = (x / (PI / 2.0)).round() * (PI / 2.0);
        if (x - quarter).abs() < 1e-14 {
            quarter
        } else {
            x
        }
    };
    let joint_map = JointMap {
        offset: std::array::from_fn(|k| snap(q0[k])),
        sign: std::array::from_fn(|k| sign_of(z[k].dot(&u[k]))),
    };

    let mut notes = Vec::new();
    let mut lower = [-PI; 7];
    let mut upper = [PI; 7];
    let mut velocity = [Real::INFINITY; 7];
    for (k, (kind, limit)) in chain.limits.iter().enumerate() {
        let name = &chain.names[k];
        if *kind == urdf_rs::JointType::Revolute {
            let (lo, hi) = (limit.lower, limit.upper);
            if lo.is_nan() || hi.is_nan() || lo >= hi {
                return Err(UrdfError::Joint {
                    joint: name.clone(),
                    reason: format!(
                        "limit lower = {lo}, upper = {hi} rad: a revolute joint needs lower < upper \
                         (use type=\"continuous\" for a joint without limits)"
                    ),
                });
            }
            if lo < -PI || hi > PI {
                notes.push(format!(
                    "joint `{name}`: limits [{lo}, {hi}] rad clamped to [{}, {}] (joint values are wrapped to (−π, π])",
                    lo.max(-PI),
                    hi.min(PI)
                ));
            }
            lower[k] = lo.max(-PI);
            upper[k] = hi.min(PI);
            if lower[k] >= upper[k] {
                return Err(UrdfError::Joint {
                    joint: name.clone(),
                    reason: format!("limits [{lo}, {hi}] rad lie outside [−π, π]"),
                });
            }
        }
        if limit.velocity.is_finite() && limit.velocity > 0.0 {
            velocity[k] = limit.velocity;
        } else {
            notes.push(format!(
                "joint `{name}`: no positive velocity limit ({}), taken as unlimited",
                limit.velocity
            ));
        }
    }

    let name = options
        .name
        .clone()
        .unwrap_or_else(|| robot.name.trim().to_owned());
    let d = [d1, 0.0, d_se, 0.0, d_ew, 0.0, d7];
    let mut spec = ArmSpec {
        name,
        dh: std::array::from_fn(|i| DhRow {
            a: 0.0,
            alpha: alpha[i],
            d: d[i],
        }),
        lower,
        upper,
        velocity,
        link_radii: options.link_radii.unwrap_or(DEFAULT_LINK_RADII),
        world_from_base,
        flange_from_tool: Pose::identity(),
        reference: options
            .reference
            .unwrap_or_else(ReferenceDirection::into_mount),
        joint_map,
    };
    // The tool closes the loop at q_urdf = 0: world_from_base · base_from_flange(q_0) · tool = M.
    let at_zero = world_from_tool(&ArmModel::new(spec.clone())?, &q0);
    spec.flange_from_tool = at_zero.inverse() * base_link_from_tip0;
    let model = ArmModel::new(spec)?;

    let (residual, residual_angle) = residual(&model, &chain);
    Ok(UrdfArm {
        model,
        report: UrdfReport {
            base_link: base,
            tip_link: tip,
            joints: chain.names.clone(),
            shoulder: s,
            elbow: e,
            wrist: w,
            checks,
            offset,
            tolerance,
            residual,
            residual_angle,
            samples: RESIDUAL_SAMPLES,
            notes,
        },
    })
}

/// The largest tip position (metres) and rotation (radians) error of the model against the URDF
/// chain over a fixed low-discrepancy sample of joint values within the limits.
fn residual(model: &ArmModel, chain: &Chain) -> (Real, Real) {
    // Weyl sequence: frac(n·φ_k) with φ_k = frac(√p_k) for the first seven primes.
    let phi = [2.0, 3.0, 5.0, 7.0, 11.0, 13.0, 17.0].map(|p: Real| p.sqrt().fract());
    let (lo, hi) = (model.lower(), model.upper());
    let mut worst = (0.0, 0.0);
    for n in 0..RESIDUAL_SAMPLES {
        let q = JointVector::from_fn(|k, _| {
            let f = (n as Real * phi[k]).fract();
            lo[k] + (hi[k] - lo[k]) * f
        });
        let want = chain.pose(&q);
        let got = world_from_tool(model, &model.joint_map().to_dh(&q));
        let dp = (want.translation.vector - got.translation.vector).norm();
        let dr = (want.rotation.inverse() * got.rotation).angle();
        worst = (Real::max(worst.0, dp), Real::max(worst.1, dr));
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{elbow_angle, forward_kinematics, solve_ik};
    use crate::math::{angle_diff, rot_x, rot_y, rot_z};
    use crate::robot::preset;
    use crate::testing::Rng;
    use nalgebra::Matrix4;

    fn data(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name)
    }

    fn load(name: &str, options: &UrdfOptions) -> Result<UrdfArm, UrdfError> {
        arm_from_urdf(UrdfSource::File(&data(name)), options)
    }

    /// Seeded joint values in `[lo, hi]`.
    fn random_q(rng: &mut Rng, lo: &[Real; 7], hi: &[Real; 7]) -> JointVector {
        JointVector::from_fn(|k, _| rng.range(lo[k], hi[k]))
    }

    /// The URDF's forward kinematics computed independently of the code above: 4×4 matrices,
    /// `rpy` as `Rz(yaw) Ry(pitch) Rx(roll)` and Rodrigues' formula for the joint rotations.
    fn urdf_fk(robot: &urdf_rs::Robot, base: &str, tip: &str, q: &JointVector) -> Matrix4<Real> {
        let mut chain = Vec::new();
        let mut cur = tip.to_string();
        while cur != base {
            let j = robot.joints.iter().find(|j| j.child.link == cur).unwrap();
            chain.push(j.clone());
            cur = j.parent.link.clone();
        }
        chain.reverse();
        let mut t = Matrix4::identity();
        let mut k = 0;
        for j in &chain {
            let [r, p, y] = *j.origin.rpy;
            let mut o = Matrix4::identity();
            o.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(rot_z(y) * rot_y(p) * rot_x(r)));
            o.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vec3::from(*j.origin.xyz));
            t *= o;
            if j.joint_type != urdf_rs::JointType::Fixed {
                let a = Vec3::from(*j.axis.xyz).normalize();
                let kx = Mat3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0);
                let (s, c) = q[k].sin_cos();
                let rot = Mat3::identity() + kx * s + kx * kx * (1.0 - c);
                let mut m = Matrix4::identity();
                m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
                t *= m;
                k += 1;
            }
        }
        assert_eq!(k, 7, "test chain {base} → {tip}");
        t
    }

    fn model_fk(arm: &UrdfArm, q_urdf: &JointVector) -> Matrix4<Real> {
        let m = &arm.model;
        world_from_tool(m, &m.joint_map().to_dh(q_urdf)).to_homogeneous()
    }

    #[test]
    fn paper_urdf_is_the_paper_preset() {
        let arm = load("paper_arm.urdf", &UrdfOptions::default()).unwrap();
        let paper = preset("paper").unwrap();
        let m = &arm.model;
        assert_eq!(m.name(), "paper_arm_urdf");
        assert_eq!(m.alpha_signs(), paper.alpha_signs());
        for (a, b) in m.spec().dh.iter().zip(&paper.spec().dh) {
            assert!((a.d - b.d).abs() < 1e-12 && (a.alpha - b.alpha).abs() < 1e-12);
        }
        assert!(m.joint_map().is_identity(), "{:?}", m.joint_map());
        assert!(
            arm.offset() < 1e-12 && arm.residual() < 1e-12,
            "{}",
            arm.report
        );
        let mut rng = Rng(1);
        let path = urdf_rs::read_file(data("paper_arm.urdf")).unwrap();
        for _ in 0..200 {
            let q = random_q(&mut rng, &[-PI; 7], &[PI; 7]);
            let want = forward_kinematics(&paper, &q).to_homogeneous();
            let got = model_fk(&arm, &q);
            assert!((got - want).abs().max() < 1e-12, "{q:?}");
            let urdf = urdf_fk(&path, "base_link", "flange", &q);
            assert!((urdf - want).abs().max() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn iiwa14_urdf_matches_the_preset_through_a_sign_pattern() {
        let arm = load("iiwa14.urdf", &UrdfOptions::default()).unwrap();
        let iiwa = preset("iiwa14").unwrap();
        let m = &arm.model;
        assert_eq!(arm.report.base_link, "world");
        assert_eq!(arm.report.tip_link, "iiwa_link_ee");
        // KUKA's joint convention turns out to be the preset's DH one (Faria et al.).
        assert_eq!(m.alpha_signs(), iiwa.alpha_signs());
        assert!(m.joint_map().is_identity(), "{:?}", m.joint_map());
        for (got, want) in [
            (m.d_bs(), 0.36),
            (m.d_se(), 0.42),
            (m.d_ew(), 0.40),
            (m.d_wf(), 0.126),
        ] {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
        for k in 0..7 {
            assert!((m.upper()[k] - iiwa.upper()[k]).abs() < 1e-12);
            assert!((m.lower()[k] - iiwa.lower()[k]).abs() < 1e-12);
            assert!((m.velocity_limits()[k] - iiwa.velocity_limits()[k]).abs() < 1e-12);
        }
        // Both stand straight up at zero, so KUKA's convention and the preset's DH differ by at
        // most a direction per joint: find it on one q, then check it on many.
        let path = urdf_rs::read_file(data("iiwa14.urdf")).unwrap();
        let mut rng = Rng(2);
        let probe = random_q(&mut rng, &[-PI; 7], &[PI; 7]);
        let urdf_at = |q: &JointVector| urdf_fk(&path, "world", "iiwa_link_ee", q);
        let pattern = (0..128u32)
            .map(|bits| JointVector::from_fn(|k, _| if bits >> k & 1 == 1 { -1.0 } else { 1.0 }))
            .find(|sg| {
                let want = forward_kinematics(&iiwa, &probe.component_mul(sg)).to_homogeneous();
                (urdf_at(&probe) - want).abs().max() < 1e-9
            })
            .expect("the iiwa URDF is the preset up to joint directions");
        for _ in 0..200 {
            let q = random_q(&mut rng, m.lower(), m.upper());
            let want = forward_kinematics(&iiwa, &q.component_mul(&pattern)).to_homogeneous();
            assert!((model_fk(&arm, &q) - want).abs().max() < 1e-12, "{q:?}");
            assert!((urdf_at(&q) - want).abs().max() < 1e-12, "{q:?}");
        }
    }

    #[test]
    fn differing_conventions_round_trip_ik_in_urdf_joint_values() {
        let path = urdf_rs::read_file(data("paper_offset.urdf")).unwrap();
        let arm = load("paper_offset.urdf", &UrdfOptions::default()).unwrap();
        let m = &arm.model;
        assert!(!m.joint_map().is_identity());
        assert!(arm.residual() < 1e-12, "{}", arm.report);
        assert_eq!(arm.report.tip_link, "tool");
        // Joint 4's URDF limit −3.5 is clamped, with a note; joint 7 is continuous.
        assert_eq!(m.lower()[3], -PI);
        assert!(arm.report.notes.iter().any(|n| n.contains("a4")));
        assert_eq!((m.lower()[6], m.upper()[6]), (-PI, PI));
        let mut rng = Rng(3);
        let w = *m.world_from_base();
        let tool_inv = m.flange_from_tool().inverse();
        for _ in 0..200 {
            let q = random_q(&mut rng, m.lower(), m.upper());
            let target = urdf_fk(&path, "base_link", "tool", &q);
            assert!((model_fk(&arm, &q) - target).abs().max() < 1e-12);
            let target_pose = crate::math::pose_from_matrix(&target).unwrap();
            let base_from_flange = w.inverse() * target_pose * tool_inv;
            let q_dh = m.joint_map().to_dh(&q);
            let sols = solve_ik(m, &base_from_flange, elbow_angle(m, &q_dh)).unwrap();
            let mut found_q = false;
            for s in &sols {
                let back = m.joint_map().from_dh(&s.q);
                let err = (urdf_fk(&path, "base_link", "tool", &back) - target)
                    .abs()
                    .max();
                assert!(err < 1e-9, "{err:e} at {q:?}");
                found_q |= (0..7).all(|k| angle_diff(back[k], q[k]).abs() < 1e-9);
            }
            assert!(found_q, "q itself is among the eight solutions: {q:?}");
        }
    }

    #[test]
    fn non_srs_wrist_is_rejected_with_the_offset() {
        let e = load("offset_wrist.urdf", &UrdfOptions::default()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("axes 5, 6, 7 miss a common point"), "{msg}");
        let UrdfError::NotSrs {
            offset, failures, ..
        } = &e
        else {
            panic!("{e:?}")
        };
        assert!(*offset > 0.005 && *offset <= 0.02, "{offset}");
        assert!(msg.contains(&format!("{offset:.4} m")), "{msg}");
        assert!(
            failures
                .iter()
                .all(|c| c.axes.contains(&6) || c.axes.contains(&7) || c.axes.contains(&5))
        );
        // With a tolerance the nearest SRS model is accepted and its error reported.
        let opts = UrdfOptions {
            tolerance: Some(0.05),
            ..UrdfOptions::default()
        };
        let arm = load("offset_wrist.urdf", &opts).unwrap();
        assert!((arm.offset() - offset).abs() < 1e-15);
        // The README's figure, to the millimetre.
        assert!((arm.residual() - 0.040).abs() < 0.0005, "{}", arm.report);
        // And a faithful one: the worst tip error over 4096 configurations of the test's own,
        // by the test's URDF chain product, is within 5 % of the reported worst case.
        let robot = urdf_rs::read_file(data("offset_wrist.urdf")).unwrap();
        let mut rng = crate::testing::Rng(0x0ff5e7);
        let mut worst: Real = 0.0;
        for _ in 0..4096 {
            let q =
                JointVector::from_fn(|_, _| rng.range(-std::f64::consts::PI, std::f64::consts::PI));
            let want = urdf_fk(&robot, "base_link", "flange", &q);
            let got = model_fk(&arm, &q);
            let tip = (got.fixed_view::<3, 1>(0, 3) - want.fixed_view::<3, 1>(0, 3)).norm();
            worst = worst.max(tip);
        }
        assert!(
            (worst - arm.residual()).abs() <= 0.05 * arm.residual(),
            "sampled worst {worst} m vs reported {} m",
            arm.residual()
        );
        let report = arm.report.to_string();
        assert!(
            report.contains("accepted within tolerance: axes 5, 6, 7"),
            "{report}"
        );
        eprintln!("{msg}\n{report}");
        let at_zero = model_fk(&arm, &JointVector::zeros());
        let urdf = urdf_fk(
            &urdf_rs::read_file(data("offset_wrist.urdf")).unwrap(),
            "base_link",
            "flange",
            &JointVector::zeros(),
        );
        assert!((at_zero - urdf).abs().max() < 1e-12, "exact at q = 0");
    }

    fn text(name: &str) -> String {
        std::fs::read_to_string(data(name)).unwrap()
    }

    fn err_of(xml: &str, options: &UrdfOptions) -> String {
        arm_from_urdf(UrdfSource::Text(xml), options)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_six_joint_arm_is_refused_without_a_useless_hint() {
        let mut xml = String::from("<robot name=\"six\"><link name=\"l0\"/>");
        for i in 1..=6 {
            xml.push_str(&format!(
                "<joint name=\"j{i}\" type=\"revolute\"><parent link=\"l{}\"/><child link=\"l{i}\"/>\
                 <origin xyz=\"0 0 0.1\"/><axis xyz=\"0 0 1\"/>\
                 <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint><link name=\"l{i}\"/>",
                i - 1
            ));
        }
        xml.push_str("</robot>");
        let e = err_of(&xml, &UrdfOptions::default());
        assert!(
            e.contains("the longest has 6") && e.contains("7-DOF"),
            "{e}"
        );
        assert!(!e.contains("tip_link"), "{e}");
    }

    #[test]
    fn malformed_urdf_gives_clear_errors() {
        let d = UrdfOptions::default();
        let e = err_of("<robot name=\"x\"><link name=\"a\">", &d);
        assert!(e.contains("malformed URDF"), "{e}");
        let e = err_of("this is not xml", &d);
        assert!(e.contains("malformed URDF"), "{e}");
        let paper = text("paper_arm.urdf");
        let e = err_of(
            &paper,
            &UrdfOptions {
                tip_link: Some("gripper".into()),
                ..d.clone()
            },
        );
        assert!(
            e.contains("no link `gripper`") && e.contains("flange"),
            "{e}"
        );
        let six = UrdfOptions {
            tip_link: Some("link6".into()),
            ..d.clone()
        };
        let e = err_of(&paper, &six);
        assert!(
            e.contains("found 6 revolute joints") && e.contains("j6"),
            "{e}"
        );
        let e = err_of(
            &paper.replace(
                "name=\"j3\" type=\"continuous\"",
                "name=\"j3\" type=\"prismatic\"",
            ),
            &d,
        );
        assert!(
            e.contains("`j3` is prismatic") && e.contains("tip_link"),
            "{e}"
        );
        let e = err_of(
            &paper.replace(
                "name=\"j3\" type=\"continuous\"",
                "name=\"j3\" type=\"prismatic\"",
            ),
            &UrdfOptions {
                tip_link: Some("flange".into()),
                ..d.clone()
            },
        );
        assert!(e.contains("`j3`") && e.contains("prismatic"), "{e}");
        let e = err_of(
            &paper,
            &UrdfOptions {
                base_link: Some("link3".into()),
                tip_link: Some("link1".into()),
                ..d.clone()
            },
        );
        assert!(e.contains("not below"), "{e}");
        let e = err_of(
            &paper.replace(
                "<axis xyz=\"0 0 1\"/></joint>\n  <joint name=\"j2\"",
                "<axis xyz=\"0 0 0\"/></joint>\n  <joint name=\"j2\"",
            ),
            &d,
        );
        assert!(e.contains("`j1`") && e.contains("axis"), "{e}");
        let limited = text("paper_offset.urdf").replace(
            "lower=\"-2.0\" upper=\"2.0\"",
            "lower=\"2.0\" upper=\"-2.0\"",
        );
        let e = err_of(&limited, &d);
        assert!(e.contains("`a2`") && e.contains("lower < upper"), "{e}");
        let e = err_of(
            &paper,
            &UrdfOptions {
                tolerance: Some(-1.0),
                ..d.clone()
            },
        );
        assert!(e.contains("tolerance"), "{e}");
        let e = arm_from_urdf(UrdfSource::File(Path::new("/no/such.urdf")), &d)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/no/such.urdf") && e.contains("cannot read"),
            "{e}"
        );
    }

    #[test]
    fn never_panics_on_truncated_or_mangled_input() {
        let paper = text("paper_offset.urdf");
        let d = UrdfOptions::default();
        let bytes = paper.as_bytes();
        for cut in (0..bytes.len()).step_by(97) {
            let s = String::from_utf8_lossy(&bytes[..cut]);
            let _ = arm_from_urdf(UrdfSource::Text(&s), &d);
        }
        for (i, bad) in ["nan", "inf", "-inf", "1e308", "", "x"].iter().enumerate() {
            let s = paper
                .replacen("0.328", bad, 1)
                .replacen("1.5", bad, 1 + i % 2);
            let _ = arm_from_urdf(UrdfSource::Text(&s), &d);
        }
    }
}
