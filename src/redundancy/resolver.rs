//! The online resolver: one pose after another, with state.
//!
//! Per step: the pose's elbow circle → the plane arcs (exact) ∩ the joint-limit arcs of the
//! session's branch (exact) → the arc holding the continuity angle `α_c` (the previous elbow
//! point projected onto the new circle, so a change of reference frame causes no jump) → the
//! Clarabel QP over `δ = α − α_c` with linearised joint margins and clearances, re-linearised a
//! bounded number of times → closed-form IK at `α*` → an independent check (joint limits, planes,
//! exact clearance, joint speeds). Only a configuration that passes the check is labelled
//! [`Outcome::Ok`]; otherwise the outcome says why and carries the last safe configuration.

use smallvec::SmallVec;

use nalgebra::{Translation3, UnitQuaternion};

use crate::kinematics::{Branch, ElbowCircle, IkTarget, forward_kinematics};
use crate::math::{JointVector, PI, Pose, Real, Vec3, angle_diff, wrap_angle};
use crate::qp::{ElbowProblem, ElbowQp, LinearRow, QpError, QpSettings, QpStatus, SolverSettings};
use crate::redundancy::descent::joint_step;
use crate::redundancy::joint_limits::{
    JointBoundArcs, JointBounds, JointLimitSettings, joint_bound_arcs, joint_limit_arcs,
};
use crate::redundancy::planes::FixedPoint;
use crate::redundancy::{ArcSet, Plane, PlaneArcs, Violation, plane_safe_arcs};
use crate::robot::ArmModel;
use crate::world::{
    Link, LinkCapsules, NearestHints, PairClearance, PairSlope, World,
    hinted_clearance_and_slope_into, hinted_clearance_into, min_clearance, plane_in_base,
};

/// The elbow-angle step (radians) of the race that picks which way the elbow leaves planes
/// closing on it ([`Resolver::swing_direction`]): 315 steps a turn each way.
const SWING_STEP: Real = 0.02;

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

/// Probes a tracking step may spend bracketing the feasible fraction of the geodesic before
/// [`ResolverSettings::tracking_iterations`] bisections refine it.
const MAX_BRACKET_PROBES: u32 = 24;

/// A tracking advance below this (metres, with rotations weighted by [`TRACK_LENGTH`]) counts
/// as no motion: the step holds.
const MIN_ADVANCE: Real = 1e-7;

/// Metres per radian in the tracking distance, position error + `TRACK_LENGTH` × orientation
/// error: the measure by which tracking candidates are compared (the one ending nearer the
/// target is commanded) and from which a tracking step's first probe is guessed.
pub const TRACK_LENGTH: Real = 0.1;

/// The least elbow motion (radians) that counts as a move when no fraction of the geodesic is
/// feasible and the elbow alone moves.
const ELBOW_ONLY_MIN: Real = 1e-9;

/// Elbow angles sampled over the target's safe set when choosing the end of a joint-space
/// tracking line ([`TrackingPath::JointLine`]).
const LINE_GOAL_SAMPLES: usize = 64;

/// Fractions of the speed-limited joint-line step tried, largest first, until one is safe and
/// grows neither error.
const LINE_FRACTIONS: [Real; 4] = [1.0, 0.5, 0.25, 0.125];

/// A geodesic tracking advance below this (metres, rotations weighted by [`TRACK_LENGTH`])
/// lets the joint line compete: whichever shrinks the distance more is commanded.
const CREEP: Real = 1e-4;

/// The smallest elbow-circle radius a tracking step moves to, as a fraction of the shorter arm
/// link (dimensionless; a target itself less bent lowers it to its own radius). Tracking toward
/// a target out of reach would otherwise stretch the arm
/// to the edge of reach, where the elbow lies on the shoulder–wrist axis, its angle (and so the
/// continuity of the next step) is undefined, and bending again needs joint rates no limit
/// allows; staying this bent costs about `TRACK_MIN_RADIUS² · L / 2` of reach (≈ 1 mm on the
/// iiwa 14).
const TRACK_MIN_RADIUS: Real = 0.05;

/// Most exact clearances per arc set when a refusal is classified (the search for a
/// configuration itself uses [`ResolverSettings::fallback_samples`]).
pub const CLASSIFY_SAMPLES: usize = 64;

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
    /// Samples of the feasible set searched (exact clearance at each) when the QP's answer
    /// fails the exact check, and per set when a failure is classified. Default 256.
    pub fallback_samples: usize,
    /// Bisection trials along the pose geodesic when the target cannot be reached exactly in
    /// this step (each an exact feasible-set computation and IK); the fraction found is within
    /// `2^−n` of the largest feasible one the bisection brackets. Default 10.
    pub tracking_iterations: u32,
    /// Exact clearance evaluations per tracking trial when the first candidate angle is too
    /// close to an obstacle. Default 8.
    pub tracking_samples: usize,
    /// Weight of the joint-speed margins in the QP's margin epigraph (dimensionless): each
    /// joint contributes `w·(1 − |Δq_j| / (v_j·dt_h))`, with `dt_h = dt · (1 + lookahead)`, to
    /// the same capped minimum as the normalised position margins, so the QP prefers an elbow
    /// angle that keeps every joint well inside its speed limit rather than one that drives a
    /// single joint to it. 0 turns the term off. Default 1.
    pub speed_margin_weight: Real,
    /// Look-ahead of the speed margins, in steps (dimensionless, ≥ 0): the joint step of this
    /// command is compared with `v·dt·(1 + lookahead)` after adding `lookahead` times the
    /// previous step's joint motion, i.e. the joints' recent velocity extrapolated over
    /// `lookahead` more periods, so a joint that is about to run into its limit is unloaded
    /// early. Default 4.
    pub speed_lookahead: Real,
    /// Distance from the shoulder's and the wrist's singular sets (q2 = 0, q6 = 0 in DH
    /// radians) that counts as mid-range in the margin epigraph, radians: `|q_j| / scale` joins
    /// the normalised position margins (same cap), so the QP keeps the elbow angle whose q2 and
    /// q6 stay away from 0, where following a turning flange needs joint rates no limit allows
    /// (q1 and q3, or q5 and q7, turning against each other). Left out while the world's
    /// planes move, so that nothing slows the swing-ahead ([`ResolverSettings::swing_horizon`]).
    /// 0 turns the term off. Default 2.
    pub singular_margin_scale: Real,
    /// Weight of rotations in the first-order tracking candidate, metres per radian (≥ 0; 0
    /// turns the candidate off): while the target moves and is within reach, a tracking step
    /// also tries the damped least-squares joint step on the flange Jacobian that shrinks
    /// `‖Δp‖² + (w·‖Δθ‖)²` most inside the joints' speed box, made exact on the session's
    /// branch and checked like every other candidate ([`TrackingPath::FirstOrder`]), and
    /// commands it when it ends nearer the target than the geodesic by the tracking distance
    /// (position plus [`TRACK_LENGTH`] × rotation). Where one joint at its speed limit holds
    /// the geodesic back (it shrinks both errors alike), this step trades some orientation for
    /// position. Against a target that stands still or is out of reach it is not tried, so
    /// there neither error ever grows. Default 0.3 m/rad (measured best of 0.1–0.5 by the
    /// recovery bench).
    pub descent_rotation_weight: Real,
    /// Swing-ahead horizon, seconds (≥ 0; 0 turns it off): when the world's planes move
    /// between two commands, each is extrapolated at its last velocity (normal and offset
    /// alike, measured over the last dt) this far ahead, and the elbow is kept inside the
    /// elbow angles clear of those predicted planes, or moved toward them as fast as the
    /// feasible set allows (the way out decided once by a race of the elbow against the
    /// predicted planes at the joints' speeds), so it swings out of the way of a plane closing
    /// on it before the plane arrives. Only the choice inside the exact feasible set changes: every
    /// guarantee stays. Where the predicted planes leave no angle, half and then a quarter of
    /// the horizon are tried. Default 0.3 s.
    pub swing_horizon: Real,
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
            // or refinement cut Clarabel's work roughly in half (measured with the QP bench).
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
            tracking_iterations: 10,
            tracking_samples: 8,
            speed_margin_weight: 1.0,
            speed_lookahead: 4.0,
            singular_margin_scale: 2.0,
            descent_rotation_weight: 0.3,
            swing_horizon: 0.3,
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
            (2..=500).contains(&self.fallback_samples),
            "must be in [2, 500]",
        )?;
        check(
            "tracking_iterations",
            self.tracking_iterations as Real,
            self.tracking_iterations <= 60,
            "must be ≤ 60",
        )?;
        check(
            "tracking_samples",
            self.tracking_samples as Real,
            (1..=500).contains(&self.tracking_samples),
            "must be in [1, 500]",
        )?;
        check(
            "speed_margin_weight",
            self.speed_margin_weight,
            self.speed_margin_weight >= 0.0,
            "must be ≥ 0",
        )?;
        check(
            "speed_lookahead",
            self.speed_lookahead,
            self.speed_lookahead >= 0.0,
            "must be ≥ 0",
        )?;
        check(
            "singular_margin_scale",
            self.singular_margin_scale,
            self.singular_margin_scale >= 0.0,
            "must be ≥ 0",
        )?;
        check(
            "descent_rotation_weight",
            self.descent_rotation_weight,
            self.descent_rotation_weight >= 0.0,
            "must be ≥ 0 m/rad",
        )?;
        check(
            "swing_horizon",
            self.swing_horizon,
            self.swing_horizon >= 0.0,
            "must be ≥ 0 s",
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

/// What a step concluded. [`Outcome::Ok`] and [`Outcome::Tracking`] command a new
/// configuration; every other outcome holds the last safe configuration (or none before the
/// first success), and names the target's problem.
///
/// The refusals are classified exactly, in this order, on the session's branch: the wrist out
/// of reach ([`Outcome::Unreachable`]); a fixed point too close to a plane or obstacle
/// ([`Outcome::WristUnsafe`]); no elbow angle inside the joint position limits and the planes
/// ([`Outcome::JointLimits`], or [`Outcome::NoSafeElbow`] when the planes alone leave none);
/// then, with obstacles searched by exact clearance at sampled angles
/// ([`ResolverSettings::fallback_samples`]): safe angles inside the α-rate window but each
/// needing a joint beyond its speed limit ([`Outcome::VelocityLimited`]), safe angles only
/// outside the window ([`Outcome::RateLimited`]), or none at all ([`Outcome::NoSafeElbow`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// A safe configuration within every limit, exactly at the target.
    Ok,
    /// The target cannot be reached within this step's limits: the configuration commanded is
    /// exact, safe and within every limit at a pose part of the way along the geodesic from the
    /// current flange pose to the target ([`Solution::reached`]; the current pose itself, with
    /// only the elbow moved, when no fraction of the way is feasible); the errors left and the
    /// binding constraint are in the solution. Against a target that stands still, neither
    /// error ever grows.
    Tracking,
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
            Outcome::Tracking => "tracking",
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
    /// When the target was not reached: the smallest fraction of the pose geodesic that was
    /// tried and found infeasible (where [`Solution::binding`] was seen).
    pub binding_fraction: Option<Real>,
    /// How a [`Outcome::Tracking`] step moved (`None` for every other outcome).
    pub tracking_path: Option<TrackingPath>,
    /// Fractions of the pose geodesic a step tried when its target was not reached (each an
    /// exact feasible-set computation and IK, see [`ResolverSettings::tracking_iterations`]);
    /// 0 when the target was reached or the session could not track.
    pub tracking_probes: u32,
}

impl Diagnostics {
    /// A step's diagnostics before any configuration is evaluated: the world version it saw,
    /// the joint margins NaN (no configuration yet), the rest empty.
    fn seen(world_version: u64) -> Diagnostics {
        Diagnostics {
            world_version,
            joint_margins: [Real::NAN; 7],
            ..Diagnostics::default()
        }
    }
}

/// How a tracking step moved toward its target. Each kind commands an exact IK solution of the
/// pose it reports, safe and within every limit over the step's dt, and none increases the
/// position or the orientation error to the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrackingPath {
    /// A fraction of the pose geodesic from the current flange pose to the target (position on
    /// the segment, rotation by slerp): both errors shrink by the same factor.
    Geodesic,
    /// The elbow alone turned at the current flange pose: neither error changes.
    ElbowOnly,
    /// The joints moved along the straight line in joint space toward an exact, safe IK
    /// solution of the target (the one the joints reach soonest at full speed), as far as the
    /// speed limits allow: taken where the geodesic cannot move (near a singular
    /// configuration, or with the elbow on the wrong side of a joint limit), and only when
    /// neither error grows.
    JointLine,
    /// The first-order (damped least-squares) joint step made exact on the branch, while the
    /// target moves ([`ResolverSettings::descent_rotation_weight`]): the tracking distance
    /// shrinks more than along the geodesic, though one of the two errors may grow.
    FirstOrder,
}

/// What stopped a step from reaching its target exactly: the constraint that was binding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binding {
    /// The wrist is out of the arm's reach.
    Reach,
    /// A point that does not move with α is too close to a plane (index in the world's planes).
    FixedPoint {
        /// The point.
        point: FixedPoint,
        /// The plane.
        plane: usize,
    },
    /// The planes leave no elbow angle.
    Planes,
    /// A joint's position limits (0-based joint index; `None` when it is not one joint alone,
    /// e.g. on every branch of a session's first pose).
    JointPosition {
        /// The joint, 0-based.
        joint: Option<usize>,
    },
    /// The α-rate window holds no safe elbow angle.
    AlphaRate,
    /// A joint's speed limit over this dt (0-based), `None` when the joints only bind together.
    JointSpeed {
        /// The joint, 0-based.
        joint: Option<usize>,
    },
    /// A link too close to an obstacle (index in the world's scene) at every angle left.
    Clearance {
        /// The link.
        link: Link,
        /// The obstacle.
        obstacle: usize,
    },
    /// The QP solver failed numerically.
    Solver,
}

impl std::fmt::Display for Binding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Binding::Reach => write!(f, "the wrist is out of reach"),
            Binding::FixedPoint { point, plane } => {
                let p = match point {
                    FixedPoint::Shoulder => "shoulder",
                    FixedPoint::Wrist => "wrist",
                    FixedPoint::Tool => "tool",
                };
                write!(f, "the {p} is too close to plane {plane}")
            }
            Binding::Planes => write!(f, "no safe elbow angle on this branch for this pose"),
            Binding::JointPosition { joint: Some(j) } => {
                write!(f, "joint {} position limit", j + 1)
            }
            Binding::JointPosition { joint: None } => write!(f, "joint position limits"),
            Binding::AlphaRate => write!(f, "elbow-angle rate limit"),
            Binding::JointSpeed { joint: Some(j) } => write!(f, "joint {} speed limit", j + 1),
            Binding::JointSpeed { joint: None } => write!(f, "joint speed limits"),
            Binding::Clearance { link, obstacle } => {
                let l = match link {
                    Link::UpperArm => "upper_arm",
                    Link::Forearm => "forearm",
                    Link::Hand => "hand",
                };
                write!(f, "{l} too close to obstacle {obstacle}")
            }
            Binding::Solver => write!(f, "the QP solver failed"),
        }
    }
}

/// One step's answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Why.
    pub outcome: Outcome,
    /// The configuration to command, DH angles: the new one when `Ok` or `Tracking`, else the
    /// last safe one.
    pub q: Option<JointVector>,
    /// The elbow angle of `q`, radians.
    pub alpha: Option<Real>,
    /// The branch of `q`.
    pub branch: Option<Branch>,
    /// The flange pose `q` reaches, base frame: the target when `Ok`, the pose part of the way
    /// along the geodesic when `Tracking`, the held configuration's own pose otherwise (FK of
    /// `q` equals it to rounding). `None` without `q`.
    pub reached: Option<Pose>,
    /// Distance from `reached` to the target's position, metres (NaN without `q`).
    pub position_error: Real,
    /// Angle of the rotation from `reached` to the target's orientation, radians (NaN without
    /// `q`).
    pub orientation_error: Real,
    /// What kept the step from the target (`None` when `Ok`): for `Tracking` the constraint
    /// met just beyond the fraction commanded, for a hold the one met at the smallest
    /// fraction tried.
    pub binding: Option<Binding>,
    /// Whether this step chose the session's start itself (branch and elbow angle, from no
    /// state): a session for a real robot should be seeded with its current joints instead.
    pub chose_start: bool,
    /// What the step saw.
    pub diagnostics: Diagnostics,
}

/// A configuration that passed the independent check at one pose.
#[derive(Debug, Clone, Copy)]
struct Found {
    q: JointVector,
    alpha: Real,
    branch: Branch,
    elbow: Vec3,
    min_clearance: Option<MinClearance>,
}

/// How [`Resolver::evaluate`] works on one pose.
#[derive(Debug, Clone, Copy)]
struct Mode {
    /// Choose the angle with the QP.
    qp: bool,
    /// Classify a failure exactly (sampling the obstacles over the safe set and the window).
    exact: bool,
    /// Refuse a pose whose elbow circle is smaller than [`TRACK_MIN_RADIUS`] (tracking trials).
    keep_bent: bool,
    /// Fill the diagnostics of a commanded step (the position-limit and safe arcs).
    report: bool,
}

/// The final choice at a pose, failures named cheaply.
const SOLVE: Mode = Mode {
    qp: true,
    exact: false,
    keep_bent: false,
    report: true,
};
/// A tracking trial.
const PROBE: Mode = Mode {
    qp: false,
    exact: false,
    keep_bent: true,
    report: false,
};
/// Whether where the arm is can be moved from.
const START: Mode = Mode {
    qp: false,
    exact: false,
    keep_bent: false,
    report: false,
};
/// The diagnostics of a step whose configuration was chosen elsewhere (the first-order step).
const REPORT: Mode = Mode {
    qp: false,
    exact: false,
    keep_bent: false,
    report: true,
};
/// A refusal's exact outcome.
const EXACT: Mode = Mode {
    qp: true,
    exact: true,
    keep_bent: false,
    report: true,
};

/// Why a pose has no configuration this step.
#[derive(Debug, Clone, Copy)]
struct Failure {
    outcome: Outcome,
    binding: Binding,
}

/// What the angle choice at one pose needs.
struct PoseContext {
    target: IkTarget,
    circle: ElbowCircle,
    tool: Vec3,
    branch: Branch,
    alpha_c: Real,
    /// The configuration the step starts from (speeds are measured from it), if any.
    from: Option<JointVector>,
    dt: Real,
}

/// A tracking step off the geodesic, before its full evaluation ([`Resolver::off_geodesic`]).
struct OffGeodesic {
    /// The exact, checked configuration the step found.
    found: Found,
    /// The flange pose it reaches (base frame).
    pose: Pose,
    /// The continuity angle at that pose, radians.
    alpha_c: Real,
    path: TrackingPath,
    /// What stopped the geodesic, and the fraction of it refused.
    binding: Binding,
    binding_fraction: Real,
    probes: u32,
}

/// A session's continuity state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionState {
    /// The branch kept across steps (turned only where q2 or q6 crosses its singular set).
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
    /// The previous command's planes (base frame), to measure how they move.
    planes_prev: Vec<Plane>,
    /// Per plane, the change of (normal, offset) since the previous command scaled to the
    /// swing-ahead horizon; empty when the planes stand still (or changed in number).
    plane_drift: Vec<(Vec3, Real)>,
    /// Scratch for the predicted planes.
    planes_ahead: Vec<Plane>,
    pairs: Vec<PairSlope>,
    exact_pairs: Vec<PairClearance>,
    /// The nearest mesh triangle or cloud point of each link at its last query (any query:
    /// rows, checks, the hand), where the next search starts.
    hints: NearestHints,
    margins: Vec<LinearRow>,
    clearances: Vec<LinearRow>,
    /// DH joints at the last linearisation point and their derivative in α (rad/rad).
    q_lin: JointVector,
    dq_lin: JointVector,
    /// The previous command's target, for the look-ahead of the speed margins.
    last_target: Option<Pose>,
    /// The current target extrapolated [`ResolverSettings::speed_lookahead`] steps ahead.
    ahead: Option<IkTarget>,
    /// The distance (metres, rotations weighted by [`TRACK_LENGTH`]) the last tracking step
    /// advanced along its geodesic: the first guess of the next.
    advance: Option<Real>,
    /// Steps resolved so far, to tell whether two tracking steps came one after the other.
    steps: u64,
    /// The last two geodesic tracking steps, oldest first: the step's index and the midpoint
    /// of its final bracket as a distance along the geodesic (metres, rotations weighted by
    /// [`TRACK_LENGTH`]), from which [`Resolver::step`] predicts where the next bracket lies.
    brackets: [Option<(u64, Real)>; 2],
    /// The end of the joint-space tracking line: for which target and world version, and the
    /// configuration (DH angles), `None` inside when the target had no safe one.
    line_goal: Option<(Pose, u64, Branch, Option<JointVector>)>,
    /// The smallest elbow-circle radius a tracking trial accepts this step, metres: the
    /// [`TRACK_MIN_RADIUS`] floor, or the target's own radius when that is smaller.
    bent_floor: Real,
    /// The way the elbow leaves planes closing on it (+1 increasing α, −1 decreasing), chosen
    /// once while the planes keep moving ([`Resolver::swing_direction`]); `Some(None)` when
    /// the race was a tie.
    swing_dir: Option<Option<Real>>,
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
    /// The robot's measured configuration (DH angles), when known: the step then measures
    /// continuity, the α rate and the joint speeds from it instead of from the last commanded
    /// configuration (a real robot lags its commands), and goes on from its branch.
    pub measured: Option<JointVector>,
}

impl Command {
    /// A command to `base_from_flange` after `dt` seconds, with no preferred angle and no
    /// measured joints.
    pub fn new(base_from_flange: Pose, dt: Real) -> Command {
        Command {
            base_from_flange,
            dt,
            preferred_alpha: None,
            measured: None,
        }
    }
}

/// The exact smallest link–obstacle clearance with the elbow at `alpha` on `circle` (every
/// pair, no influence cut-off), `None` without obstacles; `hints` are the caller's nearest
/// primitives, kept across calls (they change the work, never the answer). The independent
/// check of both the online resolver and the path planner.
pub(crate) fn min_link_clearance(
    model: &ArmModel,
    world: &World,
    circle: &ElbowCircle,
    alpha: Real,
    tool: &Vec3,
    hints: &mut NearestHints,
) -> Option<MinClearance> {
    if world.scene().is_empty() {
        return None;
    }
    let e = circle.point(alpha);
    let links = LinkCapsules::from_points(model, &circle.shoulder, &e, &circle.wrist, tool);
    min_clearance(world.scene(), &links, hints).map(|p| MinClearance {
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
            planes_prev: Vec::new(),
            plane_drift: Vec::new(),
            planes_ahead: Vec::new(),
            pairs: Vec::with_capacity(64),
            exact_pairs: Vec::with_capacity(64),
            hints: NearestHints::default(),
            margins: Vec::with_capacity(64),
            clearances: Vec::with_capacity(settings.qp.clearance_rows),
            q_lin: JointVector::zeros(),
            dq_lin: JointVector::zeros(),
            last_target: None,
            ahead: None,
            advance: None,
            steps: 0,
            brackets: [None; 2],
            line_goal: None,
            bent_floor: 0.0,
            swing_dir: None,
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
        self.last_target = None;
        self.swing_dir = None;
        self.brackets = [None; 2];
    }

    /// Where the feasible fraction of this step's geodesic (of length `dist`, metres with
    /// rotations weighted by [`TRACK_LENGTH`]) is expected to end, when the previous step
    /// tracked along its geodesic too: its final bracket's midpoint, moved on by the change
    /// from the step before when that one tracked as well (tracking steps come in runs whose
    /// advance changes smoothly, see [`Resolver::step`]). `None` without such a history, or
    /// when the prediction is not a fraction well inside `(0, 1)`.
    fn predicted_fraction(&self, dist: Real) -> Option<Real> {
        let now = self.steps;
        let advance = match self.brackets {
            [Some((k0, a0)), Some((k1, a1))] if k1 + 1 == now && k0 + 2 == now => 2.0 * a1 - a0,
            [_, Some((k1, a1))] if k1 + 1 == now => a1,
            _ => return None,
        };
        let s = advance / dist;
        (s.is_finite() && s > 0.0 && s < 0.5).then_some(s)
    }

    /// The world's planes in the base frame, recomputed every step into a reused buffer (a
    /// cache keyed on the version alone confused two worlds built with the same version).
    fn map_planes(&mut self, world: &World, dt: Real) {
        std::mem::swap(&mut self.planes_base, &mut self.planes_prev);
        self.planes_base.clear();
        let wb = self.model.world_from_base();
        self.planes_base
            .extend(world.planes().iter().map(|p| plane_in_base(p, wb)));
        // How the planes move, scaled to the horizon (a plane that jumps by more than it could
        // plausibly travel, e.g. a world replaced, is still extrapolated: the prediction only
        // steers the choice inside the exact feasible set).
        self.plane_drift.clear();
        let k = self.settings.swing_horizon / dt;
        if k > 0.0 && self.planes_prev.len() == self.planes_base.len() && self.state.is_some() {
            let moved = self
                .planes_base
                .iter()
                .zip(&self.planes_prev)
                .any(|(a, b)| a != b);
            if moved {
                self.plane_drift.extend(
                    self.planes_base
                        .iter()
                        .zip(&self.planes_prev)
                        .map(|(a, b)| {
                            ((a.normal() - b.normal()) * k, (a.offset() - b.offset()) * k)
                        }),
                );
            }
        }
        if self.plane_drift.is_empty() {
            self.swing_dir = None;
        }
    }

    /// The elbow angles at the pose of `ctx` clear of the planes predicted `fraction` of the
    /// swing-ahead horizon ahead and inside `joints`; `None` when the planes stand still.
    fn predicted_safe(
        &mut self,
        ctx: &PoseContext,
        joints: &ArcSet,
        fraction: Real,
    ) -> Option<ArcSet> {
        if self.plane_drift.is_empty() {
            return None;
        }
        Some(
            self.predicted_plane_arcs(ctx, fraction)
                .intersection(joints),
        )
    }

    /// The elbow angles at the pose of `ctx` clear of the planes extrapolated `fraction` of
    /// the swing-ahead horizon ahead (empty when they leave none).
    fn predicted_plane_arcs(&mut self, ctx: &PoseContext, fraction: Real) -> ArcSet {
        self.planes_ahead.clear();
        for (p, (dn, dd)) in self.planes_base.iter().zip(&self.plane_drift) {
            // A predicted normal that degenerates (a plane turning over) is left out.
            if let Ok(q) = Plane::new(p.normal() + dn * fraction, p.offset() + dd * fraction) {
                self.planes_ahead.push(q);
            }
        }
        match plane_safe_arcs(
            self.model,
            &ctx.circle,
            ctx.tool,
            &self.planes_ahead,
            self.settings.safety_distance,
        ) {
            Ok(PlaneArcs::Arcs(set)) => set,
            _ => ArcSet::empty(),
        }
    }

    /// Where the swing-ahead wants the elbow (see [`ResolverSettings::swing_horizon`]): the
    /// angles clear of the predicted planes over the longest of the horizon, half of it and a
    /// quarter of it that leaves any; `None` when the planes stand still or no prediction
    /// leaves an angle.
    fn swing_goal(&mut self, ctx: &PoseContext, joints: &ArcSet) -> Option<ArcSet> {
        for fraction in [1.0, 0.5, 0.25] {
            let set = self.predicted_safe(ctx, joints, fraction)?;
            if set.is_empty() {
                continue;
            }
            return Some(set);
        }
        None
    }

    /// Which way the elbow leaves planes closing on it: from α_c, each way in steps of
    /// [`SWING_STEP`] at the fastest the α rate and every joint's speed allow, against the
    /// planes extrapolated at their current velocity to the time of each step; the way whose
    /// elbow the predicted planes overtake later (+1 increasing α, −1 decreasing). `None`
    /// when neither is overtaken within a turn or both at once (the nearest goal decides).
    /// Chosen once while the planes keep moving, so the elbow does not turn back halfway.
    fn swing_direction(&mut self, ctx: &PoseContext) -> Option<Real> {
        if let Some(d) = self.swing_dir {
            return d;
        }
        let model = self.model;
        let v = model.velocity_limits();
        let rate = self.settings.alpha_rate;
        let horizon = self.settings.swing_horizon;
        let start = ctx
            .from
            .unwrap_or_else(|| ctx.target.solve_branch(model, ctx.alpha_c, ctx.branch).q);
        let steps = (2.0 * PI / SWING_STEP).ceil() as usize;
        let mut overtaken = [None; 2];
        for (slot, dir) in overtaken.iter_mut().zip([1.0, -1.0]) {
            let (mut q, mut t) = (start, 0.0);
            for k in 1..=steps {
                let a = wrap_angle(ctx.alpha_c + dir * SWING_STEP * k as Real);
                let next = ctx.target.solve_branch(model, a, ctx.branch).q;
                if !model.within_limits(&next) {
                    *slot = Some(t);
                    break;
                }
                t += (0..7)
                    .map(|j| angle_diff(next[j], q[j]).abs() / v[j])
                    .fold(SWING_STEP / rate, Real::max);
                if !self.predicted_plane_arcs(ctx, t / horizon).contains(a) {
                    *slot = Some(t);
                    break;
                }
                q = next;
            }
        }
        let d = match overtaken {
            [Some(up), Some(down)] if up > down => Some(1.0),
            [Some(up), Some(down)] if down > up => Some(-1.0),
            [None, Some(_)] => Some(1.0),
            [Some(_), None] => Some(-1.0),
            _ => None,
        };
        self.swing_dir = Some(d);
        d
    }

    fn hold(
        &self,
        failure: Failure,
        target: &Pose,
        chose_start: bool,
        mut diagnostics: Diagnostics,
    ) -> Solution {
        let q = self.state.map(|s| s.q);
        let reached = q.map(|q| forward_kinematics(self.model, &q));
        if let Some(q) = &q {
            self.fill_margins(q, &mut diagnostics);
        }
        let (position_error, orientation_error) = reached
            .as_ref()
            .map_or((Real::NAN, Real::NAN), |r| pose_error(r, target));
        Solution {
            outcome: failure.outcome,
            q,
            alpha: self.state.map(|s| s.alpha),
            branch: self.state.map(|s| s.branch),
            reached,
            position_error,
            orientation_error,
            binding: Some(failure.binding),
            chose_start: chose_start && q.is_some(),
            diagnostics,
        }
    }

    /// The normalised joint margins of `q` (DH angles) into the diagnostics.
    fn fill_margins(&self, q: &JointVector, diag: &mut Diagnostics) {
        let m = self.model;
        let q_user = m.joint_map().from_dh(q);
        for j in 0..7 {
            diag.joint_margins[j] = joint_margin(m.lower()[j], m.upper()[j], q_user[j]);
        }
    }

    /// The joint-speed margin rows (see [`ResolverSettings::speed_margin_weight`]) at the
    /// linearisation point `alpha`, for a step that moves from a configuration: this step's
    /// joint motion against `v·dt`, and, when the previous target is known, the motion to the
    /// target extrapolated [`ResolverSettings::speed_lookahead`] steps ahead against
    /// `v·dt·(1 + lookahead)`, both at the same elbow angle.
    fn speed_rows(&mut self, ctx: &PoseContext, alpha: Real, reach: Real) {
        let w = self.settings.speed_margin_weight;
        let Some(from) = ctx.from else {
            return;
        };
        if w <= 0.0 {
            return;
        }
        let m = self.model;
        let v = m.velocity_limits();
        let h = self.settings.speed_lookahead;
        let ahead = self.ahead.map(|t| {
            let (q0, q1, q2) = (
                t.solve_branch(m, alpha, ctx.branch).q,
                t.solve_branch(m, alpha + FD_STEP, ctx.branch).q,
                t.solve_branch(m, alpha - FD_STEP, ctx.branch).q,
            );
            (
                q0,
                JointVector::from_fn(|j, _| angle_diff(q1[j], q2[j]) / (2.0 * FD_STEP)),
            )
        });
        let cap = self.settings.margin_cap;
        let push = |rows: &mut Vec<LinearRow>, off: Real, g: Real, room: Real| {
            for row in [
                LinearRow {
                    value: w * (room - off) / room,
                    slope: -w * g / room,
                },
                LinearRow {
                    value: w * (room + off) / room,
                    slope: w * g / room,
                },
            ] {
                if row.value - row.slope.abs() * reach <= cap {
                    rows.push(row);
                }
            }
        };
        for j in 0..7 {
            let room = v[j] * ctx.dt;
            if !(room.is_finite() && room > 0.0) {
                continue;
            }
            let off = angle_diff(self.q_lin[j], from[j]);
            push(&mut self.margins, off, self.dq_lin[j], room);
            if let Some((qa, ga)) = &ahead {
                let off = angle_diff(qa[j], from[j]);
                push(&mut self.margins, off, ga[j], room * (1.0 + h));
            }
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
        // The shoulder's and the wrist's singular sets (q2 = 0, q6 = 0 in DH) bound a session
        // like limits: near them a tracking flange needs joint rates no limit allows (q1 and
        // q3, or q5 and q7, turning against each other). q4 is left out: it follows the pose
        // alone, and a row no α can move would flatten the epigraph.
        // While planes move, the swing-ahead's way out is the one the race decided, run at
        // full rate: nothing else may pull the elbow elsewhere.
        let scale = self.settings.singular_margin_scale;
        if scale > 0.0 && self.plane_drift.is_empty() {
            for j in [1, 5] {
                let row = LinearRow {
                    value: q0[j].abs() / scale,
                    slope: q0[j].signum() * self.dq_lin[j] / scale,
                };
                if row.value - row.slope.abs() * reach <= self.settings.margin_cap {
                    self.margins.push(row);
                }
            }
        }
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
        // The hand does not move with α; it is checked once per pose instead.
        hinted_clearance_and_slope_into(
            world.scene(),
            self.model,
            circle,
            alpha,
            tool,
            &[Link::UpperArm, Link::Forearm],
            self.settings.influence_distance,
            &mut self.hints,
            &mut self.pairs,
        );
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
        min_link_clearance(self.model, world, circle, alpha, tool, &mut self.hints)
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

    /// The exact feasible set of one pose and a configuration in it, or why there is none
    /// (see [`Resolver::step`]). `samples` bounds the exact-clearance search when obstacles
    /// reject the first candidate; `mode.qp` chooses the angle with the QP (else the feasible
    /// angle nearest the continuity angle is tried first); `mode.exact` classifies a failure
    /// exactly (else only what binds is named, cheaply). Fills `diag` with what it saw.
    #[allow(clippy::too_many_arguments)]
    fn evaluate(
        &mut self,
        world: &World,
        pose: &Pose,
        dt: Real,
        preferred_alpha: Option<Real>,
        mode: Mode,
        samples: usize,
        diag: &mut Diagnostics,
    ) -> Result<Result<Found, Failure>, ResolveError> {
        let model = self.model;
        let fail = |outcome, binding| Ok(Err(Failure { outcome, binding }));

        // 1. Reach.
        let Ok(target) = IkTarget::new(model, pose) else {
            return fail(Outcome::Unreachable, Binding::Reach);
        };
        let circle = target.circle;
        if mode.keep_bent && circle.radius < self.bent_floor {
            return fail(Outcome::Unreachable, Binding::Reach);
        }
        let tool = (pose * model.flange_from_tool()).translation.vector;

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
                let first = v[0];
                diag.violations = v;
                return fail(
                    Outcome::WristUnsafe,
                    Binding::FixedPoint {
                        point: first.point,
                        plane: first.plane,
                    },
                );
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
            let hand = hinted_clearance_into(
                world.scene(),
                &links,
                &[Link::Hand],
                self.settings.safety_distance,
                &mut self.hints,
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
                return fail(
                    Outcome::WristUnsafe,
                    Binding::Clearance {
                        link: p.link,
                        obstacle: p.obstacle,
                    },
                );
            }
        }

        // 3. Branch and continuity angle; the joint-limit arcs (a session's first step gets
        // them from the start choice).
        let rate = self.settings.alpha_rate * dt;
        let (branch, start_joints, alpha_c, from) = match self.state {
            Some(s) => {
                let ac = circle.angle_of(&s.elbow).unwrap_or(s.alpha);
                (s.branch, None, ac, Some(s.q))
            }
            None => match self.choose_start(&target, &plane_set, preferred_alpha) {
                Some((b, joints, a)) => (b, Some(joints), a, None),
                None => {
                    let any_joint = Branch::ALL.iter().any(|b| {
                        joint_limit_arcs(model, &target, *b, &self.settings.joint_limits)
                            .is_ok_and(|s| !s.is_empty())
                    });
                    return if any_joint && plane_set.is_empty() {
                        fail(Outcome::NoSafeElbow, Binding::Planes)
                    } else {
                        fail(Outcome::JointLimits, Binding::JointPosition { joint: None })
                    };
                }
            },
        };
        diag.continuity_angle = Some(alpha_c);
        let ctx = PoseContext {
            target,
            circle,
            tool,
            branch,
            alpha_c,
            from,
            dt,
        };
        let jl = self.settings.joint_limits;
        let position_arcs = |within: &ArcSet| {
            joint_bound_arcs(
                model,
                &target,
                branch,
                &JointBounds::position(model),
                within,
                &jl,
            )
            .unwrap_or_else(|_| JointBoundArcs {
                allowed: ArcSet::empty(),
                singular_bands: ArcSet::empty(),
                emptied_by: None,
            })
        };
        // The position-limit arcs are needed for the diagnostics of a solved step and to
        // classify a failure; a tracking probe that succeeds skips them (its speed bounds lie
        // inside the position limits, so the feasible set is the same).
        let mut safe: Option<ArcSet> = match (&start_joints, mode.report) {
            (Some(j), _) => Some(plane_set.intersection(j)),
            (None, true) => Some(plane_set.intersection(&position_arcs(&ArcSet::full()).allowed)),
            (None, false) => None,
        };
        if let Some(sf) = &safe {
            let joints = start_joints
                .clone()
                .unwrap_or_else(|| position_arcs(&ArcSet::full()).allowed);
            diag.joint_arcs = joints;
            diag.safe_arcs = sf.clone();
        }
        // Why a pose has no elbow angle within the joint limits and planes at all.
        let joint_failure = |joint_set: &ArcSet| -> Failure {
            if plane_set.is_empty() && !joint_set.is_empty() {
                return Failure {
                    outcome: Outcome::NoSafeElbow,
                    binding: Binding::Planes,
                };
            }
            let within = if joint_set.is_empty() {
                ArcSet::full()
            } else {
                plane_set.clone()
            };
            Failure {
                outcome: Outcome::JointLimits,
                binding: Binding::JointPosition {
                    joint: position_arcs(&within).emptied_by,
                },
            }
        };
        if let Some(sf) = &safe
            && sf.is_empty()
        {
            return Ok(Err(joint_failure(&diag.joint_arcs)));
        }

        // 4. The exact feasible set: safe ∩ the α-rate window ∩ the angles whose every joint
        // stays within its speed limit over dt (closed form, from the bounds of each joint's
        // reachable interval). A session's first step has neither.
        let window = match from {
            Some(_) if rate < PI => ArcSet::arc(alpha_c - rate, alpha_c + rate),
            _ => ArcSet::full(),
        };
        let (feasible, speed_joint) = match from {
            Some(q_from) => {
                let within = safe.as_ref().unwrap_or(&plane_set).intersection(&window);
                let bounds = JointBounds::step(model, &q_from, dt);
                let d = joint_bound_arcs(
                    model,
                    &target,
                    branch,
                    &bounds,
                    &within,
                    &self.settings.joint_limits,
                )
                .unwrap_or_else(|_| JointBoundArcs {
                    allowed: ArcSet::empty(),
                    singular_bands: ArcSet::empty(),
                    emptied_by: None,
                });
                (d.allowed, d.emptied_by)
            }
            None => (safe.clone().unwrap_or_default(), None),
        };
        // The safe set of a probe, computed only now that it is needed.
        let safe_set = |safe: &mut Option<ArcSet>| -> ArcSet {
            safe.get_or_insert_with(|| {
                plane_set.intersection(&position_arcs(&ArcSet::full()).allowed)
            })
            .clone()
        };
        if feasible.is_empty() {
            if !mode.exact {
                // A tracking probe only needs what binds, not the exact outcome.
                let within = safe.as_ref().unwrap_or(&plane_set).intersection(&window);
                let binding = if within.is_empty() {
                    Binding::AlphaRate
                } else {
                    Binding::JointSpeed { joint: speed_joint }
                };
                return fail(Outcome::VelocityLimited, binding);
            }
            let sf = safe_set(&mut safe);
            if sf.is_empty() {
                let joints = position_arcs(&ArcSet::full()).allowed;
                return Ok(Err(joint_failure(&joints)));
            }
            return Ok(Err(self.classify(
                world,
                &ctx,
                &sf,
                &window,
                speed_joint,
                samples,
            )));
        }

        // 5. The angle: the QP's choice in the feasible arc holding α_c (or the nearest), or
        // that nearest angle itself; then the independent check, then a search of the whole
        // feasible set (current elbow first, then nearest to the first choice). With planes
        // moving, the choice is narrowed to the angles clear of them one horizon ahead, or,
        // when none of those is feasible yet, made the feasible angle nearest to them.
        let swing = match &safe {
            Some(sf) if mode.qp && !self.plane_drift.is_empty() => {
                // Only what the elbow can reach without leaving today's safe set: the safe arc
                // holding it (when the prediction leaves nothing there, anywhere).
                let here = sf
                    .nearest(alpha_c)
                    .and_then(|a| sf.arc_containing(a))
                    .map_or_else(|| sf.clone(), |(a, b)| ArcSet::arc(a, b));
                let joints = diag.joint_arcs.intersection(&here);
                match self.swing_goal(&ctx, &joints) {
                    Some(g) => Some(g),
                    None => {
                        let joints = diag.joint_arcs.clone();
                        self.swing_goal(&ctx, &joints)
                    }
                }
            }
            _ => None,
        };
        let (narrowed, toward) = match swing {
            Some(goal) => {
                let g = feasible.intersection(&goal);
                if g.is_empty() {
                    // The feasible angle nearest the goal, moved ARC_INSET inside its arc:
                    // the arc's edge itself may fail the exact check by rounding (a speed
                    // bound met with equality), and the search would then keep the elbow.
                    let edge = match self.swing_direction(&ctx) {
                        // As far that way as the feasible set goes from the elbow.
                        Some(dir) => feasible
                            .nearest(alpha_c)
                            .and_then(|a| feasible.arc_containing(a))
                            .map(|(a0, a1)| if dir > 0.0 { a1 } else { a0 }),
                        None => goal.nearest(alpha_c).and_then(|a| feasible.nearest(a)),
                    };
                    let inset = edge.and_then(|e| {
                        let (a0, a1) = feasible.arc_containing(e)?;
                        if feasible.is_full() {
                            return Some(e);
                        }
                        let room = 0.5 * ccw(a0, a1);
                        let d = ARC_INSET.min(room);
                        Some(if ccw(a0, e) < d {
                            wrap_angle(a0 + d)
                        } else if ccw(e, a1) < d {
                            wrap_angle(a1 - d)
                        } else {
                            e
                        })
                    });
                    (None, inset)
                } else {
                    (Some(g), None)
                }
            }
            None => (None, None),
        };
        if let Some(first_choice) = toward {
            if let Some(found) = self.check(world, &ctx, first_choice) {
                return Ok(Ok(found));
            }
            diag.used_fallback = true;
            if let Some(found) = self.search(world, &ctx, &feasible, first_choice, samples) {
                return Ok(Ok(found));
            }
        }
        let choice_set = narrowed.as_ref().unwrap_or(&feasible);
        let anchor = choice_set
            .nearest(alpha_c)
            .expect("the feasible set is not empty");
        let arc = choice_set
            .arc_containing(anchor)
            .expect("the anchor is in the feasible set");
        diag.chosen_arc = Some(arc);
        let d0 = angle_diff(anchor, alpha_c);
        let (mut lo, mut hi) = if choice_set.is_full() {
            (d0 - PI, d0 + PI)
        } else {
            (d0 - ccw(arc.0, anchor), d0 + ccw(anchor, arc.1))
        };
        if hi - lo > 2.0 * ARC_INSET && !choice_set.is_full() {
            lo += ARC_INSET;
            hi -= ARC_INSET;
        }
        let rate_bound = if from.is_some() { rate.min(PI) } else { PI };
        let mut delta = d0.clamp(lo, hi);
        if mode.qp {
            match self.solve_qp(world, &ctx, lo, hi, rate_bound, preferred_alpha, diag)? {
                Some(d) => delta = d,
                None => return fail(Outcome::SolverFailed, Binding::Solver),
            }
        }
        let first_choice = wrap_angle(alpha_c + delta);
        if let Some(found) = self.check(world, &ctx, first_choice) {
            return Ok(Ok(found));
        }
        diag.used_fallback = true;
        if let Some(found) = self.search(world, &ctx, &feasible, first_choice, samples) {
            return Ok(Ok(found));
        }
        if !mode.exact {
            let c = self.exact_min_clearance(world, &ctx.circle, first_choice, &ctx.tool);
            let binding = c.map_or(Binding::JointSpeed { joint: None }, |c| {
                Binding::Clearance {
                    link: c.link,
                    obstacle: c.obstacle,
                }
            });
            return fail(Outcome::NoSafeElbow, binding);
        }
        let sf = safe_set(&mut safe);
        Ok(Err(self.classify(
            world,
            &ctx,
            &sf,
            &window,
            speed_joint,
            samples,
        )))
    }

    /// Why no angle of the feasible set passed: the exact classification of the outcomes.
    /// Obstacles are searched (at most `samples`, and at most [`CLASSIFY_SAMPLES`], exact
    /// clearances per set) in `safe ∩ window`
    /// (then the speed limits bind), else in `safe` (then the rate window binds), else nothing
    /// on the branch is clear of the obstacles.
    fn classify(
        &mut self,
        world: &World,
        ctx: &PoseContext,
        safe: &ArcSet,
        window: &ArcSet,
        speed_joint: Option<usize>,
        samples: usize,
    ) -> Failure {
        let samples = samples.min(CLASSIFY_SAMPLES);
        let in_window = safe.intersection(window);
        let mut worst: Option<MinClearance> = None;
        if self.any_clear(world, ctx, &in_window, samples, &mut worst) {
            // The joint whose reachable interval closed the set (the angles in the window are
            // inside the position limits, so it is that joint's speed that binds).
            return Failure {
                outcome: Outcome::VelocityLimited,
                binding: Binding::JointSpeed { joint: speed_joint },
            };
        }
        if self.any_clear(world, ctx, safe, samples, &mut worst) {
            return Failure {
                outcome: Outcome::RateLimited,
                binding: Binding::AlphaRate,
            };
        }
        Failure {
            outcome: Outcome::NoSafeElbow,
            binding: worst.map_or(Binding::Planes, |m| Binding::Clearance {
                link: m.link,
                obstacle: m.obstacle,
            }),
        }
    }

    /// Whether some angle of `set` is clear of every obstacle (sampled: the arcs' midpoints
    /// and up to `samples` points spread by width); records the best clearance seen.
    fn any_clear(
        &mut self,
        world: &World,
        ctx: &PoseContext,
        set: &ArcSet,
        samples: usize,
        best: &mut Option<MinClearance>,
    ) -> bool {
        if set.is_empty() {
            return false;
        }
        if world.scene().is_empty() {
            return true;
        }
        let d_min = self.settings.safety_distance;
        let total = set.width().max(1e-300);
        for (s0, e0) in set.arcs() {
            let n = ((samples as Real * (e0 - s0) / total).ceil() as usize).max(1);
            for k in 0..n {
                let a = s0 + (e0 - s0) * (k as Real + 0.5) / n as Real;
                let c = self.exact_min_clearance(world, &ctx.circle, a, &ctx.tool);
                match c {
                    None => return true,
                    Some(c) if c.value >= d_min => return true,
                    Some(c) => {
                        if best.is_none_or(|b| c.value > b.value) {
                            *best = Some(c);
                        }
                    }
                }
            }
        }
        false
    }

    /// IK at `alpha` and the independent check (position limits, joint speeds from the
    /// session's configuration over dt, exact clearance); `None` when any fails.
    fn check(&mut self, world: &World, ctx: &PoseContext, alpha: Real) -> Option<Found> {
        let model = self.model;
        let sol = ctx.target.solve_branch(model, alpha, ctx.branch);
        if !model.within_limits(&sol.q) {
            return None;
        }
        let v = model.velocity_limits();
        if let Some(pq) = ctx.from
            && (0..7).any(|j| angle_diff(sol.q[j], pq[j]).abs() > v[j] * ctx.dt)
        {
            return None;
        }
        let c = self.exact_min_clearance(world, &ctx.circle, alpha, &ctx.tool);
        if c.is_some_and(|c| c.value < self.settings.safety_distance) {
            return None;
        }
        Some(Found {
            q: sol.q,
            alpha,
            branch: ctx.branch,
            elbow: ctx.circle.point(alpha),
            min_clearance: c,
        })
    }

    /// The sampled search of the feasible set when the first choice failed the check: the
    /// current elbow first (holding still is often the answer), then the samples nearest the
    /// first choice.
    fn search(
        &mut self,
        world: &World,
        ctx: &PoseContext,
        feasible: &ArcSet,
        first_choice: Real,
        samples: usize,
    ) -> Option<Found> {
        let mut cands: SmallVec<[Real; 512]> = SmallVec::new();
        if feasible.contains(ctx.alpha_c) {
            cands.push(wrap_angle(ctx.alpha_c));
        }
        let total = feasible.width().max(1e-300);
        let n = samples.max(2);
        for (s0, e0) in feasible.arcs() {
            let (s1, e1) = if e0 - s0 > 2.0 * ARC_INSET {
                (s0 + ARC_INSET, e0 - ARC_INSET)
            } else {
                (s0, e0)
            };
            let m = ((n as Real * (e1 - s1) / total).ceil() as usize).clamp(1, n);
            for k in 0..m {
                let t = if m == 1 {
                    0.5
                } else {
                    k as Real / (m - 1) as Real
                };
                if cands.len() < cands.inline_size() {
                    cands.push(wrap_angle(s1 + (e1 - s1) * t));
                }
            }
        }
        let keep_first = usize::from(feasible.contains(ctx.alpha_c));
        cands[keep_first..].sort_by(|a, b| {
            angle_diff(*a, first_choice)
                .abs()
                .total_cmp(&angle_diff(*b, first_choice).abs())
        });
        cands.into_iter().find_map(|a| self.check(world, ctx, a))
    }

    /// The elbow QP over `δ ∈ [lo, hi]` with bounded re-linearisation; `None` when the solver
    /// failed numerically. An infeasible linearisation leaves the last answer (the check and
    /// the search decide).
    #[allow(clippy::too_many_arguments)]
    fn solve_qp(
        &mut self,
        world: &World,
        ctx: &PoseContext,
        lo: Real,
        hi: Real,
        rate_bound: Real,
        preferred_alpha: Option<Real>,
        diag: &mut Diagnostics,
    ) -> Result<Option<Real>, ResolveError> {
        let alpha_c = ctx.alpha_c;
        let delta_pref = preferred_alpha.map_or(0.0, |p| angle_diff(p, alpha_c));
        let d0 = 0.0_f64.clamp(lo, hi);
        let mut delta0 = d0;
        let mut delta = delta0;
        for _ in 0..self.settings.max_linearisations {
            let a0 = alpha_c + delta0;
            // How far the QP can move from the linearisation point.
            let reach = (hi - delta0)
                .max(delta0 - lo)
                .min(self.settings.trust_radius);
            self.margin_rows(&ctx.target, a0, ctx.branch, reach);
            self.speed_rows(ctx, a0, reach);
            self.clearance_rows(world, &ctx.circle, a0, &ctx.tool, reach);
            prune_dominated(&mut self.margins, reach);
            prune_dominated(&mut self.clearances, reach);
            let problem = ElbowProblem {
                delta_lo: lo,
                delta_hi: hi,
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
            let sol = self.qps[i].1.solve(&problem)?;
            diag.linearisations += 1;
            diag.qp_certified += u32::from(sol.certified);
            diag.qp_iterations += sol.iterations;
            diag.qp_status = Some(sol.status);
            if !sol.status.has_solution() {
                if sol.status.is_infeasible() {
                    break;
                }
                return Ok(None);
            }
            delta = sol.delta.clamp(lo, hi);
            let moved = (delta - delta0).abs();
            delta0 = delta;
            if moved < RELINEARISE_TOL {
                break;
            }
        }
        Ok(Some(delta))
    }

    /// Resolves one command against `world`.
    ///
    /// The pose's exact feasible set (planes ∩ joint limits ∩ the α-rate window ∩ the angles
    /// at which every joint stays within its speed limit over `dt`, all closed form) is
    /// searched for a configuration clear of the obstacles (QP, then the exact check, then a
    /// sampled search). If there is one, the answer is [`Outcome::Ok`]. Otherwise, with a
    /// session configuration to move from, the largest fraction `s ∈ (0, 1)` of the pose
    /// geodesic from the current flange pose to the target (position lerp, rotation slerp) for
    /// which the feasible set holds a clear configuration is found by bisection
    /// ([`ResolverSettings::tracking_iterations`] exact trials) and commanded as
    /// [`Outcome::Tracking`]; a joint-space line, the elbow alone or (while the target moves)
    /// the first-order step may be commanded instead when it ends nearer ([`TrackingPath`]);
    /// only when nothing moves is the last configuration held, with the target's outcome.
    /// Either way [`Solution::binding`] names what stopped the step. Within one period of
    /// joint speed of the shoulder's or the wrist's singular set, a step that misses the target
    /// is also tried on the branch across it.
    ///
    /// # Errors
    /// [`ResolveError::Request`] for a non-finite pose, `dt ≤ 0`, a non-finite preferred
    /// angle or measured configuration. Everything else is an [`Outcome`].
    pub fn step(&mut self, world: &World, command: &Command) -> Result<Solution, ResolveError> {
        let Command {
            base_from_flange,
            dt,
            preferred_alpha,
            measured,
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
        if let Some(q) = measured {
            if !q.iter().all(|x| x.is_finite()) {
                return Err(ResolveError::Request(
                    "measured joints must be finite".into(),
                ));
            }
            // Continuity, rate and speeds from where the robot is, not where it was told to be.
            self.seed(&q, self.state.map_or(world.version(), |s| s.world_version));
        }
        self.steps += 1;
        self.map_planes(world, dt);
        let h = self.settings.speed_lookahead;
        let prev_target = self.last_target;
        self.ahead = match self.last_target.replace(base_from_flange) {
            Some(prev) if h > 0.0 && self.settings.speed_margin_weight > 0.0 => {
                IkTarget::new(self.model, &geodesic(&prev, &base_from_flange, 1.0 + h)).ok()
            }
            _ => None,
        };
        let chose_start = self.state.is_none();
        let before = self.state;
        let first = self.track(world, command, chose_start, prev_target)?;
        // At a shoulder or wrist singular set (q2 or q6 = 0) the arm's motion continues on the
        // branch with that joint's sign turned: the same configuration belongs to both, and
        // the one it is on may offer no continuous way on (its joint 1 or 5 would have to turn
        // half a revolution). When this step did not reach the target and such a set is
        // within one step of joint speed, the other branch is tried too and whichever ends
        // nearer the target (the tracking distance) is commanded.
        let Some(state) = before.filter(|_| first.outcome != Outcome::Ok) else {
            return Ok(first);
        };
        let v = self.model.velocity_limits();
        let mut best = first;
        let mut best_state = self.state;
        for joint in [1, 5] {
            if state.q[joint].abs() > v[joint] * dt {
                continue;
            }
            self.state = Some(SessionState {
                branch: state.branch.across(joint),
                ..state
            });
            let other = self.track(world, command, chose_start, prev_target)?;
            let moved = matches!(other.outcome, Outcome::Ok | Outcome::Tracking);
            let nearer = other.position_error + TRACK_LENGTH * other.orientation_error
                < best.position_error + TRACK_LENGTH * best.orientation_error - MIN_ADVANCE;
            if moved && (other.outcome == Outcome::Ok || nearer) {
                best = other;
                best_state = self.state;
                if best.outcome == Outcome::Ok {
                    break;
                }
            }
        }
        self.state = best_state;
        Ok(best)
    }

    /// [`Resolver::step`] from the session state as it is (its branch included), once the
    /// command is validated and the planes are mapped.
    fn track(
        &mut self,
        world: &World,
        command: &Command,
        chose_start: bool,
        prev_target: Option<Pose>,
    ) -> Result<Solution, ResolveError> {
        let Command {
            base_from_flange,
            dt,
            preferred_alpha,
            ..
        } = *command;
        let mut diag = Diagnostics::seen(world.version());
        let samples = self.settings.fallback_samples;
        // Without a configuration to move from, a refusal is final: classify it exactly now.
        // Otherwise only if the step ends up holding (tracking needs no classification).
        let tracks = self.state.is_some() && self.settings.tracking_iterations > 0;
        let first_mode = if tracks { SOLVE } else { EXACT };
        let at_target = self.evaluate(
            world,
            &base_from_flange,
            dt,
            preferred_alpha,
            first_mode,
            samples,
            &mut diag,
        )?;
        let failure = match at_target {
            Ok(found) => {
                return Ok(self.commit(
                    Outcome::Ok,
                    found,
                    &base_from_flange,
                    &base_from_flange,
                    None,
                    chose_start,
                    diag,
                ));
            }
            Err(f) => f,
        };
        let Some(state) = self.state.filter(|_| self.settings.tracking_iterations > 0) else {
            return Ok(self.hold(failure, &base_from_flange, chose_start, diag));
        };

        // Tracking: a bracket of the feasible fraction of the pose geodesic from where the arm
        // is, then bisection. The first probe is a guess from the previous step's advance (a
        // guess only: the bracket decides); right after a geodesic tracking step the bracket
        // is hunted around the predicted end instead (see below).
        let start = forward_kinematics(self.model, &state.q);
        // The floor never exceeds the bend the arm has now or the target's own: only further
        // stretching below it is refused, so an arm already stretched still moves sideways.
        let floor = TRACK_MIN_RADIUS * self.model.d_se().min(self.model.d_ew());
        let here = IkTarget::new(self.model, &start).map_or(0.0, |t| t.circle.radius);
        self.bent_floor = IkTarget::new(self.model, &base_from_flange)
            .map_or(floor, |t| t.circle.radius.min(floor))
            .min(here);
        let (d_p, d_r) = pose_error(&start, &base_from_flange);
        let dist = d_p + TRACK_LENGTH * d_r;
        let mut s = match self.advance {
            Some(a) if dist > 0.0 => (a / dist).clamp(1e-12, 0.5),
            _ => 0.5,
        };
        // Where the arm is must itself be feasible (a world change may have put it inside a
        // clearance): else no motion from it is checked safe, and the step holds.
        let mut scratch = Diagnostics::default();
        if let Err(f) = self.evaluate(
            world,
            &start,
            dt,
            preferred_alpha,
            START,
            self.settings.tracking_samples,
            &mut scratch,
        )? {
            // A speed limit binding with no motion asked for is the singular set's: at q2 or
            // q6 near 0 the configuration's own pose re-solved at any nearby elbow angle
            // turns joint 1 or 5 by up to half a revolution. The joints can still move
            // continuously; the joint-space line, each of its configurations checked, does.
            if matches!(f.binding, Binding::JointSpeed { .. })
                && let Some(reply) = self.line_step(
                    world,
                    command,
                    &state,
                    dist,
                    None,
                    (f.binding, 0.0, 0),
                    chose_start,
                )?
            {
                return Ok(reply);
            }
            let outcome = self.exact_outcome(world, command, &mut diag)?;
            diag.binding_fraction = Some(0.0);
            return Ok(self.hold(
                Failure {
                    outcome,
                    binding: f.binding,
                },
                &base_from_flange,
                chose_start,
                diag,
            ));
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        let mut best: Option<(Real, Found)> = None;
        let mut binding = failure.binding;
        let rel = (0.5 as Real).powi(self.settings.tracking_iterations as i32);
        let (mut up, mut down) = (1.1, 0.8);
        // The hunt: with a predicted end p, the first two probes are p(1 ∓ rel/2), a bracket
        // already as tight as the bisection's; when the end lies outside it, the steps away
        // from p grow fourfold (never below a quarter of the failed fraction going down, never
        // past halfway to the target going up) until a probe brackets it, then bisection. The
        // same tolerance ends it either way, so a good prediction saves only probes.
        let mut hunt = self.predicted_fraction(dist).map(|p| {
            s = p * (1.0 - 0.5 * rel);
            p * rel
        });
        // While the target moves, the first-order step competes: it trades one error for the
        // other where the geodesic, shrinking both alike, is held back by one joint at its
        // speed limit. It is made first; the geodesic is then probed where it would tie, and
        // searched on only if it can do better. Against a target out of reach, or one that
        // stands still, it is not tried, so there neither error ever grows.
        let moving = prev_target.is_some_and(|p| p != base_from_flange);
        let descent = if moving
            && self.settings.descent_rotation_weight > 0.0
            && !matches!(failure.binding, Binding::Reach)
        {
            self.descent_candidate(world, &base_from_flange, dt, &state)
                .map(|(found, pose, alpha_c)| {
                    let (p, r) = pose_error(&pose, &base_from_flange);
                    (dist - (p + TRACK_LENGTH * r), found, pose, alpha_c)
                })
                .filter(|(advance, ..)| *advance > MIN_ADVANCE)
        } else {
            None
        };
        if let Some((advance, ..)) = &descent {
            s = (advance / dist).min(1.0);
            hunt = None;
        }
        let mut probes = 0;
        for _ in 0..self.settings.tracking_iterations + MAX_BRACKET_PROBES {
            if descent.is_some() && probes == 1 && best.is_none() {
                break;
            }
            probes += 1;
            let pose = geodesic(&start, &base_from_flange, s);
            let mut scratch = Diagnostics::default();
            let ok = match self.evaluate(
                world,
                &pose,
                dt,
                preferred_alpha,
                PROBE,
                self.settings.tracking_samples,
                &mut scratch,
            )? {
                Ok(found) => {
                    lo = s;
                    best = Some((s, found));
                    true
                }
                Err(f) => {
                    hi = s;
                    binding = f.binding;
                    false
                }
            };
            s = if best.is_none() {
                // Down until something moves; a motion below MIN_ADVANCE is none.
                if s * dist <= MIN_ADVANCE {
                    break;
                }
                match hunt.as_mut() {
                    Some(gap) => {
                        let next = (s - *gap).max(0.25 * s);
                        *gap *= 4.0;
                        next
                    }
                    None => {
                        let next = s * down;
                        down = 0.25;
                        next
                    }
                }
            } else if ok && hi >= 1.0 {
                // Up until a probe fails (the target itself failed).
                match hunt.as_mut() {
                    Some(gap) => {
                        let next = (s + *gap).min(0.5 * (1.0 + s));
                        *gap *= 4.0;
                        next
                    }
                    None => {
                        let next = (s * up).min(0.5 * (1.0 + s));
                        up = 2.0;
                        next
                    }
                }
            } else {
                if hi - lo <= rel * hi {
                    break;
                }
                0.5 * (lo + hi)
            };
        }
        let geodesic_advance = best.as_ref().map(|(s, _)| s * dist);
        if let Some((advance, found, pose, alpha_c)) = descent
            && geodesic_advance.is_none_or(|g| advance > g)
            && let Some(reply) = self.off_geodesic(
                world,
                command,
                OffGeodesic {
                    found,
                    pose,
                    alpha_c,
                    path: TrackingPath::FirstOrder,
                    binding,
                    binding_fraction: hi,
                    probes,
                },
                chose_start,
            )?
        {
            // Where the first-order step ends is the next step's first guess.
            self.advance = Some(advance);
            return Ok(reply);
        }
        // Where the geodesic cannot move, or only creeps (a singular configuration ahead, the
        // elbow on the wrong side of a joint limit), the joint-space line toward an exact IK
        // solution of the target competes: whichever shrinks the distance more is commanded.
        if geodesic_advance.is_none_or(|a| a < CREEP)
            && let Some(reply) = self.line_step(
                world,
                command,
                &state,
                dist,
                geodesic_advance,
                (binding, hi, probes),
                chose_start,
            )?
        {
            return Ok(reply);
        }
        if best.is_none() {
            // Nothing along the geodesic moves: the elbow alone may still (the pose stays, so
            // no error grows), with the QP's speed margins toward the target steering it out
            // of what blocks the joints — e.g. a wrist or shoulder singularity.
            let mut sdiag = Diagnostics {
                binding_fraction: Some(hi),
                tracking_probes: probes,
                ..Diagnostics::seen(world.version())
            };
            let saved = self.ahead;
            self.ahead = IkTarget::new(self.model, &base_from_flange).ok();
            let r = self.evaluate(
                world,
                &start,
                dt,
                preferred_alpha,
                SOLVE,
                self.settings.tracking_samples,
                &mut sdiag,
            );
            self.ahead = saved;
            if let Ok(found) = r?
                && angle_diff(found.alpha, state.alpha).abs() > ELBOW_ONLY_MIN
            {
                sdiag.tracking_path = Some(TrackingPath::ElbowOnly);
                return Ok(self.commit(
                    Outcome::Tracking,
                    found,
                    &start,
                    &base_from_flange,
                    Some(binding),
                    chose_start,
                    sdiag,
                ));
            }
        }
        let Some((s, probe)) = best else {
            let outcome = self.exact_outcome(world, command, &mut diag)?;
            diag.binding_fraction = Some(hi);
            diag.tracking_probes = probes;
            return Ok(self.hold(
                Failure { outcome, binding },
                &base_from_flange,
                chose_start,
                diag,
            ));
        };
        // The probe's configuration is exact and checked; the QP may still find a better angle
        // at the same pose.
        let pose = geodesic(&start, &base_from_flange, s);
        let mut tdiag = Diagnostics {
            binding_fraction: Some(hi),
            tracking_path: Some(TrackingPath::Geodesic),
            tracking_probes: probes,
            ..Diagnostics::seen(world.version())
        };
        let found = match self.evaluate(
            world,
            &pose,
            dt,
            preferred_alpha,
            SOLVE,
            samples,
            &mut tdiag,
        )? {
            Ok(f) => f,
            Err(_) => probe,
        };
        self.advance = Some(s * dist);
        if hi < 1.0 {
            self.brackets = [self.brackets[1], Some((self.steps, 0.5 * (s + hi) * dist))];
        }
        Ok(self.commit(
            Outcome::Tracking,
            found,
            &pose,
            &base_from_flange,
            Some(binding),
            chose_start,
            tdiag,
        ))
    }

    /// The end of the joint-space tracking line for `target`: over the target's safe elbow
    /// angles on the session's branch (planes ∩ joint limits, sampled, each IK solution
    /// checked for its limits and exact clearance), the one the joints reach soonest from `q`
    /// at full speed. Cached per target and world version.
    fn line_goal(
        &mut self,
        world: &World,
        target: &Pose,
        q: &JointVector,
        branch: Branch,
    ) -> Option<JointVector> {
        if let Some((t, v, b, goal)) = &self.line_goal
            && t == target
            && *v == world.version()
            && *b == branch
        {
            return *goal;
        }
        let goal = self.find_line_goal(world, target, q, branch);
        self.line_goal = Some((*target, world.version(), branch, goal));
        goal
    }

    fn find_line_goal(
        &mut self,
        world: &World,
        target: &Pose,
        q: &JointVector,
        branch: Branch,
    ) -> Option<JointVector> {
        let model = self.model;
        let ik = IkTarget::new(model, target).ok()?;
        let tool = (target * model.flange_from_tool()).translation.vector;
        let Ok(PlaneArcs::Arcs(planes)) = plane_safe_arcs(
            model,
            &ik.circle,
            tool,
            &self.planes_base,
            self.settings.safety_distance,
        ) else {
            return None;
        };
        let joints = joint_limit_arcs(model, &ik, branch, &self.settings.joint_limits).ok()?;
        let safe = planes.intersection(&joints);
        if safe.is_empty() {
            return None;
        }
        let v = model.velocity_limits();
        let total = safe.width().max(1e-300);
        let mut best: Option<(Real, JointVector)> = None;
        for (s0, e0) in safe.arcs() {
            let (s1, e1) = if e0 - s0 > 2.0 * ARC_INSET {
                (s0 + ARC_INSET, e0 - ARC_INSET)
            } else {
                (s0, e0)
            };
            let n = ((LINE_GOAL_SAMPLES as Real * (e1 - s1) / total).ceil() as usize).max(1);
            for k in 0..n {
                let a = s1 + (e1 - s1) * (k as Real + 0.5) / n as Real;
                let sol = ik.solve_branch(model, a, branch).q;
                if !model.within_limits(&sol) {
                    continue;
                }
                let time = (0..7)
                    .map(|j| (sol[j] - q[j]).abs() / v[j])
                    .fold(0.0, Real::max);
                if best.as_ref().is_some_and(|(t, _)| *t <= time) {
                    continue;
                }
                let c = self.exact_min_clearance(world, &ik.circle, a, &tool);
                if c.is_some_and(|c| c.value < self.settings.safety_distance) {
                    continue;
                }
                best = Some((time, sol));
            }
        }
        best.map(|(_, q)| q)
    }

    /// One step along the straight joint-space line from the session's configuration toward
    /// [`Resolver::line_goal`], at the largest of [`LINE_FRACTIONS`] of the speed-limited step
    /// that passes: the pose commanded takes the line's flange position and rotation (each
    /// only where it does not grow that error), and its exact IK solution at the line's elbow
    /// point, inside the α-rate window, clear of the planes and obstacles and within every
    /// limit, is what moves. Returns the configuration, the pose it reaches and its continuity
    /// angle.
    fn joint_line(
        &mut self,
        world: &World,
        target: &Pose,
        dt: Real,
        state: &SessionState,
    ) -> Option<(Found, Pose, Real)> {
        let model = self.model;
        let goal = self.line_goal(world, target, &state.q, state.branch)?;
        let v = model.velocity_limits();
        let dq = goal - state.q;
        let full = (0..7)
            .map(|j| {
                if dq[j] == 0.0 {
                    1.0
                } else {
                    // Just inside the limit, so rounding never takes a joint past it.
                    v[j] * dt * (1.0 - 1e-9) / dq[j].abs()
                }
            })
            .fold(1.0, Real::min);
        let start = forward_kinematics(model, &state.q);
        let (p0, r0) = pose_error(&start, target);
        for f in LINE_FRACTIONS {
            let q_line = state.q + dq * (full * f);
            // The pose commanded takes the line's position and rotation each only where it
            // does not grow that error (else the current one), so a line that turns the flange
            // away from a target it already faces still moves it closer.
            let line = forward_kinematics(model, &q_line);
            let (p1, r1) = pose_error(&line, target);
            let position = if p1 <= p0 {
                line.translation
            } else {
                start.translation
            };
            let rotation = if r1 <= r0 {
                line.rotation
            } else {
                start.rotation
            };
            if p1 > p0 && r1 > r0 {
                continue;
            }
            let pose = Pose::from_parts(position, rotation);
            // Exactly what `commit` will report (errors recomputed from the pose itself).
            let (p2, r2) = pose_error(&pose, target);
            if p2 > p0 || r2 > r0 {
                continue;
            }
            let elbow = crate::kinematics::arm_points(model, &q_line).elbow;
            // The configuration commanded is the IK solution at (pose, α), re-checked.
            if let Some((found, alpha_c)) = self.exact_on_branch(world, &pose, &elbow, dt, state) {
                return Some((found, pose, alpha_c));
            }
        }
        None
    }

    /// The first-order tracking candidate: the damped least-squares joint step toward
    /// `target` (rotations weighted [`ResolverSettings::descent_rotation_weight`]) inside the
    /// joints' speed box and position limits, made exact: the pose its joints reach, solved on
    /// the session's branch at its own elbow point, inside the α-rate window, clear of the
    /// planes and obstacles and within every limit. Returns the configuration, that pose and
    /// its continuity angle.
    fn descent_candidate(
        &mut self,
        world: &World,
        target: &Pose,
        dt: Real,
        state: &SessionState,
    ) -> Option<(Found, Pose, Real)> {
        let model = self.model;
        let weight = self.settings.descent_rotation_weight;
        // Just inside the speed limits, so that the exact re-solve's rounding never crosses one.
        let dq = joint_step(model, &state.q, target, dt, weight, 1.0 - 1e-6);
        let q1 = state.q + dq;
        let pose = forward_kinematics(model, &q1);
        let elbow = crate::kinematics::arm_points(model, &q1).elbow;
        let (found, alpha_c) = self.exact_on_branch(world, &pose, &elbow, dt, state)?;
        Some((found, pose, alpha_c))
    }

    /// The configuration that reaches `pose` exactly on the session's branch with the elbow at
    /// the angle of `elbow` (base frame, metres) on its circle, when that angle is inside the
    /// α-rate window of the continuity angle, clear of the planes and checked exactly
    /// ([`Resolver::check`]: limits, speeds from the session's configuration, clearance).
    /// Returns it with the continuity angle.
    fn exact_on_branch(
        &mut self,
        world: &World,
        pose: &Pose,
        elbow: &Vec3,
        dt: Real,
        state: &SessionState,
    ) -> Option<(Found, Real)> {
        let model = self.model;
        let ik = IkTarget::new(model, pose).ok()?;
        let alpha = ik.circle.angle_of(elbow)?;
        let alpha_c = ik.circle.angle_of(&state.elbow)?;
        if angle_diff(alpha, alpha_c).abs() > self.settings.alpha_rate * dt {
            return None;
        }
        let tool = (pose * model.flange_from_tool()).translation.vector;
        match plane_safe_arcs(
            model,
            &ik.circle,
            tool,
            &self.planes_base,
            self.settings.safety_distance,
        ) {
            Ok(PlaneArcs::Arcs(set)) if set.contains_within(alpha, 0.0) => {}
            _ => return None,
        }
        let ctx = PoseContext {
            target: ik,
            circle: ik.circle,
            tool,
            branch: state.branch,
            alpha_c,
            from: Some(state.q),
            dt,
        };
        let found = self.check(world, &ctx, alpha)?;
        Some((found, alpha_c))
    }

    /// One step along the joint-space line ([`Resolver::joint_line`]) from `state`, committed
    /// when it shrinks the tracking distance `dist` (metres) by more than [`MIN_ADVANCE`] and
    /// more than `beat` (the geodesic's advance, when it moved). `stopped` is what stopped the
    /// geodesic: the binding constraint, the fraction refused and the probes made.
    #[allow(clippy::too_many_arguments)]
    fn line_step(
        &mut self,
        world: &World,
        command: &Command,
        state: &SessionState,
        dist: Real,
        beat: Option<Real>,
        stopped: (Binding, Real, u32),
        chose_start: bool,
    ) -> Result<Option<Solution>, ResolveError> {
        let target = command.base_from_flange;
        let Some((found, pose, alpha_c)) = self.joint_line(world, &target, command.dt, state)
        else {
            return Ok(None);
        };
        let (p, r) = pose_error(&pose, &target);
        let advance = dist - (p + TRACK_LENGTH * r);
        if advance <= MIN_ADVANCE || beat.is_some_and(|g| advance <= g) {
            return Ok(None);
        }
        let (binding, binding_fraction, probes) = stopped;
        self.off_geodesic(
            world,
            command,
            OffGeodesic {
                found,
                pose,
                alpha_c,
                path: TrackingPath::JointLine,
                binding,
                binding_fraction,
                probes,
            },
            chose_start,
        )
    }

    /// Commits a tracking step that left the geodesic (joint line, first-order step) after
    /// the full evaluation at the pose it reaches: the diagnostics (safe arcs, joint arcs) of
    /// what is commanded, and for the joint line the QP's angle there when it passes; else
    /// the step's own configuration, kept only inside the safe arcs it reports. `None` when
    /// neither is.
    fn off_geodesic(
        &mut self,
        world: &World,
        command: &Command,
        step: OffGeodesic,
        chose_start: bool,
    ) -> Result<Option<Solution>, ResolveError> {
        let mut diag = Diagnostics {
            continuity_angle: Some(step.alpha_c),
            ..Diagnostics::seen(world.version())
        };
        // The first-order step's own elbow angle is the one its joint step chose: kept when
        // inside the safe arcs (the evaluation then only fills the diagnostics, without QP).
        let own_first = step.path == TrackingPath::FirstOrder;
        let found = match self.evaluate(
            world,
            &step.pose,
            command.dt,
            command.preferred_alpha,
            if own_first { REPORT } else { SOLVE },
            self.settings.fallback_samples,
            &mut diag,
        )? {
            _ if own_first && diag.safe_arcs.contains(step.found.alpha) => step.found,
            Ok(f) => f,
            Err(_) if diag.safe_arcs.contains(step.found.alpha) => step.found,
            Err(_) => return Ok(None),
        };
        diag.binding_fraction = Some(step.binding_fraction);
        diag.tracking_path = Some(step.path);
        diag.tracking_probes = step.probes;
        Ok(Some(self.commit(
            Outcome::Tracking,
            found,
            &step.pose,
            &command.base_from_flange,
            Some(step.binding),
            chose_start,
            diag,
        )))
    }

    /// The exact outcome of a refused target (the classification a tracking step skips),
    /// refilling `diag` with what it saw.
    fn exact_outcome(
        &mut self,
        world: &World,
        command: &Command,
        diag: &mut Diagnostics,
    ) -> Result<Outcome, ResolveError> {
        let samples = self.settings.fallback_samples;
        let r = self.evaluate(
            world,
            &command.base_from_flange,
            command.dt,
            command.preferred_alpha,
            EXACT,
            samples,
            diag,
        )?;
        // The target passing now would contradict the first evaluation; report it as the
        // solver's problem rather than hide it.
        Ok(r.map_or_else(|f| f.outcome, |_| Outcome::SolverFailed))
    }

    /// Stores `found` as the session state and answers with it.
    #[allow(clippy::too_many_arguments)]
    fn commit(
        &mut self,
        outcome: Outcome,
        found: Found,
        reached: &Pose,
        target: &Pose,
        binding: Option<Binding>,
        chose_start: bool,
        mut diag: Diagnostics,
    ) -> Solution {
        diag.min_clearance = found.min_clearance;
        self.fill_margins(&found.q, &mut diag);
        self.state = Some(SessionState {
            branch: found.branch,
            alpha: found.alpha,
            q: found.q,
            elbow: found.elbow,
            world_version: diag.world_version,
        });
        let (position_error, orientation_error) = pose_error(reached, target);
        Solution {
            outcome,
            q: Some(found.q),
            alpha: Some(found.alpha),
            branch: Some(found.branch),
            reached: Some(*reached),
            position_error,
            orientation_error,
            binding,
            chose_start,
            diagnostics: diag,
        }
    }
}

/// The flange pose a fraction `s` of the way from `a` to `b`: the position interpolated on the
/// segment, the rotation on the shortest rotation between them (slerp), so both errors to `b`
/// shrink by the factor `1 − s`.
pub fn geodesic(a: &Pose, b: &Pose, s: Real) -> Pose {
    let p = a.translation.vector + (b.translation.vector - a.translation.vector) * s;
    let turn = b.rotation * a.rotation.inverse();
    // The rotation vector as 2·atan2(|v|, w)·v/|v| on the w ≥ 0 cover, accurate near the
    // identity (an `acos` of w loses half the digits there).
    let (w, v) = (turn.scalar(), turn.imag());
    let (w, v) = if w < 0.0 { (-w, -v) } else { (w, v) };
    let n = v.norm();
    let log = if n > 0.0 {
        v * (2.0 * n.atan2(w) / n)
    } else {
        Vec3::zeros()
    };
    let r = UnitQuaternion::from_scaled_axis(log * s) * a.rotation;
    Pose::from_parts(Translation3::from(p), r)
}

/// Position error (metres, Euclidean) and orientation error (radians, the angle of the
/// rotation between them) of flange pose `a` against `b`.
pub fn pose_error(a: &Pose, b: &Pose) -> (Real, Real) {
    let dp = (b.translation.vector - a.translation.vector).norm();
    // 2·atan2(|v|, |w|) of the relative quaternion: accurate near 0, where `acos` is not.
    let rel = b.rotation * a.rotation.inverse();
    let dr = 2.0 * rel.imag().norm().atan2(rel.scalar().abs());
    (dp, dr)
}
