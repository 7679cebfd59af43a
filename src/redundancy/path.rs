//! Whole-path planning: for a sequence of poses, the safe set per waypoint,
//! a dynamic programme over sampled elbow angles for one feasible corridor, one sparse Clarabel
//! QP over every `α_k` (first and second differences), then IK and the same independent check as
//! the online resolver, waypoint by waypoint, and against the previous waypoint.
//!
//! **The continuous coordinate.** α_E of each waypoint is measured from its own reference
//! direction, which flips by up to π within one step where the wrist passes the reference's
//! singular set. Rates, smoothness and the corridor are therefore all measured on the step from
//! the previous waypoint's elbow projected onto the next circle (the online resolver's
//! continuity angle, see `continuity`): the step from α_{k−1} to α_k is
//! `α_k − T_k(α_{k−1})`, with T_k that projection. Each waypoint's samples are laid out from its
//! own origin `φ_k = T_k(φ_{k−1})`, so sample j of one waypoint maps onto (or next to) sample j
//! of the next even where the reference flips. The QP works on offsets x_k from the DP corridor
//! α̂_k, with T_k linearised at α̂_{k−1}: step `x_k − g_k x_{k−1} + c_k`, where
//! `c_k = α̂_k − T_k(α̂_{k−1})` is the corridor's own step and g_k = T_k′(α̂_{k−1}). The reported
//! α_E of every waypoint stays in the robot's reference.

use crate::cancel::{Cancel, Cancelled};
use crate::kinematics::{Branch, IkTarget};
use crate::math::{JointVector, PI, Pose, Real, Vec3, angle_diff, wrap_angle};
use crate::qp::{PathProblem, PathQpSettings, QpStatus, solve_path_qp_cancellable};
use crate::redundancy::continuity::{Transfer, elbow_step_bound};
use crate::redundancy::joint_limits::joint_limit_arcs;
use crate::redundancy::resolver::{
    ARC_INSET, MinClearance, Outcome, ResolveError, ResolverSettings, min_link_clearance,
};
use crate::redundancy::{ArcSet, PlaneArcs, plane_safe_arcs};
use crate::robot::ArmModel;
use crate::world::{Link, LinkCapsules, NearestHints, World, links_clearance_into, plane_in_base};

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
    /// Why: `Ok`, or what stops this waypoint. A waypoint whose configuration is safe on its own
    /// but is reached from the previous waypoint's faster than the limits allow is
    /// `VelocityLimited` (a joint over its speed limit during dt) or `RateLimited` (the elbow
    /// turns about the shoulder–wrist axis by more than `alpha_rate`·dt, measured on the
    /// continuous coordinate, or moves further than that and the wrist's motion allow, or the
    /// corridor restarts here), never `Ok`.
    pub outcome: Outcome,
    /// The configuration (DH angles) when one is safe: for `Ok` and for `VelocityLimited` /
    /// `RateLimited` (safe, but reached too fast from the previous waypoint); `None` otherwise.
    pub q: Option<JointVector>,
    /// Its elbow angle α_E in the robot's reference, radians in (−π, π].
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
    /// Status of every path QP solve: one per corridor segment (a segment ends where no
    /// rate-limited continuation exists), plus one per re-solve with the waypoints whose
    /// answer failed the exact check pinned to the corridor.
    pub qp_status: Vec<QpStatus>,
    /// Interior-point iterations over all segments.
    pub qp_iterations: u32,
}

const NONE: u32 = u32::MAX;

/// Why [`plan_path_with`] returned no plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Invalid settings or a non-finite pose or `dt`.
    #[error(transparent)]
    Invalid(#[from] ResolveError),
    /// The [`Cancel`] token was cancelled (or its deadline passed) before the plan was done.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

/// The planner's stages, as reported to a progress callback of [`plan_path_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanStage {
    /// Reach, planes and the hand link, per waypoint.
    Prepare,
    /// The feasible elbow-angle samples, per waypoint.
    Sample,
    /// The dynamic programme, per waypoint.
    Corridor,
    /// The path QP and the exact checks, per waypoint of each segment.
    Smooth,
}

/// How often (in loop iterations of a few microseconds each) the planner asks its [`Cancel`]:
/// often enough to stop within a fraction of a millisecond of CPU, rarely enough to cost nothing.
const CANCEL_EVERY: usize = 64;

/// Progress reported to [`plan_path_with`]'s callback: the stage and the waypoints done of
/// the total (called at most every 64 waypoints).
pub type Progress<'a> = &'a mut dyn FnMut(PlanStage, usize, usize);

/// Waypoints probed when choosing the path's branch.
const BRANCH_PROBES: usize = 32;

/// How much of each step's α-rate budget `alpha_rate·dt` the corridor and the QP leave unused
/// (radians, at most 1 % of the budget): the QP meets its rows only to the interior-point
/// tolerance and its T_k is linearised, while the check after it is exact.
const RATE_MARGIN: Real = 1e-7;

/// Rounds of re-solving the QP with the waypoints that failed the check pinned to the corridor
/// before the corridor itself (checked sample by sample) is taken for the whole segment.
const PIN_ROUNDS: usize = 3;

/// One bit per (waypoint, sample): whether the sample is feasible.
struct Bits(Vec<u64>);

impl Bits {
    fn new(n: usize) -> Self {
        Bits(vec![0; n.div_ceil(64)])
    }
    #[inline]
    fn set(&mut self, i: usize) {
        self.0[i / 64] |= 1 << (i % 64);
    }
    #[inline]
    fn get(&self, i: usize) -> bool {
        self.0[i / 64] & (1 << (i % 64)) != 0
    }
    fn any_in(&self, r: std::ops::Range<usize>) -> bool {
        r.into_iter().any(|i| self.get(i))
    }
}

/// The most waypoints one path QP smooths at once (see the windows in [`plan_path_with`]).
const QP_WINDOW: usize = 2048;

/// Rounding allowance on the elbow-displacement check (metres).
const DISPLACEMENT_TOL: Real = 1e-9;

/// The α-rate budget the corridor and the QP plan with, radians.
fn planning_budget(rate: Real) -> Real {
    (rate - RATE_MARGIN.min(0.01 * rate)).max(0.0)
}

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
/// corridor restarts after them. Every configuration is checked on its own (joint limits, exact
/// clearance) and against the previous waypoint's (joint speeds over dt, the α rate on the
/// continuous coordinate, the elbow displacement the wrist's motion allows); see
/// [`Waypoint::outcome`].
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
    match plan_path_with(
        model,
        world,
        commands,
        settings,
        path,
        start,
        &Cancel::never(),
        &mut |_, _, _| {},
    ) {
        Ok(p) => Ok(p),
        Err(PlanError::Invalid(e)) => Err(e),
        // A token that is never cancelled cannot stop the plan.
        Err(PlanError::Cancelled(c)) => Err(ResolveError::Request(c.to_string())),
    }
}

/// [`plan_path`] that stops early when `cancel` is cancelled or its deadline passes (checked
/// every few hundred microseconds of work, also inside the path QP's iterations) and reports
/// its progress to `progress`.
///
/// Memory is linear in the waypoints: per waypoint and sample it keeps a feasibility bit and
/// a 16-bit back-pointer of the dynamic programme (2.1 bytes), plus about a kilobyte per
/// waypoint (its IK target, safe set and continuity map); the programme's costs are kept for two
/// waypoints only, and the path QP smooths windows of at most 2048 waypoints.
///
/// # Errors
/// [`PlanError::Invalid`] as [`plan_path`]; [`PlanError::Cancelled`] when stopped.
#[allow(clippy::too_many_arguments)]
pub fn plan_path_with(
    model: &ArmModel,
    world: &World,
    commands: &[(Pose, Real)],
    settings: &ResolverSettings,
    path: &PathSettings,
    start: Option<&JointVector>,
    cancel: &Cancel,
    progress: Progress<'_>,
) -> Result<PathPlan, PlanError> {
    let check = |i: usize| {
        if i.is_multiple_of(CANCEL_EVERY) && cancel.is_cancelled() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    };
    settings.validate()?;
    if path.samples < 8 || path.samples > 1 << 16 {
        return Err(ResolveError::Setting {
            name: "samples",
            value: path.samples as Real,
            reason: "must be in [8, 65536]",
        }
        .into());
    }
    path.qp.validate().map_err(ResolveError::from)?;
    for (i, (pose, dt)) in commands.iter().enumerate() {
        if !pose.to_homogeneous().iter().all(|x| x.is_finite()) {
            return Err(ResolveError::Request(format!(
                "waypoint {i}: pose has a non-finite entry"
            ))
            .into());
        }
        if i > 0 && !(dt.is_finite() && *dt > 0.0) {
            return Err(ResolveError::Request(format!(
                "waypoint {i}: dt = {dt} s must be finite and > 0"
            ))
            .into());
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
    let mut hints = NearestHints::default();

    // 1. Per waypoint: reach, planes, the fixed hand link.
    let mut prepared: Vec<Prepared> = Vec::with_capacity(n);
    for (i, (pose, _)) in commands.iter().enumerate() {
        check(i)?;
        if i.is_multiple_of(CANCEL_EVERY) {
            progress(PlanStage::Prepare, i, n);
        }
        prepared.push({
            let tool = (pose * model.flange_from_tool()).translation.vector;
            let Ok(target) = IkTarget::new(model, pose) else {
                prepared.push(Prepared {
                    target: None,
                    tool,
                    fixed_unsafe: false,
                    plane_set: ArcSet::empty(),
                });
                continue;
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
        });
    }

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
    let mut safe: Vec<Option<ArcSet>> = Vec::with_capacity(n);
    for (i, p) in prepared.iter().enumerate() {
        check(i)?;
        safe.push(match (&p.target, p.fixed_unsafe) {
            (Some(t), false) => Some(p.plane_set.intersection(
                &joint_limit_arcs(model, t, branch, &settings.joint_limits).unwrap_or_default(),
            )),
            _ => None,
        });
    }

    // 3. The continuity map between consecutive reachable waypoints, and each waypoint's sample
    // origin carried along it (so the grid turns with the reference direction).
    let transfers: Vec<Option<Transfer>> = (0..n)
        .map(|i| {
            match (
                i.checked_sub(1).map(|h| &prepared[h].target),
                &prepared[i].target,
            ) {
                (Some(Some(a)), Some(b)) => Some(Transfer::between(&a.circle, &b.circle)),
                _ => None,
            }
        })
        .collect();
    let mut origin = vec![-PI; n];
    for i in 1..n {
        if let Some(t) = &transfers[i] {
            origin[i] = t.angle_or_same(origin[i - 1]);
        }
    }
    let k = path.samples;
    let step = 2.0 * PI / k as Real;
    // origin ∈ (−π, π] and step·j ∈ [0, 2π), so one turn back wraps it.
    let grid = |i: usize, j: usize| {
        let x = origin[i] + step * j as Real;
        if x > PI { x - 2.0 * PI } else { x }
    };
    let rate_of = |i: usize| settings.alpha_rate * commands[i].1;

    // 4. Feasible samples.
    let mut feasible = Bits::new(n * k);
    for i in 0..n {
        check(i)?;
        if i.is_multiple_of(CANCEL_EVERY) {
            progress(PlanStage::Sample, i, n);
        }
        let (Some(s), Some(t)) = (&safe[i], &prepared[i].target) else {
            continue;
        };
        for j in 0..k {
            // Thousands of samples per waypoint each cost a clearance query.
            if (j + 1).is_multiple_of(1024) && cancel.is_cancelled() {
                return Err(Cancelled.into());
            }
            let a = grid(i, j);
            if s.contains(a)
                && min_link_clearance(model, world, &t.circle, a, &prepared[i].tool, &mut hints)
                    .is_none_or(|c| c.value >= d_min)
            {
                feasible.set(i * k + j);
            }
        }
    }

    // 5. Dynamic programme, segment by segment: minimise Σ step² under |step| ≤ budget, each
    // step from a sample's continuity angle on the next circle to a sample there.
    // Costs of the previous and the current waypoint only; back-pointers for all (16 bits: a
    // sample index < 65536). A finite cost of a waypoint that is not a segment start always
    // came with its back-pointer, so no sentinel is needed. `best` keeps each waypoint's
    // cheapest sample for the backtrack.
    let mut prev_cost = vec![Real::INFINITY; k];
    let mut cur_cost = vec![Real::INFINITY; k];
    let mut pred = vec![0u16; n * k];
    let mut best = vec![NONE; n];
    let mut segment_start = vec![false; n];
    let table: Vec<(Real, Real)> = (0..k).map(|j| (step * j as Real).sin_cos()).collect();
    let mut mapped = Vec::with_capacity(k);
    for i in 0..n {
        check(i)?;
        if i.is_multiple_of(CANCEL_EVERY) {
            progress(PlanStage::Corridor, i, n);
        }
        std::mem::swap(&mut prev_cost, &mut cur_cost);
        cur_cost.fill(Real::INFINITY);
        if !feasible.any_in(i * k..(i + 1) * k) {
            continue;
        }
        let linked = i > 0 && prev_cost.iter().any(|c| c.is_finite());
        let mut any = false;
        if let (true, Some(t)) = (linked, &transfers[i]) {
            let budget = planning_budget(rate_of(i));
            // The samples within the budget of a continuity angle u (a position along this
            // row's grid) are those with |step·j − u| ≤ budget; all of them once the budget
            // spans the circle.
            let (ki, w) = (k as isize, budget / step);
            let every = 2.0 * w + 1.0 >= k as Real;
            t.grid_angles(origin[i - 1], &table, &mut mapped);
            for (jj, &ac) in mapped.iter().enumerate() {
                // With many samples and a wide budget one waypoint is millions of steps.
                if (jj + 1).is_multiple_of(256) && cancel.is_cancelled() {
                    return Err(Cancelled.into());
                }
                let c0 = prev_cost[jj];
                if !c0.is_finite() {
                    continue;
                }
                let u = angle_diff(ac, origin[i]);
                let u = if u < 0.0 { u + 2.0 * PI } else { u };
                let range = if every {
                    0..=ki - 1
                } else {
                    ((u / step - w).ceil() as isize)..=((u / step + w).floor() as isize)
                };
                for jr in range {
                    // u/step ∈ [0, k] and w < k/2: at most one turn either way (and no
                    // integer division in this loop).
                    let j = if jr < 0 {
                        jr + ki
                    } else if jr >= ki {
                        jr - ki
                    } else {
                        jr
                    } as usize;
                    if !feasible.get(i * k + j) {
                        continue;
                    }
                    // Unwrapped, the step is step·jr − u (|·| ≤ π when not `every`).
                    let delta = if every {
                        angle_diff(grid(i, j), ac)
                    } else {
                        step * jr as Real - u
                    };
                    if delta.abs() > budget {
                        continue;
                    }
                    let total = c0 + delta * delta;
                    if total < cur_cost[j] {
                        cur_cost[j] = total;
                        // jj < k ≤ 65536.
                        pred[i * k + j] = jj as u16;
                        any = true;
                    }
                }
            }
        }
        if !any {
            // No continuation within the rate limit (or nothing to continue): restart the
            // corridor here.
            for (j, c) in cur_cost.iter_mut().enumerate() {
                if feasible.get(i * k + j) {
                    *c = 0.0;
                }
            }
        }
        segment_start[i] = !any;
        best[i] = cur_cost
            .iter()
            .enumerate()
            .filter(|(_, c)| c.is_finite())
            .min_by(|a, b| a.1.total_cmp(b.1))
            .map_or(NONE, |(j, _)| j as u32);
    }
    drop((prev_cost, cur_cost));

    // 6. Backtrack each segment, then one QP per segment.
    let mut dp_alpha = vec![Real::NAN; n];
    let mut dp_index = vec![NONE; n];
    let mut i = n;
    while i > 0 {
        i -= 1;
        if best[i] == NONE {
            continue;
        }
        let mut j = best[i] as usize;
        loop {
            dp_index[i] = j as u32;
            dp_alpha[i] = grid(i, j);
            if segment_start[i] || i == 0 {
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
    drop(pred);
    let mut s = 0;
    // Whether window [s, …) continues a segment cut at s (its first offset is then pinned).
    let mut pin_first = false;
    while s < n {
        check(s)?;
        progress(PlanStage::Smooth, s, n);
        if dp_index[s] == NONE {
            s += 1;
            continue;
        }
        let mut e = s + 1;
        while e < n && dp_index[e] != NONE && !segment_start[e] {
            e += 1;
        }
        // A long segment is smoothed in windows of QP_WINDOW waypoints that share their end
        // waypoint, pinned to the corridor (feasible for both sides): the solver's memory and
        // the CPU time of one interior-point iteration (how soon a cancellation is seen) stay
        // bounded, at the price of passing through the corridor once per window.
        let pin_last = e - s > QP_WINDOW;
        if pin_last {
            e = s + QP_WINDOW;
        }
        // Window [s, e): offsets x from the corridor, their bounds, the linearised steps.
        let m = e - s;
        let mut lo = Vec::with_capacity(m);
        let mut hi = Vec::with_capacity(m);
        let mut rate = Vec::with_capacity(m.saturating_sub(1));
        let mut gain = Vec::with_capacity(m.saturating_sub(1));
        let mut shift = Vec::with_capacity(m.saturating_sub(1));
        for i in s..e {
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
                    if !feasible.get(i * k + next as usize) {
                        let out = grid(i, next as usize);
                        return if set.contains(out) {
                            step * w as Real
                        } else {
                            // The exact arc end lies between the last feasible sample and `out`.
                            let arc = set.arc_containing(grid(i, j0)).expect("j0 is in the set");
                            let end = if dir > 0 { arc.1 } else { arc.0 };
                            (angle_diff(end, grid(i, j0)) * dir as Real)
                                .clamp(0.0, step * (w + 1) as Real)
                        };
                    }
                    w += 1;
                }
            };
            let (down, up) = (run(-1), run(1));
            let inset = |x: Real| if x >= PI { x } else { (x - ARC_INSET).max(0.0) };
            lo.push(-inset(down));
            hi.push(inset(up));
            if i > s {
                let t = transfers[i]
                    .as_ref()
                    .expect("a linked DP point has a transfer");
                rate.push(planning_budget(rate_of(i)));
                gain.push(t.slope(dp_alpha[i - 1]));
                shift.push(angle_diff(dp_alpha[i], t.angle_or_same(dp_alpha[i - 1])));
            }
        }
        if pin_first {
            (lo[0], hi[0]) = (0.0, 0.0);
        }
        if pin_last {
            (lo[m - 1], hi[m - 1]) = (0.0, 0.0);
        }
        let reference = vec![0.0; m];
        let mut offsets = vec![0.0; m];
        let mut alphas = vec![0.0; m];
        let mut failed: Vec<usize> = Vec::new();
        for _ in 0..=PIN_ROUNDS {
            let problem = PathProblem {
                reference: &reference,
                lo: &lo,
                hi: &hi,
                rate: &rate,
                gain: &gain,
                shift: &shift,
            };
            let sol = solve_path_qp_cancellable(&path.qp, &problem, cancel)
                .map_err(ResolveError::from)?;
            if cancel.is_cancelled() {
                return Err(Cancelled.into());
            }
            plan.qp_status.push(sol.status);
            plan.qp_iterations += sol.iterations;
            if !sol.status.has_solution() {
                break;
            }
            // The exact check of the QP's answer: safe set and clearance per waypoint (the answer
            // between samples may graze an obstacle), and the exact step from the previous one.
            failed.clear();
            for (idx, i) in (s..e).enumerate() {
                check(idx)?;
                let t = prepared[i]
                    .target
                    .as_ref()
                    .expect("a DP point is reachable");
                let a = wrap_angle(dp_alpha[i] + sol.alpha[idx]);
                alphas[idx] = a;
                let unsafe_here = !safe[i].as_ref().is_some_and(|set| set.contains(a))
                    || min_link_clearance(
                        model,
                        world,
                        &t.circle,
                        a,
                        &prepared[i].tool,
                        &mut hints,
                    )
                    .is_some_and(|c| c.value < d_min);
                if unsafe_here {
                    failed.push(idx);
                }
                if idx > 0 {
                    let t = transfers[i]
                        .as_ref()
                        .expect("a linked DP point has a transfer");
                    let turn = angle_diff(a, t.angle_or_same(alphas[idx - 1]));
                    if turn.abs() > rate_of(i) {
                        failed.extend([idx - 1, idx]);
                    }
                }
            }
            if failed.is_empty() {
                offsets.copy_from_slice(&sol.alpha);
                break;
            }
            // Pin the failures to the corridor (checked, and x = 0 keeps every row feasible).
            for &idx in &failed {
                lo[idx] = 0.0;
                hi[idx] = 0.0;
            }
        }
        // `offsets` stays 0 (the corridor) unless a QP answer passed the check.
        for (idx, i) in (s..e).enumerate() {
            check(idx)?;
            let t = prepared[i]
                .target
                .as_ref()
                .expect("a DP point is reachable");
            let a = wrap_angle(dp_alpha[i] + offsets[idx]);
            let c = min_link_clearance(model, world, &t.circle, a, &prepared[i].tool, &mut hints);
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
        (s, pin_first) = if pin_last { (e - 1, true) } else { (e, false) };
    }

    // 7. Every safe waypoint against the previous one: a corridor restart, the α rate on the
    // continuous coordinate, the elbow displacement, the joint speeds.
    let v = model.velocity_limits();
    for i in 1..n {
        let (Some(q0), Some(q1)) = (waypoints[i - 1].q, waypoints[i].q) else {
            continue;
        };
        let (Some(a0), Some(a1)) = (waypoints[i - 1].alpha, waypoints[i].alpha) else {
            continue;
        };
        let (Some(t0), Some(t1), Some(t)) =
            (&prepared[i - 1].target, &prepared[i].target, &transfers[i])
        else {
            continue;
        };
        let dt = commands[i].1;
        let rate = rate_of(i);
        let turn = angle_diff(a1, t.angle_or_same(a0));
        let moved = (t1.circle.point(a1) - t0.circle.point(a0)).norm();
        let allowed = elbow_step_bound(&t0.circle, &t1.circle, model.d_se(), rate);
        if segment_start[i] || turn.abs() > rate || moved > allowed + DISPLACEMENT_TOL {
            waypoints[i].outcome = Outcome::RateLimited;
        } else if (0..7).any(|j| angle_diff(q1[j], q0[j]).abs() > v[j] * dt) {
            waypoints[i].outcome = Outcome::VelocityLimited;
        }
    }
    plan.waypoints = waypoints;
    Ok(plan)
}
