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

/// One epigraph of the elbow QP, for the closed-form candidate.
struct Epigraph<'a> {
    rows: &'a [LinearRow],
    cap: Real,
    w: Real,
}

impl Epigraph<'_> {
    /// The holder at `delta` and the epigraph's value there as `u + g δ` on that holder: the
    /// optimum of `−w v + ε v²` under `v ≤ cap` and `v ≤` every row.
    fn at(&self, delta: Real, delta_0: Real, eps: Real) -> (Holder, Real, Real) {
        let rest = self.w / (2.0 * eps);
        let mut best = if self.cap <= rest {
            (Holder::Cap, self.cap, 0.0)
        } else {
            (Holder::Free, rest, 0.0)
        };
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

    /// `(u, g)` of the value `u + g δ` on `holder`.
    fn form(&self, holder: Holder, delta_0: Real, eps: Real) -> (Real, Real) {
        match holder {
            Holder::Row(i) => {
                let r = self.rows[i];
                (r.value - r.slope * delta_0, r.slope)
            }
            Holder::Cap => (self.cap, 0.0),
            Holder::Free => (self.w / (2.0 * eps), 0.0),
        }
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
    let pieces = |d: Real| epis.each_ref().map(|e| e.at(d, p.delta_0, eps).0);
    // Stationary point of the reduced objective on a piece: F'(δ) = 2Wδ − 2 w_p δ_p
    // + Σ g (2ε (u + g δ) − w) = 0.
    let stationary = |piece: [Holder; 2]| {
        let (mut num, mut den) = (
            2.0 * s.w_pref * p.delta_pref,
            2.0 * (s.w_smooth + s.w_pref + eps),
        );
        for (e, hold) in epis.iter().zip(piece) {
            let (u, g) = e.form(hold, p.delta_0, eps);
            num += g * (e.w - 2.0 * eps * u);
            den += 2.0 * eps * g * g;
        }
        (num / den).clamp(l, h)
    };
    let mut d = p.delta_0.clamp(l, h);
    let mut previous = None;
    let mut candidate = None;
    for _ in 0..4 {
        let piece = pieces(d);
        let next = stationary(piece);
        let there = pieces(next);
        if there == piece {
            candidate = Some(next);
            break;
        }
        if previous == Some(there) {
            // F' changes sign between the two pieces: the optimum is where they meet.
            // Only one epigraph may change holder there; both at once goes to Clarabel.
            let k = match (piece[0] != there[0], piece[1] != there[1]) {
                (true, false) => 0,
                (false, true) => 1,
                _ => return None,
            };
            let e = &epis[k];
            let (u1, g1) = e.form(piece[k], p.delta_0, eps);
            let (u2, g2) = e.form(there[k], p.delta_0, eps);
            if g1 == g2 {
                return None;
            }
            candidate = Some(((u2 - u1) / (g1 - g2)).clamp(l, h));
            break;
        }
        previous = Some(piece);
        d = next;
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
    use rand::SeedableRng;
    use rand::rngs::StdRng;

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
