//! The shared vocabulary: scalar, vector, pose and joint types, angle wrapping, tolerances.
//!
//! Everything is SI: metres, radians, seconds. Poses are rigid transforms named `a_from_b`, so
//! `world_from_tool = world_from_base * base_from_flange * flange_from_tool` reads right.

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, SVector, Translation3, UnitQuaternion};
use wide::{f64x2, f64x4, f64x8};

/// The scalar type of every computation.
pub type Real = f64;
/// A point or direction in 3-space, metres for points.
pub type Vec3 = nalgebra::Vector3<Real>;
/// A 3×3 matrix (rotations are kept as plain matrices on the hot path).
pub type Mat3 = Matrix3<Real>;
/// A rigid transform `a_from_b` (rotation + translation in metres).
pub type Pose = Isometry3<Real>;
/// Seven joint values, radians (or rad/s for rates).
pub type JointVector = SVector<Real, 7>;

/// π.
pub const PI: Real = std::f64::consts::PI;

/// How far a rotation matrix read from text may be off orthonormal before it is rejected.
pub const ROTATION_TOL: Real = 1e-6;

/// Wraps an angle into (−π, π].
///
/// # Examples
/// ```
/// use elbowroom::math::{wrap_angle, PI};
/// assert_eq!(wrap_angle(-PI), PI);
/// assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
/// assert!((wrap_angle(0.5 + 4.0 * PI) - 0.5).abs() < 1e-12);
/// ```
#[inline]
pub fn wrap_angle(x: Real) -> Real {
    if x > -PI && x <= PI {
        return x;
    }
    // One turn off (IK's `a + π` flips): `x ∓ 2π` is exact there (Sterbenz), and so is the
    // remainder below, so this is the same value without the `fmod` call.
    if x > PI && x <= 2.0 * PI {
        return x - 2.0 * PI;
    }
    if x > -2.0 * PI && x <= -PI {
        return x + 2.0 * PI;
    }
    let y = x.rem_euclid(2.0 * PI); // [0, 2π)
    if y > PI { y - 2.0 * PI } else { y }
}

/// The signed difference `a − b` wrapped into (−π, π].
#[inline]
pub fn angle_diff(a: Real, b: Real) -> Real {
    wrap_angle(a - b)
}

/// Largest `|x|` that [`sin_cos8`] hands to the vector kernel; beyond it std's exact reduction
/// is used. The kernel's three-part Cody–Waite reduction is exact to ~1e-31·|x| absolute (see
/// the sweep test), far below rounding of the results, for any joint angle a controller sends.
const WIDE_SIN_COS_MAX: Real = 65536.0;

/// `(sin, cos)` of eight angles at once (`wide`'s SIMD kernel, Agner Fog's VCL algorithm):
/// within 2 ulp of std, plus under 1e-26 absolute near the zeros (tested below).
///
/// Eight lanes in one body rather than two four-lane calls: the four SSE2 halves interleave.
#[inline]
pub(crate) fn sin_cos8(x: [Real; 8]) -> ([Real; 8], [Real; 8]) {
    let (s, c) = f64x8::from(x).sin_cos();
    // NaN passes and gets the kernel's NaN, like std; ±∞ and huge angles are redone by std.
    if x.iter().fold(0.0, |m: Real, v| m.max(v.abs())) > WIDE_SIN_COS_MAX {
        return sin_cos8_std(x);
    }
    (s.to_array(), c.to_array())
}

/// `(sin x, cos x)` through the same kernel as [`sin_cos8`], one lane: inlined, where std's is a
/// libm call (~6% of one-branch IK). Same accuracy; beyond [`WIDE_SIN_COS_MAX`] it is std's.
#[inline]
pub(crate) fn sin_cos1(x: Real) -> (Real, Real) {
    if x.abs() > WIDE_SIN_COS_MAX {
        return x.sin_cos();
    }
    let (s, c) = f64x2::splat(x).sin_cos();
    (s.to_array()[0], c.to_array()[0])
}

#[cold]
#[inline(never)]
fn sin_cos8_std(x: [Real; 8]) -> ([Real; 8], [Real; 8]) {
    let sc = x.map(Real::sin_cos);
    (sc.map(|p| p.0), sc.map(|p| p.1))
}

/// `atan2(y, x)` lane-wise (`wide`'s SIMD kernel): within 2 ulp of std over the whole range,
/// with std's results for signed zeros, infinities and NaN (tested below).
#[inline]
pub(crate) fn atan2_8(y: [Real; 8], x: [Real; 8]) -> [Real; 8] {
    f64x8::from(y).atan2(f64x8::from(x)).to_array()
}

/// [`atan2_8`] on four lanes.
#[inline]
pub(crate) fn atan2_4(y: [Real; 4], x: [Real; 4]) -> [Real; 4] {
    f64x4::from(y).atan2(f64x4::from(x)).to_array()
}

/// [`atan2_8`] on two lanes.
#[inline]
pub(crate) fn atan2_2(y: [Real; 2], x: [Real; 2]) -> [Real; 2] {
    f64x2::from(y).atan2(f64x2::from(x)).to_array()
}

/// Rotation about z by `q` radians, as a matrix.
#[inline]
pub fn rot_z(q: Real) -> Mat3 {
    let (s, c) = q.sin_cos();
    Mat3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation about y by `q` radians, as a matrix.
#[inline]
pub fn rot_y(q: Real) -> Mat3 {
    let (s, c) = q.sin_cos();
    Mat3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about x by `q` radians, as a matrix.
#[inline]
pub fn rot_x(q: Real) -> Mat3 {
    let (s, c) = q.sin_cos();
    Mat3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Builds a pose from a rotation matrix that is already orthonormal (no check) and a translation.
#[inline]
pub fn pose_from_parts(rotation: &Mat3, translation: &Vec3) -> Pose {
    let r = Rotation3::from_matrix_unchecked(*rotation);
    Isometry3::from_parts(
        Translation3::from(*translation),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The 4×4 homogeneous matrix of a pose.
#[inline]
pub fn pose_to_matrix(pose: &Pose) -> Matrix4<Real> {
    pose.to_homogeneous()
}

/// Why a 4×4 matrix is not a rigid transform.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// A NaN or infinite entry.
    #[error("entry T{row}{col} is not finite")]
    NotFinite {
        /// 1-based row.
        row: usize,
        /// 1-based column.
        col: usize,
    },
    /// The bottom row is not (0, 0, 0, 1).
    #[error("the bottom row must be 0,0,0,1 (entry T4{col} = {value})")]
    BottomRow {
        /// 1-based column.
        col: usize,
        /// The value found.
        value: Real,
    },
    /// The rotation block is not orthonormal with determinant +1.
    #[error(
        "the rotation block is not a rotation: |RᵀR − I| = {orthogonality_error:.2e}, det = {det:.6} (tolerance {ROTATION_TOL:e})"
    )]
    NotRotation {
        /// max |RᵀR − I| entry.
        orthogonality_error: Real,
        /// det R.
        det: Real,
    },
}

/// Reads a homogeneous matrix as a rigid transform, checking it is one to [`ROTATION_TOL`].
///
/// The rotation is stored as a unit quaternion, so text with 7–9 printed digits still gives an
/// exact rigid transform.
///
/// # Errors
/// [`PoseError`] when an entry is not finite, the bottom row is not (0,0,0,1), or the rotation
/// block is off orthonormal by more than [`ROTATION_TOL`].
pub fn pose_from_matrix(m: &Matrix4<Real>) -> Result<Pose, PoseError> {
    for row in 0..4 {
        for col in 0..4 {
            if !m[(row, col)].is_finite() {
                return Err(PoseError::NotFinite {
                    row: row + 1,
                    col: col + 1,
                });
            }
        }
    }
    for col in 0..4 {
        let want = if col == 3 { 1.0 } else { 0.0 };
        let value = m[(3, col)];
        if (value - want).abs() > ROTATION_TOL {
            return Err(PoseError::BottomRow {
                col: col + 1,
                value,
            });
        }
    }
    let r: Mat3 = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality_error = (r.transpose() * r - Mat3::identity()).abs().max();
    let det = r.determinant();
    if orthogonality_error > ROTATION_TOL || (det - 1.0).abs() > ROTATION_TOL {
        return Err(PoseError::NotRotation {
            orthogonality_error,
            det,
        });
    }
    // Shepperd's quaternion extraction then normalisation: exact for a rotation, and within
    // the tolerance of the input for a slightly non-orthonormal one. nalgebra's extraction
    // does not normalise, and a quaternion off unit is not a rigid motion.
    let rotation = UnitQuaternion::new_normalize(
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)).into_inner(),
    );
    let translation = Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Ok(Isometry3::from_parts(
        Translation3::from(translation),
        rotation,
    ))
}

/// Pose from a translation (metres) and roll-pitch-yaw (radians, fixed axes x then y then z,
/// as URDF's `rpy`).
pub fn pose_from_xyz_rpy(xyz: [Real; 3], rpy: [Real; 3]) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::Rng;

    #[test]
    fn wrap_is_in_half_open_interval() {
        for k in -2000..2000 {
            let x = k as Real * 0.0137;
            let w = wrap_angle(x);
            assert!(w > -PI && w <= PI, "{x} -> {w}");
            let turns = (x - w) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-9);
        }
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        // The one-turn shortcut gives what the remainder gives, bit for bit.
        let slow = |x: Real| {
            let y = x.rem_euclid(2.0 * PI);
            if y > PI { y - 2.0 * PI } else { y }
        };
        for k in 0..=200_000 {
            let x = PI + PI * k as Real / 200_000.0;
            for x in [
                x,
                x.next_down(),
                x.next_up(),
                -x,
                -x.next_up(),
                -x.next_down(),
            ] {
                if x.abs() > PI || x == -PI {
                    assert_eq!(wrap_angle(x).to_bits(), slow(x).to_bits(), "{x:e}");
                }
            }
        }
    }

    #[test]
    fn pose_matrix_round_trip_and_rejects() {
        let p = pose_from_xyz_rpy([0.1, -0.2, 0.3], [0.4, -0.5, 0.6]);
        let m = pose_to_matrix(&p);
        let back = pose_from_matrix(&m).unwrap();
        let err = (back.to_homogeneous() - m).abs().max();
        assert!(err < 1e-14, "{err}");
        let mut bad = m;
        bad[(0, 0)] += 1e-3;
        assert!(matches!(
            pose_from_matrix(&bad),
            Err(PoseError::NotRotation { .. })
        ));
        let mut bad = m;
        bad[(3, 0)] = 1.0;
        assert!(matches!(
            pose_from_matrix(&bad),
            Err(PoseError::BottomRow { col: 1, .. })
        ));
        let mut bad = m;
        bad[(1, 2)] = Real::NAN;
        assert_eq!(
            pose_from_matrix(&bad),
            Err(PoseError::NotFinite { row: 2, col: 3 })
        );
        // Seven printed digits (what a CSV often carries) are accepted, and still give a unit
        // quaternion: a rigid motion within the input's own rounding.
        let rounded = m.map(|x| format!("{x:.7}").parse::<Real>().unwrap());
        let back = pose_from_matrix(&rounded).unwrap();
        let norm = back.rotation.quaternion().norm();
        assert!((norm - 1.0).abs() < 1e-15, "quaternion norm {norm}");
        assert!((back.to_homogeneous() - rounded).abs().max() < 1e-6);
        // A reflection is not a rotation.
        let mut refl = Matrix4::identity();
        refl[(0, 0)] = -1.0;
        assert!(pose_from_matrix(&refl).is_err());
    }

    /// `|got − want|` in units of `want`'s last place (the spacing at `|want|`).
    fn ulps(got: Real, want: Real) -> Real {
        if got == want || (got.is_nan() && want.is_nan()) {
            return 0.0;
        }
        (got - want).abs() / (want.abs().next_up() - want.abs())
    }

    /// The accuracy [`sin_cos8`] and [`sin_cos1`] document, checked against std: ≤ 2 ulp, or
    /// ≤ 1e-26 absolute where the result is near a zero; bitwise std beyond the kernel's range
    /// and for ±∞.
    #[test]
    fn sin_cos_kernels_are_within_2_ulp_of_std() {
        let check = |x4: [Real; 4]| {
            // Each input in two lanes of different halves, so every lane position is exercised.
            let x = [x4[0], x4[1], x4[2], x4[3], x4[3], x4[2], x4[1], x4[0]];
            let (s, c) = sin_cos8(x);
            for j in 0..8 {
                let (ws, wc) = x[j].sin_cos();
                let (s1, c1) = sin_cos1(x[j]);
                for (got, want) in [(s[j], ws), (c[j], wc), (s1, ws), (c1, wc)] {
                    let ok = ulps(got, want) <= 2.0 || (got - want).abs() <= 1e-26;
                    assert!(ok, "x = {:e}: {got:e} vs std {want:e}", x[j]);
                    if x[j].abs() > WIDE_SIN_COS_MAX || x[j].is_nan() {
                        assert!(got.to_bits() == want.to_bits() || want.is_nan() && got.is_nan());
                    }
                }
            }
        };
        let n = if cfg!(debug_assertions) {
            100_000
        } else {
            1_000_000
        };
        // Dense over a few turns, where joint angles live.
        for k in 0..n {
            let x = -4.0 * PI + 8.0 * PI * k as Real / n as Real;
            check([x, -x, x * 1e-3, x * 1e-9]);
        }
        // The doubles next to every multiple of π/2 up to the kernel's limit: the hardest
        // reductions.
        let half_pi = PI / 2.0;
        for k in 0..=(WIDE_SIN_COS_MAX / half_pi) as i64 {
            let b = k as Real * half_pi;
            check([b.next_down(), b, b.next_up(), -b.next_up()]);
        }
        // Random magnitudes up to far beyond the limit (those take the std fallback).
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15_u64);
        let mut uniform = || rng.next();
        for _ in 0..n {
            let x =
                [0; 4].map(|_| (uniform() - 0.5) * (2.0 as Real).powi((uniform() * 40.0) as i32));
            check(x);
        }
        let sub = Real::MIN_POSITIVE / 3.0;
        check([0.0, -0.0, sub, -sub]);
        check([5e-324, -5e-324, Real::MIN_POSITIVE, 1e-300]);
        check([Real::NAN, Real::INFINITY, Real::NEG_INFINITY, 1e6]);
        check([
            WIDE_SIN_COS_MAX,
            -WIDE_SIN_COS_MAX.next_up(),
            1e300,
            Real::MAX,
        ]);
    }

    /// The accuracy [`atan2_8`] documents: ≤ 2 ulp of std everywhere, and std's special values.
    #[test]
    fn atan2_is_within_2_ulp_of_std() {
        let check = |y: [Real; 4], x: [Real; 4]| {
            let r = atan2_4(y, x);
            let r2 = atan2_2([y[0], y[1]], [x[0], x[1]]);
            let r8 = atan2_8(
                [y[0], y[1], y[2], y[3], y[3], y[2], y[1], y[0]],
                [x[0], x[1], x[2], x[3], x[3], x[2], x[1], x[0]],
            );
            for j in 0..4 {
                // The two-, four- and eight-lane kernels are one algorithm, lane by lane.
                assert_eq!(r8[j].to_bits(), r[j].to_bits());
                assert_eq!(r8[7 - j].to_bits(), r[j].to_bits());
                let want = y[j].atan2(x[j]);
                assert!(
                    ulps(r[j], want) <= 2.0,
                    "atan2({:e}, {:e}) = {:e} vs std {want:e}",
                    y[j],
                    x[j],
                    r[j]
                );
                assert!(
                    want.is_nan() || r[j].is_sign_negative() == want.is_sign_negative(),
                    "{:e} {:e}",
                    y[j],
                    x[j]
                );
                if j < 2 {
                    assert_eq!(r2[j].to_bits(), r[j].to_bits());
                }
            }
        };
        let mut rng = Rng(0x2545_F491_4F6C_DD1D_u64);
        let mut uniform = || rng.next();
        let n = if cfg!(debug_assertions) {
            200_000
        } else {
            2_000_000
        };
        for k in 0..n {
            // Alternate comparable magnitudes (all four quadrants, every octant branch) with
            // wildly different ones.
            let spread = if k % 2 == 0 { 2 } else { 600 };
            let mut v = || {
                let e = (uniform() * spread as Real) as i32 - spread / 2;
                (uniform() - 0.5) * (2.0 as Real).powi(e)
            };
            check([v(), v(), v(), v()], [v(), v(), v(), v()]);
        }
        // Dense round the unit circle.
        for k in 0..n / 4 {
            let t = -PI + 2.0 * PI * k as Real / (n / 4) as Real;
            check(
                [t.sin(), -t.sin(), 1e-3 * t.sin(), t.sin()],
                [t.cos(), t.cos(), 1e-3 * t.cos(), -t.cos()],
            );
        }
        let special = [
            0.0,
            -0.0,
            5e-324,
            -5e-324,
            Real::MIN_POSITIVE,
            1.0,
            -1.0,
            1e300,
            -Real::MAX,
            Real::INFINITY,
            Real::NEG_INFINITY,
            Real::NAN,
        ];
        for &y in &special {
            for &x in &special {
                check([y, x, y, -y], [x, y, -x, x]);
            }
        }
    }

    #[test]
    fn elementary_rotations_match_nalgebra() {
        let q = 0.7;
        let rz = Rotation3::from_axis_angle(&Vec3::z_axis(), q);
        let ry = Rotation3::from_axis_angle(&Vec3::y_axis(), q);
        let rx = Rotation3::from_axis_angle(&Vec3::x_axis(), q);
        assert!((rot_z(q) - rz.matrix()).abs().max() < 1e-15);
        assert!((rot_y(q) - ry.matrix()).abs().max() < 1e-15);
        assert!((rot_x(q) - rx.matrix()).abs().max() < 1e-15);
    }
}
