//! Whole-path planning (`plan_path`, DESIGN §3 "Paths"): every `Ok` waypoint passes the same
//! independent check as the online resolver's answers, consecutive `Ok` waypoints respect the
//! α rate, and the plan is at least as smooth (sum of squared second differences of α) as the
//! online resolver on the same path.

use crate::util::{Rng, TOL, check_safe, plane_through, random_q, test_arms, world_points};
use elbowroom::kinematics::{elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, angle_diff};
use elbowroom::redundancy::{
    Command, Outcome, PathSettings, Resolver, ResolverSettings, plan_path,
};
use elbowroom::robot::ArmModel;
use elbowroom::world::World;

const DT: Real = 0.01;
const STEPS: usize = 50;

/// Σ (α_{k+1} − 2α_k + α_{k−1})² of an angle sequence, unwrapped.
fn second_difference_energy(alphas: &[Real]) -> Real {
    let mut u = Vec::with_capacity(alphas.len());
    for &a in alphas {
        let next = match u.last() {
            Some(&p) => p + angle_diff(a, p),
            None => a,
        };
        u.push(next);
    }
    u.windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).powi(2))
        .sum()
}

fn smooth_path(model: &ArmModel, rng: &mut Rng) -> (JointVector, Vec<Pose>) {
    let c = random_q(model, rng, 0.6);
    let a = JointVector::from_fn(|_, _| rng.range(0.0, 0.4));
    let w = JointVector::from_fn(|_, _| rng.range(0.3, 1.5));
    let phi = JointVector::from_fn(|_, _| rng.range(0.0, 2.0 * PI));
    let q = |t: Real| JointVector::from_fn(|j, _| c[j] + a[j] * (w[j] * t + phi[j]).sin());
    let poses = (0..STEPS)
        .map(|k| forward_kinematics(model, &q(k as Real * DT)))
        .collect();
    (q(0.0), poses)
}

/// A world of 0–2 planes near the start configuration, the base kept 5 cm safe.
fn random_planes(model: &ArmModel, q0: &JointVector, rng: &mut Rng) -> World {
    let base = model.world_from_base().translation.vector;
    let pts = world_points(model, q0);
    let mut planes = Vec::new();
    for _ in 0..rng.below(3) {
        let p = pts[1] + rng.direction() * rng.range(0.05, 0.4);
        let plane = plane_through(&p, &rng.direction(), &base);
        if plane.signed_distance(&base) >= 0.05 {
            planes.push(plane);
        }
    }
    World::from_parts(planes, Vec::new()).unwrap()
}

/// Test 5. Random smooth paths (random arm, 0–2 planes): the plan is feasible at every `Ok`
/// waypoint, rate limited between consecutive `Ok` waypoints, and no rougher than the online
/// resolver over the same commands whenever both are `Ok` everywhere.
#[test]
fn planned_paths_are_feasible_rate_limited_and_smoother_than_online() {
    const PATHS: usize = 9;
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let rate = settings.alpha_rate * DT;
    let mut rng = Rng::new(0x9A7_0005);
    let (mut ok_waypoints, mut compared) = (0, 0);
    let mut failures = Vec::new();
    for p in 0..PATHS {
        let model = &arms[p % arms.len()];
        let (q0, poses) = smooth_path(model, &mut rng);
        let world = random_planes(model, &q0, &mut rng);
        let commands: Vec<(Pose, Real)> = poses.iter().map(|x| (*x, DT)).collect();
        let plan = plan_path(
            model,
            &world,
            &commands,
            &settings,
            &PathSettings::default(),
            Some(&q0),
        )
        .unwrap();
        assert_eq!(plan.waypoints.len(), STEPS);
        let mut prev: Option<(usize, Real)> = None;
        for (k, wp) in plan.waypoints.iter().enumerate() {
            if wp.outcome != Outcome::Ok {
                prev = None;
                continue;
            }
            ok_waypoints += 1;
            let q = wp.q.expect("an Ok waypoint has q");
            match check_safe(model, &world, settings.safety_distance, &poses[k], &q) {
                Ok(_) => {}
                Err(e) => failures.push(format!("path {p} waypoint {k}: {e}")),
            }
            let a = elbow_angle(model, &q);
            if let Some(wa) = wp.alpha
                && angle_diff(wa, a).abs() > TOL
            {
                failures.push(format!("path {p} waypoint {k}: α {wa} but α_E(q) = {a}"));
            }
            if let Some((j, pa)) = prev
                && j + 1 == k
            {
                let d = angle_diff(a, pa).abs();
                if d > rate + TOL {
                    failures.push(format!(
                        "path {p} waypoints {j}→{k}: |Δα| = {d} > {rate} (excess {})",
                        d - rate
                    ));
                }
            }
            prev = Some((k, a));
        }
        // The online resolver over the same commands, seeded from the same start.
        let mut r = Resolver::new(model, settings.clone()).unwrap();
        r.seed(&q0, world.version());
        let mut online = Vec::with_capacity(STEPS);
        for pose in &poses {
            let sol = r
                .step(
                    &world,
                    &Command {
                        base_from_flange: *pose,
                        dt: DT,
                        preferred_alpha: None,
                    },
                )
                .unwrap();
            if sol.outcome == Outcome::Ok {
                online.push(sol.alpha.unwrap());
            }
        }
        let planned: Vec<Real> = plan
            .waypoints
            .iter()
            .filter(|w| w.outcome == Outcome::Ok)
            .map(|w| w.alpha.unwrap())
            .collect();
        if online.len() == STEPS && planned.len() == STEPS {
            compared += 1;
            let (ep, eo) = (
                second_difference_energy(&planned),
                second_difference_energy(&online),
            );
            // Relative slack for the solvers' tolerances, named: 1e-9 rad² absolute.
            if ep > eo + 1e-9 {
                failures.push(format!(
                    "path {p} ({}): planned Σ(Δ²α)² = {ep:e} > online {eo:e}",
                    model.name()
                ));
            }
        }
    }
    eprintln!("paths: {ok_waypoints} Ok waypoints, {compared} paths compared for smoothness");
    assert!(
        failures.is_empty(),
        "{} failures: {:#?}",
        failures.len(),
        &failures[..failures.len().min(10)]
    );
    assert!(ok_waypoints >= PATHS * STEPS / 2, "too few Ok waypoints");
    // Online iiwa sessions are often VelocityLimited (see the resolver module), so only paths
    // where both are Ok at every waypoint are compared; demand at least a third of them.
    assert!(compared * 3 >= PATHS, "too few paths to compare");
}
