//! Kinematics of an SRS arm as free functions over [`ArmModel`](crate::robot::ArmModel).
//!
//! - [`forward`]: the DH chain, the points S (shoulder), E (elbow), W (wrist), the flange and tool.
//! - [`elbow`]: the elbow circle of a pose and the elbow angle `α_E` of a configuration
//!   (paper eqs. 3–8, its slips corrected).
//! - [`inverse`]: closed-form IK at `(pose, α_E)` on all eight branches.
//! - [`jacobian`]: the augmented Jacobian `[J_ee; J_α]` of the paper's eq. 19.
//!
//! All points and directions are in the base frame, metres.

pub mod elbow;
pub mod forward;
pub mod inverse;
pub mod jacobian;

pub use elbow::{ElbowCircle, Unreachable, elbow_angle, elbow_circle, reference_frame};
pub use forward::{
    ArmPoints, arm_points, base_from_tool, forward_kinematics, joint_frames, world_from_tool,
};
pub use inverse::{Branch, IkSolution, IkTarget, Singularity, solve_ik, solve_ik_branch};
pub use jacobian::{augmented_jacobian, condition_number, manipulability};

/// `|sin q|` below which a hinge (q2, q6) or the elbow (q4) counts as singular, and
/// `‖z_0 × z_E‖` (or `‖z_E − e_t‖`) below which the reference direction does.
pub const SINGULAR_TOL: crate::math::Real = 1e-6;
