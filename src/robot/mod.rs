//! The arm model: an SRS arm in standard Denavit–Hartenberg form, immutable after construction.
//!
//! An SRS arm (spherical shoulder, revolute elbow, spherical wrist) in standard DH has
//! `a_i = 0`, `d_2 = d_4 = d_6 = 0`, `|α_i| = π/2` for `i = 1..6` and `α_7 = 0`; only the signs of
//! the twists and the four lengths `d_1, d_3, d_5, d_7` vary between arms. [`ArmModel::new`]
//! checks exactly that and names the offending parameter otherwise.
//!
//! Frames: the DH base frame is *base*; the last DH frame is *flange*. The model also carries the
//! base's pose in the world (`world_from_base`) and an optional tool (`flange_from_tool`).

pub(crate) mod config;
mod presets;
mod urdf;

pub use config::{Catalogue, CommandMode, ConfigError};
pub use presets::{PRESET_NAMES, preset};
pub use urdf::{
    DEFAULT_LINK_RADII, EXACT_TOLERANCE, SrsCheck, SrsCheckKind, UrdfArm, UrdfError, UrdfOptions,
    UrdfReport, UrdfSource, arm_from_urdf,
};

use crate::math::{JointVector, Mat3, PI, Pose, Real, Vec3, rot_x, wrap_angle};

/// One row of a standard DH table: `T_i = Rz(q_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// Link length `a_i`, metres (must be 0 for an SRS arm).
    pub a: Real,
    /// Link twist `α_i`, radians (±π/2 for joints 1..6, 0 for joint 7).
    pub alpha: Real,
    /// Link offset `d_i`, metres (0 for joints 2, 4, 6).
    pub d: Real,
}

/// What `α_E = 0` means: the reference direction from which the elbow angle is measured.
///
/// Every choice has an algorithmic singularity (Elias & Wen 2024); the flag
/// [`Singularity::reference`](crate::kinematics::Singularity) says when a pose is near it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReferenceDirection {
    /// The paper's choice: `x_E = (z_0 × z_E)/‖z_0 × z_E‖`, `y_E = z_E × x_E`, with `z_0` the base
    /// z axis. Singular on the whole line through the shoulder along `z_0`.
    Conventional,
    /// Elias & Wen's stereographic choice, singular only when `z_E = e_t`.
    /// `k_r = (z_E − e_t) × e_r`, `x_E = normalize(k_r × z_E)`, `y_E = z_E × x_E`.
    Stereographic {
        /// Unit direction of the singular half-line from the shoulder, base frame.
        e_t: Vec3,
        /// Unit direction perpendicular to `e_t`: `x_E = e_r` when the wrist is at `−e_t`.
        e_r: Vec3,
    },
}

impl ReferenceDirection {
    /// The default for the presets other than `paper`: the singular half-line points from the
    /// shoulder straight down into the mount (`e_t = −z_0`), and `e_r = −x_0`, so that with the
    /// wrist straight ahead (+x) at shoulder height `α_E = 0` puts the elbow on top.
    pub fn into_mount() -> Self {
        ReferenceDirection::Stereographic {
            e_t: -Vec3::z(),
            e_r: -Vec3::x(),
        }
    }
}

/// Radii of the capsules that bound the links, metres (used for clearance and plane margins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkRadii {
    /// Shoulder–elbow capsule.
    pub upper_arm: Real,
    /// Elbow–wrist capsule.
    pub forearm: Real,
    /// Wrist–tool capsule.
    pub hand: Real,
}

/// Everything needed to build an [`ArmModel`], before validation.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSpec {
    /// Unique name in the catalogue.
    pub name: String,
    /// The seven DH rows.
    pub dh: [DhRow; 7],
    /// Lower joint limits, radians (`-π` for none).
    pub lower: [Real; 7],
    /// Upper joint limits, radians (`π` for none).
    pub upper: [Real; 7],
    /// Joint speed limits, rad/s (`f64::INFINITY` for none).
    pub velocity: [Real; 7],
    /// Link capsule radii, metres.
    pub link_radii: LinkRadii,
    /// The DH base frame in the world.
    pub world_from_base: Pose,
    /// The tool frame on the flange (identity for none).
    pub flange_from_tool: Pose,
    /// What `α_E = 0` means.
    pub reference: ReferenceDirection,
    /// How the user's joint values (a URDF's, say) map to DH angles:
    /// `q_dh = joint_sign[i] · q_user + joint_offset[i]`. Identity for DH-native arms.
    pub joint_map: JointMap,
}

/// The per-joint zero offset and direction between a user's joint convention and the DH one:
/// `q_dh = sign · q_user + offset`. Limits in [`ArmSpec`] are in the user's convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMap {
    /// Zero offsets, radians.
    pub offset: [Real; 7],
    /// Directions, ±1.
    pub sign: [Real; 7],
}

impl Default for JointMap {
    fn default() -> Self {
        JointMap {
            offset: [0.0; 7],
            sign: [1.0; 7],
        }
    }
}

impl JointMap {
    /// Whether this is the identity map.
    pub fn is_identity(&self) -> bool {
        *self == JointMap::default()
    }
    /// User joint values → DH angles, wrapped to (−π, π].
    #[inline]
    pub fn to_dh(&self, q_user: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| wrap_angle(self.sign[i] * q_user[i] + self.offset[i]))
    }
    /// DH angles → user joint values, wrapped to (−π, π].
    #[inline]
    pub fn from_dh(&self, q_dh: &JointVector) -> JointVector {
        JointVector::from_fn(|i, _| wrap_angle(self.sign[i] * (q_dh[i] - self.offset[i])))
    }
}

/// Why a spec is not a valid SRS arm.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A DH parameter differs from what an SRS arm needs.
    #[error("{parameter} = {value} but an SRS arm needs {expected}")]
    NotSrs {
        /// e.g. `a_3`, `d_2`, `alpha_4`.
        parameter: String,
        /// The value given.
        value: Real,
        /// What it must be.
        expected: &'static str,
    },
    /// A link length is not positive and finite.
    #[error("{parameter} = {value} m: link lengths must be positive and finite")]
    Length {
        /// `d_1`, `d_3`, `d_5` or `d_7`.
        parameter: &'static str,
        /// The value given.
        value: Real,
    },
    /// A joint's position limits are not an interval inside [−π, π].
    #[error(
        "joint {joint}: limits [{lower}, {upper}] rad must satisfy −π ≤ lower < upper ≤ π (hint: {hint})"
    )]
    Limits {
        /// 1-based joint.
        joint: usize,
        /// Lower limit, rad.
        lower: Real,
        /// Upper limit, rad.
        upper: Real,
        /// What to change.
        hint: &'static str,
    },
    /// A speed limit is not positive (infinity means unlimited).
    #[error("joint {joint}: velocity limit {value} rad/s must be positive (inf for none)")]
    Velocity {
        /// 1-based joint.
        joint: usize,
        /// The value given.
        value: Real,
    },
    /// A link radius is negative or not finite.
    #[error("link radius {link} = {value} m must be finite and ≥ 0")]
    Radius {
        /// Which link.
        link: &'static str,
        /// The value given.
        value: Real,
    },
    /// The reference direction is not usable.
    #[error("reference direction: {0}")]
    Reference(String),
    /// A pose has non-finite entries.
    #[error("{0} has a non-finite entry")]
    Pose(&'static str),
    /// Empty name.
    #[error("the robot name must not be empty")]
    Name,
}

/// Sign of a DH twist, ±1.
type Sign = Real;

/// An SRS arm, validated. Immutable; share it by reference.
///
/// Lengths (metres): shoulder height `d_bs = d_1`, upper arm `d_se = d_3`, forearm `d_ew = d_5`,
/// wrist to flange `d_wf = d_7`.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    spec: ArmSpec,
    /// Signs of α_1..α_6.
    sigma: [Sign; 6],
    /// `Rx(α_1 + α_2) Rx(α_3)`: `R_03 = Rz(q1) Ry(−σ1 q2) Rz(τ_s q3) · c_shoulder`.
    c_shoulder: Mat3,
    /// `Rx(α_5 + α_6)`: `R_47 = Rz(q5) Ry(−σ5 q6) Rz(τ_w q7) · c_wrist`.
    c_wrist: Mat3,
    /// `Rx(α_4)`.
    r_elbow: Mat3,
    tool_is_identity: bool,
}

/// Rounds a matrix whose entries are known to be 0 or ±1 up to rounding to those exact values.
fn snap_signed_permutation(m: Mat3) -> Mat3 {
    m.map(|x| x.round())
}

impl ArmModel {
    /// Validates a spec and builds the model.
    ///
    /// # Errors
    /// [`ModelError`] naming the first offending parameter.
    pub fn new(spec: ArmSpec) -> Result<Self, ModelError> {
        if spec.name.trim().is_empty() {
            return Err(ModelError::Name);
        }
        const ANGLE_TOL: Real = 1e-9;
        const LENGTH_TOL: Real = 1e-12;
        let mut sigma = [0.0; 6];
        for (i, row) in spec.dh.iter().enumerate() {
            let j = i + 1;
            for (name, v) in [("a", row.a), ("alpha", row.alpha), ("d", row.d)] {
                if !v.is_finite() {
                    return Err(ModelError::NotSrs {
                        parameter: format!("{name}_{j}"),
                        value: v,
                        expected: "a finite number",
                    });
                }
            }
            if row.a.abs() > LENGTH_TOL {
                return Err(ModelError::NotSrs {
                    parameter: format!("a_{j}"),
                    value: row.a,
                    expected: "a = 0 (axes of an SRS arm intersect)",
                });
            }
            if j <= 6 {
                if (row.alpha.abs() - PI / 2.0).abs() > ANGLE_TOL {
                    return Err(ModelError::NotSrs {
                        parameter: format!("alpha_{j}"),
                        value: row.alpha,
                        expected: "alpha = ±π/2 (±90°)",
                    });
                }
                sigma[i] = row.alpha.signum();
            } else if row.alpha.abs() > ANGLE_TOL {
                return Err(ModelError::NotSrs {
                    parameter: "alpha_7".into(),
                    value: row.alpha,
                    expected: "alpha_7 = 0",
                });
            }
            if j % 2 == 0 && row.d.abs() > LENGTH_TOL {
                return Err(ModelError::NotSrs {
                    parameter: format!("d_{j}"),
                    value: row.d,
                    expected: "d = 0 (joints 2, 4, 6 have no offset in an SRS arm)",
                });
            }
        }
        for (parameter, v) in [
            ("d_1", spec.dh[0].d),
            ("d_3", spec.dh[2].d),
            ("d_5", spec.dh[4].d),
            ("d_7", spec.dh[6].d),
        ] {
            // d_1 and d_7 may be zero (shoulder at the base origin, flange at the wrist centre);
            // the upper arm and forearm may not.
            let may_be_zero = parameter == "d_1" || parameter == "d_7";
            if !v.is_finite() || v < 0.0 || (!may_be_zero && v <= 0.0) {
                return Err(ModelError::Length {
                    parameter,
                    value: v,
                });
            }
        }
        for j in 0..7 {
            let (lo, hi) = (spec.lower[j], spec.upper[j]);
            let bad_range = !(lo.is_finite() && hi.is_finite()) || lo >= hi;
            let outside = lo < -PI - 1e-12 || hi > PI + 1e-12;
            if bad_range || outside {
                return Err(ModelError::Limits {
                    joint: j + 1,
                    lower: lo,
                    upper: hi,
                    hint: if bad_range {
                        "lower must be below upper, both finite"
                    } else {
                        "joint values are wrapped to (−π, π]; use ±π (±180°) for an unlimited joint"
                    },
                });
            }
            let v = spec.velocity[j];
            if v.is_nan() || v <= 0.0 {
                return Err(ModelError::Velocity {
                    joint: j + 1,
                    value: v,
                });
            }
        }
        for (link, v) in [
            ("upper_arm", spec.link_radii.upper_arm),
            ("forearm", spec.link_radii.forearm),
            ("hand", spec.link_radii.hand),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(ModelError::Radius { link, value: v });
            }
        }
        for (name, p) in [
            ("world_from_base", &spec.world_from_base),
            ("flange_from_tool", &spec.flange_from_tool),
        ] {
            if !p.to_homogeneous().iter().all(|x| x.is_finite()) {
                return Err(ModelError::Pose(name));
            }
        }
        if let ReferenceDirection::Stereographic { e_t, e_r } = spec.reference {
            if !(e_t.iter().chain(e_r.iter()).all(|x| x.is_finite())) {
                return Err(ModelError::Reference("e_t and e_r must be finite".into()));
            }
            if (e_t.norm() - 1.0).abs() > 1e-6 || (e_r.norm() - 1.0).abs() > 1e-6 {
                return Err(ModelError::Reference(format!(
                    "e_t and e_r must be unit vectors (|e_t| = {:.6}, |e_r| = {:.6})",
                    e_t.norm(),
                    e_r.norm()
                )));
            }
            if e_t.dot(&e_r).abs() > 1e-6 {
                return Err(ModelError::Reference(format!(
                    "e_r must be perpendicular to e_t (e_t·e_r = {:.3e})",
                    e_t.dot(&e_r)
                )));
            }
        }
        for j in 0..7 {
            let (o, sg) = (spec.joint_map.offset[j], spec.joint_map.sign[j]);
            if !o.is_finite() || (sg != 1.0 && sg != -1.0) {
                return Err(ModelError::NotSrs {
                    parameter: format!("joint_map_{}", j + 1),
                    value: if o.is_finite() { sg } else { o },
                    expected: "a finite offset and a sign of ±1",
                });
            }
        }
        let mut spec = spec;
        if let ReferenceDirection::Stereographic { e_t, e_r } = &mut spec.reference {
            // Make the pair exactly orthonormal so the singularity sits exactly at e_t.
            *e_t = e_t.normalize();
            *e_r = (*e_r - *e_t * e_t.dot(e_r)).normalize();
        }
        let a = |i: usize| spec.dh[i].alpha;
        let c_shoulder = snap_signed_permutation(rot_x(a(0)) * rot_x(a(1)) * rot_x(a(2)));
        let c_wrist = snap_signed_permutation(rot_x(a(4)) * rot_x(a(5)));
        let r_elbow = snap_signed_permutation(rot_x(a(3)));
        let tool_is_identity = spec.flange_from_tool == Pose::identity();
        Ok(ArmModel {
            spec,
            sigma,
            c_shoulder,
            c_wrist,
            r_elbow,
            tool_is_identity,
        })
    }

    /// The catalogue name.
    pub fn name(&self) -> &str {
        &self.spec.name
    }
    /// The validated spec this model was built from.
    pub fn spec(&self) -> &ArmSpec {
        &self.spec
    }
    /// Shoulder height above the base origin along base z, `d_1`, metres.
    #[inline]
    pub fn d_bs(&self) -> Real {
        self.spec.dh[0].d
    }
    /// Upper-arm length shoulder → elbow, `d_3`, metres.
    #[inline]
    pub fn d_se(&self) -> Real {
        self.spec.dh[2].d
    }
    /// Forearm length elbow → wrist, `d_5`, metres.
    #[inline]
    pub fn d_ew(&self) -> Real {
        self.spec.dh[4].d
    }
    /// Wrist centre → flange, `d_7`, metres.
    #[inline]
    pub fn d_wf(&self) -> Real {
        self.spec.dh[6].d
    }
    /// Signs of the DH twists α_1..α_6 (±1).
    #[inline]
    pub fn alpha_signs(&self) -> [Real; 6] {
        self.sigma
    }
    /// Lower joint limits, radians.
    #[inline]
    pub fn lower(&self) -> &[Real; 7] {
        &self.spec.lower
    }
    /// Upper joint limits, radians.
    #[inline]
    pub fn upper(&self) -> &[Real; 7] {
        &self.spec.upper
    }
    /// Joint speed limits, rad/s (`inf` = none).
    #[inline]
    pub fn velocity_limits(&self) -> &[Real; 7] {
        &self.spec.velocity
    }
    /// Link capsule radii, metres.
    #[inline]
    pub fn link_radii(&self) -> &LinkRadii {
        &self.spec.link_radii
    }
    /// The base frame in the world.
    #[inline]
    pub fn world_from_base(&self) -> &Pose {
        &self.spec.world_from_base
    }
    /// The tool frame on the flange.
    #[inline]
    pub fn flange_from_tool(&self) -> &Pose {
        &self.spec.flange_from_tool
    }
    /// Whether the tool is the flange itself.
    #[inline]
    pub fn has_tool(&self) -> bool {
        !self.tool_is_identity
    }
    /// What `α_E = 0` means for this arm.
    #[inline]
    pub fn reference(&self) -> &ReferenceDirection {
        &self.spec.reference
    }
    /// Shoulder centre S in the base frame, metres.
    #[inline]
    pub fn shoulder(&self) -> Vec3 {
        Vec3::new(0.0, 0.0, self.d_bs())
    }
    /// The map between the user's joint convention and DH angles.
    #[inline]
    pub fn joint_map(&self) -> &JointMap {
        &self.spec.joint_map
    }
    /// Whether DH angles `q_dh` are within the position limits (inclusive; limits are in the
    /// user's convention, see [`JointMap`]).
    pub fn within_limits(&self, q_dh: &JointVector) -> bool {
        let q = self.spec.joint_map.from_dh(q_dh);
        (0..7).all(|j| q[j] >= self.spec.lower[j] && q[j] <= self.spec.upper[j])
    }

    #[inline]
    pub(crate) fn c_shoulder(&self) -> &Mat3 {
        &self.c_shoulder
    }
    #[inline]
    pub(crate) fn c_wrist(&self) -> &Mat3 {
        &self.c_wrist
    }
    #[inline]
    pub(crate) fn r_elbow(&self) -> &Mat3 {
        &self.r_elbow
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_spec() -> ArmSpec {
        preset("paper").unwrap().spec().clone()
    }

    #[test]
    fn rejects_non_srs_parameters_by_name() {
        let mut s = paper_spec();
        s.dh[2].a = 0.01;
        let e = ArmModel::new(s).unwrap_err();
        assert!(e.to_string().contains("a_3"), "{e}");

        let mut s = paper_spec();
        s.dh[3].d = 0.05;
        assert!(ArmModel::new(s).unwrap_err().to_string().contains("d_4"));

        let mut s = paper_spec();
        s.dh[4].alpha = 1.0;
        assert!(
            ArmModel::new(s)
                .unwrap_err()
                .to_string()
                .contains("alpha_5")
        );

        let mut s = paper_spec();
        s.dh[6].alpha = PI / 2.0;
        assert!(
            ArmModel::new(s)
                .unwrap_err()
                .to_string()
                .contains("alpha_7")
        );

        let mut s = paper_spec();
        s.dh[2].d = 0.0;
        assert!(ArmModel::new(s).unwrap_err().to_string().contains("d_3"));

        let mut s = paper_spec();
        s.lower[1] = 1.0;
        s.upper[1] = 0.5;
        assert!(matches!(
            ArmModel::new(s),
            Err(ModelError::Limits { joint: 2, .. })
        ));

        let mut s = paper_spec();
        s.velocity[6] = 0.0;
        assert!(matches!(
            ArmModel::new(s),
            Err(ModelError::Velocity { joint: 7, .. })
        ));

        let mut s = paper_spec();
        s.reference = ReferenceDirection::Stereographic {
            e_t: Vec3::z(),
            e_r: Vec3::z(),
        };
        assert!(matches!(ArmModel::new(s), Err(ModelError::Reference(_))));
    }

    #[test]
    fn constant_factors_are_signed_permutations() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for c in [m.c_shoulder(), m.c_wrist(), m.r_elbow()] {
                assert!((c.transpose() * c - Mat3::identity()).abs().max() == 0.0);
            }
        }
    }
}
