//! The augmented Jacobian `[J_ee; J_α]` of the paper's eq. 19.
//!
//! Rows 0–2: linear velocity of the tool point, rows 3–5: angular velocity, both in the base
//! frame (m/s and rad/s per rad/s of joint rate). Row 6: the gradient of the elbow angle `α_E`
//! over `q`. With `p = E − S` (the `z_E` part of `E − O` does not change the angle),
//! `x = p·x_E`, `y = p·y_E`: `dα = (x dy − y dx)/(x² + y²)`, where `dp = dE` and `x_E, y_E`
//! move with `z_E = (W − S)/‖W − S‖` through the reference direction's derivative.

use crate::kinematics::forward::chain;
use crate::math::{JointVector, Mat3, Real, Vec3};
use crate::robot::{ArmModel, ReferenceDirection};
use nalgebra::SMatrix;

/// 7×7 matrix type of the augmented Jacobian.
pub type Jacobian7 = SMatrix<Real, 7, 7>;

/// `d(x_E)/d(z_E)` as a 3×3 matrix for the unnormalised raw direction and its normalisation.
fn reference_derivative(reference: &ReferenceDirection, z: &Vec3) -> (Vec3, Mat3) {
    // raw(z) and d raw / dz.
    let (raw, d_raw) = match reference {
        ReferenceDirection::Conventional => {
            let raw = Vec3::new(-z.y, z.x, 0.0);
            // z_0 × dz.
            let d = Mat3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            (raw, d)
        }
        ReferenceDirection::Stereographic { e_t, e_r } => {
            let raw = e_r * (1.0 - e_t.dot(z)) - (z - e_t) * e_r.dot(z);
            // d raw = −e_r (e_t·dz) − dz (e_r·z) − (z − e_t)(e_r·dz).
            let d = -(e_r * e_t.transpose())
                - Mat3::identity() * e_r.dot(z)
                - (z - e_t) * e_r.transpose();
            (raw, d)
        }
    };
    // x = P raw / ‖P raw‖ with P = I − z zᵀ; differentiate P too: d(P raw) = P d raw − (dz zᵀ +
    // z dzᵀ) raw.
    let pz = Mat3::identity() - z * z.transpose();
    let w = pz * raw;
    let nw = w.norm();
    let x = w / nw;
    let dw = pz * d_raw - Mat3::identity() * z.dot(&raw) - z * raw.transpose();
    let dx = (Mat3::identity() - x * x.transpose()) * dw / nw;
    (x, dx)
}

/// The augmented Jacobian `[J_ee; J_α]` at `q`, for the tool point (the flange when there is no
/// tool), base frame.
///
/// Row 6 is singular (undefined) when the arm is stretched or folded flat (elbow on the S–W
/// axis) and at the reference direction's singularity; it is then returned as zeros.
pub fn augmented_jacobian(model: &ArmModel, q: &JointVector) -> Jacobian7 {
    let c = chain(model, q);
    let p = c.points;
    let tool = p.flange + c.rot[7] * model.flange_from_tool().translation.vector;
    let origins = [
        Vec3::zeros(),
        p.shoulder,
        p.shoulder,
        p.elbow,
        p.elbow,
        p.wrist,
        p.wrist,
    ];
    let mut j = Jacobian7::zeros();
    let mut d_elbow = [Vec3::zeros(); 7];
    let mut d_wrist = [Vec3::zeros(); 7];
    for i in 0..7 {
        let axis: Vec3 = c.rot[i].column(2).into_owned();
        let lin = axis.cross(&(tool - origins[i]));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&axis);
        if i < 3 {
            d_elbow[i] = axis.cross(&(p.elbow - origins[i]));
        }
        if i < 4 {
            d_wrist[i] = axis.cross(&(p.wrist - origins[i]));
        }
    }
    let sw = p.wrist - p.shoulder;
    let len = sw.norm();
    if len < 1e-12 {
        return j;
    }
    let z = sw / len;
    let (x_e, dx_dz) = reference_derivative(model.reference(), &z);
    let y_e = z.cross(&x_e);
    let v = p.elbow - p.shoulder;
    let (x, y) = (v.dot(&x_e), v.dot(&y_e));
    let r2 = x * x + y * y;
    let (_, _, singular) = crate::kinematics::reference_frame(model.reference(), &z);
    if r2 < 1e-20 || singular {
        return j;
    }
    let pz = Mat3::identity() - z * z.transpose();
    for i in 0..7 {
        let dz = pz * d_wrist[i] / len;
        let dxe = dx_dz * dz;
        let dye = dz.cross(&x_e) + z.cross(&dxe);
        let dx = d_elbow[i].dot(&x_e) + v.dot(&dxe);
        let dy = d_elbow[i].dot(&y_e) + v.dot(&dye);
        j[(6, i)] = (x * dy - y * dx) / r2;
    }
    j
}

/// The 2-norm condition number `σ_max/σ_min` of a Jacobian (∞ when singular). Mixed units
/// (m and rad) make the value depend on the length scale; compare it within one arm.
pub fn condition_number(j: &Jacobian7) -> Real {
    let sv = j.singular_values();
    let max = sv.max();
    let min = sv.min();
    if min <= 0.0 {
        Real::INFINITY
    } else {
        max / min
    }
}

/// Yoshikawa's manipulability `√det(J_ee J_eeᵀ)` of the 6×7 end-effector part.
pub fn manipulability(j: &Jacobian7) -> Real {
    let jee = j.fixed_view::<6, 7>(0, 0);
    (jee * jee.transpose()).determinant().max(0.0).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{base_from_tool, elbow_angle};
    use crate::math::angle_diff;
    use crate::robot::{PRESET_NAMES, preset};

    #[test]
    fn matches_central_differences() {
        let h = 1e-6;
        // The α_E row is zero (undefined) only at singular configurations; most of the pool
        // must really be compared, or the test would pass vacuously.
        let mut compared = 0;
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for k in 0..100 {
                let q = JointVector::from_fn(|i, _| ((k * 17 + i * 7) as Real * 0.53).sin() * 2.9);
                let j = augmented_jacobian(&m, &q);
                if j.row(6).norm() == 0.0 {
                    continue;
                }
                compared += 1;
                for i in 0..7 {
                    let mut qp = q;
                    let mut qm = q;
                    qp[i] += h;
                    qm[i] -= h;
                    let tp = base_from_tool(&m, &qp);
                    let tm = base_from_tool(&m, &qm);
                    let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                    let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                    let da = angle_diff(elbow_angle(&m, &qp), elbow_angle(&m, &qm)) / (2.0 * h);
                    for r in 0..3 {
                        assert!((j[(r, i)] - dp[r]).abs() < 1e-6, "{name} {k} lin {r},{i}");
                        assert!(
                            (j[(3 + r, i)] - dr[r]).abs() < 1e-6,
                            "{name} {k} ang {r},{i}"
                        );
                    }
                    // α_E's gradient grows like 1/R near the stretched arm; compare relatively.
                    let tol = 1e-6 * (1.0 + da.abs());
                    assert!(
                        (j[(6, i)] - da).abs() < tol,
                        "{name} {k} alpha {i}: {} vs {da}",
                        j[(6, i)]
                    );
                }
                assert!(condition_number(&j) >= 1.0);
            }
        }
        assert!(
            compared >= 290,
            "only {compared} of 300 configurations compared"
        );
    }
}
