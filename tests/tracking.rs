//! The resolver's contract when the target runs ahead of what the limits allow: every reply
//! that moves the arm is exact (FK of the commanded configuration is the reported pose, by the
//! tests' own DH product), safe and within every limit over its dt; a tracking reply never
//! increases the distance to a target that stands still, and lies on the geodesic from the
//! current flange pose to the target unless it moved along a joint-space line (or, while the
//! target moves, took the first-order step, which never increases the tracking distance); a held target
//! is reached again; and each refusal is classified exactly, checked against dense scans with
//! the independent geometry.

use crate::resolver::random_world;
use crate::util::geometry::{IndependentArm, array};
use crate::util::{Rng, TOL, check_safe, random_q, test_arms, walls};
use elbowroom::kinematics::{Branch, IkTarget, elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{
    Binding, Command, Outcome, Resolver, ResolverSettings, Solution, TRACK_LENGTH, TrackingPath,
};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{Obstacle, ObstacleShape, World};
use nalgebra::{Matrix4, Rotation3, Translation3, UnitQuaternion};

/// The control period of the contract tests, seconds (a real robot's 1 kHz).
const DT: Real = 1e-3;

/// Position and rotation of a homogeneous matrix.
fn split(m: &Matrix4<Real>) -> (Vec3, Rotation3<Real>) {
    let p = Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    let r = Rotation3::from_matrix_unchecked(m.fixed_view::<3, 3>(0, 0).into_owned());
    (p, r)
}

/// The flange pose of DH angles `q` by the independent DH product.
fn independent_flange(model: &ArmModel, q: &JointVector) -> (Vec3, Rotation3<Real>) {
    split(&IndependentArm::new(model.spec()).flange_in_base(&array(q)))
}

/// The angle of a rotation matrix, radians: `atan2(sin θ, cos θ)` from its skew part and its
/// trace (accurate near 0, unlike `acos` of the trace).
fn angle(r: &Rotation3<Real>) -> Real {
    let m = r.matrix();
    let s = Vec3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    );
    let c = m.trace() - 1.0;
    s.norm().atan2(c)
}

/// The rotation vector (axis × angle) of a rotation matrix, accurate near the identity.
fn log(r: &Rotation3<Real>) -> Vec3 {
    let m = r.matrix();
    let s = Vec3::new(
        m[(2, 1)] - m[(1, 2)],
        m[(0, 2)] - m[(2, 0)],
        m[(1, 0)] - m[(0, 1)],
    );
    if m.trace() - 1.0 < 0.0 || s.norm() == 0.0 {
        return r.scaled_axis();
    }
    s * (angle(r) / s.norm())
}

/// Position (m) and orientation (rad) distance between two poses, written here.
fn distance(a: &(Vec3, Rotation3<Real>), b: &(Vec3, Rotation3<Real>)) -> (Real, Real) {
    ((a.0 - b.0).norm(), angle(&(a.1.inverse() * b.1)))
}

/// Everything a reply that follows a configuration `prev` (DH) must satisfy, checked with the
/// independent geometry: a moving reply is exact at the pose it reports, safe, within the
/// position limits, every joint within `v·dt` of `prev`, the elbow within the α rate of the
/// continuity angle, on `prev`'s branch; a tracking reply grows neither error, and its pose
/// lies on the geodesic from FK(prev) to the target (at fraction 0 when the elbow alone
/// turned) unless it says it moved along a joint-space line; a held reply carries `prev`.
fn check_reply(
    model: &ArmModel,
    world: &World,
    settings: &ResolverSettings,
    prev: &JointVector,
    target: &Pose,
    dt: Real,
    sol: &Solution,
) -> Result<(), String> {
    let name = sol.outcome.name();
    if !matches!(sol.outcome, Outcome::Ok | Outcome::Tracking) {
        if sol.q != Some(*prev) {
            return Err(format!("{name} does not hold the last configuration"));
        }
        if sol.binding.is_none() {
            return Err(format!("{name} names no binding constraint"));
        }
        if sol.diagnostics.joint_margins.iter().any(|m| m.is_nan()) {
            return Err(format!("{name} with a configuration but NaN joint margins"));
        }
        return Ok(());
    }
    let q = sol.q.ok_or("a moving reply without q")?;
    let reached = sol.reached.ok_or("a moving reply without its pose")?;
    if sol.outcome == Outcome::Ok {
        let (dp, dr) = distance(
            &split(&reached.to_homogeneous()),
            &split(&target.to_homogeneous()),
        );
        if dp > TOL || dr > TOL {
            return Err(format!("ok but reached is {dp} m, {dr} rad off the target"));
        }
    }
    // Exact, safe, within the position limits (FK(q) = reached to 1e-9, by the test's FK).
    check_safe(model, world, settings.safety_distance, &reached, &q)
        .map_err(|e| format!("{name}: {e}"))?;
    let v = model.velocity_limits();
    for j in 0..7 {
        let dq = angle_diff(q[j], prev[j]).abs();
        if dq > v[j] * dt {
            return Err(format!(
                "{name}: joint {} |Δq| = {dq} > {}",
                j + 1,
                v[j] * dt
            ));
        }
    }
    if let Some(ac) = sol.diagnostics.continuity_angle {
        // The α the resolver solved at (α_E of q itself is ill-conditioned where the elbow
        // circle shrinks, at the edge of reach).
        let d = angle_diff(sol.alpha.ok_or("no α")?, ac).abs();
        if d > settings.alpha_rate * dt + TOL {
            return Err(format!("{name}: |α − α_c| = {d}"));
        }
    }
    // Same branch: the signs of q2, q4, q6 kept, except that a singular zero (the stretched
    // arm at the edge of reach, say) may carry either sign, and q2 or q6 may turn its sign
    // where it was within one period of its speed limit from 0 (the shoulder's or the wrist's
    // singular set crossed; continuous by the speed check above).
    for j in [1, 3, 5] {
        let crossing = j != 3 && prev[j].abs() <= v[j] * dt;
        if q[j].signum() != prev[j].signum() && q[j].abs().min(prev[j].abs()) > 1e-6 && !crossing {
            return Err(format!("{name}: the branch flipped (joint {})", j + 1));
        }
    }
    if sol.branch != Some(Branch::of(&q)) && [1, 3, 5].iter().all(|&j| q[j].abs() > 1e-6) {
        return Err(format!("{name}: reported branch {:?}", sol.branch));
    }
    if sol.diagnostics.joint_margins.iter().any(|m| m.is_nan()) {
        return Err(format!("{name}: NaN joint margins"));
    }
    // The reported errors, recomputed.
    let got = independent_flange(model, &q);
    let goal = split(&target.to_homogeneous());
    let (dp, dr) = distance(&got, &goal);
    if (dp - sol.position_error).abs() > TOL || (dr - sol.orientation_error).abs() > TOL {
        return Err(format!(
            "{name}: errors {} m, {} rad reported, {dp} m, {dr} rad measured",
            sol.position_error, sol.orientation_error
        ));
    }
    if sol.outcome == Outcome::Tracking {
        if sol.binding.is_none() {
            return Err("tracking names no binding constraint".into());
        }
        let from = independent_flange(model, prev);
        let (d0, r0) = distance(&from, &goal);
        if sol.diagnostics.tracking_path == Some(TrackingPath::FirstOrder) {
            // Off the geodesic by design, and only while the target moves: one error may grow,
            // the tracking distance may not.
            if dp + TRACK_LENGTH * dr > d0 + TRACK_LENGTH * r0 + TOL {
                return Err(format!(
                    "first-order tracking moved away: {d0} m, {r0} rad → {dp} m, {dr} rad"
                ));
            }
            return Ok(());
        }
        if dp > d0 + TOL || dr > r0 + TOL {
            return Err(format!(
                "tracking moved away: {d0} → {dp} m, {r0} → {dr} rad"
            ));
        }
        match sol.diagnostics.tracking_path {
            // Not on the geodesic by design; how far it moved is bounded by the speeds above,
            // and neither error grew.
            Some(TrackingPath::JointLine) => return Ok(()),
            Some(TrackingPath::ElbowOnly) if d0.max(r0) > 0.0 => {
                if (dp - d0).abs() > TOL || (dr - r0).abs() > TOL {
                    return Err(format!(
                        "elbow-only tracking changed the errors: {d0} → {dp} m, {r0} → {dr} rad"
                    ));
                }
            }
            Some(_) => {}
            None => return Err("tracking names no path".into()),
        }
        // On the geodesic: the position on the segment from FK(prev) to the target at some
        // s ∈ [0, 1) (0: the elbow alone moved), the rotation the same fraction of the
        // relative rotation.
        // The fraction from whichever error is larger (FK rounding is ~1e-12 in both).
        let s = if d0 >= r0 {
            (got.0 - from.0).dot(&(goal.0 - from.0)) / (d0 * d0)
        } else {
            angle(&(from.1.inverse() * got.1)) / r0
        };
        let on_segment = from.0 + (goal.0 - from.0) * s;
        let rel = from.1.inverse() * goal.1;
        let rot_s = from.1 * Rotation3::from_scaled_axis(log(&rel) * s);
        let off_p = (on_segment - got.0).norm();
        let off_r = angle(&(rot_s.inverse() * got.1));
        if !(s > -1e-9 && s < 1.0) || off_p > 1e-8 || off_r > 1e-8 {
            return Err(format!(
                "tracking pose not on the geodesic: s = {s}, {off_p} m, {off_r} rad off"
            ));
        }
    }
    Ok(())
}

/// A smooth random flange path around FK(q0): each position axis `A sin(ω t + φ) − A sin φ`
/// and a rotation vector likewise, scaled so the peak flange speed is about `speed` m/s.
struct FlangePath {
    start: Pose,
    amp: Vec3,
    phase: Vec3,
    rot_amp: Vec3,
    rot_phase: Vec3,
    w: Real,
}

impl FlangePath {
    fn random(start: Pose, speed: Real, rng: &mut Rng) -> FlangePath {
        let amp = Vec3::new(
            rng.range(0.03, 0.15),
            rng.range(0.03, 0.15),
            rng.range(0.03, 0.15),
        );
        FlangePath {
            start,
            w: speed / amp.norm(),
            amp,
            phase: Vec3::new(
                rng.range(0.0, 6.3),
                rng.range(0.0, 6.3),
                rng.range(0.0, 6.3),
            ),
            rot_amp: Vec3::new(
                rng.range(0.0, 0.3),
                rng.range(0.0, 0.3),
                rng.range(0.0, 0.3),
            ),
            rot_phase: Vec3::new(
                rng.range(0.0, 6.3),
                rng.range(0.0, 6.3),
                rng.range(0.0, 6.3),
            ),
        }
    }

    fn at(&self, t: Real) -> Pose {
        let wave = |a: &Vec3, ph: &Vec3| {
            Vec3::new(
                a.x * ((self.w * t + ph.x).sin() - ph.x.sin()),
                a.y * ((self.w * t + ph.y).sin() - ph.y.sin()),
                a.z * ((self.w * t + ph.z).sin() - ph.z.sin()),
            )
        };
        let p = self.start.translation.vector + wave(&self.amp, &self.phase);
        let r = UnitQuaternion::from_scaled_axis(wave(&self.rot_amp, &self.rot_phase))
            * self.start.rotation;
        Pose::from_parts(Translation3::from(p), r)
    }
}

/// Contract 1. Random smooth paths at 0.2–1 m/s peak flange speed on every test arm, in free
/// space and in random worlds (planes, every obstacle shape): every reply passes
/// [`check_reply`]. A single violation fails the test; tracking must actually occur.
#[test]
fn every_moving_reply_is_exact_safe_and_within_every_limit() {
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let mut rng = Rng::new(0x7AC_0001);
    let mut failures = Vec::new();
    let (mut tracking, mut ok, mut held, mut total) = (0, 0, 0, 0);
    let mut first_order = 0;
    let mut holds = std::collections::BTreeMap::new();
    for case in 0..16 {
        let model = &arms[case % arms.len()];
        let q0 = random_q(model, &mut rng, 0.3);
        let world = if case % 2 == 0 {
            World::new()
        } else {
            random_world(model, &q0, &mut rng)
        };
        let speed = rng.range(0.2, 1.0);
        let path = FlangePath::random(forward_kinematics(model, &q0), speed, &mut rng);
        let mut r = Resolver::new(model, settings.clone()).unwrap();
        r.seed(&q0, world.version());
        let mut prev = q0;
        for k in 1..=120 {
            let target = path.at(k as Real * DT);
            let sol = r.step(&world, &Command::new(target, DT)).unwrap();
            total += 1;
            match sol.outcome {
                Outcome::Ok => ok += 1,
                Outcome::Tracking => {
                    tracking += 1;
                    if sol.diagnostics.tracking_path == Some(TrackingPath::FirstOrder) {
                        first_order += 1;
                    }
                }
                _ => {
                    held += 1;
                    *holds
                        .entry(format!("{} {:?}", sol.outcome.name(), sol.binding))
                        .or_insert(0) += 1;
                }
            }
            if let Err(e) = check_reply(model, &world, &settings, &prev, &target, DT, &sol) {
                failures.push(format!("case {case} ({}) step {k}: {e}", model.name()));
                break;
            }
            prev = sol.q.expect("seeded sessions always have a configuration");
        }
    }
    eprintln!(
        "{total} steps: {ok} ok, {tracking} tracking ({first_order} first-order), {held} held: \
         {holds:?}"
    );
    assert!(failures.is_empty(), "{failures:#?}");
    assert!(tracking * 20 >= total && ok * 4 >= total, "not a real mix");
    assert!(
        first_order * 10 >= tracking,
        "the first-order step was hardly taken"
    );
}

/// Runs a session seeded at `q0` toward `target`, which stands still, for at most `steps`
/// periods, panicking with `name` on the first broken promise: every reply passes
/// [`check_reply`], moves the arm (tracking or `ok`, never held), is no first-order step, and
/// grows neither error (by the test's own FK); once `ok`, the next five replies stay `ok`.
/// Returns the step of the first `ok` reply, `None` if there was none.
fn run_to_standing_target(
    model: &ArmModel,
    world: &World,
    settings: &ResolverSettings,
    q0: &JointVector,
    target: &Pose,
    steps: usize,
    name: &str,
) -> Option<usize> {
    let mut r = Resolver::new(model, settings.clone()).unwrap();
    r.seed(q0, world.version());
    let goal = split(&target.to_homogeneous());
    let mut prev = *q0;
    let mut last = distance(&independent_flange(model, q0), &goal);
    let mut reached = None;
    for k in 1..=steps {
        let sol = r.step(world, &Command::new(*target, DT)).unwrap();
        check_reply(model, world, settings, &prev, target, DT, &sol)
            .unwrap_or_else(|e| panic!("{name} step {k}: {e}"));
        assert_ne!(
            sol.diagnostics.tracking_path,
            Some(TrackingPath::FirstOrder),
            "{name} step {k}: a first-order step toward a target that stands still"
        );
        assert!(
            matches!(sol.outcome, Outcome::Ok | Outcome::Tracking),
            "{name} step {k}: held by {:?} at s = {:?}, q0 = {:?}, target {target:?}",
            sol.binding,
            sol.diagnostics.binding_fraction,
            q0.as_slice(),
        );
        let q = sol.q.unwrap();
        let err = distance(&independent_flange(model, &q), &goal);
        assert!(
            err.0 <= last.0 + TOL && err.1 <= last.1 + TOL,
            "{name} step {k} ({}): error grew {last:?} → {err:?}",
            sol.outcome.name()
        );
        match reached {
            Some(at) => {
                assert_eq!(
                    sol.outcome,
                    Outcome::Ok,
                    "{name}: left ok at {k} after {at}"
                );
                if k > at + 5 {
                    break;
                }
            }
            None if sol.outcome == Outcome::Ok => reached = Some(k),
            None => {}
        }
        (prev, last) = (q, err);
    }
    reached
}

/// The least time (seconds) the joints need at full speed from `q0` to a configuration of
/// `target` inside the position limits on one of `branches` (720 elbow angles each).
fn least_time(model: &ArmModel, q0: &JointVector, target: &Pose, branches: &[Branch]) -> Real {
    let t = IkTarget::new(model, target).unwrap();
    let v = model.velocity_limits();
    branches
        .iter()
        .flat_map(|&b| (0..720).map(move |k| (b, -PI + 2.0 * PI * k as Real / 720.0)))
        .map(|(b, a)| t.solve_branch(model, a, b).q)
        .filter(|q| model.within_limits(q))
        .map(|q| {
            (0..7)
                .map(|j| angle_diff(q[j], q0[j]).abs() / v[j])
                .fold(0.0, Real::max)
        })
        .fold(Real::INFINITY, Real::min)
}

/// Contract 2. A target that jumps and then stands still (0.3 rad in every joint, or 3 cm at
/// the flange as a user measured) is reached exactly again in free space, every reply on
/// the way is checked, and no reply increases the position or the orientation error.
#[test]
fn a_standing_target_is_reached_without_ever_moving_away() {
    let mut rng = Rng::new(0x7AC_0002);
    let settings = ResolverSettings::default();
    let world = World::new();
    let (mut worst_steps, mut cases) = (0, 0);
    for case in 0..24 {
        let model = preset(["iiwa14", "iiwa7"][case % 2]).unwrap();
        let q0 = random_q(&model, &mut rng, 0.4);
        // Away from the singular configurations (q2, q4 or q6 near 0) at both ends, where the
        // geodesic can need unbounded joint rates (there a session may hold, naming the joint).
        let regular = |q: &JointVector| [1, 3, 5].iter().all(|&j| q[j].abs() >= 0.2);
        if !regular(&q0) {
            continue;
        }
        let target = if case % 4 < 2 {
            let mut q1 = q0;
            for j in 0..7 {
                q1[j] += rng.range(-0.3, 0.3);
            }
            if !regular(&q1) {
                continue;
            }
            forward_kinematics(&model, &q1)
        } else {
            let mut p = forward_kinematics(&model, &q0);
            p.translation.vector += rng.direction() * 0.03;
            p
        };
        // Reachable on the seed's branch: some elbow angle whose IK the independent check
        // accepts (within the position limits, FK = target).
        let reachable = IkTarget::new(&model, &target).is_ok_and(|t| {
            (0..720).any(|k| {
                let a = -PI + 2.0 * PI * k as Real / 720.0;
                let q = t.solve_branch(&model, a, Branch::of(&q0)).q;
                check_safe(&model, &world, settings.safety_distance, &target, &q).is_ok()
            })
        });
        if !reachable {
            continue;
        }
        cases += 1;
        let reached_at = run_to_standing_target(
            &model,
            &world,
            &settings,
            &q0,
            &target,
            3000,
            &format!("case {case}"),
        );
        let at = reached_at.unwrap_or_else(|| panic!("case {case}: never reached"));
        worst_steps = worst_steps.max(at);
    }
    eprintln!("{cases} targets, slowest catch-up: {worst_steps} steps of {DT} s");
    assert!(cases >= 12, "only {cases} reachable targets");
}

/// A session parked on the shoulder's singular set (q2 = −5·10⁻⁶ rad, where a recovery-bench
/// session on its way back into reach once stopped for good: re-solving its own pose at any
/// nearby elbow angle turned joint 1 past its speed limit, so every step held) still reaches
/// a target that stands still: the joints move off the set along the joint-space line, and
/// the step after crosses to whichever branch the motion continues on. Every reply is checked
/// and none moves away from the target.
#[test]
fn a_session_on_the_shoulder_singular_set_moves_off_it_and_reaches_the_target() {
    let model = preset("iiwa14").unwrap();
    let settings = ResolverSettings::default();
    let world = World::new();
    let q0 = JointVector::from_column_slice(&[
        -0.9855057263424989,
        -5.375573521408668e-6,
        1.383685598275968,
        -0.7198360810458397,
        0.13720165507258253,
        0.6969553526105988,
        -1.3447452159531017,
    ]);
    let target = Pose::from_parts(
        Translation3::new(0.3617707499533167, 0.16436650048397494, 1.125055646576634),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
            0.6943696200199022,
            -0.5071145022701377,
            0.42724560679472007,
            -0.27954767724904966,
        )),
    );
    let at = run_to_standing_target(&model, &world, &settings, &q0, &target, 2000, "session")
        .expect("never reached the target");
    // The least time at full joint speed to a configuration of the target inside the limits,
    // on the session's branch or across the shoulder's set (0.70 s and 0.45 s), with the
    // recovery bench's allowance of 50 ms.
    let least = least_time(
        &model,
        &q0,
        &target,
        &[Branch::of(&q0), Branch::of(&q0).across(1)],
    );
    eprintln!("exact after {at} steps of {DT} s; the least possible {least:.3} s");
    assert!(
        at as Real * DT <= least + 0.05,
        "exact only after {at} steps, {least} s possible"
    );
}

/// Sessions seeded on the shoulder's or the wrist's singular set (q2 or q6 = ±10⁻⁷ rad, the
/// elbow bent, random otherwise) are never stuck there: each reaches a target that stands
/// still (FK of joints up to 0.3 rad away, in free space) exactly, every reply checked and
/// none moving away. Not in the least time: near the set the geodesic is held back by joint 1
/// or 7 at its speed limit; the largest excess over the least time at full joint speed (on
/// either branch of that joint) is printed.
#[test]
fn sessions_seeded_on_a_singular_set_reach_a_standing_target() {
    let mut rng = Rng::new(0x7AC_0009);
    let settings = ResolverSettings::default();
    let world = World::new();
    let (mut cases, mut worst) = (0, 0.0 as Real);
    for case in 0..48 {
        let model = preset(["iiwa14", "iiwa7"][case % 2]).unwrap();
        let joint = [1, 5][(case / 2) % 2];
        let mut q0 = random_q(&model, &mut rng, 0.3);
        q0[joint] = if case % 8 < 4 { 1e-7 } else { -1e-7 };
        let mut q1 = q0;
        for j in 0..7 {
            q1[j] += rng.range(-0.3, 0.3);
        }
        // The elbow bent at both ends (the stretched arm is a singular set of its own), the
        // other two joints of the branch away from 0 at the target.
        let bent = |q: &JointVector| q[3].abs() >= 0.2;
        let other = 6 - joint;
        if !model.within_limits(&q0)
            || !model.within_limits(&q1)
            || !bent(&q0)
            || !bent(&q1)
            || q1[other].abs() < 0.2
        {
            continue;
        }
        let target = forward_kinematics(&model, &q1);
        let least = least_time(
            &model,
            &q0,
            &target,
            &[Branch::of(&q0), Branch::of(&q0).across(joint)],
        );
        cases += 1;
        let name = format!("case {case}");
        let at = run_to_standing_target(&model, &world, &settings, &q0, &target, 3000, &name)
            .unwrap_or_else(|| panic!("{name}: never exact, q0 = {:?}", q0.as_slice()))
            as Real
            * DT;
        worst = worst.max(at - least);
    }
    eprintln!("{cases} cases; the largest time over the least possible: {worst:.3} s");
    assert!(cases >= 16, "only {cases} cases");
}

/// The tracking search's bracket. After a geodesic tracking step the next one hunts its
/// bracket around the predicted end; either way the fraction commanded `s` (the geodesic
/// shrinks the position error by `1 − s`) and the refused fraction just beyond it
/// (`binding_fraction`) end within `2^−n` of each other, `n` the tracking iterations, and a run
/// of tracking steps toward a standing target needs few probes per step.
#[test]
fn the_hunted_bracket_is_as_tight_as_the_bisection() {
    let mut rng = Rng::new(0x7AC_0005);
    let settings = ResolverSettings::default();
    let rel = (0.5 as Real).powi(settings.tracking_iterations as i32);
    let world = World::new();
    let model = preset("iiwa14").unwrap();
    let (mut runs, mut hunted, mut probes) = (0, 0, 0);
    while runs < 8 {
        let q0 = random_q(&model, &mut rng, 0.5);
        if [1, 3, 5].iter().any(|&j| q0[j].abs() < 0.3) {
            continue;
        }
        let mut target = forward_kinematics(&model, &q0);
        target.translation.vector += rng.direction() * 0.03;
        let mut r = Resolver::new(&model, settings.clone()).unwrap();
        r.seed(&q0, world.version());
        let mut prev = q0;
        let mut previous_geodesic = false;
        for k in 0..400 {
            let sol = r.step(&world, &Command::new(target, DT)).unwrap();
            let q = sol.q.unwrap();
            let geodesic = sol.diagnostics.tracking_path == Some(TrackingPath::Geodesic);
            if geodesic {
                let start = forward_kinematics(&model, &prev).translation.vector;
                let e0 = (target.translation.vector - start).norm();
                let s = 1.0 - sol.position_error / e0;
                let hi = sol.diagnostics.binding_fraction.unwrap();
                assert!(
                    s < hi && hi - s <= rel * hi * (1.0 + 1e-6) + 1e-9,
                    "run {runs} step {k}: commanded {s}, refused {hi}"
                );
                if previous_geodesic {
                    hunted += 1;
                    probes += sol.diagnostics.tracking_probes;
                }
            }
            previous_geodesic = geodesic;
            prev = q;
        }
        runs += 1;
    }
    let mean = probes as Real / hunted.max(1) as Real;
    eprintln!("{hunted} hunted tracking steps, {mean:.2} probes each");
    // The bisection alone takes about ten; the hunt mostly two or three.
    assert!(
        hunted >= 100 && mean <= 4.0,
        "{hunted} steps, {mean} probes each"
    );
}

/// Contract 3. The outcomes of a refused target, each constructed and checked against a dense
/// scan of the elbow circle with the independent geometry (the library's IK only proposes the
/// configurations; their safety, limits and speeds are judged by the test's own code).
mod classification {
    use super::*;

    /// Per sampled α on `branch` of `pose`: (safe and within the position limits, within every
    /// speed limit from `prev` over dt, within the α-rate window of `alpha_c`).
    #[allow(clippy::too_many_arguments)]
    fn scan(
        model: &ArmModel,
        world: &World,
        settings: &ResolverSettings,
        pose: &Pose,
        branch: Branch,
        prev: &JointVector,
        alpha_c: Real,
        dt: Real,
    ) -> Vec<(bool, bool, bool)> {
        let t = IkTarget::new(model, pose).unwrap();
        let v = model.velocity_limits();
        (0..3600)
            .map(|k| {
                let a = -PI + 2.0 * PI * (k as Real + 0.5) / 3600.0;
                let q = t.solve_branch(model, a, branch).q;
                let safe = check_safe(model, world, settings.safety_distance, pose, &q).is_ok();
                let speed = (0..7).all(|j| angle_diff(q[j], prev[j]).abs() <= v[j] * dt);
                let window = angle_diff(a, alpha_c).abs() <= settings.alpha_rate * dt;
                (safe, speed, window)
            })
            .collect()
    }

    fn exact_or_hold() -> ResolverSettings {
        ResolverSettings {
            tracking_iterations: 0,
            ..ResolverSettings::default()
        }
    }

    /// Safe angles inside the rate window, but each needs a joint beyond its speed limit:
    /// VELOCITY_LIMITED naming a joint (tracking off, so the target's own outcome is seen).
    #[test]
    fn velocity_limited_when_the_window_is_safe_but_too_fast() {
        let model = preset("iiwa14").unwrap();
        let settings = exact_or_hold();
        let mut rng = Rng::new(0x7AC_0003);
        let world = World::new();
        let mut seen = 0;
        for _ in 0..20 {
            let q0 = random_q(&model, &mut rng, 0.4);
            let mut q1 = q0;
            q1[0] += 0.05;
            let pose = forward_kinematics(&model, &q1);
            let mut r = Resolver::new(&model, settings.clone()).unwrap();
            r.seed(&q0, world.version());
            let sol = r.step(&world, &Command::new(pose, DT)).unwrap();
            let ac = sol.diagnostics.continuity_angle.unwrap();
            let s = scan(
                &model,
                &world,
                &settings,
                &pose,
                Branch::of(&q0),
                &q0,
                ac,
                DT,
            );
            let safe_in_window = s.iter().any(|x| x.0 && x.2);
            let fast_enough = s.iter().any(|x| x.0 && x.1 && x.2);
            if safe_in_window && !fast_enough {
                assert_eq!(sol.outcome, Outcome::VelocityLimited);
                assert!(
                    matches!(sol.binding, Some(Binding::JointSpeed { joint: Some(_) })),
                    "{:?}",
                    sol.binding
                );
                seen += 1;
            }
        }
        assert!(seen >= 10, "only {seen} velocity-limited cases built");
    }

    /// A ball on the elbow of a held pose, with safe angles elsewhere on the circle but not in
    /// the window: RATE_LIMITED, never NO_SAFE_ELBOW; a ball around the circle's centre that
    /// every upper arm passes through: NO_SAFE_ELBOW naming the obstacle.
    #[test]
    fn rate_limited_and_no_safe_elbow_are_told_apart() {
        let model = preset("iiwa14").unwrap();
        let settings = ResolverSettings::default();
        let mut rng = Rng::new(0x7AC_0004);
        let (mut rate, mut none) = (0, 0);
        for case in 0..12 {
            let q0 = random_q(&model, &mut rng, 0.4);
            let pose = forward_kinematics(&model, &q0);
            let t = IkTarget::new(&model, &pose).unwrap();
            let c = t.circle;
            let ball = if case % 2 == 0 {
                // On the elbow (world frame = base frame for the preset).
                (c.point(elbow_angle(&model, &q0)), 0.05)
            } else {
                // Around the circle's centre: the distance from the centre to every upper arm
                // is |SO|·R/d_se, to the shoulder |SO|: a radius between the two (less the
                // link radius and the safety distance) blocks every elbow angle.
                let so = (c.center - c.shoulder).norm();
                let rho = model.link_radii().upper_arm + settings.safety_distance;
                let lo = so * c.radius / model.d_se() - rho;
                let hi = so - rho;
                if hi - lo <= 0.02 {
                    continue;
                }
                (c.center, 0.5 * (lo + hi))
            };
            let mut world = World::new();
            let mut r = Resolver::new(&model, settings.clone()).unwrap();
            r.seed(&q0, world.version());
            world
                .add_obstacle(Obstacle::new(
                    "ball",
                    ObstacleShape::Ball { radius: ball.1 },
                    Pose::translation(ball.0.x, ball.0.y, ball.0.z),
                ))
                .unwrap();
            let sol = r.step(&world, &Command::new(pose, DT)).unwrap();
            let ac = sol.diagnostics.continuity_angle.unwrap_or(0.0);
            let s = scan(
                &model,
                &world,
                &settings,
                &pose,
                Branch::of(&q0),
                &q0,
                ac,
                DT,
            );
            let any_safe = s.iter().any(|x| x.0);
            let safe_in_window = s.iter().any(|x| x.0 && x.2);
            match sol.outcome {
                Outcome::Ok | Outcome::Tracking => {
                    check_reply(&model, &world, &settings, &q0, &pose, DT, &sol).unwrap();
                }
                Outcome::RateLimited => {
                    assert!(any_safe && !safe_in_window, "case {case}: not rate limited");
                    rate += 1;
                }
                Outcome::NoSafeElbow => {
                    assert!(
                        !any_safe,
                        "case {case}: safe angles exist, yet no_safe_elbow"
                    );
                    assert!(
                        matches!(sol.binding, Some(Binding::Clearance { obstacle: 0, .. })),
                        "{:?}",
                        sol.binding
                    );
                    none += 1;
                }
                Outcome::WristUnsafe => {}
                other => panic!("case {case}: {}", other.name()),
            }
        }
        assert!(rate >= 2 && none >= 2, "rate {rate}, none {none}");
    }
}

/// A wall closing in on the elbow at 0.25 m/s while the flange stands still, on walls with
/// exactly one way out (by the walls module's own race of the elbow against the wall at the α
/// rate and the joints' speeds): the elbow leaves that way in time. Every reply passes
/// [`check_reply`], none holds, and the session ends exact. Leaving toward the nearer clear
/// angle, or the way the clearance gradient points, loses some of these walls.
#[test]
fn a_closing_wall_is_escaped_the_only_way_out() {
    let model = preset("iiwa14").unwrap();
    let settings = ResolverSettings::default();
    let mut rng = Rng::new(0x7AC_0005);
    let (mut walls_run, mut ways_used) = (0, [0, 0]);
    for _ in 0..400 {
        if walls_run == 5 {
            break;
        }
        let q0 = random_q(&model, &mut rng, 0.3);
        if [1, 3, 5].iter().any(|&j| q0[j].abs() < 0.3) {
            continue;
        }
        let Some(wall) = walls::closing_wall(&model, &q0, DT) else {
            continue;
        };
        let ways = walls::escapes(&model, &wall, DT);
        if ways[0] == ways[1] {
            continue;
        }
        walls_run += 1;
        ways_used[usize::from(ways[1])] += 1;
        let mut r = Resolver::new(&model, settings.clone()).unwrap();
        r.seed(&q0, wall.worlds[0].version());
        let mut prev = q0;
        let mut last = Outcome::Ok;
        for (k, world) in wall.worlds.iter().enumerate() {
            let sol = r.step(world, &Command::new(wall.pose, DT)).unwrap();
            check_reply(&model, world, &settings, &prev, &wall.pose, DT, &sol)
                .unwrap_or_else(|e| panic!("wall {walls_run} step {k}: {e}"));
            assert!(
                matches!(sol.outcome, Outcome::Ok | Outcome::Tracking),
                "wall {walls_run} (only way out: {}) held at step {k} of {} (the wall stops at {}): {} {:?}",
                if ways[0] {
                    "increasing α"
                } else {
                    "decreasing α"
                },
                wall.worlds.len(),
                wall.stop,
                sol.outcome.name(),
                sol.binding
            );
            prev = sol.q.expect("a moving reply has q");
            last = sol.outcome;
        }
        assert_eq!(last, Outcome::Ok, "wall {walls_run} does not end exact");
    }
    assert_eq!(walls_run, 5, "too few walls with one way out");
    assert!(
        ways_used[0] > 0 && ways_used[1] > 0,
        "one way only: {ways_used:?}"
    );
}
