//! Whole-path planning (DESIGN §3 "Paths"): for a sequence of poses, the safe set per waypoint,
//! a dynamic programme over sampled elbow angles for one feasible corridor, one sparse Clarabel
//! QP over every `α_k` (first and second differences), then IK and the same independent check as
//! the online resolver, waypoint by waypoint.

use crate::kinematics::{Branch, IkTarget};
use crate::math::{JointVector, PI, Pose, Real, Vec3, angle_diff, wrap_angle};
use crate::qp::{PathProblem, PathQpSettings, QpStatus, solve_path_qp};
use crate::redundancy::joint_limits::joint_limit_arcs;
use crate::redundancy::resolver::{
    ARC_INSET, MinClearance, Outcome, ResolveError, ResolverSettings, min_link_clearance,
};
use crate::redundancy::{ArcSet, PlaneArcs, plane_safe_arcs};
use crate::robot::ArmModel;
use crate::world::{Link, LinkCapsules, World, links_clearance_into, plane_in_base};

/// Settings of the path planner (on top of [`ResolverSettings`] for safety and rates).
#[derive(Debug, Clone, PartialEq)]
pub struct PathSettings {
    /// Elbow-angle samples per waypoint for the dynamic programme (grid step 2π/samples).
    pub samples: usize,
    /// Weights and solver settings of the path QP.
    pub qp: PathQpSettings,
}

impl Default for PathSettings {
    fn default() -> Self {
        PathSettings {
            samples: 360,
            qp: PathQpSettings::default(),
        }
    }
}

/// One waypoint of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Why: `Ok`, or what stops this waypoint.
    pub outcome: Outcome,
    /// The configuration (DH angles) when one is safe: for `Ok` and for `VelocityLimited` /
    /// `RateLimited` (safe, but reached too fast from the previous waypoint); `None` otherwise.
    pub q: Option<JointVector>,
    /// Its elbow angle, radians.
    pub alpha: Option<Real>,
    /// Its smallest link–obstacle clearance.
    pub min_clearance: Option<MinClearance>,
}

/// A planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathPlan {
    /// The branch kept along the whole path.
    pub branch: Option<Branch>,
    /// One entry per input pose.
    pub waypoints: Vec<Waypoint>,
    /// Status of the path QP of each corridor segment (a segment ends where no rate-limited
    /// continuation exists).
    pub qp_status: Vec<QpStatus>,
    /// Interior-point iterations over all segments.
    pub qp_iterations: u32,
}

const NONE: u32 = u32::MAX;

/// Waypoints probed when choosing the path's branch.
const BRANCH_PROBES: usize = 32;

struct Prepared {
    target: Option<IkTarget>,
    tool: Vec3,
    fixed_unsafe: bool,
    plane_set: ArcSet,
}

/// Plans the elbow angle over a whole path of `(base_from_flange, dt)` commands (`dt` in
/// seconds from the previous waypoint; the first is unused).
///
/// `start`, if given, fixes the branch (and the first waypoint's continuity is not enforced
/// against it). Waypoints that cannot be made safe get their outcome and no configuration; the
/// corridor restarts after them.
///
/// # Errors
/// [`ResolveError`] for invalid settings or a non-finite pose or `dt`.
pub fn plan_path(
    model: &ArmModel,
    world: &World,
    commands: &[(Pose, Real)],
    settings: &ResolverSettings,
    path: &PathSettings,
    start: Option<&JointVector>,
) -> Result<PathPlan, ResolveError> {
    settings.validate()?;
    if path.samples < 8 || path.samples > 1 << 16 {
        return Err(ResolveError::Setting {
            name: "samples",
            value: path.samples as Real,
            reason: "must be in [8, 65536]",
        });
    }
    path.qp.validate().map_err(ResolveError::from)?;
    for (i, (pose, dt)) in commands.iter().enumerate() {
        if !pose.to_homogeneous().iter().all(|x| x.is_finite()) {
            return Err(ResolveError::Request(format!(
                "waypoint {i}: pose has a non-finite entry"
            )));
        }
        if i > 0 && !(dt.is_finite() && *dt > 0.0) {
            return Err(ResolveError::Request(format!(
                "waypoint {i}: dt = {dt} s must be finite and > 0"
            )));
        }
    }
    let n = commands.len();
    let planes: Vec<_> = world
        .planes()
        .iter()
        .map(|p| plane_in_base(p, model.world_from_base()))
        .collect();
    let d_min = settings.safety_distance;
    let mut buf = Vec::new();

    // 1. Per waypoint: reach, planes, the fixed hand link.
    let prepared: Vec<Prepared> = commands
        .iter()
        .map(|(pose, _)| {
            let tool = (pose * model.flange_from_tool()).translation.vector;
            let Ok(target) = IkTarget::new(model, pose) else {
                return Prepared {
                    target: None,
                    tool,
                    fixed_unsafe: false,
                    plane_set: ArcSet::empty(),
                };
            };
            let (fixed_unsafe, plane_set) =
                match plane_safe_arcs(model, &target.circle, tool, &planes, d_min) {
                    Ok(PlaneArcs::Arcs(s)) => (false, s),
                    _ => (true, ArcSet::empty()),
                };
            let mut hand_unsafe = false;
            if !fixed_unsafe && !world.scene().is_empty() {
                let c = &target.circle;
                let links =
                    LinkCapsules::from_points(model, &c.shoulder, &c.point(0.0), &c.wrist, &tool);
                buf.clear();
                let hand =
                    links_clearance_into(world.scene(), &links, &[Link::Hand], d_min, &mut buf);
                hand_unsafe = hand.min.is_some_and(|p| p.value < d_min);
            }
            Prepared {
                target: Some(target),
                tool,
                fixed_unsafe: fixed_unsafe || hand_unsafe,
                plane_set,
            }
        })
        .collect();

    // 2. The branch: the start's, or the one with the most waypoints that have a safe set,
    // judged on at most BRANCH_PROBES evenly spaced waypoints (each probe costs eight
    // joint-limit arc sets).
    let branch = match start {
        Some(q) => Branch::of(q),
        None => {
            let stride = n.div_ceil(BRANCH_PROBES).max(1);
            let mut best = (Branch::ALL[0], 0usize, 0.0);
            for b in Branch::ALL {
                let (mut count, mut width) = (0usize, 0.0);
                for p in prepared.iter().step_by(stride) {
                    if let (Some(t), false) = (&p.target, p.fixed_unsafe) {
                        let s = p.plane_set.intersection(
                            &joint_limit_arcs(model, t, b, &settings.joint_limits)
                                .unwrap_or_default(),
                        );
                        if !s.is_empty() {
                            count += 1;
                            width += s.width();
                        }
                    }
                }
                if count > best.1 || (count == best.1 && width > best.2) {
                    best = (b, count, width);
                }
            }
            best.0
        }
    };
    let safe: Vec<Option<ArcSet>> = prepared
        .iter()
        .map(|p| match (&p.target, p.fixed_unsafe) {
            (Some(t), false) => Some(p.plane_set.intersection(
                &joint_limit_arcs(model, t, branch, &settings.joint_limits).unwrap_or_default(),
            )),
            _ => None,
        })
        .collect();

    // 3. Feasible samples.
    let k = path.samples;
    let step = 2.0 * PI / k as Real;
    let grid = |j: usize| -PI + step * j as Real;
    let mut feasible = vec![false; n * k];
    for i in 0..n {
        let (Some(s), Some(t)) = (&safe[i], &prepared[i].target) else {
            continue;
        };
        for j in 0..k {
            let a = grid(j);
            if s.contains(a)
                && min_link_clearance(model, world, &t.circle, a, &prepared[i].tool, &mut buf)
                    .is_none_or(|c| c.value >= d_min)
            {
                feasible[i * k + j] = true;
            }
        }
    }

    // 4. Dynamic programme, segment by segment: minimise Σ Δα² under |Δα| ≤ rate.
    let mut cost = vec![Real::INFINITY; n * k];
    let mut pred = vec![NONE; n * k];
    let mut segment_start = vec![false; n];
    for i in 0..n {
        let row = &feasible[i * k..(i + 1) * k];
        if !row.iter().any(|f| *f) {
            continue;
        }
        let rate = settings.alpha_rate * commands[i].1;
        let linked = i > 0 && cost[(i - 1) * k..i * k].iter().any(|c| c.is_finite());
        let window = if linked {
            ((rate / step).floor() as usize).min(k / 2)
        } else {
            0
        };
        let mut any = false;
        for j in 0..k {
            if !row[j] {
                continue;
            }
            if !linked {
                cost[i * k + j] = 0.0;
                any = true;
                continue;
            }
            let mut best = (Real::INFINITY, NONE);
            for w in 0..=window {
                for jj in [(j + k - w) % k, (j + w) % k] {
                    let c = cost[(i - 1) * k + jj];
                    if c.is_finite() {
                        let d = step * w as Real;
                        let total = c + d * d;
                        if total < best.0 {
                            best = (total, jj as u32);
                        }
                    }
                }
            }
            if best.1 != NONE {
                cost[i * k + j] = best.0;
                pred[i * k + j] = best.1;
                any = true;
            }
        }
        if !any {
            // No continuation within the rate limit: restart the corridor here.
            for j in 0..k {
                if row[j] {
                    cost[i * k + j] = 0.0;
                }
            }
        }
        segment_start[i] = !linked || !any;
    }

    // 5. Backtrack each segment, then one QP per segment.
    let mut dp_alpha = vec![Real::NAN; n];
    let mut dp_index = vec![NONE; n];
    let mut i = n;
    while i > 0 {
        i -= 1;
        let row = &cost[i * k..(i + 1) * k];
        let Some((mut j, _)) = row
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_finite())
            .min_by(|a, b| a.1.total_cmp(b.1))
        else {
            continue;
        };
        loop {
            dp_index[i] = j as u32;
            dp_alpha[i] = grid(j);
            if segment_start[i] || pred[i * k + j] == NONE {
                break;
            }
            j = pred[i * k + j] as usize;
            i -= 1;
        }
    }

    let mut waypoints: Vec<Waypoint> = (0..n)
        .map(|i| Waypoint {
            outcome: match (&prepared[i].target, prepared[i].fixed_unsafe, &safe[i]) {
                (None, _, _) => Outcome::Unreachable,
                (_, true, _) => Outcome::WristUnsafe,
                (_, _, Some(s)) if s.is_empty() => Outcome::JointLimits,
                _ => Outcome::NoSafeElbow,
            },
            q: None,
            alpha: None,
            min_clearance: None,
        })
        .collect();
    let mut plan = PathPlan {
        branch: Some(branch),
        waypoints: Vec::new(),
        qp_status: Vec::new(),
        qp_iterations: 0,
    };
    let mut s = 0;
    while s < n {
        if dp_index[s] == NONE {
            s += 1;
            continue;
        }
        let mut e = s + 1;
        while e < n && dp_index[e] != NONE && !segment_start[e] {
            e += 1;
        }
        // Segment [s, e): unwrap, bounds, QP.
        let m = e - s;
        let mut reference = Vec::with_capacity(m);
        let mut lo = Vec::with_capacity(m);
        let mut hi = Vec::with_capacity(m);
        let mut rate = Vec::with_capacity(m.saturating_sub(1));
        let mut prev = dp_alpha[s];
        for i in s..e {
            let a = prev + angle_diff(dp_alpha[i], prev);
            prev = a;
            reference.push(a);
            let set = safe[i].as_ref().expect("a DP point has a safe set");
            let j0 = dp_index[i] as usize;
            // Walk the run of feasible samples; where it ends at the safe set's own boundary use
            // the exact arc end, where an obstacle ends it keep the last feasible sample.
            let run = |dir: isize| -> Real {
                let mut w = 0usize;
                loop {
                    if w >= k / 2 {
                        return PI;
                    }
                    let next = (j0 as isize + dir * (w as isize + 1)).rem_euclid(k as isize);
                    if !feasible[i * k + next as usize] {
                        let out = grid(next as usize);
                        return if set.contains(out) {
                            step * w as Real
                        } else {
                            // The exact arc end lies between the last feasible sample and `out`.
                            let arc = set.arc_containing(grid(j0)).expect("j0 is in the set");
                            let end = if dir > 0 { arc.1 } else { arc.0 };
                            (angle_diff(end, grid(j0)) * dir as Real)
                                .clamp(0.0, step * (w + 1) as Real)
                        };
                    }
                    w += 1;
                }
            };
            let (down, up) = (run(-1), run(1));
            let inset = |x: Real| if x >= PI { x } else { (x - ARC_INSET).max(0.0) };
            lo.push(a - inset(down));
            hi.push(a + inset(up));
            if i > s {
                rate.push(settings.alpha_rate * commands[i].1);
            }
        }
        let problem = PathProblem {
            reference: &reference,
            lo: &lo,
            hi: &hi,
            rate: &rate,
        };
        let sol = solve_path_qp(&path.qp, &problem).map_err(ResolveError::from)?;
        plan.qp_status.push(sol.status);
        plan.qp_iterations += sol.iterations;
        let alphas: Vec<Real> = if sol.status.has_solution() {
            sol.alpha.clone()
        } else {
            reference.clone()
        };
        for (idx, i) in (s..e).enumerate() {
            let t = prepared[i]
                .target
                .as_ref()
                .expect("a DP point is reachable");
            let tool = prepared[i].tool;
            // The QP answer between samples may graze an obstacle: check, else keep the DP sample
            // (which was checked).
            let mut a = wrap_angle(alphas[idx]);
            let mut c = min_link_clearance(model, world, &t.circle, a, &tool, &mut buf);
            if c.is_some_and(|c| c.value < d_min)
                || !safe[i].as_ref().is_some_and(|s| s.contains(a))
            {
                a = dp_alpha[i];
                c = min_link_clearance(model, world, &t.circle, a, &tool, &mut buf);
            }
            let q = t.solve_branch(model, a, branch).q;
            let outcome = if !model.within_limits(&q) {
                Outcome::JointLimits
            } else {
                Outcome::Ok
            };
            waypoints[i] = Waypoint {
                outcome,
                q: (outcome == Outcome::Ok).then_some(q),
                alpha: Some(a),
                min_clearance: c,
            };
        }
        s = e;
    }
    // 6. Speeds and rates between consecutive safe waypoints.
    for i in 1..n {
        let (Some(q0), Some(q1)) = (waypoints[i - 1].q, waypoints[i].q) else {
            continue;
        };
        let dt = commands[i].1;
        let v = model.velocity_limits();
        if segment_start[i] {
            waypoints[i].outcome = Outcome::RateLimited;
        } else if (0..7).any(|j| angle_diff(q1[j], q0[j]).abs() > v[j] * dt) {
            waypoints[i].outcome = Outcome::VelocityLimited;
        }
    }
    plan.waypoints = waypoints;
    Ok(plan)
}
