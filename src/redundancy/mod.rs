//! Redundancy resolution over the elbow angle: safe arcs, arc choice, selection, paths.
//!
//! - [`arcs`]: [`ArcSet`], closed sets of arcs on the circle of elbow angles.
//! - [`planes`]: safe-side half-spaces and the elbow arcs that keep the links on their safe side.
//! - [`joint_limits`]: the exact elbow arcs inside any per-joint bounds (the joint limits, or
//!   what the speed limits reach in one period), per IK branch.
//! - [`descent`]: the first-order differential-IK step toward a pose inside the speed box and
//!   position limits (the recovery bench's reference tracker).
//! - `continuity`: the continuous elbow coordinate between consecutive poses (the previous
//!   elbow projected onto the new circle) and the elbow displacement a step allows.
//! - [`path`]: whole-path planning: a DP corridor, one sparse QP, per-waypoint outcomes.
//! - [`resolver`]: the online resolver: arc choice, the QP, the independent check.

pub mod arcs;
mod continuity;
pub mod descent;
pub mod joint_limits;
pub mod path;
pub mod planes;
pub mod resolver;

pub use arcs::{ArcSet, Arcs, CONTAINS_TOL};
pub use joint_limits::{
    JointBoundArcs, JointBounds, JointLimitArcs, JointLimitError, JointLimitSettings,
    joint_bound_arcs, joint_limit_arcs, joint_limit_arcs_all, joint_limit_detail,
};
pub use path::{
    PathPlan, PathSettings, PlanError, PlanStage, Progress, Waypoint, plan_path, plan_path_with,
};
pub use planes::{FixedPoint, Plane, PlaneArcs, PlaneError, Violation, plane_arc, plane_safe_arcs};
pub use resolver::{
    Binding, Command, Diagnostics, MinClearance, Outcome, ResolveError, Resolver, ResolverSettings,
    SessionState, Solution, TRACK_LENGTH, TrackingPath, geodesic, pose_error,
};
