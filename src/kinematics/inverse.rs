//! Closed-form IK of an SRS arm at a given elbow angle, on all eight branches.
//!
//! With `σ_i` the sign of the DH twist `α_i`, the shoulder's rotation is a ZYZ Euler product up
//! to signs and a constant: `Rx(α_1) Rz(q_2) = Ry(−σ_1 q_2) Rx(α_1)` and `Rx(α_1 + α_2)` is `I` or
//! `Rx(π)`, so
//! `R_03 = Rz(q1) Ry(−σ1 q2) Rz(τ_s q3) · C_s` with `τ_s = −σ1σ2`, `C_s = Rx(α1+α2) Rx(α3)`, and
//! likewise `R_47 = Rz(q5) Ry(−σ5 q6) Rz(τ_w q7) · C_w`, `τ_w = −σ5σ6`, `C_w = Rx(α5+α6)`.
//! The same algebra works for every sign pattern; the round-trip tests check each.
//!
//! For a fixed elbow E: in frame 3 the upper arm is `σ3 e_y`, the forearm is
//! `(σ4 s4, −σ4 c4, 0)` and the elbow axis is `e_z`, so `cos q4 = −σ3σ4 u·v` and `R_03` maps
//! `σ3 e_y ↦ u = (E − S)/d_se` and `e_z ↦ σ3σ4 sgn(q4) n`, with `n = z_E × ê(α)` the normal of
//! the S–E–W plane (defined even when the arm is stretched, where `u × v` vanishes).
//!
//! Branches: `GC = (sign q2, sign q4, sign q6)`, see [`Branch`]. The two shoulder (wrist)
//! solutions of each `q4` sign are the exact flips `(q1 + π, −q2, q3 + π)`
//! (`(q5 + π, −q6, q7 + π)`). The two `q4` signs differ by sign flips of the matrices
//! decomposed (see `IkTarget::decompose`), so one shoulder and one wrist decomposition serve all
//! eight branches, and their atan2s run four lanes at a time.

use crate::kinematics::SINGULAR_TOL;
use crate::kinematics::elbow::{ElbowCircle, Unreachable, elbow_circle};
use crate::math::{JointVector, Mat3, PI, Pose, Real, atan2_2, atan2_4, atan2_8, wrap_angle};
use crate::robot::ArmModel;

/// An IK branch: the signs of `(q2, q4, q6)`, encoded as an integer 0..7.
///
/// `gc = 4·[q2 < 0] + 2·[q4 < 0] + [q6 < 0]`; a zero angle counts as positive. So branch 0 has
/// all three positive and branch 7 all three negative. This is the only place the encoding is
/// defined; the CLI, the service and the resolver all use it.
///
/// # Examples
/// ```
/// use elbowroom::kinematics::Branch;
/// let b = Branch::from_signs(1.0, -1.0, 1.0);
/// assert_eq!(b.index(), 2);
/// assert_eq!(b.signs(), [1.0, -1.0, 1.0]);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Branch(u8);

impl Branch {
    /// All eight branches in index order.
    pub const ALL: [Branch; 8] = [
        Branch(0),
        Branch(1),
        Branch(2),
        Branch(3),
        Branch(4),
        Branch(5),
        Branch(6),
        Branch(7),
    ];

    /// The branch with index `gc`, or `None` if `gc > 7`.
    pub fn new(gc: u8) -> Option<Branch> {
        (gc < 8).then_some(Branch(gc))
    }

    /// The branch from the signs of `q2, q4, q6` (negative means `< 0`).
    pub fn from_signs(q2: Real, q4: Real, q6: Real) -> Branch {
        Branch(4 * u8::from(q2 < 0.0) + 2 * u8::from(q4 < 0.0) + u8::from(q6 < 0.0))
    }

    /// The branch a configuration is on.
    pub fn of(q: &JointVector) -> Branch {
        Branch::from_signs(q[1], q[3], q[5])
    }

    /// This branch with the sign of DH joint `joint` (1, 3 or 5: q2, q4 or q6) turned; any
    /// other joint leaves it as it is.
    pub fn across(self, joint: usize) -> Branch {
        match joint {
            1 => Branch(self.0 ^ 4),
            3 => Branch(self.0 ^ 2),
            5 => Branch(self.0 ^ 1),
            _ => self,
        }
    }

    /// The integer 0..7.
    pub fn index(self) -> u8 {
        self.0
    }

    /// `[sign q2, sign q4, sign q6]` as ±1.
    pub fn signs(self) -> [Real; 3] {
        let s = |bit: u8| if self.0 & bit != 0 { -1.0 } else { 1.0 };
        [s(4), s(2), s(1)]
    }
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// Which singular cases a solution is at (each within [`SINGULAR_TOL`]).
///
/// A solution at a singularity is still exact (its FK is the target); what is lost is the split
/// between the two joints that then turn about one axis. Convention: the first pivot of the pair
/// (q1, q3 for the shoulder; q5, q7 for the wrist) is taken from the rounding residue of the
/// target (0 at an exact singularity) and the second takes the rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Singularity {
    /// `|sin q2|` small: joint 1 and joint 3 axes aligned.
    pub shoulder: bool,
    /// `|sin q4|` small: the arm stretched or folded flat (elbow circle of radius ≈ 0).
    pub elbow: bool,
    /// `|sin q6|` small: joint 5 and joint 7 axes aligned.
    pub wrist: bool,
    /// The pose is at the reference direction's own singularity (see
    /// [`ReferenceDirection`](crate::robot::ReferenceDirection)).
    pub reference: bool,
}

impl Singularity {
    /// Any flag set.
    pub fn any(&self) -> bool {
        self.shoulder || self.elbow || self.wrist || self.reference
    }
}

/// One IK solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joint angles, radians in (−π, π].
    pub q: JointVector,
    /// The branch (signs of q2, q4, q6 as requested; a singular zero may carry either sign).
    pub branch: Branch,
    /// Singular cases this solution is at.
    pub singular: Singularity,
}

/// The atan2 arguments of a ZYZ decomposition `M = Rz(a) Ry(b) Rz(c)` with `sin b ≥ 0`:
/// `a = atan2(y[0], x[0])`, `b = atan2(y[1], x[1])`, `c = atan2(y[2], x[2])`, and `sin b`.
///
/// `c` comes from the residual `Ry(b)ᵀ Rz(a)ᵀ M`, not from `M_31, M_32`, so `Rz(a)Ry(b)Rz(c)`
/// reproduces `M` to rounding even when `sin b` is tiny and `a` is ill-determined. None of the
/// three needs another's angle, so callers batch the atan2s of several decompositions.
#[derive(Debug, Clone, Copy)]
struct ZyzArgs {
    y: [Real; 3],
    x: [Real; 3],
    sin_b: Real,
}

#[inline(always)]
fn zyz_args(m: &Mat3) -> ZyzArgs {
    let (m13, m23, m33) = (m[(0, 2)], m[(1, 2)], m[(2, 2)]);
    let sb = (m13 * m13 + m23 * m23).sqrt();
    // (cos a, sin a) = (m13, m23)/sb, but only the direction of the residual's (n11, n21)
    // matters to its atan2, so both are kept scaled by k = sb > 0: no division on the serial
    // path (the divider and square root bound the IK). Very small sb takes the division, so
    // the products stay far from subnormal; at sb = 0 the first pivot is 0 by convention
    // (atan2(0, 1)).
    let (ya, xa, ca, sa, k) = if sb > 1e-100 {
        (m23, m13, m13, m23, sb)
    } else if sb == 0.0 {
        (0.0, 1.0, 1.0, 0.0, 1.0)
    } else {
        let inv = 1.0 / sb;
        (m23, m13, m13 * inv, m23 * inv, 1.0)
    };
    // (sin b, cos b) = (sb, m33): the third column of a rotation is a unit vector to rounding,
    // so normalising the pair would change nothing that the round-trip tests can see.
    let n11 = m33 * (ca * m[(0, 0)] + sa * m[(1, 0)]) - (sb * k) * m[(2, 0)];
    let n21 = ca * m[(1, 0)] - sa * m[(0, 0)];
    ZyzArgs {
        y: [ya, sb, n21],
        x: [xa, m33, n11],
        sin_b: sb,
    }
}

/// ZYZ decomposition of `m`; returns `(a, b, c, sin b)` (see [`ZyzArgs`]).
#[cfg(test)]
fn zyz(m: &Mat3) -> (Real, Real, Real, Real) {
    let z = zyz_args(m);
    let r = atan2_4([z.y[0], z.y[1], z.y[2], 0.0], [z.x[0], z.x[1], z.x[2], 1.0]);
    (r[0], r[1], r[2], z.sin_b)
}

/// `Rz(q4)` from its cosine and sine.
#[inline]
fn rot_z_cs(c: Real, s: Real) -> Mat3 {
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// A pose prepared for IK: the elbow circle and the flange rotation, computed once and reused
/// for any number of elbow angles (the resolver's inner loop).
#[derive(Debug, Clone, Copy)]
pub struct IkTarget {
    /// The elbow circle of the pose.
    pub circle: ElbowCircle,
    r07: Mat3,
    /// `R_07 · C_wᵀ` and `Rz(|q4|) · R_elbow`: the α-independent factors of the wrist matrix.
    r07_wrist: Mat3,
    rz4_elbow: Mat3,
    /// `|q4|`.
    q4_abs: Real,
    /// `|sin q4|`, for the elbow singularity flag.
    s4_abs: Real,
}

impl IkTarget {
    /// Prepares `base_from_flange` for IK.
    ///
    /// # Errors
    /// [`Unreachable`] when the wrist is out of the arm's reach.
    #[inline(always)]
    pub fn new(model: &ArmModel, base_from_flange: &Pose) -> Result<IkTarget, Unreachable> {
        let circle = elbow_circle(model, base_from_flange)?;
        let s = model.alpha_signs();
        // cos q4 = −σ3σ4 u·v (see the module docs).
        // |sin q4| = ‖u × v‖ = L R /(d_se d_ew); atan2 keeps precision near the stretched and
        // folded arm, where acos would not.
        let c4 = -s[2] * s[3] * circle.cos_elbow;
        let s4 = circle.length * circle.radius / (model.d_se() * model.d_ew());
        let r07 = *base_from_flange.rotation.to_rotation_matrix().matrix();
        Ok(IkTarget {
            circle,
            r07,
            r07_wrist: r07 * model.c_wrist().transpose(),
            rz4_elbow: rot_z_cs(c4, s4) * model.r_elbow(),
            q4_abs: atan2_2([s4, s4], [c4, c4])[0],
            s4_abs: s4,
        })
    }

    /// `|q4|`, radians: the same for every elbow angle.
    pub fn q4_abs(&self) -> Real {
        self.q4_abs
    }

    /// The flange rotation `R_07` of the target, base frame.
    pub fn flange_rotation(&self) -> &Mat3 {
        &self.r07
    }

    /// The shoulder rotation `R_03(α)` for elbow sign `s4` (±1, the sign of q4).
    ///
    /// `R_03(α) = Rot(z_E, α) · R_03(0)`: the S–E–W plane turns rigidly about `z_E`, which is
    /// what makes every joint a tangent- or cosine-type function of α (Shimizu et al. 2008).
    #[inline]
    pub fn shoulder_rotation(&self, model: &ArmModel, alpha: Real, s4: Real) -> Mat3 {
        let s = model.alpha_signs();
        let c = &self.circle;
        let dir = c.direction(alpha);
        let elbow = c.center + dir * c.radius;
        // A reciprocal that depends on the model only, so it is off the serial path.
        let u = (elbow - c.shoulder) * (1.0 / model.d_se());
        let nu = c.z.cross(&dir) * (s[2] * s[3] * s4);
        let ey = u * s[2];
        Mat3::from_columns(&[ey.cross(&nu), ey, nu])
    }

    /// The shoulder and wrist ZYZ arguments at `alpha` for the positive elbow sign.
    ///
    /// The negative sign needs no second decomposition: `R_03` only turns by `Ry(π)` (columns
    /// 0 and 2 negated, as [`Self::shoulder_rotation`] shows), and with the twists all ±π/2 that
    /// makes the shoulder matrix `M_s·Rz(π)` and the wrist matrix `Rz(π)·M_w` exactly. So `q1`,
    /// `q2`, `q6` are shared, `q3` (and `q5`) take the atan2 of negated arguments, and `q7` is
    /// shared (see [`Self::angles`]).
    #[inline(always)]
    fn decompose(&self, model: &ArmModel, alpha: Real) -> (ZyzArgs, ZyzArgs) {
        let r03 = self.shoulder_rotation(model, alpha, 1.0);
        let shoulder = zyz_args(&(r03 * model.c_shoulder().transpose()));
        let r04 = r03 * self.rz4_elbow;
        let wrist = zyz_args(&(r04.transpose() * self.r07_wrist));
        (shoulder, wrist)
    }

    /// Builds the solution on `branch` from the ZYZ angles of its elbow sign.
    #[inline(always)]
    fn assemble(
        &self,
        model: &ArmModel,
        branch: Branch,
        shoulder: [Real; 3],
        wrist: [Real; 3],
        sin_b: [Real; 2],
    ) -> IkSolution {
        let [g2, g4, g6] = branch.signs();
        let s = model.alpha_signs();
        let [a1, b1, c1] = shoulder;
        let [a2, b2, c2] = wrist;
        // zyz gives b ≥ 0, i.e. q2 = −σ1 b has sign −σ1; flip when the branch wants the other.
        // Labelling by the intended sign keeps all eight slots distinct even when a hinge is
        // exactly 0.
        let (q1, q2, q3) = if -s[0] * g2 > 0.0 {
            (a1, -s[0] * b1, c1)
        } else {
            (a1 + PI, s[0] * b1, c1 + PI)
        };
        let (q5, q6, q7) = if -s[4] * g6 > 0.0 {
            (a2, -s[4] * b2, c2)
        } else {
            (a2 + PI, s[4] * b2, c2 + PI)
        };
        let q = JointVector::from([
            wrap_angle(q1),
            wrap_angle(q2),
            wrap_angle(-s[0] * s[1] * q3),
            g4 * self.q4_abs,
            wrap_angle(q5),
            wrap_angle(q6),
            wrap_angle(-s[4] * s[5] * q7),
        ]);
        IkSolution {
            q,
            branch,
            singular: Singularity {
                shoulder: sin_b[0] < SINGULAR_TOL,
                elbow: self.s4_abs < SINGULAR_TOL,
                wrist: sin_b[1] < SINGULAR_TOL,
                reference: self.circle.reference_singular,
            },
        }
    }

    /// All eight solutions at elbow angle `alpha` (radians), indexed by [`Branch::index`].
    #[inline]
    pub fn solve(&self, model: &ArmModel, alpha: Real) -> [IkSolution; 8] {
        let (sh, wr) = self.decompose(model, alpha);
        let wx = wrist_negative_lane(&wr);
        // Eight atan2s in one call: shoulder (a, b, c₊, c₋), wrist (a₊, b, c₊, x₋).
        let r = atan2_8(
            [
                sh.y[0], sh.y[1], sh.y[2], -sh.y[2], wr.y[0], wr.y[1], wr.y[2], wx.0,
            ],
            [
                sh.x[0], sh.x[1], sh.x[2], -sh.x[2], wr.x[0], wr.x[1], wr.x[2], wx.1,
            ],
        );
        let (s, w) = ([r[0], r[1], r[2], r[3]], [r[4], r[5], r[6], r[7]]);
        let wrist_neg = if wr.y[1] != 0.0 {
            [w[3], w[1], w[2]]
        } else {
            [w[0], w[1], w[3]]
        };
        let sin_b = [sh.sin_b, wr.sin_b];
        let pos = ([s[0], s[1], s[2]], [w[0], w[1], w[2]]);
        let neg = ([s[0], s[1], s[3]], wrist_neg);
        let mut out = [IkSolution {
            q: JointVector::zeros(),
            branch: Branch(0),
            singular: Singularity::default(),
        }; 8];
        for (slot, b) in out.iter_mut().zip(Branch::ALL) {
            let (sh, wr) = if b.index() & 2 == 0 { pos } else { neg };
            *slot = self.assemble(model, b, sh, wr, sin_b);
        }
        out
    }

    /// The solution on one branch at elbow angle `alpha` (radians).
    #[inline]
    pub fn solve_branch(&self, model: &ArmModel, alpha: Real, branch: Branch) -> IkSolution {
        self.solve_branch_inline(model, alpha, branch)
    }

    /// [`Self::solve_branch`], always inlined: [`solve_ik_branch`] builds the target and solves
    /// it once, and as one body the two overlap; a call between them cost ~10% of it.
    #[inline(always)]
    fn solve_branch_inline(&self, model: &ArmModel, alpha: Real, branch: Branch) -> IkSolution {
        let (sh, wr) = self.decompose(model, alpha);
        let negative = branch.index() & 2 != 0;
        // The same atan2 arguments as `solve` uses for this elbow sign, so both agree exactly.
        let (cy, cx) = if negative {
            (-sh.y[2], -sh.x[2])
        } else {
            (sh.y[2], sh.x[2])
        };
        let wx = wrist_negative_lane(&wr);
        let (mut wa, mut wc) = ((wr.y[0], wr.x[0]), (wr.y[2], wr.x[2]));
        if negative {
            if wr.y[1] != 0.0 {
                wa = wx;
            } else {
                wc = wx;
            }
        }
        let r = atan2_4([sh.y[0], sh.y[1], cy, wa.0], [sh.x[0], sh.x[1], cx, wa.1]);
        let w = atan2_2([wr.y[1], wc.0], [wr.x[1], wc.1]);
        self.assemble(
            model,
            branch,
            [r[0], r[1], r[2]],
            [r[3], w[0], w[1]],
            [sh.sin_b, wr.sin_b],
        )
    }
}

/// The one wrist atan2 argument pair that differs for the negative elbow sign (rows 0 and 1 of
/// the wrist matrix negated): the first pivot's, or at an exact wrist singularity (where that
/// pivot is 0 by convention) the residual's.
#[inline(always)]
fn wrist_negative_lane(w: &ZyzArgs) -> (Real, Real) {
    if w.y[1] != 0.0 {
        (-w.y[0], -w.x[0])
    } else {
        (-w.y[2], -w.x[2])
    }
}

/// All eight IK solutions of `base_from_flange` at elbow angle `alpha` (radians), indexed by
/// [`Branch::index`].
///
/// # Errors
/// [`Unreachable`] when the wrist is out of reach.
///
/// # Examples
/// ```
/// use elbowroom::kinematics::{elbow_angle, forward_kinematics, solve_ik};
/// use elbowroom::{math::JointVector, robot::preset};
/// let arm = preset("iiwa14").unwrap();
/// let q = JointVector::from([0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.0]);
/// let pose = forward_kinematics(&arm, &q);
/// let sols = solve_ik(&arm, &pose, elbow_angle(&arm, &q)).unwrap();
/// for s in &sols {
///     let back = forward_kinematics(&arm, &s.q);
///     assert!((back.translation.vector - pose.translation.vector).norm() < 1e-9);
/// }
/// ```
pub fn solve_ik(
    model: &ArmModel,
    base_from_flange: &Pose,
    alpha: Real,
) -> Result<[IkSolution; 8], Unreachable> {
    Ok(IkTarget::new(model, base_from_flange)?.solve(model, alpha))
}

/// The IK solution of `base_from_flange` at `alpha` on one branch.
///
/// # Errors
/// [`Unreachable`] when the wrist is out of reach.
pub fn solve_ik_branch(
    model: &ArmModel,
    base_from_flange: &Pose,
    alpha: Real,
    branch: Branch,
) -> Result<IkSolution, Unreachable> {
    Ok(IkTarget::new(model, base_from_flange)?.solve_branch_inline(model, alpha, branch))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{elbow_angle, forward_kinematics};
    use crate::math::{angle_diff, rot_y, rot_z};
    use crate::robot::{PRESET_NAMES, preset};

    #[test]
    fn zyz_reproduces_its_input_even_near_the_singularity() {
        for &b in &[0.0, 1e-14, 1e-9, 1e-5, 0.3, 1.2, PI - 1e-9, PI] {
            for k in 0..50 {
                let a = k as Real * 0.31 - 3.0;
                let c = k as Real * -0.17 + 2.0;
                let m = rot_z(a) * rot_y(b) * rot_z(c);
                let (a2, b2, c2, _) = zyz(&m);
                let back = rot_z(a2) * rot_y(b2) * rot_z(c2);
                assert!((back - m).abs().max() < 1e-14, "b = {b}");
            }
        }
    }

    /// The negative elbow sign reuses the positive sign's decomposition (see
    /// `IkTarget::decompose`); check that against decomposing its own matrices.
    #[test]
    fn negative_elbow_sign_matches_its_own_decomposition() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for k in 0..300 {
                let q = JointVector::from_fn(|i, _| ((k * 17 + i * 3) as Real * 0.613).sin() * 3.1);
                let pose = forward_kinematics(&m, &q);
                let alpha = elbow_angle(&m, &q);
                let t = IkTarget::new(&m, &pose).unwrap();
                let r03 = t.shoulder_rotation(&m, alpha, -1.0);
                let (c4, s4) = (t.q4_abs.cos(), -t.q4_abs.sin());
                let r04 = r03 * rot_z_cs(c4, s4) * m.r_elbow();
                let (a1, b1, c1, sb1) = zyz(&(r03 * m.c_shoulder().transpose()));
                let (a2, b2, c2, sb2) = zyz(&(r04.transpose() * t.r07_wrist));
                let sols = t.solve(&m, alpha);
                for b in Branch::ALL.into_iter().filter(|b| b.index() & 2 != 0) {
                    let want = t.assemble(&m, b, [a1, b1, c1], [a2, b2, c2], [sb1, sb2]);
                    for got in [sols[b.index() as usize], t.solve_branch(&m, alpha, b)] {
                        let err = (0..7)
                            .map(|j| angle_diff(got.q[j], want.q[j]).abs())
                            .fold(0.0, Real::max);
                        assert!(err < 1e-9, "{name} {k} branch {b}: {err}");
                        assert_eq!(got.singular, want.singular);
                    }
                }
            }
        }
    }

    #[test]
    fn every_branch_round_trips_and_own_branch_recovers_q() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for k in 0..500 {
                let q = JointVector::from_fn(|i, _| ((k * 13 + i * 5) as Real * 0.917).sin() * 3.1);
                let pose = forward_kinematics(&m, &q);
                let alpha = elbow_angle(&m, &q);
                let sols = solve_ik(&m, &pose, alpha).unwrap();
                for (i, s) in sols.iter().enumerate() {
                    let back = forward_kinematics(&m, &s.q);
                    assert!((back.to_homogeneous() - pose.to_homogeneous()).abs().max() < 1e-9);
                    assert!(angle_diff(elbow_angle(&m, &s.q), alpha).abs() < 1e-9);
                    assert_eq!(s.branch.index() as usize, i);
                    let one = solve_ik_branch(&m, &pose, alpha, s.branch).unwrap();
                    assert!((one.q - s.q).abs().max() < 1e-12, "{name} {k} branch {i}");
                }
                let own = sols[Branch::of(&q).index() as usize];
                let err = (0..7)
                    .map(|j| angle_diff(own.q[j], q[j]).abs())
                    .fold(0.0, Real::max);
                assert!(err < 1e-9, "{name} {k}: {err}");
            }
        }
    }
}
