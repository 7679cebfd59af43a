//! The online resolver: one pose after another, with state (DESIGN §3 "Choosing the arc", "The
//! QP").
//!
//! Per step: the pose's elbow circle → the plane arcs (exact) ∩ the joint-limit arcs of the
//! session's branch (exact) → the arc holding the continuity angle `α_c` (the previous elbow
//! point projected onto the new circle, so a change of reference frame causes no jump) → the
//! Clarabel QP over `δ = α − α_c` with linearised joint margins and clearances, re-linearised a
//! bounded number of times → closed-form IK at `α*` → an independent check (joint limits, planes,
//! exact clearance, joint speeds). Only a configuration that passes the check is labelled
//! [`Outcome::Ok`]; otherwise the outcome says why and carries the last safe configuration.

use smallvec::SmallVec;

use crate::kinematics::{Branch, ElbowCircle, IkTarget};
use crate::math::{JointVector, PI, Pose, Real, Vec3, angle_diff, wrap_angle};
use crate::qp::{ElbowProblem, ElbowQp, LinearRow, QpError, QpSettings, QpStatus, SolverSettings};
use crate::redundancy::joint_limits::{JointLimitSettings, joint_limit_arcs};
use crate::redundancy::{ArcSet, Plane, PlaneArcs, Violation, plane_safe_arcs};
use crate::robot::ArmModel;
use crate::world::{
    Link, LinkCapsules, PairClearance, PairSlope, World, clearance_and_slope_into, clearance_into,
    links_clearance_into, plane_in_base,
};

/// How far inside a safe arc's ends the solution is kept (radians), so that a QP answer on the
/// boundary (feasible only to the solver's tolerance) is still strictly safe.
pub const ARC_INSET: Real = 1e-8;

/// Row capacities of the QP workspaces a resolver keeps, for margin rows and for clearance
/// rows (a step uses the smallest bucket that holds its rows; beyond the last, the exact count,
/// capped by `qp.margin_rows` / `qp.clearance_rows`). A 0 bucket leaves that epigraph out of
/// the QP, which is what most obstacle-free steps use.
pub const ROW_BUCKETS: [usize; 5] = [0, 1, 4, 16, 64];

/// The smallest bucket holding `need` rows, at most `cap` (but never below `need`).
fn bucket(need: usize, cap: usize) -> usize {
    ROW_BUCKETS
        .iter()
        .copied()
        .find(|b| *b >= need)
        .unwrap_or(need)
        .min(cap.max(need))
}

/// The QP answer is re-linearised only while it moves by more than this (radians): exactness
/// comes from the check after the QP, the linearisation only steers the choice.
pub const RELINEARISE_TOL: Real = 0.02;

/// Spacing of the elbow angles tried when a session starts without state, radians.
pub const START_SAMPLE_STEP: Real = PI / 36.0;

/// Step for the central difference of the closed-form joint profiles in α (radians).
const FD_STEP: Real = 1e-6;

/// Settings of the resolver, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolverSettings {
    /// Extra distance kept from planes (on top of the link radii) and the minimum clearance to
    /// obstacles, metres.
    pub safety_distance: Real,
    /// Obstacles farther than this from a link are not linearised, metres.
    pub influence_distance: Real,
    /// Largest elbow rate about the shoulder–wrist axis, rad/s: `|α − α_c| ≤ alpha_rate · Δt`,
    /// with α_c the previous elbow projected onto the new circle. (The α_E coordinate itself
    /// may change by more when the reference frame turns with the wrist near its singular set;
    /// the elbow does not.)
    pub alpha_rate: Real,
    /// Trust region of each linearisation, radians.
    pub trust_radius: Real,
    /// Most QP solves per step (re-linearisations + 1).
    pub max_linearisations: u32,
    /// Joint margins above this (normalised, 1 = mid-range) earn nothing more.
    pub margin_cap: Real,
    /// Clearances above this (metres) earn nothing more.
    pub clearance_cap: Real,
    /// Joint-limit arc settings (singular band).
    pub joint_limits: JointLimitSettings,
    /// QP weights and solver settings.
    pub qp: QpSettings,
    /// Samples of the allowed δ interval searched when the linearised QP answer fails the exact
    /// clearance check.
    pub fallback_samples: usize,
}

impl Default for ResolverSettings {
    fn default() -> Self {
        ResolverSettings {
            safety_distance: 0.02,
            influence_distance: 0.3,
            alpha_rate: 2.0,
            trust_radius: 0.2,
            max_linearisations: 3,
            margin_cap: 0.5,
            clearance_cap: 0.2,
            joint_limits: JointLimitSettings::default(),
            // The per-cycle QP is tiny and unit-scaled (radians, normalised margins, metres), and
            // its answer is re-checked exactly afterwards: 1e-7 tolerances without equilibration
            // or refinement cut Clarabel's work roughly in half (STACK.md §5).
            qp: QpSettings {
                solver: SolverSettings {
                    tol_gap_abs: 1e-7,
                    tol_gap_rel: 1e-7,
                    tol_feas: 1e-7,
                    equilibrate: false,
                    iterative_refinement: false,
                    ..SolverSettings::default()
                },
                ..QpSettings::default()
            },
            fallback_samples: 256,
        }
    }
}

/// Why settings or a request are unusable (caller errors, not outcomes).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResolveError {
    /// A setting is out of range.
    #[error("setting {name} = {value}: {reason}")]
    Setting {
        /// The field.
        name: &'static str,
        /// The value.
        value: Real,
        /// The allowed range.
        reason: &'static str,
    },
    /// The QP settings are invalid.
    #[error("qp settings: {0}")]
    Qp(String),
    /// A request value is NaN or infinite, or out of range.
    #[error("{0}")]
    Request(String),
}

impl From<QpError> for ResolveError {
    fn from(e: QpError) -> Self {
        ResolveError::Qp(e.to_string())
    }
}

impl ResolverSettings {
    /// Checks every field.
    ///
    /// # Errors
    /// [`ResolveError::Setting`] naming the field.
    pub fn validate(&self) -> Result<(), ResolveError> {
        let check = |name, value: Real, ok: bool, reason| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(ResolveError::Setting {
                    name,
                    value,
                    reason,
                })
            }
        };
        check(
            "safety_distance",
            self.safety_distance,
            self.safety_distance >= 0.0,
            "must be ≥ 0 m",
        )?;
        check(
            "influence_distance",
            self.influence_distance,
            self.influence_distance > 0.0,
            "must be > 0 m",
        )?;
        check(
            "alpha_rate",
            self.alpha_rate,
            self.alpha_rate > 0.0,
            "must be > 0 rad/s",
        )?;
        check(
            "trust_radius",
            self.trust_radius,
            self.trust_radius > 0.0,
            "must be > 0 rad",
        )?;
        check(
            "max_linearisations",
            self.max_linearisations as Real,
            self.max_linearisations >= 1,
            "must be ≥ 1",
        )?;
        check(
            "margin_cap",
            self.margin_cap,
            self.margin_cap > 0.0,
            "must be > 0",
        )?;
        check(
            "clearance_cap",
            self.clearance_cap,
            self.clearance_cap > 0.0,
            "must be > 0 m",
        )?;
        check(
            "fallback_samples",
            self.fallback_samples as Real,
            self.fallback_samples >= 2,
            "must be ≥ 2",
        )?;
        self.joint_limits
            .validate()
            .map_err(|_| ResolveError::Setting {
                name: "joint_limits.singular_band",
                value: self.joint_limits.singular_band,
                reason: "must be in [0, π/2) rad",
            })?;
        self.qp.validate()?;
        Ok(())
    }
}

/// What a step concluded. Only [`Outcome::Ok`] commands a new configuration; every other outcome
/// carries the last safe configuration (or none before the first success).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// A safe configuration within every limit.
    Ok,
    /// The wrist is out of the arm's reach.
    Unreachable,
    /// A point that does not move with α_E (shoulder, wrist, tool, or the hand link) is too close
    /// to a plane or an obstacle: no elbow angle can help.
    WristUnsafe,
    /// The planes and obstacles leave no elbow angle on this branch.
    NoSafeElbow,
    /// The joint limits (alone, or with the planes) leave no elbow angle on this branch.
    JointLimits,
    /// Safe elbow angles exist but not within the α_E rate limit of the current one.
    RateLimited,
    /// The safe configuration would need a joint faster than its velocity limit.
    VelocityLimited,
    /// The QP solver failed numerically (reported, never hidden).
    SolverFailed,
}

impl Outcome {
    /// The lower-case name used in CSV output and logs.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Ok => "ok",
            Outcome::Unreachable => "unreachable",
            Outcome::WristUnsafe => "wrist_unsafe",
            Outcome::NoSafeElbow => "no_safe_elbow",
            Outcome::JointLimits => "joint_limits",
            Outcome::RateLimited => "rate_limited",
            Outcome::VelocityLimited => "velocity_limited",
            Outcome::SolverFailed => "solver_failed",
        }
    }
}

/// The smallest clearance of a configuration and where it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MinClearance {
    /// Signed clearance, metres (negative when penetrating).
    pub value: Real,
    /// The link.
    pub link: Link,
    /// Index of the obstacle in the world's scene.
    pub obstacle: usize,
}

/// What a step saw and did, for logs and clients.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Diagnostics {
    /// Elbow angles clear of every plane (radians).
    pub plane_arcs: ArcSet,
    /// Elbow angles inside the joint limits on the branch (radians).
    pub joint_arcs: ArcSet,
    /// Their intersection: the safe set before obstacles.
    pub safe_arcs: ArcSet,
    /// The arc the solution was chosen in, `(start, end)` counter-clockwise.
    pub chosen_arc: Option<(Real, Real)>,
    /// The continuity angle α_c (radians).
    pub continuity_angle: Option<Real>,
    /// The smallest link–obstacle clearance of the returned configuration.
    pub min_clearance: Option<MinClearance>,
    /// Per joint `min(q − lower, upper − q) / ((upper − lower)/2)` of the returned
    /// configuration (1 = mid-range, 0 = at a limit); `∞` for an unlimited joint.
    pub joint_margins: [Real; 7],
    /// Fixed points that violate a plane.
    pub violations: SmallVec<[Violation; 4]>,
    /// Interior-point iterations over all QP solves of the step.
    pub qp_iterations: u32,
    /// Status of the last QP solve.
    pub qp_status: Option<QpStatus>,
    /// QP solves in the step.
    pub linearisations: u32,
    /// How many of those were answered by the closed-form candidate with its KKT certificate
    /// ([`QpSettings::certify_first`]) instead of Clarabel's iterations.
    pub qp_certified: u32,
    /// Whether the exact clearance check rejected the QP answer and a sampled search was used.
    pub used_fallback: bool,
    /// The world version the step saw.
    pub world_version: u64,
}

/// One step's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Why.
    pub outcome: Outcome,
    /// The configuration to command, DH angles: the new one when `Ok`, else the last safe one.
    pub q: Option<JointVector>,
    /// The elbow angle of `q`, radians.
    pub alpha: Option<Real>,
    /// The branch of `q`.
    pub branch: Option<Branch>,
    /// What the step saw.
    pub diagnostics: Diagnostics,
}

/// A session's continuity state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionState {
    /// The branch kept across steps.
    pub branch: Branch,
    /// The last elbow angle, radians.
    pub alpha: Real,
    /// The last safe configuration, DH angles.
    pub q: JointVector,
    /// The last elbow point, base frame, metres (projected onto the next circle for α_c).
    pub elbow: Vec3,
    /// The world version of the last solution.
    pub world_version: u64,
}

/// The online resolver of one robot session: model, settings, QP workspace, state.
pub struct Resolver<'m> {
    model: &'m ArmModel,
    settings: ResolverSettings,
    /// QP workspaces by (margin, clearance) row capacity (see [`ROW_BUCKETS`]), built on first use:
    /// Clarabel's cost grows with the row count, so a step with few nearby obstacles uses a
    /// small problem, and each structure is set up once per session and then updated in place.
    qps: Vec<((usize, usize), ElbowQp)>,
    state: Option<SessionState>,
    planes_base: Vec<Plane>,
    pairs: Vec<PairSlope>,
    exact_pairs: Vec<PairClearance>,
    margins: Vec<LinearRow>,
    clearances: Vec<LinearRow>,
    /// DH joints at the last linearisation point and their derivative in α (rad/rad).
    q_lin: JointVector,
    dq_lin: JointVector,
}

impl std::fmt::Debug for Resolver<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Resolver")
            .field("robot", &self.model.name())
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

/// One command to the resolver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The flange pose, base frame.
    pub base_from_flange: Pose,
    /// Time since the previous command, seconds (> 0).
    pub dt: Real,
    /// A preferred elbow angle (radians), pulled towards with `qp.w_pref`.
    pub preferred_alpha: Option<Real>,
}

/// The exact smallest link–obstacle clearance with the elbow at `alpha` on `circle` (every
/// pair, no influence cut-off), `None` without obstacles; `buf` is scratch space reused across
/// calls. The independent check of both the online resolver and the path planner.
pub(crate) fn min_link_clearance(
    model: &ArmModel,
    world: &World,
    circle: &ElbowCircle,
    alpha: Real,
    tool: &Vec3,
    buf: &mut Vec<PairClearance>,
) -> Option<MinClearance> {
    if world.scene().is_empty() {
        return None;
    }
    let e = circle.point(alpha);
    let links = LinkCapsules::from_points(model, &circle.shoulder, &e, &circle.wrist, tool);
    buf.clear();
    clearance_into(world.scene(), &links, Real::INFINITY, buf)
        .min
        .map(|p| MinClearance {
            value: p.value,
            link: p.link,
            obstacle: p.obstacle,
        })
}

/// Removes the rows that never fall below another row over `[−reach, reach]` around the
/// linearisation point: only the lower envelope reaches the epigraph (and a dominated clearance
/// row's `≥ d_min` is implied by the row below it), so the QP keeps its optimum with fewer rows.
/// Linear rows compare at the two ends; ties keep the first.
fn prune_dominated(rows: &mut Vec<LinearRow>, reach: Real) {
    let ends = |r: &LinearRow| (r.value - r.slope * reach, r.value + r.slope * reach);
    let mut keep: SmallVec<[bool; 64]> = SmallVec::new();
    for (i, row) in rows.iter().enumerate() {
        let (a, b) = ends(row);
        let dominated = rows.iter().enumerate().any(|(k, r)| {
            let (c, d) = ends(r);
            k != i && c <= a && d <= b && (c < a || d < b || k < i)
        });
        keep.push(!dominated);
    }
    let mut k = keep.iter();
    rows.retain(|_| *k.next().expect("one flag per row"));
}

fn joint_margin(lo: Real, hi: Real, q: Real) -> Real {
    if lo <= -PI && hi >= PI {
        Real::INFINITY
    } else {
        (q - lo).min(hi - q) / ((hi - lo) / 2.0)
    }
}

/// Counter-clockwise distance from `a` to `b`, in [0, 2π).
fn ccw(a: Real, b: Real) -> Real {
    (b - a).rem_euclid(2.0 * PI)
}

impl<'m> Resolver<'m> {
    /// A resolver for `model`.
    ///
    /// # Errors
    /// [`ResolveError`] for invalid settings.
    pub fn new(model: &'m ArmModel, settings: ResolverSettings) -> Result<Self, ResolveError> {
        settings.validate()?;
        Ok(Resolver {
            model,
            qps: Vec::new(),
            state: None,
            planes_base: Vec::new(),
            pairs: Vec::with_capacity(64),
            exact_pairs: Vec::with_capacity(64),
            margins: Vec::with_capacity(14),
            clearances: Vec::with_capacity(settings.qp.clearance_rows),
            q_lin: JointVector::zeros(),
            dq_lin: JointVector::zeros(),
            settings,
        })
    }

    /// The robot.
    pub fn model(&self) -> &ArmModel {
        self.model
    }

    /// The settings.
    pub fn settings(&self) -> &ResolverSettings {
        &self.settings
    }

    /// The continuity state (`None` before the first safe solution).
    pub fn state(&self) -> Option<&SessionState> {
        self.state.as_ref()
    }

    /// Starts from a known configuration (DH angles), e.g. the robot's current joints: its
    /// branch is kept and its elbow is the first continuity point.
    pub fn seed(&mut self, q: &JointVector, world_version: u64) {
        let p = crate::kinematics::arm_points(self.model, q);
        self.state = Some(SessionState {
            branch: Branch::of(q),
            alpha: crate::kinematics::elbow_angle(self.model, q),
            q: *q,
            elbow: p.elbow,
            world_version,
        });
    }

    /// Replaces the state (a stateless caller passes the previous state back in).
    pub fn set_state(&mut self, state: Option<SessionState>) {
        self.state = state;
    }

    /// The world's planes in the base frame, recomputed every step into a reused buffer (a
    /// cache keyed on the version alone confused two worlds built with the same version).
    fn map_planes(&mut self, world: &World) {
        self.planes_base.clear();
        let wb = self.model.world_from_base();
        self.planes_base
            .extend(world.planes().iter().map(|p| plane_in_base(p, wb)));
    }

    fn hold(&self, outcome: Outcome, diagnostics: Diagnostics) -> Solution {
        Solution {
            outcome,
            q: self.state.map(|s| s.q),
            alpha: self.state.map(|s| s.alpha),
            branch: self.state.map(|s| s.branch),
            diagnostics,
        }
    }

    /// The joint-margin rows (value, slope in α) at `alpha` on `branch` that can bind within
    /// `reach` radians of it: a row whose value stays above the cap over the whole reachable
    /// interval can never be the minimum that the epigraph sees, so it is left out (exactly).
    fn margin_rows(&mut self, target: &IkTarget, alpha: Real, branch: Branch, reach: Real) {
        let m = self.model;
        let map = m.joint_map();
        let (q0, q1, q2) = (
            target.solve_branch(m, alpha, branch).q,
            target.solve_branch(m, alpha + FD_STEP, branch).q,
            target.solve_branch(m, alpha - FD_STEP, branch).q,
        );
        self.q_lin = q0;
        self.dq_lin = JointVector::from_fn(|j, _| angle_diff(q1[j], q2[j]) / (2.0 * FD_STEP));
        let (q, qp, qm) = (map.from_dh(&q0), map.from_dh(&q1), map.from_dh(&q2));
        self.margins.clear();
        for j in 0..7 {
            let (lo, hi) = (m.lower()[j], m.upper()[j]);
            if lo <= -PI && hi >= PI {
                continue;
            }
            let h = (hi - lo) / 2.0;
            let dq = angle_diff(qp[j], qm[j]) / (2.0 * FD_STEP);
            for row in [
                LinearRow {
                    value: (q[j] - lo) / h,
                    slope: dq / h,
                },
                LinearRow {
                    value: (hi - q[j]) / h,
                    slope: -dq / h,
                },
            ] {
                if row.value - row.slope.abs() * reach <= self.settings.margin_cap {
                    self.margins.push(row);
                }
            }
        }
    }

    /// The clearance rows at `alpha` within the influence distance that can bind within `reach`
    /// radians (above both the cap and `d_min` over the whole interval, a row constrains
    /// nothing), smallest first, up to the QP's capacity.
    fn clearance_rows(
        &mut self,
        world: &World,
        circle: &ElbowCircle,
        alpha: Real,
        tool: &Vec3,
        reach: Real,
    ) {
        self.pairs.clear();
        self.clearances.clear();
        if world.scene().is_empty() {
            return;
        }
        clearance_and_slope_into(
            world.scene(),
            self.model,
            circle,
            alpha,
            tool,
            self.settings.influence_distance,
            &mut self.pairs,
        );
        // The hand does not move with α; it is checked once per pose instead.
        let floor = self
            .settings
            .clearance_cap
            .max(self.settings.safety_distance);
        self.pairs.retain(|p| {
            p.clearance.link != Link::Hand && p.clearance.value - p.slope.abs() * reach <= floor
        });
        let cap = self.settings.qp.clearance_rows;
        if self.pairs.len() > cap {
            self.pairs.select_nth_unstable_by(cap, |a, b| {
                a.clearance.value.total_cmp(&b.clearance.value)
            });
            self.pairs.truncate(cap);
        }
        self.clearances.extend(self.pairs.iter().map(|p| LinearRow {
            value: p.clearance.value,
            slope: p.slope,
        }));
    }

    fn exact_min_clearance(
        &mut self,
        world: &World,
        circle: &ElbowCircle,
        alpha: Real,
        tool: &Vec3,
    ) -> Option<MinClearance> {
        min_link_clearance(
            self.model,
            world,
            circle,
            alpha,
            tool,
            &mut self.exact_pairs,
        )
    }

    /// The branch and starting angle for a session with no state: over every branch, the safe
    /// elbow angle (sampled every [`START_SAMPLE_STEP`] and at the preferred angle) with the
    /// largest smallest joint margin (capped), then the most room to the safe set's ends, so a
    /// session does not start against a limit or a plane.
    fn choose_start(
        &self,
        target: &IkTarget,
        plane_set: &ArcSet,
        preferred: Option<Real>,
    ) -> Option<(Branch, ArcSet, Real)> {
        let m = self.model;
        let score = |alpha: Real, b: Branch| -> Real {
            let q = m.joint_map().from_dh(&target.solve_branch(m, alpha, b).q);
            (0..7)
                .map(|j| joint_margin(m.lower()[j], m.upper()[j], q[j]))
                .fold(Real::INFINITY, Real::min)
                .min(self.settings.margin_cap)
        };
        let mut best: Option<(Branch, ArcSet, Real, Real)> = None;
        for b in Branch::ALL {
            let joints = joint_limit_arcs(m, target, b, &self.settings.joint_limits)
                .unwrap_or_else(|_| ArcSet::empty());
            let set = plane_set.intersection(&joints);
            if set.is_empty() {
                continue;
            }
            // Ties in margin (unlimited joints, or every margin above the cap) go to the angle
            // farthest from the safe set's ends, i.e. the middle of the widest arc.
            let outside = set.complement();
            let consider = |alpha: Real, best: &mut Option<(Branch, ArcSet, Real, Real)>| {
                let room = outside.distance(alpha).unwrap_or(PI).min(PI);
                let s = score(alpha, b) + 1e-3 * room;
                if best.as_ref().is_none_or(|x| s > x.3) {
                    *best = Some((b, joints.clone(), wrap_angle(alpha), s));
                }
            };
            if let Some(p) = preferred.filter(|p| set.contains(*p)) {
                // A safe preferred angle wins over any sampled one on margin ties.
                consider(p, &mut best);
            }
            for (s0, e0) in set.arcs() {
                let width = e0 - s0;
                let n = ((width / START_SAMPLE_STEP).ceil() as usize).max(1);
                for k in 0..n {
                    consider(s0 + width * (k as Real + 0.5) / n as Real, &mut best);
                }
            }
        }
        best.map(|(b, joints, alpha, _)| (b, joints, alpha))
    }

    /// Resolves one command against `world`.
    ///
    /// # Errors
    /// [`ResolveError::Request`] for a non-finite pose, `dt ≤ 0` or a non-finite preferred
    /// angle. Everything else is an [`Outcome`].
    pub fn step(&mut self, world: &World, command: &Command) -> Result<Solution, ResolveError> {
        let Command {
            base_from_flange,
            dt,
            preferred_alpha,
        } = *command;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ResolveError::Request(format!(
                "dt = {dt} s must be finite and > 0"
            )));
        }
        if !base_from_flange
            .to_homogeneous()
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(ResolveError::Request("pose has a non-finite entry".into()));
        }
        if preferred_alpha.is_some_and(|a| !a.is_finite()) {
            return Err(ResolveError::Request(
                "preferred_alpha must be finite".into(),
            ));
        }
        self.map_planes(world);
        // Rate and speed limits apply over this step's dt: a held step leaves the robot where
        // it was, so the motion to the next configuration still happens within one dt.
        let span = dt;
        let model = self.model;
        let mut diag = Diagnostics {
            world_version: world.version(),
            joint_margins: [Real::NAN; 7],
            ..Diagnostics::default()
        };

        // 1. Reach.
        let Ok(target) = IkTarget::new(model, &base_from_flange) else {
            return Ok(self.hold(Outcome::Unreachable, diag));
        };
        let circle = target.circle;
        let tool = (base_from_flange * model.flange_from_tool())
            .translation
            .vector;

        // 2. Planes (exact), and the fixed points.
        let plane_set = match plane_safe_arcs(
            model,
            &circle,
            tool,
            &self.planes_base,
            self.settings.safety_distance,
        ) {
            Ok(PlaneArcs::Arcs(set)) => set,
            Ok(PlaneArcs::FixedPointUnsafe(v)) => {
                diag.violations = v;
                return Ok(self.hold(Outcome::WristUnsafe, diag));
            }
            Err(e) => return Err(ResolveError::Request(e.to_string())),
        };
        diag.plane_arcs = plane_set.clone();
        // The hand link W–tool does not move with α: if it is too close to an obstacle, no α helps.
        if !world.scene().is_empty() {
            let e0 = circle.point(0.0);
            let links =
                LinkCapsules::from_points(model, &circle.shoulder, &e0, &circle.wrist, &tool);
            self.exact_pairs.clear();
            let hand = links_clearance_into(
                world.scene(),
                &links,
                &[Link::Hand],
                self.settings.safety_distance,
                &mut self.exact_pairs,
            );
            if let Some(p) = hand.min
                && p.value < self.settings.safety_distance
            {
                diag.min_clearance = Some(MinClearance {
                    value: p.value,
                    link: p.link,
                    obstacle: p.obstacle,
                });
                return Ok(self.hold(Outcome::WristUnsafe, diag));
            }
        }

        // 3. Branch, joint arcs, continuity angle.
        let rate = self.settings.alpha_rate * span;
        let (branch, joint_set, alpha_c, first) = match self.state {
            Some(s) => {
                let joints =
                    joint_limit_arcs(model, &target, s.branch, &self.settings.joint_limits)
                        .unwrap_or_else(|_| ArcSet::empty());
                let ac = circle.angle_of(&s.elbow).unwrap_or(s.alpha);
                (s.branch, joints, ac, false)
            }
            None => match self.choose_start(&target, &plane_set, preferred_alpha) {
                Some((b, joints, a)) => (b, joints, a, true),
                None => {
                    let any_joint = Branch::ALL.iter().any(|b| {
                        joint_limit_arcs(model, &target, *b, &self.settings.joint_limits)
                            .is_ok_and(|s| !s.is_empty())
                    });
                    let outcome = if any_joint && plane_set.is_empty() {
                        Outcome::NoSafeElbow
                    } else {
                        Outcome::JointLimits
                    };
                    return Ok(self.hold(outcome, diag));
                }
            },
        };
        diag.continuity_angle = Some(alpha_c);
        let safe = plane_set.intersection(&joint_set);
        diag.joint_arcs = joint_set.clone();
        diag.safe_arcs = safe.clone();
        if safe.is_empty() {
            let outcome = if joint_set.is_empty() || !plane_set.is_empty() {
                Outcome::JointLimits
            } else {
                Outcome::NoSafeElbow
            };
            return Ok(self.hold(outcome, diag));
        }

        // 4. The arc: the one holding α_c, else the nearest within the rate limit.
        let rate_bound = if first { PI } else { rate };
        let anchor = if safe.contains(alpha_c) {
            wrap_angle(alpha_c)
        } else {
            let near = safe.nearest(alpha_c).expect("the safe set is not empty");
            if angle_diff(near, alpha_c).abs() > rate_bound {
                return Ok(self.hold(Outcome::RateLimited, diag));
            }
            near
        };
        let arc = safe
            .arc_containing(anchor)
            .expect("the anchor is in the safe set");
        diag.chosen_arc = Some(arc);
        let d0 = angle_diff(anchor, alpha_c);
        let (mut lo, mut hi) = if safe.is_full() {
            (d0 - PI, d0 + PI)
        } else {
            (d0 - ccw(arc.0, anchor), d0 + ccw(anchor, arc.1))
        };
        if hi - lo > 2.0 * ARC_INSET && !safe.is_full() {
            lo += ARC_INSET;
            hi -= ARC_INSET;
        }
        let (lo, hi) = (lo.max(-rate_bound), hi.min(rate_bound));
        if lo > hi {
            return Ok(self.hold(Outcome::RateLimited, diag));
        }

        // 5. QP with bounded re-linearisation.
        let delta_pref = preferred_alpha.map_or(0.0, |p| angle_diff(p, alpha_c));
        let mut delta0 = d0.clamp(lo, hi);
        let mut delta = delta0;
        for _ in 0..self.settings.max_linearisations {
            let a0 = alpha_c + delta0;
            // How far the QP can move from the linearisation point.
            let reach = (hi - delta0)
                .max(delta0 - lo)
                .min(self.settings.trust_radius);
            self.margin_rows(&target, a0, branch, reach);
            self.clearance_rows(world, &circle, a0, &tool, reach);
            prune_dominated(&mut self.margins, reach);
            prune_dominated(&mut self.clearances, reach);
            // Joint speeds, linearised: |q_j(δ) − q_prev,j| ≤ v_j·span gives an interval of δ
            // per joint; their intersection bounds the QP (the exact check follows).
            let (mut vlo, mut vhi) = (lo, hi);
            if let Some(st) = &self.state {
                for (j, vj) in model.velocity_limits().iter().enumerate() {
                    if !vj.is_finite() {
                        continue;
                    }
                    let off = angle_diff(self.q_lin[j], st.q[j]);
                    let (g, room) = (self.dq_lin[j], vj * span);
                    if g.abs() < 1e-12 {
                        continue;
                    }
                    // off + g (δ − δ0) ∈ [−room, room]
                    let (a, b) = ((-room - off) / g + delta0, (room - off) / g + delta0);
                    vlo = vlo.max(a.min(b));
                    vhi = vhi.min(a.max(b));
                }
            }
            if vlo > vhi {
                // Even the linearised speeds cannot be met: let the exact check decide on the
                // interval (it may still find a slower angle).
                break;
            }
            let problem = ElbowProblem {
                delta_lo: vlo,
                delta_hi: vhi,
                rate: rate_bound,
                delta_0: delta0,
                trust_radius: self.settings.trust_radius,
                delta_pref,
                margins: &self.margins,
                clearances: &self.clearances,
                d_min: self.settings.safety_distance,
                margin_cap: self.settings.margin_cap,
                clearance_cap: self.settings.clearance_cap,
            };
            let sol = {
                let key = (
                    bucket(self.margins.len(), self.settings.qp.margin_rows),
                    bucket(self.clearances.len(), self.settings.qp.clearance_rows),
                );
                let i = match self.qps.iter().position(|(k, _)| *k == key) {
                    Some(i) => i,
                    None => {
                        let qs = QpSettings {
                            margin_rows: key.0,
                            clearance_rows: key.1,
                            ..self.settings.qp
                        };
                        self.qps.push((key, ElbowQp::new(qs)?));
                        self.qps.len() - 1
                    }
                };
                let r = self.qps[i].1.solve(&problem)?;
                if std::env::var_os("ER_DBG").is_some() {
                    eprintln!(
                        "KEY {} {} m{} c{} it{}",
                        key.0,
                        key.1,
                        self.margins.len(),
                        self.clearances.len(),
                        r.iterations
                    );
                }
                r
            };
            diag.linearisations += 1;
            diag.qp_certified += u32::from(sol.certified);
            diag.qp_iterations += sol.iterations;
            diag.qp_status = Some(sol.status);
            if !sol.status.has_solution() {
                if sol.status.is_infeasible() {
                    // The linearised clearances cannot all hold: the sampled search decides.
                    break;
                }
                return Ok(self.hold(Outcome::SolverFailed, diag));
            }
            delta = sol.delta.clamp(vlo, vhi);
            let moved = (delta - delta0).abs();
            delta0 = delta;
            if moved < RELINEARISE_TOL {
                break;
            }
        }

        // 6. IK and the independent check: limits, exact clearance, joint speeds. If the QP's
        // answer fails it (the linearisation was wrong), the allowed interval is searched,
        // nearest first, for an angle that passes; nothing unchecked is ever called Ok.
        let d_min = self.settings.safety_distance;
        let prev_q = self.state.map(|s| s.q);
        let v = *model.velocity_limits();
        let check =
            |this: &mut Self, a: Real| -> Result<(JointVector, Option<MinClearance>), Outcome> {
                let sol = target.solve_branch(model, a, branch);
                if !model.within_limits(&sol.q) {
                    return Err(Outcome::JointLimits);
                }
                if let Some(pq) = prev_q
                    && (0..7).any(|j| angle_diff(sol.q[j], pq[j]).abs() > v[j] * span)
                {
                    return Err(Outcome::VelocityLimited);
                }
                let c = this.exact_min_clearance(world, &circle, a, &tool);
                if c.is_some_and(|c| c.value < d_min) {
                    return Err(Outcome::NoSafeElbow);
                }
                Ok((sol.q, c))
            };
        let mut alpha = wrap_angle(alpha_c + delta);
        let checked = match check(self, alpha) {
            Ok(x) => x,
            Err(first) => {
                diag.used_fallback = true;
                let n = self.settings.fallback_samples;
                let mut cands: SmallVec<[Real; 512]> = (0..n)
                    .map(|k| lo + (hi - lo) * k as Real / (n - 1) as Real)
                    .collect();
                // The current elbow first (holding still is often the answer), then nearest
                // to the QP's choice.
                cands.push(d0.clamp(lo, hi));
                cands.sort_by(|a, b| (a - delta).abs().total_cmp(&(b - delta).abs()));
                let mut found = None;
                for d in cands {
                    let a = wrap_angle(alpha_c + d);
                    if let Ok(x) = check(self, a) {
                        found = Some((a, x));
                        break;
                    }
                }
                match found {
                    Some((a, x)) => {
                        alpha = a;
                        x
                    }
                    None => {
                        diag.min_clearance = self.exact_min_clearance(world, &circle, alpha, &tool);
                        return Ok(self.hold(first, diag));
                    }
                }
            }
        };
        let (q, min_c) = checked;
        diag.min_clearance = min_c;
        let q_user = model.joint_map().from_dh(&q);
        for j in 0..7 {
            diag.joint_margins[j] = joint_margin(model.lower()[j], model.upper()[j], q_user[j]);
        }
        let sol_q = q;
        let elbow = circle.point(alpha);
        self.state = Some(SessionState {
            branch,
            alpha,
            q: sol_q,
            elbow,
            world_version: world.version(),
        });
        Ok(Solution {
            outcome: Outcome::Ok,
            q: Some(sol_q),
            alpha: Some(alpha),
            branch: Some(branch),
            diagnostics: diag,
        })
    }
}
