//! A first-order differential-IK step: damped least squares on the flange Jacobian inside
//! the joints' speed box and position limits.
//!
//! This is the classic tracker's step, knowing no IK branch and no elbow angle: the joints go
//! wherever the weighted least-squares step takes them. The recovery bench runs it as the
//! reference the online resolver is compared with on the same targets within the same limits,
//! and the resolver offers it as one tracking candidate while the target moves, made exact on
//! its branch (`ResolverSettings::descent_rotation_weight`).

use crate::kinematics::{augmented_jacobian, forward_kinematics};
use crate::math::{JointVector, Pose, Real};
use crate::robot::ArmModel;
use nalgebra::{SMatrix, SVector};

/// Damping of the least squares (metres): keeps the step bounded at a singular configuration.
const DAMPING: Real = 1e-3;

/// The joint step (DH radians) that minimises `‖J dq − e‖² + λ²‖dq‖²`, with `J` the flange
/// Jacobian (base frame; angular rows scaled by `rho`, metres per radian), `e` the remaining
/// error from `FK(q)` to `target` (position, metres; rotation vector, radians, scaled by `rho`;
/// base frame), `λ = 10⁻³`, over the box in which every joint stays inside `fraction` of its
/// speed limit over `dt` and inside its position limits. The step is first order: the
/// configuration `q + dq` reaches the target only approximately, and callers measure where it
/// is.
pub fn joint_step(
    model: &ArmModel,
    q: &JointVector,
    target: &Pose,
    dt: Real,
    rho: Real,
    fraction: Real,
) -> JointVector {
    let now = forward_kinematics(model, q);
    let ep = target.translation.vector - now.translation.vector;
    let er = (target.rotation * now.rotation.inverse()).scaled_axis();
    let j = augmented_jacobian(model, q);
    // The Jacobian is the tool point's; the target is the flange's: v_f = v_t + ω × (f − t).
    let off = now.rotation * (-model.flange_from_tool().translation.vector);
    let mut jw = SMatrix::<Real, 6, 7>::zeros();
    for c in 0..7 {
        let w = j.fixed_view::<3, 1>(3, c).into_owned();
        let v = j.fixed_view::<3, 1>(0, c).into_owned() + w.cross(&off);
        for r in 0..3 {
            jw[(r, c)] = v[r];
            jw[(r + 3, c)] = w[r] * rho;
        }
    }
    let e = SVector::<Real, 6>::new(ep.x, ep.y, ep.z, er.x * rho, er.y * rho, er.z * rho);
    let h = jw.transpose() * jw + SMatrix::<Real, 7, 7>::identity() * (DAMPING * DAMPING);
    let g = jw.transpose() * e;
    let (lo, hi) = step_box(model, q, dt, fraction);
    box_qp(&h, &g, &lo, &hi)
}

/// The joint steps (DH radians) that keep every joint within `fraction` of its speed limit
/// over `dt` and inside its position limits (which are the user's: the joint map's sign turns
/// them around), each side containing 0.
fn step_box(model: &ArmModel, q: &JointVector, dt: Real, fraction: Real) -> ([Real; 7], [Real; 7]) {
    let map = &model.spec().joint_map;
    let user = map.from_dh(q);
    let v = model.velocity_limits();
    let (lower, upper) = (model.lower(), model.upper());
    let mut lo = [0.0; 7];
    let mut hi = [0.0; 7];
    for i in 0..7 {
        let s = v[i] * dt * fraction;
        let (l, u) = if map.sign[i] > 0.0 {
            (lower[i] - user[i], upper[i] - user[i])
        } else {
            (user[i] - upper[i], user[i] - lower[i])
        };
        lo[i] = (-s).max(l).min(0.0);
        hi[i] = s.min(u).max(0.0);
    }
    (lo, hi)
}

/// `argmin ½ xᵀH x − gᵀx` over the box `lo ≤ x ≤ hi` (`H` symmetric positive definite,
/// `lo ≤ 0 ≤ hi`), by a primal active-set method: from `x = 0`, minimise over the free
/// variables with the bound ones fixed, stop at the first bound in the way and fix it, and
/// release a bound variable whose multiplier has the wrong sign. Each iterate stays in the box
/// and the objective never grows, so the iteration ends at the exact minimiser (capped at 64
/// rounds, which 7 variables never need).
pub fn box_qp(
    h: &SMatrix<Real, 7, 7>,
    g: &SVector<Real, 7>,
    lo: &[Real; 7],
    hi: &[Real; 7],
) -> SVector<Real, 7> {
    // 0 free, −1 at the lower bound, +1 at the upper one.
    let mut at = [0i8; 7];
    let mut x = SVector::<Real, 7>::zeros();
    for _ in 0..64 {
        let mut hr = *h;
        let mut rhs = *g;
        for i in (0..7).filter(|&i| at[i] != 0) {
            for k in 0..7 {
                if at[k] == 0 {
                    rhs[k] -= h[(k, i)] * x[i];
                }
                hr[(i, k)] = 0.0;
                hr[(k, i)] = 0.0;
            }
            hr[(i, i)] = 1.0;
            rhs[i] = x[i];
        }
        let Some(chol) = hr.cholesky() else {
            return x;
        };
        let y = chol.solve(&rhs);
        let mut t = 1.0;
        let mut block = None;
        for i in (0..7).filter(|&i| at[i] == 0) {
            let d = y[i] - x[i];
            let ti = if d > 0.0 {
                (hi[i] - x[i]) / d
            } else if d < 0.0 {
                (lo[i] - x[i]) / d
            } else {
                continue;
            };
            if ti < t {
                t = ti;
                block = Some((i, if d > 0.0 { 1 } else { -1 }));
            }
        }
        x += (y - x) * t;
        if let Some((i, side)) = block {
            x[i] = if side > 0 { hi[i] } else { lo[i] };
            at[i] = side;
            continue;
        }
        // At the minimiser over the free variables: a bound variable whose gradient points
        // into the box would lower the objective if released.
        let grad = h * x - g;
        let release = (0..7)
            .filter(|&i| at[i] != 0)
            .map(|i| (i, grad[i] * Real::from(at[i])))
            .filter(|&(_, m)| m > 1e-14 * (1.0 + g.amax()))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match release {
            Some((i, _)) => at[i] = 0,
            None => break,
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::preset;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    /// The box QP's answer satisfies the KKT conditions (inside the box; each free variable's
    /// gradient zero, each bound one's pointing out of the box) and no random box point is
    /// lower, on random positive definite problems, many with active bounds.
    #[test]
    fn the_box_qp_finds_the_minimiser() {
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..500 {
            let a = SMatrix::<Real, 7, 7>::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let h = a.transpose() * a + SMatrix::<Real, 7, 7>::identity() * 1e-3;
            let g = SVector::<Real, 7>::from_fn(|_, _| rng.random_range(-2.0..2.0));
            let lo: [Real; 7] = std::array::from_fn(|_| -rng.random_range(0.0..0.5));
            let hi: [Real; 7] = std::array::from_fn(|_| rng.random_range(0.0..0.5));
            let x = box_qp(&h, &g, &lo, &hi);
            let f = |x: &SVector<Real, 7>| 0.5 * x.dot(&(h * x)) - g.dot(x);
            let grad = h * x - g;
            let scale = 1e-9 * (1.0 + g.amax() + h.amax());
            for i in 0..7 {
                assert!(x[i] >= lo[i] && x[i] <= hi[i], "outside the box");
                if x[i] > lo[i] && x[i] < hi[i] {
                    assert!(grad[i].abs() < scale, "free gradient {}", grad[i]);
                } else if x[i] == lo[i] && x[i] < hi[i] {
                    assert!(grad[i] > -scale, "lower bound could be left: {}", grad[i]);
                } else if x[i] == hi[i] && x[i] > lo[i] {
                    assert!(grad[i] < scale, "upper bound could be left: {}", grad[i]);
                }
            }
            for _ in 0..50 {
                let y = SVector::<Real, 7>::from_fn(|i, _| rng.random_range(lo[i]..=hi[i]));
                assert!(f(&y) >= f(&x) - 1e-12, "a box point is lower");
            }
        }
    }

    /// Unconstrained (a tiny error, far from every limit), the step is the damped Newton step:
    /// the flange then lands on the target to second order; with a large error, every joint
    /// stays inside its speed box and its position limits.
    #[test]
    fn the_step_reaches_a_near_target_and_keeps_its_box() {
        let arm = preset("iiwa14").unwrap();
        let mut rng = StdRng::seed_from_u64(11);
        let v = arm.velocity_limits();
        for _ in 0..200 {
            let q = JointVector::from_fn(|j, _| {
                rng.random_range(arm.lower()[j] * 0.7..arm.upper()[j] * 0.7)
            });
            if [1, 3, 5].iter().any(|&j| q[j].abs() < 0.3) {
                continue;
            }
            let now = forward_kinematics(&arm, &q);
            let dq = JointVector::from_fn(|_, _| rng.random_range(-1e-4..1e-4));
            let near = forward_kinematics(&arm, &(q + dq));
            let step = joint_step(&arm, &q, &near, 1.0, 0.1, 1.0);
            let (p, r) =
                crate::redundancy::pose_error(&forward_kinematics(&arm, &(q + step)), &near);
            let (p0, r0) = crate::redundancy::pose_error(&now, &near);
            assert!(
                p < 1e-2 * p0 + 1e-9 && r < 1e-2 * r0 + 1e-9,
                "{p} {r} vs {p0} {r0}"
            );

            let far = forward_kinematics(
                &arm,
                &(q + JointVector::from_fn(|_, _| rng.random_range(-0.5..0.5))),
            );
            let dt = 1e-3;
            let step = joint_step(&arm, &q, &far, dt, 0.1, 0.9);
            let next = q + step;
            assert!(arm.within_limits(&next));
            for j in 0..7 {
                assert!(step[j].abs() <= 0.9 * v[j] * dt * (1.0 + 1e-12));
            }
            // A descent direction: the least-squares error shrinks.
            let (p1, r1) = crate::redundancy::pose_error(&forward_kinematics(&arm, &next), &far);
            let (p0, r0) = crate::redundancy::pose_error(&now, &far);
            assert!(
                p1.hypot(0.1 * r1) < p0.hypot(0.1 * r0),
                "the step did not approach the target"
            );
        }
    }
}
