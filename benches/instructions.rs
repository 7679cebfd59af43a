//! Fixed loops over the kinematics benches' pool, for instruction counts under callgrind:
//! exact and repeatable where timings on a shared machine are not. `benches/instructions.sh`
//! runs each loop at two lengths and prints the difference per call, so set-up cancels out.
//!
//! `instructions MODE N` runs N calls of MODE (`fk`, `ik_one_branch`, `ik_all_eight`). Run
//! without a mode (as a plain `cargo bench` does) it lists the modes and returns at once.

use std::hint::black_box;

use elbowroom::kinematics::{forward_kinematics, solve_ik, solve_ik_branch};
use elbowroom::robot::preset;

mod common;

use common::{POOL, pool};

const MODES: [&str; 3] = ["fk", "ik_one_branch", "ik_all_eight"];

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
        other => {
            eprintln!("instructions: unknown mode {other:?}, expected one of {MODES:?}");
            std::process::exit(2);
        }
    }
}
