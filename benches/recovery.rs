//! Recovery bench: how the online resolver follows targets that run ahead of its limits, on the
//! iiwa 14 at 1 kHz. Run with `cargo bench --bench recovery`; it prints one table row per
//! scenario family:
//!
//! - (a) a 3 cm step of the target, which then stands still;
//! - (b) random smooth flange paths at 1×, 2.5× and 5× a comfortable speed (peak ≈ 0.2, 0.5,
//!   1.0 m/s), free space, each followed by 0.5 s of standing still;
//! - (c) the same at 2.5× with 16 balls placed 3–12 cm from the links along the free-space run;
//! - (d) a path that leaves the reachable workspace for a stretch and comes back;
//! - (e) a wall that closes in on the elbow while the flange stands still: the only safe
//!   continuation is the elbow swinging away ahead of it.
//!
//! Per family: the fraction of exact (`ok`) steps, the largest and mean lag (position mm,
//! orientation mrad), the time from the target stopping to exact again (largest over the
//! family, ms, with the largest physical lower bound `max_j |Δq_j| / v_j` for the joints' own
//! motion over that stretch), steps held, per-step time median and p99 (µs, every step
//! including tracking ones), and violations of joint limits, joint speeds, α rate and clearance
//! found by an independent re-check of every commanded configuration.

use std::time::Instant;

use elbowroom::kinematics::{arm_points, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{Command, Outcome, Plane, Resolver, ResolverSettings, pose_error};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{LinkCapsules, Obstacle, ObstacleShape, World, clearance};
use nalgebra::{Translation3, UnitQuaternion};
use rand::{RngExt, SeedableRng, rngs::StdRng};

const DT: Real = 1e-3;

/// A configuration away from the limits and the singular configurations.
fn regular_q(arm: &ArmModel, rng: &mut StdRng) -> JointVector {
    loop {
        let q = JointVector::from_fn(|j, _| {
            rng.random_range(arm.lower()[j] * 0.6..arm.upper()[j] * 0.6)
        });
        if [1, 3, 5].iter().all(|&j| q[j].abs() > 0.3) {
            return q;
        }
    }
}

/// A smooth flange path around `start`: sines on each position axis and rotation-vector
/// component, peak flange speed about `speed` m/s.
fn wave_path(start: &Pose, speed: Real, steps: usize, rng: &mut StdRng) -> Vec<Pose> {
    let amp = Vec3::from_fn(|_, _| rng.random_range(0.04..0.12));
    let rot = Vec3::from_fn(|_, _| rng.random_range(0.0..0.25));
    let ph = Vec3::from_fn(|_, _| rng.random_range(0.0..2.0 * PI));
    let w = speed / amp.norm();
    (0..steps)
        .map(|k| {
            let t = k as Real * DT;
            let wave =
                |a: &Vec3| Vec3::from_fn(|i, _| a[i] * ((w * t + ph[i]).sin() - ph[i].sin()));
            let p = start.translation.vector + wave(&amp);
            let r = UnitQuaternion::from_scaled_axis(wave(&rot)) * start.rotation;
            Pose::from_parts(Translation3::from(p), r)
        })
        .collect()
}

/// One scenario: a seed configuration, a target per step, a world per step, and the step at
/// which the target stops moving (it stands still from there to the end).
struct Scenario {
    q0: JointVector,
    targets: Vec<Pose>,
    worlds: Vec<World>,
    stop: usize,
}

#[derive(Default)]
struct Family {
    steps: usize,
    exact: usize,
    held: usize,
    lag_mm: Vec<Real>,
    lag_mrad: Vec<Real>,
    catch_up_ms: Vec<Real>,
    min_ms: Vec<Real>,
    never: usize,
    times_us: Vec<Real>,
    v_limits: usize,
    v_speed: usize,
    v_rate: usize,
    v_clear: usize,
}

fn run(arm: &ArmModel, s: &Scenario, fam: &mut Family) {
    let settings = ResolverSettings::default();
    let mut r = Resolver::new(arm, settings.clone()).unwrap();
    r.seed(&s.q0, s.worlds[0].version());
    let mut prev = s.q0;
    let mut q_at_stop = None;
    let mut exact_at = None;
    for (k, target) in s.targets.iter().enumerate() {
        let world = &s.worlds[k.min(s.worlds.len() - 1)];
        let t0 = Instant::now();
        let sol = r.step(world, &Command::new(*target, DT)).unwrap();
        fam.times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        fam.steps += 1;
        if k == s.stop {
            q_at_stop = Some(prev);
        }
        match sol.outcome {
            Outcome::Ok => {
                fam.exact += 1;
                if k >= s.stop && exact_at.is_none() {
                    exact_at = Some(k);
                }
            }
            Outcome::Tracking => {
                if k >= s.stop {
                    exact_at = None;
                }
            }
            _ => {
                fam.held += 1;
                if k >= s.stop {
                    exact_at = None;
                }
            }
        }
        let Some(q) = sol.q else { continue };
        let (dp, dr) = pose_error(&forward_kinematics(arm, &q), target);
        fam.lag_mm.push(dp * 1e3);
        fam.lag_mrad.push(dr * 1e3);
        if q != prev {
            // The independent re-check of a commanded configuration.
            if !arm.within_limits(&q) {
                fam.v_limits += 1;
            }
            let v = arm.velocity_limits();
            if (0..7).any(|j| angle_diff(q[j], prev[j]).abs() > v[j] * DT) {
                fam.v_speed += 1;
            }
            if let (Some(a), Some(ac)) = (sol.alpha, sol.diagnostics.continuity_angle)
                && angle_diff(a, ac).abs() > settings.alpha_rate * DT + 1e-12
            {
                fam.v_rate += 1;
            }
            let p = arm_points(arm, &q);
            let tool = (forward_kinematics(arm, &q) * arm.flange_from_tool())
                .translation
                .vector;
            let wb = arm.world_from_base();
            let (sw, ew, ww, tw) = (
                wb * nalgebra::Point3::from(p.shoulder),
                wb * nalgebra::Point3::from(p.elbow),
                wb * nalgebra::Point3::from(p.wrist),
                wb * nalgebra::Point3::from(tool),
            );
            let links = LinkCapsules::from_points(arm, &p.shoulder, &p.elbow, &p.wrist, &tool);
            let c = clearance(world.scene(), &links, Real::INFINITY);
            let radii = arm.link_radii();
            let planes_ok = world.planes().iter().all(|pl| {
                [
                    (sw, ew, radii.upper_arm),
                    (ew, ww, radii.forearm),
                    (ww, tw, radii.hand),
                ]
                .iter()
                .all(|(a, b, rad)| {
                    pl.signed_distance(&a.coords)
                        .min(pl.signed_distance(&b.coords))
                        >= rad + settings.safety_distance - 1e-9
                })
            });
            if c.summary
                .min
                .is_some_and(|m| m.value < settings.safety_distance - 1e-9)
                || !planes_ok
            {
                fam.v_clear += 1;
            }
        }
        prev = q;
    }
    match (exact_at, q_at_stop) {
        (Some(at), Some(qs)) => {
            fam.catch_up_ms.push((at - s.stop) as Real * DT * 1e3);
            // What the joints had to travel after the stop, at full speed.
            let v = arm.velocity_limits();
            let t = (0..7)
                .map(|j| angle_diff(prev[j], qs[j]).abs() / v[j])
                .fold(0.0, Real::max);
            fam.min_ms.push(t * 1e3);
        }
        _ => fam.never += 1,
    }
}

fn pct(v: &mut [Real], p: Real) -> Real {
    if v.is_empty() {
        return Real::NAN;
    }
    v.sort_by(Real::total_cmp);
    v[((v.len() - 1) as Real * p).round() as usize]
}

fn max(v: &[Real]) -> Real {
    v.iter().copied().fold(Real::NAN, Real::max)
}

fn mean(v: &[Real]) -> Real {
    v.iter().sum::<Real>() / v.len().max(1) as Real
}

/// Prints the family's row and returns its violations (every kind).
fn print(name: &str, f: &mut Family) -> usize {
    println!(
        "| {name} | {:.1} % | {:.1} / {:.1} | {:.1} / {:.1} | {} | {} | {} | {:.1} / {:.1} | {} / {} / {} / {} |",
        100.0 * f.exact as Real / f.steps as Real,
        max(&f.lag_mm),
        mean(&f.lag_mm),
        max(&f.lag_mrad),
        mean(&f.lag_mrad),
        if f.catch_up_ms.is_empty() {
            "–".into()
        } else {
            format!("{:.0} ({:.0})", max(&f.catch_up_ms), max(&f.min_ms))
        },
        if f.never > 0 {
            format!("{} of {}", f.never, f.never + f.catch_up_ms.len())
        } else {
            "0".into()
        },
        f.held,
        pct(&mut f.times_us, 0.5),
        pct(&mut f.times_us, 0.99),
        f.v_limits,
        f.v_speed,
        f.v_rate,
        f.v_clear,
    );
    f.v_limits + f.v_speed + f.v_rate + f.v_clear
}

/// 16 balls 3–12 cm (surface to link surface) from the links of configurations along a
/// free-space run of `s`, and at least 3 cm from every one of them.
fn balls_along(arm: &ArmModel, s: &Scenario, rng: &mut StdRng) -> World {
    let mut r = Resolver::new(arm, ResolverSettings::default()).unwrap();
    r.seed(&s.q0, 0);
    let free = World::new();
    let mut qs = vec![s.q0];
    for t in &s.targets {
        if let Some(q) = r.step(&free, &Command::new(*t, DT)).unwrap().q {
            qs.push(q);
        }
    }
    let caps: Vec<[(Vec3, Vec3, Real); 3]> = qs
        .iter()
        .map(|q| {
            let p = arm_points(arm, q);
            let tool = (forward_kinematics(arm, q) * arm.flange_from_tool())
                .translation
                .vector;
            let rr = arm.link_radii();
            [
                (p.shoulder, p.elbow, rr.upper_arm),
                (p.elbow, p.wrist, rr.forearm),
                (p.wrist, tool, rr.hand),
            ]
        })
        .collect();
    let seg = |x: &Vec3, a: &Vec3, b: &Vec3| {
        let ab = b - a;
        let t = ((x - a).dot(&ab) / ab.norm_squared().max(1e-300)).clamp(0.0, 1.0);
        (x - (a + ab * t)).norm()
    };
    let mut w = World::new();
    let mut placed = 0;
    while placed < 16 {
        let c = &caps[rng.random_range(0..caps.len())];
        let (a, b, _) = c[rng.random_range(0..2)];
        let radius = rng.random_range(0.02..0.05);
        let gap = rng.random_range(0.03..0.12);
        let dir = Vec3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
        let on = a + (b - a) * rng.random_range(0.2..0.9);
        let rad_link = c[0].2.max(c[1].2);
        let centre = on + dir * (rad_link + gap + radius);
        let nearest = caps
            .iter()
            .flat_map(|cs| cs.iter().map(|(a, b, r)| seg(&centre, a, b) - r - radius))
            .fold(Real::INFINITY, Real::min);
        if nearest < 0.03 {
            continue;
        }
        let wc = arm.world_from_base() * nalgebra::Point3::from(centre);
        w.add_obstacle(Obstacle::new(
            format!("b{placed}"),
            ObstacleShape::Ball { radius },
            Pose::translation(wc.x, wc.y, wc.z),
        ))
        .unwrap();
        placed += 1;
    }
    w
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` does not, and then every family
    // runs a fifth of its scenarios: a quick check that the bench and its assertion still hold.
    let quick = !std::env::args().skip(1).any(|a| a == "--bench");
    let (runs_a, runs) = if quick { (4, 2) } else { (20, 10) };
    let mut violations = 0;
    let arm = preset("iiwa14").unwrap();
    let mut rng = StdRng::seed_from_u64(2026);
    println!(
        "| family | exact | lag max / mean (mm) | lag max / mean (mrad) | stop → exact (ms; joints' own minimum) | never exact again | held steps | step µs median / p99 | violations limits / speed / α rate / clearance |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");

    // (a) a 3 cm step, then standing still.
    let mut fam = Family::default();
    let mut n = 0;
    while n < runs_a {
        let q0 = regular_q(&arm, &mut rng);
        let mut target = forward_kinematics(&arm, &q0);
        let d = Vec3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize() * 0.03;
        target.translation.vector += d;
        if elbowroom::kinematics::IkTarget::new(&arm, &target).is_err() {
            continue;
        }
        let s = Scenario {
            q0,
            targets: vec![target; 500],
            worlds: vec![World::new()],
            stop: 0,
        };
        run(&arm, &s, &mut fam);
        n += 1;
    }
    violations += print("(a) 3 cm step, then held", &mut fam);

    // (b) random smooth paths at 1×, 2.5×, 5× a comfortable 0.2 m/s.
    let mut with_balls = Vec::new();
    for (factor, label) in [(1.0, "1×"), (2.5, "2.5×"), (5.0, "5×")] {
        let mut fam = Family::default();
        for _ in 0..runs {
            let q0 = regular_q(&arm, &mut rng);
            let mut targets =
                wave_path(&forward_kinematics(&arm, &q0), 0.2 * factor, 2000, &mut rng);
            let last = *targets.last().unwrap();
            targets.extend(std::iter::repeat_n(last, 500));
            let s = Scenario {
                q0,
                targets,
                worlds: vec![World::new()],
                stop: 2000,
            };
            run(&arm, &s, &mut fam);
            if factor == 2.5 {
                with_balls.push(s);
            }
        }
        violations += print(&format!("(b) smooth paths {label}, free space"), &mut fam);
    }

    // (c) the 2.5× paths with 16 balls near the links.
    let mut fam = Family::default();
    for s in &mut with_balls {
        let w = balls_along(&arm, s, &mut rng);
        s.worlds = vec![w];
        run(&arm, s, &mut fam);
    }
    violations += print("(c) smooth paths 2.5×, 16 balls 3–12 cm", &mut fam);

    // (d) out of reach for a stretch: the flange pushed radially 0.2 m past the reach.
    let mut fam = Family::default();
    let mut n = 0;
    while n < runs {
        let q0 = regular_q(&arm, &mut rng);
        let start = forward_kinematics(&arm, &q0);
        let sh = arm.shoulder();
        let out = (start.translation.vector - sh).normalize();
        let reach = arm.d_se() + arm.d_ew() + arm.d_wf();
        let extra = reach - (start.translation.vector - sh).norm() + 0.2;
        if extra < 0.25 {
            continue;
        }
        let targets: Vec<Pose> = (0..3000)
            .map(|k| {
                let t = (k as Real * DT / 2.0).min(1.0);
                let bump = extra * (PI * t).sin().max(0.0);
                let mut p = start;
                p.translation.vector += out * bump;
                p
            })
            .collect();
        let s = Scenario {
            q0,
            targets,
            worlds: vec![World::new()],
            stop: 2000,
        };
        run(&arm, &s, &mut fam);
        n += 1;
    }
    violations += print("(d) 0.2 m out of reach and back", &mut fam);

    // (e) a wall closing in on the elbow at 0.25 m/s while the flange stands still.
    let mut fam = Family::default();
    let mut n = 0;
    while n < runs {
        let q0 = regular_q(&arm, &mut rng);
        let pose = forward_kinematics(&arm, &q0);
        let c = elbowroom::kinematics::IkTarget::new(&arm, &pose)
            .unwrap()
            .circle;
        let e = c.point(elbowroom::kinematics::elbow_angle(&arm, &q0));
        let out = (e - c.center).normalize();
        // The wall's safe side faces the axis; it starts 0.15 m beyond the elbow and stops
        // 0.3 R short of the axis on the elbow's side.
        let stop_at = 0.3 * c.radius;
        if c.radius < 0.15 {
            continue;
        }
        let start_at = c.radius + 0.15;
        let steps = ((start_at - stop_at) / 0.25 / DT) as usize;
        let wb = arm.world_from_base();
        let worlds: Vec<World> = (0..steps + 1000)
            .map(|k| {
                let d = (start_at - 0.25 * k as Real * DT).max(stop_at);
                let point = c.center + out * d;
                let n_w = wb.rotation * (-out);
                let p_w = wb * nalgebra::Point3::from(point);
                let mut w = World::new();
                w.set_planes(vec![Plane::new(n_w, -n_w.dot(&p_w.coords)).unwrap()]);
                w
            })
            .collect();
        let s = Scenario {
            q0,
            targets: vec![pose; steps + 1000],
            worlds,
            stop: steps,
        };
        run(&arm, &s, &mut fam);
        n += 1;
    }
    violations += print("(e) a wall closing on the elbow at 0.25 m/s", &mut fam);
    // Every commanded configuration is re-checked independently: the resolver's guarantees
    // hold in every family, whatever its recovery figures.
    assert_eq!(violations, 0, "commanded configurations violated a limit");
}
