//! Closed sets of arcs on the circle S¹ of elbow angles.
//!
//! Every safety constraint of the resolver (planes, joint limits, clearance) is a set of elbow
//! angles `α_E` (radians); combining constraints is set algebra on the circle. An [`ArcSet`] is
//! a finite union of *closed* arcs, so it is closed under union and intersection, and the
//! complement is defined as the closure of the set-theoretic complement (boundary points are
//! shared, see [`ArcSet::complement`]).
//!
//! # Canonical form
//! Internally the circle is cut at ±π and a set is a sorted list of disjoint closed intervals
//! `[a, b] ⊂ [−π, π]` separated by gaps of positive length (touching intervals are merged). The
//! cut point is one point of the circle, so the rule is: the set contains ±π iff the first
//! interval starts at exactly `−π` **and** the last ends at exactly `π` (an arc across ±π is
//! stored as those two pieces). The full circle is the single interval `[−π, π]`; the empty set
//! has no interval. Union, intersection and complement only compare and copy endpoints, never
//! do arithmetic on them, so results are exact and `==` is set equality.

use smallvec::SmallVec;

use crate::math::{PI, Real, angle_diff, wrap_angle};

/// Angular tolerance of [`ArcSet::contains`] and [`ArcSet::arc_containing`], radians: an angle
/// within this distance of a member counts as a member (absorbs the rounding of an angle that
/// was computed to lie on a boundary).
pub const CONTAINS_TOL: Real = 1e-12;

/// Inline capacity: intervals held without allocation (a cut wrap arc counts as two). Union
/// concatenates before merging, so this covers the union of two sets of up to 8 intervals.
const INLINE: usize = 16;

type Intervals = SmallVec<[(Real, Real); INLINE]>;

/// A closed subset of the circle made of finitely many arcs; angles in radians.
///
/// Equality is set equality (the internal form is canonical, see the module docs).
///
/// # Examples
/// ```
/// use elbowroom::math::PI;
/// use elbowroom::redundancy::ArcSet;
/// // An arc across ±π, from 3 rad counter-clockwise to −3 rad.
/// let a = ArcSet::arc(3.0, -3.0);
/// assert!(a.contains(PI) && a.contains(-3.1) && !a.contains(0.0));
/// assert!((a.width() - (2.0 * PI - 6.0)).abs() < 1e-15);
/// assert_eq!(a.union(&a.complement()), ArcSet::full());
/// assert_eq!(a.arcs().count(), 1);
/// ```
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArcSet {
    iv: Intervals,
}

/// Sorts, merges touching or overlapping intervals and applies the ±π rule of the module docs.
fn normalise(mut iv: Intervals) -> ArcSet {
    iv.retain(|(a, b)| a <= b);
    if iv.is_empty() {
        return ArcSet { iv };
    }
    iv.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
    let mut out = Intervals::new();
    let mut cur = iv[0];
    for &(a, b) in &iv[1..] {
        if a <= cur.1 {
            cur.1 = cur.1.max(b);
        } else {
            out.push(cur);
            cur = (a, b);
        }
    }
    out.push(cur);
    if out.len() == 1 && out[0] == (-PI, PI) {
        return ArcSet { iv: out };
    }
    // −π and π are one point: hold it at both ends or at neither.
    let has_lo = out[0].0 == -PI;
    let has_hi = out[out.len() - 1].1 == PI;
    if has_lo && !has_hi {
        out.push((PI, PI));
    } else if has_hi && !has_lo {
        out.insert(0, (-PI, -PI));
    }
    ArcSet { iv: out }
}

/// Appends the arc counter-clockwise from `start` to `end` (see [`ArcSet::arc`]) as pieces of
/// `[−π, π]`; nothing for a non-finite endpoint.
fn push_arc(iv: &mut Intervals, start: Real, end: Real) {
    if !(start.is_finite() && end.is_finite()) {
        return;
    }
    if end - start >= 2.0 * PI {
        iv.push((-PI, PI));
        return;
    }
    let (s, e) = (wrap_angle(start), wrap_angle(end));
    if s <= e {
        iv.push((s, e));
    } else {
        iv.push((s, PI));
        iv.push((-PI, e));
    }
}

impl ArcSet {
    /// The empty set.
    pub fn empty() -> Self {
        ArcSet {
            iv: Intervals::new(),
        }
    }

    /// The whole circle.
    pub fn full() -> Self {
        let mut iv = Intervals::new();
        iv.push((-PI, PI));
        ArcSet { iv }
    }

    /// The closed arc from `start` counter-clockwise to `end`, radians (any real values; they
    /// are wrapped).
    ///
    /// `start` and `end` at the same point of the circle give that single point; an `end` at
    /// least 2π past `start` (`end − start ≥ 2π`) gives the full circle (prefer
    /// [`ArcSet::full`]). A non-finite endpoint gives the empty set, the conservative answer
    /// for a set of *safe* angles.
    pub fn arc(start: Real, end: Real) -> Self {
        let mut iv = Intervals::new();
        push_arc(&mut iv, start, end);
        normalise(iv)
    }

    /// The union of arcs `(start, end)`, each read as in [`ArcSet::arc`].
    pub fn from_arcs<I: IntoIterator<Item = (Real, Real)>>(arcs: I) -> Self {
        let mut iv = Intervals::new();
        for (s, e) in arcs {
            push_arc(&mut iv, s, e);
        }
        normalise(iv)
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.iv.is_empty()
    }

    /// Whether the set is the whole circle.
    pub fn is_full(&self) -> bool {
        self.iv.len() == 1 && self.iv[0] == (-PI, PI)
    }

    /// Total length of the arcs, radians (2π for the full circle, 0 for points).
    pub fn width(&self) -> Real {
        self.iv.iter().map(|(a, b)| b - a).sum()
    }

    /// `self ∪ other`.
    pub fn union(&self, other: &ArcSet) -> ArcSet {
        let mut iv = self.iv.clone();
        iv.extend_from_slice(&other.iv);
        normalise(iv)
    }

    /// `self ∩ other`.
    pub fn intersection(&self, other: &ArcSet) -> ArcSet {
        let (x, y) = (&self.iv, &other.iv);
        let (mut i, mut j) = (0, 0);
        let mut iv = Intervals::new();
        while i < x.len() && j < y.len() {
            let lo = x[i].0.max(y[j].0);
            let hi = x[i].1.min(y[j].1);
            if lo <= hi {
                iv.push((lo, hi));
            }
            if x[i].1 < y[j].1 { i += 1 } else { j += 1 }
        }
        normalise(iv)
    }

    /// The closed complement: the closure of the circle minus `self`.
    ///
    /// Boundary convention: sets are closed, so `self` and its complement share their boundary
    /// points. Hence `A ∪ Aᶜ` is the full circle and `A ∩ Aᶜ` is the (zero-width) set of
    /// boundary points; the complement of a set of isolated points is the full circle, and the
    /// complement of the full circle is empty.
    pub fn complement(&self) -> ArcSet {
        if self.iv.is_empty() {
            return ArcSet::full();
        }
        let mut iv = Intervals::new();
        let first = self.iv[0].0;
        if first > -PI {
            iv.push((-PI, first));
        }
        for w in self.iv.windows(2) {
            iv.push((w[0].1, w[1].0));
        }
        let last = self.iv[self.iv.len() - 1].1;
        if last < PI {
            iv.push((last, PI));
        }
        normalise(iv)
    }

    /// Angular distance from `angle` (radians) to the nearest member, in [0, π]; `None` for the
    /// empty set or a non-finite angle.
    pub fn distance(&self, angle: Real) -> Option<Real> {
        self.nearest_with_distance(angle).map(|(_, d)| d)
    }

    fn nearest_with_distance(&self, angle: Real) -> Option<(Real, Real)> {
        if !angle.is_finite() {
            return None;
        }
        let w = wrap_angle(angle);
        let mut best: Option<(Real, Real)> = None;
        for &(a, b) in &self.iv {
            if a <= w && w <= b {
                return Some((w, 0.0));
            }
            for p in [a, b] {
                let d = angle_diff(w, p).abs();
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((wrap_angle(p), d));
                }
            }
        }
        best
    }

    /// Whether `angle` (radians, any value) is within [`CONTAINS_TOL`] of the set.
    pub fn contains(&self, angle: Real) -> bool {
        self.contains_within(angle, CONTAINS_TOL)
    }

    /// Whether `angle` (radians) is within `tol` radians (angular distance) of the set; `false`
    /// for a non-finite angle.
    pub fn contains_within(&self, angle: Real, tol: Real) -> bool {
        self.distance(angle).is_some_and(|d| d <= tol)
    }

    /// The member nearest to `angle` by angular distance, radians in (−π, π]: `angle` itself
    /// (wrapped) when it is a member, otherwise the nearest arc end. `None` for the empty set or
    /// a non-finite angle. Ties go to the first end in storage order.
    pub fn nearest(&self, angle: Real) -> Option<Real> {
        self.nearest_with_distance(angle).map(|(p, _)| p)
    }

    /// Whether the stored first and last pieces are one arc cut at ±π.
    fn wraps(&self) -> bool {
        let n = self.iv.len();
        n >= 2 && self.iv[0].0 == -PI && self.iv[n - 1].1 == PI
    }

    /// The arcs, each as `(start, end)`: counter-clockwise from `start` to `end`, with `start`
    /// in (−π, π] and `end` **not** wrapped, `start ≤ end ≤ start + 2π`, so `end − start` is the
    /// arc's length. Ordered by `start`; an arc across ±π has `end > π` (its stored end plus 2π,
    /// one rounding). The full circle yields the single arc `(π, 3π)`; a single point yields
    /// `(p, p)`.
    pub fn arcs(&self) -> Arcs<'_> {
        Arcs { set: self, next: 0 }
    }

    /// The arc (as in [`ArcSet::arcs`]) holding `angle` (radians), within [`CONTAINS_TOL`].
    /// When `angle` is within the tolerance of two arcs, the one actually holding it (or the
    /// nearer) wins.
    pub fn arc_containing(&self, angle: Real) -> Option<(Real, Real)> {
        if !angle.is_finite() {
            return None;
        }
        let w = wrap_angle(angle);
        self.arcs()
            .map(|(s, e)| {
                // Distance of w to [s, e] measured counter-clockwise from s.
                let u = (w - s).rem_euclid(2.0 * PI);
                let d = if u <= e - s {
                    0.0
                } else {
                    (u - (e - s)).min(2.0 * PI - u)
                };
                ((s, e), d)
            })
            .filter(|&(_, d)| d <= CONTAINS_TOL)
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map(|(arc, _)| arc)
    }

    /// The stored intervals of `[−π, π]` (see the module docs), for tests and debugging.
    pub fn intervals(&self) -> &[(Real, Real)] {
        &self.iv
    }
}

/// Iterator over the arcs of an [`ArcSet`], see [`ArcSet::arcs`].
#[derive(Debug, Clone)]
pub struct Arcs<'a> {
    set: &'a ArcSet,
    next: usize,
}

impl Iterator for Arcs<'_> {
    type Item = (Real, Real);

    fn next(&mut self) -> Option<(Real, Real)> {
        let iv = &self.set.iv;
        if self.set.is_full() {
            let out = (self.next == 0).then_some((PI, 3.0 * PI));
            self.next = 1;
            return out;
        }
        let wraps = self.set.wraps();
        let (lo, hi) = if wraps {
            (1, iv.len() - 1)
        } else {
            (0, iv.len())
        };
        let k = self.next.max(lo);
        if k < hi {
            self.next = k + 1;
            return Some(iv[k]);
        }
        if wraps && k == hi {
            self.next = k + 1;
            let (s, _) = iv[iv.len() - 1];
            let (_, e) = iv[0];
            // s may be π itself (the arc starts on the cut); −π never appears as a start.
            return Some((s, e + 2.0 * PI));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Tolerance of width identities, radians: widths are sums of a few differences.
    const WIDTH_TOL: Real = 1e-12;

    #[test]
    fn hand_cases_across_the_cut() {
        let a = ArcSet::arc(3.0, -3.0);
        assert_eq!(a.intervals(), &[(-PI, -3.0), (3.0, PI)]);
        assert_eq!(a.arcs().collect::<Vec<_>>(), vec![(3.0, -3.0 + 2.0 * PI)]);
        assert!(a.contains(PI) && a.contains(-PI) && a.contains(3.0) && a.contains(-3.0));
        assert!(!a.contains(2.9) && !a.contains(-2.9));
        assert_eq!(a.arc_containing(-3.1), Some((3.0, -3.0 + 2.0 * PI)));
        assert_eq!(a.arc_containing(0.0), None);
        // Its complement is the long arc from −3 to 3 through 0, sharing both end points.
        let c = a.complement();
        assert_eq!(c, ArcSet::arc(-3.0, 3.0));
        assert_eq!(a.intersection(&c).width(), 0.0);
        assert_eq!(
            a.intersection(&c),
            ArcSet::from_arcs([(3.0, 3.0), (-3.0, -3.0)])
        );
        // The same arc written with unwrapped angles (one rounding in the wrap).
        let b = ArcSet::arc(3.0 - 2.0 * PI, -3.0);
        assert!((b.width() - a.width()).abs() < 1e-15 && b.contains(PI) && !b.contains(2.9));
        // ... but an end a whole turn or more past the start is the full circle.
        assert!(ArcSet::arc(3.0 - 2.0 * PI, -3.0 + 2.0 * PI).is_full());
        // Start or end exactly on the cut, written as −π or π.
        assert_eq!(ArcSet::arc(-PI, -2.0), ArcSet::arc(PI, -2.0));
        assert_eq!(ArcSet::arc(2.0, PI), ArcSet::arc(2.0, -PI));
        assert!(ArcSet::arc(2.0, PI).contains(-PI));
        assert_eq!(
            ArcSet::arc(2.0, PI).union(&ArcSet::arc(-PI, -2.0)),
            ArcSet::arc(2.0, -2.0)
        );
        // A point on the cut.
        let p = ArcSet::arc(PI, PI);
        assert_eq!(p, ArcSet::arc(-PI, -PI));
        assert_eq!(p.arcs().collect::<Vec<_>>(), vec![(PI, PI)]);
        assert_eq!(p.width(), 0.0);
        assert!(!p.is_empty());
        assert_eq!(p.complement(), ArcSet::full());
        assert_eq!(p.nearest(0.1), Some(PI));
    }

    #[test]
    fn full_and_empty_are_exact() {
        let f = ArcSet::full();
        let e = ArcSet::empty();
        assert!(f.is_full() && !f.is_empty() && e.is_empty() && !e.is_full());
        assert_eq!(f.width(), 2.0 * PI);
        assert_eq!(e.width(), 0.0);
        assert_eq!(f.complement(), e);
        assert_eq!(e.complement(), f);
        assert_eq!(f.arcs().collect::<Vec<_>>(), vec![(PI, 3.0 * PI)]);
        assert_eq!(e.arcs().count(), 0);
        assert_eq!(ArcSet::arc(1.0, 1.0 + 2.0 * PI), f);
        assert_eq!(ArcSet::arc(-1.0, 1.0).union(&ArcSet::arc(1.0, -1.0)), f);
        assert_eq!(f.arc_containing(2.0), Some((PI, 3.0 * PI)));
        assert_eq!(e.nearest(1.0), None);
        assert_eq!(f.nearest(-PI), Some(PI));
        assert!(!ArcSet::arc(Real::NAN, 1.0).contains(1.0));
        assert!(ArcSet::arc(Real::INFINITY, 1.0).is_empty());
        assert!(!f.contains(Real::NAN));
    }

    #[test]
    fn nearest_and_distance_go_the_short_way_round() {
        let a = ArcSet::from_arcs([(0.5, 1.0), (2.0, 2.5)]);
        assert_eq!(a.nearest(0.7), Some(0.7));
        assert_eq!(a.nearest(1.4), Some(1.0));
        assert_eq!(a.nearest(1.6), Some(2.0));
        // −3 is 0.6+ from 2.5 the short way across ±π, 3.5 from 0.5.
        assert_eq!(a.nearest(-3.0), Some(2.5));
        let d = a.distance(-3.0).unwrap();
        assert!((d - (2.0 * PI - 5.5)).abs() < 1e-15, "{d}");
        assert_eq!(a.nearest(0.0), Some(0.5));
        assert_eq!(a.arcs().collect::<Vec<_>>(), vec![(0.5, 1.0), (2.0, 2.5)]);
        assert!(a.contains(1.0 + 0.5 * CONTAINS_TOL) && !a.contains(1.0 + 2.0 * CONTAINS_TOL));
    }

    fn arcset() -> impl Strategy<Value = ArcSet> {
        prop_oneof![
            1 => Just(ArcSet::empty()),
            1 => Just(ArcSet::full()),
            8 => prop::collection::vec((-4.0..4.0f64, 0.0..3.0f64), 0..4)
                .prop_map(|v| ArcSet::from_arcs(v.into_iter().map(|(s, l)| (s, s + l)))),
        ]
    }

    /// All stored end points, to keep random test angles away from boundaries.
    fn ends(sets: &[&ArcSet]) -> Vec<Real> {
        sets.iter()
            .flat_map(|s| s.intervals().iter().flat_map(|&(a, b)| [a, b]))
            .collect()
    }

    /// Whether any two distinct sets share an end point (then De Morgan holds only up to
    /// isolated points, see `complement`).
    fn share_ends(a: &ArcSet, b: &ArcSet) -> bool {
        let eb = ends(&[b]);
        ends(&[a])
            .iter()
            .any(|x| eb.iter().any(|y| angle_diff(*x, *y) == 0.0))
    }

    proptest! {
        #[test]
        fn canonical_form_invariants(a in arcset()) {
            let iv = a.intervals();
            for w in iv.windows(2) {
                prop_assert!(w[0].1 < w[1].0, "{:?}", iv);
            }
            for &(x, y) in iv {
                prop_assert!((-PI..=PI).contains(&x) && x <= y && y <= PI);
            }
            if let (Some(f), Some(l)) = (iv.first(), iv.last()) {
                prop_assert_eq!(f.0 == -PI, l.1 == PI);
            }
            let total: Real = a.arcs().map(|(s, e)| e - s).sum();
            prop_assert!((total - a.width()).abs() < WIDTH_TOL);
            for (s, e) in a.arcs() {
                prop_assert!(s > -PI && s <= PI && s <= e && e <= s + 2.0 * PI);
            }
            // Rebuilding from the arcs gives the set back (up to one rounding of wrap ends).
            let back = ArcSet::from_arcs(a.arcs());
            prop_assert!((back.width() - a.width()).abs() < WIDTH_TOL);
        }

        #[test]
        fn union_and_intersection_laws(a in arcset(), b in arcset(), c in arcset()) {
            prop_assert_eq!(a.union(&b), b.union(&a));
            prop_assert_eq!(a.intersection(&b), b.intersection(&a));
            prop_assert_eq!(a.union(&b).union(&c), a.union(&b.union(&c)));
            prop_assert_eq!(
                a.intersection(&b).intersection(&c),
                a.intersection(&b.intersection(&c))
            );
            prop_assert_eq!(
                a.intersection(&b.union(&c)),
                a.intersection(&b).union(&a.intersection(&c))
            );
            prop_assert_eq!(a.union(&a), a.clone());
            prop_assert_eq!(a.intersection(&ArcSet::full()), a.clone());
            prop_assert_eq!(a.union(&ArcSet::empty()), a.clone());
            let lhs = a.union(&b).width() + a.intersection(&b).width();
            prop_assert!((lhs - a.width() - b.width()).abs() < WIDTH_TOL);
        }

        #[test]
        fn complement_laws(a in arcset(), b in arcset()) {
            let ac = a.complement();
            prop_assert!(a.union(&ac).is_full());
            prop_assert_eq!(a.intersection(&ac).width(), 0.0);
            prop_assert!((a.width() + ac.width() - 2.0 * PI).abs() < WIDTH_TOL);
            // Closure distributes over unions, so this law is exact.
            prop_assert_eq!(a.intersection(&b).complement(), ac.union(&b.complement()));
            // The other De Morgan law: (A ∪ B)ᶜ ⊆ Aᶜ ∩ Bᶜ, equal up to isolated points, and
            // exactly equal when A and B share no end point.
            let l = a.union(&b).complement();
            let r = ac.intersection(&b.complement());
            prop_assert_eq!(l.union(&r), r.clone());
            prop_assert!((l.width() - r.width()).abs() < WIDTH_TOL);
            if !share_ends(&a, &b) {
                prop_assert_eq!(l, r);
            }
            // Without isolated points the complement is an involution.
            if a.intervals().iter().all(|(x, y)| x < y) {
                prop_assert_eq!(ac.complement(), a.clone());
            }
        }

        #[test]
        fn contains_agrees_with_the_algebra(
            a in arcset(),
            b in arcset(),
            xs in prop::collection::vec(-10.0..10.0f64, 16),
        ) {
            let e = ends(&[&a, &b]);
            let u = a.union(&b);
            let i = a.intersection(&b);
            for &x in &xs {
                // Away from boundaries, where the tolerance of `contains` could matter.
                if e.iter().any(|p| angle_diff(x, *p).abs() < 1e-9) {
                    continue;
                }
                prop_assert_eq!(u.contains(x), a.contains(x) || b.contains(x));
                prop_assert_eq!(i.contains(x), a.contains(x) && b.contains(x));
                prop_assert_eq!(a.complement().contains(x), !a.contains(x));
                prop_assert_eq!(a.arc_containing(x).is_some(), a.contains(x));
                if let Some(n) = a.nearest(x) {
                    prop_assert!(a.contains(n));
                    let d = angle_diff(n, x).abs();
                    // No member closer: probe a few points between x and n.
                    for k in 1..8 {
                        let f = k as Real / 8.0;
                        let t = x + angle_diff(n, x) * f;
                        if d * (1.0 - f) > 1e-9 {
                            prop_assert!(!a.contains(t), "{t} is nearer to {x} than {n}");
                        }
                    }
                    if a.contains(x) {
                        prop_assert!(d < 1e-15);
                    }
                }
            }
        }
    }
}
