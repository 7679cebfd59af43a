//! The path QP: one sparse QP over the elbow angles of every waypoint,
//! assembled directly in CSC form. The model is in the [module docs](super).

use clarabel::algebra::CscMatrix;
use clarabel::solver::IPSolver;

use super::{QpError, QpStatus, SolverSettings, bad_settings, build_solver, check_regularisation};
use crate::cancel::Cancel;
use crate::math::Real;

/// Settings of the path QP ([`solve_path_qp`]). Weights are per rad².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathQpSettings {
    /// w_1: weight on squared first differences (α_{k+1} − α_k)² (≥ 0).
    pub w_first: Real,
    /// w_2: weight on squared second differences (≥ 0).
    pub w_second: Real,
    /// w_r: weight on (α_k − r_k)², the pull to the reference (≥ 0).
    pub w_ref: Real,
    /// ε: the tiny diagonal ε Σ α_k² that makes P positive definite (> 0, ≤ 1e-2).
    pub regularisation: Real,
    /// The longest path accepted (≥ 1).
    pub max_waypoints: usize,
    /// Interior-point knobs.
    pub solver: SolverSettings,
}

impl Default for PathQpSettings {
    fn default() -> Self {
        Self {
            w_first: 1.0,
            w_second: 10.0,
            w_ref: 0.1,
            regularisation: 1e-9,
            max_waypoints: 100_000,
            solver: SolverSettings::default(),
        }
    }
}

impl PathQpSettings {
    /// Checks the ranges documented on each field.
    ///
    /// # Errors
    /// [`QpError::BadSettings`] naming the first bad field.
    pub fn validate(&self) -> Result<(), QpError> {
        for (name, v) in [
            ("w_first", self.w_first),
            ("w_second", self.w_second),
            ("w_ref", self.w_ref),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad_settings(format!("{name} = {v} must be finite and ≥ 0")));
            }
        }
        check_regularisation(self.regularisation)?;
        if self.max_waypoints == 0 {
            return Err(bad_settings("max_waypoints must be at least 1"));
        }
        self.solver.validate()
    }
}

/// One path QP over N waypoints, as plain data (radians).
///
/// The step from waypoint k to k + 1 is `s_k = α_{k+1} − g_k α_k + c_k` with a gain g_k and a
/// shift c_k per step: the plain difference `α_{k+1} − α_k` when both are left empty (g = 1,
/// c = 0), or a linearised change of coordinates between consecutive waypoints, e.g. α_k as
/// offsets from a corridor whose own steps are c_k and whose coordinate maps into the next
/// waypoint's with slope g_k (the path planner's continuous elbow coordinate). Smoothness and
/// rate limits are on these steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathProblem<'a> {
    /// The reference r_k (rad), e.g. the centre of the DP corridor; N entries.
    pub reference: &'a [Real],
    /// Lower bounds lo_k (rad); N entries.
    pub lo: &'a [Real],
    /// Upper bounds hi_k (rad); N entries, hi_k ≥ lo_k.
    pub hi: &'a [Real],
    /// Per-step rate limits (rad, ≥ 0): |s_k| ≤ rate_k; N − 1 entries.
    pub rate: &'a [Real],
    /// Per-step gains g_k (dimensionless): N − 1 entries, or empty for g_k = 1.
    pub gain: &'a [Real],
    /// Per-step shifts c_k (rad): N − 1 entries, or empty for c_k = 0.
    pub shift: &'a [Real],
}

impl PathProblem<'_> {
    /// The number of waypoints N.
    pub fn len(&self) -> usize {
        self.reference.len()
    }

    /// `true` for a path without waypoints (always rejected by [`PathProblem::validate`]).
    pub fn is_empty(&self) -> bool {
        self.reference.is_empty()
    }

    /// g_k of step k (1 when no gains are given).
    fn gain_of(&self, k: usize) -> Real {
        self.gain.get(k).copied().unwrap_or(1.0)
    }

    /// c_k of step k (0 when no shifts are given).
    fn shift_of(&self, k: usize) -> Real {
        self.shift.get(k).copied().unwrap_or(0.0)
    }

    /// The step s_k = α_{k+1} − g_k α_k + c_k of `alpha` (N entries), k < N − 1.
    pub fn step(&self, alpha: &[Real], k: usize) -> Real {
        alpha[k + 1] - self.gain_of(k) * alpha[k] + self.shift_of(k)
    }

    /// Checks lengths, finiteness, lo ≤ hi and rate ≥ 0.
    ///
    /// # Errors
    /// The first problem found, as a [`QpError`].
    pub fn validate(&self, settings: &PathQpSettings) -> Result<(), QpError> {
        let n = self.len();
        if n == 0 || n > settings.max_waypoints {
            return Err(QpError::WaypointCount {
                given: n,
                max: settings.max_waypoints,
            });
        }
        for (field, v, expected) in [
            ("lo", self.lo, n),
            ("hi", self.hi, n),
            ("rate", self.rate, n - 1),
        ] {
            if v.len() != expected {
                return Err(QpError::LengthMismatch {
                    field,
                    expected,
                    given: v.len(),
                });
            }
        }
        for (field, v) in [("gain", self.gain), ("shift", self.shift)] {
            if !v.is_empty() && v.len() != n - 1 {
                return Err(QpError::LengthMismatch {
                    field,
                    expected: n - 1,
                    given: v.len(),
                });
            }
        }
        for (name, v) in [
            ("reference", self.reference),
            ("lo", self.lo),
            ("hi", self.hi),
            ("rate", self.rate),
            ("gain", self.gain),
            ("shift", self.shift),
        ] {
            if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                return Err(QpError::NotFinite {
                    field: format!("{name}[{k}]"),
                    value: v[k],
                });
            }
        }
        if let Some(k) = (0..n).find(|&k| self.lo[k] > self.hi[k]) {
            return Err(QpError::EmptyInterval {
                field: format!("lo[{k}]..hi[{k}]"),
                lo: self.lo[k],
                hi: self.hi[k],
            });
        }
        if let Some(k) = self.rate.iter().position(|&r| r < 0.0) {
            return Err(QpError::Negative {
                field: format!("rate[{k}]"),
                value: self.rate[k],
            });
        }
        Ok(())
    }

    /// The true objective at `alpha` (N entries), including the ε term and the constant
    /// w_r Σ r_k².
    pub fn objective(&self, settings: &PathQpSettings, alpha: &[Real]) -> Real {
        debug_assert_eq!(alpha.len(), self.len());
        let s = settings;
        let steps: Vec<Real> = (0..alpha.len().saturating_sub(1))
            .map(|k| self.step(alpha, k))
            .collect();
        let first: Real = steps.iter().map(|d| d * d).sum();
        let second: Real = steps.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum();
        let track: Real = alpha
            .iter()
            .zip(self.reference)
            .map(|(a, r)| (a - r).powi(2))
            .sum();
        let reg: Real = alpha.iter().map(|a| a * a).sum();
        s.w_first * first + s.w_second * second + s.w_ref * track + s.regularisation * reg
    }
}

/// The answer of a path QP.
#[derive(Debug, Clone, PartialEq)]
pub struct PathSolution {
    /// α*_k (rad), N entries, each clamped into [lo_k, hi_k]; empty unless
    /// `status.has_solution()`.
    pub alpha: Vec<Real>,
    /// The true objective at α*, NaN if there is no solution.
    pub objective: Real,
    /// Interior-point iterations taken.
    pub iterations: u32,
    /// How the solve ended.
    pub status: QpStatus,
}

/// H = ½P as three bands (diagonal, first and second super-diagonal) and the linear term q,
/// accumulated from the squared affine rows of the objective.
struct Bands {
    diag: Vec<Real>,
    off1: Vec<Real>,
    off2: Vec<Real>,
    q: Vec<Real>,
}

impl Bands {
    /// Adds `w (Σ_i a_i α_{first+i} + c)²` for up to three consecutive coefficients `a`.
    fn add(&mut self, w: Real, first: usize, a: &[Real], c: Real) {
        for (i, ai) in a.iter().enumerate() {
            self.q[first + i] += 2.0 * w * c * ai;
            self.diag[first + i] += w * ai * ai;
            for (j, aj) in a.iter().enumerate().skip(i + 1) {
                let band = if j - i == 1 {
                    &mut self.off1
                } else {
                    &mut self.off2
                };
                band[first + i] += w * ai * aj;
            }
        }
    }
}

/// The upper triangle of P for the path QP, in CSC (column j holds rows j−2, j−1, j), and q.
fn path_objective(s: &PathQpSettings, p: &PathProblem<'_>) -> (CscMatrix<Real>, Vec<Real>) {
    let n = p.len();
    // H = w_1 Σ (step rows)ᵀ(step rows) + w_2 Σ (difference of step rows)ᵀ(…) + (w_r + ε) I;
    // P = 2H and q = 2 Σ w c a − 2 w_r r.
    let mut h = Bands {
        diag: vec![s.w_ref + s.regularisation; n],
        off1: vec![0.0; n.saturating_sub(1)],
        off2: vec![0.0; n.saturating_sub(2)],
        q: p.reference.iter().map(|r| -2.0 * s.w_ref * r).collect(),
    };
    for k in 0..n.saturating_sub(1) {
        // s_k = α_{k+1} − g_k α_k + c_k
        h.add(s.w_first, k, &[-p.gain_of(k), 1.0], p.shift_of(k));
    }
    for k in 0..n.saturating_sub(2) {
        // s_{k+1} − s_k = α_{k+2} − (g_{k+1} + 1) α_{k+1} + g_k α_k + c_{k+1} − c_k
        h.add(
            s.w_second,
            k,
            &[p.gain_of(k), -(p.gain_of(k + 1) + 1.0), 1.0],
            p.shift_of(k + 1) - p.shift_of(k),
        );
    }
    let nnz = n + h.off1.len() + h.off2.len();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(nnz);
    let mut nzval = Vec::with_capacity(nnz);
    for j in 0..n {
        colptr.push(rowval.len());
        if j >= 2 {
            rowval.push(j - 2);
            nzval.push(2.0 * h.off2[j - 2]);
        }
        if j >= 1 {
            rowval.push(j - 1);
            nzval.push(2.0 * h.off1[j - 1]);
        }
        rowval.push(j);
        nzval.push(2.0 * h.diag[j]);
    }
    colptr.push(rowval.len());
    (CscMatrix::new(n, n, colptr, rowval, nzval), h.q)
}

/// A and b for the path QP. Rows: α_k ≤ hi_k (k), −α_k ≤ −lo_k (N + k),
/// α_{k+1} − g_k α_k ≤ rate_k − c_k (2N + k), g_k α_k − α_{k+1} ≤ rate_k + c_k (3N − 1 + k).
fn path_constraints(p: &PathProblem<'_>) -> (CscMatrix<Real>, Vec<Real>) {
    let n = p.len();
    let steps = n - 1;
    let m = 2 * n + 2 * steps;
    let (up, down) = (2 * n, 2 * n + steps);
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(6 * n);
    let mut nzval = Vec::with_capacity(6 * n);
    for j in 0..n {
        colptr.push(rowval.len());
        // In increasing row order: j < N + j < up + j − 1 < up + j < down + j − 1 < down + j.
        rowval.push(j);
        nzval.push(1.0);
        rowval.push(n + j);
        nzval.push(-1.0);
        if j >= 1 {
            rowval.push(up + j - 1); // α_j − g α_{j−1} ≤ rate_{j−1} − c_{j−1}
            nzval.push(1.0);
        }
        if j < steps {
            rowval.push(up + j); // α_{j+1} − g_j α_j ≤ rate_j − c_j
            nzval.push(-p.gain_of(j));
        }
        if j >= 1 {
            rowval.push(down + j - 1); // g α_{j−1} − α_j ≤ rate_{j−1} + c_{j−1}
            nzval.push(-1.0);
        }
        if j < steps {
            rowval.push(down + j); // g_j α_j − α_{j+1} ≤ rate_j + c_j
            nzval.push(p.gain_of(j));
        }
    }
    colptr.push(rowval.len());
    let mut b = Vec::with_capacity(m);
    b.extend_from_slice(p.hi);
    b.extend(p.lo.iter().map(|&l| -l));
    b.extend((0..steps).map(|k| p.rate[k] - p.shift_of(k)));
    b.extend((0..steps).map(|k| p.rate[k] + p.shift_of(k)));
    (CscMatrix::new(m, n, colptr, rowval, nzval), b)
}

/// Solves the path QP: the smoothest elbow-angle profile within the per-waypoint bounds and the
/// per-step rate limits, pulled towards the reference.
///
/// The bounds and rate rows hold to the interior-point tolerance (`settings.solver`), not
/// exactly; a caller that needs a strict bound tightens what it passes by a margin.
///
/// # Examples
/// ```
/// use elbowroom::qp::{solve_path_qp, PathProblem, PathQpSettings, QpStatus};
/// let reference = [0.0, 1.0, 0.0, 1.0];
/// let (lo, hi, rate) = ([-1.0; 4], [0.5; 4], [0.3; 3]);
/// let problem = PathProblem {
///     reference: &reference, lo: &lo, hi: &hi, rate: &rate, gain: &[], shift: &[],
/// };
/// let sol = solve_path_qp(&PathQpSettings::default(), &problem).unwrap();
/// assert_eq!(sol.status, QpStatus::Solved);
/// assert!(sol.alpha.windows(2).all(|w| (w[1] - w[0]).abs() <= 0.3 + 1e-7));
/// ```
///
/// # Errors
/// [`QpError`] for invalid settings or input (lengths, NaN/∞, lo > hi, negative rate);
/// infeasibility is an outcome ([`QpStatus`]), not an error.
pub fn solve_path_qp(
    settings: &PathQpSettings,
    problem: &PathProblem<'_>,
) -> Result<PathSolution, QpError> {
    solve_path_qp_cancellable(settings, problem, &Cancel::never())
}

/// [`solve_path_qp`] that stops between interior-point iterations once `cancel` is cancelled
/// (status [`QpStatus::NotSolved`]); the caller tells a stop from a failure by asking `cancel`.
///
/// # Errors
/// As [`solve_path_qp`].
pub fn solve_path_qp_cancellable(
    settings: &PathQpSettings,
    problem: &PathProblem<'_>,
    cancel: &Cancel,
) -> Result<PathSolution, QpError> {
    settings.validate()?;
    problem.validate(settings)?;
    let (p, q) = path_objective(settings, problem);
    let (a, b) = path_constraints(problem);
    let mut solver = build_solver(&p, &q, &a, &b, settings.solver)?;
    if cancel.can_cancel() {
        let cancel = cancel.clone();
        solver.set_termination_callback(move |_| cancel.is_cancelled());
    }
    solver.solve();
    let sol = &solver.solution;
    let status = QpStatus::from(sol.status);
    if !status.has_solution() {
        return Ok(PathSolution {
            alpha: Vec::new(),
            objective: Real::NAN,
            iterations: sol.iterations,
            status,
        });
    }
    let alpha: Vec<Real> = sol
        .x
        .iter()
        .zip(problem.lo.iter().zip(problem.hi))
        .map(|(&x, (&lo, &hi))| x.clamp(lo, hi))
        .collect();
    Ok(PathSolution {
        objective: problem.objective(settings, &alpha),
        alpha,
        iterations: sol.iterations,
        status,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::test_support::{FEAS_TOL, OBJ_TOL, any_real};
    use proptest::prelude::*;
    use rand::rngs::StdRng;
    /// Agreement between two solvers of the same QP (rad).
    const SOLVER_TOL: Real = 1e-6;
    use rand::{RngExt, SeedableRng};

    // ----- path QP ---------------------------------------------------------------------------

    struct OwnedPath {
        reference: Vec<Real>,
        lo: Vec<Real>,
        hi: Vec<Real>,
        rate: Vec<Real>,
        gain: Vec<Real>,
        shift: Vec<Real>,
    }

    impl OwnedPath {
        /// Step k of `alpha` under this problem's gains and shifts (before the rates exist).
        fn view_steps(&self, alpha: &[Real], k: usize) -> Real {
            let g = self.gain.get(k).copied().unwrap_or(1.0);
            alpha[k + 1] - g * alpha[k] + self.shift.get(k).copied().unwrap_or(0.0)
        }

        fn view(&self) -> PathProblem<'_> {
            PathProblem {
                reference: &self.reference,
                lo: &self.lo,
                hi: &self.hi,
                rate: &self.rate,
                gain: &self.gain,
                shift: &self.shift,
            }
        }
    }

    /// The largest constraint violation of `alpha` (0 when feasible).
    fn path_violation(p: &PathProblem<'_>, alpha: &[Real]) -> Real {
        let mut v: Real = 0.0;
        for ((a, lo), hi) in alpha.iter().zip(p.lo).zip(p.hi) {
            v = v.max(lo - a).max(a - hi);
        }
        for (k, rate) in p.rate.iter().enumerate() {
            v = v.max(p.step(alpha, k).abs() - rate);
        }
        v
    }

    /// A random path with a known feasible base path; the reference jumps, so the bounds and
    /// rate limits are active. With `coupled`, random gains in [0.8, 1.2] and shifts in
    /// [−0.05, 0.05] per step (the rates are then set from the base path's own steps). Returns
    /// the problem and the base path.
    fn random_path(rng: &mut StdRng, n: usize, coupled: bool) -> (OwnedPath, Vec<Real>) {
        let mut base: Vec<Real> = Vec::with_capacity(n);
        let mut a: Real = rng.random_range(-1.0..1.0);
        for _ in 0..n {
            base.push(a);
            a += rng.random_range(-0.05..0.05);
        }
        let reference = base
            .iter()
            .enumerate()
            .map(|(k, b)| {
                b + if (k / 7) % 2 == 0 { 0.4 } else { -0.4 } + rng.random_range(-0.1..0.1)
            })
            .collect();
        let lo = base
            .iter()
            .map(|b| b - rng.random_range(0.0..0.3))
            .collect();
        let hi = base
            .iter()
            .map(|b| b + rng.random_range(0.0..0.3))
            .collect();
        let (gain, shift): (Vec<Real>, Vec<Real>) = if coupled {
            (0..n.saturating_sub(1))
                .map(|_| (rng.random_range(0.8..1.2), rng.random_range(-0.05..0.05)))
                .unzip()
        } else {
            (Vec::new(), Vec::new())
        };
        let mut owned = OwnedPath {
            reference,
            lo,
            hi,
            rate: Vec::new(),
            gain,
            shift,
        };
        owned.rate = (0..n.saturating_sub(1))
            .map(|k| owned.view_steps(&base, k).abs() + rng.random_range(0.0..0.02))
            .collect();
        (owned, base)
    }

    fn lerp(a: &[Real], b: &[Real], t: Real) -> Vec<Real> {
        a.iter().zip(b).map(|(x, y)| x + t * (y - x)).collect()
    }

    #[test]
    fn path_random_problems_are_feasible_and_locally_optimal() {
        let mut rng = StdRng::seed_from_u64(0x9a7);
        let s = PathQpSettings::default();
        for (&n, coupled) in [1, 2, 3, 5, 20, 200]
            .iter()
            .flat_map(|n| [(n, false), (n, true)])
        {
            for _ in 0..6 {
                let (owned, base) = random_path(&mut rng, n, coupled);
                let p = owned.view();
                let sol = solve_path_qp(&s, &p).unwrap();
                assert!(sol.status.has_solution(), "n = {n}: {:?}", sol.status);
                assert_eq!(sol.alpha.len(), n);
                let viol = path_violation(&p, &sol.alpha);
                assert!(viol <= FEAS_TOL, "n = {n}: violation {viol:e}");
                let f = p.objective(&s, &sol.alpha);
                assert!((f - sol.objective).abs() <= 1e-12 * (1.0 + f.abs()));
                let tol = OBJ_TOL * (1.0 + f.abs());
                // Feasible reference points: the base path and, when feasible, the clamped
                // reference.
                let clamped: Vec<Real> = (0..n)
                    .map(|k| p.reference[k].clamp(p.lo[k], p.hi[k]))
                    .collect();
                let mut anchors = vec![base.clone()];
                if path_violation(&p, &clamped) == 0.0 {
                    anchors.push(clamped);
                }
                // Shifts of the base path by a constant keep the plain rate rows and stay in
                // bounds (with gains ≠ 1 they would not).
                let up = (0..n)
                    .map(|k| p.hi[k] - base[k])
                    .fold(Real::INFINITY, Real::min);
                let down = (0..n)
                    .map(|k| base[k] - p.lo[k])
                    .fold(Real::INFINITY, Real::min);
                if !coupled {
                    anchors.push(base.iter().map(|b| b + up).collect());
                    anchors.push(base.iter().map(|b| b - down).collect());
                }
                for anchor in &anchors {
                    assert!(path_violation(&p, anchor) <= 1e-12);
                    assert!(
                        f <= p.objective(&s, anchor) + tol,
                        "n = {n}: worse than a feasible point"
                    );
                    // Directional check towards each feasible point (convex combinations are
                    // feasible): no descent along any feasible direction.
                    for t in [1e-4, 1e-3, 1e-2, 0.1, 0.5] {
                        let moved = lerp(&sol.alpha, anchor, t);
                        assert!(
                            p.objective(&s, &moved) >= f - tol,
                            "n = {n}: descent towards a feasible point at t = {t}"
                        );
                    }
                }
                // Tiny random perturbations that stay as feasible as the solution.
                for _ in 0..20 {
                    let moved: Vec<Real> = sol
                        .alpha
                        .iter()
                        .map(|a| a + rng.random_range(-1e-4..1e-4))
                        .collect();
                    if path_violation(&p, &moved) <= viol {
                        assert!(
                            p.objective(&s, &moved) >= f - tol,
                            "n = {n}: random descent"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn path_linear_reference_is_reproduced_in_closed_form() {
        // With w_1 = 0 a linear reference has zero second differences, so H(sr) = w_r r for
        // s = w_r / (w_r + ε): α* = s r exactly, with no constraint active.
        let s = PathQpSettings {
            w_first: 0.0,
            w_second: 3.0,
            w_ref: 1.0,
            regularisation: 1e-6,
            ..PathQpSettings::default()
        };
        let n = 50;
        let reference: Vec<Real> = (0..n).map(|k| 0.3 + 0.01 * k as Real).collect();
        let lo = vec![-10.0; n];
        let hi = vec![10.0; n];
        let rate = vec![1.0; n - 1];
        let p = PathProblem {
            reference: &reference,
            lo: &lo,
            hi: &hi,
            rate: &rate,
            gain: &[],
            shift: &[],
        };
        let sol = solve_path_qp(&s, &p).unwrap();
        assert_eq!(sol.status, QpStatus::Solved);
        let scale = s.w_ref / (s.w_ref + s.regularisation);
        for (a, r) in sol.alpha.iter().zip(&reference) {
            assert!((a - scale * r).abs() <= SOLVER_TOL, "{a} vs {}", scale * r);
        }
    }

    #[test]
    fn path_unconstrained_matches_dense_normal_equations() {
        // No constraint active: α* solves (w_1 D1ᵀD1 + w_2 D2ᵀD2 + (w_r + ε) I) α = w_r r,
        // the smoothest interpolation of r. D1, D2 are built densely here, independently of the
        // banded assembly.
        let s = PathQpSettings {
            w_first: 0.7,
            w_second: 5.0,
            w_ref: 0.3,
            ..PathQpSettings::default()
        };
        let n = 40;
        let mut rng = StdRng::seed_from_u64(3);
        let reference: Vec<Real> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let d1 = nalgebra::DMatrix::from_fn(n - 1, n, |i, j| {
            if j == i + 1 {
                1.0
            } else if j == i {
                -1.0
            } else {
                0.0
            }
        });
        let d2 = nalgebra::DMatrix::from_fn(n - 2, n, |i, j| match j.wrapping_sub(i) {
            0 | 2 => 1.0,
            1 => -2.0,
            _ => 0.0,
        });
        let h = d1.transpose() * &d1 * s.w_first
            + d2.transpose() * &d2 * s.w_second
            + nalgebra::DMatrix::<Real>::identity(n, n) * (s.w_ref + s.regularisation);
        let rhs = nalgebra::DVector::from_column_slice(&reference) * s.w_ref;
        let expected = h.lu().solve(&rhs).expect("H is positive definite");
        let (lo, hi, rate) = (vec![-10.0; n], vec![10.0; n], vec![10.0; n - 1]);
        let p = PathProblem {
            reference: &reference,
            lo: &lo,
            hi: &hi,
            rate: &rate,
            gain: &[],
            shift: &[],
        };
        let sol = solve_path_qp(&s, &p).unwrap();
        assert_eq!(sol.status, QpStatus::Solved);
        for (a, e) in sol.alpha.iter().zip(expected.iter()) {
            assert!((a - e).abs() <= SOLVER_TOL, "{a} vs {e}");
        }
    }

    #[test]
    fn path_gains_and_shifts_match_dense_normal_equations() {
        // No constraint active: with steps s = Mα + c (M[k][k] = −g_k, M[k][k+1] = 1) and their
        // differences T s, α* solves (w_1 MᵀM + w_2 (TM)ᵀTM + (w_r + ε) I) α
        // = w_r r − w_1 Mᵀc − w_2 (TM)ᵀ T c, built densely here from the definition.
        let s = PathQpSettings {
            w_first: 0.7,
            w_second: 5.0,
            w_ref: 0.3,
            ..PathQpSettings::default()
        };
        let n = 40;
        let mut rng = StdRng::seed_from_u64(5);
        let reference: Vec<Real> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let gain: Vec<Real> = (0..n - 1).map(|_| rng.random_range(0.5..1.5)).collect();
        let shift: Vec<Real> = (0..n - 1).map(|_| rng.random_range(-0.3..0.3)).collect();
        let m = nalgebra::DMatrix::from_fn(n - 1, n, |i, j| {
            if j == i + 1 {
                1.0
            } else if j == i {
                -gain[i]
            } else {
                0.0
            }
        });
        let t = nalgebra::DMatrix::from_fn(n - 2, n - 1, |i, j| {
            if j == i + 1 {
                1.0
            } else if j == i {
                -1.0
            } else {
                0.0
            }
        });
        let c = nalgebra::DVector::from_column_slice(&shift);
        let tm = &t * &m;
        let h = m.transpose() * &m * s.w_first
            + tm.transpose() * &tm * s.w_second
            + nalgebra::DMatrix::<Real>::identity(n, n) * (s.w_ref + s.regularisation);
        let rhs = nalgebra::DVector::from_column_slice(&reference) * s.w_ref
            - m.transpose() * &c * s.w_first
            - tm.transpose() * (&t * &c) * s.w_second;
        let expected = h.lu().solve(&rhs).expect("H is positive definite");
        let (lo, hi, rate) = (vec![-10.0; n], vec![10.0; n], vec![10.0; n - 1]);
        let p = PathProblem {
            reference: &reference,
            lo: &lo,
            hi: &hi,
            rate: &rate,
            gain: &gain,
            shift: &shift,
        };
        let sol = solve_path_qp(&s, &p).unwrap();
        assert_eq!(sol.status, QpStatus::Solved);
        for (a, e) in sol.alpha.iter().zip(expected.iter()) {
            assert!((a - e).abs() <= SOLVER_TOL, "{a} vs {e}");
        }
        let alpha = nalgebra::DVector::from_column_slice(&sol.alpha);
        let steps = &m * &alpha + &c;
        for k in 0..n - 1 {
            assert!((p.step(&sol.alpha, k) - steps[k]).abs() <= 1e-12);
        }
    }

    #[test]
    fn path_infeasible_is_an_outcome() {
        let s = PathQpSettings::default();
        let reference = [0.0, 1.0, 2.0];
        // Waypoints pinned 1 rad apart with a 0.5 rad rate limit.
        let (lo, hi, rate) = ([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [0.5, 0.5]);
        let p = PathProblem {
            reference: &reference,
            lo: &lo,
            hi: &hi,
            rate: &rate,
            gain: &[],
            shift: &[],
        };
        let sol = solve_path_qp(&s, &p).unwrap();
        assert!(sol.status.is_infeasible(), "{:?}", sol.status);
        assert!(sol.alpha.is_empty() && sol.objective.is_nan());
    }

    #[test]
    fn path_rejects_bad_input_without_panicking() {
        let s = PathQpSettings::default();
        let r = [0.0, 0.1, 0.2];
        let (lo, hi, rate) = ([-1.0; 3], [1.0; 3], [0.5; 2]);
        let ok = PathProblem {
            reference: &r,
            lo: &lo,
            hi: &hi,
            rate: &rate,
            gain: &[],
            shift: &[],
        };
        assert!(solve_path_qp(&s, &ok).is_ok());
        let nan = [0.0, Real::NAN, 0.2];
        let swapped = [2.0, -1.0, 1.0]; // lo[0] > hi[0]
        let neg = [0.5, -0.5];
        let short = [0.5];
        let cases = [
            (
                PathProblem {
                    reference: &[],
                    lo: &[],
                    hi: &[],
                    rate: &[],
                    gain: &[],
                    shift: &[],
                },
                "waypoint",
            ),
            (
                PathProblem {
                    reference: &nan,
                    ..ok
                },
                "not finite",
            ),
            (PathProblem { lo: &swapped, ..ok }, "lower bound"),
            (PathProblem { rate: &neg, ..ok }, "negative"),
            (PathProblem { rate: &short, ..ok }, "entries"),
            (PathProblem { hi: &rate, ..ok }, "entries"),
            (PathProblem { gain: &short, ..ok }, "entries"),
            (
                PathProblem {
                    shift: &[0.0, Real::INFINITY],
                    ..ok
                },
                "not finite",
            ),
        ];
        for (p, msg) in cases {
            let e = solve_path_qp(&s, &p).unwrap_err();
            assert!(e.to_string().contains(msg), "{e}");
        }
        let tight = PathQpSettings {
            max_waypoints: 2,
            ..s
        };
        assert!(matches!(
            solve_path_qp(&tight, &ok),
            Err(QpError::WaypointCount { given: 3, max: 2 })
        ));
    }

    #[test]
    fn path_ten_thousand_waypoints() {
        let mut rng = StdRng::seed_from_u64(10_000);
        let (owned, base) = random_path(&mut rng, 10_000, true);
        let p = owned.view();
        let s = PathQpSettings::default();
        let sol = solve_path_qp(&s, &p).unwrap();
        assert!(sol.status.has_solution(), "{:?}", sol.status);
        assert!(path_violation(&p, &sol.alpha) <= FEAS_TOL);
        let f = p.objective(&s, &sol.alpha);
        assert!(f <= p.objective(&s, &base) + OBJ_TOL * (1.0 + f.abs()));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn path_never_panics(
            values in prop::collection::vec((any_real(), any_real(), any_real(), any_real()), 0..12),
            coupling in prop::collection::vec((any_real(), any_real()), 0..12),
            drop_one in any::<bool>(),
        ) {
            let reference: Vec<Real> = values.iter().map(|v| v.0).collect();
            let lo: Vec<Real> = values.iter().map(|v| v.1).collect();
            let hi: Vec<Real> = values.iter().map(|v| v.2).collect();
            let mut rate: Vec<Real> = values.iter().skip(1).map(|v| v.3).collect();
            if drop_one {
                rate.pop();
            }
            let gain: Vec<Real> = coupling.iter().map(|v| v.0).collect();
            let shift: Vec<Real> = coupling.iter().map(|v| v.1).collect();
            let p = PathProblem {
                reference: &reference, lo: &lo, hi: &hi, rate: &rate, gain: &gain, shift: &shift,
            };
            if let Ok(sol) = solve_path_qp(&PathQpSettings::default(), &p) {
                prop_assert_eq!(sol.status.has_solution(), sol.alpha.len() == p.len());
            }
        }
    }
}
