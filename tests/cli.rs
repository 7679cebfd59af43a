//! The batch command line end to end: fk → ik round trip, the unreachable line, malformed input.

use std::io::Write;
use std::process::{Command, Stdio};

use elbowroom::math::{Pose, Vec3};
use elbowroom::world::{Obstacle, ObstacleShape};
use nalgebra::{Translation3, UnitQuaternion};

use crate::util::geometry::{IndependentArm, RawPlane, check_configuration};

fn run(args: &[&str], stdin: &str) -> (bool, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_elbowroom"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    // A command that fails before reading (a bad --world, say) closes its stdin early.
    match child.stdin.take().unwrap().write_all(stdin.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
        r => r.unwrap(),
    }
    let out = child.wait_with_output().unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn numbers(line: &str) -> Vec<f64> {
    line.split(',').map(|f| f.parse().unwrap()).collect()
}

#[test]
fn fk_then_ik_round_trips() {
    let q_rows = "q1,q2,q3,q4,q5,q6,q7\n0.1,0.5,-0.2,-1.2,0.3,0.8,0\n-2.0,1.1,0.4,0.9,-0.3,-1.4,2.5\n1.0,-0.6,2.0,-2.0,1.2,0.4,-0.5\n";
    for robot in ["paper", "iiwa7", "iiwa14"] {
        let (ok, fk, err) = run(&["fk", "--robot", robot], q_rows);
        assert!(ok, "{err}");
        let lines: Vec<&str> = fk.lines().collect();
        assert_eq!(lines[0], elbowroom::cli::FK_HEADER);
        assert_eq!(lines.len(), 4);
        let mut ik_in =
            String::from("T11,T12,T13,T14,T21,T22,T23,T24,T31,T32,T33,T34,T41,T42,T43,T44,alpha\n");
        for l in &lines[1..] {
            let v = numbers(l);
            assert_eq!(v.len(), 24);
            ik_in.push_str(&l.split(',').skip(7).collect::<Vec<_>>().join(","));
            ik_in.push('\n');
        }
        let (ok, ik, err) = run(&["ik", "--robot", robot], &ik_in);
        assert!(ok, "{err}");
        let ik_lines: Vec<&str> = ik.lines().collect();
        assert_eq!(ik_lines[0], elbowroom::cli::IK_HEADER);
        assert_eq!(ik_lines.len(), 1 + 3 * 8);
        // Each input row's q appears among its eight solutions.
        for (row, l) in lines[1..].iter().enumerate() {
            let q = &numbers(l)[..7];
            let found = ik_lines[1..]
                .iter()
                .filter(|s| s.starts_with(&format!("{row},")))
                .any(|s| {
                    let f: Vec<&str> = s.split(',').collect();
                    assert!(f[1] == "ok" || f[1] == "singular");
                    let sol: Vec<f64> = f[3..].iter().map(|x| x.parse().unwrap()).collect();
                    sol.iter()
                        .zip(q)
                        .all(|(a, b)| elbowroom::math::angle_diff(*a, *b).abs() < 1e-9)
                });
            assert!(found, "{robot} row {row}: q not among the solutions");
        }
        // Feeding the solutions back through fk reproduces the pose.
        let sol_rows: String = ik_lines[1..]
            .iter()
            .map(|s| s.split(',').skip(3).collect::<Vec<_>>().join(",") + "\n")
            .collect();
        let (ok, fk2, _) = run(&["fk", "--robot", robot], &sol_rows);
        assert!(ok);
        for (i, l) in fk2.lines().skip(1).enumerate() {
            let a = numbers(l);
            let b = numbers(lines[1 + i / 8]);
            for k in 7..23 {
                assert!((a[k] - b[k]).abs() < 1e-9, "{robot} solution {i} entry {k}");
            }
        }
        // --branch gives one line per row.
        let (ok, one, _) = run(&["ik", "--robot", robot, "--branch", "5"], &ik_in);
        assert!(ok);
        assert_eq!(one.lines().count(), 4);
        assert!(
            one.lines()
                .skip(1)
                .all(|l| l.split(',').nth(2) == Some("5"))
        );
    }
}

#[test]
fn unreachable_row_is_one_line_and_the_run_goes_on() {
    let input = "1,0,0,5,0,1,0,0,0,0,1,0,0,0,0,1,0.3\n1,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1,0.3\n";
    let (ok, out, err) = run(&["ik", "--robot", "iiwa14"], input);
    assert!(ok, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines[1], "0,unreachable,,,,,,,,");
    assert_eq!(lines[1].split(',').count(), 10);
    assert_eq!(lines.len(), 1 + 1 + 8);
    assert!(lines[2].starts_with("1,"));
}

#[test]
fn malformed_input_names_the_line_and_writes_nothing_for_it() {
    let good = "1,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1,0.3\n";
    for bad in [
        "1,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1\n",
        "1,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1,abc\n",
        "2,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1,0.3\n",
        "1,0,0,0.2,0,1,0,0,0,0,1,0.9,0,0,0,1,NaN\n",
    ] {
        let (ok, out, err) = run(&["ik", "--robot", "iiwa14"], &format!("{good}{bad}{good}"));
        assert!(!ok, "accepted {bad}");
        assert!(err.contains("line 2"), "{err}");
        assert_eq!(out.lines().count(), 1 + 8, "{out}");
        assert!(out.ends_with('\n'));
    }
    let (ok, out, err) = run(&["fk", "--robot", "paper"], "0,0,0,0,0,0,0\n0,0,0,0,0,0\n");
    assert!(
        !ok && err.contains("line 2") && err.contains("found 6"),
        "{err}"
    );
    assert_eq!(out.lines().count(), 2);
    let (ok, _, err) = run(&["fk", "--robot", "ur5"], "");
    assert!(
        !ok && err.contains("unknown robot") && err.contains("iiwa14"),
        "{err}"
    );
}

#[test]
fn robots_lists_the_catalogue_and_reads_a_config() {
    let (ok, out, _) = run(&["robots"], "");
    assert!(ok);
    for name in ["paper", "iiwa7", "iiwa14"] {
        assert!(out.lines().any(|l| l == name), "{out}");
    }
    let dir = std::env::temp_dir().join(format!("elbowroom-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("robots.toml");
    std::fs::write(
        &cfg,
        "[[robot]]\nname = \"cell-a\"\npreset = \"iiwa7\"\nbase = { xyz = [1.0, 0.0, 0.0] }\n",
    )
    .unwrap();
    let (ok, out, err) = run(&["robots", "--config", cfg.to_str().unwrap()], "");
    assert!(ok, "{err}");
    assert!(out.lines().any(|l| l == "cell-a"));
    std::fs::write(
        &cfg,
        "[[robot]]\nname = \"cell-a\"\npreset = \"iiwa7\"\nbase = { xyz = [1.0, 0.0] }\n",
    )
    .unwrap();
    let (ok, _, err) = run(&["robots", "--config", cfg.to_str().unwrap()], "");
    assert!(!ok && err.contains("robots.toml"), "{err}");
}

fn pose_rows(robot: &str, qs: &[[f64; 7]], dt: Option<f64>) -> String {
    let input: String = qs
        .iter()
        .map(|q| {
            q.iter()
                .map(|v| v.to_string())
                .collect::<Vec<_>>()
                .join(",")
                + "\n"
        })
        .collect();
    let (ok, fk, err) = run(&["fk", "--robot", robot], &input);
    assert!(ok, "{err}");
    fk.lines()
        .skip(1)
        .map(|l| {
            let t: Vec<&str> = l.split(',').skip(7).take(16).collect();
            let mut row = t.join(",");
            if let Some(dt) = dt {
                row.push_str(&format!(",{dt}"));
            }
            row + "\n"
        })
        .collect()
}

#[test]
fn resolve_and_path_track_the_poses_and_report_outcomes() {
    let qs: Vec<[f64; 7]> = (0..20)
        .map(|k| {
            let t = k as f64 * 0.01;
            [0.2 + t, 0.6, -0.3, -1.3 + t, 0.4, 0.9, 0.1]
        })
        .collect();
    let rows = pose_rows("iiwa14", &qs, Some(0.05));
    let dir = std::env::temp_dir().join(format!("elbowroom-resolve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let world = dir.join("world.toml");
    std::fs::write(
        &world,
        "[[plane]]\nnormal = [0.0, 0.0, 1.0]\noffset = 0.0\n\n[[obstacle]]\nname = \"post\"\nshape = \"capsule\"\nhalf_height = 0.5\nradius = 0.05\npose = { xyz = [-0.8, 0.0, 0.5] }\n",
    )
    .unwrap();
    for cmd in ["resolve", "path"] {
        let (ok, out, err) = run(
            &[cmd, "--robot", "iiwa14", "--world", world.to_str().unwrap()],
            &rows,
        );
        assert!(ok, "{cmd}: {err}");
        let lines: Vec<&str> = out.lines().collect();
        let header = if cmd == "resolve" {
            elbowroom::cli::TRACK_HEADER
        } else {
            elbowroom::cli::RESOLVE_HEADER
        };
        assert_eq!(lines[0], header);
        assert_eq!(lines.len(), 21, "{out}");
        // Every row is ok, safe by the tests' own geometry (the floor plane and the post, the
        // clearance column recomputed), and its joints reproduce the commanded pose through fk.
        let arm = IndependentArm::new(elbowroom::robot::preset("iiwa14").unwrap().spec());
        let floor = [RawPlane::NormalOffset {
            n: Vec3::z(),
            d: 0.0,
        }];
        let post = [Obstacle::new(
            "post",
            ObstacleShape::Capsule {
                half_height: 0.5,
                radius: 0.05,
            },
            Pose::from_parts(
                Translation3::new(-0.8, 0.0, 0.5),
                UnitQuaternion::identity(),
            ),
        )];
        let q_rows: String = lines[1..]
            .iter()
            .enumerate()
            .map(|(k, l)| {
                let f: Vec<&str> = l.split(',').collect();
                assert_eq!(f.len(), if cmd == "resolve" { 15 } else { 12 });
                assert_eq!(f[1], "ok", "{cmd}: {l}");
                let q: [f64; 7] = std::array::from_fn(|j| f[4 + j].parse().unwrap());
                let pose = arm.flange_in_base(&arm.dh_angles(&qs[k]));
                let c = check_configuration(&arm, &floor, &post, 0.02, &pose, &q, 1e-9)
                    .unwrap_or_else(|e| panic!("{cmd} row {k}: {e}"))
                    .unwrap();
                let reported: f64 = f[11].parse().unwrap();
                assert!(
                    (reported - c).abs() < 1e-9,
                    "{cmd}: clearance {reported} vs {c}"
                );
                f[4..11].join(",") + "\n"
            })
            .collect();
        let back = pose_rows(
            "iiwa14",
            &q_rows
                .lines()
                .map(|l| {
                    let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                    <[f64; 7]>::try_from(v).unwrap()
                })
                .collect::<Vec<_>>(),
            None,
        );
        for (a, b) in back.lines().zip(rows.lines()) {
            let a: Vec<f64> = a.split(',').map(|x| x.parse().unwrap()).collect();
            let b: Vec<f64> = b.split(',').take(16).map(|x| x.parse().unwrap()).collect();
            for k in 0..16 {
                assert!((a[k] - b[k]).abs() < 1e-9, "{cmd}: pose entry {k}");
            }
        }
    }
    // An unreachable row (3 m out) is tracked toward, naming what stops the arm, and the stream
    // goes on; a bad world file is an error.
    let far = "1,0,0,3,0,1,0,0,0,0,1,0,0,0,0,1\n";
    let (ok, out, _) = run(
        &["resolve", "--robot", "iiwa14"],
        &format!("{}{far}", rows.lines().next().unwrap().to_owned() + "\n"),
    );
    assert!(ok);
    let row = out.lines().nth(2).unwrap();
    assert!(row.starts_with("1,tracking,"), "{out}");
    let f: Vec<&str> = row.split(',').collect();
    assert_eq!(f.len(), 15, "{row}");
    let err: f64 = f[12].parse().unwrap();
    assert!(err > 2.0 && err < 3.0, "{row}");
    assert!(!f[14].is_empty(), "{row}");
    std::fs::write(
        &world,
        "[[plane]]\nnormal = [0.0, 0.0, 0.0]\noffset = 1.0\n",
    )
    .unwrap();
    let (ok, _, err) = run(
        &[
            "resolve",
            "--robot",
            "iiwa14",
            "--world",
            world.to_str().unwrap(),
        ],
        &rows,
    );
    assert!(
        !ok && err.contains("world.toml") && err.contains("plane[0]"),
        "{err}"
    );
}

#[test]
fn demo_writes_its_files_and_summary() {
    let dir = std::env::temp_dir().join(format!("elbowroom-demo-{}", std::process::id()));
    let (ok, out, err) = run(&["demo", "paper", "--out", dir.to_str().unwrap()], "");
    assert!(ok, "{err}");
    assert!(
        out.contains("amplitude 1 mm") && out.contains("(0 not ok)"),
        "{out}"
    );
    for f in [
        "paper.csv",
        "paper.svg",
        "paper_100mm.csv",
        "paper_100mm.svg",
    ] {
        let meta = std::fs::metadata(dir.join(f)).unwrap();
        assert!(meta.len() > 1000, "{f} is too small");
    }
    let svg = std::fs::read_to_string(dir.join("paper.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("Elbow angle"));
    // The summary the README shows under its first command is what the demo prints, line by
    // line (a `  ...` line skips what the README leaves out), counts of each outcome included.
    let readme = include_str!("../README.md");
    let block = readme
        .split("## First command to try")
        .nth(1)
        .and_then(|s| s.split("```text\n").nth(1))
        .and_then(|b| b.split("\n```").next())
        .expect("the README shows the demo's summary");
    // Printed as the README's `--out out` would print it.
    let out = out.replace(&format!("{}/", dir.display()), "out/");
    let mut printed = out.lines();
    let mut skipping = false;
    for want in block.lines() {
        if want.trim() == "..." {
            skipping = true;
            continue;
        }
        loop {
            let got = printed
                .next()
                .unwrap_or_else(|| panic!("the demo printed no line\n{want}\n{out}"));
            if got == want {
                skipping = false;
                break;
            }
            assert!(
                skipping,
                "the demo printed\n{got}\nthe README shows\n{want}"
            );
        }
    }
}

/// The README's worked example is what the tool prints: each `$ ` command of the section's code
/// block is run (with `elbowroom` the built binary) and its output compared line by line; a
/// `...` line skips output lines up to the next line shown.
#[test]
fn the_readme_worked_example_is_what_the_tool_prints() {
    let readme = include_str!("../README.md");
    let section = readme
        .split("### Worked example")
        .nth(1)
        .expect("the README has a worked example");
    let block = section
        .split("```sh\n")
        .nth(1)
        .and_then(|b| b.split("\n```").next())
        .expect("a sh code block");
    let mut lines = block.lines().peekable();
    let mut commands = 0;
    while let Some(line) = lines.next() {
        let Some(cmd) = line.strip_prefix("$ ") else {
            assert!(line.is_empty(), "output without a command: {line}");
            continue;
        };
        let mut cmd = cmd.to_owned();
        while cmd.ends_with('\\') {
            cmd.pop();
            cmd.push_str(lines.next().expect("a continued line").trim_start());
        }
        let mut shown = Vec::new();
        while let Some(l) = lines.peek() {
            if l.is_empty() || l.starts_with("$ ") {
                break;
            }
            shown.push(lines.next().unwrap().to_owned());
        }
        let bin = env!("CARGO_BIN_EXE_elbowroom");
        let out = Command::new("sh")
            .arg("-c")
            .arg(cmd.replace("elbowroom ", &format!("{bin} ")))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{cmd}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let printed = String::from_utf8(out.stdout).unwrap();
        let mut printed = printed.lines();
        let mut skipping = false;
        for want in &shown {
            if want == "..." {
                skipping = true;
                continue;
            }
            loop {
                let got = printed
                    .next()
                    .unwrap_or_else(|| panic!("{cmd}: no line {want}"));
                if got == want {
                    break;
                }
                assert!(skipping, "{cmd}: printed\n{got}\nREADME shows\n{want}");
            }
            skipping = false;
        }
        commands += 1;
    }
    assert_eq!(commands, 2, "both commands of the example ran");
}
