//! A wall closing in on the elbow while the flange stands still, and which ways the elbow can
//! escape it: shared by the tracking tests and the recovery bench (which includes this file).

use elbowroom::kinematics::{Branch, IkTarget, arm_points, elbow_angle, forward_kinematics};
use elbowroom::math::{JointVector, PI, Pose, Real, Vec3, angle_diff};
use elbowroom::redundancy::{Plane, ResolverSettings};
use elbowroom::robot::ArmModel;
use elbowroom::world::World;

/// The wall's speed toward the elbow circle's axis, m/s.
const WALL_SPEED: Real = 0.25;

/// Periods the scenario stands still after the wall stops.
const AFTER: usize = 1000;

/// A flange pose held while one plane closes in on the elbow, one world per period.
pub(crate) struct ClosingWall {
    /// The seed configuration (DH) and the flange pose it holds.
    pub(crate) q0: JointVector,
    pub(crate) pose: Pose,
    /// The world of each period: the wall closer each period until `stop`, then still.
    pub(crate) worlds: Vec<World>,
    /// The period at which the wall stops.
    pub(crate) stop: usize,
}

/// The wall for seed `q0` at control period `dt`: its safe side faces the elbow circle's
/// axis; it starts 0.15 m beyond the elbow and closes at [`WALL_SPEED`] to 0.3 R short of the
/// axis on the elbow's side, or 1 cm beyond where the shoulder, the wrist and the tool (which no
/// elbow angle moves) are just clear of it, whichever is farther. `None` when the elbow circle
/// is smaller than 0.15 m or that stop leaves less than a fifth of the radius to close.
pub(crate) fn closing_wall(arm: &ArmModel, q0: &JointVector, dt: Real) -> Option<ClosingWall> {
    let pose = forward_kinematics(arm, q0);
    let c = IkTarget::new(arm, &pose).ok()?.circle;
    let e = c.point(elbow_angle(arm, q0));
    let out = (e - c.center).normalize();
    let rr = arm.link_radii();
    let safety = ResolverSettings::default().safety_distance;
    let tool = (pose * arm.flange_from_tool()).translation.vector;
    let fixed = [
        ((c.shoulder - c.center).dot(&out), rr.upper_arm),
        ((c.wrist - c.center).dot(&out), rr.forearm.max(rr.hand)),
        ((tool - c.center).dot(&out), rr.hand),
    ]
    .iter()
    .map(|(x, r)| x + r + safety)
    .fold(Real::NEG_INFINITY, Real::max);
    let stop_at = (0.3 * c.radius).max(fixed + 0.01);
    if c.radius < 0.15 || stop_at > 0.8 * c.radius {
        return None;
    }
    let start_at = c.radius + 0.15;
    let stop = ((start_at - stop_at) / WALL_SPEED / dt) as usize;
    let wb = arm.world_from_base();
    let worlds = (0..stop + AFTER)
        .map(|k| {
            let d = (start_at - WALL_SPEED * k as Real * dt).max(stop_at);
            let n_w = wb.rotation * (-out);
            let p_w = wb * nalgebra::Point3::from(c.center + out * d);
            let mut w = World::new();
            w.set_planes(vec![Plane::new(n_w, -n_w.dot(&p_w.coords)).unwrap()]);
            w
        })
        .collect();
    Some(ClosingWall {
        q0: *q0,
        pose,
        worlds,
        stop,
    })
}

/// Which ways (increasing α, decreasing α) the elbow can escape `wall` at the fixed pose: on a
/// grid of elbow angles one α-rate step apart, the elbow leaves the seed's angle at the
/// fastest its α rate and every joint's speed allow (each grid step takes
/// `max(Δα / (α_rate·dt), max_j |Δq_j| / (v_j·dt))` periods, fractions allowed), and must find
/// every angle it passes inside the position limits and clear of that period's wall, until it
/// reaches one clear of the last wall. As the wall only closes in, leaving at once is the best
/// any resolver can do; the fractional periods make it a slight relaxation, so a way that fails
/// it has no safe continuation. Checked with the file's own capsules against the planes.
pub(crate) fn escapes(arm: &ArmModel, wall: &ClosingWall, dt: Real) -> [bool; 2] {
    let Ok(t) = IkTarget::new(arm, &wall.pose) else {
        return [false; 2];
    };
    let settings = ResolverSettings::default();
    let n = (2.0 * PI / (settings.alpha_rate * dt)).ceil() as usize;
    let width = 2.0 * PI / n as Real;
    let branch = Branch::of(&wall.q0);
    let rr = arm.link_radii();
    let wb = arm.world_from_base();
    let tool = (wall.pose * arm.flange_from_tool()).translation.vector;
    let a0 = elbow_angle(arm, &wall.q0);
    let config = |k: isize| t.solve_branch(arm, a0 + k as Real * width, branch).q;
    let clear_of = |world: &World, q: &JointVector| {
        if !arm.within_limits(q) {
            return false;
        }
        let p = arm_points(arm, q);
        let w = |v: Vec3| (wb * nalgebra::Point3::from(v)).coords;
        let (s, e, wr, tl) = (w(p.shoulder), w(p.elbow), w(p.wrist), w(tool));
        world.planes().iter().all(|pl| {
            [(s, e, rr.upper_arm), (e, wr, rr.forearm), (wr, tl, rr.hand)]
                .iter()
                .all(|(a, b, r)| {
                    pl.signed_distance(a).min(pl.signed_distance(b)) >= r + settings.safety_distance
                })
        })
    };
    let v = arm.velocity_limits();
    let worlds = &wall.worlds;
    let last = worlds.last().unwrap();
    [1isize, -1].map(|dir| {
        let (mut k, mut periods, mut q) = (0isize, 0.0, config(0));
        for _ in 0..n {
            let w = &worlds[(periods as usize).min(worlds.len() - 1)];
            if !clear_of(w, &q) {
                return false;
            }
            if clear_of(last, &q) {
                return true;
            }
            let next = config(k + dir);
            periods += (0..7)
                .map(|j| angle_diff(next[j], q[j]).abs() / (v[j] * dt))
                .fold(1.0, Real::max);
            k += dir;
            q = next;
        }
        false
    })
}
