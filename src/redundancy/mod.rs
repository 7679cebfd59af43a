//! Redundancy resolution over the elbow angle: safe arcs, arc choice, selection, paths.
//!
//! - [`arcs`]: [`ArcSet`], closed sets of arcs on the circle of elbow angles.
//! - [`planes`]: safe-side half-spaces and the elbow arcs that keep the links on their safe side.
//! - [`joint_limits`]: the exact elbow arcs inside the joint limits, per IK branch.

pub mod arcs;
pub mod joint_limits;
pub mod planes;

pub use arcs::{ArcSet, Arcs, CONTAINS_TOL};
pub use joint_limits::{
    JointLimitArcs, JointLimitError, JointLimitSettings, joint_limit_arcs, joint_limit_arcs_all,
    joint_limit_detail,
};
pub use planes::{FixedPoint, Plane, PlaneArcs, PlaneError, Violation, plane_arc, plane_safe_arcs};
