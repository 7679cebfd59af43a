//! The paper's experiment (§IV), reproduced: the end-effector follows
//! `x = 100 + A sin(t/8)`, `y = 150 + 2t`, `z = 1000` (mm) with identity orientation, between the
//! planes `10x + y + z + 200 = 0` and `10x − y + z + 200 = 0` (mm), the base's side safe. The paper
//! uses `A = 1` mm; `A = 100` mm makes the motion visible.
//!
//! Every step goes through the online [`Resolver`]; the demo then checks its own invariants
//! independently (elbow on the safe side by the margin, end-effector tracking to 1e-9 m) and
//! returns them in the summary.

use std::fmt::Write as _;
use std::path::Path;

use crate::kinematics::{IkTarget, arm_points, forward_kinematics};
use crate::math::{JointVector, Pose, Real, Vec3};
use crate::redundancy::{Command, Outcome, Plane, Resolver, ResolverSettings};
use crate::robot::{ArmModel, preset};
use crate::world::World;

const MM: Real = 1e-3;

/// The safety distance of the demo, metres (see [`run_paper_demo`]).
pub const DEMO_SAFETY: Real = 0.01;

/// One step of the demo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoRow {
    /// The paper's parameter t, seconds (the flange's y = 150 + 2t mm).
    pub t: Real,
    /// The resolver's outcome.
    pub outcome: Outcome,
    /// Chosen elbow angle, radians.
    pub alpha: Real,
    /// Joint angles, radians.
    pub q: JointVector,
    /// The elbow's signed distance to each plane, metres (positive on the safe side).
    pub elbow_distance: [Real; 2],
    /// Ends of the safe arc the angle was chosen in (radians, unwrapped around `alpha`).
    pub safe_arc: (Real, Real),
    /// ‖FK(q) − target‖, metres: 0 to rounding when `Ok`, the lag left when `Tracking` or
    /// held.
    pub tracking_error: Real,
}

/// The demo's result and the invariants it checked.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoReport {
    /// Amplitude A of the x motion, mm.
    pub amplitude_mm: Real,
    /// Every step.
    pub rows: Vec<DemoRow>,
    /// Largest tracking error over the `Ok` steps, metres.
    pub max_tracking_error: Real,
    /// Smallest elbow distance to either plane, metres.
    pub min_plane_distance: Real,
    /// The distance the elbow must keep (link radius + safety), metres.
    pub required_distance: Real,
    /// Largest |Δα_E| between steps, radians.
    pub max_delta_alpha: Real,
    /// Steps whose outcome was not `Ok`.
    pub not_ok: usize,
    /// Steps per outcome other than `Ok` (outcome name, count), in order of first appearance.
    pub not_ok_by_outcome: Vec<(&'static str, usize)>,
}

/// The paper's target pose at parameter `t` (metres, base frame).
pub fn paper_pose(t: Real, amplitude_mm: Real) -> Pose {
    let p = Vec3::new(
        100.0 + amplitude_mm * (t / 8.0).sin(),
        150.0 + 2.0 * t,
        1000.0,
    ) * MM;
    Pose::translation(p.x, p.y, p.z)
}

/// The paper's two planes, metres, with the base on the safe side.
pub fn paper_planes() -> [Plane; 2] {
    [
        Plane::new(Vec3::new(10.0, 1.0, 1.0), 200.0 * MM).expect("non-zero normal"),
        Plane::new(Vec3::new(10.0, -1.0, 1.0), 200.0 * MM).expect("non-zero normal"),
    ]
}

/// Runs the demo over the reachable range of t (scanned in `t_step` steps).
///
/// # Errors
/// A message if the resolver rejects its settings (cannot happen with the defaults).
pub fn run_paper_demo(amplitude_mm: Real, t_step: Real) -> Result<DemoReport, String> {
    let arm: ArmModel = preset("paper").expect("the paper preset exists");
    let mut world = World::new();
    world.set_planes(paper_planes().to_vec());
    // The paper's planes pass 49.5 mm from the shoulder: with the 30 mm link radius, a 10 mm
    // safety distance leaves the shoulder (which no elbow angle can move) clear.
    let settings = ResolverSettings {
        safety_distance: DEMO_SAFETY,
        ..ResolverSettings::default()
    };
    let required =
        arm.link_radii().upper_arm.max(arm.link_radii().forearm) + settings.safety_distance;
    let mut resolver = Resolver::new(&arm, settings).map_err(|e| e.to_string())?;
    // From the first to the last t with the wrist within reach; stretches out of reach in
    // between are resolved (and reported) like any other step, not skipped.
    let all: Vec<Real> = (0..)
        .map(|k| -400.0 + k as Real * t_step)
        .take_while(|t| *t <= 400.0)
        .collect();
    let reach = |t: &Real| IkTarget::new(&arm, &paper_pose(*t, amplitude_mm)).is_ok();
    let first = all.iter().position(reach).unwrap_or(all.len());
    let last = all.iter().rposition(reach).map_or(first, |i| i + 1);
    let ts: Vec<Real> = all[first..last.max(first)].to_vec();
    let planes = paper_planes();
    let mut rows = Vec::with_capacity(ts.len());
    let mut prev_alpha: Option<Real> = None;
    let mut max_delta_alpha: Real = 0.0;
    let mut not_ok = 0;
    let mut by_outcome: Vec<(&'static str, usize)> = Vec::new();
    for (i, &t) in ts.iter().enumerate() {
        let pose = paper_pose(t, amplitude_mm);
        let dt = if i == 0 { t_step } else { t - ts[i - 1] };
        let sol = resolver
            .step(
                &world,
                &Command {
                    base_from_flange: pose,
                    dt,
                    preferred_alpha: None,
                    measured: None,
                },
            )
            .map_err(|e| e.to_string())?;
        if sol.outcome != Outcome::Ok {
            not_ok += 1;
            match by_outcome
                .iter_mut()
                .find(|(n, _)| *n == sol.outcome.name())
            {
                Some((_, c)) => *c += 1,
                None => by_outcome.push((sol.outcome.name(), 1)),
            }
        }
        let (Some(q), Some(alpha)) = (sol.q, sol.alpha) else {
            continue;
        };
        let elbow = arm_points(&arm, &q).elbow;
        let tracking_error =
            (forward_kinematics(&arm, &q).translation.vector - pose.translation.vector).norm();
        if let Some(p) = prev_alpha {
            max_delta_alpha = max_delta_alpha.max(crate::math::angle_diff(alpha, p).abs());
        }
        prev_alpha = Some(alpha);
        let arc = sol.diagnostics.chosen_arc.unwrap_or((alpha, alpha));
        let lo = alpha - (alpha - arc.0).rem_euclid(2.0 * crate::math::PI);
        let hi = alpha + (arc.1 - alpha).rem_euclid(2.0 * crate::math::PI);
        let full = sol.diagnostics.safe_arcs.is_full();
        rows.push(DemoRow {
            t,
            outcome: sol.outcome,
            alpha,
            q,
            elbow_distance: [
                planes[0].signed_distance(&elbow),
                planes[1].signed_distance(&elbow),
            ],
            safe_arc: if full {
                (alpha - crate::math::PI, alpha + crate::math::PI)
            } else {
                (lo, hi)
            },
            tracking_error,
        });
    }
    if rows.is_empty() {
        return Err(format!(
            "no step of the paper demo found a safe configuration ({not_ok} steps)"
        ));
    }
    // Steps that are not Ok hold the last safe configuration; they are counted in `not_ok`, and
    // tracking is judged on the steps that commanded a new configuration.
    let max_tracking_error = rows
        .iter()
        .filter(|r| r.outcome == Outcome::Ok)
        .map(|r| r.tracking_error)
        .fold(0.0, Real::max);
    let min_plane_distance = rows
        .iter()
        .flat_map(|r| r.elbow_distance)
        .fold(Real::INFINITY, Real::min);
    Ok(DemoReport {
        amplitude_mm,
        rows,
        max_tracking_error,
        min_plane_distance,
        required_distance: required,
        max_delta_alpha,
        not_ok,
        not_ok_by_outcome: by_outcome,
    })
}

impl DemoReport {
    /// The CSV: `t,outcome,alpha,q1..q7,d_plane1,d_plane2,arc_lo,arc_hi,tracking_error`.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "t,outcome,alpha,q1,q2,q3,q4,q5,q6,q7,d_plane1,d_plane2,arc_lo,arc_hi,tracking_error\n",
        );
        for r in &self.rows {
            let _ = write!(s, "{},{},{}", r.t, r.outcome.name(), r.alpha);
            for v in r.q.iter() {
                let _ = write!(s, ",{v}");
            }
            let _ = writeln!(
                s,
                ",{},{},{},{},{}",
                r.elbow_distance[0],
                r.elbow_distance[1],
                r.safe_arc.0,
                r.safe_arc.1,
                r.tracking_error
            );
        }
        s
    }

    /// A one-paragraph summary for the terminal.
    pub fn summary(&self) -> String {
        let (t0, t1) = (
            self.rows.first().map_or(0.0, |r| r.t),
            self.rows.last().map_or(0.0, |r| r.t),
        );
        let detail: String = self
            .not_ok_by_outcome
            .iter()
            .map(|(n, c)| format!(", {c} {n}"))
            .collect();
        format!(
            "paper demo, amplitude {} mm: {} steps over t ∈ [{t0}, {t1}] s ({} not ok{detail})\n  \
             max tracking error  {:.3e} m\n  \
             min elbow–plane distance {:.4} m (required ≥ {:.4} m: link radius + safety)\n  \
             largest |Δα_E| {:.4} rad",
            self.amplitude_mm,
            self.rows.len(),
            self.not_ok,
            self.max_tracking_error,
            self.min_plane_distance,
            self.required_distance,
            self.max_delta_alpha,
        )
    }

    /// Index ranges of consecutive rows whose step moved the arm (`ok` or `tracking`).
    fn moving_runs(&self) -> Vec<std::ops::Range<usize>> {
        let moved = |r: &DemoRow| matches!(r.outcome, Outcome::Ok | Outcome::Tracking);
        let mut out = Vec::new();
        let mut start = None;
        for (i, r) in self.rows.iter().enumerate() {
            match (moved(r), start) {
                (true, None) => start = Some(i),
                (false, Some(s)) => {
                    out.push(s..i);
                    start = None;
                }
                _ => {}
            }
        }
        if let Some(s) = start {
            out.push(s..self.rows.len());
        }
        out
    }

    /// The t intervals (seconds, half a step either side of the rows) of the rows of `kind`:
    /// an outcome name, or "held (other)" for every hold but `unreachable` and `wrist_unsafe`.
    fn spans(&self, kind: &str) -> Vec<(Real, Real)> {
        let is = |r: &DemoRow| match r.outcome {
            Outcome::Ok => false,
            Outcome::Tracking => kind == "tracking",
            Outcome::Unreachable => kind == "unreachable",
            Outcome::WristUnsafe => kind == "wrist_unsafe",
            _ => kind == "held (other)",
        };
        let half = if self.rows.len() > 1 {
            0.5 * (self.rows[1].t - self.rows[0].t)
        } else {
            0.5
        };
        let mut out: Vec<(Real, Real)> = Vec::new();
        let mut prev_in = false;
        for r in &self.rows {
            let now = is(r);
            if now {
                if prev_in && let Some(last) = out.last_mut() {
                    last.1 = r.t + half;
                } else {
                    out.push((r.t - half, r.t + half));
                }
            }
            prev_in = now;
        }
        out
    }

    /// Writes `STEM.csv` and `STEM.svg` (α_E(t) over its safe band, and the elbow's distance to
    /// each plane) into `dir`.
    ///
    /// # Errors
    /// I/O or drawing errors, as text.
    pub fn write(&self, dir: &Path, stem: &str) -> Result<(), String> {
        use plotters::prelude::*;
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        std::fs::write(dir.join(format!("{stem}.csv")), self.csv())
            .map_err(|e| format!("{}: {e}", dir.display()))?;
        let svg = dir.join(format!("{stem}.svg"));
        let root = SVGBackend::new(&svg, (1000, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (top, bottom) = root.split_vertically(420);
        // Unwrap α along t so crossing ±π draws as a continuous curve; the band moves with it.
        let mut unwrapped: Vec<(Real, Real, Real, Real)> = Vec::with_capacity(self.rows.len());
        for r in &self.rows {
            let a = match unwrapped.last() {
                Some(&(_, prev, _, _)) => prev + crate::math::angle_diff(r.alpha, prev),
                None => r.alpha,
            };
            let shift = a - r.alpha;
            unwrapped.push((r.t, a, r.safe_arc.0 + shift, r.safe_arc.1 + shift));
        }
        let t0 = self.rows.first().map_or(0.0, |r| r.t);
        let t1 = self.rows.last().map_or(1.0, |r| r.t);
        let clamp = |x: Real| x.clamp(-4.0 * std::f64::consts::PI, 4.0 * std::f64::consts::PI);
        let ymin = self
            .rows
            .iter()
            .map(|r| clamp(r.safe_arc.0))
            .fold(Real::INFINITY, Real::min);
        let ymax = self
            .rows
            .iter()
            .map(|r| clamp(r.safe_arc.1))
            .fold(Real::NEG_INFINITY, Real::max);
        let mut chart = ChartBuilder::on(&top)
            .caption(
                format!(
                    "Elbow angle over its safe band (A = {} mm)",
                    self.amplitude_mm
                ),
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(t0..t1, ymin - 0.1..ymax + 0.1)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("t (s; the flange's y = 150 + 2t mm)")
            .y_desc("α_E (rad, unwrapped)")
            .draw()
            .map_err(|e| e.to_string())?;
        // Stretches that are not `ok`, shaded by outcome: the arm tracked toward the target, or
        // held (out of reach, wrist too close to a plane, anything else).
        for (kind, color) in [
            ("tracking", RGBColor(230, 200, 0)),
            ("unreachable", RGBColor(140, 140, 140)),
            ("wrist_unsafe", RGBColor(255, 140, 0)),
            ("held (other)", RGBColor(200, 0, 0)),
        ] {
            let spans = self.spans(kind);
            if spans.is_empty() {
                continue;
            }
            let (lo, hi) = (ymin - 0.1, ymax + 0.1);
            chart
                .draw_series(
                    spans
                        .into_iter()
                        .map(|(a, b)| Rectangle::new([(a, lo), (b, hi)], color.mix(0.3).filled())),
                )
                .map_err(|e| e.to_string())?
                .label(kind)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 16, y + 5)], color.mix(0.3).filled())
                });
        }
        let band: Vec<(Real, Real)> = unwrapped
            .iter()
            .map(|r| (r.0, clamp(r.3)))
            .chain(unwrapped.iter().rev().map(|r| (r.0, clamp(r.2))))
            .collect();
        chart
            .draw_series(std::iter::once(Polygon::new(band, GREEN.mix(0.25))))
            .map_err(|e| e.to_string())?
            .label("safe arc")
            .legend(|(x, y)| {
                Rectangle::new([(x, y - 5), (x + 16, y + 5)], GREEN.mix(0.25).filled())
            });
        // The chosen α_E, drawn only where the arm moved (a held stretch is a gap, not a line).
        let runs = self.moving_runs();
        for (k, run) in runs.iter().enumerate() {
            let series = chart
                .draw_series(LineSeries::new(
                    unwrapped[run.clone()].iter().map(|r| (r.0, r.1)),
                    BLUE.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            if k == 0 {
                series.label("α_E chosen").legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], BLUE.stroke_width(2))
                });
            }
        }
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(|e| e.to_string())?;

        let dmax = self
            .rows
            .iter()
            .flat_map(|r| r.elbow_distance)
            .fold(self.required_distance, Real::max);
        let mut chart = ChartBuilder::on(&bottom)
            .caption("Elbow distance to each plane", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(t0..t1, 0.0..dmax * 1.05)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc("distance (m)")
            .draw()
            .map_err(|e| e.to_string())?;
        for (k, color) in [(0usize, RED), (1, MAGENTA)] {
            for (i, run) in runs.iter().enumerate() {
                let series = chart
                    .draw_series(LineSeries::new(
                        self.rows[run.clone()]
                            .iter()
                            .map(|r| (r.t, r.elbow_distance[k])),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| e.to_string())?;
                if i == 0 {
                    series
                        .label(format!("plane {}", k + 1))
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
                        });
                }
            }
        }
        chart
            .draw_series(LineSeries::new(
                [(t0, self.required_distance), (t1, self.required_distance)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| e.to_string())?
            .label("required (radius + safety)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK));
        chart
            .configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
        Ok(())
    }
}
