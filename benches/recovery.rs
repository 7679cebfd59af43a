//! Recovery bench: how the online resolver follows targets that run ahead of its limits, on the
//! iiwa 14 at 1 kHz. Run with `cargo bench --bench recovery`; it prints one table row per
//! scenario family:
//!
//! - (a) a 3 cm step of the target, which then stands still;
//! - (b) random smooth flange paths at 1×, 2.5× and 5× a comfortable speed (peak ≈ 0.2, 0.5,
//!   1.0 m/s), free space, each followed by 1 s of standing still; only paths that stay in the
//!   reachable workspace are kept (every 10th target has a configuration inside the position
//!   limits on the seed's branch), as leaving it is family (d);
//! - (c) the same at 2.5× with 16 balls placed 3–12 cm from the links along the free-space run;
//! - (d) a path that leaves the reachable workspace for a stretch and comes back;
//! - (e) a wall that closes in on the elbow while the flange stands still: the only safe
//!   continuation is the elbow swinging away ahead of it. The wall stops where the shoulder,
//!   wrist and tool are still clear of it, and only walls the elbow can escape are used: an
//!   elbow that leaves at once, in one direction or the other, as fast as its α rate and every
//!   joint's speed allow, stays inside the position limits and clear of the wall and ends clear
//!   of where it stops.
//!
//! Per family: the fraction of exact (`ok`) steps, the largest and mean lag (position mm,
//! orientation mrad), the time from the target stopping to exact again (largest over the
//! family, ms), with the least time any tracker could take (the largest over the family: per
//! session, from where the arm was when the target stopped to the nearest safe configuration
//! of the final target, `max_j |Δq_j| / v_j` over 720 sampled elbow angles) and the number of
//! sessions exact again later than their own least time + 50 ms, steps held, per-step time median and p99 (µs, every step
//! including tracking ones), and violations of joint limits, joint speeds, α rate and clearance
//! found by an independent re-check of every commanded configuration. "Never exact again"
//! counts the sessions not exact at their end among those whose final target has a safe
//! configuration on the seed's branch (720 elbow angles sampled, re-checked by the bench's own
//! FK and capsules); sessions whose final target has none are counted apart ("+n
//! unreachable"), and so are sessions whose final target no tracker could reach in the time
//! the scenario stands still: the least time at full joint speed from where the arm was when
//! the target stopped to any of those safe configurations is longer ("+n still on its way"). With `-- --why`, each session that never became exact again is listed with
//! what its last 500 steps answered.
//!
//! A second table puts the free-space families (b) beside a first-order differential-IK tracker
//! run on the same targets within the same joint limits and speeds
//! (`elbowroom::redundancy::descent::joint_step` each period, "exact" within 10⁻⁶ m and rad):
//! on the paths of family (b), and on the first paths drawn for it, kept or not, to show what
//! leaving the reachable workspace does to both. Its third column is the share of targets
//! (every 10th) with no configuration inside the position limits on the seed's branch and on
//! no branch at all: where no tracker within these limits can be exact.

use std::time::Instant;

use elbowroom::kinematics::{Branch, IkTarget, arm_points, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{Command, Outcome, Resolver, ResolverSettings, descent, pose_error};
use elbowroom::robot::{ArmModel, preset};
use elbowroom::world::{LinkCapsules, Obstacle, ObstacleShape, World, clearance};
use nalgebra::{Translation3, UnitQuaternion};
use rand::{RngExt, SeedableRng, rngs::StdRng};

#[path = "../tests/util/walls.rs"]
mod walls;

const DT: Real = 1e-3;

/// Sessions whose largest position lag is above this (metres) are listed with `--why`.
const LAG_NOTED: Real = 0.048;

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
#[derive(Clone)]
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
    /// Per session exact again: the least time any tracker needs from where the arm was when
    /// the target stopped to a safe configuration of the final target ([`soonest`]), ms.
    need_ms: Vec<Real>,
    /// Sessions exact again later than that least time + 50 ms.
    late: usize,
    never: usize,
    /// Sessions never exact again whose final target has no safe configuration on the seed's
    /// branch at all (no resolver could be exact there).
    never_unreachable: usize,
    /// Sessions not exact at their end whose final target needs more time at full joint speed
    /// (from where the arm was when the target stopped) than the scenario stands still.
    too_short: usize,
    times_us: Vec<Real>,
    v_limits: usize,
    v_speed: usize,
    v_rate: usize,
    v_clear: usize,
    /// Per session never exact again: what its last 500 steps answered; per session late, how
    /// late (`--why`).
    why: Vec<String>,
}

impl Family {
    /// A session exact again `periods` after its target stopped, where any tracker needs at
    /// least `need` seconds ([`soonest`]; `None` when the sampled search found no safe
    /// configuration, which a session exact again disproves only to its 720 samples).
    fn caught_up(&mut self, periods: usize, need: Option<Real>) {
        let took = periods as Real * DT;
        self.catch_up_ms.push(took * 1e3);
        if let Some(need) = need {
            self.need_ms.push(need * 1e3);
            if took > need + 0.05 {
                self.late += 1;
                self.why.push(format!(
                    "late: exact again {:.0} ms after the stop, the least possible {:.0} ms",
                    took * 1e3,
                    need * 1e3
                ));
            }
        }
    }
}

fn run(arm: &ArmModel, s: &Scenario, fam: &mut Family) {
    let settings = ResolverSettings::default();
    let mut r = Resolver::new(arm, settings.clone()).unwrap();
    r.seed(&s.q0, s.worlds[0].version());
    let mut prev = s.q0;
    let mut q_at_stop = None;
    let mut exact_at = None;
    let mut tail: std::collections::BTreeMap<String, usize> = Default::default();
    let mut last_err = (0.0, 0.0);
    let mut worst = (0.0, 0, String::new());
    let end_safe = safe_at(
        arm,
        s.worlds.last().unwrap(),
        s.targets.last().unwrap(),
        Branch::of(&s.q0),
    );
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
        if k + 500 >= s.targets.len() {
            let key = format!(
                "{} {}",
                sol.outcome.name(),
                sol.binding.map_or(String::new(), |b| b.to_string())
            );
            *tail.entry(key).or_insert(0) += 1;
        }
        let Some(q) = sol.q else { continue };
        let (dp, dr) = pose_error(&forward_kinematics(arm, &q), target);
        last_err = (dp, dr);
        if dp > worst.0 {
            worst = (
                dp,
                k,
                format!(
                    "{} {}",
                    sol.outcome.name(),
                    sol.binding.map_or(String::new(), |b| b.to_string())
                ),
            );
        }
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
            if !clear(arm, world, &q, settings.safety_distance - 1e-9) {
                fam.v_clear += 1;
            }
        }
        prev = q;
    }
    if worst.0 > LAG_NOTED {
        fam.why.push(format!(
            "lag {:.1} mm at step {} ({} before the stop), answered {}",
            worst.0 * 1e3,
            worst.1,
            s.stop as isize - worst.1 as isize,
            worst.2
        ));
    }
    let need = need_after_stop(arm, s, q_at_stop.as_ref());
    match exact_at {
        Some(at) => fam.caught_up(at - s.stop, need),
        None => {
            let had = (s.targets.len() - s.stop) as Real * DT;
            let note = if !end_safe {
                fam.never_unreachable += 1;
                "(final target has no safe configuration) ".to_owned()
            } else if need.is_some_and(|t| t > had) {
                fam.too_short += 1;
                format!(
                    "(needs at least {:.0} ms at full joint speed, had {:.0}) ",
                    need.unwrap_or(0.0) * 1e3,
                    had * 1e3
                )
            } else {
                fam.never += 1;
                String::new()
            };
            fam.why.push(format!(
                "never exact again: {note}ends {:.1} mm / {:.1} mrad off; last 500 steps: {tail:?}",
                last_err.0 * 1e3,
                last_err.1 * 1e3
            ));
        }
    }
}

/// Whether `pose` has a configuration on `branch` within the position limits and clear of
/// `world` (720 elbow angles sampled, each re-checked with the bench's own FK and capsules).
fn safe_at(arm: &ArmModel, world: &World, pose: &Pose, branch: Branch) -> bool {
    safe_configurations(arm, world, pose, branch)
        .next()
        .is_some()
}

/// The least time (seconds) any tracker needs after `s`'s target stopped, from where the arm
/// was then (`at_stop`), to a safe configuration of the final target ([`soonest`]).
fn need_after_stop(arm: &ArmModel, s: &Scenario, at_stop: Option<&JointVector>) -> Option<Real> {
    soonest(
        arm,
        s.worlds.last().unwrap(),
        s.targets.last().unwrap(),
        Branch::of(&s.q0),
        at_stop?,
    )
}

/// The least time (seconds) the joints need at full speed from `from` to a safe configuration
/// of `pose` on `branch` (those of [`safe_at`]), `None` when there is none.
fn soonest(
    arm: &ArmModel,
    world: &World,
    pose: &Pose,
    branch: Branch,
    from: &JointVector,
) -> Option<Real> {
    safe_configurations(arm, world, pose, branch)
        .map(|q| travel_time(arm, from, &q))
        .min_by(Real::total_cmp)
}

/// The least time (seconds) the joints need from `a` to `b`, each at its full speed.
fn travel_time(arm: &ArmModel, a: &JointVector, b: &JointVector) -> Real {
    let v = arm.velocity_limits();
    (0..7)
        .map(|j| angle_diff(b[j], a[j]).abs() / v[j])
        .fold(0.0, Real::max)
}

/// The configurations of `pose` on `branch` at 720 elbow angles that are within the position
/// limits, reach the pose and clear `world`, by the bench's own FK and capsules.
fn safe_configurations<'a>(
    arm: &'a ArmModel,
    world: &'a World,
    pose: &'a Pose,
    branch: Branch,
) -> impl Iterator<Item = JointVector> + 'a {
    let t = IkTarget::new(arm, pose).ok();
    (0..720).filter_map(move |k| {
        let q = t
            .as_ref()?
            .solve_branch(arm, -PI + 2.0 * PI * k as Real / 720.0, branch)
            .q;
        (arm.within_limits(&q)
            && (forward_kinematics(arm, &q).translation.vector - pose.translation.vector).norm()
                < 1e-9
            && clear(arm, world, &q, ResolverSettings::default().safety_distance))
        .then_some(q)
    })
}

/// Whether configuration `q` keeps every link capsule `safety` metres clear of every plane and
/// obstacle of `world` (the bench's own re-check, from FK and the capsules).
fn clear(arm: &ArmModel, world: &World, q: &JointVector, safety: Real) -> bool {
    let p = arm_points(arm, q);
    let tool = (forward_kinematics(arm, q) * arm.flange_from_tool())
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
                >= rad + safety
        })
    });
    planes_ok && c.summary.min.is_none_or(|m| m.value >= safety)
}

/// The first-order differential-IK tracker the resolver is compared with on the free-space
/// families: each period the joints take `descent::joint_step` (damped least squares on the
/// flange Jacobian inside each joint's speed box and position limits, rotations weighted
/// 0.1 m/rad) toward the target. It knows no branch, no elbow angle and no α rate: it goes
/// wherever the least-squares step takes the joints, so it shows what the joints alone can do
/// on the same targets within the same limits.
fn baseline_step(arm: &ArmModel, q: &JointVector, target: &Pose) -> JointVector {
    q + descent::joint_step(arm, q, target, DT, 0.1, 1.0)
}

/// The baseline tracker's row of `s`: lag and recovery measured as for the resolver, "exact"
/// meaning within 10⁻⁶ m and 10⁻⁶ rad.
fn run_baseline(arm: &ArmModel, s: &Scenario, fam: &mut Family) {
    let mut q = s.q0;
    let mut exact_at = None;
    let mut q_at_stop = None;
    for (k, target) in s.targets.iter().enumerate() {
        if k == s.stop {
            q_at_stop = Some(q);
        }
        let t0 = Instant::now();
        let next = baseline_step(arm, &q, target);
        fam.times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        fam.steps += 1;
        let (dp, dr) = pose_error(&forward_kinematics(arm, &next), target);
        fam.lag_mm.push(dp * 1e3);
        fam.lag_mrad.push(dr * 1e3);
        if dp < 1e-6 && dr < 1e-6 {
            fam.exact += 1;
            if k >= s.stop && exact_at.is_none() {
                exact_at = Some(k);
            }
        } else if k >= s.stop {
            exact_at = None;
        }
        if !arm.within_limits(&next) {
            fam.v_limits += 1;
        }
        let v = arm.velocity_limits();
        if (0..7).any(|j| angle_diff(next[j], q[j]).abs() > v[j] * DT * (1.0 + 1e-12)) {
            fam.v_speed += 1;
        }
        q = next;
    }
    match exact_at {
        Some(at) => fam.caught_up(at - s.stop, need_after_stop(arm, s, q_at_stop.as_ref())),
        None => fam.never += 1,
    }
}

/// Where a free-space path's targets can be reached at all: the fraction of its targets
/// (every 10th) with no configuration inside the position limits on the seed's branch, and on
/// no branch at all (180 elbow angles sampled per branch, each re-checked by FK).
fn unreachable_share(arm: &ArmModel, s: &Scenario) -> (Real, Real) {
    let branch = Branch::of(&s.q0);
    let reach = |pose: &Pose, b: Branch| {
        IkTarget::new(arm, pose).is_ok_and(|t| {
            (0..180).any(|k| {
                let q = t.solve_branch(arm, -PI + 2.0 * PI * k as Real / 180.0, b).q;
                arm.within_limits(&q) && pose_error(&forward_kinematics(arm, &q), pose).0 < 1e-9
            })
        })
    };
    let (mut n, mut off_branch, mut off_all) = (0, 0, 0);
    for t in s.targets.iter().step_by(10) {
        n += 1;
        if !reach(t, branch) {
            off_branch += 1;
            if !Branch::ALL.iter().any(|&b| reach(t, b)) {
                off_all += 1;
            }
        }
    }
    (off_branch as Real / n as Real, off_all as Real / n as Real)
}

/// The free-space families side by side with the first-order baseline tracker: on the paths of
/// family (b), which stay reachable on the seed's branch, and on the first paths drawn for it,
/// kept or not (some leave the joint limits). Returns the baseline's violations (it keeps its
/// limits by construction; the bench checks that too).
fn compare_free_paths(arm: &ArmModel, families: &[(&str, Vec<Scenario>, Vec<Scenario>)]) -> usize {
    println!();
    println!(
        "| free-space family | paths | targets off the seed's branch / off every branch | tracker | exact | lag max / mean (mm) | lag max / mean (mrad) | stop → exact (ms) | never exact again |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut violations = 0;
    for (label, kept, drawn) in families {
        for (which, set) in [("family (b)", kept), ("first drawn, unfiltered", drawn)] {
            let shares: Vec<(Real, Real)> = set.iter().map(|s| unreachable_share(arm, s)).collect();
            let percent = |share: fn(&(Real, Real)) -> Real| {
                100.0 * shares.iter().map(share).sum::<Real>() / shares.len().max(1) as Real
            };
            let leaving = shares.iter().filter(|sh| sh.0 > 0.0).count();
            let off = format!(
                "{:.1} % / {:.1} % ({leaving} paths leave)",
                percent(|sh| sh.0),
                percent(|sh| sh.1)
            );
            for tracker in ["resolver", "first-order"] {
                let mut fam = Family::default();
                for s in set {
                    if tracker == "resolver" {
                        run(arm, s, &mut fam);
                    } else {
                        run_baseline(arm, s, &mut fam);
                    }
                }
                violations += fam.v_limits + fam.v_speed;
                println!(
                    "| {label} | {} ({which}) | {off} | {tracker} | {:.1} % | {:.1} / {:.1} | {:.1} / {:.1} | {} | {} of {} |",
                    set.len(),
                    100.0 * fam.exact as Real / fam.steps as Real,
                    max(&fam.lag_mm),
                    mean(&fam.lag_mm),
                    max(&fam.lag_mrad),
                    mean(&fam.lag_mrad),
                    if fam.catch_up_ms.is_empty() {
                        "–".into()
                    } else {
                        format!("{:.0}", max(&fam.catch_up_ms))
                    },
                    fam.never + fam.never_unreachable + fam.too_short,
                    set.len(),
                );
            }
        }
    }
    violations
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
            format!(
                "{:.0} ({:.0}); {} late",
                max(&f.catch_up_ms),
                max(&f.need_ms),
                f.late
            )
        },
        {
            let of = f.never + f.catch_up_ms.len();
            let main = if f.never > 0 {
                format!("{} of {of}", f.never)
            } else {
                format!("0 of {of}")
            };
            let mut cell = main;
            if f.too_short > 0 {
                cell += &format!(" (+{} still on its way)", f.too_short);
            }
            if f.never_unreachable > 0 {
                cell += &format!(" (+{} unreachable)", f.never_unreachable);
            }
            cell
        },
        f.held,
        pct(&mut f.times_us, 0.5),
        pct(&mut f.times_us, 0.99),
        f.v_limits,
        f.v_speed,
        f.v_rate,
        f.v_clear,
    );
    if std::env::args().any(|a| a == "--why") {
        for w in &f.why {
            println!("    {w}");
        }
    }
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
        "| family | exact | lag max / mean (mm) | lag max / mean (mrad) | stop → exact (ms; least possible; sessions later than it + 50 ms) | never exact again | held steps | step µs median / p99 | violations limits / speed / α rate / clearance |"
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
    let mut free_paths: Vec<(&str, Vec<Scenario>, Vec<Scenario>)> = Vec::new();
    for (factor, label) in [(1.0, "1×"), (2.5, "2.5×"), (5.0, "5×")] {
        let mut fam = Family::default();
        let (mut these, mut drawn) = (Vec::new(), Vec::new());
        while these.len() < runs {
            let q0 = regular_q(&arm, &mut rng);
            let mut targets =
                wave_path(&forward_kinematics(&arm, &q0), 0.2 * factor, 2000, &mut rng);
            let last = *targets.last().unwrap();
            targets.extend(std::iter::repeat_n(last, 1000));
            let s = Scenario {
                q0,
                targets,
                worlds: vec![World::new()],
                stop: 2000,
            };
            // Family (b) stays in the reachable workspace, where a tracker within the limits
            // can be exact all along; leaving it is family (d). The first draws, kept or not,
            // are run again beside the first-order tracker to show what leaving it costs.
            let stays = unreachable_share(&arm, &s).0 == 0.0;
            if drawn.len() < runs {
                drawn.push(s.clone());
            }
            if !stays {
                continue;
            }
            run(&arm, &s, &mut fam);
            if factor == 2.5 {
                with_balls.push(s.clone());
            }
            these.push(s);
        }
        violations += print(&format!("(b) smooth paths {label}, free space"), &mut fam);
        free_paths.push((label, these, drawn));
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
        // Only walls that leave a safe continuation: an elbow that leaves at once, one way or
        // the other, as fast as its α rate and joint speeds allow, stays clear and ends clear
        // of the last wall.
        let Some(wall) = walls::closing_wall(&arm, &q0, DT) else {
            continue;
        };
        if !walls::escapes(&arm, &wall, DT).contains(&true) {
            continue;
        }
        let (pose, steps, worlds) = (wall.pose, wall.stop, wall.worlds);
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
    violations += compare_free_paths(&arm, &free_paths);
    // Every commanded configuration is re-checked independently: the resolver's guarantees
    // hold in every family, whatever its recovery figures.
    assert_eq!(violations, 0, "commanded configurations violated a limit");
}
