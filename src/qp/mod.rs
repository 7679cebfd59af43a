//! The only module that imports clarabel: the elbow-angle QPs.
//!
//! Two convex quadratic programmes pick the elbow (arm) angle α_E of a 7-DOF SRS arm
//! (online, and over a whole path). Both are solved by Clarabel's interior-point method;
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
//! P = diag(2(w_s + w_p + ε), 2ε, 2ε) (upper triangle only: Clarabel reads only that triangle, and an in-place `update_P` must match its pattern) and q =
//! (−2 w_p δ_pref, −w_m, −w_c). The three box constraints on δ are merged into one interval.
//!
//! The matrix always holds a fixed number of joint-margin and clearance rows (the capacities in
//! [`QpSettings`]); unused rows keep their place with zero coefficients and a loose finite right
//! side, so the sparsity pattern never changes and each cycle only overwrites A, b and q in place
//! (presolve off and structural zeros kept, since Clarabel refuses in-place updates after either removed a row or an entry).
//!
//! # The path QP ([`solve_path_qp`])
//!
//! Variables α_0 … α_{N−1} (radians, already unwrapped by the caller), with the steps
//! s_k = α_{k+1} − g_k α_k + c_k (gains g_k and shifts c_k per step; g = 1, c = 0 gives plain
//! differences, other values a linearised change of coordinates between waypoints):
//!
//! ```text
//! minimise   w_1 Σ s_k² + w_2 Σ (s_{k+1} − s_k)² + w_r Σ (α_k − r_k)² + ε Σ α_k²
//! subject to lo_k ≤ α_k ≤ hi_k,   |s_k| ≤ rate_k
//! ```
//!
//! P is pentadiagonal (its upper triangle has at most 3N nonzeros) and A has 2N + 2(N − 1) rows with
//! at most 6 nonzeros per column; both are assembled directly in CSC form, O(N) memory and time.
//!
//! - [`elbow`]: the per-cycle elbow QP, its workspace and its one-shot form.
//! - `certificate`: the closed-form candidate of the elbow QP and its KKT certificate.
//! - [`path`](mod@path): the path QP over every waypoint.
//! - this file: the outcomes, errors and interior-point settings both QPs share.

mod certificate;
pub mod elbow;
pub mod path;

pub use elbow::{ElbowProblem, ElbowQp, LinearRow, QpSettings, QpSolution, solve_elbow_qp};
pub use path::{
    PathProblem, PathQpSettings, PathSolution, solve_path_qp, solve_path_qp_cancellable,
};

use clarabel::algebra::{CscMatrix, TriangularMatrixChecks};
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, NonnegativeConeT, SolverStatus,
};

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
            .verbose(false) // the default prints a banner and a table on every solve
            .presolve_enable(false) // presolve would forbid in-place updates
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

fn build_solver(
    p: &CscMatrix<Real>,
    q: &[Real],
    a: &CscMatrix<Real>,
    b: &[Real],
    settings: SolverSettings,
) -> Result<DefaultSolver<Real>, QpError> {
    debug_assert!(p.is_triu(), "clarabel takes the upper triangle of P only");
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

#[cfg(test)]
mod tests {
    use super::elbow::MAX_ROWS;
    use super::*;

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
}

/// Shared by the unit tests of the QP files.
#[cfg(test)]
mod test_support {
    use proptest::prelude::*;

    use crate::math::Real;

    /// Feasibility of reported solutions (rad, m or margin units).
    pub(super) const FEAS_TOL: Real = 1e-7;
    /// Objective agreement with the brute-force reference.
    pub(super) const OBJ_TOL: Real = 1e-6;

    /// Mostly ordinary values, with NaN, ±∞, zero and arbitrary (huge, tiny) doubles mixed in.
    pub(super) fn any_real() -> impl Strategy<Value = Real> {
        prop_oneof![
            6 => -2.0..2.0_f64,
            1 => Just(Real::NAN),
            1 => Just(Real::INFINITY),
            1 => Just(Real::NEG_INFINITY),
            1 => Just(0.0),
            2 => any::<f64>(),
        ]
    }
}
