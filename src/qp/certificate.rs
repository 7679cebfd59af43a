//! The closed-form candidate of the elbow QP and its proof. Reduced to δ, with the epigraphs on
//! their lowest rows, the elbow QP is a convex piecewise quadratic; its optimum usually follows
//! from one piece or the kink between two. A candidate is returned only if the KKT conditions
//! hold at it to [`KKT_TOL`], which for this strictly convex QP proves it is the unique optimum.

use smallvec::SmallVec;

use super::QpStatus;
use super::elbow::{ElbowLayout, ElbowProblem, LinearRow, QpSettings, QpSolution};
use crate::math::Real;

/// Which constraint holds an epigraph variable (m or c) for a given δ: one of its rows, its cap,
/// or neither (it rests at `w / 2ε`, below the cap and every row).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Holder {
    Row(usize),
    Cap,
    Free,
}

/// Two envelope values this close (relative to 1 + their size) count as a tie when the walk
/// picks the holder ahead: at a kink the rows agree only to rounding.
const TIE_TOL: Real = 1e-12;

/// One epigraph of the elbow QP, for the closed-form candidate.
struct Epigraph<'a> {
    rows: &'a [LinearRow],
    cap: Real,
    w: Real,
}

impl Epigraph<'_> {
    /// The holder and value when no row binds: the cap, or the free optimum `w / (2ε)` of
    /// `−w v + ε v²` when that is lower.
    fn unconstrained(&self, eps: Real) -> (Holder, Real, Real) {
        let rest = self.w / (2.0 * eps);
        if self.cap <= rest {
            (Holder::Cap, self.cap, 0.0)
        } else {
            (Holder::Free, rest, 0.0)
        }
    }

    /// The holder at `delta` and the epigraph's value there as `u + g δ` on that holder: the
    /// optimum of `−w v + ε v²` under `v ≤ cap` and `v ≤` every row.
    fn at(&self, delta: Real, delta_0: Real, eps: Real) -> (Holder, Real, Real) {
        let mut best = self.unconstrained(eps);
        let mut level = best.1;
        for (i, r) in self.rows.iter().enumerate() {
            let v = r.at(delta, delta_0);
            if v < level {
                level = v;
                best = (Holder::Row(i), r.value - r.slope * delta_0, r.slope);
            }
        }
        best
    }

    /// The holder just to the side `dir` (+1 right, −1 left) of `delta`, as [`Epigraph::at`]:
    /// of the rows lowest at `delta`, the one that stays lowest that way (the smallest slope
    /// going right, the largest going left).
    fn side(&self, delta: Real, delta_0: Real, eps: Real, dir: Real) -> (Holder, Real, Real) {
        let mut best = self.unconstrained(eps);
        let mut level = best.1;
        for (i, r) in self.rows.iter().enumerate() {
            let v = r.at(delta, delta_0);
            // Rows that meet at a kink agree there only to rounding.
            let tie = TIE_TOL * (1.0 + level.abs());
            if v < level - tie || (v <= level + tie && dir * r.slope < dir * best.2) {
                level = v;
                best = (Holder::Row(i), r.value - r.slope * delta_0, r.slope);
            }
        }
        best
    }

    /// The nearest δ beyond `delta` in direction `dir` where another row or the constant
    /// level (cap or rest) falls below `hold` (`u + g δ`); `±∞` when none does.
    fn next_kink(
        &self,
        hold: (Holder, Real, Real),
        delta: Real,
        delta_0: Real,
        eps: Real,
        dir: Real,
    ) -> Real {
        let (_, u, g) = hold;
        let level = self.cap.min(self.w / (2.0 * eps));
        let forms = self
            .rows
            .iter()
            .map(|r| (r.value - r.slope * delta_0, r.slope))
            .chain(std::iter::once((level, 0.0)));
        let mut best = dir * Real::INFINITY;
        for (uk, gk) in forms {
            // Only a form falling faster that way can cross below.
            if dir * (gk - g) < 0.0 {
                let x = (uk - u) / (g - gk);
                if dir * (x - delta) > 0.0 && dir * (x - best) < 0.0 {
                    best = x;
                }
            }
        }
        best
    }
}

/// The elbow QP's optimum in closed form, when it can be proved: reduced to δ, the objective is
/// a convex piecewise quadratic whose pieces are the holders of m and c (see [`Holder`]). Starting
/// at δ_0, the piece's stationary point (clamped to the feasible interval) is taken while it
/// stays on its piece; a step that bounces between two pieces puts the optimum on their kink.
/// The candidate is returned only if [`kkt_certifies`] accepts it; `None` hands the problem to
/// Clarabel (no candidate, degenerate active sets, infeasible problems).
pub(super) fn certified_elbow(
    settings: &QpSettings,
    layout: &ElbowLayout,
    p: &ElbowProblem<'_>,
) -> Option<QpSolution> {
    let s = settings;
    let eps = s.regularisation;
    let (lo, hi) = p.delta_box();
    // The interval the d_min rows leave. Two rows (or a row and the box) that contradict each
    // other by more than the tolerance prove the QP infeasible (a Farkas certificate on one
    // variable); closer calls go to Clarabel.
    let infeasible = || QpSolution::none(QpStatus::PrimalInfeasible, 0, true);
    let (mut l, mut h) = (lo, hi);
    for r in p.clearances {
        let room = r.value - p.d_min;
        if r.slope > 0.0 {
            l = l.max(p.delta_0 - room / r.slope);
        } else if r.slope < 0.0 {
            h = h.min(p.delta_0 - room / r.slope);
        } else if room < -KKT_TOL {
            return Some(infeasible());
        } else if room < 0.0 {
            return None;
        }
    }
    if l > h + KKT_TOL * (1.0 + l.abs() + h.abs()) {
        return Some(infeasible());
    }
    if l > h {
        return None;
    }
    let epis = [
        Epigraph {
            rows: p.margins,
            cap: p.margin_cap,
            w: s.w_margin,
        },
        Epigraph {
            rows: p.clearances,
            cap: p.clearance_cap,
            w: s.w_clearance,
        },
    ];
    // The reduced objective's slope on a piece (each epigraph on one holder, `u + g δ`):
    // F'(δ) = 2Wδ − 2 w_p δ_p + Σ g (2ε (u + g δ) − w).
    let w_delta = s.w_smooth + s.w_pref + eps;
    let slope = |piece: &[(Holder, Real, Real); 2], d: Real| {
        let mut f = 2.0 * w_delta * d - 2.0 * s.w_pref * p.delta_pref;
        for (e, (_, u, g)) in epis.iter().zip(piece) {
            f += g * (2.0 * eps * (u + g * d) - e.w);
        }
        f
    };
    // Its stationary point, unclamped.
    let stationary = |piece: &[(Holder, Real, Real); 2]| {
        let (mut num, mut den) = (2.0 * s.w_pref * p.delta_pref, 2.0 * w_delta);
        for (e, (_, u, g)) in epis.iter().zip(piece) {
            num += g * (e.w - 2.0 * eps * u);
            den += 2.0 * eps * g * g;
        }
        num / den
    };
    // Walk the lower envelopes downhill from δ_0, in the one direction the objective descends
    // there: on the piece ahead, its stationary point if it comes before the next kink, else
    // that kink; where the objective stops descending the optimum is reached (F is convex).
    // Each move passes a kink of the finitely many, so the walk ends; rounding that stalls
    // it leaves no candidate (Clarabel decides).
    let mut d = p.delta_0.clamp(l, h);
    let side = |d: Real, dir: Real| epis.each_ref().map(|e| e.side(d, p.delta_0, eps, dir));
    let dir = match (
        d < h && slope(&side(d, 1.0), d) < 0.0,
        d > l && slope(&side(d, -1.0), d) > 0.0,
    ) {
        (true, false) => 1.0,
        (false, true) => -1.0,
        (false, false) => 0.0,
        // Descending both ways contradicts convexity: rounding; Clarabel decides.
        (true, true) => return None,
    };
    let mut candidate = (dir == 0.0).then_some(d);
    let end = if dir > 0.0 { h } else { l };
    for _ in 0..2 * (p.margins.len() + p.clearances.len()) + 8 {
        if candidate.is_some() {
            break;
        }
        let piece = side(d, dir);
        if d == end || dir * slope(&piece, d) >= 0.0 {
            candidate = Some(d);
            break;
        }
        let kink = epis
            .iter()
            .zip(&piece)
            .map(|(e, hold)| e.next_kink(*hold, d, p.delta_0, eps, dir))
            .fold(end, |a, b| if dir * (b - a) < 0.0 { b } else { a });
        let t = stationary(&piece);
        if dir * (t - kink) <= 0.0 {
            candidate = Some(t.clamp(l, h));
        } else {
            d = kink;
        }
    }
    let delta = candidate?;
    let [(_, um, gm), (_, uc, gc)] = epis.each_ref().map(|e| e.at(delta, p.delta_0, eps));
    let (margin, clearance) = (um + gm * delta, uc + gc * delta);
    if !kkt_certifies(s, layout, p, (lo, hi), [delta, margin, clearance]) {
        return None;
    }
    Some(QpSolution {
        delta,
        margin,
        clearance,
        objective: p.objective(s, delta, margin, clearance),
        iterations: 0,
        status: QpStatus::Solved,
        certified: true,
    })
}

/// Tolerance of the KKT certificate: the rows are unit-scaled (radians, normalised margins,
/// metres), the gradients of order of the weights.
const KKT_TOL: Real = 1e-9;

/// Whether `x = (δ, m, c)` is the optimum of the elbow QP `p` on the box `lo..hi`: every row
/// holds to [`KKT_TOL`], and the gradient of the objective is minus a non-negative combination of
/// the active rows' gradients (least squares over at most three active rows, residual and
/// multipliers checked). Columns the layout leaves out take no part. For a strictly convex QP
/// these conditions prove `x` is the unique optimum.
fn kkt_certifies(
    s: &QpSettings,
    layout: &ElbowLayout,
    p: &ElbowProblem<'_>,
    (lo, hi): (Real, Real),
    x: [Real; 3],
) -> bool {
    use nalgebra::{Matrix3, Vector3};
    let [delta, m, c] = x;
    let eps = s.regularisation;
    let (has_m, has_c) = (layout.m_col().is_some(), layout.c_col().is_some());
    let mut grad = Vector3::new(
        2.0 * (s.w_smooth + s.w_pref + eps) * delta - 2.0 * s.w_pref * p.delta_pref,
        -s.w_margin + 2.0 * eps * m,
        -s.w_clearance + 2.0 * eps * c,
    );
    if !has_m {
        grad.y = 0.0;
    }
    if !has_c {
        grad.z = 0.0;
    }
    let mut active: SmallVec<[Vector3<Real>; 4]> = SmallVec::new();
    let mut row = |a: Vector3<Real>, residual: Real, scale: Real| -> bool {
        let tol = KKT_TOL * (1.0 + scale.abs());
        if residual > tol {
            return false;
        }
        if residual >= -tol {
            active.push(a);
        }
        true
    };
    let mut ok = row(Vector3::x(), delta - hi, hi) && row(-Vector3::x(), lo - delta, lo);
    if has_m {
        for r in p.margins {
            ok &= row(
                Vector3::new(-r.slope, 1.0, 0.0),
                m - r.at(delta, p.delta_0),
                m,
            );
        }
        ok &= row(Vector3::y(), m - p.margin_cap, p.margin_cap);
    }
    if has_c {
        for r in p.clearances {
            let v = r.at(delta, p.delta_0);
            ok &= row(Vector3::new(-r.slope, 0.0, 1.0), c - v, c);
            ok &= row(Vector3::new(-r.slope, 0.0, 0.0), p.d_min - v, p.d_min);
        }
        ok &= row(Vector3::z(), c - p.clearance_cap, p.clearance_cap);
    }
    if !ok || active.len() > 3 {
        return false;
    }
    // Normal equations of min |G λ + ∇f| over the active columns of G, padded to 3×3.
    let k = active.len();
    let mut gtg = Matrix3::identity();
    let mut rhs = Vector3::zeros();
    for i in 0..k {
        rhs[i] = -active[i].dot(&grad);
        for j in 0..k {
            gtg[(i, j)] = active[i].dot(&active[j]);
        }
    }
    let Some(lambda) = gtg.cholesky().map(|ch| ch.solve(&rhs)) else {
        return false;
    };
    let scale = 1.0 + grad.amax();
    let mut residual = grad;
    for i in 0..k {
        if lambda[i] < -KKT_TOL * scale {
            return false;
        }
        residual += active[i] * lambda[i];
    }
    residual.amax() <= KKT_TOL * scale
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::elbow::tests::{
        check_against_brute_force, random_feasible, random_settings, reduced_objective,
    };
    use crate::qp::{ElbowQp, solve_elbow_qp};
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn certified_optima_match_clarabel() {
        let mut rng = StdRng::seed_from_u64(0xce27);
        let (mut certified, mut total) = (0, 0);
        for shape in [(14, 64), (1, 0), (4, 0), (0, 4), (4, 16)]
            .iter()
            .cycle()
            .take(15)
        {
            let s = QpSettings {
                margin_rows: shape.0,
                clearance_rows: shape.1,
                ..random_settings(&mut rng)
            };
            let mut fast = ElbowQp::new(s).unwrap();
            let mut slow = ElbowQp::new(QpSettings {
                certify_first: false,
                ..s
            })
            .unwrap();
            for _ in 0..60 {
                let owned = random_feasible(&mut rng, &s);
                let p = owned.view();
                let (a, b) = (fast.solve(&p).unwrap(), slow.solve(&p).unwrap());
                total += 1;
                if !a.certified {
                    assert_eq!(a, b, "without a certificate the answer is Clarabel's");
                    continue;
                }
                certified += 1;
                assert_eq!(a.iterations, 0);
                assert!(b.status.has_solution(), "{b:?}");
                check_against_brute_force(&s, &p, &a);
                // Clarabel stops at a duality gap of 1e-8 and meets the rows to its tolerance
                // only, so at its δ (with exact epigraphs) it may sit a hair outside the feasible
                // interval and below the certified optimum; beyond that, never. The objective
                // is strongly convex in δ with modulus 2W, so a gap g leaves δ within √(g / W)
                // of the optimum (far on flat objectives, w_s = w_p = 0), plus the tolerance.
                let gap = reduced_objective(&s, &p, b.delta) - a.objective;
                assert!(gap.abs() < 1e-7, "gap {gap:e}: {a:?} vs {b:?}");
                let w = s.w_smooth + s.w_pref + s.regularisation;
                let bound = (gap.max(0.0) / w).sqrt() + 1e-6;
                assert!((a.delta - b.delta).abs() <= bound, "{a:?} vs {b:?}");
            }
        }
        eprintln!("{certified} of {total} random problems certified");
        // Random problems have many rows near the optimum; most are still certified.
        assert!(2 * certified > total, "{certified} of {total} certified");
    }

    /// Certified against brute force and Clarabel, as in `certified_optima_match_clarabel`.
    fn assert_matches_clarabel(s: &QpSettings, p: &ElbowProblem<'_>, a: &QpSolution) {
        check_against_brute_force(s, p, a);
        let b = solve_elbow_qp(
            &QpSettings {
                certify_first: false,
                ..*s
            },
            p,
        )
        .unwrap();
        assert!(b.status.has_solution(), "{b:?}");
        let gap = reduced_objective(s, p, b.delta) - a.objective;
        assert!(gap.abs() < 1e-7, "gap {gap:e}: {a:?} vs {b:?}");
        let w = s.w_smooth + s.w_pref + s.regularisation;
        let bound = (gap.max(0.0) / w).sqrt() + 1e-6;
        assert!((a.delta - b.delta).abs() <= bound, "{a:?} vs {b:?}");
    }

    #[test]
    fn steep_speed_rows_are_certified() {
        // The joint-speed margin rows of a resolver step whose target stands still: pairs
        // 1 ± kδ, k of hundreds per radian, that cross below the position margin row near the
        // ends of a milliradian box. The envelope has several pieces and the optimum sits on the
        // kink of the position row with one arm of the V (the first problem is one such step of
        // the recovery bench, which Clarabel had to solve).
        let s = QpSettings {
            margin_rows: 14,
            clearance_rows: 0,
            ..QpSettings::default()
        };
        let row = |value, slope| LinearRow { value, slope };
        let captured = [
            row(0.4489617643822253, 0.19681674205475624),
            row(1.0, 979.8805511050487),
            row(1.0, -979.8805511050487),
            row(1.0, -619.451535077893),
            row(1.0, 619.451535077893),
        ];
        let base = ElbowProblem {
            delta_lo: -0.001019946221297802,
            delta_hi: 0.0010211012229034925,
            rate: 0.002,
            delta_0: 0.0,
            trust_radius: 0.2,
            delta_pref: 0.0,
            margins: &captured,
            clearances: &[],
            d_min: 0.02,
            margin_cap: 0.5,
            clearance_cap: 0.2,
        };
        let mut qp = ElbowQp::new(s).unwrap();
        let a = qp.solve(&base).unwrap();
        assert!(a.certified, "{a:?}");
        assert_matches_clarabel(&s, &base, &a);
        // The kink: 0.44896 + 0.19682 δ = 1 − 979.88 δ.
        let kink = (1.0 - captured[0].value) / (captured[0].slope + 979.8805511050487);
        assert!((a.delta - kink).abs() < 1e-9, "{} vs {kink}", a.delta);

        let mut rng = StdRng::seed_from_u64(0x5eed);
        let (mut certified, total) = (0, 400);
        for _ in 0..total {
            let half: Real = rng.random_range(1e-4..3e-3);
            let shift = rng.random_range(-half..half);
            let mut rows: SmallVec<[LinearRow; 14]> = SmallVec::new();
            for _ in 0..rng.random_range(0..4) {
                rows.push(row(rng.random_range(0.1..0.7), rng.random_range(-0.5..0.5)));
            }
            for _ in 0..rng.random_range(1..4) {
                let k: Real = rng.random_range(50.0..2000.0);
                let off = rng.random_range(-0.2..0.2);
                rows.push(row(1.0 + off, k));
                rows.push(row(1.0 - off, -k));
            }
            let p = ElbowProblem {
                delta_lo: shift - half,
                delta_hi: shift + half,
                delta_pref: rng.random_range(-0.01..0.01),
                margins: &rows,
                ..base
            };
            let a = qp.solve(&p).unwrap();
            if a.certified {
                certified += 1;
                assert_matches_clarabel(&s, &p, &a);
            }
        }
        assert!(
            certified * 20 >= total * 19,
            "{certified} of {total} certified"
        );
    }

    #[test]
    fn the_certificate_rejects_points_that_are_not_optimal() {
        let s = QpSettings::default();
        let layout = ElbowLayout { km: 2, kc: 1 };
        let margins = [
            LinearRow {
                value: 0.2,
                slope: 0.5,
            },
            LinearRow {
                value: 0.3,
                slope: -0.4,
            },
        ];
        let clearances = [LinearRow {
            value: 0.1,
            slope: 0.05,
        }];
        let p = ElbowProblem {
            delta_lo: -0.5,
            delta_hi: 0.5,
            rate: 0.3,
            delta_0: 0.0,
            trust_radius: 0.4,
            delta_pref: 0.0,
            margins: &margins,
            clearances: &clearances,
            d_min: 0.02,
            margin_cap: 0.5,
            clearance_cap: 0.2,
        };
        let qs = QpSettings {
            margin_rows: 2,
            clearance_rows: 1,
            ..s
        };
        let sol = ElbowQp::new(qs).unwrap().solve(&p).unwrap();
        assert!(sol.certified, "{sol:?}");
        // The optimum sits on the kink of the two margin rows, where 0.2 + 0.5δ = 0.3 − 0.4δ,
        // unless smoothness pulls it off: w_s δ² against w_m m.
        let box_ = (-0.3, 0.3);
        let x = [sol.delta, sol.margin, sol.clearance];
        assert!(kkt_certifies(&qs, &layout, &p, box_, x));
        for (dd, dm, dc) in [
            (1e-4, 0.0, 0.0),
            (-1e-4, 0.0, 0.0),
            (0.0, -1e-4, 0.0),
            (0.0, 0.0, -1e-4),
        ] {
            let y = [x[0] + dd, x[1] + dm, x[2] + dc];
            assert!(!kkt_certifies(&qs, &layout, &p, box_, y), "{y:?}");
        }
        let reference = solve_elbow_qp(&qs, &p).unwrap();
        assert!(
            (reference.delta - sol.delta).abs() < 1e-5,
            "{reference:?} vs {sol:?}"
        );
        // Two d_min rows that cannot both hold: certified infeasible, as Clarabel finds.
        let clash = [
            LinearRow {
                value: 0.03,
                slope: 0.1,
            },
            LinearRow {
                value: 0.03,
                slope: -0.1,
            },
        ];
        let p = ElbowProblem {
            clearances: &clash,
            d_min: 0.05,
            ..p
        };
        let qs = QpSettings {
            clearance_rows: 2,
            ..qs
        };
        let sol = ElbowQp::new(qs).unwrap().solve(&p).unwrap();
        assert!(
            sol.certified && sol.status == QpStatus::PrimalInfeasible,
            "{sol:?}"
        );
        assert!(solve_elbow_qp(&qs, &p).unwrap().status.is_infeasible());
    }
}
