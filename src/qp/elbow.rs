//! The per-cycle elbow QP: the problem as plain data, a workspace set
//! up once per session and updated in place, and a one-shot solve for comparisons. The model
//! is in the [module docs](super).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver};

use super::certificate::certified_elbow;
use super::{
    QpError, QpStatus, SolverSettings, bad_settings, build_solver, check_finite, check_nonnegative,
    check_regularisation, solver_error,
};
use crate::math::Real;

/// Settings of the per-cycle elbow QP ([`ElbowQp`]). Weights are per unit of the squared
/// quantity they multiply (rad⁻², margin⁻¹, m⁻¹).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSettings {
    /// w_s: weight on δ² = (α − α_c)², continuity with the previous elbow angle (≥ 0).
    pub w_smooth: Real,
    /// w_p: weight on (δ − δ_pref)², pull towards a preferred elbow angle (≥ 0).
    pub w_pref: Real,
    /// w_m: reward per unit of the joint-margin epigraph m (≥ 0).
    pub w_margin: Real,
    /// w_c: reward per metre of the clearance epigraph c (≥ 0).
    pub w_clearance: Real,
    /// ε: the tiny diagonal ε(δ² + m² + c²) that makes P positive definite (> 0, ≤ 1e-2).
    pub regularisation: Real,
    /// Joint-margin rows the workspace holds; 14 covers both limits of 7 joints. With 0 the
    /// workspace takes no margin rows and leaves the m variable out.
    pub margin_rows: usize,
    /// Clearance rows the workspace holds, one per link–obstacle pair in range. With 0 the
    /// workspace takes no clearance rows and leaves the c variable out.
    pub clearance_rows: usize,
    /// Try the closed-form candidate first: the QP is one-dimensional in δ once the epigraphs
    /// sit on their lowest rows, so its optimum usually follows from the piece of the lower
    /// envelope it lies on. The candidate is returned only if it satisfies the KKT conditions
    /// (primal feasibility, stationarity, non-negative multipliers) to 1e-9, which for this
    /// strictly convex QP proves it is the unique optimum; otherwise Clarabel solves the QP.
    /// Off, Clarabel solves every problem that has rows.
    pub certify_first: bool,
    /// Interior-point knobs.
    pub solver: SolverSettings,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            certify_first: true,
            w_smooth: 1.0,
            w_pref: 0.1,
            w_margin: 0.1,
            w_clearance: 0.1,
            regularisation: 1e-6,
            margin_rows: 14,
            clearance_rows: 64,
            solver: SolverSettings::default(),
        }
    }
}

/// Upper bound on each capacity: keeps a typo from allocating gigabytes.
pub(super) const MAX_ROWS: usize = 4096;

impl QpSettings {
    /// Checks the ranges documented on each field.
    ///
    /// # Errors
    /// [`QpError::BadSettings`] naming the first bad field.
    pub fn validate(&self) -> Result<(), QpError> {
        for (name, v) in [
            ("w_smooth", self.w_smooth),
            ("w_pref", self.w_pref),
            ("w_margin", self.w_margin),
            ("w_clearance", self.w_clearance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad_settings(format!("{name} = {v} must be finite and ≥ 0")));
            }
        }
        check_regularisation(self.regularisation)?;
        for (name, v) in [
            ("margin_rows", self.margin_rows),
            ("clearance_rows", self.clearance_rows),
        ] {
            if v > MAX_ROWS {
                return Err(bad_settings(format!(
                    "{name} = {v} must be in 0..={MAX_ROWS}"
                )));
            }
        }
        self.solver.validate()
    }
}
/// A quantity linearised in δ at the linearisation point δ_0: `value + slope · (δ − δ_0)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinearRow {
    /// The value at δ_0: a normalised joint margin (dimensionless) or a signed clearance (metres,
    /// negative when penetrating).
    pub value: Real,
    /// d value / dδ at δ_0, per radian.
    pub slope: Real,
}

impl LinearRow {
    /// The linearisation evaluated at `delta` (radians), given the linearisation point `delta_0`.
    #[inline]
    pub fn at(&self, delta: Real, delta_0: Real) -> Real {
        self.value + self.slope * (delta - delta_0)
    }
}

/// One per-cycle elbow QP, as plain data. All angles are offsets δ = α − α_c from the continuity
/// angle α_c, in radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElbowProblem<'a> {
    /// Lower end of the chosen safe arc, unwrapped around α_c (rad).
    pub delta_lo: Real,
    /// Upper end of the chosen safe arc, unwrapped around α_c (rad); ≥ `delta_lo`.
    pub delta_hi: Real,
    /// The rate limit ω_max Δt (rad, ≥ 0): |δ| ≤ rate.
    pub rate: Real,
    /// The linearisation point δ_0 (rad).
    pub delta_0: Real,
    /// The trust-region radius ρ (rad, ≥ 0): |δ − δ_0| ≤ ρ.
    pub trust_radius: Real,
    /// The preferred offset δ_pref (rad), weighted by [`QpSettings::w_pref`].
    pub delta_pref: Real,
    /// Normalised joint margins linearised at δ_0 (dimensionless; slope per radian). At most
    /// [`QpSettings::margin_rows`].
    pub margins: &'a [LinearRow],
    /// Signed link–obstacle clearances linearised at δ_0 (metres; slope in m/rad). At most
    /// [`QpSettings::clearance_rows`].
    pub clearances: &'a [LinearRow],
    /// Every linearised clearance must stay ≥ d_min (metres).
    pub d_min: Real,
    /// Cap on the joint-margin epigraph m (dimensionless): beyond it more margin earns nothing.
    pub margin_cap: Real,
    /// Cap on the clearance epigraph c (metres).
    pub clearance_cap: Real,
}

impl ElbowProblem<'_> {
    /// Checks every field (finite, lo ≤ hi, rate and radius ≥ 0, row counts within `settings`).
    ///
    /// # Errors
    /// The first problem found, as a [`QpError`].
    pub fn validate(&self, settings: &QpSettings) -> Result<(), QpError> {
        for (name, v) in [
            ("delta_lo", self.delta_lo),
            ("delta_hi", self.delta_hi),
            ("rate", self.rate),
            ("delta_0", self.delta_0),
            ("trust_radius", self.trust_radius),
            ("delta_pref", self.delta_pref),
            ("d_min", self.d_min),
            ("margin_cap", self.margin_cap),
            ("clearance_cap", self.clearance_cap),
        ] {
            check_finite(name, v)?;
        }
        if self.delta_lo > self.delta_hi {
            return Err(QpError::EmptyInterval {
                field: "delta_lo..delta_hi".into(),
                lo: self.delta_lo,
                hi: self.delta_hi,
            });
        }
        check_nonnegative("rate", self.rate)?;
        check_nonnegative("trust_radius", self.trust_radius)?;
        check_rows(
            "joint-margin",
            "margins",
            self.margins,
            settings.margin_rows,
        )?;
        check_rows(
            "clearance",
            "clearances",
            self.clearances,
            settings.clearance_rows,
        )
    }

    /// The box on δ: the arc, the rate limit and the trust region intersected, `(lo, hi)`
    /// (empty when `lo > hi`).
    pub(super) fn delta_box(&self) -> (Real, Real) {
        (
            self.delta_lo
                .max(-self.rate)
                .max(self.delta_0 - self.trust_radius),
            self.delta_hi
                .min(self.rate)
                .min(self.delta_0 + self.trust_radius),
        )
    }

    /// The true objective at (δ, m, c), including the ε term and the constant w_p δ_pref².
    pub fn objective(
        &self,
        settings: &QpSettings,
        delta: Real,
        margin: Real,
        clearance: Real,
    ) -> Real {
        let s = settings;
        let dp = delta - self.delta_pref;
        s.w_smooth * delta * delta + s.w_pref * dp * dp
            - s.w_margin * margin
            - s.w_clearance * clearance
            + s.regularisation * (delta * delta + margin * margin + clearance * clearance)
    }
}

fn check_rows(
    kind: &'static str,
    name: &str,
    rows: &[LinearRow],
    capacity: usize,
) -> Result<(), QpError> {
    if rows.len() > capacity {
        return Err(QpError::TooManyRows {
            kind,
            given: rows.len(),
            capacity,
        });
    }
    // The field name is formatted only for a bad row: this runs on every solve, which must
    // not allocate.
    for (i, r) in rows.iter().enumerate() {
        if !(r.value.is_finite() && r.slope.is_finite()) {
            check_finite(&format!("{name}[{i}].value"), r.value)?;
            check_finite(&format!("{name}[{i}].slope"), r.slope)?;
        }
    }
    Ok(())
}

/// The answer of one elbow QP. The numeric fields are NaN unless `status.has_solution()`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSolution {
    /// δ* = α* − α_c (rad), inside the arc, rate and trust interval (clamped to it exactly).
    pub delta: Real,
    /// The joint-margin epigraph m* (dimensionless): the smallest linearised margin at δ*, or the
    /// cap if lower. (Exactly: min(that, w_m / 2ε), which is the same whenever w_m > 2ε·cap; with
    /// w_m = 0 it is min(that, 0).)
    pub margin: Real,
    /// The clearance epigraph c* (metres): the smallest linearised clearance at δ*, or the cap if
    /// lower (with the same caveat as `margin`, for w_c).
    pub clearance: Real,
    /// The true objective at the solution (see the module docs), NaN if there is none.
    pub objective: Real,
    /// Interior-point iterations taken (0 when `certified`).
    pub iterations: u32,
    /// How the solve ended.
    pub status: QpStatus,
    /// `true` when the optimum was found in closed form and proved optimal by the KKT conditions
    /// (see [`QpSettings::certify_first`]), with no interior-point solve.
    pub certified: bool,
}

impl QpSolution {
    /// A solve that ended without a solution: NaN fields, `status` saying why.
    pub(super) fn none(status: QpStatus, iterations: u32, certified: bool) -> Self {
        QpSolution {
            delta: Real::NAN,
            margin: Real::NAN,
            clearance: Real::NAN,
            objective: Real::NAN,
            iterations,
            status,
            certified,
        }
    }
}

/// Row and column layout of the elbow QP. A workspace with no margin rows (`km = 0`) has no m
/// column and no margin cap row, and one with no clearance rows (`kc = 0`) no c column, no
/// clearance, d_min or cap rows: an absent epigraph is decoupled from δ and sits at
/// `min(cap, w / 2ε)`, so leaving it out changes no answer and makes each interior-point
/// iteration cheaper (the obstacle-free step solves a 2-variable, 4-row QP instead of a
/// 3-variable, 7-row one).
#[derive(Debug, Clone, Copy)]
pub(super) struct ElbowLayout {
    pub(super) km: usize,
    pub(super) kc: usize,
}

impl ElbowLayout {
    /// Variables: δ, then m if `km > 0`, then c if `kc > 0`.
    fn n(&self) -> usize {
        1 + usize::from(self.km > 0) + usize::from(self.kc > 0)
    }
    pub(super) fn m_col(&self) -> Option<usize> {
        (self.km > 0).then_some(1)
    }
    pub(super) fn c_col(&self) -> Option<usize> {
        (self.kc > 0).then(|| 1 + usize::from(self.km > 0))
    }
    fn margin_row(&self, i: usize) -> usize {
        2 + i
    }
    fn clearance_row(&self, j: usize) -> usize {
        2 + self.km + j
    }
    fn d_min_row(&self, j: usize) -> usize {
        2 + self.km + self.kc + j
    }
    fn margin_cap_row(&self) -> Option<usize> {
        (self.km > 0).then_some(2 + self.km + 2 * self.kc)
    }
    fn clearance_cap_row(&self) -> Option<usize> {
        (self.kc > 0).then(|| 2 + self.km + 2 * self.kc + usize::from(self.km > 0))
    }
    fn rows(&self) -> usize {
        2 + self.km + 2 * self.kc + usize::from(self.km > 0) + usize::from(self.kc > 0)
    }
    /// Nonzeros in column δ: the two box rows, every margin, clearance and d_min row.
    fn delta_nnz(&self) -> usize {
        2 + self.km + 2 * self.kc
    }

    fn p_matrix(&self, s: &QpSettings) -> CscMatrix<Real> {
        let eps = s.regularisation;
        let n = self.n();
        let mut diag = vec![2.0 * eps; n];
        diag[0] = 2.0 * (s.w_smooth + s.w_pref + eps);
        CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), diag)
    }

    /// The constraint matrix pattern with the given δ-column values (length `delta_nnz`).
    fn a_matrix(&self, delta_col: &[Real]) -> CscMatrix<Real> {
        debug_assert_eq!(delta_col.len(), self.delta_nnz());
        let n0 = self.delta_nnz();
        let mut colptr = Vec::with_capacity(self.n() + 1);
        let mut rowval = Vec::with_capacity(n0 + self.km + self.kc + 2);
        let mut nzval = Vec::with_capacity(rowval.capacity());
        // Column δ: rows 0 (δ ≤ hi), 1 (−δ ≤ −lo), then margin, clearance and d_min rows, which
        // are contiguous and in increasing order.
        colptr.push(0);
        rowval.extend(0..n0);
        nzval.extend_from_slice(delta_col);
        // Column m: the margin rows and the margin cap.
        if let Some(cap) = self.margin_cap_row() {
            colptr.push(rowval.len());
            rowval.extend((0..self.km).map(|i| self.margin_row(i)));
            rowval.push(cap);
            nzval.extend(std::iter::repeat_n(1.0, self.km + 1));
        }
        // Column c: the clearance rows and the clearance cap.
        if let Some(cap) = self.clearance_cap_row() {
            colptr.push(rowval.len());
            rowval.extend((0..self.kc).map(|j| self.clearance_row(j)));
            rowval.push(cap);
            nzval.extend(std::iter::repeat_n(1.0, self.kc + 1));
        }
        colptr.push(rowval.len());
        CscMatrix::new(self.rows(), self.n(), colptr, rowval, nzval)
    }

    /// Writes the δ-column of A (`a`, the first `delta_nnz` nonzeros), b and q for `p`, which
    /// must have been validated against the capacities.
    fn fill(
        &self,
        s: &QpSettings,
        p: &ElbowProblem<'_>,
        a: &mut [Real],
        b: &mut [Real],
        q: &mut [Real],
    ) {
        let (lo, hi) = p.delta_box();
        a[0] = 1.0;
        b[0] = hi;
        a[1] = -1.0;
        b[1] = -lo;
        // Unused rows: zero coefficients, a right side one unit (or more) above the cap, so they
        // are never active and well scaled.
        let loose_m = p.margin_cap + 1.0 + p.margin_cap.abs();
        let loose_c = p.clearance_cap + 1.0 + p.clearance_cap.abs();
        for i in 0..self.km {
            let r = self.margin_row(i);
            // m − g δ ≤ m_i − g δ_0
            match p.margins.get(i) {
                Some(row) => {
                    a[r] = -row.slope;
                    b[r] = row.value - row.slope * p.delta_0;
                }
                None => {
                    a[r] = 0.0;
                    b[r] = loose_m;
                }
            }
        }
        for j in 0..self.kc {
            let (rc, rd) = (self.clearance_row(j), self.d_min_row(j));
            match p.clearances.get(j) {
                Some(row) => {
                    let at_zero = row.value - row.slope * p.delta_0;
                    // c − h δ ≤ c_j − h δ_0
                    a[rc] = -row.slope;
                    b[rc] = at_zero;
                    // −h δ ≤ c_j − h δ_0 − d_min
                    a[rd] = -row.slope;
                    b[rd] = at_zero - p.d_min;
                }
                None => {
                    a[rc] = 0.0;
                    b[rc] = loose_c;
                    a[rd] = 0.0;
                    b[rd] = 1.0;
                }
            }
        }
        q[0] = -2.0 * s.w_pref * p.delta_pref;
        if let (Some(r), Some(c)) = (self.margin_cap_row(), self.m_col()) {
            b[r] = p.margin_cap;
            q[c] = -s.w_margin;
        }
        if let (Some(r), Some(c)) = (self.clearance_cap_row(), self.c_col()) {
            b[r] = p.clearance_cap;
            q[c] = -s.w_clearance;
        }
    }

    /// The δ-column values, b and q of a neutral problem of unit scale, used to set the workspace
    /// up (and so to fix its equilibration) independently of the first real problem.
    fn neutral(&self) -> (Vec<Real>, Vec<Real>, Vec<Real>) {
        let mut a = vec![1.0; self.delta_nnz()];
        a[1] = -1.0;
        (a, vec![1.0; self.rows()], vec![0.0; self.n()])
    }
}

/// A reusable workspace for the per-cycle elbow QP: set up once per session, then each
/// [`ElbowQp::solve`] overwrites A, b and q in place and re-solves, with no new setup and no
/// allocation.
///
/// The answer depends only on the settings and the problem, never on earlier solves.
///
/// # Examples
/// ```
/// use elbowroom::qp::{ElbowProblem, ElbowQp, LinearRow, QpSettings, QpStatus};
/// let mut qp = ElbowQp::new(QpSettings::default()).unwrap();
/// let clearances = [LinearRow { value: 0.10, slope: 0.05 }];
/// let problem = ElbowProblem {
///     delta_lo: -0.5, delta_hi: 0.5, rate: 0.02, delta_0: 0.0, trust_radius: 0.1,
///     delta_pref: 0.3, margins: &[], clearances: &clearances,
///     d_min: 0.02, margin_cap: 1.0, clearance_cap: 0.2,
/// };
/// let sol = qp.solve(&problem).unwrap();
/// assert_eq!(sol.status, QpStatus::Solved);
/// assert!(sol.delta > 0.0 && sol.delta <= 0.02 + 1e-9); // pulled to δ_pref, held by the rate
/// ```
pub struct ElbowQp {
    settings: QpSettings,
    layout: ElbowLayout,
    solver: DefaultSolver<Real>,
    /// All nonzeros of A (the δ column first, then the constant m and c columns).
    a_nz: Vec<Real>,
    b: Vec<Real>,
    q: Vec<Real>,
}

impl std::fmt::Debug for ElbowQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ElbowQp")
            .field("settings", &self.settings)
            .field("rows", &self.layout.rows())
            .finish_non_exhaustive()
    }
}

impl ElbowQp {
    /// Validates `settings` and sets the solver up for problems with up to
    /// `settings.margin_rows` joint-margin and `settings.clearance_rows` clearance rows.
    ///
    /// # Errors
    /// [`QpError::BadSettings`], or [`QpError::Solver`] if Clarabel refuses the set-up.
    pub fn new(settings: QpSettings) -> Result<Self, QpError> {
        settings.validate()?;
        let layout = ElbowLayout {
            km: settings.margin_rows,
            kc: settings.clearance_rows,
        };
        let (delta_col, b, q) = layout.neutral();
        let p = layout.p_matrix(&settings);
        let a = layout.a_matrix(&delta_col);
        let a_nz = a.nzval.clone();
        let solver = build_solver(&p, &q, &a, &b, settings.solver)?;
        if !solver.is_data_update_allowed() {
            return Err(QpError::Solver {
                reason: "clarabel refuses in-place data updates for the elbow QP".into(),
            });
        }
        Ok(Self {
            settings,
            layout,
            solver,
            a_nz,
            b,
            q,
        })
    }

    /// The settings the workspace was built with.
    pub fn settings(&self) -> &QpSettings {
        &self.settings
    }

    /// Solves `problem`, reusing the set-up.
    ///
    /// # Errors
    /// [`QpError`] for invalid input (NaN/∞, lo > hi, negative rate or radius, too many rows);
    /// infeasibility is an outcome ([`QpStatus`]), not an error.
    pub fn solve(&mut self, problem: &ElbowProblem<'_>) -> Result<QpSolution, QpError> {
        problem.validate(&self.settings)?;
        if problem.margins.is_empty() && problem.clearances.is_empty() {
            return Ok(unconstrained_elbow(&self.settings, problem));
        }
        if self.settings.certify_first
            && let Some(sol) = certified_elbow(&self.settings, &self.layout, problem)
        {
            return Ok(sol);
        }
        let n0 = self.layout.delta_nnz();
        self.layout.fill(
            &self.settings,
            problem,
            &mut self.a_nz[..n0],
            &mut self.b,
            &mut self.q,
        );
        self.solver.update_A(&self.a_nz).map_err(solver_error)?;
        self.solver.update_b(&self.b).map_err(solver_error)?;
        self.solver.update_q(&self.q).map_err(solver_error)?;
        self.solver.solve();
        Ok(elbow_solution(
            &self.settings,
            &self.layout,
            problem,
            &self.solver,
        ))
    }
}

/// Solves one elbow QP with Clarabel, set up for it alone (no reuse, no closed-form candidate).
/// Same answers as [`ElbowQp::solve`] to the solver tolerances; slower per call. For comparisons
/// and one-off use.
///
/// # Errors
/// As [`ElbowQp::new`] and [`ElbowQp::solve`].
pub fn solve_elbow_qp(
    settings: &QpSettings,
    problem: &ElbowProblem<'_>,
) -> Result<QpSolution, QpError> {
    settings.validate()?;
    problem.validate(settings)?;
    let layout = ElbowLayout {
        km: settings.margin_rows,
        kc: settings.clearance_rows,
    };
    let (mut delta_col, mut b, mut q) = layout.neutral();
    layout.fill(settings, problem, &mut delta_col, &mut b, &mut q);
    let p = layout.p_matrix(settings);
    let a = layout.a_matrix(&delta_col);
    let mut solver = build_solver(&p, &q, &a, &b, settings.solver)?;
    solver.solve();
    Ok(elbow_solution(settings, &layout, problem, &solver))
}

/// The elbow QP when no margin or clearance row is present: the epigraphs decouple (each sits
/// at `min(cap, w/(2ε))`) and δ minimises a convex quadratic on an interval, so the exact
/// optimum is the clamped stationary point. Clarabel would return the same point to its
/// tolerance (tested), at about a hundred times the cost; its per-solve timers alone dominate a
/// 1 kHz step.
fn unconstrained_elbow(settings: &QpSettings, p: &ElbowProblem<'_>) -> QpSolution {
    let s = settings;
    let (lo, hi) = p.delta_box();
    if lo > hi {
        return QpSolution::none(QpStatus::PrimalInfeasible, 0, false);
    }
    let eps = s.regularisation;
    let delta = (s.w_pref * p.delta_pref / (s.w_smooth + s.w_pref + eps)).clamp(lo, hi);
    let margin = decoupled_epigraph(p.margin_cap, s.w_margin, eps);
    let clearance = decoupled_epigraph(p.clearance_cap, s.w_clearance, eps);
    QpSolution {
        delta,
        margin,
        clearance,
        objective: p.objective(settings, delta, margin, clearance),
        iterations: 0,
        status: QpStatus::Solved,
        certified: true,
    }
}

/// The optimum of an epigraph variable no row constrains: `−w v + ε v²` with `v ≤ cap`.
pub(super) fn decoupled_epigraph(cap: Real, w: Real, eps: Real) -> Real {
    cap.min(w / (2.0 * eps))
}

fn elbow_solution(
    settings: &QpSettings,
    layout: &ElbowLayout,
    problem: &ElbowProblem<'_>,
    solver: &DefaultSolver<Real>,
) -> QpSolution {
    let sol = &solver.solution;
    let status = QpStatus::from(sol.status);
    let iterations = sol.iterations;
    if !status.has_solution() {
        return QpSolution::none(status, iterations, false);
    }
    let p = problem;
    let (lo, hi) = p.delta_box();
    // The interior-point answer may sit ~1e-9 outside the hard interval; the interval is the
    // safe arc, so report a point inside it.
    let delta = sol.x[0].clamp(lo.min(hi), hi);
    let eps = settings.regularisation;
    let margin = layout.m_col().map_or_else(
        || decoupled_epigraph(p.margin_cap, settings.w_margin, eps),
        |c| sol.x[c],
    );
    let clearance = layout.c_col().map_or_else(
        || decoupled_epigraph(p.clearance_cap, settings.w_clearance, eps),
        |c| sol.x[c],
    );
    QpSolution {
        delta,
        margin,
        clearance,
        objective: p.objective(settings, delta, margin, clearance),
        iterations,
        status,
        certified: false,
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::qp::test_support::{FEAS_TOL, OBJ_TOL, any_real};
    use proptest::prelude::*;
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    /// Agreement between a reused workspace and a fresh one (same equilibration, same data).
    const REUSE_TOL: Real = 1e-10;
    /// Agreement between differently equilibrated solvers (workspace vs one-shot).
    const SOLVER_TOL: Real = 1e-6;
    /// Grid points for the brute-force elbow reference, before golden-section refinement.
    const GRID: usize = 2001;
    // ----- elbow QP: brute-force reference ---------------------------------------------------

    /// The feasible δ interval, from the box and the d_min rows, or None if empty.
    fn feasible_interval(p: &ElbowProblem<'_>) -> Option<(Real, Real)> {
        let mut lo = p.delta_lo.max(-p.rate).max(p.delta_0 - p.trust_radius);
        let mut hi = p.delta_hi.min(p.rate).min(p.delta_0 + p.trust_radius);
        for r in p.clearances {
            // value + slope (δ − δ_0) ≥ d_min
            if r.slope > 0.0 {
                lo = lo.max(p.delta_0 + (p.d_min - r.value) / r.slope);
            } else if r.slope < 0.0 {
                hi = hi.min(p.delta_0 + (p.d_min - r.value) / r.slope);
            } else if r.value < p.d_min {
                return None;
            }
        }
        (lo <= hi).then_some((lo, hi))
    }

    /// The optimal epigraph values (m, c) for a fixed δ.
    fn best_epigraph(s: &QpSettings, p: &ElbowProblem<'_>, delta: Real) -> (Real, Real) {
        let eps = s.regularisation;
        let m_bound = p
            .margins
            .iter()
            .map(|r| r.at(delta, p.delta_0))
            .fold(p.margin_cap, Real::min);
        let c_bound = p
            .clearances
            .iter()
            .map(|r| r.at(delta, p.delta_0))
            .fold(p.clearance_cap, Real::min);
        // argmin −w m + ε m² over m ≤ bound is min(bound, w / 2ε).
        (
            m_bound.min(s.w_margin / (2.0 * eps)),
            c_bound.min(s.w_clearance / (2.0 * eps)),
        )
    }

    /// The objective with m, c at their optimum for δ: convex in δ (a partial minimisation).
    pub(crate) fn reduced_objective(s: &QpSettings, p: &ElbowProblem<'_>, delta: Real) -> Real {
        let (m, c) = best_epigraph(s, p, delta);
        p.objective(s, delta, m, c)
    }

    /// Brute-force minimum over [lo, hi]: a dense grid, then golden-section search in the best
    /// grid cell (exact for a convex function up to the bracket width).
    fn brute_force_min(s: &QpSettings, p: &ElbowProblem<'_>, lo: Real, hi: Real) -> Real {
        let f = |d: Real| reduced_objective(s, p, d);
        let step = (hi - lo) / (GRID - 1) as Real;
        let mut best = (Real::INFINITY, 0usize);
        for k in 0..GRID {
            let v = f(lo + step * k as Real);
            if v < best.0 {
                best = (v, k);
            }
        }
        let (mut a, mut b) = (
            lo + step * best.1.saturating_sub(1) as Real,
            (lo + step * (best.1 + 1) as Real).min(hi),
        );
        let g = (5.0_f64.sqrt() - 1.0) / 2.0;
        for _ in 0..100 {
            let (x1, x2) = (b - g * (b - a), a + g * (b - a));
            if f(x1) < f(x2) { b = x2 } else { a = x1 }
        }
        best.0.min(f(0.5 * (a + b)))
    }

    /// The largest constraint violation of (δ, m, c) (0 when feasible).
    fn elbow_violation(p: &ElbowProblem<'_>, sol: &QpSolution) -> Real {
        let (d, m, c) = (sol.delta, sol.margin, sol.clearance);
        let mut v: Real = 0.0;
        v = v.max(p.delta_lo - d).max(d - p.delta_hi);
        v = v.max(d.abs() - p.rate);
        v = v.max((d - p.delta_0).abs() - p.trust_radius);
        for r in p.margins {
            v = v.max(m - r.at(d, p.delta_0));
        }
        for r in p.clearances {
            v = v.max(c - r.at(d, p.delta_0));
            v = v.max(p.d_min - r.at(d, p.delta_0));
        }
        v.max(m - p.margin_cap).max(c - p.clearance_cap)
    }

    pub(crate) struct OwnedElbow {
        delta_lo: Real,
        delta_hi: Real,
        rate: Real,
        delta_0: Real,
        trust_radius: Real,
        delta_pref: Real,
        margins: Vec<LinearRow>,
        clearances: Vec<LinearRow>,
        d_min: Real,
        margin_cap: Real,
        clearance_cap: Real,
    }

    impl OwnedElbow {
        pub(crate) fn view(&self) -> ElbowProblem<'_> {
            ElbowProblem {
                delta_lo: self.delta_lo,
                delta_hi: self.delta_hi,
                rate: self.rate,
                delta_0: self.delta_0,
                trust_radius: self.trust_radius,
                delta_pref: self.delta_pref,
                margins: &self.margins,
                clearances: &self.clearances,
                d_min: self.d_min,
                margin_cap: self.margin_cap,
                clearance_cap: self.clearance_cap,
            }
        }
    }

    /// A random problem that is feasible by construction (a known feasible δ).
    pub(crate) fn random_feasible(rng: &mut StdRng, s: &QpSettings) -> OwnedElbow {
        loop {
            let delta_lo: Real = rng.random_range(-1.0..0.3);
            let delta_hi: Real = delta_lo + rng.random_range(0.0..1.5);
            let rate: Real = rng.random_range(0.01..0.5);
            let delta_0: Real = rng.random_range(-0.5..0.5);
            let trust_radius: Real = rng.random_range(0.01..1.0);
            let lo = delta_lo.max(-rate).max(delta_0 - trust_radius);
            let hi = delta_hi.min(rate).min(delta_0 + trust_radius);
            if lo > hi {
                continue;
            }
            let feasible = rng.random_range(lo..=hi);
            let d_min = rng.random_range(0.0..0.05);
            let n_margins = rng.random_range(0..=s.margin_rows);
            let n_clear = if rng.random_bool(0.2) {
                s.clearance_rows
            } else {
                rng.random_range(0..=s.clearance_rows)
            };
            let margins = (0..n_margins)
                .map(|_| LinearRow {
                    value: rng.random_range(-0.5..1.0),
                    slope: rng.random_range(-2.0..2.0),
                })
                .collect();
            let clearances = (0..n_clear)
                .map(|_| {
                    let slope = rng.random_range(-0.3..0.3);
                    let at_feasible = d_min + rng.random_range(0.0..0.3);
                    LinearRow {
                        value: at_feasible - slope * (feasible - delta_0),
                        slope,
                    }
                })
                .collect();
            return OwnedElbow {
                delta_lo,
                delta_hi,
                rate,
                delta_0,
                trust_radius,
                delta_pref: rng.random_range(-1.0..1.0),
                margins,
                clearances,
                d_min,
                margin_cap: rng.random_range(0.2..1.5),
                clearance_cap: rng.random_range(0.05..0.5),
            };
        }
    }

    pub(crate) fn random_settings(rng: &mut StdRng) -> QpSettings {
        let mut w = || {
            if rng.random_bool(0.2) {
                0.0
            } else {
                rng.random_range(0.0..2.0)
            }
        };
        QpSettings {
            w_smooth: w(),
            w_pref: w(),
            w_margin: w(),
            w_clearance: w(),
            ..QpSettings::default()
        }
    }

    pub(crate) fn check_against_brute_force(
        s: &QpSettings,
        p: &ElbowProblem<'_>,
        sol: &QpSolution,
    ) {
        assert!(
            sol.status.has_solution(),
            "{:?} for a feasible problem",
            sol.status
        );
        let viol = elbow_violation(p, sol);
        assert!(viol <= FEAS_TOL, "violation {viol:e}");
        let (lo, hi) = feasible_interval(p).expect("feasible by construction");
        let reference = brute_force_min(s, p, lo, hi);
        let at_delta = reduced_objective(s, p, sol.delta.clamp(lo, hi));
        assert!(
            at_delta <= reference + OBJ_TOL,
            "QP δ = {} gives {at_delta}, brute force {reference}",
            sol.delta
        );
        assert!(
            sol.objective >= reference - OBJ_TOL,
            "QP claims {} below the brute-force minimum {reference}",
            sol.objective
        );
        assert!((sol.objective - reference).abs() <= OBJ_TOL);
    }

    #[test]
    fn elbow_matches_brute_force_on_random_problems() {
        let mut rng = StdRng::seed_from_u64(0xe1b0);
        // The full workspace, and the reduced ones without the c or the m column; Clarabel
        // alone, then with the closed-form candidate first.
        let shapes = [(14, 64), (1, 0), (4, 0), (0, 4)];
        for (k, shape) in shapes.iter().cycle().take(24).enumerate() {
            let s = QpSettings {
                margin_rows: shape.0,
                clearance_rows: shape.1,
                certify_first: k >= 12,
                ..random_settings(&mut rng)
            };
            let mut qp = ElbowQp::new(s).unwrap();
            assert_eq!(
                qp.layout.n(),
                1 + usize::from(shape.0 > 0) + usize::from(shape.1 > 0)
            );
            for _ in 0..40 {
                let owned = random_feasible(&mut rng, &s);
                let p = owned.view();
                let sol = qp.solve(&p).unwrap();
                check_against_brute_force(&s, &p, &sol);
            }
        }
    }

    #[test]
    fn elbow_without_rows_is_solved_in_closed_form_as_clarabel_would() {
        let settings = QpSettings::default();
        let mut ws = ElbowQp::new(settings).unwrap();
        let mut rng = rand::rngs::StdRng::seed_from_u64(77);
        use rand::{RngExt, SeedableRng};
        for _ in 0..200 {
            let lo = rng.random_range(-1.0..0.5);
            let problem = ElbowProblem {
                delta_lo: lo,
                delta_hi: lo + rng.random_range(0.0..1.0),
                rate: rng.random_range(0.0..1.0),
                delta_0: rng.random_range(-0.5..0.5),
                trust_radius: rng.random_range(0.0..1.0),
                delta_pref: rng.random_range(-2.0..2.0),
                margins: &[],
                clearances: &[],
                d_min: 0.02,
                margin_cap: 0.5,
                clearance_cap: 0.2,
            };
            let fast = ws.solve(&problem).unwrap();
            let reference = solve_elbow_qp(&settings, &problem).unwrap();
            assert_eq!(fast.iterations, 0);
            if reference.status.is_infeasible() {
                assert!(fast.status.is_infeasible());
                continue;
            }
            assert!(fast.status.has_solution() && reference.status.has_solution());
            // Clarabel stops at a duality gap of 1e-8, which leaves δ ~1e-6 from the exact
            // optimum on this flat objective; the objective values agree far tighter.
            assert!(
                (fast.delta - reference.delta).abs() < 1e-5,
                "{fast:?} vs {reference:?}"
            );
            assert!((fast.objective - reference.objective).abs() < 1e-7);
            assert!(
                fast.objective <= reference.objective + 1e-12,
                "closed form is optimal"
            );
        }
    }

    #[test]
    fn elbow_zero_width_intervals_are_solved() {
        let s = QpSettings::default();
        let mut qp = ElbowQp::new(s).unwrap();
        let clearances = [LinearRow {
            value: 0.1,
            slope: 0.1,
        }];
        // rate = 0 pins δ = 0; an arc of zero width pins δ = 0.05.
        for (lo, hi, rate, expect) in [(-0.5, 0.5, 0.0, 0.0), (0.05, 0.05, 0.1, 0.05)] {
            let p = ElbowProblem {
                delta_lo: lo,
                delta_hi: hi,
                rate,
                delta_0: 0.0,
                trust_radius: 0.2,
                delta_pref: -0.3,
                margins: &[],
                clearances: &clearances,
                d_min: 0.02,
                margin_cap: 1.0,
                clearance_cap: 0.2,
            };
            let sol = qp.solve(&p).unwrap();
            assert!(sol.status.has_solution(), "{:?}", sol.status);
            assert!((sol.delta - expect).abs() <= FEAS_TOL, "{}", sol.delta);
            assert!(elbow_violation(&p, &sol) <= FEAS_TOL);
        }
    }

    fn base_problem(clearances: &[LinearRow]) -> ElbowProblem<'_> {
        ElbowProblem {
            delta_lo: -0.5,
            delta_hi: 0.5,
            rate: 0.1,
            delta_0: 0.0,
            trust_radius: 0.2,
            delta_pref: 0.0,
            margins: &[],
            clearances,
            d_min: 0.05,
            margin_cap: 1.0,
            clearance_cap: 0.2,
        }
    }

    #[test]
    fn elbow_reports_infeasible_problems() {
        let mut qp = ElbowQp::new(QpSettings::default()).unwrap();
        let flat_too_close = [LinearRow {
            value: 0.01,
            slope: 0.0,
        }];
        let sloped_too_close = [LinearRow {
            value: 0.0,
            slope: 0.1,
        }]; // at most 0.01 m within the rate limit 0.1 rad
        let ok = [LinearRow {
            value: 0.1,
            slope: 0.0,
        }];
        let cases = [
            ("d_min unreachable, flat", base_problem(&flat_too_close)),
            ("d_min unreachable, sloped", base_problem(&sloped_too_close)),
            (
                "arc beyond the rate limit",
                ElbowProblem {
                    delta_lo: 0.3,
                    delta_hi: 0.6,
                    ..base_problem(&ok)
                },
            ),
            (
                "trust region off the arc",
                ElbowProblem {
                    delta_lo: 0.0,
                    delta_0: -1.0,
                    trust_radius: 0.1,
                    rate: 2.0,
                    ..base_problem(&ok)
                },
            ),
        ];
        for (what, p) in cases {
            for sol in [
                qp.solve(&p).unwrap(),
                solve_elbow_qp(qp.settings(), &p).unwrap(),
            ] {
                assert!(sol.status.is_infeasible(), "{what}: {:?}", sol.status);
                assert!(!sol.status.has_solution());
                assert!(sol.delta.is_nan() && sol.objective.is_nan(), "{what}");
            }
            // The workspace still solves a feasible problem afterwards.
            let sol = qp.solve(&base_problem(&ok)).unwrap();
            assert_eq!(sol.status, QpStatus::Solved, "after {what}");
        }
    }

    #[test]
    fn elbow_reuse_matches_fresh_workspaces() {
        let mut rng = StdRng::seed_from_u64(7);
        let s = random_settings(&mut rng);
        let mut a = random_feasible(&mut rng, &s);
        a.clearances.truncate(s.clearance_rows); // A: many rows
        a.margins = (0..s.margin_rows)
            .map(|i| LinearRow {
                value: 0.1 * i as Real,
                slope: 0.5,
            })
            .collect();
        let mut b = random_feasible(&mut rng, &s);
        b.clearances.truncate(2); // B: few rows, so A's rows must be cleared
        b.margins.clear();
        let mut qp = ElbowQp::new(s).unwrap();
        assert!(qp.solver.is_data_update_allowed());
        let reused: Vec<QpSolution> = [&a, &b, &a]
            .iter()
            .map(|p| qp.solve(&p.view()).unwrap())
            .collect();
        let fresh: Vec<QpSolution> = [&a, &b, &a]
            .iter()
            .map(|p| ElbowQp::new(s).unwrap().solve(&p.view()).unwrap())
            .collect();
        for (k, (r, f)) in reused.iter().zip(&fresh).enumerate() {
            assert_eq!(r.status, f.status, "solve {k}");
            for (x, y) in [
                (r.delta, f.delta),
                (r.margin, f.margin),
                (r.clearance, f.clearance),
                (r.objective, f.objective),
            ] {
                assert!((x - y).abs() <= REUSE_TOL, "solve {k}: {x} vs {y}");
            }
        }
        assert_eq!(reused[0], reused[2], "A after B differs from A");
        // A one-shot solver (its own equilibration) agrees to the solver tolerance.
        for (p, r) in [&a, &b].iter().zip(&reused) {
            let one = solve_elbow_qp(&s, &p.view()).unwrap();
            assert!((one.objective - r.objective).abs() <= SOLVER_TOL);
            assert!((one.delta - r.delta).abs() <= 1e3 * SOLVER_TOL);
        }
        assert!(qp.solver.is_data_update_allowed());
    }

    #[test]
    fn elbow_rejects_bad_input_without_panicking() {
        let s = QpSettings::default();
        let mut qp = ElbowQp::new(s).unwrap();
        let ok = [LinearRow {
            value: 0.1,
            slope: 0.0,
        }];
        let nan_row = [LinearRow {
            value: 0.1,
            slope: Real::NAN,
        }];
        let too_many = vec![LinearRow::default(); s.clearance_rows + 1];
        let too_many_margins = vec![LinearRow::default(); s.margin_rows + 1];
        let base = base_problem(&ok);
        let bad = [
            ElbowProblem {
                delta_lo: Real::NAN,
                ..base
            },
            ElbowProblem {
                delta_hi: Real::INFINITY,
                ..base
            },
            ElbowProblem {
                d_min: Real::NEG_INFINITY,
                ..base
            },
            ElbowProblem {
                delta_lo: 0.4,
                delta_hi: 0.3,
                ..base
            },
            ElbowProblem { rate: -0.1, ..base },
            ElbowProblem {
                trust_radius: -1e-9,
                ..base
            },
            ElbowProblem {
                clearances: &nan_row,
                ..base
            },
            ElbowProblem {
                clearances: &too_many,
                ..base
            },
            ElbowProblem {
                margins: &too_many_margins,
                ..base
            },
        ];
        for p in &bad {
            let e1 = qp.solve(p).unwrap_err();
            let e2 = solve_elbow_qp(&s, p).unwrap_err();
            assert_eq!(e1.to_string(), e2.to_string()); // NaN ≠ NaN, so compare messages
            assert!(!e1.to_string().is_empty());
        }
        assert!(matches!(
            qp.solve(&bad[3]),
            Err(QpError::EmptyInterval { .. })
        ));
        assert!(matches!(
            qp.solve(&bad[7]),
            Err(QpError::TooManyRows { given: 65, .. })
        ));
        assert_eq!(qp.solve(&base).unwrap().status, QpStatus::Solved);
    }

    #[test]
    fn workspaces_can_move_between_threads() {
        // Sessions may be driven from any worker thread of the service.
        fn assert_send<T: Send>() {}
        assert_send::<ElbowQp>();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn elbow_never_panics_and_the_workspace_survives(
            scalars in prop::array::uniform11(any_real()),
            margins in prop::collection::vec((any_real(), any_real()), 0..16),
            clearances in prop::collection::vec((any_real(), any_real()), 0..66),
        ) {
            let s = QpSettings::default();
            let mut qp = ElbowQp::new(s).unwrap();
            let row = |&(value, slope): &(Real, Real)| LinearRow { value, slope };
            let margins: Vec<LinearRow> = margins.iter().map(row).collect();
            let clearances: Vec<LinearRow> = clearances.iter().map(row).collect();
            let [delta_lo, delta_hi, rate, delta_0, trust_radius, delta_pref, d_min, mc, cc, _, _] =
                scalars;
            let p = ElbowProblem {
                delta_lo,
                delta_hi,
                rate,
                delta_0,
                trust_radius,
                delta_pref,
                margins: &margins,
                clearances: &clearances,
                d_min,
                margin_cap: mc,
                clearance_cap: cc,
            };
            if let Ok(sol) = qp.solve(&p) {
                prop_assert_eq!(sol.status.has_solution(), sol.delta.is_finite());
            }
            let _ = solve_elbow_qp(&s, &p);
            let ok = [LinearRow { value: 0.1, slope: 0.0 }];
            prop_assert_eq!(qp.solve(&base_problem(&ok)).unwrap().status, QpStatus::Solved);
        }
    }
}
