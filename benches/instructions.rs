//! Fixed loops over the kinematics benches' pool, for instruction counts under callgrind:
//! exact and repeatable where timings on a shared machine are not. `benches/instructions.sh`
//! runs each loop at two lengths and prints the difference per call, so set-up cancels out.
//!
//! `instructions MODE N` runs N calls of MODE (`fk`, `ik_one_branch`, `ik_all_eight`, and the
//! live view's two sides: `live_publish`, what a Teleop step adds to publish its reply, and
//! `live_read`, what a viewer's poll costs per session: the copy and its JSON). Run without a
//! mode (as a plain `cargo bench` does) it lists the modes and returns at once.

use std::hint::black_box;

use elbowroom::kinematics::{forward_kinematics, solve_ik, solve_ik_branch};
use elbowroom::redundancy::{Command, Resolver, ResolverSettings};
use elbowroom::robot::preset;
use elbowroom::web::live::{Frame, LiveView};
use elbowroom::world::World;

mod common;

use common::{POOL, pool};

const MODES: [&str; 5] = [
    "fk",
    "ik_one_branch",
    "ik_all_eight",
    "live_publish",
    "live_read",
];

fn main() {
    // cargo passes `--bench` to harness-less benches; everything else is ours.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let Some(mode) = args.first() else {
        eprintln!("instructions MODE N, MODE one of {MODES:?}; see benches/instructions.sh");
        return;
    };
    let n: usize = match args.get(1).map(|s| s.parse()) {
        Some(Ok(n)) => n,
        _ => {
            eprintln!("instructions: N must be a count of calls");
            std::process::exit(2);
        }
    };
    let arm = preset("iiwa14").unwrap();
    let p = pool(&arm);
    let mut i = 0;
    let mut next = || {
        i = (i + 1) % POOL;
        i
    };
    match mode.as_str() {
        "fk" => (0..n).for_each(|_| {
            black_box(forward_kinematics(&arm, black_box(&p.q[next()])));
        }),
        "ik_one_branch" => (0..n).for_each(|_| {
            let k = next();
            let _ = black_box(solve_ik_branch(
                &arm,
                black_box(&p.pose[k]),
                p.alpha[k],
                p.branch[k],
            ));
        }),
        "ik_all_eight" => (0..n).for_each(|_| {
            let k = next();
            let _ = black_box(solve_ik(&arm, black_box(&p.pose[k]), p.alpha[k]));
        }),
        "live_publish" | "live_read" => {
            // One real reply of a seeded session (set-up, run at every N).
            let mut r = Resolver::new(&arm, ResolverSettings::default()).unwrap();
            r.seed(&p.q[0], 0);
            let pose = forward_kinematics(&arm, &p.q[0]);
            let sol = r.step(&World::new(), &Command::new(pose, 1e-3)).unwrap();
            let view = LiveView::new();
            view.publish(&Frame::resolved(&arm, &sol, 0, 0, 0.0));
            for k in 0..n as u64 {
                if mode == "live_publish" {
                    let f = Frame::resolved(&arm, black_box(&sol), k, k, k as f64 * 1e-3);
                    view.publish(black_box(&f));
                } else {
                    let f = view.read().expect("published");
                    black_box(elbowroom::web::scene::frame_json(&f, None));
                }
            }
        }
        other => {
            eprintln!("instructions: unknown mode {other:?}, expected one of {MODES:?}");
            std::process::exit(2);
        }
    }
}
