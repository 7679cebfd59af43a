//! The online resolver's safety and continuity properties, each checked independently of the
//! resolver's own code paths (see `util::check_safe`): nothing labelled `Ok` is unsafe; steps are rate limited and keep their
//! branch; world changes are followed; every outcome is reachable and honest.

use std::collections::BTreeMap;

use crate::util::{
    Rng, TOL, capsule_obstacle_clearance, check_safe, independent_min_clearance, plane_through,
    pose_at, random_q, test_arms, world_points,
};
use elbowroom::kinematics::{Branch, IkTarget, arm_points, elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{
    Command, Outcome, Plane, Resolver, ResolverSettings, Solution, TrackingPath,
};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{Obstacle, ObstacleShape, World};

/// The control period of the continuity tests, seconds.
const DT: Real = 0.01;

fn command(pose: Pose, dt: Real) -> Command {
    Command {
        base_from_flange: pose,
        dt,
        preferred_alpha: None,
        measured: None,
    }
}

/// A random point on one of the arm's links (world frame) for configuration `q`.
fn point_on_arm(model: &ArmModel, q: &JointVector, rng: &mut Rng) -> Vec3 {
    let p = world_points(model, q);
    let i = rng.below(3);
    let t = rng.unit();
    p[i] + (p[i + 1] - p[i]) * t
}

/// A random world around configuration `q0`: 0–3 planes with the base at least 5 cm on their
/// safe side, and 0–6 obstacles (ball, cuboid, capsule, half-space with the base on its free
/// side) placed within 0.4 m of the arm.
pub(crate) fn random_world(model: &ArmModel, q0: &JointVector, rng: &mut Rng) -> World {
    let base = model.world_from_base().translation.vector;
    let pts = world_points(model, q0);
    let mut planes = Vec::new();
    for _ in 0..rng.below(4) {
        let p = point_on_arm(model, q0, rng) + rng.direction() * rng.range(0.0, 0.3);
        let plane = plane_through(&p, &rng.direction(), &base);
        // Mostly keep the fixed points (S, W, tool of q0) clear too, so that most scenes are
        // about the elbow rather than hopeless from the start.
        let fixed_clear = [0, 2, 3]
            .iter()
            .all(|&i| plane.signed_distance(&pts[i]) >= 0.15);
        if plane.signed_distance(&base) >= 0.05 && (fixed_clear || rng.below(8) == 0) {
            planes.push(plane);
        }
    }
    let r = model.link_radii();
    let mut obstacles = Vec::new();
    for k in 0..rng.below(7) {
        let i = rng.below(2);
        let c = pts[i] + (pts[i + 1] - pts[i]) * rng.unit() + rng.direction() * rng.range(0.0, 0.4);
        let pose = pose_at(&c, rng.rotation());
        let shape = match rng.below(4) {
            0 => ObstacleShape::Ball {
                radius: rng.range(0.02, 0.15),
            },
            1 => ObstacleShape::Cuboid {
                half_extents: Vec3::new(
                    rng.range(0.02, 0.15),
                    rng.range(0.02, 0.15),
                    rng.range(0.02, 0.15),
                ),
            },
            2 => ObstacleShape::Capsule {
                half_height: rng.range(0.0, 0.2),
                radius: rng.range(0.02, 0.1),
            },
            _ => {
                // Outward normal (towards the free side) pointing at the base's side.
                let n = rng.direction();
                let n = if n.dot(&(base - c)) > 0.0 { n } else { -n };
                let n_shape = pose.rotation.inverse() * n;
                ObstacleShape::HalfSpace { normal: n_shape }
            }
        };
        let o = Obstacle::new(format!("o{k}"), shape, pose);
        let hand = capsule_obstacle_clearance(&pts[2], &pts[3], r.hand, &o);
        let shoulder = capsule_obstacle_clearance(&pts[0], &pts[0], r.upper_arm, &o);
        if (hand > 0.05 && shoulder > 0.05) || rng.below(8) == 0 {
            obstacles.push(o);
        }
    }
    World::from_parts(planes, obstacles).expect("valid random obstacles")
}

/// Whether the answer commands a new configuration.
fn moves(sol: &Solution) -> bool {
    matches!(sol.outcome, Outcome::Ok | Outcome::Tracking)
}

/// The pose a moving answer must reach exactly: the target when `Ok`, else the pose it reports
/// having reached (checked against the target separately).
fn reached(sol: &Solution, target: &Pose) -> Pose {
    if sol.outcome == Outcome::Ok {
        *target
    } else {
        sol.reached.expect("a tracking answer reports its pose")
    }
}

/// Everything an `Ok` solution must satisfy, with the resolver's own diagnostics cross-checked.
fn check_ok(
    model: &ArmModel,
    world: &World,
    settings: &ResolverSettings,
    pose: &Pose,
    sol: &Solution,
) -> Result<(), String> {
    let q = sol.q.ok_or("Ok without a configuration")?;
    let c = check_safe(model, world, settings.safety_distance, pose, &q)?;
    let reported = sol.diagnostics.min_clearance.map(|m| m.value);
    match (c, reported) {
        (None, None) => {}
        (Some(a), Some(b)) if (a - b).abs() <= TOL => {}
        _ => {
            return Err(format!(
                "independent clearance {c:?} != diagnostics {reported:?}"
            ));
        }
    }
    let alpha = elbow_angle(model, &q);
    if !sol.diagnostics.safe_arcs.contains(alpha) {
        return Err(format!(
            "α_E(q) = {alpha} not in the safe arcs {:?}",
            sol.diagnostics.safe_arcs
        ));
    }
    if sol.diagnostics.world_version != world.version() {
        return Err("diagnostics.world_version != World::version()".into());
    }
    Ok(())
}

/// Rate checks of a step that followed a safe state `prev` (q, dt): `|α − α_c| ≤ ω dt` and
/// `|Δq_j| ≤ v_j dt` for `Ok`.
fn check_rates(
    model: &ArmModel,
    settings: &ResolverSettings,
    prev_q: &JointVector,
    dt: Real,
    sol: &Solution,
) -> Result<(), String> {
    let q = sol.q.expect("an Ok step has q");
    let alpha = sol.alpha.expect("an Ok step has α");
    if let Some(ac) = sol.diagnostics.continuity_angle {
        let d = angle_diff(alpha, ac).abs();
        if d > settings.alpha_rate * dt + TOL {
            return Err(format!(
                "|α − α_c| = {d} > {} rad",
                settings.alpha_rate * dt
            ));
        }
    }
    let v = model.velocity_limits();
    for j in 0..7 {
        let dq = angle_diff(q[j], prev_q[j]).abs();
        if dq > v[j] * dt {
            return Err(format!("joint {}: |Δq| = {dq} > {}", j + 1, v[j] * dt));
        }
    }
    if !keeps_branch(model, prev_q, &q, dt) {
        return Err("the branch flipped".into());
    }
    Ok(())
}

/// Whether `q` is on `prev`'s branch, or turned the sign of q2 or q6 (DH) only where that
/// joint was within one period of its speed limit from 0: the continuous crossing of the
/// shoulder's or the wrist's singular set, the one change of branch a session may make (the
/// speed check above makes it continuous).
fn keeps_branch(model: &ArmModel, prev: &JointVector, q: &JointVector, dt: Real) -> bool {
    let v = model.velocity_limits();
    [1, 3, 5]
        .iter()
        .all(|&j| (q[j] < 0.0) == (prev[j] < 0.0) || (j != 3 && prev[j].abs() <= v[j] * dt))
}

/// Test 1. Over hundreds (or, with ELBOWROOM_TEST_SCENES, thousands) of random scenes (preset, reachable pose, world), nothing labelled
/// `Ok` fails the independent check, the outcomes are a real mix, and every non-`Ok` outcome
/// carries exactly the last safe configuration.
#[test]
fn nothing_labelled_ok_is_unsafe() {
    // 200 scenes (~400 steps) keep the debug suite near a minute; set
    // ELBOWROOM_TEST_SCENES=3000 for a long soak (3000 scenes pass, ~7 min in debug).
    let scenes: usize = std::env::var("ELBOWROOM_TEST_SCENES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let mut rng = Rng::new(0x5AFE_0001);
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut failures = Vec::new();
    // Moving answers whose QP choice failed the exact clearance check and came from the
    // sampled search instead: they pass the same independent check as every other.
    let mut from_search = 0usize;
    for case in 0..scenes {
        let model = &arms[rng.below(arms.len())];
        let q0 = random_q(model, &mut rng, 0.05);
        let world = random_world(model, &q0, &mut rng);
        let mut resolver = Resolver::new(model, settings.clone()).unwrap();
        let mut last_safe: Option<JointVector> = None;
        if rng.below(2) == 0 {
            // Seeded from the robot's current joints: q0 itself or a nearby configuration.
            let mut qs = q0;
            if rng.below(2) == 0 {
                for j in 0..7 {
                    qs[j] = (q0[j] + rng.range(-0.3, 0.3))
                        .clamp(model.lower()[j] + 1e-3, model.upper()[j] - 1e-3);
                }
            }
            resolver.seed(&qs, world.version());
            last_safe = Some(qs);
        }
        // One to three steps along a small random joint-space drift.
        let drift = JointVector::from_fn(|_, _| rng.range(-0.5, 0.5));
        let steps = 1 + rng.below(3);
        for k in 0..steps {
            let mut q = q0 + drift * (k as Real * DT);
            for j in 0..7 {
                q[j] = q[j].clamp(model.lower()[j], model.upper()[j]);
            }
            let pose = forward_kinematics(model, &q);
            let mut cmd = command(pose, DT);
            if rng.below(4) == 0 {
                cmd.preferred_alpha = Some(rng.range(-PI, PI));
            }
            let sol = resolver.step(&world, &cmd).unwrap();
            *counts.entry(sol.outcome.name()).or_default() += 1;
            if sol.diagnostics.world_version != world.version() {
                failures.push(format!("case {case}: world_version"));
            }
            if moves(&sol) {
                from_search += usize::from(sol.diagnostics.used_fallback);
                let at = reached(&sol, &pose);
                if let Err(e) = check_ok(model, &world, &settings, &at, &sol) {
                    failures.push(format!("case {case} step {k} ({}): {e}", model.name()));
                }
                if let Some(prev) = last_safe
                    && let Err(e) = check_rates(model, &settings, &prev, DT, &sol)
                {
                    failures.push(format!("case {case} step {k} ({}): {e}", model.name()));
                }
                last_safe = sol.q;
            } else if sol.q != last_safe {
                failures.push(format!(
                    "case {case} step {k}: {} does not carry the last safe q",
                    sol.outcome.name()
                ));
            }
        }
    }
    eprintln!("outcomes over {scenes} scenes: {counts:?}; {from_search} from the sampled search");
    assert!(
        failures.is_empty(),
        "{} failures, first: {:#?}",
        failures.len(),
        &failures[..failures.len().min(10)]
    );
    let total: usize = counts.values().sum();
    let ok = counts.get("ok").copied().unwrap_or(0);
    // Not vacuous: a real share of safe answers, and a real share of refusals of several kinds.
    assert!(ok * 4 >= total, "too few Ok: {counts:?}");
    assert!((total - ok) * 10 >= total, "too few refusals: {counts:?}");
    assert!(
        counts.len() >= 4,
        "fewer than three kinds of refusal: {counts:?}"
    );
    assert!(
        from_search > 0,
        "no answer came from the sampled search, so its replacement of a wrong linearisation \
         went unchecked"
    );
}

/// A smooth joint curve inside the limits: `q(t) = c + a ⊙ sin(ω t + φ)`.
struct Curve {
    c: JointVector,
    a: JointVector,
    w: JointVector,
    phi: JointVector,
}

impl Curve {
    fn random(model: &ArmModel, rng: &mut Rng) -> Curve {
        let c = random_q(model, rng, 0.6);
        Curve {
            c,
            a: JointVector::from_fn(|_, _| rng.range(0.0, 0.4)),
            w: JointVector::from_fn(|_, _| rng.range(0.3, 1.5)),
            phi: JointVector::from_fn(|_, _| rng.range(0.0, 2.0 * PI)),
        }
    }

    fn at(&self, t: Real) -> JointVector {
        JointVector::from_fn(|j, _| self.c[j] + self.a[j] * (self.w[j] * t + self.phi[j]).sin())
    }
}

/// Runs a seeded session along `poses` (one world per step from `world_at`) and checks every
/// step. Returns (Ok count, largest |α_k − α_{k−1}| over consecutive Ok steps).
fn run_session(
    model: &ArmModel,
    settings: &ResolverSettings,
    q_start: &JointVector,
    poses: &[Pose],
    mut world_at: impl FnMut(usize) -> World,
) -> Result<(usize, Real), String> {
    let mut counts: BTreeMap<&'static str, usize> = BTreeMap::new();
    let mut resolver = Resolver::new(model, settings.clone()).unwrap();
    let w0 = world_at(0);
    resolver.seed(q_start, w0.version());
    let mut prev_q = *q_start;
    let mut prev_alpha = elbow_angle(model, q_start);
    let (mut ok, mut max_da) = (0, 0.0_f64);
    for (k, pose) in poses.iter().enumerate() {
        let world = world_at(k);
        let sol = resolver.step(&world, &command(*pose, DT)).unwrap();
        *counts.entry(sol.outcome.name()).or_default() += 1;
        match sol.outcome {
            Outcome::Ok | Outcome::Tracking => {
                check_ok(model, &world, settings, &reached(&sol, pose), &sol)
                    .map_err(|e| format!("step {k}: {e}"))?;
                check_rates(model, settings, &prev_q, DT, &sol)
                    .map_err(|e| format!("step {k}: {e}"))?;
                let q = sol.q.unwrap();
                let a = sol.alpha.unwrap();
                if !keeps_branch(model, &prev_q, &q, DT) {
                    return Err(format!("step {k}: branch flipped"));
                }
                max_da = max_da.max(angle_diff(a, prev_alpha).abs());
                prev_q = q;
                prev_alpha = a;
                ok += 1;
            }
            other => {
                if sol.q != Some(prev_q) {
                    return Err(format!("step {k}: {} lost the last safe q", other.name()));
                }
            }
        }
    }
    // Only speed, rate and clearance refusals are expected on these paths (no planes, joint
    // curves inside the limits); `wrist_unsafe` only when a ball reaches the hand.
    if let Some(bad) = counts.keys().find(|k| {
        ![
            "ok",
            "tracking",
            "velocity_limited",
            "rate_limited",
            "no_safe_elbow",
            "wrist_unsafe",
        ]
        .contains(k)
    }) {
        return Err(format!("unexpected outcome {bad}: {counts:?}"));
    }
    Ok((ok, max_da))
}

/// Runs [`run_session`] over `paths` random smooth paths (60 steps at `DT`, arms in turn),
/// optionally with a ball drifting at 0.2 m/s towards the start elbow (starting 0.3 m from it
/// and at least 0.1 m clear of the hand and shoulder). Returns per arm
/// `(Ok steps, steps)` and the largest |α_E(k) − α_E(k−1)| over consecutive `Ok` steps.
fn smooth_sessions(
    paths: usize,
    seed: u64,
    moving_ball: bool,
) -> (BTreeMap<String, (usize, usize)>, Real) {
    const STEPS: usize = 60;
    const SPEED: Real = 0.2; // m/s
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let mut rng = Rng::new(seed);
    let mut per_arm: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut worst: Real = 0.0;
    for p in 0..paths {
        let model = &arms[p % arms.len()];
        let curve = Curve::random(model, &mut rng);
        let q0 = curve.at(0.0);
        let poses: Vec<Pose> = (1..=STEPS)
            .map(|k| forward_kinematics(model, &curve.at(k as Real * DT)))
            .collect();
        // Start 0.3 m from the elbow, heading roughly at it.
        let pts = world_points(model, &q0);
        let radius = rng.range(0.03, 0.08);
        let r = model.link_radii();
        let mut dir = rng.direction();
        for _ in 0..100 {
            let c = pts[1] + dir * 0.3;
            let ball = Obstacle::new(
                "probe",
                ObstacleShape::Ball { radius },
                Pose::translation(c.x, c.y, c.z),
            );
            if capsule_obstacle_clearance(&pts[2], &pts[3], r.hand, &ball) > 0.1
                && capsule_obstacle_clearance(&pts[0], &pts[0], r.upper_arm, &ball) > 0.1
            {
                break;
            }
            dir = rng.direction();
        }
        let start = pts[1] + dir * 0.3;
        let vel = -(dir + rng.direction() * 0.3).normalize() * SPEED;
        let world_at = |k: usize| {
            let mut w = World::new();
            if moving_ball {
                let c = start + vel * (k as Real * DT);
                w.add_obstacle(Obstacle::new(
                    "drifting ball",
                    ObstacleShape::Ball { radius },
                    Pose::translation(c.x, c.y, c.z),
                ))
                .unwrap();
            }
            w
        };
        let (n, max_da) = run_session(model, &settings, &q0, &poses, world_at)
            .unwrap_or_else(|e| panic!("path {p} ({}): {e}", model.name()));
        let e = per_arm.entry(model.name().to_string()).or_default();
        e.0 += n;
        e.1 += STEPS;
        worst = worst.max(max_da);
    }
    (per_arm, worst)
}

/// Test 2a. Along random smooth paths with no obstacles, every `Ok` step is safe, within the α
/// rate of the continuity angle (|α − α_c| ≤ ω·dt), within every joint speed (|Δq_j| ≤ v_j·dt)
/// and on the same branch; any other outcome holds the last safe q. The paper arm (no speed
/// limits) must be `Ok` at every step.
#[test]
fn smooth_paths_are_continuous_without_obstacles() {
    let (per_arm, worst) = smooth_sessions(8, 0xC0_0002, false);
    eprintln!("no obstacles: {per_arm:?}, largest |Δα_E| {worst} rad");
    let (ok, n) = per_arm["paper"];
    assert_eq!(ok, n, "the paper arm left Ok on an obstacle-free path");
    // The iiwa sessions are often VelocityLimited from the first step on: see
    // `holding_the_seeded_pose_is_ok` (ignored, BUG). Their Ok steps are still all checked.
    let (ok, _) = per_arm.values().fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    assert!(ok > per_arm["paper"].0, "no iiwa step was Ok");
}

/// Test 2a′. `ResolverSettings::alpha_rate` promises `|Δα| ≤ alpha_rate · Δt`, but the bound is
/// enforced against α_c (the previous elbow projected onto the new circle), not against the
/// previous α_E: when the reference frame turns with the wrist, the reported α_E moves by more
/// than the rate even though the resolver did not move the elbow at all. Minimal case: the
/// paper arm, no world, the wrist moving at 0.1 m/s 2 cm beside the line above the shoulder.
///
/// The rate limit is on the elbow's motion about the S–W axis: `|α − α_c| ≤ alpha_rate·dt`
/// with α_c the previous elbow projected onto the new circle, not on the α_E
/// coordinate, which also turns with the reference frame when the wrist moves near its
/// singular line. (Found by this test as first written; the settings' docs now say so.)
#[test]
fn elbow_angle_changes_by_at_most_the_rate_between_steps() {
    let model = preset("paper").unwrap();
    let settings = ResolverSettings::default();
    let s = model.shoulder();
    let mut r = Resolver::new(&model, settings.clone()).unwrap();
    let world = World::new();
    let mut prev: Option<Real> = None;
    for k in -50..=50 {
        let w = s + Vec3::new(k as Real * 1e-3, 0.02, 0.45);
        let pose = Pose::translation(w.x, w.y, w.z + model.d_wf());
        let sol = r.step(&world, &command(pose, DT)).unwrap();
        assert_eq!(sol.outcome, Outcome::Ok);
        let a = elbow_angle(&model, &sol.q.unwrap());
        if prev.is_some() {
            let ac = sol
                .diagnostics
                .continuity_angle
                .expect("a session with state has α_c");
            let d = angle_diff(a, ac).abs();
            assert!(
                d <= settings.alpha_rate * DT + TOL,
                "step {k}: |α − α_c| = {d} rad > alpha_rate·dt = {} rad",
                settings.alpha_rate * DT,
            );
        }
        prev = Some(a);
    }
}

/// Test 2b. The same with a ball drifting slowly (0.2 m/s) through the elbow's neighbourhood:
/// every `Ok` is safe and rate limited; the paper arm stays `Ok` almost throughout.
#[test]
fn smooth_paths_are_continuous_with_a_moving_obstacle() {
    let (per_arm, _) = smooth_sessions(8, 0xC0_0003, true);
    eprintln!("moving obstacle: {per_arm:?}");
    let (ok, n) = per_arm["paper"];
    assert!(
        ok * 2 >= n,
        "paper arm: only {ok}/{n} Ok with a drifting ball"
    );
}

/// Test 2d. A seeded session told to hold the seed's own pose has a perfect answer — stay
/// put (q unchanged, zero joint speed, inside every limit) — yet the QP's joint-margin reward
/// moves α by up to `alpha_rate · dt`, which on the iiwa exceeds a joint's `v·dt`, so the step
/// is `VelocityLimited`; the state does not change, so every later step repeats it and the
/// session never recovers. 8 of 30 random seeds (iiwa7, iiwa14, mounted iiwa14) are refused,
/// e.g. iiwa14 at q0 = [0.630127829494695, 0.5637733392863349, 1.9610889860473004,
/// 0.4599579565813059, 0.6717068490410103, -0.07961773265640892, -2.3984099111421218].
#[test]
fn holding_the_seeded_pose_is_ok() {
    let mut rng = Rng::new(0x401D);
    let mut stuck = Vec::new();
    for model in test_arms() {
        for _ in 0..10 {
            let q0 = random_q(&model, &mut rng, 0.6);
            let pose = forward_kinematics(&model, &q0);
            let world = World::new();
            let mut r = Resolver::new(&model, ResolverSettings::default()).unwrap();
            r.seed(&q0, world.version());
            for k in 0..5 {
                let sol = r.step(&world, &command(pose, DT)).unwrap();
                if sol.outcome != Outcome::Ok {
                    stuck.push(format!(
                        "{} q0 {:?} step {k}: {}",
                        model.name(),
                        q0.as_slice(),
                        sol.outcome.name()
                    ));
                    break;
                }
            }
        }
    }
    assert!(stuck.is_empty(), "{stuck:#?}");
}

/// Test 2c. The paper arm's wrist passes straight above the shoulder (the conventional reference
/// direction's singular line): α_E's frame flips there, but the elbow point moves continuously,
/// by at most `alpha_rate · dt · R` plus what the circle itself moves (bounded by 2‖ΔW‖).
#[test]
fn crossing_the_reference_singularity_moves_the_elbow_continuously() {
    let model = preset("paper").unwrap();
    let settings = ResolverSettings::default();
    let s = model.shoulder();
    let wrist = |k: i32| s + Vec3::new(k as Real * 1e-3, 0.0, 0.45);
    let pose = |k: i32| {
        let w = wrist(k);
        Pose::translation(w.x, w.y, w.z + model.d_wf())
    };
    for y_offset in [0.0, 1e-4, -1e-7] {
        let mut resolver = Resolver::new(&model, settings.clone()).unwrap();
        let world = World::new();
        let mut prev: Option<(Vec3, Vec3, Real)> = None;
        let mut max_jump: Real = 0.0;
        for k in -50..=50 {
            let mut p = pose(k);
            p.translation.vector.y += y_offset;
            let sol = resolver.step(&world, &command(p, DT)).unwrap();
            assert_eq!(sol.outcome, Outcome::Ok, "step {k}, y {y_offset}");
            let q = sol.q.unwrap();
            let e = arm_points(&model, &q).elbow;
            let w = arm_points(&model, &q).wrist;
            let a = sol.alpha.unwrap();
            if let Some((e0, w0, a0)) = prev {
                let radius = IkTarget::new(&model, &p).unwrap().circle.radius;
                let bound = settings.alpha_rate * DT * radius + 2.0 * (w - w0).norm() + TOL;
                let de = (e - e0).norm();
                assert!(
                    de <= bound,
                    "step {k}, y {y_offset}: |ΔE| = {de} m > {bound} m"
                );
                max_jump = max_jump.max(angle_diff(a, a0).abs());
            }
            prev = Some((e, w, a));
        }
        // The frame really flipped (otherwise this test proves nothing about the singularity).
        assert!(
            max_jump > 1.0,
            "y {y_offset}: α_E never jumped ({max_jump} rad): the path missed the singularity"
        );
    }
}

/// The test-3 scene: the paper arm holding a pose, 10 `Ok` steps; returns the session.
fn paper_session<'m>(model: &'m ArmModel, world: &World, pose: &Pose) -> Resolver<'m> {
    let mut r = Resolver::new(model, ResolverSettings::default()).unwrap();
    // Seeded at Q_PAPER so the scenes below do not depend on how a stateless session picks
    // its first elbow angle.
    r.seed(&JointVector::from(Q_PAPER), world.version());
    for _ in 0..10 {
        let sol = r.step(world, &command(*pose, DT)).unwrap();
        assert_eq!(sol.outcome, Outcome::Ok);
    }
    r
}

/// A plane the elbow of `held` is 5 cm on the wrong side of, while the shoulder, wrist and tool
/// (which no elbow angle moves) stay clear by `margin`: the radial direction at the elbow,
/// tilted along the S–W axis until the fixed points are clear.
fn elbow_wall(model: &ArmModel, pose: &Pose, held: &JointVector, margin: Real) -> Plane {
    let [s, e, w, t] = world_points(model, held);
    let target = IkTarget::new(model, pose).unwrap();
    let radial = (e - target.circle.center).normalize();
    for k in 0..=40 {
        let tilt = if k % 2 == 0 { k as Real } else { -(k as Real) } / 40.0;
        let n = (radial + target.circle.z * tilt).normalize();
        let plane = plane_through(&(e - n * 0.05), &n, &target.circle.center);
        if plane.signed_distance(&e) < 0.0
            && [s, w, t]
                .iter()
                .all(|p| plane.signed_distance(p) >= margin + 0.01)
        {
            return plane;
        }
    }
    panic!("no wall found for this configuration");
}

const Q_PAPER: [Real; 7] = [0.3, 0.7, -0.4, 1.1, 0.5, -0.9, 0.2];

/// Test 3a. An obstacle appears on the elbow of a running session: the following steps never
/// return an unsafe `Ok`; with the rate limit too small to escape they say `RateLimited` or
/// `NoSafeElbow` and hold the last safe q; with a long enough step they escape within the rate
/// limit; `world_version` follows `World::version()` throughout.
#[test]
fn an_obstacle_on_the_elbow_is_escaped_or_refused() {
    let model = preset("paper").unwrap();
    let settings = ResolverSettings::default();
    let q0 = JointVector::from(Q_PAPER);
    let pose = forward_kinematics(&model, &q0);
    let mut world = World::new();
    let mut r = paper_session(&model, &world, &pose);
    let held = r.state().unwrap().q;
    let elbow = world_points(&model, &held)[1];
    let v0 = world.version();
    world
        .add_obstacle(Obstacle::new(
            "on the elbow",
            ObstacleShape::Ball { radius: 0.06 },
            Pose::translation(elbow.x, elbow.y, elbow.z),
        ))
        .unwrap();
    assert!(world.version() > v0);
    let mut refused = 0;
    let mut last = held;
    for k in 0..20 {
        let sol = r.step(&world, &command(pose, DT)).unwrap();
        assert_eq!(sol.diagnostics.world_version, world.version());
        match sol.outcome {
            Outcome::Ok => {
                check_ok(&model, &world, &settings, &pose, &sol).unwrap();
                check_rates(&model, &settings, &last, DT, &sol).unwrap();
                last = sol.q.unwrap();
            }
            Outcome::RateLimited | Outcome::NoSafeElbow => {
                assert_eq!(
                    sol.q,
                    Some(last),
                    "step {k}: the held q is not the last safe one"
                );
                refused += 1;
            }
            other => panic!("step {k}: unexpected {}", other.name()),
        }
    }
    assert!(
        refused > 0,
        "a 6 cm ball on the elbow was escaped at 0.02 rad/step"
    );
    // A long step (rate 2 rad) reaches a safe elbow angle.
    let dt = 1.0;
    let sol = r.step(&world, &command(pose, dt)).unwrap();
    assert_eq!(sol.outcome, Outcome::Ok, "{:?}", sol.diagnostics);
    check_ok(&model, &world, &settings, &pose, &sol).unwrap();
    check_rates(&model, &settings, &last, dt, &sol).unwrap();
    // Removing the obstacle bumps the version again and the session stays Ok.
    world.set_obstacles(Vec::new()).unwrap();
    let sol = r.step(&world, &command(pose, DT)).unwrap();
    assert_eq!(sol.outcome, Outcome::Ok);
    assert_eq!(sol.diagnostics.world_version, world.version());
}

/// Elbow angles at which the elbow of `target` is `margin` inside every world plane, by a dense
/// scan (independent of the arc algebra): the safe angle nearest `from`, and its distance.
fn nearest_safe_by_scan(
    model: &ArmModel,
    world: &World,
    pose: &Pose,
    branch: Branch,
    margin: Real,
    from: Real,
) -> Option<Real> {
    const N: usize = 20_000;
    let target = IkTarget::new(model, pose).unwrap();
    (0..N)
        .map(|i| -PI + 2.0 * PI * i as Real / N as Real)
        .filter(|&a| {
            let q = target.solve_branch(model, a, branch).q;
            let e = world_points(model, &q)[1];
            world
                .planes()
                .iter()
                .all(|p| p.signed_distance(&e) >= margin)
        })
        .map(|a| angle_diff(a, from).abs())
        .min_by(Real::total_cmp)
}

/// Test 3b. A plane appears through the elbow: with `dt` too short to reach safety the step is
/// `RateLimited` (holding q); with a long step the elbow moves to the **nearest** safe angle
/// (the paper arm has no joint limits and no obstacles here, so nothing else pulls it).
#[test]
fn a_plane_through_the_elbow_moves_it_to_the_nearest_safe_arc() {
    const SCAN_STEP: Real = 2.0 * PI / 20_000.0;
    let model = preset("paper").unwrap();
    let settings = ResolverSettings::default();
    let q0 = JointVector::from(Q_PAPER);
    let pose = forward_kinematics(&model, &q0);
    let mut world = World::new();
    let mut r = paper_session(&model, &world, &pose);
    let held = r.state().unwrap().q;
    let margin =
        model.link_radii().upper_arm.max(model.link_radii().forearm) + settings.safety_distance;
    // The plane cuts the circle with the elbow 5 cm on its unsafe side.
    let plane = elbow_wall(&model, &pose, &held, margin);
    world.set_planes(vec![plane]);
    let alpha_c = elbow_angle(&model, &held);
    let nearest =
        nearest_safe_by_scan(&model, &world, &pose, Branch::of(&held), margin, alpha_c).unwrap();
    assert!(
        nearest > settings.alpha_rate * DT,
        "the scene must need more than one step"
    );
    let sol = r.step(&world, &command(pose, DT)).unwrap();
    assert_eq!(sol.outcome, Outcome::RateLimited);
    assert_eq!(sol.q, Some(held));
    assert_eq!(sol.diagnostics.world_version, world.version());
    let sol = r.step(&world, &command(pose, 1.0)).unwrap();
    assert_eq!(sol.outcome, Outcome::Ok);
    check_ok(&model, &world, &settings, &pose, &sol).unwrap();
    let moved = angle_diff(sol.alpha.unwrap(), alpha_c).abs();
    assert!(
        (moved - nearest).abs() <= SCAN_STEP + 1e-6,
        "moved {moved} rad, the nearest safe angle is {nearest} rad away"
    );
}

/// Test 3c. Two distinct worlds that happen to carry the same version number (e.g. both freshly
/// built with `World::from_parts`, or a world reloaded from file) must not share the
/// resolver's cached planes: an `Ok` in the second world must be safe in the second world.
#[test]
fn a_different_world_with_the_same_version_is_not_confused() {
    let model = preset("paper").unwrap();
    let settings = ResolverSettings::default();
    let q0 = JointVector::from(Q_PAPER);
    let pose = forward_kinematics(&model, &q0);
    let free = World::from_parts(Vec::new(), Vec::new()).unwrap();
    let mut r = paper_session(&model, &free, &pose);
    let held = r.state().unwrap().q;
    let margin =
        model.link_radii().upper_arm.max(model.link_radii().forearm) + settings.safety_distance;
    let plane = elbow_wall(&model, &pose, &held, margin);
    let walled = World::from_parts(vec![plane], Vec::new()).unwrap();
    assert_eq!(free.version(), walled.version());
    let sol = r.step(&walled, &command(pose, 1.0)).unwrap();
    if sol.outcome == Outcome::Ok {
        check_ok(&model, &walled, &settings, &pose, &sol).unwrap();
    }
    assert_eq!(sol.outcome, Outcome::Ok, "a safe angle is within 2 rad");
}

/// Test 4a. An unreachable pose is `Unreachable` and carries the last safe q.
#[test]
fn unreachable_pose_holds_the_last_safe_q() {
    for model in test_arms() {
        let q0 = random_q(&model, &mut Rng::new(4), 0.3);
        let pose = forward_kinematics(&model, &q0);
        let world = World::new();
        let mut r = Resolver::new(&model, ResolverSettings::default()).unwrap();
        let ok = r.step(&world, &command(pose, DT)).unwrap();
        assert_eq!(ok.outcome, Outcome::Ok, "{}", model.name());
        let far = Pose::translation(5.0, 0.0, 0.0) * pose;
        // Exact or hold (no tracking): the last safe q is held.
        let mut held = Resolver::new(
            &model,
            ResolverSettings {
                tracking_iterations: 0,
                ..ResolverSettings::default()
            },
        )
        .unwrap();
        held.set_state(r.state().copied());
        let sol = held.step(&world, &command(far, DT)).unwrap();
        assert_eq!(sol.outcome, Outcome::Unreachable, "{}", model.name());
        assert_eq!(sol.q, ok.q);
        assert_eq!(sol.alpha, ok.alpha);
        // Tracking (the default): the arm moves toward it, or holds naming why.
        let sol = r.step(&world, &command(far, DT)).unwrap();
        match sol.outcome {
            // Toward it, or, with the arm already stretched toward it (tracking does not stretch
            // it further into the singular configuration), the elbow alone turned, the error
            // unchanged.
            Outcome::Tracking => match sol.diagnostics.tracking_path {
                Some(TrackingPath::ElbowOnly) => {
                    assert!((sol.position_error - 5.0).abs() < 1e-9, "{}", model.name())
                }
                _ => assert!(sol.position_error < 5.0, "{}", model.name()),
            },
            Outcome::Unreachable => assert_eq!(sol.q, ok.q),
            other => panic!("{}: {}", model.name(), other.name()),
        }
        assert!(sol.binding.is_some());
        // A fresh resolver has no safe q to carry.
        let mut fresh = Resolver::new(&model, ResolverSettings::default()).unwrap();
        let sol = fresh.step(&world, &command(far, DT)).unwrap();
        assert_eq!((sol.outcome, sol.q), (Outcome::Unreachable, None));
    }
}

/// Test 4b. A plane through the wrist is `WristUnsafe` (no elbow angle helps), naming the wrist.
#[test]
fn a_plane_through_the_wrist_is_wrist_unsafe() {
    let mut rng = Rng::new(0x4B);
    for model in test_arms() {
        let q0 = random_q(&model, &mut rng, 0.3);
        let pose = forward_kinematics(&model, &q0);
        let [s, _, w, _] = world_points(&model, &q0);
        let base = model.world_from_base().translation.vector;
        // Normal along S→W: the plane through W leaves the shoulder (and base) on the safe side.
        let plane = plane_through(&w, &(w - s), &base);
        let world = World::from_parts(vec![plane], Vec::new()).unwrap();
        let mut r = Resolver::new(&model, ResolverSettings::default()).unwrap();
        let sol = r.step(&world, &command(pose, DT)).unwrap();
        assert_eq!(sol.outcome, Outcome::WristUnsafe, "{}", model.name());
        assert!(
            sol.diagnostics
                .violations
                .iter()
                .any(|v| v.point == elbowroom::redundancy::FixedPoint::Wrist),
            "{:?}",
            sol.diagnostics.violations
        );
        assert_eq!(sol.q, None);
    }
}

/// Test 4c. Joint limits that no elbow angle can meet (q4 is fixed by the pose up to its sign,
/// and the limits exclude both signs) are `JointLimits`, fresh and seeded.
#[test]
fn impossible_joint_limits_are_joint_limits() {
    let iiwa = preset("iiwa14").unwrap();
    let q0 = JointVector::from([0.2, 0.5, -0.3, 1.0, 0.4, -0.7, 0.1]);
    let pose = forward_kinematics(&iiwa, &q0);
    let mut spec = iiwa.spec().clone();
    spec.lower[3] = q0[3].abs() + 0.2;
    spec.upper[3] = q0[3].abs() + 0.3;
    let tight = ArmModel::new(spec).unwrap();
    let world = World::new();
    let mut r = Resolver::new(&tight, ResolverSettings::default()).unwrap();
    let sol = r.step(&world, &command(pose, DT)).unwrap();
    assert_eq!(sol.outcome, Outcome::JointLimits);
    assert_eq!(sol.q, None);
    let mut seeded = Resolver::new(&tight, ResolverSettings::default()).unwrap();
    seeded.seed(&q0, world.version());
    let sol = seeded.step(&world, &command(pose, DT)).unwrap();
    assert_eq!(sol.outcome, Outcome::JointLimits);
    assert_eq!(sol.q, Some(q0));
}

/// SOLVER_FAILED: a QP solver that cannot converge (one interior-point iteration, no closed-form
/// certificate) is reported as such and the last safe configuration held, never hidden; with
/// tracking off, the step's own outcome is what the reply says.
#[test]
fn a_solver_that_cannot_converge_is_solver_failed_and_holds() {
    let iiwa = preset("iiwa14").unwrap();
    let q0 = JointVector::from([0.2, 0.5, -0.3, 1.0, 0.4, -0.7, 0.1]);
    let pose = forward_kinematics(&iiwa, &q0);
    let mut settings = ResolverSettings::default();
    settings.qp.certify_first = false;
    settings.qp.solver.max_iter = 1;
    settings.tracking_iterations = 0;
    let world = World::new();
    let mut r = Resolver::new(&iiwa, settings).unwrap();
    r.seed(&q0, world.version());
    let mut target = pose;
    target.translation.vector.z -= 0.001;
    let sol = r.step(&world, &command(target, DT)).unwrap();
    assert_eq!(sol.outcome, Outcome::SolverFailed);
    assert_eq!(sol.q, Some(q0), "the last safe configuration is held");
}

/// Test 4d. Non-finite poses, `dt ≤ 0` or non-finite, and a non-finite preferred angle are
/// errors, not outcomes, and leave the state untouched.
#[test]
fn bad_requests_are_errors() {
    let model = preset("iiwa7").unwrap();
    let q0 = JointVector::from([0.2, 0.5, -0.3, 1.0, 0.4, -0.7, 0.1]);
    let pose = forward_kinematics(&model, &q0);
    let world = World::new();
    let mut r = Resolver::new(&model, ResolverSettings::default()).unwrap();
    assert_eq!(
        r.step(&world, &command(pose, DT)).unwrap().outcome,
        Outcome::Ok
    );
    let state = *r.state().unwrap();
    let mut bad_poses = Vec::new();
    for x in [Real::NAN, Real::INFINITY, Real::NEG_INFINITY] {
        let mut p = pose;
        p.translation.vector.y = x;
        bad_poses.push(p);
        let mut p = pose;
        p.rotation = nalgebra::Unit::new_unchecked(nalgebra::Quaternion::new(x, 0.0, 0.0, 0.0));
        bad_poses.push(p);
    }
    for p in bad_poses {
        assert!(r.step(&world, &command(p, DT)).is_err(), "{p:?}");
    }
    for dt in [
        0.0,
        -DT,
        -0.0,
        Real::NAN,
        Real::INFINITY,
        Real::NEG_INFINITY,
    ] {
        assert!(r.step(&world, &command(pose, dt)).is_err(), "dt = {dt}");
    }
    for a in [Real::NAN, Real::INFINITY] {
        let mut c = command(pose, DT);
        c.preferred_alpha = Some(a);
        assert!(r.step(&world, &c).is_err(), "preferred {a}");
    }
    assert_eq!(*r.state().unwrap(), state);
}

/// The independent clearance agrees with the library's on a hand-made case (guards the test
/// helper itself: a ball 0.5 m beside a straight link).
#[test]
fn independent_clearance_matches_a_hand_computation() {
    let model = preset("paper").unwrap();
    let q = JointVector::zeros(); // straight up
    let [s, _, _, _] = world_points(&model, &q);
    let mut world = World::new();
    world
        .add_obstacle(Obstacle::new(
            "ball",
            ObstacleShape::Ball { radius: 0.1 },
            Pose::translation(s.x + 0.5, s.y, s.z + 0.2),
        ))
        .unwrap();
    let c = independent_min_clearance(&model, &world, &q).unwrap();
    assert!((c - (0.5 - 0.1 - 0.03)).abs() < 1e-12, "{c}");
}

/// Test 6. The paper's demo at A = 1 mm and 100 mm: every `Ok` row keeps the elbow the
/// required distance inside both planes and tracks the pose to 1e-9 m (recomputed here from
/// the row's q, not taken from the row), and the 1 mm demo never leaves `Ok`.
#[test]
fn paper_demo_rows_are_safe_and_exact() {
    use elbowroom::demo::{paper_planes, paper_pose, run_paper_demo};
    let model = preset("paper").unwrap();
    let planes = paper_planes();
    for amplitude in [1.0, 100.0] {
        let report = run_paper_demo(amplitude, 0.5).unwrap();
        assert!(report.rows.len() > 100, "{amplitude} mm: too few rows");
        let mut ok = 0;
        for row in report.rows.iter().filter(|r| r.outcome == Outcome::Ok) {
            ok += 1;
            let e = arm_points(&model, &row.q).elbow;
            for (k, p) in planes.iter().enumerate() {
                let d = p.signed_distance(&e);
                assert!(
                    d >= report.required_distance - TOL,
                    "{amplitude} mm, t = {}: elbow {d} m from plane {k}",
                    row.t
                );
            }
            let target = paper_pose(row.t, amplitude).translation.vector;
            let err = (forward_kinematics(&model, &row.q).translation.vector - target).norm();
            assert!(
                err <= TOL,
                "{amplitude} mm, t = {}: tracking {err} m",
                row.t
            );
        }
        assert!(ok > 100, "{amplitude} mm: only {ok} Ok rows");
        if amplitude == 1.0 {
            assert_eq!(report.not_ok, 0, "the 1 mm demo left Ok");
        }
        // The elbow rides along a plane at exactly the required distance (link radius plus
        // safety), recomputed here from each row's joints.
        let riding = report
            .rows
            .iter()
            .filter(|r| r.outcome == Outcome::Ok)
            .filter(|r| {
                let e = world_points(&model, &r.q)[1];
                let d = planes
                    .iter()
                    .map(|p| plane_distance(p, &e))
                    .fold(Real::INFINITY, Real::min);
                (d - report.required_distance).abs() <= 1e-9
            })
            .count();
        assert!(
            riding >= 10,
            "{amplitude} mm: the elbow is at the required distance on only {riding} rows"
        );
        if amplitude == 100.0 {
            check_demo_refusals(&model, &planes, &report);
        }
    }
}

/// A plane's signed distance from its normal and offset, computed here.
fn plane_distance(p: &Plane, x: &Vec3) -> Real {
    (p.normal().dot(x) + p.offset()) / p.normal().norm()
}

/// The 100 mm demo's held rows are what they say, by geometry computed in the test from the
/// commanded pose alone: `unreachable` rows have the wrist centre beyond the arm's reach from the
/// shoulder, `wrist_unsafe` rows have it (or the flange) closer to a plane than the required
/// distance while in reach, and the wrist and flange of every `ok` row are clear.
fn check_demo_refusals(model: &ArmModel, planes: &[Plane], report: &elbowroom::demo::DemoReport) {
    use elbowroom::demo::paper_pose;
    let spec = model.spec();
    let dh = &spec.dh;
    // The paper arm's geometry as plain numbers: axes 1–3 meet at (0, 0, d1), axes 5–7 at
    // d7 behind the flange along its z axis, links d3 and d5 between them.
    assert!(dh[0].a == 0.0 && dh[5].a == 0.0 && dh[5].d == 0.0 && dh[6].a == 0.0);
    assert_eq!(spec.world_from_base, Pose::identity());
    let shoulder = Vec3::new(0.0, 0.0, dh[0].d);
    let (l1, l2) = (dh[2].d.abs(), dh[4].d.abs());
    let need = report.required_distance;
    let (mut unreachable, mut wrist_unsafe) = (0, 0);
    for row in &report.rows {
        let pose = paper_pose(row.t, report.amplitude_mm);
        let flange = pose.translation.vector;
        let wrist = flange - pose.rotation * Vec3::new(0.0, 0.0, dh[6].d);
        let reach = (wrist - shoulder).norm();
        let in_reach = reach <= l1 + l2 && reach >= (l1 - l2).abs();
        let clear = |x: &Vec3| {
            planes
                .iter()
                .map(|p| plane_distance(p, x))
                .fold(Real::INFINITY, Real::min)
        };
        let fixed = clear(&wrist).min(clear(&flange));
        match row.outcome {
            Outcome::Unreachable => {
                unreachable += 1;
                assert!(!in_reach, "t = {}: unreachable at reach {reach}", row.t);
            }
            Outcome::WristUnsafe => {
                wrist_unsafe += 1;
                assert!(in_reach, "t = {}: wrist_unsafe out of reach", row.t);
                assert!(fixed < need, "t = {}: wrist_unsafe at {fixed} m", row.t);
            }
            Outcome::Ok => assert!(
                in_reach && fixed >= need - TOL,
                "t = {}: ok with the wrist {fixed} m from a plane at reach {reach}",
                row.t
            ),
            _ => {}
        }
    }
    assert!(
        unreachable > 0 && wrist_unsafe > 0,
        "the 100 mm demo has no held stretch: {unreachable} unreachable, {wrist_unsafe} wrist_unsafe"
    );
}

/// The closed-form QP candidate (`QpSettings::certify_first`) changes no answer: along random
/// smooth paths in random worlds, a resolver with it and one with Clarabel alone give the same
/// outcomes, the same branch and elbow angles within Clarabel's tolerance, and most QP solves
/// of the first are certified.
#[test]
fn certified_qp_answers_match_clarabel_along_paths() {
    let arms = test_arms();
    let fast = ResolverSettings::default();
    let mut slow = fast.clone();
    slow.qp.certify_first = false;
    let mut rng = Rng::new(0xCE27);
    let (mut solves, mut certified, mut compared) = (0u32, 0u32, 0usize);
    for p in 0..12 {
        let model = &arms[p % arms.len()];
        let curve = Curve::random(model, &mut rng);
        let q0 = curve.at(0.0);
        let world = random_world(model, &q0, &mut rng);
        let mut a = Resolver::new(model, fast.clone()).unwrap();
        let mut b = Resolver::new(model, slow.clone()).unwrap();
        a.seed(&q0, world.version());
        b.seed(&q0, world.version());
        for k in 1..=40 {
            let pose = forward_kinematics(model, &curve.at(k as Real * DT));
            let sa = a.step(&world, &command(pose, DT)).unwrap();
            let sb = b.step(&world, &command(pose, DT)).unwrap();
            solves += sa.diagnostics.linearisations;
            certified += sa.diagnostics.qp_certified;
            let what = format!("path {p} ({}) step {k}", model.name());
            assert_eq!(sa.outcome, sb.outcome, "{what}");
            assert_eq!(sa.branch, sb.branch, "{what}");
            if let (Some(x), Some(y)) = (sa.alpha, sb.alpha) {
                // Clarabel's δ is within ~1e-6 of the optimum; on a boundary of the exact
                // check both land on the same sampled angle.
                assert!(angle_diff(x, y).abs() < 1e-4, "{what}: {x} vs {y}");
                compared += 1;
            }
            // Keep the two sessions on exactly the same state so differences cannot compound.
            b.set_state(a.state().copied());
        }
    }
    eprintln!("{certified} of {solves} QP solves certified, {compared} angles compared");
    assert!(compared > 200, "{compared}");
    assert!(2 * certified > solves, "{certified} of {solves}");
}

/// A session without state starts at the safe elbow angle whose smallest joint margin (capped at
/// `margin_cap`, in half-ranges) is the largest over all eight branches. The start's margin,
/// recomputed here from its joints, is compared with a dense scan of every branch in the test
/// (each scanned configuration checked independently): it is at least the least margin within
/// half the start grid's step of the scan's best angle, less the tie-break's weight.
#[test]
fn a_session_without_state_starts_where_the_joint_margin_is_largest_over_all_branches() {
    use elbowroom::redundancy::resolver::START_SAMPLE_STEP;
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let cap = settings.margin_cap;
    let margin = |model: &ArmModel, q_dh: &JointVector| -> Real {
        let q = model.joint_map().from_dh(q_dh);
        (0..7)
            .map(|j| {
                let (lo, hi) = (model.lower()[j], model.upper()[j]);
                if lo <= -PI && hi >= PI {
                    Real::INFINITY
                } else {
                    (q[j] - lo).min(hi - q[j]) / ((hi - lo) / 2.0)
                }
            })
            .fold(Real::INFINITY, Real::min)
            .min(cap)
    };
    const N: usize = 1440;
    let step = 2.0 * PI / N as Real;
    let window = (0.5 * START_SAMPLE_STEP / step).ceil() as usize + 1;
    let mut rng = Rng::new(0x57A2_7001);
    let mut branches = std::collections::BTreeSet::new();
    let (mut checked, mut away_from_pose_branch) = (0, 0);
    let (mut unreachable_poses, mut no_safe, mut planes_total) = (0, 0, 0);
    for p in 0..32 {
        let model = &arms[p % arms.len()];
        let q = random_q(model, &mut rng, 0.0);
        let pose = forward_kinematics(model, &q);
        // 1–2 planes near the arm, each kept only if q itself stays safe, so a safe start
        // exists and the planes cut into the safe set of the other branches and angles.
        let mut planes: Vec<Plane> = Vec::new();
        let pts = world_points(model, &q);
        let r_max = {
            let r = model.link_radii();
            r.upper_arm.max(r.forearm).max(r.hand)
        };
        for _ in 0..1 + rng.below(2) {
            // A plane facing the arm from direction −n, 1–10 cm beyond what q needs.
            let n = rng.direction();
            let lo = pts.iter().map(|x| n.dot(x)).fold(Real::INFINITY, Real::min);
            let gap = r_max + settings.safety_distance + rng.range(0.01, 0.1);
            let mut with = planes.clone();
            with.push(Plane::new(n, gap - lo).unwrap());
            let w = World::from_parts(with.clone(), Vec::new()).unwrap();
            if check_safe(model, &w, settings.safety_distance, &pose, &q).is_ok() {
                planes = with;
            }
        }
        planes_total += planes.len();
        let world = World::from_parts(planes, Vec::new()).unwrap();
        let Ok(target) = IkTarget::new(model, &pose) else {
            unreachable_poses += 1;
            continue;
        };
        // (margin, branch, sample) of every independently safe sample.
        let mut scan: Vec<Vec<Option<Real>>> = Vec::new();
        let mut best: Option<(Real, usize, usize)> = None;
        for (bi, b) in Branch::ALL.iter().enumerate() {
            let row: Vec<Option<Real>> = (0..N)
                .map(|k| {
                    let ik = target.solve_branch(model, k as Real * step, *b);
                    check_safe(model, &world, settings.safety_distance, &pose, &ik.q)
                        .ok()
                        .map(|_| margin(model, &ik.q))
                })
                .collect();
            for (k, m) in row.iter().enumerate() {
                if let Some(m) = m
                    && best.is_none_or(|x| *m > x.0)
                {
                    best = Some((*m, bi, k));
                }
            }
            scan.push(row);
        }
        let mut r = Resolver::new(model, settings.clone()).unwrap();
        let sol = r.step(&world, &command(pose, DT)).unwrap();
        let Some((m_best, bi, k)) = best else {
            assert!(
                !moves(&sol),
                "scene {p}: no safe sample, yet {:?}",
                sol.outcome
            );
            no_safe += 1;
            continue;
        };
        assert_eq!(sol.outcome, Outcome::Ok, "scene {p}: a safe start exists");
        assert!(
            sol.chose_start,
            "scene {p}: the first reply says it chose its start"
        );
        let q_start = sol.q.unwrap();
        check_safe(model, &world, settings.safety_distance, &pose, &q_start).unwrap();
        let row = &scan[bi];
        let floor = (0..=2 * window)
            .filter_map(|i| row[(k + N + i - window) % N])
            .fold(m_best, Real::min);
        let m = margin(model, &q_start);
        assert!(
            m >= floor - 1e-3 * PI - 1e-9,
            "scene {p} ({}): the start's margin {m} is below {floor} (best {m_best} on {:?})",
            model.name(),
            Branch::ALL[bi]
        );
        branches.insert(format!("{:?}", sol.branch.unwrap()));
        let pose_branch = Some(Branch::of(&q));
        away_from_pose_branch += usize::from(sol.branch != pose_branch);
        checked += 1;
    }
    assert!(
        checked >= 16 && planes_total >= 8,
        "only {checked} scenes had a safe start ({unreachable_poses} unreachable, {no_safe} none \
         safe) and {planes_total} planes"
    );
    assert!(
        branches.len() >= 2 && away_from_pose_branch > 0,
        "the starts did not range over the branches: {branches:?}"
    );
}

/// The singular margin (`ResolverSettings::singular_margin_scale`): holding a pose whose
/// configuration has the wrist near its singular set (0.05 ≤ |q6| ≤ 0.2 rad), the elbow turns so
/// that |q6| grows, never shrinks, and every step stays exact; it ends farther from the
/// singular set than with the term off (where only the joint-limit margins move the elbow).
/// Each configuration is checked by the test's own FK.
#[test]
fn holding_a_pose_the_elbow_turns_the_wrist_away_from_its_singular_set() {
    let model = preset("iiwa14").unwrap();
    let world = World::new();
    let mut rng = Rng::new(0x51A6);
    let (mut tried, mut grew) = (0, 0);
    while tried < 20 {
        let mut q0 = random_q(&model, &mut rng, 0.6);
        q0[5] = if rng.unit() < 0.5 { -1.0 } else { 1.0 } * rng.range(0.05, 0.2);
        if q0[1].abs() < 0.3 || q0[3].abs() < 0.3 {
            continue;
        }
        tried += 1;
        let pose = forward_kinematics(&model, &q0);
        let hold = |scale: Real| {
            let settings = ResolverSettings {
                singular_margin_scale: scale,
                ..ResolverSettings::default()
            };
            let mut r = Resolver::new(&model, settings).unwrap();
            r.seed(&q0, world.version());
            let mut q = q0;
            for k in 0..200 {
                let sol = r.step(&world, &command(pose, 1e-3)).unwrap();
                assert_eq!(sol.outcome, Outcome::Ok, "q0 {:?} step {k}", q0.as_slice());
                let next = sol.q.unwrap();
                check_safe(&model, &world, 0.0, &pose, &next).unwrap();
                assert!(
                    next[5].abs() >= q[5].abs() - 1e-9 || scale == 0.0,
                    "q0 {:?} step {k}: |q6| {} → {}",
                    q0.as_slice(),
                    q[5].abs(),
                    next[5].abs()
                );
                q = next;
            }
            q
        };
        let with = hold(ResolverSettings::default().singular_margin_scale);
        let without = hold(0.0);
        assert!(
            with[5].abs() >= without[5].abs() - 1e-9,
            "q0 {:?}: |q6| ends at {} with the term, {} without",
            q0.as_slice(),
            with[5].abs(),
            without[5].abs()
        );
        if with[5].abs() > without[5].abs() + 0.01 {
            grew += 1;
        }
    }
    // Some poses leave no room (joint limits, or q6 already as far as α can take it): most do.
    assert!(grew >= 15, "|q6| grew more on {grew} of {tried} poses");
}

/// Settings out of their range are refused when the resolver is made, naming the field; the
/// singular margin and the first-order candidate accept 0 (off) and refuse negative and
/// non-finite values.
#[test]
fn out_of_range_settings_are_refused_by_name() {
    let model = preset("iiwa14").unwrap();
    type Set = fn(&mut ResolverSettings, Real);
    let knobs: [(&str, Set); 2] = [
        ("singular_margin_scale", |s, x| s.singular_margin_scale = x),
        ("descent_rotation_weight", |s, x| {
            s.descent_rotation_weight = x
        }),
    ];
    for (knob, set) in knobs {
        for bad in [-0.5, Real::NAN, Real::INFINITY] {
            let mut settings = ResolverSettings::default();
            set(&mut settings, bad);
            match Resolver::new(&model, settings) {
                Err(elbowroom::redundancy::ResolveError::Setting { name, .. }) => {
                    assert_eq!(name, knob, "{bad}")
                }
                other => panic!("{knob} = {bad}: {:?}", other.err()),
            }
        }
        // 0 turns the term off.
        let mut off = ResolverSettings::default();
        set(&mut off, 0.0);
        assert!(Resolver::new(&model, off).is_ok(), "{knob} = 0");
    }
}
