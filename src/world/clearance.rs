//! Signed clearance between the arm's link capsules and the obstacles of a [`Scene`], and its
//! derivative in the elbow angle α.
//!
//! **Links.** Three capsules in the world frame: the upper arm S–E (radius `upper_arm`), the
//! forearm E–W (`forearm`) and the hand W–T, T the tool point (`hand`). A point of a link's core
//! segment is `p(t) = a + t (b − a)`, `t ∈ [0, 1]`, from the first named point.
//!
//! **Signed clearance** of a link–obstacle pair: the Euclidean distance between the capsule and
//! the obstacle when they are apart, and minus the penetration depth (the length of the
//! shortest translation that separates them) when they overlap. For a capsule of core `σ` and
//! radius `r` it is `sd(σ, obstacle) − r`, which gives the analytic paths:
//! - ball (centre c, radius ρ): `‖p* − c‖ − ρ − r`, p* the point of σ nearest c;
//! - capsule (core σ', radius ρ): `dist(σ, σ') − ρ − r`, segment–segment closest points;
//! - half-space (unit outward normal n, solid `n·x ≤ d`): `min(n·a − d, n·b − d) − r`; the
//!   signed distance to a plane is affine along the segment, so its minimum is at an end;
//! - cuboid, cylinder with the core outside: `min_t ‖p(t) − π(p(t))‖ − r`, π the exact
//!   closed-form nearest point of the solid; the distance to a convex set is convex along a
//!   line, so a golden-section search on `t ∈ [0, 1]` finds the minimum;
//! - triangle mesh: the exact segment–triangle distance to the nearest triangle, found by a
//!   best-first search of the mesh's box tree pruned by the best distance so far and by the
//!   influence distance (plus r), so its cost grows with the triangles near the link, not with
//!   the mesh; inside a closed mesh it is negative ([`mesh`](mod@crate::world::mesh)). A
//!   caller that queries the same links again and again (a resolver session) keeps
//!   [`NearestHints`]: each search then starts from the distance to the triangle that was
//!   nearest last time, which changes the work, never the answer;
//! - point cloud (balls of radius ρ about points c_i): `min_i ‖p*_i − c_i‖ − ρ − r`, by the same
//!   search over the cloud's box tree;
//! - convex hull, and a cuboid or cylinder with the core touching or inside: parry3d-f64
//!   `contact` (GJK, EPA when penetrating) between the obstacle — *first*, as parry's
//!   contact normals need — and the link's core segment, with the influence distance (plus r) as the
//!   prediction distance.
//!
//! **Influence.** A pair is reported iff its clearance is ≤ the influence distance. Pairs whose
//! world AABBs (the AABB distance is a lower bound on the true distance) are farther apart
//! than the influence are skipped without a narrow-phase query and
//! counted as *beyond influence*, as are pairs whose exact clearance exceeds it. Skipping
//! therefore never changes the value of a reported pair nor the minimum over reported pairs.
//!
//! **Slope.** With `n` the unit separation normal at the closest points (world frame, pointing
//! from the obstacle to the link) and `p` the closest point on the link's core segment, the
//! envelope theorem gives `dc/dα = n · dp/dα` wherever the closest points are unique. The elbow
//! moves as `dE/dα = R_wb · R (−sin α x_E + cos α y_E)` (base circle rotated to the world by
//! `world_from_base`); S, W and T do not move with α, so the upper-arm point at `t` moves by
//! `t · dE/dα`, the forearm point by `(1 − t) · dE/dα` and the hand not at all.
//!
//! **Edge cases.** Where the closest points are not unique (a segment parallel to a half-space
//! or to a capsule core, a link core crossing a ball centre or another core) the reported
//! normal and slope are one valid choice (a one-sided derivative). When the normal is
//! undefined it is reported as zero, and so is the slope (a core touching or crossing a mesh
//! triangle: clearance −r, normal zero).

use parry3d_f64::math::Pose as PPose;
use parry3d_f64::query;
use parry3d_f64::shape::{Segment as PSegment, SharedShape};
use smallvec::SmallVec;

use crate::kinematics::ElbowCircle;
use crate::math::{Real, Vec3};
use crate::robot::ArmModel;
use crate::world::bvh::PRUNE_SLACK;
use crate::world::scene::{Prepared, Scene, WorldAabb, from_parry_vector, to_parry_vector};

/// Squared length (m²) below which a segment is treated as a point, and a distance (m) below
/// which a separation direction is taken as undefined.
pub const DEGENERATE_TOL: Real = 1e-12;

/// How many pairs a [`ClearanceReport`] or [`SlopeReport`] holds without a heap allocation.
pub const INLINE_PAIRS: usize = 16;

/// One link of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Link {
    /// Shoulder S to elbow E.
    UpperArm,
    /// Elbow E to wrist W.
    Forearm,
    /// Wrist W to the tool point.
    Hand,
}

impl Link {
    /// The three links in order.
    pub const ALL: [Link; 3] = [Link::UpperArm, Link::Forearm, Link::Hand];

    /// 0, 1, 2 in the order of [`Link::ALL`].
    #[inline]
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A capsule in the world frame: the core segment `a`–`b` swept by a ball of `radius`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkCapsule {
    /// First end of the core segment (`t = 0`), world frame, metres.
    pub a: Vec3,
    /// Second end of the core segment (`t = 1`), world frame, metres.
    pub b: Vec3,
    /// Radius, metres.
    pub radius: Real,
}

impl LinkCapsule {
    /// The core point at parameter `t` (world frame, metres).
    #[inline]
    pub fn point_at(&self, t: Real) -> Vec3 {
        self.a + (self.b - self.a) * t
    }

    /// The world AABB of the capsule, metres.
    #[inline]
    pub fn aabb(&self) -> WorldAabb {
        WorldAabb {
            mins: self.a.inf(&self.b).add_scalar(-self.radius),
            maxs: self.a.sup(&self.b).add_scalar(self.radius),
        }
    }
}

/// The arm's three link capsules, world frame, indexed by [`Link::index`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkCapsules {
    /// Upper arm, forearm, hand.
    pub links: [LinkCapsule; 3],
}

impl LinkCapsules {
    /// The capsules through shoulder S, elbow E, wrist W and tool point T given in the **base**
    /// frame (metres), mapped to the world with `model.world_from_base()`, with the model's
    /// link radii.
    pub fn from_points(
        model: &ArmModel,
        s_base: &Vec3,
        e_base: &Vec3,
        w_base: &Vec3,
        tool_base: &Vec3,
    ) -> Self {
        let wb = model.world_from_base();
        let to_world = |p: &Vec3| wb.rotation * p + wb.translation.vector;
        let (s, e, w, t) = (
            to_world(s_base),
            to_world(e_base),
            to_world(w_base),
            to_world(tool_base),
        );
        let r = model.link_radii();
        LinkCapsules {
            links: [
                LinkCapsule {
                    a: s,
                    b: e,
                    radius: r.upper_arm,
                },
                LinkCapsule {
                    a: e,
                    b: w,
                    radius: r.forearm,
                },
                LinkCapsule {
                    a: w,
                    b: t,
                    radius: r.hand,
                },
            ],
        }
    }

    /// The capsule of `link`.
    #[inline]
    pub fn get(&self, link: Link) -> &LinkCapsule {
        &self.links[link.index()]
    }
}

/// The clearance of one link–obstacle pair within influence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairClearance {
    /// Which link.
    pub link: Link,
    /// The obstacle's index in the scene.
    pub obstacle: usize,
    /// Signed clearance, metres: distance when apart, minus the penetration depth when
    /// overlapping.
    pub value: Real,
    /// Unit separation normal, world frame, from the obstacle towards the link (moving the
    /// link along it increases the clearance); zero when undefined.
    pub normal: Vec3,
    /// The closest point on the link's core segment, world frame, metres.
    pub point: Vec3,
    /// Its segment parameter in [0, 1] (0 at the link's first point).
    pub t: Real,
}

/// A pair's clearance with its derivative in the elbow angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairSlope {
    /// The clearance at α.
    pub clearance: PairClearance,
    /// `d(value)/dα`, metres per radian.
    pub slope: Real,
}

/// What [`clearance_into`] found beside the pairs it wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceSummary {
    /// The pair of least clearance among those within influence (ties: the first in link then
    /// obstacle order); `None` when every pair is beyond influence.
    pub min: Option<PairClearance>,
    /// How many link–obstacle pairs were beyond influence (AABB-skipped or farther).
    pub beyond_influence: usize,
}

/// Obstacles (the first, by scene index) whose nearest primitive a [`NearestHints`] keeps.
pub const HINTED_OBSTACLES: usize = 32;

/// Per link and obstacle, the primitive (a mesh's triangle, a cloud's point, by its index in
/// the obstacle's tree order) that was nearest the link at the last query: the next query of
/// the same pair measures it first and starts its search from that distance, an upper bound
/// that prunes most of the tree from the root when the link has moved little.
///
/// A hint is only a starting bound: any value gives the same answer (a stale one, after the
/// world changed, merely prunes less; one out of range is ignored). Kept by a caller across
/// queries (a resolver keeps one per session); [`NearestHints::default`] knows nothing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NearestHints {
    primitive: [[u32; HINTED_OBSTACLES]; 3],
}

impl Default for NearestHints {
    fn default() -> Self {
        NearestHints {
            primitive: [[u32::MAX; HINTED_OBSTACLES]; 3],
        }
    }
}

impl NearestHints {
    /// The hint of `link` for obstacle `obstacle`; a throw-away slot beyond
    /// [`HINTED_OBSTACLES`].
    #[inline]
    fn slot<'a>(&'a mut self, link: Link, obstacle: usize, spare: &'a mut u32) -> &'a mut u32 {
        match self.primitive[link.index()].get_mut(obstacle) {
            Some(h) => h,
            None => {
                *spare = u32::MAX;
                spare
            }
        }
    }
}

/// All pairs within influence, with the minimum.
#[derive(Debug, Clone, PartialEq)]
pub struct ClearanceReport {
    /// Pairs with clearance ≤ influence, in link then obstacle order.
    pub pairs: SmallVec<[PairClearance; INLINE_PAIRS]>,
    /// The minimum and the count of pairs beyond influence.
    pub summary: ClearanceSummary,
}

/// All pairs within influence with their α-slopes, with the minimum.
#[derive(Debug, Clone, PartialEq)]
pub struct SlopeReport {
    /// Pairs with clearance ≤ influence, in link then obstacle order.
    pub pairs: SmallVec<[PairSlope; INLINE_PAIRS]>,
    /// The pair of least clearance, with its slope; `None` when all are beyond influence.
    pub min: Option<PairSlope>,
    /// How many pairs were beyond influence.
    pub beyond_influence: usize,
}

/// A NaN influence means "everything" (the conservative reading); negative means 0.
#[inline]
fn sanitise_influence(influence: Real) -> Real {
    if influence.is_nan() {
        Real::INFINITY
    } else {
        influence.max(0.0)
    }
}

/// The signed clearance of every link–obstacle pair within `influence` (metres), written to
/// `out` (appended, not cleared; pass a reused `Vec` or `SmallVec` to avoid allocating).
///
/// `influence` may be `Real::INFINITY` (every pair is reported); NaN is read as infinity and a
/// negative value as 0.
pub fn clearance_into<E: Extend<PairClearance>>(
    scene: &Scene,
    links: &LinkCapsules,
    influence: Real,
    out: &mut E,
) -> ClearanceSummary {
    links_clearance_into(scene, links, &Link::ALL, influence, out)
}

/// [`clearance_into`] for the links in `which` only (e.g. the hand, which does not move with
/// the elbow angle and is checked once per pose).
pub fn links_clearance_into<E: Extend<PairClearance>>(
    scene: &Scene,
    links: &LinkCapsules,
    which: &[Link],
    influence: Real,
    out: &mut E,
) -> ClearanceSummary {
    let mut hints = NearestHints::default();
    hinted_clearance_into(scene, links, which, influence, &mut hints, out)
}

/// [`links_clearance_into`] with each mesh and cloud search started from the pair's hint in
/// `hints`, which it updates: the same pairs and values, found with less work when the links
/// are near where they were at the hints' last query.
pub fn hinted_clearance_into<E: Extend<PairClearance>>(
    scene: &Scene,
    links: &LinkCapsules,
    which: &[Link],
    influence: Real,
    hints: &mut NearestHints,
    out: &mut E,
) -> ClearanceSummary {
    let influence = sanitise_influence(influence);
    let mut min: Option<PairClearance> = None;
    let mut beyond_influence = 0;
    let mut spare = u32::MAX;
    for &link in which {
        let capsule = links.get(link);
        let link_box = capsule.aabb();
        for (obstacle, entry) in scene.entries().iter().enumerate() {
            let gap = link_box.distance(&entry.aabb);
            let hit = if gap > influence {
                None
            } else {
                let hint = hints.slot(link, obstacle, &mut spare);
                pair_clearance(
                    &entry.prepared,
                    &entry.aabb,
                    capsule,
                    &link_box,
                    influence,
                    hint,
                )
            };
            match hit {
                Some(h) if h.value <= influence => {
                    let pc = h.pair(link, obstacle, capsule);
                    if min.is_none_or(|m| pc.value < m.value) {
                        min = Some(pc);
                    }
                    out.extend(std::iter::once(pc));
                }
                _ => beyond_influence += 1,
            }
        }
    }
    ClearanceSummary {
        min,
        beyond_influence,
    }
}

/// The pair of least clearance over every link and obstacle (no influence cut-off; ties: the
/// first in link then obstacle order, as [`clearance_into`]), `None` without obstacles.
///
/// The same minimum as [`clearance_into`] with an infinite influence, for less work: the
/// hinted primitives of `hints` first give an upper bound on the minimum, and every pair is
/// then searched only below the least clearance known so far (a pair above it cannot be
/// the minimum). `hints` is updated as by [`hinted_clearance_into`].
pub fn min_clearance(
    scene: &Scene,
    links: &LinkCapsules,
    hints: &mut NearestHints,
) -> Option<PairClearance> {
    if scene.is_empty() {
        return None;
    }
    let mut spare = u32::MAX;
    // An upper bound on every pair's clearance is one on the minimum: the distance to any
    // one triangle or ball bounds a mesh's or cloud's, inside a closed mesh too.
    let mut bound = Real::INFINITY;
    for link in Link::ALL {
        let capsule = links.get(link);
        for (obstacle, entry) in scene.entries().iter().enumerate() {
            let hint = *hints.slot(link, obstacle, &mut spare);
            let d = match &entry.prepared {
                Prepared::Mesh(m) => m.distance_to(&capsule.a, &capsule.b, hint),
                Prepared::Cloud(c) => c.distance_to(&capsule.a, &capsule.b, hint),
                _ => None,
            };
            if let Some(d) = d {
                bound = bound.min(d - capsule.radius);
            }
        }
    }
    let mut min: Option<PairClearance> = None;
    for link in Link::ALL {
        let capsule = links.get(link);
        let link_box = capsule.aabb();
        for (obstacle, entry) in scene.entries().iter().enumerate() {
            // The bound is widened by the search slack: a pair's search reproduces the bound it
            // came from only to rounding, and ties with it must be kept (the first minimal pair
            // is the one reported).
            let reach = bound + PRUNE_SLACK;
            // The boxes' distance bounds a pair's clearance from below only when they are
            // apart: boxes that meet hold pairs of any depth, which a negative bound (a
            // penetration found already) must still search.
            if link_box.distance(&entry.aabb) > reach.max(0.0) {
                continue;
            }
            let hint = hints.slot(link, obstacle, &mut spare);
            let Some(h) = pair_clearance(
                &entry.prepared,
                &entry.aabb,
                capsule,
                &link_box,
                reach,
                hint,
            ) else {
                continue;
            };
            if h.value <= reach && min.is_none_or(|m| h.value < m.value) {
                bound = h.value;
                min = Some(h.pair(link, obstacle, capsule));
            }
        }
    }
    if min.is_none() {
        // Not reachable (the bound is some pair's clearance, and that pair is searched above
        // it), but an empty answer would read as "no obstacle": measure everything instead.
        return links_clearance_into(scene, links, &Link::ALL, Real::INFINITY, &mut NoPairs).min;
    }
    min
}

/// A sink that keeps no pairs.
struct NoPairs;

impl Extend<PairClearance> for NoPairs {
    fn extend<I: IntoIterator<Item = PairClearance>>(&mut self, _: I) {}
}

/// The signed clearance of every link–obstacle pair within `influence` (metres), as
/// [`clearance_into`]; no heap allocation for up to [`INLINE_PAIRS`] pairs within influence.
///
/// # Examples
/// ```
/// use elbowroom::math::{Pose, Vec3};
/// use elbowroom::robot::preset;
/// use elbowroom::world::{LinkCapsules, Link, Obstacle, ObstacleShape, Scene, clearance};
/// let model = preset("paper").unwrap();
/// let mut scene = Scene::new();
/// // A ball 0.5 m to the side of the shoulder.
/// let s = model.shoulder();
/// let ball = Pose::translation(s.x, s.y + 0.5, s.z);
/// scene.add(Obstacle::new("ball", ObstacleShape::Ball { radius: 0.1 }, ball)).unwrap();
/// let e = s + Vec3::new(0.3, 0.0, 0.0);
/// let w = e + Vec3::new(0.3, 0.0, 0.0);
/// let links = LinkCapsules::from_points(&model, &s, &e, &w, &(w + Vec3::new(0.1, 0.0, 0.0)));
/// let report = clearance(&scene, &links, 1.0);
/// let min = report.summary.min.unwrap();
/// assert_eq!((min.link, min.obstacle), (Link::UpperArm, 0));
/// let expected = 0.5 - 0.1 - model.link_radii().upper_arm;
/// assert!((min.value - expected).abs() < 1e-12);
/// ```
pub fn clearance(scene: &Scene, links: &LinkCapsules, influence: Real) -> ClearanceReport {
    let mut pairs = SmallVec::new();
    let summary = clearance_into(scene, links, influence, &mut pairs);
    ClearanceReport { pairs, summary }
}

/// `dE/dα` in the world frame, metres per radian.
#[inline]
pub fn elbow_velocity_world(model: &ArmModel, circle: &ElbowCircle, alpha: Real) -> Vec3 {
    let (s, c) = alpha.sin_cos();
    model.world_from_base().rotation * ((circle.y * c - circle.x * s) * circle.radius)
}

/// The α-slope of one pair, given `dE/dα` in the world frame.
#[inline]
pub fn pair_slope(pair: &PairClearance, elbow_velocity_world: &Vec3) -> Real {
    let weight = match pair.link {
        Link::UpperArm => pair.t,
        Link::Forearm => 1.0 - pair.t,
        Link::Hand => 0.0,
    };
    weight * pair.normal.dot(elbow_velocity_world)
}

/// The clearance of every pair within `influence` at elbow angle `alpha` (radians) and its
/// derivative in α, written to `out` (appended). S and W come from `circle` (base frame),
/// E = `circle.point(alpha)`, and `tool_base` is the tool point T (base frame, metres), fixed
/// for the pose.
///
/// Returns the minimum pair (with its slope) and the count beyond influence.
pub fn clearance_and_slope_into<E: Extend<PairSlope>>(
    scene: &Scene,
    model: &ArmModel,
    circle: &ElbowCircle,
    alpha: Real,
    tool_base: &Vec3,
    influence: Real,
    out: &mut E,
) -> (Option<PairSlope>, usize) {
    hinted_clearance_and_slope_into(
        scene,
        model,
        circle,
        alpha,
        tool_base,
        &Link::ALL,
        influence,
        &mut NearestHints::default(),
        out,
    )
}

/// [`clearance_and_slope_into`] for the links in `which` only (the resolver's rows leave out
/// the hand, whose clearance does not depend on α), with the searches started from, and
/// updating, `hints` (see [`hinted_clearance_into`]).
#[allow(clippy::too_many_arguments)]
pub fn hinted_clearance_and_slope_into<E: Extend<PairSlope>>(
    scene: &Scene,
    model: &ArmModel,
    circle: &ElbowCircle,
    alpha: Real,
    tool_base: &Vec3,
    which: &[Link],
    influence: Real,
    hints: &mut NearestHints,
    out: &mut E,
) -> (Option<PairSlope>, usize) {
    let e = circle.point(alpha);
    let links = LinkCapsules::from_points(model, &circle.shoulder, &e, &circle.wrist, tool_base);
    let de = elbow_velocity_world(model, circle, alpha);
    let with_slope = |p: PairClearance| PairSlope {
        clearance: p,
        slope: pair_slope(&p, &de),
    };
    let mut sink = SlopeSink {
        out,
        with_slope: &with_slope,
    };
    let summary = hinted_clearance_into(scene, &links, which, influence, hints, &mut sink);
    (summary.min.map(with_slope), summary.beyond_influence)
}

/// Adapts an `Extend<PairSlope>` to `Extend<PairClearance>` by attaching slopes.
struct SlopeSink<'a, E, F> {
    out: &'a mut E,
    with_slope: &'a F,
}

impl<E: Extend<PairSlope>, F: Fn(PairClearance) -> PairSlope> Extend<PairClearance>
    for SlopeSink<'_, E, F>
{
    fn extend<I: IntoIterator<Item = PairClearance>>(&mut self, iter: I) {
        self.out.extend(iter.into_iter().map(self.with_slope));
    }
}

/// [`clearance_and_slope_into`] into a [`SlopeReport`]: per pair within `influence` the
/// clearance (metres) and `d(clearance)/dα` (metres per radian) at `alpha`, for the resolver's
/// linearisation `c(α + δ) ≈ value + slope · δ`.
pub fn clearance_and_slope(
    scene: &Scene,
    model: &ArmModel,
    circle: &ElbowCircle,
    alpha: Real,
    tool_base: &Vec3,
    influence: Real,
) -> SlopeReport {
    let mut pairs = SmallVec::new();
    let (min, beyond_influence) = clearance_and_slope_into(
        scene, model, circle, alpha, tool_base, influence, &mut pairs,
    );
    SlopeReport {
        pairs,
        min,
        beyond_influence,
    }
}

/// The narrow-phase result for one pair.
#[derive(Debug, Clone, Copy)]
struct Hit {
    value: Real,
    normal: Vec3,
    t: Real,
}

impl Hit {
    /// The hit as the clearance of the pair (`link`, `obstacle`), its point on `capsule`'s core.
    fn pair(&self, link: Link, obstacle: usize, capsule: &LinkCapsule) -> PairClearance {
        PairClearance {
            link,
            obstacle,
            value: self.value,
            normal: self.normal,
            point: capsule.point_at(self.t),
            t: self.t,
        }
    }
}

/// Some unit vector perpendicular to `d` (or z if `d` is zero).
fn any_perpendicular(d: &Vec3) -> Vec3 {
    let other = if d.x.abs() < 0.6 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let p = d.cross(&other);
    let n = p.norm();
    if n > DEGENERATE_TOL { p / n } else { Vec3::z() }
}

/// The parameter of the point of segment `a`–`b` nearest `c`, in [0, 1].
#[inline]
fn closest_on_segment(a: &Vec3, b: &Vec3, c: &Vec3) -> Real {
    let d = b - a;
    let dd = d.norm_squared();
    if dd <= DEGENERATE_TOL {
        0.0
    } else {
        ((c - a).dot(&d) / dd).clamp(0.0, 1.0)
    }
}

/// Parameters `(s, t)` of the closest points of segments `p1 + s (q1 − p1)` and
/// `p2 + t (q2 − p2)`, each in [0, 1]: minimise over `s` the distance from the first segment to
/// the second, handling point-like and parallel segments (for parallel ones `s = 0` unless
/// clamping of `t` moves it, which is one of the closest pairs).
pub(crate) fn closest_segment_segment(p1: &Vec3, q1: &Vec3, p2: &Vec3, q2: &Vec3) -> (Real, Real) {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    if a <= DEGENERATE_TOL && e <= DEGENERATE_TOL {
        return (0.0, 0.0);
    }
    if a <= DEGENERATE_TOL {
        return (0.0, (f / e).clamp(0.0, 1.0));
    }
    let c = d1.dot(&r);
    if e <= DEGENERATE_TOL {
        return ((-c / a).clamp(0.0, 1.0), 0.0);
    }
    let b = d1.dot(&d2);
    // a e − b² = |d1 × d2|², relative to a e it is sin² of the angle between the segments.
    let denom = a * e - b * b;
    let mut s = if denom > 1e-14 * a * e {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    (s, t)
}

/// Unit `v / |v|`, or `fallback()` when `|v|` is below [`DEGENERATE_TOL`]; also returns `|v|`.
#[inline]
fn direction_or(v: Vec3, fallback: impl FnOnce() -> Vec3) -> (Vec3, Real) {
    let n = v.norm();
    if n > DEGENERATE_TOL {
        (v / n, n)
    } else {
        (fallback(), n)
    }
}

/// The narrow phase for one pair; `None` when the clearance is certainly above `influence`.
fn pair_clearance(
    prepared: &Prepared,
    obstacle_box: &WorldAabb,
    link: &LinkCapsule,
    link_box: &WorldAabb,
    influence: Real,
    hint: &mut u32,
) -> Option<Hit> {
    match prepared {
        Prepared::Ball { center, radius } => {
            let t = closest_on_segment(&link.a, &link.b, center);
            let (normal, d) = direction_or(link.point_at(t) - center, || {
                any_perpendicular(&(link.b - link.a))
            });
            Some(Hit {
                value: d - radius - link.radius,
                normal,
                t,
            })
        }
        Prepared::Capsule { a, b, radius } => {
            let (t, u) = closest_segment_segment(&link.a, &link.b, a, b);
            let q = a + (b - a) * u;
            let (normal, d) = direction_or(link.point_at(t) - q, || {
                let p = (link.b - link.a).cross(&(b - a));
                direction_or(p, || any_perpendicular(&(link.b - link.a))).0
            });
            Some(Hit {
                value: d - radius - link.radius,
                normal,
                t,
            })
        }
        Prepared::HalfSpace { normal, offset } => {
            let sa = normal.dot(&link.a) - offset;
            let sb = normal.dot(&link.b) - offset;
            let (t, s) = if sb < sa { (1.0, sb) } else { (0.0, sa) };
            Some(Hit {
                value: s - link.radius,
                normal: *normal,
                t,
            })
        }
        Prepared::Cylinder {
            center,
            axis,
            half_height,
            radius,
            shape,
            pose,
        } => {
            // Exact closed-form residual p − π(p) of the solid cylinder (a disc × an
            // interval, so the projection is the product of the projections), with the
            // axial and radial parts of p(t) affine in t and precomputed.
            let (va, vd) = (link.a - center, link.b - link.a);
            let (ha, hd) = (va.dot(axis), vd.dot(axis));
            let (ra, rd) = (va - axis * ha, vd - axis * hd);
            let residual = |t: Real| {
                let h = ha + t * hd;
                let radial = ra + rd * t;
                let rho = radial.norm();
                let outward = if rho > *radius {
                    radial * (1.0 - radius / rho)
                } else {
                    Vec3::zeros()
                };
                axis * (h - h.clamp(-half_height, *half_height)) + outward
            };
            convex_search(link, residual, |v| v).or_else(|| {
                // The core touches or enters the cylinder: penetration depth from EPA.
                general_clearance(shape, pose, obstacle_box, link, link_box, influence)
            })
        }
        Prepared::Cuboid {
            center,
            rotation,
            half_extents,
            shape,
            pose,
        } => {
            // Exact residual of the box: clamp in the box frame, where p(t) is affine in t.
            let la = rotation.tr_mul(&(link.a - center));
            let ld = rotation.tr_mul(&(link.b - link.a));
            let residual = |t: Real| {
                let l = la + ld * t;
                l.zip_map(half_extents, |x, h| x - x.clamp(-h, h))
            };
            convex_search(link, residual, |v| rotation * v)
                .or_else(|| general_clearance(shape, pose, obstacle_box, link, link_box, influence))
        }
        Prepared::Mesh(mesh) => {
            let hit = mesh.signed_distance(&link.a, &link.b, influence + link.radius, hint)?;
            Some(Hit {
                value: hit.distance - link.radius,
                normal: hit.normal,
                t: hit.t,
            })
        }
        Prepared::Cloud(cloud) => {
            let hit = cloud.nearest(&link.a, &link.b, influence + link.radius, hint)?;
            let (normal, _) = direction_or(link.point_at(hit.t) - hit.centre, || {
                any_perpendicular(&(link.b - link.a))
            });
            Some(Hit {
                value: hit.distance - link.radius,
                normal,
                t: hit.t,
            })
        }
        Prepared::General { shape, pose } => {
            general_clearance(shape, pose, obstacle_box, link, link_box, influence)
        }
    }
}

/// Core distance (m) below which [`convex_search`] hands over to EPA: the minimiser is
/// only found to ~[`GOLDEN_WIDTH`] in t, so closer than this the sign could be wrong.
const CONVEX_SEARCH_MIN_DISTANCE: Real = 1e-9;

/// Width of the bracket on t at which [`golden_section_min`] stops. The distance to a convex
/// set is C¹ outside it, so the value error at the minimum is ~f''·width², far below 1e-12 m.
const GOLDEN_WIDTH: Real = 1e-9;

/// Upper bound on golden-section iterations (0.618⁶⁰ ≈ 3e-13 < [`GOLDEN_WIDTH`]).
const GOLDEN_ITERATIONS: usize = 60;

/// The clearance of a link to a convex obstacle given the exact residual `p(t) − π(p(t))`
/// (π the nearest point of the obstacle) in some orthonormal frame, and the rotation of that
/// frame into the world; `None` when the core touches or enters the obstacle (a distance
/// gives no depth).
///
/// `f(t) = ‖residual(t)‖` is convex in t (the distance to a convex set along a line), so a
/// golden-section search finds its minimum. This is exact to rounding, where GJK on a curved
/// side stops ~1e-7 m short.
fn convex_search(
    link: &LinkCapsule,
    residual: impl Fn(Real) -> Vec3,
    to_world: impl Fn(Vec3) -> Vec3,
) -> Option<Hit> {
    let t = golden_section_min(|t| residual(t).norm_squared(), 0.0, 1.0);
    let r = residual(t);
    let d = r.norm();
    (d > CONVEX_SEARCH_MIN_DISTANCE).then(|| Hit {
        value: d - link.radius,
        normal: to_world(r / d),
        t,
    })
}

/// The minimiser in `[lo, hi]` of a convex (hence unimodal) function, by golden-section
/// search to a bracket of [`GOLDEN_WIDTH`], comparing the end points too so a minimum at an
/// end is exact.
fn golden_section_min(f: impl Fn(Real) -> Real, lo: Real, hi: Real) -> Real {
    let g = (5.0_f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (lo, hi);
    let mut x1 = b - g * (b - a);
    let mut x2 = a + g * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..GOLDEN_ITERATIONS {
        if b - a <= GOLDEN_WIDTH {
            break;
        }
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - g * (b - a);
            f1 = f(x1);
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + g * (b - a);
            f2 = f(x2);
        }
    }
    let mid = 0.5 * (a + b);
    let mut best = (f(mid), mid);
    for x in [lo, hi] {
        let fx = f(x);
        if fx < best.0 {
            best = (fx, x);
        }
    }
    best.1
}

/// parry's `contact` (GJK, EPA when penetrating) between the obstacle and the link's core
/// segment, minus the link radius.
fn general_clearance(
    shape: &SharedShape,
    pose: &PPose,
    obstacle_box: &WorldAabb,
    link: &LinkCapsule,
    link_box: &WorldAabb,
    influence: Real,
) -> Option<Hit> {
    // A finite prediction for parry: with infinite influence, any two points of the two boxes
    // are closer than their union's diagonal.
    let prediction = if influence.is_finite() {
        influence
    } else {
        let lo = obstacle_box.mins.inf(&link_box.mins);
        let hi = obstacle_box.maxs.sup(&link_box.maxs);
        (hi - lo).norm() + 1.0
    };
    // The core segment, not the capsule: GJK between polytopes (segment vs cuboid or hull)
    // terminates exactly, while a rounded support map converges slowly and stops ~1e-6 m
    // short. sd(capsule) = sd(core) − r for any convex obstacle.
    let core = PSegment::new(to_parry_vector(&link.a), to_parry_vector(&link.b));
    let identity = PPose::IDENTITY;
    // Obstacle first: point1/normal1 on the obstacle, point2 on the link (parry reports the
    // first shape's normal).
    match query::contact(
        pose,
        shape.as_ref(),
        &identity,
        &core,
        prediction + link.radius,
    ) {
        Ok(Some(c)) => {
            let (normal, _) = direction_or(from_parry_vector(c.normal1), Vec3::zeros);
            let t = closest_on_segment(&link.a, &link.b, &from_parry_vector(c.point2));
            Some(Hit {
                value: c.dist - link.radius,
                normal,
                t,
            })
        }
        // parry returns None both beyond the prediction and when EPA fails on an overlap; the
        // plain distance tells them apart, so an overlap is never reported as clear. The
        // normal is then unknown: zero.
        Ok(None) | Err(_) => match query::distance(pose, shape.as_ref(), &identity, &core) {
            // Exact when the cores are apart (d > 0); with the core touching or inside, −r
            // understates the depth but keeps the sign.
            Ok(d) if d.distance - link.radius <= influence => Some(Hit {
                value: d.distance - link.radius,
                normal: Vec3::zeros(),
                t: 0.5,
            }),
            Ok(_) => None,
            // Every shape the scene builds is supported; if one were not, be conservative.
            Err(_) => Some(Hit {
                value: -link.radius,
                normal: Vec3::zeros(),
                t: 0.5,
            }),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::{arm_points, base_from_tool, elbow_circle, forward_kinematics};
    use crate::math::{JointVector, PI, Pose, pose_from_xyz_rpy};
    use crate::robot::{ArmModel, ArmSpec, preset};
    use crate::world::scene::{Obstacle, ObstacleShape, to_parry_pose as ppose};
    use parry3d_f64::shape::{Capsule as PCapsule, HalfSpace as PHalfSpace};

    /// Agreement of closed forms with the analytic paths (rounding only).
    const EXACT_TOL: Real = 1e-12;
    /// Agreement of parry's GJK/EPA results with closed forms.
    const GJK_TOL: Real = 1e-7;
    /// How far above the truth parry's GJK stops on a curved (cylinder, capsule) shape
    /// (seen: 1.4e-6 m at 0.4 m).
    const CURVED_GJK_TOL: Real = 1e-5;
    /// Slope against central finite differences where EPA measures a penetration.
    const EPA_SLOPE_TOL: Real = 1e-4;
    /// Slope against central finite differences.
    const SLOPE_TOL: Real = 1e-6;

    fn one(shape: ObstacleShape, pose: Pose) -> Scene {
        Scene::from_obstacles([Obstacle::new("o", shape, pose)]).unwrap()
    }

    fn cap(a: [Real; 3], b: [Real; 3], radius: Real) -> LinkCapsule {
        LinkCapsule {
            a: Vec3::from(a),
            b: Vec3::from(b),
            radius,
        }
    }

    /// The clearance of a lone capsule (put as the upper arm; the other links far away) to
    /// obstacle 0, with infinite influence.
    fn single(scene: &Scene, c: LinkCapsule) -> PairClearance {
        let far = LinkCapsule {
            a: Vec3::repeat(1e3),
            b: Vec3::repeat(1e3),
            radius: 0.01,
        };
        let links = LinkCapsules {
            links: [c, far, far],
        };
        let r = clearance(scene, &links, Real::INFINITY);
        *r.pairs
            .iter()
            .find(|p| p.link == Link::UpperArm && p.obstacle == 0)
            .unwrap()
    }

    fn assert_close(got: Real, want: Real, tol: Real, what: &str) {
        assert!((got - want).abs() <= tol, "{what}: got {got}, want {want}");
    }

    #[test]
    fn capsule_ball_matches_closed_form_including_penetration() {
        let c = cap([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.05);
        let at = |x, y, z| {
            one(
                ObstacleShape::Ball { radius: 0.1 },
                Pose::translation(x, y, z),
            )
        };
        // Beside the middle.
        let p = single(&at(0.5, 0.3, 0.0), c);
        assert_close(p.value, 0.15, EXACT_TOL, "side");
        assert_close(p.t, 0.5, EXACT_TOL, "t");
        assert!((p.normal - Vec3::new(0.0, -1.0, 0.0)).norm() < EXACT_TOL);
        // Beyond the end: distance to the end point.
        let p = single(&at(1.3, 0.4, 0.0), c);
        assert_close(p.value, 0.5 - 0.15, EXACT_TOL, "end");
        assert_eq!(p.t, 1.0);
        // Penetrating by 0.05.
        let p = single(&at(0.5, 0.1, 0.0), c);
        assert_close(p.value, -0.05, EXACT_TOL, "penetration");
        // Centre on the core: depth is the sum of the radii.
        let p = single(&at(0.5, 0.0, 0.0), c);
        assert_close(p.value, -0.15, EXACT_TOL, "centre on core");
        assert!((p.normal.norm() - 1.0).abs() < EXACT_TOL);
        assert!(p.normal.dot(&Vec3::x()).abs() < EXACT_TOL);
    }

    #[test]
    fn capsule_half_space_matches_closed_form_and_p7_sign() {
        // A tilted plane through (0.2, −0.1, 0.3): signed distance n·(x − o).
        let pose = pose_from_xyz_rpy([0.2, -0.1, 0.3], [0.4, -0.3, 0.2]);
        let n_world = pose.rotation * Vec3::z();
        let o = pose.translation.vector;
        let scene = one(
            ObstacleShape::HalfSpace {
                normal: Vec3::z() * 3.0,
            },
            pose,
        );
        for (a, b) in [
            (Vec3::new(0.5, 0.2, 1.2), Vec3::new(-0.1, 0.4, 0.9)),
            (Vec3::new(0.5, 0.2, 0.3), Vec3::new(-0.1, 0.4, 0.9)),
            (Vec3::new(0.2, -0.1, 0.0), Vec3::new(0.3, 0.0, 0.1)),
        ] {
            let r = 0.07;
            let c = LinkCapsule { a, b, radius: r };
            let want = n_world.dot(&(a - o)).min(n_world.dot(&(b - o))) - r;
            let p = single(&scene, c);
            assert_close(p.value, want, EXACT_TOL, "half-space");
            assert!((p.normal - n_world).norm() < EXACT_TOL);
            // parry with the half-space first (obstacle first) agrees, sign included.
            let hs = PHalfSpace::new(to_parry_vector(&Vec3::z()));
            let pc = PCapsule::new(to_parry_vector(&a), to_parry_vector(&b), r);
            let got = query::contact(&ppose(&pose), &hs, &PPose::IDENTITY, &pc, 10.0)
                .unwrap()
                .unwrap();
            assert_close(got.dist, want, GJK_TOL, "parry half-space first");
        }
        // The P7 shape of the bug: link well clear above a floor; the sign must be positive.
        let floor = one(
            ObstacleShape::HalfSpace { normal: Vec3::z() },
            Pose::translation(0.0, 0.0, -0.4),
        );
        let p = single(&floor, cap([0.6, 0.1, 0.3], [0.6, 0.1, 0.7], 0.05));
        assert_close(p.value, 0.7 - 0.05, EXACT_TOL, "floor");
        assert!(p.value > 0.0);
        assert_eq!(p.t, 0.0);
        let p = single(&floor, cap([0.6, 0.1, -0.5], [0.6, 0.1, 0.7], 0.05));
        assert_close(p.value, -0.15, EXACT_TOL, "through the floor");
    }

    #[test]
    fn capsule_capsule_matches_segments_and_parry() {
        // Perpendicular skew cores 0.5 apart in z.
        let pose = Pose::translation(0.3, 0.0, 0.5)
            * pose_from_xyz_rpy([0.0, 0.0, 0.0], [PI / 2.0, 0.0, 0.0]);
        let scene = one(
            ObstacleShape::Capsule {
                half_height: 0.4,
                radius: 0.1,
            },
            pose,
        );
        let c = cap([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.05);
        let p = single(&scene, c);
        assert_close(p.value, 0.35, EXACT_TOL, "skew");
        assert_close(p.t, 0.3, EXACT_TOL, "t");
        assert!((p.normal + Vec3::z()).norm() < EXACT_TOL);
        // Parallel, offset, overlapping in extent: distance between the lines.
        let scene = one(
            ObstacleShape::Capsule {
                half_height: 0.2,
                radius: 0.1,
            },
            Pose::translation(0.5, 0.3, 0.4) * pose_from_xyz_rpy([0.0; 3], [0.0, PI / 2.0, 0.0]),
        );
        assert_close(single(&scene, c).value, 0.5 - 0.15, EXACT_TOL, "parallel");
        // Crossing cores: depth r1 + r2.
        let scene = one(
            ObstacleShape::Capsule {
                half_height: 0.4,
                radius: 0.1,
            },
            Pose::translation(0.5, 0.0, 0.0),
        );
        let p = single(&scene, c);
        assert_close(p.value, -0.15, EXACT_TOL, "crossing");
        assert!((p.normal.norm() - 1.0).abs() < EXACT_TOL);
        // Random pairs against an independent minimisation: the distance from the point
        // p(s) of the link core to the obstacle core is convex in s, so a golden-section
        // search finds the minimum to ~1e-13 m. (parry's GJK on rounded shapes stops
        // ~1e-6 m short, too coarse to check against.)
        let mut rng = Lcg(7);
        for _ in 0..500 {
            let a = rng.vec(1.0);
            let b = rng.vec(1.0);
            let pose = pose_from_xyz_rpy(rng.vec(1.0).into(), rng.vec(PI).into());
            let (hh, rad) = (rng.uniform(0.0, 0.4), rng.uniform(0.02, 0.2));
            let scene = one(
                ObstacleShape::Capsule {
                    half_height: hh,
                    radius: rad,
                },
                pose,
            );
            let c = LinkCapsule { a, b, radius: 0.05 };
            let got = single(&scene, c);
            let oa = (pose * nalgebra::Point3::new(0.0, 0.0, -hh)).coords;
            let ob = (pose * nalgebra::Point3::new(0.0, 0.0, hh)).coords;
            let f = |s: Real| {
                let p = c.point_at(s);
                (p - (oa + (ob - oa) * closest_on_segment(&oa, &ob, &p))).norm()
            };
            let s_min = golden_section(f, 0.0, 1.0);
            let want = f(s_min) - rad - c.radius;
            assert_close(got.value, want, 1e-10, "random capsule pair");
            assert_close(
                f(got.t) - rad - c.radius,
                got.value,
                1e-10,
                "t is the minimiser",
            );
        }
    }

    /// The minimiser of a convex function on [lo, hi] by golden-section search.
    fn golden_section(f: impl Fn(Real) -> Real, mut lo: Real, mut hi: Real) -> Real {
        let g = (5.0_f64.sqrt() - 1.0) / 2.0;
        for _ in 0..200 {
            let (x1, x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
            if f(x1) <= f(x2) {
                hi = x2;
            } else {
                lo = x1;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn capsule_cuboid_axis_aligned_cases() {
        let scene = one(
            ObstacleShape::Cuboid {
                half_extents: Vec3::new(0.2, 0.3, 0.4),
            },
            Pose::identity(),
        );
        // Above the top face.
        let p = single(&scene, cap([0.05, 0.1, 0.6], [0.05, 0.1, 1.0], 0.05));
        assert_close(p.value, 0.15, GJK_TOL, "above face");
        assert!((p.normal - Vec3::z()).norm() < 1e-6);
        assert_close(p.t, 0.0, 1e-6, "t");
        // Beside a vertical edge: distance to the edge, √(0.3² + 0.4²) − r.
        let p = single(&scene, cap([0.5, 0.7, -1.0], [0.5, 0.7, 1.0], 0.05));
        assert_close(p.value, 0.45, GJK_TOL, "edge");
        // Beside a corner.
        let p = single(&scene, cap([0.5, 0.7, 0.8], [1.5, 0.7, 0.8], 0.05));
        assert_close(
            p.value,
            (0.09 + 0.16 + 0.16 as Real).sqrt() - 0.05,
            GJK_TOL,
            "corner",
        );
        // Through the box along x at y = 0.25: the shortest way out is +y by 0.05 + r.
        let p = single(&scene, cap([-1.0, 0.25, 0.0], [1.0, 0.25, 0.0], 0.05));
        assert_close(p.value, -0.1, GJK_TOL, "penetration");
        assert!((p.normal - Vec3::y()).norm() < 1e-6, "{:?}", p.normal);
        // Dipping into the top face by 0.03.
        let p = single(&scene, cap([0.0, 0.0, 0.42], [0.0, 0.1, 0.9], 0.05));
        assert_close(p.value, -0.03, GJK_TOL, "dip");
    }

    #[test]
    fn capsule_cylinder_axis_aligned_cases() {
        // Axis along z (the scene's convention, not parry's y), moved and turned about z.
        let pose = Pose::translation(0.1, 0.2, 0.3) * pose_from_xyz_rpy([0.0; 3], [0.0, 0.0, 0.4]);
        let scene = one(
            ObstacleShape::Cylinder {
                half_height: 0.2,
                radius: 0.1,
            },
            pose,
        );
        let at = |x: Real, y: Real, z: Real| Vec3::new(0.1 + x, 0.2 + y, 0.3 + z);
        let link = |a: Vec3, b: Vec3| LinkCapsule { a, b, radius: 0.05 };
        // Above the top cap.
        let p = single(&scene, link(at(-0.5, 0.02, 0.5), at(0.5, 0.02, 0.5)));
        assert_close(p.value, 0.5 - 0.2 - 0.05, EXACT_TOL, "above cap");
        // The segment is parallel to the cap, so every t over the cap is a minimiser; the
        // search may stop just past the flat part, where an excess of 1e-16 m in the
        // distance tilts the normal by ~√(2·1e-16/0.3) ≈ 3e-8.
        assert!((p.normal - Vec3::z()).norm() < 1e-6, "{:?}", p.normal);
        // Beside the side, parallel to the axis.
        let p = single(&scene, link(at(0.0, 0.6, -0.1), at(0.0, 0.6, 0.1)));
        assert_close(p.value, 0.6 - 0.1 - 0.05, EXACT_TOL, "beside");
        // Beyond the rim: distance to the rim circle.
        let p = single(&scene, link(at(0.4, 0.0, 0.6), at(0.4, 0.0, 0.9)));
        assert_close(
            p.value,
            (0.09 + 0.16 as Real).sqrt() - 0.05,
            EXACT_TOL,
            "rim",
        );
        // Straight through the side at mid height: out sideways by R + r.
        let p = single(&scene, link(at(-1.0, 0.0, 0.0), at(1.0, 0.0, 0.0)));
        assert_close(p.value, -0.15, 1e-4, "through");
        // Touching the cap from above by 0.01: the core stays outside, so it is analytic.
        let p = single(&scene, link(at(0.0, 0.0, 0.24), at(0.0, 0.0, 0.6)));
        assert_close(p.value, -0.01, EXACT_TOL, "dip");
    }

    #[test]
    fn general_shapes_agree_with_parry_distance_when_apart() {
        let hull: Vec<Vec3> = (0..30)
            .map(|k| {
                let k = k as Real;
                Vec3::new((k * 1.3).sin(), (k * 2.1).cos(), (k * 0.7).sin()) * 0.2
            })
            .collect();
        let shapes = [
            ObstacleShape::Cuboid {
                half_extents: Vec3::new(0.1, 0.2, 0.15),
            },
            ObstacleShape::Cylinder {
                half_height: 0.2,
                radius: 0.1,
            },
            ObstacleShape::ConvexHull { points: hull },
        ];
        let mut rng = Lcg(3);
        let mut apart = 0;
        for shape in shapes {
            let scene = one(shape.clone(), pose_from_xyz_rpy([0.0; 3], [0.3, 0.2, 0.1]));
            let (ps, pose) = match &scene.entries()[0].prepared {
                Prepared::General { shape, pose }
                | Prepared::Cylinder { shape, pose, .. }
                | Prepared::Cuboid { shape, pose, .. } => (shape, pose),
                other => panic!("unexpected {other:?}"),
            };
            let curved = matches!(shape, ObstacleShape::Cylinder { .. });
            for _ in 0..100 {
                let c = LinkCapsule {
                    a: rng.vec(1.0),
                    b: rng.vec(1.0),
                    radius: 0.04,
                };
                let got = single(&scene, c);
                let (a, b) = (to_parry_vector(&c.a), to_parry_vector(&c.b));
                let want = if curved {
                    // GJK on the rounded capsule: an upper bound, ~1e-7 m above the truth.
                    query::distance(
                        pose,
                        ps.as_ref(),
                        &PPose::IDENTITY,
                        &PCapsule::new(a, b, c.radius),
                    )
                } else {
                    query::distance(pose, ps.as_ref(), &PPose::IDENTITY, &PSegment::new(a, b)).map(
                        |mut d| {
                            d.distance -= c.radius;
                            d
                        },
                    )
                }
                .unwrap()
                .distance;
                if want > 1e-6 {
                    apart += 1;
                    if curved {
                        // Both are distances between actual points of the two shapes, hence
                        // upper bounds on the true distance; ours must be the lower one.
                        assert!(got.value <= want + EXACT_TOL, "above GJK's upper bound");
                        assert_close(got.value, want, CURVED_GJK_TOL, shape.kind());
                    } else {
                        assert_close(got.value, want, GJK_TOL, shape.kind());
                    }
                    // The witness is consistent: from the core point, back along the normal by
                    // value + r, lies a point of the obstacle's surface.
                    assert!((got.normal.norm() - 1.0).abs() < 1e-9);
                    let on_obstacle = got.point - got.normal * (got.value + c.radius);
                    let d = ps.distance_to_point(pose, to_parry_vector(&on_obstacle), true);
                    assert!(d < 1e-6, "{}: witness {d} m off the surface", shape.kind());
                } else {
                    assert!(
                        got.value <= GJK_TOL,
                        "{}: overlap reported clear",
                        shape.kind()
                    );
                }
            }
        }
        assert!(apart > 200, "{apart}");
    }

    #[test]
    fn influence_skipping_never_changes_pairs_within_it() {
        let mut rng = Lcg(11);
        for round in 0..40 {
            let scene = random_scene(&mut rng, 24);
            let links = LinkCapsules {
                links: [0.05, 0.04, 0.03].map(|r| LinkCapsule {
                    a: rng.vec(0.8),
                    b: rng.vec(0.8),
                    radius: r,
                }),
            };
            let all = clearance(&scene, &links, Real::INFINITY);
            assert_eq!(all.summary.beyond_influence, 0);
            assert_eq!(all.pairs.len(), 3 * scene.len());
            for influence in [0.0, 0.05, 0.2, 0.5] {
                let some = clearance(&scene, &links, influence);
                let inside: Vec<_> = all.pairs.iter().filter(|p| p.value <= influence).collect();
                assert_eq!(
                    some.pairs.len(),
                    inside.len(),
                    "round {round} influence {influence}"
                );
                assert_eq!(
                    some.summary.beyond_influence,
                    3 * scene.len() - inside.len()
                );
                for (p, q) in some.pairs.iter().zip(inside) {
                    assert_eq!((p.link, p.obstacle), (q.link, q.obstacle));
                    assert_eq!(p.value, q.value);
                }
                let want_min = all.summary.min.filter(|m| m.value <= influence);
                assert_eq!(some.summary.min, want_min);
            }
        }
    }

    #[test]
    fn caller_buffer_gets_the_same_pairs() {
        let mut rng = Lcg(5);
        let scene = random_scene(&mut rng, 64);
        let links = LinkCapsules {
            links: [LinkCapsule {
                a: rng.vec(0.5),
                b: rng.vec(0.5),
                radius: 0.05,
            }; 3],
        };
        let report = clearance(&scene, &links, 0.3);
        let mut buf = Vec::with_capacity(256);
        buf.push(report.pairs[0]); // appended, not cleared
        let summary = clearance_into(&scene, &links, 0.3, &mut buf);
        assert_eq!(summary, report.summary);
        assert_eq!(&buf[1..], &report.pairs[..]);
        // NaN influence reads as infinity.
        assert_eq!(
            clearance(&scene, &links, Real::NAN)
                .summary
                .beyond_influence,
            0
        );
    }

    #[test]
    fn one_link_gets_exactly_its_own_pairs() {
        let mut rng = Lcg(9);
        let scene = random_scene(&mut rng, 64);
        let capsule = |rng: &mut Lcg| LinkCapsule {
            a: rng.vec(0.5),
            b: rng.vec(0.5),
            radius: 0.05,
        };
        let links = LinkCapsules {
            links: [capsule(&mut rng), capsule(&mut rng), capsule(&mut rng)],
        };
        let all = clearance(&scene, &links, 0.3);
        let mut hand = Vec::new();
        let summary = links_clearance_into(&scene, &links, &[Link::Hand], 0.3, &mut hand);
        let want: Vec<_> = all
            .pairs
            .iter()
            .filter(|p| p.link == Link::Hand)
            .copied()
            .collect();
        assert!(
            !want.is_empty() && want.len() < all.pairs.len(),
            "{}",
            want.len()
        );
        assert_eq!(hand, want);
        let want_min = want
            .iter()
            .copied()
            .min_by(|a, b| a.value.total_cmp(&b.value));
        assert_eq!(summary.min, want_min);
        assert_eq!(summary.beyond_influence, scene.len() - want.len());
    }

    #[test]
    fn from_points_maps_base_to_world() {
        let m = preset("paper").unwrap();
        let world_from_base = pose_from_xyz_rpy([0.5, -0.2, 0.1], [0.0, 0.0, 0.7]);
        let m = ArmModel::new(ArmSpec {
            world_from_base,
            ..m.spec().clone()
        })
        .unwrap();
        let (s, e, w, t) = (
            Vec3::new(0.0, 0.0, 0.3),
            Vec3::new(0.2, 0.0, 0.5),
            Vec3::new(0.3, 0.1, 0.7),
            Vec3::new(0.3, 0.1, 0.8),
        );
        let l = LinkCapsules::from_points(&m, &s, &e, &w, &t);
        let map = |p: Vec3| (world_from_base * nalgebra::Point3::from(p)).coords;
        assert!((l.get(Link::UpperArm).a - map(s)).norm() < EXACT_TOL);
        assert!((l.get(Link::UpperArm).b - map(e)).norm() < EXACT_TOL);
        assert!((l.get(Link::Forearm).a - map(e)).norm() < EXACT_TOL);
        assert!((l.get(Link::Forearm).b - map(w)).norm() < EXACT_TOL);
        assert!((l.get(Link::Hand).b - map(t)).norm() < EXACT_TOL);
        assert_eq!(l.get(Link::Hand).radius, m.link_radii().hand);
        assert_eq!(l.get(Link::Forearm).radius, m.link_radii().forearm);
    }

    #[test]
    fn slope_matches_central_differences() {
        let base = preset("paper").unwrap();
        let m = ArmModel::new(ArmSpec {
            world_from_base: pose_from_xyz_rpy([0.3, -0.1, 0.2], [0.1, -0.2, 0.9]),
            ..base.spec().clone()
        })
        .unwrap();
        let mut rng = Lcg(21);
        let (mut checked, mut skipped) = (0usize, 0usize);
        for _ in 0..60 {
            let q = JointVector::from_fn(|_, _| rng.uniform(-2.0, 2.0));
            let Ok(circle) = elbow_circle(&m, &forward_kinematics(&m, &q)) else {
                continue;
            };
            if circle.radius < 0.05 {
                continue;
            }
            let tool = base_from_tool(&m, &q).translation.vector;
            let pts = arm_points(&m, &q);
            // Obstacles around the arm (world frame), so that many pairs are near.
            let wb = m.world_from_base();
            let near = |rng: &mut Lcg| {
                let p = [pts.shoulder, pts.elbow, pts.wrist][rng.index(3)];
                (wb * nalgebra::Point3::from(p)).coords + rng.vec(0.35)
            };
            let scene = random_scene_near(&mut rng, 12, near);
            let alpha = rng.uniform(-PI, PI);
            let at = |a: Real| clearance_and_slope(&scene, &m, &circle, a, &tool, Real::INFINITY);
            let mid = at(alpha);
            let h = 1e-5;
            let (plus, minus) = (at(alpha + h), at(alpha - h));
            for (k, p) in mid.pairs.iter().enumerate() {
                let (pp, pm) = (&plus.pairs[k], &minus.pairs[k]);
                assert_eq!(
                    (pp.clearance.link, pp.clearance.obstacle),
                    (p.clearance.link, p.clearance.obstacle)
                );
                // Skip where the closest feature switches inside [α − h, α + h] (a parallel
                // segment, or an edge/face change): the clearance has a kink there, the
                // derivative is one-sided and a central difference does not estimate it. A
                // smooth motion moves the normal and t by O(h), a switch by O(1); also skip the
                // unknown-normal fallback and deep EPA cases, whose tolerance is not 1e-6.
                let jump = (pp.clearance.normal - pm.clearance.normal).norm()
                    + (pp.clearance.t - pm.clearance.t).abs();
                if jump > 1e-3 || p.clearance.normal == Vec3::zeros() {
                    skipped += 1;
                    continue;
                }
                let fd = (pp.clearance.value - pm.clearance.value) / (2.0 * h);
                let kind = scene.get(p.clearance.obstacle).unwrap().shape.kind();
                // EPA approximates a penetration depth against a polytope inside the Minkowski
                // difference; on a curved obstacle (a cylinder with the link core inside)
                // that costs digits (seen: 1.2e-6), so it gets its own tolerance. Everything
                // else, EPA on cuboids and hulls included (seen: ≤ 1e-9), gets SLOPE_TOL.
                let epa = p.clearance.value < 0.0 && kind == "cylinder";
                let tol = if epa { EPA_SLOPE_TOL } else { SLOPE_TOL } * (1.0 + p.slope.abs());
                assert!(
                    (fd - p.slope).abs() <= tol,
                    "{:?} obstacle {} ({kind}): slope {} vs fd {fd}, value {}",
                    p.clearance.link,
                    p.clearance.obstacle,
                    p.slope,
                    p.clearance.value
                );
                checked += 1;
            }
            if let Some(min) = mid.min {
                assert!(
                    mid.pairs
                        .iter()
                        .all(|p| p.clearance.value >= min.clearance.value)
                );
            }
        }
        assert!(checked > 500, "checked {checked}, skipped {skipped}");
        assert!(
            skipped * 10 < checked,
            "checked {checked}, skipped {skipped}"
        );
    }

    /// A small deterministic generator (tests must not depend on a seed source).
    struct Lcg(u64);

    impl Lcg {
        fn next(&mut self) -> Real {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as Real / (1u64 << 53) as Real
        }
        fn uniform(&mut self, lo: Real, hi: Real) -> Real {
            lo + (hi - lo) * self.next()
        }
        fn vec(&mut self, s: Real) -> Vec3 {
            Vec3::new(
                self.uniform(-s, s),
                self.uniform(-s, s),
                self.uniform(-s, s),
            )
        }
        fn index(&mut self, n: usize) -> usize {
            ((self.next() * n as Real) as usize).min(n - 1)
        }
    }

    fn random_shape(rng: &mut Lcg) -> ObstacleShape {
        match rng.index(8) {
            6 => {
                // A bumpy open patch of 2 × 4 × 4 triangles.
                let n = 4;
                let step = 0.08;
                let mut vertices = Vec::new();
                for i in 0..=n {
                    for j in 0..=n {
                        vertices.push(Vec3::new(
                            step * (i as Real - 2.0),
                            step * (j as Real - 2.0),
                            rng.uniform(-0.03, 0.03),
                        ));
                    }
                }
                let at = |i: usize, j: usize| (i * (n + 1) + j) as u32;
                let mut indices = Vec::new();
                for i in 0..n {
                    for j in 0..n {
                        indices.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                        indices.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
                    }
                }
                return ObstacleShape::TriMesh { vertices, indices };
            }
            7 => {
                return ObstacleShape::PointCloud {
                    points: (0..40).map(|_| rng.vec(0.12)).collect(),
                    radius: rng.uniform(0.005, 0.03),
                };
            }
            _ => {}
        }
        match rng.index(6) {
            0 => ObstacleShape::Ball {
                radius: rng.uniform(0.02, 0.15),
            },
            1 => ObstacleShape::Capsule {
                half_height: rng.uniform(0.0, 0.2),
                radius: rng.uniform(0.02, 0.1),
            },
            2 => ObstacleShape::Cuboid {
                half_extents: Vec3::new(
                    rng.uniform(0.02, 0.15),
                    rng.uniform(0.02, 0.15),
                    rng.uniform(0.02, 0.15),
                ),
            },
            3 => ObstacleShape::Cylinder {
                half_height: rng.uniform(0.02, 0.15),
                radius: rng.uniform(0.02, 0.1),
            },
            4 => ObstacleShape::ConvexHull {
                points: (0..12).map(|_| rng.vec(0.12)).collect(),
            },
            _ => ObstacleShape::HalfSpace {
                normal: rng.vec(1.0),
            },
        }
    }

    fn random_scene(rng: &mut Lcg, n: usize) -> Scene {
        random_scene_near(rng, n, |rng| rng.vec(1.2))
    }

    fn random_scene_near(rng: &mut Lcg, n: usize, at: impl Fn(&mut Lcg) -> Vec3) -> Scene {
        let mut scene = Scene::new();
        while scene.len() < n {
            let p = at(rng);
            let pose = pose_from_xyz_rpy(p.into(), rng.vec(PI).into());
            let mut shape = random_shape(rng);
            if let ObstacleShape::HalfSpace { .. } = shape {
                // Keep half-spaces rare and mostly below the arm, like floors and walls.
                if rng.next() < 0.7 {
                    shape = ObstacleShape::Ball { radius: 0.05 };
                }
            }
            // A random shape may be invalid (a flat hull); that is the validator's business.
            let _ = scene.add(Obstacle::new("r", shape, pose));
        }
        scene
    }
}
