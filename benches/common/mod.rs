//! The kinematics benches' target pool, shared by `kinematics.rs` (criterion timings) and
//! `instructions.rs` (fixed loops for callgrind), so both measure the same calls on the same data.

use elbowroom::kinematics::{Branch, elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose};
use elbowroom::robot::ArmModel;
use rand::{RngExt, SeedableRng, rngs::StdRng};

/// Pool size; the benches cycle through it.
pub(crate) const POOL: usize = 128;

/// Configurations drawn uniformly from [−π, π]^7 (seed 7), with their poses, α_E and branches.
pub(crate) struct Pool {
    pub(crate) q: Vec<JointVector>,
    pub(crate) pose: Vec<Pose>,
    pub(crate) alpha: Vec<f64>,
    pub(crate) branch: Vec<Branch>,
}

pub(crate) fn pool(arm: &ArmModel) -> Pool {
    let mut rng = StdRng::seed_from_u64(7);
    let q: Vec<JointVector> = (0..POOL)
        .map(|_| JointVector::from_fn(|_, _| rng.random_range(-PI..PI)))
        .collect();
    Pool {
        pose: q.iter().map(|q| forward_kinematics(arm, q)).collect(),
        alpha: q.iter().map(|q| elbow_angle(arm, q)).collect(),
        branch: q.iter().map(Branch::of).collect(),
        q,
    }
}
