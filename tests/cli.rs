//! The batch command line end to end: fk → ik round trip, the unreachable line, malformed input.

use std::io::Write;
use std::process::{Command, Stdio};

fn run(args: &[&str], stdin: &str) -> (bool, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_elbowroom"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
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
