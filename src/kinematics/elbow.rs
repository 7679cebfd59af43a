//! The elbow circle of a pose and the elbow angle of a configuration (paper §III.C, eqs. 3–8,
//! with the paper's slips corrected; checked by FK round trips).
//!
//! With S the shoulder, W the wrist and `L = ‖W − S‖`: `z_E = (W − S)/L`,
//! `cos β = (L² + d_se² − d_ew²)/(2 L d_se)`, centre `O = S + d_se cos β z_E` (the paper drops the
//! `S`), radius `R = d_se sin β` (the paper writes `d`), and `E(α) = O + R(cos α x_E + sin α y_E)`
//! with `(x_E, y_E)` from the arm's [`ReferenceDirection`].

use crate::kinematics::SINGULAR_TOL;
use crate::kinematics::forward::arm_points;
use crate::math::{JointVector, Pose, Real, Vec3, sin_cos1};
use crate::robot::{ArmModel, ReferenceDirection};

/// Why no elbow circle exists for a pose: a typed outcome, not a failure of the library.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Unreachable {
    /// The wrist is further from the shoulder than the arm is long.
    #[error("wrist {distance:.6} m from the shoulder, beyond the arm's reach {max:.6} m")]
    TooFar {
        /// ‖W − S‖, metres.
        distance: Real,
        /// d_se + d_ew, metres.
        max: Real,
    },
    /// The wrist is closer to the shoulder than the folded arm allows.
    #[error("wrist {distance:.6} m from the shoulder, inside the folded arm's reach {min:.6} m")]
    TooClose {
        /// ‖W − S‖, metres.
        distance: Real,
        /// |d_se − d_ew|, metres.
        min: Real,
    },
    /// `d_se = d_ew` and the wrist sits on the shoulder: the elbow may be anywhere on a sphere,
    /// and no circle (hence no α_E) is defined.
    #[error("wrist at the shoulder centre: the elbow angle is undefined")]
    WristAtShoulder,
}

/// How far outside `[|d_se − d_ew|, d_se + d_ew]` a wrist may be and still count as on the
/// boundary (metres); rounding in a pose read from text is far below this.
pub const REACH_TOL: Real = 1e-9;

/// The circle the elbow can move on for a fixed wrist, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElbowCircle {
    /// Shoulder centre S, metres.
    pub shoulder: Vec3,
    /// Wrist centre W, metres.
    pub wrist: Vec3,
    /// ‖W − S‖, metres.
    pub length: Real,
    /// Centre O, metres.
    pub center: Vec3,
    /// Radius R, metres (0 when the arm is stretched or folded flat).
    pub radius: Real,
    /// Unit `x_E` (α_E = 0 direction).
    pub x: Vec3,
    /// Unit `y_E = z_E × x_E` (α_E = π/2 direction).
    pub y: Vec3,
    /// Unit `z_E = (W − S)/L`.
    pub z: Vec3,
    /// `cos q4` magnitude-carrying term `(L² − d_se² − d_ew²)/(2 d_se d_ew)` (= cos of the angle
    /// between upper arm and forearm directions), clamped to [−1, 1].
    pub cos_elbow: Real,
    /// The reference direction is at (or within [`SINGULAR_TOL`] of) its singularity, where
    /// `x_E` turns quickly with the wrist; the frame is still finite and orthonormal.
    pub reference_singular: bool,
}

impl ElbowCircle {
    /// The elbow at angle `alpha` (radians), base frame.
    #[inline]
    pub fn point(&self, alpha: Real) -> Vec3 {
        let (s, c) = sin_cos1(alpha);
        self.center + (self.x * c + self.y * s) * self.radius
    }

    /// The unit direction from the centre towards the elbow at `alpha`.
    #[inline]
    pub fn direction(&self, alpha: Real) -> Vec3 {
        let (s, c) = sin_cos1(alpha);
        self.x * c + self.y * s
    }

    /// The angle of a point on (or near) the circle, projected onto its plane: the continuity
    /// angle of a previous elbow point after the circle moved. `None` when the point lies on the
    /// axis (no angle is defined there).
    pub fn angle_of(&self, p: &Vec3) -> Option<Real> {
        let v = p - self.shoulder;
        let (x, y) = (v.dot(&self.x), v.dot(&self.y));
        if x.hypot(y) < 1e-12 {
            None
        } else {
            Some(y.atan2(x))
        }
    }
}

/// `(x_E, y_E, singular)` for a unit `z_E`, per the arm's reference direction.
///
/// Always orthonormal and finite. At the exact singularity the convention is: conventional —
/// `x_E` is base x projected off `z_E`; stereographic — `x_E = e_r` projected off `z_E`.
#[inline]
pub fn reference_frame(reference: &ReferenceDirection, z: &Vec3) -> (Vec3, Vec3, bool) {
    let (raw, singular, fallback) = match reference {
        ReferenceDirection::Conventional => {
            // z_0 × z for z_0 = (0, 0, 1).
            let n = Vec3::new(-z.y, z.x, 0.0);
            (n, n.norm_squared() < SINGULAR_TOL * SINGULAR_TOL, Vec3::x())
        }
        ReferenceDirection::Stereographic { e_t, e_r } => {
            // (k_r × z) with k_r = (z − e_t) × e_r, expanded: e_r(1 − e_t·z) − (z − e_t)(e_r·z).
            let h = e_r * (1.0 - e_t.dot(z)) - (z - e_t) * e_r.dot(z);
            let singular = (z - e_t).norm_squared() < SINGULAR_TOL * SINGULAR_TOL;
            (h, singular, *e_r)
        }
    };
    // Gram–Schmidt keeps the frame orthonormal to rounding even where `raw` is tiny.
    let mut x = raw - z * raw.dot(z);
    let mut nx = x.norm();
    if nx < 1e-100 {
        x = fallback - z * fallback.dot(z);
        nx = x.norm();
        if nx < 1e-100 {
            // z is along the fallback itself; any perpendicular will do.
            let other = if z.x.abs() < 0.9 {
                Vec3::x()
            } else {
                Vec3::y()
            };
            x = other - z * other.dot(z);
            nx = x.norm();
        }
    }
    let x = x * (1.0 / nx);
    let y = z.cross(&x);
    (x, y, singular)
}

/// Area of a triangle with sides `a, b, c` (Kahan, "Miscalculating area and angles of a
/// needle-like triangle"); 0 for a degenerate or rounding-infeasible triangle.
fn triangle_area(a: Real, b: Real, c: Real) -> Real {
    // Descending order by min/max selection (branch-free; the sides are never NaN or −0).
    let (hi, lo) = (a.max(b), a.min(b));
    let (a, b, c) = (hi.max(c), lo.max(hi.min(c)), lo.min(c));
    let p = (a + (b + c)) * (c - (a - b)) * (c + (a - b)) * (a + (b - c));
    0.25 * p.max(0.0).sqrt()
}

/// The elbow circle for a wrist centre `wrist` (base frame, metres).
///
/// # Errors
/// [`Unreachable`] when `‖W − S‖` is outside `[|d_se − d_ew|, d_se + d_ew]` (beyond
/// [`REACH_TOL`]), or zero.
#[inline]
pub fn elbow_circle_at_wrist(model: &ArmModel, wrist: &Vec3) -> Result<ElbowCircle, Unreachable> {
    let shoulder = model.shoulder();
    let (d_se, d_ew) = (model.d_se(), model.d_ew());
    let sw = wrist - shoulder;
    let length = sw.norm();
    let (min, max) = ((d_se - d_ew).abs(), d_se + d_ew);
    if length > max + REACH_TOL {
        return Err(Unreachable::TooFar {
            distance: length,
            max,
        });
    }
    if length < min - REACH_TOL {
        return Err(Unreachable::TooClose {
            distance: length,
            min,
        });
    }
    if length < 1e-12 {
        return Err(Unreachable::WristAtShoulder);
    }
    // One division for the three uses of 1/L (the divider is the IK's bottleneck).
    let inv_length = 1.0 / length;
    let z = sw * inv_length;
    // Centre offset d_se cos β from the law of cosines; the radius from Kahan's stable Heron
    // formula (R = 2·area/L), which keeps full precision when the arm is nearly stretched or
    // folded, where √(1 − cos²β) would lose half the digits.
    let offset =
        ((length * length + d_se * d_se - d_ew * d_ew) * (0.5 * inv_length)).clamp(-d_se, d_se);
    let radius = 2.0 * triangle_area(length, d_se, d_ew) * inv_length;
    let cos_elbow =
        ((length * length - d_se * d_se - d_ew * d_ew) / (2.0 * d_se * d_ew)).clamp(-1.0, 1.0);
    let (x, y, reference_singular) = reference_frame(model.reference(), &z);
    Ok(ElbowCircle {
        shoulder,
        wrist: *wrist,
        length,
        center: shoulder + z * offset,
        radius,
        x,
        y,
        z,
        cos_elbow,
        reference_singular,
    })
}

/// The elbow circle of a flange pose `base_from_flange`: the wrist is `p − d_wf · z_7`.
///
/// # Errors
/// [`Unreachable`] as [`elbow_circle_at_wrist`].
#[inline]
pub fn elbow_circle(model: &ArmModel, base_from_flange: &Pose) -> Result<ElbowCircle, Unreachable> {
    let z7 = base_from_flange.rotation * Vec3::z();
    let wrist = base_from_flange.translation.vector - z7 * model.d_wf();
    elbow_circle_at_wrist(model, &wrist)
}

/// The elbow angle `α_E` of a configuration, radians in (−π, π].
///
/// `atan2((E − S)·y_E, (E − S)·x_E)`: `O − S` is along `z_E`, so `E − S` and `E − O` give the
/// same angle. Returns 0 when the elbow is on the S–W axis (stretched or folded flat).
pub fn elbow_angle(model: &ArmModel, q: &JointVector) -> Real {
    let p = arm_points(model, q);
    let sw = p.wrist - p.shoulder;
    let n = sw.norm();
    if n < 1e-12 {
        return 0.0;
    }
    let (x, y, _) = reference_frame(model.reference(), &(sw / n));
    let v = p.elbow - p.shoulder;
    let (a, b) = (v.dot(&x), v.dot(&y));
    if a.hypot(b) < 1e-15 { 0.0 } else { b.atan2(a) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::forward::{arm_points, forward_kinematics};
    use crate::math::{PI, angle_diff};
    use crate::robot::{PRESET_NAMES, preset};

    #[test]
    fn elbow_of_a_configuration_lies_on_its_circle_at_its_angle() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for k in 0..300 {
                let q = JointVector::from_fn(|i, _| ((k * 11 + i * 3) as Real * 0.731).sin() * PI);
                let t = forward_kinematics(&m, &q);
                let c = elbow_circle(&m, &t).unwrap();
                let p = arm_points(&m, &q);
                assert!((c.wrist - p.wrist).norm() < 1e-13);
                let alpha = elbow_angle(&m, &q);
                // Near the stretched or folded arm E is ill-conditioned in W: dR/dL ~ 1/R, so
                // rounding of 1e-16 m in W moves E by ~1e-16/R; with the wrist near the shoulder
                // z_E itself is ill-conditioned, ~1e-16/L.
                let tol = 1e-12 + 1e-15 / c.radius + 1e-15 / c.length;
                let err = (c.point(alpha) - p.elbow).norm();
                assert!(err < tol, "{name} {k}: {err} (R = {})", c.radius);
                let ang = c.angle_of(&p.elbow).unwrap();
                assert!(angle_diff(ang, alpha).abs() < tol, "{name} {k}");
            }
        }
    }

    #[test]
    fn reference_frames_are_orthonormal_everywhere_including_singularities() {
        let refs = [
            ReferenceDirection::Conventional,
            ReferenceDirection::into_mount(),
        ];
        let mut zs = vec![Vec3::z(), -Vec3::z(), Vec3::x(), -Vec3::x()];
        for k in 0..500 {
            let t = k as Real * 0.37;
            zs.push(Vec3::new(
                t.sin() * (1.3 * t).cos(),
                t.sin() * (1.3 * t).sin(),
                t.cos(),
            ));
        }
        // Just off the singular directions.
        for e in [1e-7, 1e-10, 1e-14] {
            zs.push(Vec3::new(e, 0.0, 1.0).normalize());
            zs.push(Vec3::new(0.0, e, -1.0).normalize());
        }
        for r in &refs {
            for z in &zs {
                let (x, y, _) = reference_frame(r, z);
                assert!((x.norm() - 1.0).abs() < 1e-14);
                assert!(x.dot(z).abs() < 1e-14);
                assert!((y - z.cross(&x)).norm() < 1e-15);
            }
        }
        let (_, _, s) = reference_frame(&refs[0], &Vec3::z());
        assert!(s);
        let (_, _, s) = reference_frame(&refs[1], &-Vec3::z());
        assert!(s);
        let (_, _, s) = reference_frame(&refs[1], &Vec3::z());
        assert!(!s, "stereographic is singular only at e_t");
    }

    #[test]
    fn unreachable_is_typed() {
        let m = preset("paper").unwrap();
        let far = Vec3::new(0.0, 0.0, m.d_bs() + m.d_se() + m.d_ew() + 1e-6);
        assert!(matches!(
            elbow_circle_at_wrist(&m, &far),
            Err(Unreachable::TooFar { .. })
        ));
        let edge = Vec3::new(0.0, 0.0, m.d_bs() + m.d_se() + m.d_ew());
        assert_eq!(elbow_circle_at_wrist(&m, &edge).unwrap().radius, 0.0);
        let near = Vec3::new(0.01, 0.0, m.d_bs());
        assert!(matches!(
            elbow_circle_at_wrist(&m, &near),
            Err(Unreachable::TooClose { .. })
        ));
        let iiwa = preset("iiwa7").unwrap();
        assert_eq!(
            elbow_circle_at_wrist(&iiwa, &iiwa.shoulder()),
            Err(Unreachable::WristAtShoulder)
        );
    }
}
