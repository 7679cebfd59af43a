//! Forward kinematics of the standard DH chain `T_i = Rz(q_i) Tz(d_i) Rx(α_i)` (all `a_i = 0`).
//!
//! Because every twist is ±π/2 (or 0 for joint 7), `R · Rz(q) · Rx(±π/2)` is a column shuffle of
//! `R · Rz(q)` with one sign flip; the chain below uses that (see `Signed`) instead of general 4×4
//! products. A plain 4×4 DH product in the tests and the independent reference data in
//! `tests/data/` check it.

use crate::math::{JointVector, Mat3, Pose, Real, Vec3, pose_from_parts, sin_cos8};
use crate::robot::ArmModel;

/// The points that fix the arm's links, base frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPoints {
    /// Shoulder centre S (joints 1–3 axes meet here).
    pub shoulder: Vec3,
    /// Elbow E (on the joint 4 axis).
    pub elbow: Vec3,
    /// Wrist centre W (joints 5–7 axes meet here).
    pub wrist: Vec3,
    /// Flange origin.
    pub flange: Vec3,
}

/// `(sin q_i, cos q_i)` of all seven joints in one eight-lane call rather than seven scalar
/// ones (the scalar calls were ~80% of FK).
#[inline(always)]
pub(crate) fn joint_sin_cos(q: &JointVector) -> ([Real; 7], [Real; 7]) {
    let (s, c) = sin_cos8([q[0], q[1], q[2], q[3], q[4], q[5], q[6], 0.0]);
    (
        [s[0], s[1], s[2], s[3], s[4], s[5], s[6]],
        [c[0], c[1], c[2], c[3], c[4], c[5], c[6]],
    )
}

/// All eight frame rotations `R_0i` (i = 0..7) and the arm points.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Chain {
    pub(crate) rot: [Mat3; 8],
    pub(crate) points: ArmPoints,
}

#[inline]
pub(crate) fn chain(model: &ArmModel, q: &JointVector) -> Chain {
    let sg = model.alpha_signs();
    let (s, c) = joint_sin_cos(q);
    let mut rot = [Mat3::identity(); 8];
    let mut r = Signed::first(s[0], c[0], sg[0]);
    rot[1] = r.matrix();
    for i in 1..6 {
        r = r.next(s[i], c[i], sg[i]);
        rot[i + 1] = r.matrix();
    }
    rot[7] = r.last(s[6], c[6]);
    let shoulder = model.shoulder();
    let elbow = shoulder + rot[2].column(2) * model.d_se();
    let wrist = elbow + rot[4].column(2) * model.d_ew();
    let flange = wrist + rot[6].column(2) * model.d_wf();
    Chain {
        rot,
        points: ArmPoints {
            shoulder,
            elbow,
            wrist,
            flange,
        },
    }
}

/// `R_0i` as `[u0, e1·u1, e2·u2]`, the signs `e1, e2 = ±1` kept apart from the columns.
///
/// A twist step turns `R` into `[a0, σ·a2, −σ·a1]` with `a0, a1` the columns of `R · Rz(q)`.
/// Carrying `σ` as a sign and folding it into the next step's scalar `sin`/`cos` keeps the six
/// vector sign flips per joint off FK's serial chain.
#[derive(Clone, Copy)]
struct Signed {
    u: [Vec3; 3],
    e1: Real,
    e2: Real,
}

impl Signed {
    /// `R_01 = Rz(q1) · Rx(σ·π/2)` written out.
    #[inline(always)]
    fn first(s: Real, c: Real, sigma: Real) -> Self {
        Signed {
            u: [Vec3::new(c, s, 0.0), Vec3::z(), Vec3::new(-s, c, 0.0)],
            e1: sigma,
            e2: -sigma,
        }
    }

    /// `R · Rz(q) · Rx(σ·π/2)`, from `s = sin q`, `c = cos q`, `σ = ±1`.
    #[inline(always)]
    fn next(&self, s: Real, c: Real, sigma: Real) -> Self {
        let [u0, u1, u2] = self.u;
        let (s1, c1) = (s * self.e1, c * self.e1);
        Signed {
            u: [u0 * c + u1 * s1, u2, u1 * c1 - u0 * s],
            e1: sigma * self.e2,
            e2: -sigma,
        }
    }

    /// `R · Rz(q)` (joint 7 has no twist) as a plain matrix.
    #[inline(always)]
    fn last(&self, s: Real, c: Real) -> Mat3 {
        let [u0, u1, u2] = self.u;
        let (s1, c1) = (s * self.e1, c * self.e1);
        Mat3::from_columns(&[u0 * c + u1 * s1, u1 * c1 - u0 * s, u2 * self.e2])
    }

    /// `R` as a plain matrix.
    #[inline(always)]
    fn matrix(&self) -> Mat3 {
        let [u0, u1, u2] = self.u;
        Mat3::from_columns(&[u0, u1 * self.e1, u2 * self.e2])
    }

    /// `R`'s z column times `d`.
    #[inline(always)]
    fn z_times(&self, d: Real) -> Vec3 {
        self.u[2] * (self.e2 * d)
    }
}

/// The flange in the base frame, `base_from_flange(q)`.
///
/// # Examples
/// ```
/// use elbowroom::{kinematics::forward_kinematics, math::JointVector, robot::preset};
/// let arm = preset("iiwa14").unwrap();
/// let t = forward_kinematics(&arm, &JointVector::zeros());
/// // Straight up: 0.36 + 0.42 + 0.40 + 0.126 m.
/// assert!((t.translation.z - 1.306).abs() < 1e-12);
/// ```
#[inline]
pub fn forward_kinematics(model: &ArmModel, q: &JointVector) -> Pose {
    let sg = model.alpha_signs();
    let (s, c) = joint_sin_cos(q);
    // Two halves at once, then one product: the serial chain is four steps, not seven.
    let r02 = Signed::first(s[0], c[0], sg[0]).next(s[1], c[1], sg[1]);
    let r04 = r02.next(s[2], c[2], sg[2]).next(s[3], c[3], sg[3]);
    let r46 = Signed::first(s[4], c[4], sg[4]).next(s[5], c[5], sg[5]);
    let r04m = r04.matrix();
    let p = model.shoulder()
        + r02.z_times(model.d_se())
        + r04.z_times(model.d_ew())
        + r04m * r46.z_times(model.d_wf());
    pose_from_parts(&(r04m * r46.last(s[6], c[6])), &p)
}

/// The tool in the base frame: `base_from_flange(q) · flange_from_tool`.
pub fn base_from_tool(model: &ArmModel, q: &JointVector) -> Pose {
    forward_kinematics(model, q) * model.flange_from_tool()
}

/// The tool in the world: `world_from_base · base_from_flange(q) · flange_from_tool`.
pub fn world_from_tool(model: &ArmModel, q: &JointVector) -> Pose {
    model.world_from_base() * base_from_tool(model, q)
}

/// S, E, W and the flange origin for `q`, base frame.
#[inline]
pub fn arm_points(model: &ArmModel, q: &JointVector) -> ArmPoints {
    let sg = model.alpha_signs();
    let (s, c) = joint_sin_cos(q);
    let shoulder = model.shoulder();
    let mut r = Signed::first(s[0], c[0], sg[0]).next(s[1], c[1], sg[1]);
    let elbow = shoulder + r.z_times(model.d_se());
    r = r.next(s[2], c[2], sg[2]).next(s[3], c[3], sg[3]);
    let wrist = elbow + r.z_times(model.d_ew());
    r = r.next(s[4], c[4], sg[4]).next(s[5], c[5], sg[5]);
    let flange = wrist + r.z_times(model.d_wf());
    ArmPoints {
        shoulder,
        elbow,
        wrist,
        flange,
    }
}

/// Every DH frame in the base frame: `base_from_frame_i` for i = 0..7 (frame 0 is the base,
/// frame 7 the flange).
pub fn joint_frames(model: &ArmModel, q: &JointVector) -> [Pose; 8] {
    let c = chain(model, q);
    let d = [
        model.d_bs(),
        0.0,
        model.d_se(),
        0.0,
        model.d_ew(),
        0.0,
        model.d_wf(),
    ];
    let mut origin = Vec3::zeros();
    let mut out = [Pose::identity(); 8];
    for i in 0..7 {
        origin += c.rot[i].column(2) * d[i];
        out[i + 1] = pose_from_parts(&c.rot[i + 1], &origin);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{PI, rot_x, rot_z};
    use crate::robot::{PRESET_NAMES, preset};
    use nalgebra::Matrix4;

    /// The textbook product of 4×4 DH matrices, independent of the shortcuts above.
    fn dh_product(model: &ArmModel, q: &JointVector) -> Matrix4<Real> {
        let mut t = Matrix4::identity();
        for (i, row) in model.spec().dh.iter().enumerate() {
            let mut a = Matrix4::identity();
            let r = rot_z(q[i]) * rot_x(row.alpha);
            a.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
            a[(2, 3)] = row.d;
            t *= a;
        }
        t
    }

    #[test]
    fn matches_plain_dh_product() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for k in 0..200 {
                let q = JointVector::from_fn(|i, _| ((k * 7 + i) as Real * 1.618).sin() * PI);
                let t = forward_kinematics(&m, &q).to_homogeneous();
                let want = dh_product(&m, &q);
                assert!((t - want).abs().max() < 1e-14, "{name} {k}");
                let frames = joint_frames(&m, &q);
                assert!((frames[7].to_homogeneous() - want).abs().max() < 1e-14);
                let pts = arm_points(&m, &q);
                assert!((pts.flange - want.fixed_view::<3, 1>(0, 3)).norm() < 1e-14);
                assert!((pts.wrist - frames[5].translation.vector).norm() < 1e-14);
                assert!((pts.elbow - frames[3].translation.vector).norm() < 1e-14);
            }
        }
    }
}
