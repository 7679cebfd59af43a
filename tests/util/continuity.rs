//! Continuity of consecutive configurations, measured from the shoulder, elbow and wrist points
//! of the tests' own forward kinematics ([`IndependentArm`]): no reference direction and no
//! kinematics, planner or resolver code of the library.
//!
//! **The continuous elbow coordinate.** Between two configurations with shoulder S, elbows
//! E₀, E₁ and wrists W₀, W₁, the elbow's step about the new shoulder–wrist axis
//! `z₁ = (W₁ − S)/‖W₁ − S‖` is the signed angle from the projection of `E₀ − S` to the projection
//! of `E₁ − S` onto the plane ⊥ z₁. It does not depend on what α_E = 0 means, so it stays small
//! where the reference direction flips (the wrist crossing the reference's singular set) and the
//! raw α_E jumps by up to π. An α-rate limit ω bounds it by ω·dt.
//!
//! **The elbow displacement the wrist motion allows.** Every elbow lies on the sphere of radius
//! d_se about S, on the cone of half-angle β about the S–W axis, where β is the shoulder angle of
//! the triangle (L = ‖W − S‖, d_se, d_ew): `cos β = (L² + d_se² − d_ew²)/(2 L d_se)`. Let P be
//! the point of the new circle in the meridian (the half-plane through z₁) that holds E₀. The
//! angle on the sphere from z₁ to E₀ is within ε = ∠(z₀, z₁) of β₀ (triangle inequality on the
//! sphere), and P is at β₁ from z₁ in the same meridian, so E₀ and P are at most ε + |β₁ − β₀|
//! apart on the sphere, and `‖E₀ − P‖ ≤ d_se (ε + |β₁ − β₀|)` (a chord is no longer than its
//! arc). From P to E₁ the elbow turns by the step above on a circle of radius
//! `R₁ = d_se sin β₁`, a chord of at most `R₁·|step|`. Hence
//!
//! ```text
//! ‖E₁ − E₀‖ ≤ d_se (ε + |β₁ − β₀|) + R₁ · ω · dt
//! ```
//!
//! where ε, β₀ and β₁ depend on the two wrist positions only. A planner that lets α_E stay put
//! while the reference flips under it moves the elbow across its circle (up to 2R₁, tenths of a
//! metre) and breaks this bound by orders of magnitude.

use elbowroom::math::{JointVector, Real, Vec3, angle_diff};
use elbowroom::robot::ArmModel;

use super::TOL;
use super::geometry::{IndependentArm, array};

/// S, E, W of DH angles `q` (world frame: every quantity here is invariant under the base pose).
fn sew(model: &ArmModel, q: &JointVector) -> [Vec3; 3] {
    let [s, e, w, _] = IndependentArm::new(model.spec()).points(&array(q));
    [s, e, w]
}

/// The elbow's signed rotation about the new shoulder–wrist axis from `q0` to `q1` (DH),
/// radians: the step of the continuous elbow coordinate (module docs).
pub(crate) fn elbow_rotation(model: &ArmModel, q0: &JointVector, q1: &JointVector) -> Real {
    let ([_, e0, _], [s, e1, w1]) = (sew(model, q0), sew(model, q1));
    let z = (w1 - s).normalize();
    let flat = |v: Vec3| v - z * z.dot(&v);
    let (a, b) = (flat(e0 - s), flat(e1 - s));
    z.dot(&a.cross(&b)).atan2(a.dot(&b))
}

/// The shoulder angle β (radians) between S→W and S→E for a wrist at `length` from the
/// shoulder, from the law of cosines.
fn cone_angle(model: &ArmModel, length: Real) -> Real {
    let (a, b) = (model.d_se(), model.d_ew());
    ((length * length + a * a - b * b) / (2.0 * length * a))
        .clamp(-1.0, 1.0)
        .acos()
}

/// `(‖E₁ − E₀‖, bound)` in metres for a step from `q0` to `q1` (DH) with the elbow allowed to
/// turn by at most `max_rotation` radians: the bound of the module docs, from the wrist
/// positions alone (and the arm's lengths).
pub(crate) fn elbow_displacement(
    model: &ArmModel,
    q0: &JointVector,
    q1: &JointVector,
    max_rotation: Real,
) -> (Real, Real) {
    let ([s, e0, w0], [_, e1, w1]) = (sew(model, q0), sew(model, q1));
    let (sw0, sw1) = (w0 - s, w1 - s);
    let tilt = sw0.cross(&sw1).norm().atan2(sw0.dot(&sw1));
    let (b0, b1) = (cone_angle(model, sw0.norm()), cone_angle(model, sw1.norm()));
    let d_se = model.d_se();
    let bound = d_se * (tilt + (b1 - b0).abs()) + d_se * b1.sin() * max_rotation;
    ((e1 - e0).norm(), bound)
}

/// Everything one step between consecutive `Ok` configurations (DH) must satisfy, checked
/// independently: the continuous α rate (`alpha_rate·dt`), the elbow displacement the wrist
/// motion allows, every joint's speed over `dt` against the robot's velocity limit (where it has
/// one), and, when `max_joint_step` is given, no joint step beyond it (the jump this guards
/// against swings q1 and q7 by ≈ π). `what` names the step in the messages.
pub(crate) fn step_failures(
    model: &ArmModel,
    q0: &JointVector,
    q1: &JointVector,
    dt: Real,
    alpha_rate: Real,
    max_joint_step: Option<Real>,
    what: &str,
) -> Vec<String> {
    let mut failures = Vec::new();
    let rate = alpha_rate * dt;
    let turn = elbow_rotation(model, q0, q1);
    if turn.abs() > rate + TOL {
        failures.push(format!(
            "{what}: elbow turns {turn:e} rad about the S–W axis, the α rate allows {rate:e}"
        ));
    }
    let (moved, allowed) = elbow_displacement(model, q0, q1, rate);
    if moved > allowed + TOL {
        failures.push(format!(
            "{what}: elbow moves {moved:e} m, the wrist motion allows {allowed:e} m"
        ));
    }
    let (u0, u1) = (model.joint_map().from_dh(q0), model.joint_map().from_dh(q1));
    for j in 0..7 {
        let step = angle_diff(u1[j], u0[j]).abs();
        let v = model.velocity_limits()[j];
        if v.is_finite() && step / dt > v * (1.0 + TOL) {
            failures.push(format!(
                "{what}: q{} moves {step:e} rad in {dt} s = {:e} rad/s > limit {v:e}",
                j + 1,
                step / dt
            ));
        }
        if let Some(max) = max_joint_step
            && step > max
        {
            failures.push(format!(
                "{what}: q{} steps by {step:e} rad (more than {max})",
                j + 1
            ));
        }
    }
    failures
}
