//! The continuous elbow coordinate between consecutive poses.
//!
//! α_E is measured from the reference direction x_E of each pose's elbow circle. x_E turns with
//! the wrist, and turns by up to π within one step where the wrist passes the reference's
//! singular set (conventional: the vertical line through the shoulder; stereographic: the
//! half-line along e_t), although the elbow need not move at all there. So the elbow's motion
//! from one pose to the next is measured as the online resolver measures it: from the previous
//! elbow point projected onto the new circle, seen from the shoulder
//! ([`ElbowCircle::angle_of`]). [`Transfer`] is that projection as a closed-form function of
//! the previous elbow angle, so that a planner can map whole grids of samples and linearise it.
//!
//! [`elbow_step_bound`] is the most the elbow can move between two poses when it turns by at
//! most `turn` about the new shoulder–wrist axis. Every elbow lies on the sphere of radius d_se
//! about the shoulder S, on the cone of half-angle β about z_E, where `tan β = R / ((O − S)·z_E)`.
//! The projected point P of the previous elbow E₀ on the new circle lies in the meridian
//! (half-plane through the new axis) that holds E₀; on the sphere E₀ is within ε = ∠(z₀, z₁) of
//! angle β₀ from the new axis (triangle inequality), and P at β₁, so `‖E₀ − P‖ ≤ d_se (ε +
//! |β₁ − β₀|)` (a chord is no longer than its arc). From P the elbow turns on a circle of radius
//! R₁, a chord of at most `R₁·turn`. So `‖E₁ − E₀‖ ≤ d_se (ε + |β₁ − β₀|) + R₁·turn`, a bound
//! set by the wrist's motion and the α-rate budget alone.

use crate::kinematics::ElbowCircle;
use crate::math::{Real, atan2_8, sin_cos1, wrap_angle};

/// The continuity angle on one circle (`to`) of the elbow at angle α on the previous circle
/// (`from`), both of the same arm (one shoulder), base frame:
/// `(E_from(α) − S)·x_to = c_x + a_x cos α + b_x sin α`, likewise along `y_to`, and the angle is
/// their `atan2`, exactly [`ElbowCircle::angle_of`] of [`ElbowCircle::point`] up to rounding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Transfer {
    cx: Real,
    ax: Real,
    bx: Real,
    cy: Real,
    ay: Real,
    by: Real,
}

/// Below this projected length (metres) the previous elbow is on the new circle's axis and no
/// continuity angle exists (the threshold of [`ElbowCircle::angle_of`]).
const ON_AXIS: Real = 1e-12;

impl Transfer {
    /// The map from the elbow angles of `from` to the continuity angles on `to`.
    pub(crate) fn between(from: &ElbowCircle, to: &ElbowCircle) -> Self {
        let o = from.center - to.shoulder;
        let (rx, ry) = (from.x * from.radius, from.y * from.radius);
        Transfer {
            cx: o.dot(&to.x),
            ax: rx.dot(&to.x),
            bx: ry.dot(&to.x),
            cy: o.dot(&to.y),
            ay: rx.dot(&to.y),
            by: ry.dot(&to.y),
        }
    }

    /// The projected point `(x, y)` in the `to` frame, metres, and its derivative in α.
    #[inline]
    fn project(&self, alpha: Real) -> ((Real, Real), (Real, Real)) {
        let (s, c) = sin_cos1(alpha);
        (
            (
                self.cx + self.ax * c + self.bx * s,
                self.cy + self.ay * c + self.by * s,
            ),
            (self.bx * c - self.ax * s, self.by * c - self.ay * s),
        )
    }

    /// The continuity angle (radians, (−π, π]) on `to` of the elbow at `alpha` on `from`;
    /// `None` when that elbow lies on the axis of `to`.
    #[inline]
    pub(crate) fn angle(&self, alpha: Real) -> Option<Real> {
        let ((x, y), _) = self.project(alpha);
        (x.hypot(y) >= ON_AXIS).then(|| y.atan2(x))
    }

    /// [`Transfer::angle`], or `alpha` itself where it is undefined (the online resolver's
    /// convention: without a projection, the raw angle is the continuity angle).
    #[inline]
    pub(crate) fn angle_or_same(&self, alpha: Real) -> Real {
        self.angle(alpha).unwrap_or(alpha)
    }

    /// [`Transfer::angle_or_same`] of every angle `origin + θ_j` of a grid, into `out` (one per
    /// entry of `table`, which holds `(sin θ_j, cos θ_j)`): the sums by the angle-addition
    /// formulas and the `atan2`s eight lanes at a time, so a whole row of samples costs about
    /// as much as a few scalar calls.
    pub(crate) fn grid_angles(&self, origin: Real, table: &[(Real, Real)], out: &mut Vec<Real>) {
        let (so, co) = sin_cos1(origin);
        out.clear();
        for chunk in table.chunks(8) {
            let (mut xs, mut ys) = ([1.0; 8], [0.0; 8]);
            for (l, &(st, ct)) in chunk.iter().enumerate() {
                let (s, c) = (so * ct + co * st, co * ct - so * st);
                xs[l] = self.cx + self.ax * c + self.bx * s;
                ys[l] = self.cy + self.ay * c + self.by * s;
            }
            let angles = atan2_8(ys, xs);
            for (l, &(st, ct)) in chunk.iter().enumerate() {
                out.push(if xs[l] * xs[l] + ys[l] * ys[l] >= ON_AXIS * ON_AXIS {
                    angles[l]
                } else {
                    wrap_angle(origin + st.atan2(ct))
                });
            }
        }
    }

    /// `d angle / d alpha` at `alpha` (dimensionless; 1 where the angle is undefined).
    pub(crate) fn slope(&self, alpha: Real) -> Real {
        let ((x, y), (dx, dy)) = self.project(alpha);
        let r2 = x * x + y * y;
        if r2 < ON_AXIS * ON_AXIS {
            1.0
        } else {
            (x * dy - y * dx) / r2
        }
    }
}

/// The cone half-angle β of a circle (radians, [0, π]): the angle at the shoulder between S→W
/// and S→E.
fn cone_angle(c: &ElbowCircle) -> Real {
    c.radius.atan2((c.center - c.shoulder).dot(&c.z))
}

/// The most the elbow can move (metres) from any point of `from` to a point of `to` that is
/// within `turn` radians of its continuity angle: `d_se (ε + |β₁ − β₀|) + R₁·turn` (module
/// docs), with `d_se` the upper-arm length in metres.
pub(crate) fn elbow_step_bound(
    from: &ElbowCircle,
    to: &ElbowCircle,
    d_se: Real,
    turn: Real,
) -> Real {
    let tilt = from.z.cross(&to.z).norm().atan2(from.z.dot(&to.z));
    d_se * (tilt + (cone_angle(to) - cone_angle(from)).abs()) + to.radius * turn
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::elbow::elbow_circle_at_wrist;
    use crate::math::{PI, Vec3, angle_diff};
    use crate::robot::{PRESET_NAMES, preset};

    /// Wrist pairs: random, then near each preset's singular set and across it.
    fn wrist_pairs(model: &crate::robot::ArmModel) -> Vec<(Vec3, Vec3)> {
        let s = model.shoulder();
        let reach = model.d_se() + model.d_ew();
        let mut v = Vec::new();
        for k in 0..200 {
            let t = k as Real * 0.61;
            let dir = Vec3::new(
                t.sin() * (1.7 * t).cos(),
                t.sin() * (1.7 * t).sin(),
                t.cos(),
            );
            let w = s + dir * reach * (0.3 + 0.6 * (0.37 * t).sin().abs());
            let step = Vec3::new((2.3 * t).sin(), (3.1 * t).cos(), (0.7 * t).sin()) * 0.01;
            v.push((w, w + step));
        }
        for miss in [0.0, 1e-9, 1e-6, 1e-3] {
            for h in [0.3, -0.3] {
                let w0 = s + Vec3::new(-1e-4, miss, h);
                v.push((w0, w0 + Vec3::new(2e-4, 0.0, 0.0)));
            }
        }
        v
    }

    #[test]
    fn transfer_is_the_projection_of_the_previous_elbow_and_its_slope_the_derivative() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for (w0, w1) in wrist_pairs(&m) {
                let (Ok(a), Ok(b)) = (
                    elbow_circle_at_wrist(&m, &w0),
                    elbow_circle_at_wrist(&m, &w1),
                ) else {
                    continue;
                };
                let t = Transfer::between(&a, &b);
                for k in 0..64 {
                    let alpha = -PI + 2.0 * PI * k as Real / 64.0;
                    let direct = b.angle_of(&a.point(alpha));
                    match (t.angle(alpha), direct) {
                        (Some(x), Some(y)) => assert!(
                            angle_diff(x, y).abs() < 1e-12,
                            "{name}: {x} vs {y} at α = {alpha}"
                        ),
                        (x, y) => assert_eq!(x.is_some(), y.is_some()),
                    }
                    // Central difference with step h: error ~ h²·|angle'''|, tolerance named.
                    let h = 1e-6;
                    let (Some(up), Some(down)) = (t.angle(alpha + h), t.angle(alpha - h)) else {
                        continue;
                    };
                    let fd = angle_diff(up, down) / (2.0 * h);
                    let g = t.slope(alpha);
                    assert!(
                        (g - fd).abs() < 1e-6 * (1.0 + g.abs()),
                        "{name}: {g} vs {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn grid_angles_match_the_scalar_map() {
        let m = preset("iiwa14").unwrap();
        let table: Vec<(Real, Real)> = (0..37)
            .map(|j| (2.0 * PI * j as Real / 37.0).sin_cos())
            .collect();
        let mut out = Vec::new();
        for (w0, w1) in wrist_pairs(&m) {
            let (Ok(a), Ok(b)) = (
                elbow_circle_at_wrist(&m, &w0),
                elbow_circle_at_wrist(&m, &w1),
            ) else {
                continue;
            };
            let t = Transfer::between(&a, &b);
            for origin in [-PI, -1.0, 0.3, PI] {
                t.grid_angles(origin, &table, &mut out);
                assert_eq!(out.len(), table.len());
                for (j, got) in out.iter().enumerate() {
                    let want = t.angle_or_same(origin + 2.0 * PI * j as Real / 37.0);
                    assert!(angle_diff(*got, want).abs() < 1e-12, "{got} vs {want}");
                }
            }
        }
    }

    #[test]
    fn the_elbow_step_bound_holds_for_sampled_steps_and_is_reached_when_the_wrist_is_still() {
        for name in PRESET_NAMES {
            let m = preset(name).unwrap();
            for (w0, w1) in wrist_pairs(&m) {
                let (Ok(a), Ok(b)) = (
                    elbow_circle_at_wrist(&m, &w0),
                    elbow_circle_at_wrist(&m, &w1),
                ) else {
                    continue;
                };
                let t = Transfer::between(&a, &b);
                let turn = 0.01;
                let bound = elbow_step_bound(&a, &b, m.d_se(), turn);
                for k in 0..64 {
                    let alpha = -PI + 2.0 * PI * k as Real / 64.0;
                    let ac = t.angle_or_same(alpha);
                    for d in [-turn, 0.0, turn] {
                        let moved = (b.point(ac + d) - a.point(alpha)).norm();
                        assert!(moved <= bound + 1e-12, "{name}: {moved} > {bound}");
                    }
                }
                // A still wrist: the bound is the chord allowance alone, R·turn.
                let still = elbow_step_bound(&a, &a, m.d_se(), turn);
                assert!((still - a.radius * turn).abs() < 1e-12);
            }
        }
    }
}
