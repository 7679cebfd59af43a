//! The batch command line: CSV in on stdin, CSV out on stdout, one output line per input row.
//!
//! Formats (other tools rely on them; see the README):
//! - `fk`: in `q1..q7` (rad, the robot's own joint convention); out
//!   `q1,..,q7,T11,..,T44,alpha` with `T = base_from_flange` row-major (metres) and `α_E` (rad).
//! - `ik`: in `T11,..,T44,alpha`; out `row,status,branch,q1,..,q7`, one line per branch, status
//!   `ok` or `singular`; an unreachable row gives `ROW,unreachable,,,,,,,,`.
//!
//! A header line is allowed as the first line; blank lines are skipped. A malformed line stops
//! the run with an error naming the line; every line written before it is complete.

use std::io::{BufRead, Write};

use nalgebra::Matrix4;

use crate::kinematics::{Branch, IkTarget, elbow_angle, forward_kinematics};
use crate::math::{JointVector, Real, pose_from_matrix};
use crate::robot::ArmModel;

/// A failed batch run.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// An input line could not be used.
    #[error("line {line}: {reason}")]
    Input {
        /// 1-based line number in the input.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Reading stdin or writing stdout failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

/// The fk output header.
pub const FK_HEADER: &str =
    "q1,q2,q3,q4,q5,q6,q7,T11,T12,T13,T14,T21,T22,T23,T24,T31,T32,T33,T34,T41,T42,T43,T44,alpha";
/// The ik output header.
pub const IK_HEADER: &str = "row,status,branch,q1,q2,q3,q4,q5,q6,q7";

/// Parses one CSV line of exactly `N` finite numbers.
fn parse_numbers<const N: usize>(text: &str) -> Result<[Real; N], String> {
    let mut out = [0.0; N];
    let mut n = 0;
    for (i, field) in text.split(',').enumerate() {
        if i >= N {
            n = i + 1;
            continue;
        }
        let f = field.trim();
        let v: Real = f
            .parse()
            .map_err(|_| format!("field {} `{f}` is not a number", i + 1))?;
        if !v.is_finite() {
            return Err(format!("field {} `{f}` is not finite", i + 1));
        }
        out[i] = v;
        n = i + 1;
    }
    if n != N {
        return Err(format!("expected {N} comma-separated numbers, found {n}"));
    }
    Ok(out)
}

/// Parses a pose row `T11..T44[,dt]`: 16 numbers, or 17 with the time step (seconds).
fn parse_pose_row(text: &str, default_dt: Real) -> Result<(crate::math::Pose, Real), String> {
    let n = text.split(',').count();
    let (m, dt) = match n {
        16 => (parse_numbers::<16>(text)?, default_dt),
        17 => {
            let v = parse_numbers::<17>(text)?;
            let mut m = [0.0; 16];
            m.copy_from_slice(&v[..16]);
            (m, v[16])
        }
        _ => {
            return Err(format!(
                "expected 16 numbers (T11..T44) or 17 (T11..T44,dt), found {n}"
            ));
        }
    };
    if dt <= 0.0 {
        return Err(format!("dt = {dt} s must be > 0"));
    }
    let pose = pose_from_matrix(&Matrix4::from_row_slice(&m))
        .map_err(|e| format!("T is not a rigid transform: {e}"))?;
    Ok((pose, dt))
}

/// The resolve/path output header.
pub const RESOLVE_HEADER: &str = "row,outcome,branch,alpha,q1,q2,q3,q4,q5,q6,q7,min_clearance";

/// The header of `resolve`'s output: [`RESOLVE_HEADER`] and, per row, how far the configuration
/// is from the row's pose (metres, radians; empty without a configuration) and the constraint
/// that kept it from the pose (empty when `ok`).
pub const TRACK_HEADER: &str = "row,outcome,branch,alpha,q1,q2,q3,q4,q5,q6,q7,min_clearance,\
position_error,orientation_error,binding";

/// One output row of `resolve` / `path`.
struct Resolved<'a> {
    outcome: crate::redundancy::Outcome,
    branch: Option<Branch>,
    alpha: Option<Real>,
    q: Option<&'a JointVector>,
    min_clearance: Option<Real>,
    /// `resolve` only: position and orientation error, binding constraint.
    tracking: Option<(Real, Real, Option<crate::redundancy::Binding>)>,
}

/// A number as the CSV prints it: the shortest text that reads back as the same `f64`, in
/// positional form for magnitudes in [1e-4, 1e16) and with an exponent otherwise
/// (`3.869148943981926e-17`, not thirty-two digits of zeros), as Python's `repr` does.
#[derive(Debug, Clone, Copy)]
pub struct Num(pub Real);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || !a.is_finite() || (1e-4..1e16).contains(&a) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

fn push_resolved(buf: &mut String, model: &ArmModel, row: usize, r: Resolved<'_>) {
    use std::fmt::Write as _;
    let Resolved {
        outcome,
        branch,
        alpha,
        q,
        min_clearance,
        tracking,
    } = r;
    let _ = write!(buf, "{row},{}", outcome.name());
    match branch {
        Some(b) => {
            let _ = write!(buf, ",{b}");
        }
        None => buf.push(','),
    }
    match alpha {
        Some(a) => {
            let _ = write!(buf, ",{}", Num(a));
        }
        None => buf.push(','),
    }
    match q {
        Some(q) => push_joints(buf, &model.joint_map().from_dh(q)),
        None => buf.push_str(",,,,,,,"),
    }
    match min_clearance {
        Some(c) => {
            let _ = write!(buf, ",{}", Num(c));
        }
        None => buf.push(','),
    }
    if let Some((p, o, binding)) = tracking {
        for e in [p, o] {
            if e.is_nan() {
                buf.push(',');
            } else {
                let _ = write!(buf, ",{}", Num(e));
            }
        }
        match binding {
            Some(b) => {
                let _ = write!(buf, ",{b}");
            }
            None => buf.push(','),
        }
    }
    buf.push('\n');
}

/// `elbowroom resolve`: pose rows in, one resolved row out per pose (online, with state).
///
/// `tracking` rows carry a configuration part of the way to the row's pose (exact there, safe,
/// within every limit), with the errors left and the binding constraint; other non-`ok` rows
/// carry the last safe configuration (empty before the first).
///
/// # Errors
/// [`CliError::Input`] for a malformed line (nothing is written for it), or i/o errors.
pub fn run_resolve(
    model: &ArmModel,
    world: &crate::world::World,
    settings: crate::redundancy::ResolverSettings,
    default_dt: Real,
    input: impl BufRead,
    mut out: impl Write,
) -> Result<(), CliError> {
    use crate::redundancy::{Command, Resolver};
    let mut resolver = Resolver::new(model, settings).map_err(|e| CliError::Input {
        line: 0,
        reason: e.to_string(),
    })?;
    writeln!(out, "{TRACK_HEADER}")?;
    let mut buf = String::with_capacity(512);
    for_each_row(input, |row, line, text| {
        let (pose, dt) =
            parse_pose_row(text, default_dt).map_err(|reason| CliError::Input { line, reason })?;
        let sol = resolver
            .step(
                world,
                &Command {
                    base_from_flange: pose,
                    dt,
                    preferred_alpha: None,
                    measured: None,
                },
            )
            .map_err(|e| CliError::Input {
                line,
                reason: e.to_string(),
            })?;
        buf.clear();
        push_resolved(
            &mut buf,
            model,
            row,
            Resolved {
                outcome: sol.outcome,
                branch: sol.branch,
                alpha: sol.alpha,
                q: sol.q.as_ref(),
                min_clearance: sol.diagnostics.min_clearance.map(|c| c.value),
                tracking: Some((sol.position_error, sol.orientation_error, sol.binding)),
            },
        );
        out.write_all(buf.as_bytes())?;
        Ok(())
    })?;
    out.flush()?;
    Ok(())
}

/// `elbowroom path`: every pose row in, then one plan over the whole path out.
///
/// # Errors
/// [`CliError::Input`] for a malformed line (then nothing is written), or i/o errors.
pub fn run_path(
    model: &ArmModel,
    world: &crate::world::World,
    settings: &crate::redundancy::ResolverSettings,
    path: &crate::redundancy::PathSettings,
    default_dt: Real,
    input: impl BufRead,
    mut out: impl Write,
) -> Result<(), CliError> {
    let mut commands = Vec::new();
    for_each_row(input, |_, line, text| {
        commands.push(
            parse_pose_row(text, default_dt).map_err(|reason| CliError::Input { line, reason })?,
        );
        Ok(())
    })?;
    // Long plans take a while: show where the planner is, on stderr, when a person watches it.
    let mut meter = Progress::new(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    let plan = crate::redundancy::plan_path_with(
        model,
        world,
        &commands,
        settings,
        path,
        None,
        &crate::cancel::Cancel::never(),
        &mut |stage, done, total| meter.report(stage, done, total),
    )
    .map_err(|e| CliError::Input {
        line: 0,
        reason: e.to_string(),
    })?;
    meter.finish();
    drop(commands);
    writeln!(out, "{RESOLVE_HEADER}")?;
    let mut buf = String::with_capacity(512);
    for (row, w) in plan.waypoints.iter().enumerate() {
        buf.clear();
        push_resolved(
            &mut buf,
            model,
            row,
            Resolved {
                outcome: w.outcome,
                branch: w.q.and(plan.branch),
                alpha: w.alpha,
                q: w.q.as_ref(),
                min_clearance: w.min_clearance.map(|c| c.value),
                tracking: None,
            },
        );
        out.write_all(buf.as_bytes())?;
    }
    out.flush()?;
    Ok(())
}

/// A progress line on stderr (`path: corridor 41 % (41000/100000 waypoints)`), rewritten at
/// most five times a second and only when enabled (stderr is a terminal).
struct Progress {
    enabled: bool,
    last: Option<std::time::Instant>,
    shown: bool,
}

impl Progress {
    fn new(enabled: bool) -> Self {
        Progress {
            enabled,
            last: None,
            shown: false,
        }
    }

    fn report(&mut self, stage: crate::redundancy::PlanStage, done: usize, total: usize) {
        use crate::redundancy::PlanStage as S;
        if !self.enabled || total < 1000 {
            return;
        }
        let now = std::time::Instant::now();
        if self
            .last
            .is_some_and(|t| now - t < std::time::Duration::from_millis(200))
        {
            return;
        }
        self.last = Some(now);
        let name = match stage {
            S::Prepare => "prepare",
            S::Sample => "samples",
            S::Corridor => "corridor",
            S::Smooth => "smooth",
        };
        let pct = 100 * done / total.max(1);
        eprint!("\rpath: {name} {pct:3} % ({done}/{total} waypoints)\x1b[K");
        self.shown = true;
    }

    fn finish(&mut self) {
        if self.shown {
            eprint!("\r\x1b[K");
        }
    }
}

/// Whether the first line is a header rather than data: it does not start with a number.
fn is_header(text: &str) -> bool {
    let first = text.split(',').next().unwrap_or("").trim();
    first.parse::<Real>().is_err()
}

/// Runs the line loop: skips blanks and a leading header, hands `(row, line_no, text)` to `f`.
fn for_each_row(
    input: impl BufRead,
    mut f: impl FnMut(usize, usize, &str) -> Result<(), CliError>,
) -> Result<(), CliError> {
    let mut row = 0;
    let mut seen_first = false;
    for (i, line) in input.lines().enumerate() {
        let line = line?;
        let text = line.trim();
        if text.is_empty() {
            continue;
        }
        if !seen_first {
            seen_first = true;
            if is_header(text) {
                continue;
            }
        }
        f(row, i + 1, text)?;
        row += 1;
    }
    Ok(())
}

fn push_joints(out: &mut String, q: &JointVector) {
    use std::fmt::Write as _;
    for v in q.iter() {
        let _ = write!(out, ",{}", Num(*v));
    }
}

/// `elbowroom fk`: joint rows in, pose and elbow angle rows out.
///
/// # Errors
/// [`CliError::Input`] for a malformed line (nothing is written for it), or i/o errors.
pub fn run_fk(model: &ArmModel, input: impl BufRead, mut out: impl Write) -> Result<(), CliError> {
    writeln!(out, "{FK_HEADER}")?;
    let mut buf = String::with_capacity(512);
    for_each_row(input, |_, line, text| {
        use std::fmt::Write as _;
        let q_user = JointVector::from(
            parse_numbers::<7>(text).map_err(|reason| CliError::Input { line, reason })?,
        );
        let q = model.joint_map().to_dh(&q_user);
        let t = forward_kinematics(model, &q).to_homogeneous();
        buf.clear();
        for (i, v) in q_user.iter().enumerate() {
            let _ = write!(buf, "{}{}", if i == 0 { "" } else { "," }, Num(*v));
        }
        for r in 0..4 {
            for c in 0..4 {
                let _ = write!(buf, ",{}", Num(t[(r, c)]));
            }
        }
        let _ = write!(buf, ",{}", Num(elbow_angle(model, &q)));
        writeln!(out, "{buf}")?;
        Ok(())
    })?;
    out.flush()?;
    Ok(())
}

/// `elbowroom ik`: pose-and-angle rows in, one row per branch out (or one `unreachable` row).
///
/// # Errors
/// [`CliError::Input`] for a malformed line (nothing is written for it), or i/o errors.
pub fn run_ik(
    model: &ArmModel,
    branch: Option<Branch>,
    input: impl BufRead,
    mut out: impl Write,
) -> Result<(), CliError> {
    writeln!(out, "{IK_HEADER}")?;
    let mut buf = String::with_capacity(2048);
    for_each_row(input, |row, line, text| {
        use std::fmt::Write as _;
        let v = parse_numbers::<17>(text).map_err(|reason| CliError::Input { line, reason })?;
        let m = Matrix4::from_row_slice(&v[..16]);
        let pose = pose_from_matrix(&m).map_err(|e| CliError::Input {
            line,
            reason: format!("T is not a rigid transform: {e}"),
        })?;
        let alpha = v[16];
        buf.clear();
        match IkTarget::new(model, &pose) {
            Err(_) => {
                let _ = writeln!(buf, "{row},unreachable,,,,,,,,");
            }
            Ok(target) => {
                let sols = match branch {
                    Some(b) => vec![target.solve_branch(model, alpha, b)],
                    None => target.solve(model, alpha).to_vec(),
                };
                for s in &sols {
                    let status = if s.singular.any() { "singular" } else { "ok" };
                    let _ = write!(buf, "{row},{status},{}", s.branch);
                    push_joints(&mut buf, &model.joint_map().from_dh(&s.q));
                    buf.push('\n');
                }
            }
        }
        out.write_all(buf.as_bytes())?;
        Ok(())
    })?;
    out.flush()?;
    Ok(())
}

/// `xyz [..] m, rpy [..] deg` of a pose, rounded to 1e-12 m so rounding noise reads as 0.
fn describe_pose(p: &crate::math::Pose) -> String {
    // `+ 0.0` turns −0 into 0.
    let r = |x: Real| (x * 1e12).round() / 1e12 + 0.0;
    let a = |x: Real| (x.to_degrees() * 1e3).round() / 1e3 + 0.0;
    let t = &p.translation.vector;
    let (rr, pp, yy) = p.rotation.euler_angles();
    format!(
        "xyz [{}, {}, {}] m, rpy [{:.3}, {:.3}, {:.3}] deg",
        r(t.x),
        r(t.y),
        r(t.z),
        a(rr),
        a(pp),
        a(yy)
    )
}

/// `elbowroom robots`: a readable description of every robot in the catalogue.
///
/// # Errors
/// Only i/o errors.
pub fn write_robots(models: &[ArmModel], mut out: impl Write) -> std::io::Result<()> {
    use crate::robot::ReferenceDirection;
    let deg = |x: Real| x.to_degrees();
    for m in models {
        let s = m.spec();
        writeln!(out, "{}", m.name())?;
        writeln!(
            out,
            "  DH alpha (deg): {}",
            s.dh.iter()
                .map(|r| format!("{}", deg(r.alpha).round()))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
        writeln!(
            out,
            "  DH d (m):       {}",
            s.dh.iter()
                .map(|r| format!("{}", r.d))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
        writeln!(
            out,
            "  lengths (m):    d_bs {}  d_se {}  d_ew {}  d_wf {}",
            m.d_bs(),
            m.d_se(),
            m.d_ew(),
            m.d_wf()
        )?;
        let lim = (0..7)
            .map(|j| format!("[{:.1}, {:.1}]", deg(s.lower[j]), deg(s.upper[j])))
            .collect::<Vec<_>>()
            .join(" ");
        writeln!(out, "  limits (deg):   {lim}")?;
        let vel = s
            .velocity
            .iter()
            .map(|v| {
                if v.is_finite() {
                    format!("{:.1}", deg(*v))
                } else {
                    "none".into()
                }
            })
            .collect::<Vec<_>>()
            .join(", ");
        writeln!(out, "  speed (deg/s):  {vel}")?;
        let r = m.link_radii();
        writeln!(
            out,
            "  link radii (m): upper_arm {}  forearm {}  hand {}",
            r.upper_arm, r.forearm, r.hand
        )?;
        match m.reference() {
            ReferenceDirection::Conventional => {
                writeln!(out, "  reference:      conventional (x_E ∥ z_0 × z_E)")?
            }
            ReferenceDirection::Stereographic { e_t, e_r } => writeln!(
                out,
                "  reference:      stereographic e_t = [{}, {}, {}], e_r = [{}, {}, {}]",
                e_t.x, e_t.y, e_t.z, e_r.x, e_r.y, e_r.z
            )?,
        }
        writeln!(
            out,
            "  world_from_base: {}",
            describe_pose(m.world_from_base())
        )?;
        let map = m.joint_map();
        if !map.is_identity() {
            writeln!(
                out,
                "  joint map:      q_dh = sign·q + offset; sign {:?}, offset (deg) [{}]",
                map.sign,
                map.offset
                    .iter()
                    .map(|o| format!("{:.3}", deg(*o)))
                    .collect::<Vec<_>>()
                    .join(", ")
            )?;
        }
        if m.has_tool() {
            writeln!(
                out,
                "  flange_from_tool: {}",
                describe_pose(m.flange_from_tool())
            )?;
        }
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::preset;

    #[test]
    fn numbers_print_short_and_read_back_exactly() {
        for (x, want) in [
            (3.869148943981926e-17, "3.869148943981926e-17"),
            (0.1, "0.1"),
            (-2.5e-5, "-2.5e-5"),
            (1e-4, "0.0001"),
            (0.0, "0"),
            (std::f64::consts::PI, "3.141592653589793"),
            (1e20, "1e20"),
        ] {
            assert_eq!(Num(x).to_string(), want);
        }
        let mut rng = crate::testing::Rng(7);
        for _ in 0..1000 {
            let x = rng.range(-1.0, 1.0) * 10f64.powf(rng.range(-30.0, 30.0));
            assert_eq!(Num(x).to_string().parse::<f64>().unwrap(), x);
        }
    }

    #[test]
    fn parse_rejects_bad_fields() {
        assert!(parse_numbers::<3>("1,2,3").is_ok());
        assert!(parse_numbers::<3>("1,2").unwrap_err().contains("found 2"));
        assert!(
            parse_numbers::<3>("1,2,3,4")
                .unwrap_err()
                .contains("found 4")
        );
        assert!(parse_numbers::<3>("1,x,3").unwrap_err().contains("field 2"));
        assert!(
            parse_numbers::<3>("1,inf,3")
                .unwrap_err()
                .contains("not finite")
        );
        assert!(
            parse_numbers::<3>("1,NaN,3")
                .unwrap_err()
                .contains("not finite")
        );
    }

    #[test]
    fn malformed_line_stops_with_its_number_and_no_partial_output() {
        let m = preset("iiwa7").unwrap();
        let input = "q1,q2,q3,q4,q5,q6,q7\n0,0,0,0,0,0,0\n\n0,0,0,1,0,0\n";
        let mut out = Vec::new();
        let e = run_fk(&m, input.as_bytes(), &mut out).unwrap_err();
        assert!(e.to_string().starts_with("line 4:"), "{e}");
        let text = String::from_utf8(out).unwrap();
        assert_eq!(text.lines().count(), 2, "{text}");
        assert!(text.ends_with('\n'));
    }
}
