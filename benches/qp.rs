//! Elbow QP per cycle (Clarabel with in-place updates vs a fresh solver per call, and the default
//! closed-form candidate with its KKT certificate first) and the path QP at N = 1000.
//!
//! Each bench cycles through a seeded pool of 128 problems built outside the timed loop.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use elbowroom::math::Real;
use elbowroom::qp::{
    ElbowProblem, ElbowQp, LinearRow, PathProblem, PathQpSettings, QpSettings, SolverSettings,
    solve_elbow_qp, solve_path_qp,
};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

const POOL: usize = 128;

/// Owned data of one elbow problem: a safe arc, 14 joint-margin rows and 16 clearance rows
/// (a typical cycle: both limits of 7 joints, two links against eight nearby obstacles).
struct Elbow {
    scalars: [Real; 9],
    margins: Vec<LinearRow>,
    clearances: Vec<LinearRow>,
}

impl Elbow {
    fn view(&self) -> ElbowProblem<'_> {
        let [
            delta_lo,
            delta_hi,
            rate,
            delta_0,
            trust_radius,
            delta_pref,
            d_min,
            mc,
            cc,
        ] = self.scalars;
        ElbowProblem {
            delta_lo,
            delta_hi,
            rate,
            delta_0,
            trust_radius,
            delta_pref,
            margins: &self.margins,
            clearances: &self.clearances,
            d_min,
            margin_cap: mc,
            clearance_cap: cc,
        }
    }
}

fn elbow_pool() -> Vec<Elbow> {
    let mut rng = StdRng::seed_from_u64(0xbee1b0);
    (0..POOL)
        .map(|_| {
            let delta_lo: Real = rng.random_range(-0.8..-0.01);
            let delta_hi: Real = rng.random_range(0.01..0.8);
            let rate: Real = rng.random_range(0.01..0.1);
            let delta_0: Real = rng.random_range(-0.5..0.5) * rate;
            let d_min: Real = 0.02;
            let margins = (0..14)
                .map(|_| LinearRow {
                    value: rng.random_range(0.05..1.0),
                    slope: rng.random_range(-2.0..2.0),
                })
                .collect();
            // Feasible at δ = 0 (inside the arc, the rate and the trust region).
            let clearances = (0..16)
                .map(|_| {
                    let slope: Real = rng.random_range(-0.3..0.3);
                    LinearRow {
                        value: d_min + rng.random_range(0.0..0.3) + slope * delta_0,
                        slope,
                    }
                })
                .collect();
            Elbow {
                scalars: [
                    delta_lo,
                    delta_hi,
                    rate,
                    delta_0,
                    0.2,
                    rng.random_range(-1.0..1.0),
                    d_min,
                    1.0,
                    0.2,
                ],
                margins,
                clearances,
            }
        })
        .collect()
}

struct Path {
    reference: Vec<Real>,
    lo: Vec<Real>,
    hi: Vec<Real>,
    rate: Vec<Real>,
}

/// Random-walk corridors with a reference that jumps, so bounds and rate limits are active.
fn path_pool(n: usize, count: usize) -> Vec<Path> {
    let mut rng = StdRng::seed_from_u64(1000);
    (0..count)
        .map(|_| {
            let mut base = Vec::with_capacity(n);
            let mut a: Real = rng.random_range(-1.0..1.0);
            for _ in 0..n {
                base.push(a);
                a += rng.random_range(-0.05..0.05);
            }
            let reference = base
                .iter()
                .enumerate()
                .map(|(k, b)| b + if (k / 50) % 2 == 0 { 0.4 } else { -0.4 })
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
                .map(|w: &[Real]| (w[1] - w[0]).abs() + rng.random_range(0.0..0.02))
                .collect();
            Path {
                reference,
                lo,
                hi,
                rate,
            }
        })
        .collect()
}

fn bench_elbow(c: &mut Criterion) {
    // Clarabel on every problem; the default (closed-form candidate first) is benched last.
    let settings = QpSettings {
        certify_first: false,
        ..QpSettings::default()
    };
    let pool = elbow_pool();
    let mut qp = ElbowQp::new(settings).expect("default settings are valid");
    for p in &pool {
        assert!(qp.solve(&p.view()).unwrap().status.has_solution());
    }
    let mut i = 0;
    c.bench_function("elbow_qp/in_place_update", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(qp.solve(black_box(&pool[i].view())).unwrap())
        })
    });
    let mut i = 0;
    c.bench_function("elbow_qp/fresh_solver", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(solve_elbow_qp(&settings, black_box(&pool[i].view())).unwrap())
        })
    });
    // Variants, to see where the time goes: a smaller clearance capacity (16 rows instead of
    // 64), and refinement/equilibration off.
    let variants = [
        (
            "elbow_qp/in_place_update_16_clearance_rows",
            QpSettings {
                clearance_rows: 16,
                ..settings
            },
        ),
        (
            "elbow_qp/in_place_update_no_refinement",
            QpSettings {
                solver: SolverSettings {
                    iterative_refinement: false,
                    equilibrate: false,
                    ..settings.solver
                },
                ..settings
            },
        ),
    ];
    for (name, s) in variants {
        let mut qp = ElbowQp::new(s).expect("valid settings");
        let mut i = 0;
        c.bench_function(name, |b| {
            b.iter(|| {
                i = (i + 1) % POOL;
                black_box(qp.solve(black_box(&pool[i].view())).unwrap())
            })
        });
    }
    let mut i = 0;
    c.bench_function("elbow_qp/fresh_workspace", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            let mut qp = ElbowQp::new(settings).unwrap();
            black_box(qp.solve(black_box(&pool[i].view())).unwrap())
        })
    });
    let mut qp = ElbowQp::new(QpSettings::default()).expect("default settings are valid");
    let certified = pool
        .iter()
        .filter(|p| qp.solve(&p.view()).unwrap().certified)
        .count();
    eprintln!("elbow_qp/certify_first: {certified} of {POOL} pool problems certified");
    let mut i = 0;
    c.bench_function("elbow_qp/certify_first", |b| {
        b.iter(|| {
            i = (i + 1) % POOL;
            black_box(qp.solve(black_box(&pool[i].view())).unwrap())
        })
    });
}

impl Path {
    fn view(&self) -> PathProblem<'_> {
        PathProblem {
            reference: &self.reference,
            lo: &self.lo,
            hi: &self.hi,
            rate: &self.rate,
            gain: &[],
            shift: &[],
        }
    }
}

fn bench_path(c: &mut Criterion) {
    const N: usize = 1000;
    let settings = PathQpSettings::default();
    let pool = path_pool(N, 8);
    for p in &pool {
        assert!(
            solve_path_qp(&settings, &p.view())
                .unwrap()
                .status
                .has_solution()
        );
    }
    let mut i = 0;
    let mut group = c.benchmark_group("path_qp");
    group.sample_size(20);
    group.bench_function("n1000", |b| {
        b.iter(|| {
            i = (i + 1) % pool.len();
            black_box(solve_path_qp(&settings, black_box(&pool[i].view())).unwrap())
        })
    });
    group.finish();
}

criterion_group!(benches, bench_elbow, bench_path);
criterion_main!(benches);
