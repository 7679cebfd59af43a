//! The only file that imports clarabel: the elbow-angle QPs.
//!
//! Two convex quadratic programmes pick the elbow (arm) angle α_E of a 7-DOF SRS arm
//! (DESIGN.md §3, "The QP" and "Paths"). Both are solved by Clarabel's interior-point method;
//! callers only ever see the plain-data problems, settings, outcomes and errors defined here.
//!
//! The per-cycle QP first tries a closed-form candidate ([`QpSettings::certify_first`], on by
//! default): with the epigraphs on their lowest rows it is a convex piecewise quadratic in δ
//! alone, so the optimum usually follows from one or two pieces. The candidate is returned only
//! with a proof — the KKT conditions hold to 1e-9, which for a strictly convex QP makes it the
//! unique optimum — and otherwise Clarabel solves the same QP. It exists because a Clarabel
//! solve of this 2–3 variable QP costs ~100 k instructions, about 40 % of them in its
//! always-on timers, which alone is most of a 20 µs control-cycle budget.
//!
//! # The per-cycle elbow QP ([`ElbowQp`])
//!
//! Variables x = (δ, m, c): δ = α − α_c, the offset (radians) from the continuity angle α_c, so
//! nothing wraps inside the QP; m the joint-margin epigraph; c the clearance epigraph (metres).
//!
//! ```text
//! minimise   w_s δ² + w_p (δ − δ_pref)² − w_m m − w_c c + ε (δ² + m² + c²)
//! subject to δ_lo ≤ δ ≤ δ_hi                    (the chosen safe arc, unwrapped around α_c)
//!            |δ| ≤ rate                          (ω_max Δt)
//!            |δ − δ_0| ≤ ρ                       (trust region around the linearisation point)
//!            m ≤ m_i + g_i (δ − δ_0)             for every joint-margin row i
//!            c ≤ c_j + h_j (δ − δ_0)             for every clearance row j
//!            c_j + h_j (δ − δ_0) ≥ d_min         for every clearance row j
//!            m ≤ m_cap,  c ≤ c_cap
//! ```
//!
//! The ε term (ε > 0, tiny) makes P positive definite, so the optimum is unique even when all
//! weights on δ are zero. In Clarabel's form `min ½xᵀPx + qᵀx, Ax + s = b, s ≥ 0` this is
//! P = diag(2(w_s + w_p + ε), 2ε, 2ε) (upper triangle only, STACK.md P4) and q =
//! (−2 w_p δ_pref, −w_m, −w_c). The three box constraints on δ are merged into one interval.
//!
//! The matrix always holds a fixed number of joint-margin and clearance rows (the capacities in
//! [`QpSettings`]); unused rows keep their place with zero coefficients and a loose finite right
//! side, so the sparsity pattern never changes and each cycle only overwrites A, b and q in place
//! (presolve off, structural zeros kept: STACK.md P4).
//!
//! # The path QP ([`solve_path_qp`])
//!
//! Variables α_0 … α_{N−1} (radians, already unwrapped by the caller):
//!
//! ```text
//! minimise   w_1 Σ (α_{k+1} − α_k)² + w_2 Σ (α_{k+1} − 2α_k + α_{k−1})² + w_r Σ (α_k − r_k)² + ε Σ α_k²
//! subject to lo_k ≤ α_k ≤ hi_k,   |α_{k+1} − α_k| ≤ rate_k
//! ```
//!
//! P is pentadiagonal (its upper triangle has at most 3N nonzeros) and A has 2N + 2(N − 1) rows with
//! at most 6 nonzeros per column; both are assembled directly in CSC form, O(N) memory and time.

use clarabel::algebra::{CscMatrix, TriangularMatrixChecks};
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
};

use smallvec::SmallVec;

use crate::math::Real;

// ---------------------------------------------------------------------------------------------
// Outcomes and errors
// ---------------------------------------------------------------------------------------------

/// How a QP solve ended (Clarabel's statuses, in domain terms).
///
/// Only [`QpStatus::Solved`] and [`QpStatus::AlmostSolved`] carry a usable solution
/// ([`QpStatus::has_solution`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QpStatus {
    /// Solved to the requested tolerances.
    Solved,
    /// Solved to the reduced ("almost") tolerances only.
    AlmostSolved,
    /// No point satisfies all constraints (e.g. `d_min` unreachable, the arc outside the rate
    /// limit).
    PrimalInfeasible,
    /// Primal infeasible, detected to reduced tolerances only.
    AlmostPrimalInfeasible,
    /// The objective is unbounded below (cannot happen with ε > 0; reported for completeness).
    DualInfeasible,
    /// Dual infeasible, detected to reduced tolerances only.
    AlmostDualInfeasible,
    /// The iteration limit ([`SolverSettings::max_iter`]) was reached.
    MaxIterations,
    /// The solver's time limit was reached.
    MaxTime,
    /// The solver stopped on a numerical error (badly scaled data).
    NumericalError,
    /// The solver stopped making progress.
    InsufficientProgress,
    /// The solver did not run to a conclusion (not solved, or stopped by a callback).
    NotSolved,
}

impl QpStatus {
    /// The status as the service reports it: the variant's name in lower case, no separators
    /// (`"solved"`, `"almostsolved"`, `"primalinfeasible"`, …).
    pub fn name(self) -> &'static str {
        match self {
            QpStatus::Solved => "solved",
            QpStatus::AlmostSolved => "almostsolved",
            QpStatus::PrimalInfeasible => "primalinfeasible",
            QpStatus::AlmostPrimalInfeasible => "almostprimalinfeasible",
            QpStatus::DualInfeasible => "dualinfeasible",
            QpStatus::AlmostDualInfeasible => "almostdualinfeasible",
            QpStatus::MaxIterations => "maxiterations",
            QpStatus::MaxTime => "maxtime",
            QpStatus::NumericalError => "numericalerror",
            QpStatus::InsufficientProgress => "insufficientprogress",
            QpStatus::NotSolved => "notsolved",
        }
    }

    /// `true` for [`QpStatus::Solved`] and [`QpStatus::AlmostSolved`]: the solution fields are
    /// meaningful.
    pub fn has_solution(self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }

    /// `true` when the solver proved (possibly to reduced accuracy) that no feasible point exists.
    pub fn is_infeasible(self) -> bool {
        matches!(
            self,
            QpStatus::PrimalInfeasible | QpStatus::AlmostPrimalInfeasible
        )
    }
}

impl From<SolverStatus> for QpStatus {
    fn from(status: SolverStatus) -> Self {
        match status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible => QpStatus::PrimalInfeasible,
            SolverStatus::AlmostPrimalInfeasible => QpStatus::AlmostPrimalInfeasible,
            SolverStatus::DualInfeasible => QpStatus::DualInfeasible,
            SolverStatus::AlmostDualInfeasible => QpStatus::AlmostDualInfeasible,
            SolverStatus::MaxIterations => QpStatus::MaxIterations,
            SolverStatus::MaxTime => QpStatus::MaxTime,
            SolverStatus::NumericalError => QpStatus::NumericalError,
            SolverStatus::InsufficientProgress => QpStatus::InsufficientProgress,
            SolverStatus::Unsolved | SolverStatus::CallbackTerminated => QpStatus::NotSolved,
        }
    }
}

/// Why a QP could not be set up or its input was rejected. Outcomes such as infeasibility are
/// not errors: they are a [`QpStatus`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    /// A NaN or infinite input.
    #[error("{field} is not finite ({value}); every QP input must be a finite number")]
    NotFinite {
        /// The offending field, e.g. `clearances[3].slope`.
        field: String,
        /// The value found.
        value: Real,
    },
    /// A lower bound above its upper bound.
    #[error("{field}: lower bound {lo} is above upper bound {hi}; pass lo ≤ hi")]
    EmptyInterval {
        /// The offending interval, e.g. `delta_lo..delta_hi` or `lo[17]..hi[17]`.
        field: String,
        /// The lower bound.
        lo: Real,
        /// The upper bound.
        hi: Real,
    },
    /// A quantity that must be ≥ 0 (a rate, a radius, a weight) is negative.
    #[error("{field} = {value} is negative; it must be ≥ 0")]
    Negative {
        /// The offending field.
        field: String,
        /// The value found.
        value: Real,
    },
    /// More constraint rows than the workspace was built for.
    #[error("{given} {kind} rows exceed the capacity {capacity}; raise it in the settings")]
    TooManyRows {
        /// `"joint-margin"` or `"clearance"`.
        kind: &'static str,
        /// Rows passed.
        given: usize,
        /// Rows the workspace holds.
        capacity: usize,
    },
    /// Slices that must have matching lengths do not.
    #[error("{field} has {given} entries, expected {expected}")]
    LengthMismatch {
        /// The offending field.
        field: &'static str,
        /// The length expected from the number of waypoints.
        expected: usize,
        /// The length found.
        given: usize,
    },
    /// A path with no waypoints, or more than the settings allow.
    #[error("a path needs between 1 and {max} waypoints, got {given}")]
    WaypointCount {
        /// Waypoints passed.
        given: usize,
        /// [`PathQpSettings::max_waypoints`].
        max: usize,
    },
    /// A settings value out of its range.
    #[error("bad QP settings: {reason}")]
    BadSettings {
        /// What is wrong, with the field name.
        reason: String,
    },
    /// Clarabel refused the problem or a data update (our fault, not the caller's).
    #[error("internal QP solver error: {reason}")]
    Solver {
        /// Clarabel's message.
        reason: String,
    },
}

// ---------------------------------------------------------------------------------------------
// Settings
// ---------------------------------------------------------------------------------------------

/// Interior-point solver knobs shared by both QPs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolverSettings {
    /// Iteration limit (≥ 1). In the unit tests elbow QPs take 7–15 iterations (median 10) and
    /// paths of 200 to 10 000 waypoints 11–12.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance (objective units), > 0.
    pub tol_gap_abs: Real,
    /// Relative duality-gap tolerance, > 0.
    pub tol_gap_rel: Real,
    /// Primal/dual feasibility tolerance (relative to the data norms), > 0.
    pub tol_feas: Real,
    /// Ruiz equilibration of the data. Keep it on unless the data are known to be well scaled.
    /// For [`ElbowQp`] it is computed once, at set-up, on unit-scale neutral data.
    pub equilibrate: bool,
    /// Iterative refinement of each KKT solve: more accurate steps, more work per iteration.
    pub iterative_refinement: bool,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            max_iter: 100,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            tol_feas: 1e-8,
            equilibrate: true,
            iterative_refinement: true,
        }
    }
}

impl SolverSettings {
    /// Checks the ranges documented on each field.
    ///
    /// # Errors
    /// [`QpError::BadSettings`] naming the first bad field.
    pub fn validate(&self) -> Result<(), QpError> {
        if self.max_iter == 0 {
            return Err(bad_settings("max_iter must be at least 1"));
        }
        for (name, v) in [
            ("tol_gap_abs", self.tol_gap_abs),
            ("tol_gap_rel", self.tol_gap_rel),
            ("tol_feas", self.tol_feas),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return Err(bad_settings(format!("{name} = {v} must be in (0, 1)")));
            }
        }
        Ok(())
    }

    fn to_clarabel(self) -> Result<DefaultSettings<Real>, QpError> {
        DefaultSettingsBuilder::default()
            .verbose(false) // the default prints a banner and a table on every solve (P4)
            .presolve_enable(false) // presolve would forbid in-place updates (P4)
            .input_sparse_dropzeros(false) // unused rows are structural zeros that must stay
            .max_iter(self.max_iter)
            .tol_gap_abs(self.tol_gap_abs)
            .tol_gap_rel(self.tol_gap_rel)
            .tol_feas(self.tol_feas)
            .equilibrate_enable(self.equilibrate)
            .iterative_refinement_enable(self.iterative_refinement)
            .build()
            .map_err(|e| QpError::Solver {
                reason: e.to_string(),
            })
    }
}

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
const MAX_ROWS: usize = 4096;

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

fn bad_settings(reason: impl Into<String>) -> QpError {
    QpError::BadSettings {
        reason: reason.into(),
    }
}

fn check_regularisation(eps: Real) -> Result<(), QpError> {
    if eps.is_finite() && eps > 0.0 && eps <= 1e-2 {
        Ok(())
    } else {
        Err(bad_settings(format!(
            "regularisation = {eps} must be in (0, 1e-2]"
        )))
    }
}

// ---------------------------------------------------------------------------------------------
// The elbow QP
// ---------------------------------------------------------------------------------------------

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
    fn delta_box(&self) -> (Real, Real) {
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

fn check_finite(field: &str, value: Real) -> Result<(), QpError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(QpError::NotFinite {
            field: field.to_owned(),
            value,
        })
    }
}

fn check_nonnegative(field: &str, value: Real) -> Result<(), QpError> {
    if value >= 0.0 {
        Ok(())
    } else {
        Err(QpError::Negative {
            field: field.to_owned(),
            value,
        })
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
    for (i, r) in rows.iter().enumerate() {
        check_finite(&format!("{name}[{i}].value"), r.value)?;
        check_finite(&format!("{name}[{i}].slope"), r.slope)?;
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
    fn none(status: QpStatus, iterations: u32, certified: bool) -> Self {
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
struct ElbowLayout {
    km: usize,
    kc: usize,
}

impl ElbowLayout {
    /// Variables: δ, then m if `km > 0`, then c if `kc > 0`.
    fn n(&self) -> usize {
        1 + usize::from(self.km > 0) + usize::from(self.kc > 0)
    }
    fn m_col(&self) -> Option<usize> {
        (self.km > 0).then_some(1)
    }
    fn c_col(&self) -> Option<usize> {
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
fn certified_elbow(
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

/// The optimum of an epigraph variable no row constrains: `−w v + ε v²` with `v ≤ cap`.
fn decoupled_epigraph(cap: Real, w: Real, eps: Real) -> Real {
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

fn build_solver(
    p: &CscMatrix<Real>,
    q: &[Real],
    a: &CscMatrix<Real>,
    b: &[Real],
    settings: SolverSettings,
) -> Result<DefaultSolver<Real>, QpError> {
    debug_assert!(
        p.is_triu(),
        "clarabel takes the upper triangle of P only (P4)"
    );
    let cones = [NonnegativeConeT(b.len())];
    DefaultSolver::new(p, q, a, b, &cones, settings.to_clarabel()?).map_err(|e| QpError::Solver {
        reason: e.to_string(),
    })
}

fn solver_error(e: impl std::fmt::Display) -> QpError {
    QpError::Solver {
        reason: e.to_string(),
    }
}

// ---------------------------------------------------------------------------------------------
// The path QP
// ---------------------------------------------------------------------------------------------

/// One path QP over N waypoints, as plain data (radians, all angles unwrapped by the caller so
/// that consecutive waypoints differ by less than π).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathProblem<'a> {
    /// The reference r_k (rad), e.g. the centre of the DP corridor; N entries.
    pub reference: &'a [Real],
    /// Lower bounds lo_k (rad); N entries.
    pub lo: &'a [Real],
    /// Upper bounds hi_k (rad); N entries, hi_k ≥ lo_k.
    pub hi: &'a [Real],
    /// Per-step rate limits (rad, ≥ 0): |α_{k+1} − α_k| ≤ rate_k; N − 1 entries.
    pub rate: &'a [Real],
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
        for (name, v) in [
            ("reference", self.reference),
            ("lo", self.lo),
            ("hi", self.hi),
            ("rate", self.rate),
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
        let first: Real = alpha.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum();
        let second: Real = alpha
            .windows(3)
            .map(|w| (w[2] - 2.0 * w[1] + w[0]).powi(2))
            .sum();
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

/// The upper triangle of P for the path QP, in CSC: column j holds rows j−2, j−1, j.
fn path_p_matrix(s: &PathQpSettings, n: usize) -> CscMatrix<Real> {
    // H = w_1 D1ᵀD1 + w_2 D2ᵀD2 + (w_r + ε) I as three bands; P = 2H.
    let mut diag = vec![s.w_ref + s.regularisation; n];
    let mut off1 = vec![0.0; n.saturating_sub(1)]; // H[k][k+1]
    let mut off2 = vec![0.0; n.saturating_sub(2)]; // H[k][k+2]
    for k in 0..n.saturating_sub(1) {
        // (α_{k+1} − α_k)²
        diag[k] += s.w_first;
        diag[k + 1] += s.w_first;
        off1[k] -= s.w_first;
    }
    for k in 1..n.saturating_sub(1) {
        // (α_{k−1} − 2α_k + α_{k+1})², coefficients (1, −2, 1)
        diag[k - 1] += s.w_second;
        diag[k] += 4.0 * s.w_second;
        diag[k + 1] += s.w_second;
        off1[k - 1] -= 2.0 * s.w_second;
        off1[k] -= 2.0 * s.w_second;
        off2[k - 1] += s.w_second;
    }
    let nnz = n + off1.len() + off2.len();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(nnz);
    let mut nzval = Vec::with_capacity(nnz);
    for j in 0..n {
        colptr.push(rowval.len());
        if j >= 2 {
            rowval.push(j - 2);
            nzval.push(2.0 * off2[j - 2]);
        }
        if j >= 1 {
            rowval.push(j - 1);
            nzval.push(2.0 * off1[j - 1]);
        }
        rowval.push(j);
        nzval.push(2.0 * diag[j]);
    }
    colptr.push(rowval.len());
    CscMatrix::new(n, n, colptr, rowval, nzval)
}

/// A and b for the path QP. Rows: α_k ≤ hi_k (k), −α_k ≤ −lo_k (N + k),
/// α_{k+1} − α_k ≤ rate_k (2N + k), α_k − α_{k+1} ≤ rate_k (3N − 1 + k).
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
            rowval.push(up + j - 1); // α_j − α_{j−1} ≤ rate_{j−1}
            nzval.push(1.0);
        }
        if j < steps {
            rowval.push(up + j); // α_{j+1} − α_j ≤ rate_j
            nzval.push(-1.0);
        }
        if j >= 1 {
            rowval.push(down + j - 1); // α_{j−1} − α_j ≤ rate_{j−1}
            nzval.push(-1.0);
        }
        if j < steps {
            rowval.push(down + j); // α_j − α_{j+1} ≤ rate_j
            nzval.push(1.0);
        }
    }
    colptr.push(rowval.len());
    let mut b = Vec::with_capacity(m);
    b.extend_from_slice(p.hi);
    b.extend(p.lo.iter().map(|&l| -l));
    b.extend_from_slice(p.rate);
    b.extend_from_slice(p.rate);
    (CscMatrix::new(m, n, colptr, rowval, nzval), b)
}

/// Solves the path QP: the smoothest elbow-angle profile within the per-waypoint bounds and the
/// per-step rate limits, pulled towards the reference.
///
/// # Examples
/// ```
/// use elbowroom::qp::{solve_path_qp, PathProblem, PathQpSettings, QpStatus};
/// let reference = [0.0, 1.0, 0.0, 1.0];
/// let (lo, hi, rate) = ([-1.0; 4], [0.5; 4], [0.3; 3]);
/// let problem = PathProblem { reference: &reference, lo: &lo, hi: &hi, rate: &rate };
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
    settings.validate()?;
    problem.validate(settings)?;
    let p = path_p_matrix(settings, problem.len());
    let q: Vec<Real> = problem
        .reference
        .iter()
        .map(|r| -2.0 * settings.w_ref * r)
        .collect();
    let (a, b) = path_constraints(problem);
    let mut solver = build_solver(&p, &q, &a, &b, settings.solver)?;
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
    use rand::rngs::StdRng;
    use rand::{RngExt, SeedableRng};

    /// Feasibility of reported solutions (rad, m or margin units).
    const FEAS_TOL: Real = 1e-7;
    /// Objective agreement with the brute-force reference.
    const OBJ_TOL: Real = 1e-6;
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
    fn reduced_objective(s: &QpSettings, p: &ElbowProblem<'_>, delta: Real) -> Real {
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

    struct OwnedElbow {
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
        fn view(&self) -> ElbowProblem<'_> {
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
    fn random_feasible(rng: &mut StdRng, s: &QpSettings) -> OwnedElbow {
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

    fn random_settings(rng: &mut StdRng) -> QpSettings {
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

    fn check_against_brute_force(s: &QpSettings, p: &ElbowProblem<'_>, sol: &QpSolution) {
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
    fn status_names_are_the_lowercased_variant_names() {
        use QpStatus::*;
        for s in [
            Solved,
            AlmostSolved,
            PrimalInfeasible,
            AlmostPrimalInfeasible,
            DualInfeasible,
            AlmostDualInfeasible,
            MaxIterations,
            MaxTime,
            NumericalError,
            InsufficientProgress,
            NotSolved,
        ] {
            assert_eq!(s.name(), format!("{s:?}").to_lowercase());
        }
    }

    #[test]
    fn settings_validate() {
        assert!(QpSettings::default().validate().is_ok());
        assert!(PathQpSettings::default().validate().is_ok());
        let d = QpSettings::default();
        let bad = [
            QpSettings {
                w_smooth: -1.0,
                ..d
            },
            QpSettings {
                w_margin: Real::NAN,
                ..d
            },
            QpSettings {
                regularisation: 0.0,
                ..d
            },
            QpSettings {
                margin_rows: MAX_ROWS + 1,
                ..d
            },
            QpSettings {
                clearance_rows: MAX_ROWS + 1,
                ..d
            },
            QpSettings {
                solver: SolverSettings {
                    max_iter: 0,
                    ..d.solver
                },
                ..d
            },
            QpSettings {
                solver: SolverSettings {
                    tol_feas: Real::INFINITY,
                    ..d.solver
                },
                ..d
            },
        ];
        for s in bad {
            assert!(
                matches!(s.validate(), Err(QpError::BadSettings { .. })),
                "{s:?}"
            );
            assert!(ElbowQp::new(s).is_err());
        }
        let dp = PathQpSettings::default();
        for s in [
            PathQpSettings { w_ref: -0.1, ..dp },
            PathQpSettings {
                max_waypoints: 0,
                ..dp
            },
            PathQpSettings {
                regularisation: 1.0,
                ..dp
            },
        ] {
            assert!(s.validate().is_err(), "{s:?}");
        }
    }

    // ----- path QP ---------------------------------------------------------------------------

    struct OwnedPath {
        reference: Vec<Real>,
        lo: Vec<Real>,
        hi: Vec<Real>,
        rate: Vec<Real>,
    }

    impl OwnedPath {
        fn view(&self) -> PathProblem<'_> {
            PathProblem {
                reference: &self.reference,
                lo: &self.lo,
                hi: &self.hi,
                rate: &self.rate,
            }
        }
    }

    /// The largest constraint violation of `alpha` (0 when feasible).
    fn path_violation(p: &PathProblem<'_>, alpha: &[Real]) -> Real {
        let mut v: Real = 0.0;
        for ((a, lo), hi) in alpha.iter().zip(p.lo).zip(p.hi) {
            v = v.max(lo - a).max(a - hi);
        }
        for (w, rate) in alpha.windows(2).zip(p.rate) {
            v = v.max((w[1] - w[0]).abs() - rate);
        }
        v
    }

    /// A random path with a known feasible base path; the reference jumps, so the bounds and
    /// rate limits are active. Returns the problem and the base path.
    fn random_path(rng: &mut StdRng, n: usize) -> (OwnedPath, Vec<Real>) {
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
        let rate = base
            .windows(2)
            .map(|w| (w[1] - w[0]).abs() + rng.random_range(0.0..0.02))
            .collect();
        (
            OwnedPath {
                reference,
                lo,
                hi,
                rate,
            },
            base,
        )
    }

    fn lerp(a: &[Real], b: &[Real], t: Real) -> Vec<Real> {
        a.iter().zip(b).map(|(x, y)| x + t * (y - x)).collect()
    }

    #[test]
    fn path_random_problems_are_feasible_and_locally_optimal() {
        let mut rng = StdRng::seed_from_u64(0x9a7);
        let s = PathQpSettings::default();
        for &n in &[1, 2, 3, 5, 20, 200] {
            for _ in 0..6 {
                let (owned, base) = random_path(&mut rng, n);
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
                // Shifts of the base path by a constant keep the rate rows and stay in bounds.
                let up = (0..n)
                    .map(|k| p.hi[k] - base[k])
                    .fold(Real::INFINITY, Real::min);
                let down = (0..n)
                    .map(|k| base[k] - p.lo[k])
                    .fold(Real::INFINITY, Real::min);
                anchors.push(base.iter().map(|b| b + up).collect());
                anchors.push(base.iter().map(|b| b - down).collect());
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
        };
        let sol = solve_path_qp(&s, &p).unwrap();
        assert_eq!(sol.status, QpStatus::Solved);
        for (a, e) in sol.alpha.iter().zip(expected.iter()) {
            assert!((a - e).abs() <= SOLVER_TOL, "{a} vs {e}");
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
        let (owned, base) = random_path(&mut rng, 10_000);
        let p = owned.view();
        let s = PathQpSettings::default();
        let sol = solve_path_qp(&s, &p).unwrap();
        assert!(sol.status.has_solution(), "{:?}", sol.status);
        assert!(path_violation(&p, &sol.alpha) <= FEAS_TOL);
        let f = p.objective(&s, &sol.alpha);
        assert!(f <= p.objective(&s, &base) + OBJ_TOL * (1.0 + f.abs()));
    }
    #[test]
    fn workspaces_can_move_between_threads() {
        // Sessions may be driven from any worker thread of the service.
        fn assert_send<T: Send>() {}
        assert_send::<ElbowQp>();
    }

    // ----- never panics on arbitrary input ---------------------------------------------------

    use proptest::prelude::*;

    /// Mostly ordinary values, with NaN, ±∞, zero and arbitrary (huge, tiny) doubles mixed in.
    fn any_real() -> impl Strategy<Value = Real> {
        prop_oneof![
            6 => -2.0..2.0_f64,
            1 => Just(Real::NAN),
            1 => Just(Real::INFINITY),
            1 => Just(Real::NEG_INFINITY),
            1 => Just(0.0),
            2 => any::<f64>(),
        ]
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

        #[test]
        fn path_never_panics(
            values in prop::collection::vec((any_real(), any_real(), any_real(), any_real()), 0..12),
            drop_one in any::<bool>(),
        ) {
            let reference: Vec<Real> = values.iter().map(|v| v.0).collect();
            let lo: Vec<Real> = values.iter().map(|v| v.1).collect();
            let hi: Vec<Real> = values.iter().map(|v| v.2).collect();
            let mut rate: Vec<Real> = values.iter().skip(1).map(|v| v.3).collect();
            if drop_one {
                rate.pop();
            }
            let p = PathProblem { reference: &reference, lo: &lo, hi: &hi, rate: &rate };
            if let Ok(sol) = solve_path_qp(&PathQpSettings::default(), &p) {
                prop_assert_eq!(sol.status.has_solution(), sol.alpha.len() == p.len());
            }
        }
    }
}
