//! Whole-path planning (`plan_path`): every `Ok` waypoint passes the same
//! independent check as the online resolver's answers (planes, balls and boxes), consecutive
//! `Ok` waypoints respect the α rate on the continuous elbow coordinate, the elbow displacement
//! the wrist motion allows and every joint's speed limit (`util::continuity`), and the plan is
//! at least as smooth (sum of squared second differences of the continuous elbow coordinate) as
//! the online resolver on the same path. Paths whose wrist crosses the reference's singular set
//! keep the elbow continuous through `plan_path`, `PlanPath` over gRPC and the CLI `path`
//! alike.

use std::io::Write as _;
use std::process::{Command as Process, Stdio};

use crate::util::continuity::{elbow_rotation, step_failures};
use crate::util::geometry::{IndependentArm, array, check_configuration};
use crate::util::server::TestServer;
use crate::util::{
    Rng, TOL, check_safe, independent_min_clearance, plane_through, pose_at, random_q, test_arms,
    world_points,
};
use elbowroom::kinematics::{elbow_angle, elbow_circle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{
    Command, Outcome, PathSettings, Resolver, ResolverSettings, plan_path,
};
use elbowroom::robot::{ArmModel, Catalogue};
use elbowroom::service::ServiceConfig;
use elbowroom::service::pb;
use elbowroom::service::pb::redundancy_client::RedundancyClient;
use elbowroom::world::{Obstacle, ObstacleShape, World};
use nalgebra::{Quaternion, Translation3, UnitQuaternion};

const DT: Real = 0.01;
const STEPS: usize = 50;

/// The continuous elbow coordinate of a sequence of configurations (DH): the first α_E, then
/// the elbow's rotation about each new shoulder–wrist axis added up (`util::continuity`).
fn continuous_alphas(model: &ArmModel, qs: &[JointVector]) -> Vec<Real> {
    let mut u: Vec<Real> = Vec::with_capacity(qs.len());
    for (k, q) in qs.iter().enumerate() {
        u.push(match k {
            0 => elbow_angle(model, q),
            _ => u[k - 1] + elbow_rotation(model, &qs[k - 1], q),
        });
    }
    u
}

/// Σ (θ_{k+1} − 2θ_k + θ_{k−1})² of the continuous elbow coordinate θ of `qs`.
fn second_difference_energy(model: &ArmModel, qs: &[JointVector]) -> Real {
    continuous_alphas(model, qs)
        .windows(3)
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

/// A world of 0–2 planes near the start configuration (the base kept 5 cm safe) and 0–3
/// obstacles, balls and boxes, beside the start elbow circle: each 0.1–0.25 m out from the
/// elbow turned 0.8–π rad about the shoulder–wrist axis, so they shape the elbow's safe set
/// without covering it, and at least 5 cm clear of the start configuration.
fn random_world(model: &ArmModel, q0: &JointVector, rng: &mut Rng) -> World {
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
    let (s, e, w) = (pts[0], pts[1], pts[2]);
    let axis = nalgebra::Unit::new_normalize(w - s);
    let mut obstacles = Vec::new();
    for i in 0..rng.below(4) {
        let turn = rng.range(0.8, PI) * if rng.below(2) == 0 { 1.0 } else { -1.0 };
        let elbow = UnitQuaternion::from_axis_angle(&axis, turn) * (e - s);
        let out = (elbow - axis.into_inner() * axis.dot(&elbow)).normalize();
        let centre = s + elbow + out * rng.range(0.1, 0.25);
        let shape = if i % 2 == 0 {
            ObstacleShape::Ball {
                radius: rng.range(0.03, 0.08),
            }
        } else {
            ObstacleShape::Cuboid {
                half_extents: Vec3::new(
                    rng.range(0.02, 0.08),
                    rng.range(0.02, 0.08),
                    rng.range(0.02, 0.08),
                ),
            }
        };
        let rot = rng.rotation();
        let o = Obstacle::new(format!("o{i}"), shape, pose_at(&centre, rot));
        let one = World::from_parts(Vec::new(), vec![o.clone()]).unwrap();
        if independent_min_clearance(model, &one, q0).is_some_and(|c| c >= 0.05) {
            obstacles.push(o);
        }
    }
    World::from_parts(planes, obstacles).unwrap()
}

/// Test 5. Random smooth paths (random arm, 0–2 planes, 0–3 balls and boxes): the plan is
/// feasible at every `Ok` waypoint; between consecutive `Ok` waypoints it keeps the α rate on
/// the continuous coordinate, the elbow displacement the wrist motion allows and every joint's
/// speed limit; and it is no rougher than the online resolver over the same commands whenever
/// both are `Ok` everywhere.
#[test]
fn planned_paths_are_feasible_rate_limited_and_smoother_than_online() {
    const PATHS: usize = 12;
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let mut rng = Rng::new(0x9A7_0005);
    let (mut ok_waypoints, mut compared, mut obstacles, mut flagged) = (0, 0, 0, 0);
    let mut failures = Vec::new();
    for p in 0..PATHS {
        let model = &arms[p % arms.len()];
        let (q0, poses) = smooth_path(model, &mut rng);
        let world = random_world(model, &q0, &mut rng);
        obstacles += world.scene().len();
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
        let mut prev: Option<(usize, JointVector)> = None;
        for (k, wp) in plan.waypoints.iter().enumerate() {
            if wp.outcome != Outcome::Ok {
                flagged += usize::from(wp.q.is_some());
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
            if let Some((j, q_prev)) = prev
                && j + 1 == k
            {
                failures.extend(step_failures(
                    model,
                    &q_prev,
                    &q,
                    DT,
                    settings.alpha_rate,
                    None,
                    &format!("path {p} ({}) waypoints {j}→{k}", model.name()),
                ));
            }
            prev = Some((k, q));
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
                        measured: None,
                    },
                )
                .unwrap();
            if sol.outcome == Outcome::Ok {
                online.push(sol.q.unwrap());
            }
        }
        let planned: Vec<JointVector> = plan
            .waypoints
            .iter()
            .filter(|w| w.outcome == Outcome::Ok)
            .map(|w| w.q.unwrap())
            .collect();
        if online.len() == STEPS && planned.len() == STEPS {
            compared += 1;
            let (ep, eo) = (
                second_difference_energy(model, &planned),
                second_difference_energy(model, &online),
            );
            // Slack for the solvers' tolerances, named: 1e-9 rad² absolute.
            if ep > eo + 1e-9 {
                failures.push(format!(
                    "path {p} ({}): planned Σ(Δ²θ)² = {ep:e} > online {eo:e}",
                    model.name()
                ));
            }
        }
    }
    eprintln!(
        "paths: {ok_waypoints} Ok waypoints, {flagged} flagged with a configuration, \
         {obstacles} obstacles, {compared} paths compared for smoothness"
    );
    assert!(
        failures.is_empty(),
        "{} failures: {:#?}",
        failures.len(),
        &failures[..failures.len().min(10)]
    );
    assert!(ok_waypoints >= PATHS * STEPS / 2, "too few Ok waypoints");
    assert!(obstacles >= PATHS / 2, "too few obstacles to test against");
    // Online iiwa sessions are often VelocityLimited (see the resolver module), so only paths
    // where both are Ok at every waypoint are compared; demand at least a third of them.
    assert!(compared * 3 >= PATHS, "too few paths to compare");
}

/// A path too fast for the iiwa 14's joints (every joint swinging at up to 3 rad/s, its limits
/// are 1.3–2.4 rad/s): waypoints whose joints would outrun a limit are flagged, never `Ok`, and
/// every `Ok` step is within every limit, checked from the returned joints.
#[test]
fn joint_speeds_over_each_dt_are_checked_and_violations_are_not_ok() {
    let arms = test_arms();
    let settings = ResolverSettings::default();
    let dt = 0.004;
    for model in [&arms[2], &arms[3]] {
        let mid = JointVector::from([0.2, 0.6, -0.3, -1.3, 0.4, 0.9, 0.1]);
        let q = |t: Real| JointVector::from_fn(|j, _| mid[j] + 0.3 * (10.0 * t + j as Real).sin());
        let commands: Vec<(Pose, Real)> = (0..200)
            .map(|k| (forward_kinematics(model, &q(k as Real * dt)), dt))
            .collect();
        let plan = plan_path(
            model,
            &World::new(),
            &commands,
            &settings,
            &PathSettings::default(),
            Some(&q(0.0)),
        )
        .unwrap();
        let mut failures = Vec::new();
        let mut velocity_limited = 0;
        for k in 1..plan.waypoints.len() {
            let (a, b) = (&plan.waypoints[k - 1], &plan.waypoints[k]);
            velocity_limited += usize::from(b.outcome == Outcome::VelocityLimited);
            if a.outcome == Outcome::Ok && b.outcome == Outcome::Ok {
                failures.extend(step_failures(
                    model,
                    &a.q.unwrap(),
                    &b.q.unwrap(),
                    dt,
                    settings.alpha_rate,
                    None,
                    &format!("{} waypoints {}→{k}", model.name(), k - 1),
                ));
            }
        }
        assert!(failures.is_empty(), "{failures:#?}");
        assert!(
            velocity_limited > 0,
            "{}: the path never outruns a joint, so this test checks nothing",
            model.name()
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The wrist crossing the reference direction's singular set.
// ---------------------------------------------------------------------------------------------

/// An iiwa 14 without joint position limits (its DH rows, link radii and speed limits; the
/// preset's stereographic reference, singular on the half-line straight below the shoulder,
/// e_t = −z): unlike the preset, it can put its wrist on that half-line.
const IIWA14_FREE: &str = r#"
[[robot]]
name = "iiwa14-free"
link_radii = { upper_arm = 0.07, forearm = 0.06, hand = 0.05 }
reference = { kind = "stereographic", e_t = [0.0, 0.0, -1.0], e_r = [-1.0, 0.0, 0.0] }
[[robot.joint]]
alpha_sign = -1
d = 0.36
velocity_deg_s = 85
[[robot.joint]]
alpha_sign = 1
d = 0.0
velocity_deg_s = 85
[[robot.joint]]
alpha_sign = 1
d = 0.42
velocity_deg_s = 100
[[robot.joint]]
alpha_sign = -1
d = 0.0
velocity_deg_s = 75
[[robot.joint]]
alpha_sign = -1
d = 0.4
velocity_deg_s = 130
[[robot.joint]]
alpha_sign = 1
d = 0.0
velocity_deg_s = 135
[[robot.joint]]
d = 0.126
velocity_deg_s = 135
"#;

/// The built-in robots and [`IIWA14_FREE`].
fn crossing_catalogue() -> Catalogue {
    let mut c = Catalogue::builtin();
    c.add_toml(IIWA14_FREE, std::path::Path::new("iiwa14-free.toml"))
        .expect("the robot file is valid");
    c
}

/// Time step of the crossing paths (s) and the wrist's speed (m/s): 0.2 mm per step.
const CROSS_DT: Real = 0.002;
const CROSS_SPEED: Real = 0.1;
/// Waypoints on each side of the closest approach.
const CROSS_HALF: usize = 60;
/// The wrist's closest distance to the singular line (m): on it, then ever closer misses.
const MISSES: [Real; 4] = [0.0, 1e-8, 1e-6, 1e-4];
/// No joint of a continuous plan comes anywhere near this step (rad) on these paths: the wrist
/// moves 0.2 mm per step, away from every joint singularity (the hand points along S→W, so
/// q6 stays bent; the elbow is off the axis, so q2 does too). The jump it guards against
/// swings q1 and q7 by ≈ π.
const MAX_JOINT_STEP: Real = 0.05;

/// One crossing: the robot, the wrist's height above the shoulder (m, < 0 below) and its miss
/// distance from the vertical line through the shoulder (m).
#[derive(Debug, Clone, Copy)]
struct Crossing {
    robot: &'static str,
    height: Real,
    miss: Real,
}

/// Every crossing tested: `paper` (conventional, singular on the whole vertical line) above and
/// below the shoulder, and `iiwa14-free` (stereographic) below it, on its singular half-line.
fn crossings() -> Vec<Crossing> {
    let mut v = Vec::new();
    for miss in MISSES {
        for height in [0.3, -0.3] {
            v.push(Crossing {
                robot: "paper",
                height,
                miss,
            });
        }
        v.push(Crossing {
            robot: "iiwa14-free",
            height: -0.35,
            miss,
        });
    }
    v
}

/// The flange poses of a crossing: the wrist on a straight line along base x at
/// [`CROSS_SPEED`], `miss` m from the vertical line through the shoulder (in y) and `height` m
/// above it; the middle waypoint is the closest approach, exactly (x = 0). The flange keeps one
/// orientation, its z axis pointing away from the shoulder (+z above it, −z below), so the hand
/// stays clear of the forearm's direction.
fn crossing_path(model: &ArmModel, c: Crossing) -> Vec<Pose> {
    let s = model.shoulder();
    // (w, i, j, k): the identity, or a half turn about x (z → −z), both exact.
    let rotation = if c.height > 0.0 {
        UnitQuaternion::identity()
    } else {
        UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
    };
    let z7 = rotation * Vec3::z();
    (0..=2 * CROSS_HALF)
        .map(|k| {
            let x = (k as Real - CROSS_HALF as Real) * CROSS_SPEED * CROSS_DT;
            let wrist = s + Vec3::new(x, c.miss, c.height);
            let p = wrist + z7 * model.d_wf();
            Pose::from_parts(Translation3::new(p.x, p.y, p.z), rotation)
        })
        .collect()
}

/// The independent checks of one planned crossing: every waypoint `Ok` with a configuration
/// (robot convention) that reaches its pose, its α_E in the robot's own reference, and every
/// step continuous ([`step_failures`] with [`MAX_JOINT_STEP`]). `via` names the entry point.
fn crossing_failures(
    model: &ArmModel,
    c: Crossing,
    via: &str,
    rows: &[(String, Option<Real>, Option<JointVector>)],
) -> Vec<String> {
    let poses = crossing_path(model, c);
    let settings = ResolverSettings::default();
    let mut failures = Vec::new();
    let what = |k: usize| format!("{via} {c:?} waypoint {k}");
    assert_eq!(rows.len(), poses.len(), "{via} {c:?}");
    let mut prev: Option<JointVector> = None;
    for (k, (outcome, alpha, q_user)) in rows.iter().enumerate() {
        let Some(q_user) = q_user.filter(|_| outcome == "ok") else {
            failures.push(format!("{}: outcome {outcome}", what(k)));
            prev = None;
            continue;
        };
        let q = model.joint_map().to_dh(&q_user);
        let arm = IndependentArm::new(model.spec());
        let pose = poses[k].to_homogeneous();
        if let Err(e) = check_configuration(&arm, &[], &[], 0.0, &pose, &array(&q_user), TOL) {
            failures.push(format!("{}: {e}", what(k)));
        }
        // α_E is the elbow's angle on the commanded pose's circle, in the robot's reference. (On
        // the singular set itself `elbow_angle(q)` would re-derive the frame from FK's wrist,
        // which rounding puts 1e-17 m off the line: any angle at all.)
        let circle = elbow_circle(model, &poses[k]).expect("the crossings are reachable");
        let [_, elbow, _, _] = arm.points(&array(&q));
        let elbow = model
            .world_from_base()
            .inverse_transform_point(&elbow.into())
            .coords;
        let a = circle.angle_of(&elbow).expect("the elbow is off the axis");
        match alpha {
            Some(wa) if angle_diff(*wa, a).abs() <= 1e-9 => {}
            _ => failures.push(format!("{}: α {alpha:?} but the elbow is at {a}", what(k))),
        }
        if let Some(q_prev) = prev {
            failures.extend(step_failures(
                model,
                &q_prev,
                &q,
                CROSS_DT,
                settings.alpha_rate,
                Some(MAX_JOINT_STEP),
                &format!("{via} {c:?} waypoints {}→{k}", k - 1),
            ));
        }
        prev = Some(q);
    }
    failures
}

fn assert_no_failures(failures: &[String]) {
    assert!(
        failures.is_empty(),
        "{} failures: {:#?}",
        failures.len(),
        &failures[..failures.len().min(12)]
    );
}

/// `plan_path` itself through every crossing.
#[test]
fn plan_path_keeps_the_elbow_continuous_across_the_singular_set() {
    let catalogue = crossing_catalogue();
    let mut failures = Vec::new();
    for c in crossings() {
        let model = catalogue.get(c.robot).unwrap();
        let commands: Vec<(Pose, Real)> = crossing_path(model, c)
            .into_iter()
            .map(|p| (p, CROSS_DT))
            .collect();
        let plan = plan_path(
            model,
            &World::new(),
            &commands,
            &ResolverSettings::default(),
            &PathSettings::default(),
            None,
        )
        .unwrap();
        let rows: Vec<_> = plan
            .waypoints
            .iter()
            .map(|w| {
                (
                    w.outcome.name().to_string(),
                    w.alpha,
                    w.q.map(|q| model.joint_map().from_dh(&q)),
                )
            })
            .collect();
        failures.extend(crossing_failures(model, c, "plan_path", &rows));
    }
    assert_no_failures(&failures);
}

fn pb_pose(p: &Pose) -> pb::Pose {
    let (t, q) = (p.translation.vector, p.rotation.coords);
    pb::Pose {
        translation: Some(pb::Vec3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        rotation: Some(pb::Quaternion {
            x: q.x,
            y: q.y,
            z: q.z,
            w: q.w,
        }),
    }
}

/// `PlanPath` over gRPC, on a server on `127.0.0.1:0` serving [`crossing_catalogue`].
#[tokio::test]
async fn plan_path_rpc_keeps_the_elbow_continuous_across_the_singular_set() {
    let catalogue = crossing_catalogue();
    let server = TestServer::start_with(crossing_catalogue(), ServiceConfig::default()).await;
    let channel = server.channel().await;
    let mut client = RedundancyClient::new(channel);
    let mut failures = Vec::new();
    for c in crossings() {
        let model = catalogue.get(c.robot).unwrap();
        let waypoints = crossing_path(model, c)
            .iter()
            .map(|p| pb::PathPoint {
                base_from_flange: Some(pb_pose(p)),
                dt: CROSS_DT,
                preferred_alpha: None,
            })
            .collect();
        let plan = client
            .plan_path(pb::PlanPathRequest {
                robot: c.robot.into(),
                waypoints,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let rows: Vec<_> = plan
            .waypoints
            .iter()
            .map(|w| {
                let outcome = pb::Outcome::try_from(w.outcome)
                    .map_or("unknown", |o| o.as_str_name())
                    .trim_start_matches("OUTCOME_")
                    .to_lowercase();
                let q = (w.q.len() == 7).then(|| JointVector::from_column_slice(&w.q));
                (outcome, w.alpha, q)
            })
            .collect();
        failures.extend(crossing_failures(model, c, "PlanPath", &rows));
    }
    server.stop().await;
    assert_no_failures(&failures);
}

/// The CLI `path`, with [`IIWA14_FREE`] given as `--config`.
#[test]
fn cli_path_keeps_the_elbow_continuous_across_the_singular_set() {
    let catalogue = crossing_catalogue();
    let dir = std::env::temp_dir().join(format!("elbowroom-crossing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("iiwa14-free.toml");
    std::fs::write(&config, IIWA14_FREE).unwrap();
    let mut failures = Vec::new();
    for c in crossings() {
        let model = catalogue.get(c.robot).unwrap();
        let mut input = String::new();
        for p in crossing_path(model, c) {
            let m = p.to_homogeneous();
            let row: Vec<String> = (0..16).map(|i| format!("{}", m[(i / 4, i % 4)])).collect();
            input.push_str(&row.join(","));
            input.push('\n');
        }
        let mut child = Process::new(env!("CARGO_BIN_EXE_elbowroom"))
            .args(["path", "--robot", c.robot, "--dt", &CROSS_DT.to_string()])
            .args(["--config", config.to_str().unwrap()])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the binary runs");
        child
            .stdin
            .take()
            .unwrap()
            .write_all(input.as_bytes())
            .unwrap();
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8(out.stdout).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(elbowroom::cli::RESOLVE_HEADER));
        let rows: Vec<_> = lines
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                assert_eq!(f.len(), 12, "{l}");
                let alpha = f[3].parse::<Real>().ok();
                let q: Vec<Real> = f[4..11].iter().filter_map(|x| x.parse().ok()).collect();
                let q = (q.len() == 7).then(|| JointVector::from_column_slice(&q));
                (f[1].to_string(), alpha, q)
            })
            .collect();
        failures.extend(crossing_failures(model, c, "cli path", &rows));
    }
    std::fs::remove_dir_all(&dir).ok();
    assert_no_failures(&failures);
}

/// A path longer than one QP window (2048 waypoints) is smoothed window by window: every
/// waypoint still comes back `Ok`, and every step, across the windows' shared waypoints too,
/// passes the tests' own rate and joint-speed check.
#[test]
fn long_paths_are_smoothed_in_windows_without_breaking_a_step() {
    let cat = Catalogue::builtin();
    let m = cat.get("iiwa14").unwrap();
    let q0 = m.joint_map().to_dh(&JointVector::from_column_slice(&[
        0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3,
    ]));
    let p0 = forward_kinematics(m, &q0);
    let n = 5000;
    let dt = 0.01;
    let commands: Vec<(Pose, Real)> = (0..n)
        .map(|i| {
            let phase = 2.0 * PI * i as Real / 1500.0;
            let mut p = p0;
            p.translation.vector += Vec3::new(0.0, 0.05 * phase.sin(), 0.05 * (1.0 - phase.cos()));
            (p, dt)
        })
        .collect();
    let settings = ResolverSettings::default();
    let path = PathSettings {
        samples: 90,
        ..PathSettings::default()
    };
    let plan = plan_path(m, &World::new(), &commands, &settings, &path, Some(&q0)).unwrap();
    assert!(plan.qp_status.len() >= 3, "{:?}", plan.qp_status.len());
    let mut failures = Vec::new();
    for (i, w) in plan.waypoints.iter().enumerate() {
        assert_eq!(w.outcome, Outcome::Ok, "waypoint {i}");
        if i > 0 {
            let (a, b) = (plan.waypoints[i - 1].q.unwrap(), w.q.unwrap());
            failures.extend(step_failures(
                m,
                &a,
                &b,
                dt,
                settings.alpha_rate,
                None,
                &format!("step {i}"),
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
