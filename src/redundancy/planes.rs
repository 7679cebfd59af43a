//! Safe-side planes and the elbow arcs that keep the arm on their safe side (paper §III.D,
//! with its slips corrected; the tests check every formula against dense sampling).
//!
//! A [`Plane`] is the half-space `n·x + d ≥ 0` (safe side), base frame, metres, with `n` unit.
//! On the elbow circle `E(α) = O + R(cos α x_E + sin α y_E)` the clearance condition
//! `n·E(α) + d ≥ m` (margin `m`) reads
//!
//! `A cos α + B sin α + C ≥ 0`, `A = R n·x_E`, `B = R n·y_E`, `C = n·O + d − m`.
//!
//! With `r = √(A² + B²)` and `t = atan2(B, A)` this is `r cos(α − t) ≥ −C`, so the safe set is
//! the arc `[t − acos(−C/r), t + acos(−C/r)]`, the full circle when `−C/r ≤ −1` and empty when
//! `−C/r > 1` (the paper's eq. 12 gets the arc wrong; its Cramer formula for three points divides
//! by `d` and fails for planes through the origin, hence the cross product here). When `r ≈ 0`
//! the constraint does not depend on α and the sign of `C` decides.
//!
//! The links are capsules (radii from [`LinkRadii`](crate::robot::LinkRadii)). A capsule is on
//! the safe side iff both its end points are at least its radius inside, so the arm is safe iff
//! the shoulder S, the elbow E, the wrist W and the tool point T each clear the largest radius of
//! the capsules ending there. S, W and T are fixed for a pose; if one of them is unsafe no elbow
//! angle helps, and [`plane_safe_arcs`] says so.

use smallvec::SmallVec;

use crate::kinematics::ElbowCircle;
use crate::math::{Real, Vec3};
use crate::redundancy::ArcSet;
use crate::robot::ArmModel;

/// Below this `‖n‖` (before normalisation) or relative cross-product norm, a normal or three
/// points are rejected as degenerate.
pub const DEGENERATE_TOL: Real = 1e-12;

/// A safe point closer than this to the plane (metres) does not tell which side is safe.
pub const ON_PLANE_TOL: Real = 1e-9;

/// Below this amplitude `r = √(A² + B²)` (metres) the plane constraint is taken to be independent
/// of the elbow angle.
pub const AMPLITUDE_TOL: Real = 1e-15;

/// Why a plane or a plane query is malformed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlaneError {
    /// A normal, offset or point has a NaN or infinite coordinate.
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    /// The normal is (near) zero.
    #[error("the plane normal has length {norm:e}; give a non-zero normal")]
    ZeroNormal {
        /// ‖n‖ as given.
        norm: Real,
    },
    /// The three points do not span a plane.
    #[error(
        "the three points are collinear (|(p2 − p1) × (p3 − p1)| = {cross:e}); give three points that span a plane"
    )]
    Collinear {
        /// Norm of the cross product, m².
        cross: Real,
    },
    /// The point meant to mark the safe side lies on the plane.
    #[error(
        "the safe point is {distance:e} m from the plane, so it does not pick a side (hint: pass a point clearly on the safe side)"
    )]
    SafePointOnPlane {
        /// Signed distance of the safe point, metres.
        distance: Real,
    },
    /// The safety distance is negative or not finite.
    #[error("safety distance {0} m must be finite and ≥ 0")]
    Safety(Real),
}

/// The half-space `normal·x + offset ≥ 0` (the safe side), base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    normal: Vec3,
    offset: Real,
}

impl Plane {
    /// The half-space `normal·x + offset ≥ 0`; `normal` in the base frame (any length, it is
    /// normalised together with `offset`), `offset` in metres times ‖normal‖.
    ///
    /// # Errors
    /// [`PlaneError::NotFinite`] or [`PlaneError::ZeroNormal`].
    ///
    /// # Examples
    /// ```
    /// use elbowroom::math::Vec3;
    /// use elbowroom::redundancy::Plane;
    /// // The paper's plane 10x + y + z + 200 = 0 (millimetres) is 10x + y + z + 0.2 = 0 in metres.
    /// let p = Plane::new(Vec3::new(10.0, 1.0, 1.0), 0.2).unwrap();
    /// assert!(p.signed_distance(&Vec3::zeros()) > 0.0); // the base is on the safe side
    /// ```
    pub fn new(normal: Vec3, offset: Real) -> Result<Plane, PlaneError> {
        if !normal.iter().all(|x| x.is_finite()) {
            return Err(PlaneError::NotFinite("normal"));
        }
        if !offset.is_finite() {
            return Err(PlaneError::NotFinite("offset"));
        }
        let norm = normal.norm();
        if norm <= DEGENERATE_TOL {
            return Err(PlaneError::ZeroNormal { norm });
        }
        // A normal that is already unit to rounding is kept bit for bit: normalising is then
        // idempotent, so a plane read back (GetWorld, the world store) and given again is the
        // same plane, not one an ulp away.
        if (normal.norm_squared() - 1.0).abs() <= 4.0 * Real::EPSILON {
            return Ok(Plane { normal, offset });
        }
        Ok(Plane {
            normal: normal / norm,
            offset: offset / norm,
        })
    }

    /// The plane through `p1, p2, p3` (base frame, metres), with `n = (p2 − p1) × (p3 − p1)`
    /// oriented so that `safe_point` is on the safe side.
    ///
    /// # Errors
    /// [`PlaneError::NotFinite`]; [`PlaneError::Collinear`] when
    /// `‖(p2 − p1) × (p3 − p1)‖ ≤ DEGENERATE_TOL · ‖p2 − p1‖ ‖p3 − p1‖` (or a point repeats);
    /// [`PlaneError::SafePointOnPlane`] when `safe_point` is within [`ON_PLANE_TOL`] of the plane.
    pub fn from_points(
        p1: Vec3,
        p2: Vec3,
        p3: Vec3,
        safe_point: Vec3,
    ) -> Result<Plane, PlaneError> {
        for (name, p) in [
            ("p1", &p1),
            ("p2", &p2),
            ("p3", &p3),
            ("safe_point", &safe_point),
        ] {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(PlaneError::NotFinite(name));
            }
        }
        let (u, v) = (p2 - p1, p3 - p1);
        let n = u.cross(&v);
        let cross = n.norm();
        if cross <= DEGENERATE_TOL * u.norm() * v.norm() || cross == 0.0 {
            return Err(PlaneError::Collinear { cross });
        }
        let n = n / cross;
        let mut plane = Plane {
            normal: n,
            offset: -n.dot(&p1),
        };
        let distance = plane.signed_distance(&safe_point);
        if distance.abs() <= ON_PLANE_TOL {
            return Err(PlaneError::SafePointOnPlane { distance });
        }
        if distance < 0.0 {
            plane = Plane {
                normal: -plane.normal,
                offset: -plane.offset,
            };
        }
        Ok(plane)
    }

    /// [`Plane::from_points`] with the base origin as the safe point (the default:
    /// the side holding the robot base is safe).
    ///
    /// # Errors
    /// As [`Plane::from_points`]; a plane through the base origin is
    /// [`PlaneError::SafePointOnPlane`].
    pub fn from_points_base_side(p1: Vec3, p2: Vec3, p3: Vec3) -> Result<Plane, PlaneError> {
        Plane::from_points(p1, p2, p3, Vec3::zeros())
    }

    /// Unit normal, pointing into the safe side, base frame.
    pub fn normal(&self) -> &Vec3 {
        &self.normal
    }

    /// Offset `d` of `n·x + d ≥ 0` for the unit normal, metres.
    pub fn offset(&self) -> Real {
        self.offset
    }

    /// Signed distance of `p` (base frame, metres) from the plane: positive on the safe side.
    #[inline]
    pub fn signed_distance(&self, p: &Vec3) -> Real {
        self.normal.dot(p) + self.offset
    }
}

/// The elbow angles (radians) at which the elbow `E(α)` of `circle` is at least `margin`
/// metres inside the safe side of `plane`: `{α : n·E(α) + d ≥ margin}`.
///
/// Closed form (module docs); the boundary angles are where the clearance equals `margin`.
/// A negative `margin` is allowed (it loosens the constraint).
pub fn plane_arc(circle: &ElbowCircle, plane: &Plane, margin: Real) -> ArcSet {
    let n = plane.normal();
    let a = circle.radius * n.dot(&circle.x);
    let b = circle.radius * n.dot(&circle.y);
    let c = plane.signed_distance(&circle.center) - margin;
    let r = a.hypot(b);
    // NaN (a corrupt circle) falls through to the conservative empty answer below.
    if r <= AMPLITUDE_TOL {
        return if c >= 0.0 {
            ArcSet::full()
        } else {
            ArcSet::empty()
        };
    }
    let k = -c / r;
    if k <= -1.0 {
        ArcSet::full()
    } else if k > 1.0 || k.is_nan() {
        ArcSet::empty()
    } else {
        let t = b.atan2(a);
        let h = k.acos();
        ArcSet::arc(t - h, t + h)
    }
}

/// A point of the arm that does not move with the elbow angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FixedPoint {
    /// The shoulder centre S (end of the upper-arm capsule).
    Shoulder,
    /// The wrist centre W (end of the forearm and hand capsules).
    Wrist,
    /// The tool (or flange) point T (end of the hand capsule).
    Tool,
}

/// A fixed point that is not far enough inside one plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Violation {
    /// Which point.
    pub point: FixedPoint,
    /// Index of the plane in the slice passed to [`plane_safe_arcs`].
    pub plane: usize,
    /// The point's signed distance from the plane, metres (positive on the safe side).
    pub distance: Real,
    /// The clearance it needs (capsule radius + safety), metres.
    pub required: Real,
}

/// The outcome of [`plane_safe_arcs`]: a normal answer, not an error.
#[derive(Debug, Clone, PartialEq)]
pub enum PlaneArcs {
    /// The shoulder, wrist and tool clear every plane; these are the elbow angles (radians) at
    /// which the elbow does too. May be empty: then the elbow cannot clear all planes at once.
    Arcs(ArcSet),
    /// A fixed point is unsafe, so no elbow angle helps: every offending (point, plane) pair,
    /// in plane order then shoulder, wrist, tool.
    FixedPointUnsafe(SmallVec<[Violation; 4]>),
}

impl PlaneArcs {
    /// The safe elbow angles: the set itself, or empty when a fixed point is unsafe.
    pub fn safe_set(&self) -> ArcSet {
        match self {
            PlaneArcs::Arcs(s) => s.clone(),
            PlaneArcs::FixedPointUnsafe(_) => ArcSet::empty(),
        }
    }
}

/// The elbow angles (radians) at which every link capsule is on the safe side of every plane,
/// for one pose.
///
/// `circle` is the pose's elbow circle and `flange_or_tool_point` the far end of the hand
/// capsule (the flange origin, or the tool's origin when the model has a tool), base frame,
/// metres; `safety` is an extra distance in metres on top of the link radii. Required
/// clearances: shoulder `upper_arm + safety`, elbow `max(upper_arm, forearm) + safety`, wrist
/// `max(forearm, hand) + safety`, tool `hand + safety` (a capsule is on the safe side iff both
/// its end points are at least its radius inside).
///
/// # Errors
/// [`PlaneError::Safety`] for a negative or non-finite `safety`;
/// [`PlaneError::NotFinite`] for a non-finite tool point.
pub fn plane_safe_arcs(
    model: &ArmModel,
    circle: &ElbowCircle,
    flange_or_tool_point: Vec3,
    planes: &[Plane],
    safety: Real,
) -> Result<PlaneArcs, PlaneError> {
    if !(safety.is_finite() && safety >= 0.0) {
        return Err(PlaneError::Safety(safety));
    }
    if !flange_or_tool_point.iter().all(|x| x.is_finite()) {
        return Err(PlaneError::NotFinite("flange_or_tool_point"));
    }
    let radii = model.link_radii();
    let fixed = [
        (
            FixedPoint::Shoulder,
            circle.shoulder,
            radii.upper_arm + safety,
        ),
        (
            FixedPoint::Wrist,
            circle.wrist,
            radii.forearm.max(radii.hand) + safety,
        ),
        (FixedPoint::Tool, flange_or_tool_point, radii.hand + safety),
    ];
    let mut violations = SmallVec::<[Violation; 4]>::new();
    for (i, plane) in planes.iter().enumerate() {
        for &(point, p, required) in &fixed {
            let distance = plane.signed_distance(&p);
            if distance.is_nan() || distance < required {
                violations.push(Violation {
                    point,
                    plane: i,
                    distance,
                    required,
                });
            }
        }
    }
    if !violations.is_empty() {
        return Ok(PlaneArcs::FixedPointUnsafe(violations));
    }
    let elbow_margin = radii.upper_arm.max(radii.forearm) + safety;
    let mut set = ArcSet::full();
    for plane in planes {
        set = set.intersection(&plane_arc(circle, plane, elbow_margin));
        if set.is_empty() {
            break;
        }
    }
    Ok(PlaneArcs::Arcs(set))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::forward::{arm_points, forward_kinematics};
    use crate::kinematics::{IkTarget, elbow_circle};
    use crate::math::{JointVector, PI};
    use crate::robot::{PRESET_NAMES, preset};
    use crate::testing::Rng;

    /// |constraint| at a returned boundary angle, metres.
    const BOUNDARY_TOL: Real = 1e-9;
    /// How far a sample inside a returned arc may be on the unsafe side, metres (rounding).
    const INSIDE_TOL: Real = 1e-12;
    /// A safe sample may lie outside the returned set only this close to it, radians.
    const MISSED_TOL: Real = 1e-9;
    const SAMPLES: usize = 100_000;

    /// Checks a returned set against dense samples of `clearance(α)` (metres, ≥ 0 is safe).
    /// Returns how many samples were inside the set, so callers can make sure a case is
    /// non-trivial.
    fn check_against_samples(set: &ArcSet, clearance: &dyn Fn(Real) -> Real, what: &str) -> usize {
        for (s, e) in set.arcs() {
            if set.is_full() {
                break;
            }
            for b in [s, e] {
                let g = clearance(b);
                assert!(
                    g.abs() < BOUNDARY_TOL,
                    "{what}: boundary {b} has clearance {g}"
                );
            }
        }
        let mut inside = 0;
        for k in 0..SAMPLES {
            let alpha = -PI + 2.0 * PI * (k as Real + 0.5) / SAMPLES as Real;
            let g = clearance(alpha);
            if set.contains_within(alpha, 0.0) {
                inside += 1;
                assert!(
                    g >= -INSIDE_TOL,
                    "{what}: α = {alpha} in the set but clearance {g}"
                );
            } else if g >= 0.0 {
                let d = set.distance(alpha).unwrap_or(Real::INFINITY);
                assert!(
                    d <= MISSED_TOL,
                    "{what}: safe α = {alpha} ({g}) is {d} rad from the set"
                );
            }
        }
        inside
    }

    /// A unit normal mostly in the plane of the circle, so that the plane can cut the circle
    /// while the shoulder and wrist (on its axis) stay clear.
    fn in_circle_plane(rng: &mut Rng, circle: &ElbowCircle) -> Vec3 {
        let phi = rng.range(-PI, PI);
        (circle.x * phi.cos() + circle.y * phi.sin() + circle.z * rng.range(-0.2, 0.2)).normalize()
    }

    fn random_q(rng: &mut Rng, model: &ArmModel) -> JointVector {
        JointVector::from_fn(|i, _| rng.range(model.lower()[i], model.upper()[i]))
    }

    #[test]
    fn plane_constructors_validate_and_orient() {
        let p = Plane::new(Vec3::new(0.0, 0.0, 2.0), -1.0).unwrap();
        assert_eq!(*p.normal(), Vec3::z());
        assert_eq!(p.offset(), -0.5);
        assert!(matches!(
            Plane::new(Vec3::zeros(), 1.0),
            Err(PlaneError::ZeroNormal { .. })
        ));
        assert!(matches!(
            Plane::new(Vec3::new(Real::NAN, 0.0, 1.0), 1.0),
            Err(PlaneError::NotFinite("normal"))
        ));
        let (a, b, c) = (
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        );
        // The base (origin) is on the side x + y + z < 1, so the safe normal points to it.
        let q = Plane::from_points_base_side(a, b, c).unwrap();
        assert!((q.normal() + Vec3::new(1.0, 1.0, 1.0).normalize()).norm() < 1e-15);
        assert!(q.signed_distance(&Vec3::zeros()) > 0.0);
        let far = Plane::from_points(a, b, c, Vec3::new(1.0, 1.0, 1.0)).unwrap();
        assert!((far.normal() - Vec3::new(1.0, 1.0, 1.0).normalize()).norm() < 1e-15);
        // A plane through the base origin: Cramer's rule (the paper's) divides by zero here.
        let through = |s| Plane::from_points(Vec3::zeros(), Vec3::x(), Vec3::y(), s);
        assert!(matches!(
            Plane::from_points_base_side(Vec3::zeros(), Vec3::x(), Vec3::y()),
            Err(PlaneError::SafePointOnPlane { .. })
        ));
        assert_eq!(
            *through(Vec3::new(0.0, 0.0, -1.0)).unwrap().normal(),
            -Vec3::z()
        );
        assert!(matches!(
            Plane::from_points(a, a * 2.0, a * 3.0, Vec3::zeros()),
            Err(PlaneError::Collinear { .. })
        ));
        assert!(matches!(
            Plane::from_points(a, a, b, Vec3::zeros()),
            Err(PlaneError::Collinear { .. })
        ));
    }

    #[test]
    fn plane_arc_matches_dense_sampling_on_random_planes_and_poses() {
        let mut rng = Rng(7);
        let mut partial = 0;
        for name in PRESET_NAMES {
            let model = preset(name).unwrap();
            for case in 0..12 {
                let q = random_q(&mut rng, &model);
                let circle = elbow_circle(&model, &forward_kinematics(&model, &q)).unwrap();
                let n = rng.unit();
                // Put the plane near the circle so that most cases cut it.
                let shift = rng.range(-1.2, 1.2) * circle.radius;
                let plane = Plane::new(n * 3.0, -3.0 * (n.dot(&circle.center) + shift)).unwrap();
                let margin = rng.range(0.0, 0.1);
                let set = plane_arc(&circle, &plane, margin);
                let g = |alpha: Real| plane.signed_distance(&circle.point(alpha)) - margin;
                let inside = check_against_samples(&set, &g, &format!("{name} case {case}"));
                if inside > 0 && inside < SAMPLES {
                    partial += 1;
                }
            }
        }
        assert!(partial >= 18, "only {partial} cases cut the circle");
    }

    #[test]
    fn plane_arc_elbow_is_the_forward_kinematics_elbow() {
        // An independent path: the elbow from FK of the IK solution at each angle.
        let mut rng = Rng(11);
        for name in PRESET_NAMES {
            let model = preset(name).unwrap();
            // A pose whose circle is not tiny, so that the plane below cuts it.
            let (q, target) = loop {
                let q = random_q(&mut rng, &model);
                let pose = forward_kinematics(&model, &q);
                let target = IkTarget::new(&model, &pose).unwrap();
                if target.circle.radius > 0.1 {
                    break (q, target);
                }
            };
            let circle = target.circle;
            let n = in_circle_plane(&mut rng, &circle);
            let plane = Plane::new(n, -n.dot(&circle.center) + 0.3 * circle.radius).unwrap();
            let set = plane_arc(&circle, &plane, 0.02);
            assert!(
                !set.is_empty() && !set.is_full(),
                "{name}: pick a cutting plane"
            );
            let branch = crate::kinematics::Branch::of(&q);
            for k in 0..2000 {
                let alpha = -PI + 2.0 * PI * (k as Real + 0.25) / 2000.0;
                let sol = target.solve_branch(&model, alpha, branch);
                let e = arm_points(&model, &sol.q).elbow;
                let g = plane.signed_distance(&e) - 0.02;
                // 1e-9 m of IK round-trip error, then either side of the boundary.
                if g > 1e-9 {
                    assert!(set.contains(alpha), "{name}: α = {alpha}, g = {g}");
                } else if g < -1e-9 {
                    assert!(!set.contains(alpha), "{name}: α = {alpha}, g = {g}");
                }
            }
        }
    }

    #[test]
    fn degenerate_circles_and_tangent_planes() {
        let model = preset("iiwa14").unwrap();
        // Stretched arm straight up: radius 0, constraint independent of α.
        let circle = crate::kinematics::elbow::elbow_circle_at_wrist(
            &model,
            &Vec3::new(0.0, 0.0, model.d_bs() + model.d_se() + model.d_ew()),
        )
        .unwrap();
        assert_eq!(circle.radius, 0.0);
        let below = Plane::new(Vec3::z(), 0.0).unwrap();
        assert!(plane_arc(&circle, &below, 0.1).is_full());
        let above = Plane::new(-Vec3::z(), 0.2).unwrap();
        assert!(plane_arc(&circle, &above, 0.1).is_empty());
        // A plane tangent to the (margin-shifted) circle leaves a single point.
        let q = JointVector::from([0.2, 0.7, 0.1, -1.1, 0.3, 0.4, 0.0]);
        let circle = elbow_circle(&model, &forward_kinematics(&model, &q)).unwrap();
        let n = circle.x; // normal in the circle plane
        let plane = Plane::new(n, -n.dot(&circle.center) - circle.radius).unwrap();
        // Exactly tangent: rounding decides between the point and nothing.
        let set = plane_arc(&circle, &plane, 0.0);
        assert!(set.width() < 1e-6, "{set:?}");
        assert!(set.is_empty() || set.contains_within(0.0, 1e-6), "{set:?}");
        // Just inside: a narrow arc around α = 0, of width 2√(2ε/R) for a slack ε.
        let set = plane_arc(&circle, &plane, -1e-10);
        let want = 2.0 * (2.0 * 1e-10 / circle.radius).sqrt();
        assert!(
            (set.width() - want).abs() < 1e-3 * want,
            "{set:?} vs {want}"
        );
        assert!(set.contains(0.0), "{set:?}");
        let set = plane_arc(&circle, &plane, -1e-3);
        assert!(set.width() > 0.1 && set.contains(0.0));
        assert!(plane_arc(&circle, &plane, 1e-3).is_empty());
    }

    #[test]
    fn paper_planes_keep_the_elbow_in_front() {
        let model = preset("paper").unwrap();
        // 10x ± y + z + 200 = 0 in millimetres ⇔ (10, ±1, 1)·x + 0.2 = 0 in metres.
        let planes = [
            Plane::new(Vec3::new(10.0, 1.0, 1.0), 0.2).unwrap(),
            Plane::new(Vec3::new(10.0, -1.0, 1.0), 0.2).unwrap(),
        ];
        // The same planes from three points each, with the base as the safe side.
        for (p, sy) in planes.iter().zip([1.0, -1.0]) {
            let on = |y: Real, z: Real| Vec3::new((-0.2 - sy * y - z) / 10.0, y, z);
            let q = Plane::from_points_base_side(on(0.0, 0.0), on(1.0, 0.0), on(0.0, 1.0)).unwrap();
            assert!((q.normal() - p.normal()).norm() < 1e-12);
            assert!((q.offset() - p.offset()).abs() < 1e-12);
            assert!(p.signed_distance(&Vec3::zeros()) > 0.0);
            // 0.2 / ‖(10, 1, 1)‖ metres from the base.
            assert!((p.offset() - 0.2 / (102.0 as Real).sqrt()).abs() < 1e-15);
        }
        // A target in front of the robot: the elbow may not swing behind the planes.
        let q = JointVector::from([0.0, 0.9, 0.0, -1.4, 0.0, 0.8, 0.0]);
        let pose = forward_kinematics(&model, &q);
        let circle = elbow_circle(&model, &pose).unwrap();
        // The planes pass (0.3 + 0.2)/√102 ≈ 0.0495 m from the shoulder: with the preset's
        // 0.03 m upper-arm capsule and 0.03 m of safety the shoulder is too close, no elbow
        // angle can fix that, and the outcome says so (with 0.01 m it is clear; see below).
        assert_eq!(model.link_radii().upper_arm, 0.03);
        let clear =
            plane_safe_arcs(&model, &circle, pose.translation.vector, &planes, 0.01).unwrap();
        assert!(matches!(clear, PlaneArcs::Arcs(_)), "{clear:?}");
        let out = plane_safe_arcs(&model, &circle, pose.translation.vector, &planes, 0.03).unwrap();
        let PlaneArcs::FixedPointUnsafe(v) = out else {
            panic!("the shoulder capsule crosses the paper's planes: {out:?}")
        };
        assert_eq!(v.len(), 2);
        assert!(
            v.iter()
                .all(|x| x.point == FixedPoint::Shoulder && x.distance < x.required)
        );
        assert_eq!((v[0].plane, v[1].plane), (0, 1));
        // The elbow arcs themselves, with the capsule radius and 1 cm of safety.
        let margin = 0.05 + 0.01;
        let set = planes.iter().fold(ArcSet::full(), |s, p| {
            s.intersection(&plane_arc(&circle, p, margin))
        });
        assert!(!set.is_empty() && !set.is_full(), "{set:?}");
        // The elbow furthest behind the robot is cut off, the one furthest in front is not.
        let by_x = |alpha: &Real| circle.point(*alpha).x;
        let alphas: Vec<Real> = (0..3600).map(|k| -PI + k as Real * PI / 1800.0).collect();
        let back = alphas
            .iter()
            .copied()
            .min_by(|a, b| by_x(a).total_cmp(&by_x(b)))
            .unwrap();
        let front = alphas
            .iter()
            .copied()
            .max_by(|a, b| by_x(a).total_cmp(&by_x(b)))
            .unwrap();
        assert!(!set.contains(back) && set.contains(front), "{set:?}");
        let g = |alpha: Real| {
            planes
                .iter()
                .map(|p| p.signed_distance(&circle.point(alpha)) - margin)
                .fold(Real::INFINITY, Real::min)
        };
        check_against_samples(&set, &g, "paper planes");
    }

    #[test]
    fn plane_safe_arcs_reports_fixed_points_and_intersects_the_rest() {
        let mut rng = Rng(23);
        let (mut blocked, mut cut) = (0, 0);
        for name in PRESET_NAMES {
            let model = preset(name).unwrap();
            let radii = *model.link_radii();
            for case in 0..10 {
                let q = random_q(&mut rng, &model);
                let pose = forward_kinematics(&model, &q);
                let circle = elbow_circle(&model, &pose).unwrap();
                let tool = pose.translation.vector;
                let planes: Vec<Plane> = (0..2)
                    .map(|_| {
                        let n = in_circle_plane(&mut rng, &circle);
                        let d =
                            -n.dot(&circle.center) + rng.range(-0.05, 0.8) * circle.radius + 0.1;
                        Plane::new(n, d).unwrap()
                    })
                    .collect();
                let safety = rng.range(0.0, 0.03);
                let out = plane_safe_arcs(&model, &circle, tool, &planes, safety).unwrap();
                let need = [
                    (circle.shoulder, radii.upper_arm + safety),
                    (circle.wrist, radii.forearm.max(radii.hand) + safety),
                    (tool, radii.hand + safety),
                ];
                let any_bad = planes
                    .iter()
                    .any(|p| need.iter().any(|(x, m)| p.signed_distance(x) < *m));
                match out {
                    PlaneArcs::FixedPointUnsafe(v) => {
                        blocked += 1;
                        assert!(any_bad);
                        for viol in &v {
                            let k = match viol.point {
                                FixedPoint::Shoulder => 0,
                                FixedPoint::Wrist => 1,
                                FixedPoint::Tool => 2,
                            };
                            let (x, m) = need[k];
                            let dist = planes[viol.plane].signed_distance(&x);
                            assert!(dist < m && dist == viol.distance && m == viol.required);
                        }
                    }
                    PlaneArcs::Arcs(set) => {
                        assert!(!any_bad, "{name} {case}: a fixed point is unsafe");
                        let margin = radii.upper_arm.max(radii.forearm) + safety;
                        let g = |alpha: Real| {
                            planes
                                .iter()
                                .map(|p| p.signed_distance(&circle.point(alpha)) - margin)
                                .fold(Real::INFINITY, Real::min)
                        };
                        let inside = check_against_samples(&set, &g, &format!("{name} {case}"));
                        if inside > 0 && inside < SAMPLES {
                            cut += 1;
                        }
                    }
                }
            }
        }
        assert!(
            blocked >= 2 && cut >= 5,
            "blocked {blocked}, cut {cut}: weak test inputs"
        );
        let model = preset("iiwa7").unwrap();
        let circle = elbow_circle(
            &model,
            &forward_kinematics(
                &model,
                &JointVector::from([0.0, 0.5, 0.0, -1.0, 0.0, 0.5, 0.0]),
            ),
        )
        .unwrap();
        assert_eq!(
            plane_safe_arcs(&model, &circle, Vec3::zeros(), &[], -1.0),
            Err(PlaneError::Safety(-1.0))
        );
        assert_eq!(
            plane_safe_arcs(&model, &circle, Vec3::zeros(), &[], 0.0),
            Ok(PlaneArcs::Arcs(ArcSet::full()))
        );
    }

    #[test]
    fn normalising_is_idempotent_bit_for_bit() {
        let mut rng = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as Real / (1u64 << 53) as Real * 2.0 - 1.0
        };
        for _ in 0..10_000 {
            let n = Vec3::new(next(), next(), next()) * 7.0;
            if n.norm() < 1e-3 {
                continue;
            }
            let once = Plane::new(n, next()).unwrap();
            let twice = Plane::new(*once.normal(), once.offset()).unwrap();
            assert_eq!(once, twice);
            assert!((once.normal().norm() - 1.0).abs() < 1e-15);
        }
    }
}
