//! Access over gRPC against a served instance configured from a `serve.toml`: world scopes, one
//! commander per exclusive robot, listings that follow scope, token hygiene.
//!
//! The cell is the one a user meets: a shared world `cell` of robots `arm` (an exclusive
//! robot from a robots file, an iiwa14) and `paper`, an operator token for `paper` only, and an
//! admin token.

use std::path::PathBuf;
use std::time::Duration;

use elbowroom::robot::Catalogue;
use elbowroom::service::config::ServeFile;
use elbowroom::service::pb;
use elbowroom::service::pb::kinematics_client::KinematicsClient;
use elbowroom::service::pb::robots_client::RobotsClient;
use elbowroom::service::pb::teleop_client::TeleopClient;
use elbowroom::service::pb::worlds_client::WorldsClient;
use elbowroom::service::{ServiceConfig, pb::redundancy_client::RedundancyClient};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;
use tonic::{Code, Request};

use crate::util::server::{TestServer, flange_with, pose_cmd, start};

/// A test directory, removed on drop.
struct Dir(PathBuf);

impl Dir {
    fn new(tag: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("elbowroom-access-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// SHA-256 of a token as `sha256sum` prints it, computed with `sha256sum` itself when the
/// machine has it, so the digest form is checked against a tool written independently.
fn sha256_hex(token: &str) -> Option<String> {
    use std::io::Write as _;
    let mut child = std::process::Command::new("sha256sum")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .ok()?;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(token.as_bytes())
        .unwrap();
    let out = child.wait_with_output().ok()?;
    Some(
        String::from_utf8(out.stdout)
            .ok()?
            .split_whitespace()
            .next()?
            .to_owned(),
    )
}

const OP: &str = "op-9e1c.token";
const ADMIN: &str = "admin/7f2a+b==";
const PLANNER: &str = "planner-from-env";

/// The server of the cell: config from a `serve.toml` with every way of giving a token.
async fn cell(dir: &Dir) -> TestServer {
    let op_digest = sha256_hex(OP);
    let op_secret = match &op_digest {
        Some(h) => format!("sha256 = \"{h}\""),
        None => format!("token = \"{OP}\""),
    };
    dir.write("admin.token", &format!("{ADMIN}\n"));
    let env_var = format!("ELBOWROOM_TEST_PLANNER_{}", std::process::id());
    let cfg = dir.write(
        "serve.toml",
        &format!(
            r#"
[tokens.operator]
{op_secret}
robots = ["paper"]
permissions = ["use", "command", "edit_world"]

[tokens.admin]
token_file = "admin.token"
robots = ["*"]
permissions = ["admin"]

[tokens.planner]
token_env = "{env_var}"
robots = ["arm", "paper"]
permissions = ["use"]
"#
        ),
    );
    let file = ServeFile::load(&cfg).unwrap();
    let credentials = file
        .credentials(|v| (v == env_var).then(|| PLANNER.to_owned()))
        .unwrap();
    let robots = dir.write(
        "robots.toml",
        "[[robot]]\nname = \"arm\"\npreset = \"iiwa14\"\n",
    );
    let catalogue = Catalogue::with_file(&robots).unwrap();
    let srv = TestServer::start_with(
        catalogue,
        ServiceConfig {
            credentials,
            ..ServiceConfig::default()
        },
    )
    .await;
    // The cell's world, as a world file declares it.
    let world = dir.write(
        "cell.toml",
        "robots = [\"arm\", \"paper\"]\n[[obstacle]]\nname = \"table\"\nshape = \"cuboid\"\n\
         half_extents = [0.4, 0.4, 0.02]\npose = { xyz = [0.5, 0.0, 0.3] }\n",
    );
    let f = elbowroom::world::load_world_file(&world).unwrap();
    srv.service.put_world("cell", f.world, &f.robots).unwrap();
    srv
}

fn authed<T>(msg: T, token: &str) -> Request<T> {
    let mut r = Request::new(msg);
    r.metadata_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    r
}

fn code<T>(r: Result<T, tonic::Status>) -> Code {
    r.map(|_| Code::Ok).unwrap_or_else(|e| e.code())
}

fn get(world: &str) -> pb::GetWorldRequest {
    pb::GetWorldRequest {
        world: world.into(),
        ..Default::default()
    }
}

fn clear(world: &str) -> pb::UpdateWorldRequest {
    pb::UpdateWorldRequest {
        world: world.into(),
        clear_obstacles: true,
        ..Default::default()
    }
}

/// A Teleoperate stream opened with `token`: the request sender, the reply stream and the
/// response header's session id.
async fn open(
    ch: &Channel,
    token: &str,
    s: pb::SessionStart,
) -> Result<
    (
        mpsc::Sender<pb::TeleopRequest>,
        tonic::Streaming<pb::TeleopResponse>,
        u64,
    ),
    tonic::Status,
> {
    let (tx, rx) = mpsc::channel(16);
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Start(s)),
    })
    .await
    .unwrap();
    let resp = TeleopClient::new(ch.clone())
        .teleoperate(authed(ReceiverStream::new(rx), token))
        .await?;
    let id = resp
        .metadata()
        .get("elbowroom-session-id")
        .expect("the session id header")
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    Ok((tx, resp.into_inner(), id))
}

async fn next(
    rx: &mut tonic::Streaming<pb::TeleopResponse>,
) -> Result<pb::TeleopResponse, tonic::Status> {
    tokio::time::timeout(Duration::from_secs(20), rx.message())
        .await
        .expect("a reply within 20 s")
        .map(|m| m.expect("the stream stays open"))
}

async fn flange(ch: &Channel, token: &str, robot: &str, q: &[f64]) -> pb::Pose {
    flange_with(ch, robot, q, |r| authed(r.into_inner(), token)).await
}

const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

#[tokio::test]
async fn a_robot_scoped_token_cannot_change_or_delete_a_world_it_shares() {
    let dir = Dir::new("scope");
    let srv = cell(&dir).await;
    let ch = srv.channel().await;
    let mut w = WorldsClient::new(ch.clone());
    let before = w
        .get_world(authed(get("cell"), ADMIN))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(before.robots, ["arm", "paper"], "GetWorld shows the scope");
    assert_eq!(before.obstacles, 1);
    // The operator may read the cell (it may use paper) …
    assert_eq!(code(w.get_world(authed(get("cell"), OP)).await), Code::Ok);
    // … but neither change nor delete it: it lacks `arm`, and the refusal names it.
    for e in [
        w.update_world(authed(clear("cell"), OP)).await.unwrap_err(),
        w.delete_world(authed(
            pb::DeleteWorldRequest {
                world: "cell".into(),
            },
            OP,
        ))
        .await
        .unwrap_err(),
        w.put_world(authed(
            pb::PutWorldRequest {
                world: "cell".into(),
                ..Default::default()
            },
            OP,
        ))
        .await
        .unwrap_err(),
    ] {
        assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
        assert!(
            e.message().contains("\"arm\"") && e.message().contains("edit_world"),
            "{}",
            e.message()
        );
    }
    // Nor through a paper session on the cell: the world_update is refused, the world intact.
    let (tx, mut rx, _) = open(&ch, OP, start("paper", "cell", &[])).await.unwrap();
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::WorldUpdate(clear(""))),
    })
    .await
    .unwrap();
    let Some(pb::teleop_response::Msg::WorldApplied(a)) = next(&mut rx).await.unwrap().msg else {
        panic!("world_applied expected");
    };
    assert_eq!(a.version, 0);
    assert!(a.error.contains("\"arm\""), "{}", a.error);
    let after = w
        .get_world(authed(get("cell"), ADMIN))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((after.version, after.obstacles), (before.version, 1));
    // Its own private world it may edit; a world of every robot it may not.
    let mine = pb::PutWorldRequest {
        world: "paper-only".into(),
        robots: vec!["paper".into()],
        ..Default::default()
    };
    assert_eq!(code(w.put_world(authed(mine, OP)).await), Code::Ok);
    let everyone = pb::PutWorldRequest {
        world: "anyone".into(),
        ..Default::default()
    };
    let e = w.put_world(authed(everyone, OP)).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    // A world scoped to other robots is not even readable, and not usable by another robot.
    let arm_only = pb::PutWorldRequest {
        world: "arm-only".into(),
        robots: vec!["arm".into()],
        ..Default::default()
    };
    w.put_world(authed(arm_only, ADMIN)).await.unwrap();
    assert_eq!(
        code(w.get_world(authed(get("arm-only"), OP)).await),
        Code::PermissionDenied
    );
    let p = flange(&ch, ADMIN, "paper", &Q).await;
    let e = RedundancyClient::new(ch.clone())
        .resolve(authed(
            pb::ResolveRequest {
                robot: "paper".into(),
                base_from_flange: Some(p),
                dt: 0.01,
                world: "arm-only".into(),
                ..Default::default()
            },
            ADMIN,
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{e:?}");
    // Unknown robots in a declared scope are refused by field.
    let bad = pb::PutWorldRequest {
        world: "x".into(),
        robots: vec!["nope".into()],
        ..Default::default()
    };
    let e = w.put_world(authed(bad, ADMIN)).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().starts_with("robots[0]"), "{}", e.message());
    drop(tx);
    srv.stop().await;
}

#[tokio::test]
async fn deleting_and_putting_a_world_again_reaches_open_sessions_and_versions_only_grow() {
    let dir = Dir::new("delete");
    let srv = cell(&dir).await;
    let ch = srv.channel().await;
    let mut w = WorldsClient::new(ch.clone());
    let p = flange(&ch, ADMIN, "paper", &Q).await;
    let (tx, mut rx, _) = open(&ch, ADMIN, start("paper", "cell", &Q)).await.unwrap();
    let mut seq = 0;
    let mut step = async |tx: &mpsc::Sender<pb::TeleopRequest>| {
        seq += 1;
        tx.send(pb::TeleopRequest {
            msg: Some(pose_cmd(seq, p, 0.01)),
        })
        .await
        .unwrap();
        match next(&mut rx).await.unwrap().msg {
            Some(pb::teleop_response::Msg::Solution(s)) => s,
            other => panic!("solution expected, got {other:?}"),
        }
    };
    let s = step(&tx).await;
    let v1 = s.solution.unwrap().diagnostics.unwrap().world_version;
    w.delete_world(authed(
        pb::DeleteWorldRequest {
            world: "cell".into(),
        },
        ADMIN,
    ))
    .await
    .unwrap();
    let s = step(&tx).await;
    let sol = s.solution.unwrap();
    assert_eq!(sol.outcome, pb::Outcome::WorldDeleted as i32, "{}", s.error);
    assert!(sol.q.is_empty(), "nothing resolved on a deleted world");
    let vd = sol.diagnostics.unwrap().world_version;
    assert!(vd > v1);
    assert_eq!(
        code(w.get_world(authed(get("cell"), ADMIN)).await),
        Code::NotFound
    );
    // Put again (now with a plane the seed configuration cannot clear): the session follows.
    let put = pb::PutWorldRequest {
        world: "cell".into(),
        robots: vec!["arm".into(), "paper".into()],
        planes: vec![pb::Plane {
            normal: Some(pb::Vec3 {
                x: 0.0,
                y: 0.0,
                z: -1.0,
            }),
            offset: 0.0,
            ..Default::default()
        }],
        ..Default::default()
    };
    let info = w.put_world(authed(put, ADMIN)).await.unwrap().into_inner();
    assert!(info.version > vd, "versions of a name never go backwards");
    let s = step(&tx).await;
    let sol = s.solution.unwrap();
    assert_eq!(sol.diagnostics.unwrap().world_version, info.version);
    assert_ne!(
        sol.outcome,
        pb::Outcome::Ok as i32,
        "the new world's plane is seen"
    );
    assert_ne!(sol.outcome, pb::Outcome::WorldDeleted as i32);
    drop(tx);
    srv.stop().await;
}

#[tokio::test]
async fn one_session_commands_an_exclusive_robot_until_taken_over() {
    let dir = Dir::new("lease");
    let srv = cell(&dir).await;
    let ch = srv.channel().await;
    let (tx1, mut rx1, id1) = open(&ch, ADMIN, start("arm", "", &[])).await.unwrap();
    // A second commander is refused, naming the holder.
    let e = open(&ch, ADMIN, start("arm", "", &[])).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(
        e.message()
            .contains(&format!("session {id1} (token \"admin\")")),
        "{}",
        e.message()
    );
    // A token without `command` cannot open a session; one without `take_over` cannot take it.
    let e = open(&ch, PLANNER, start("arm", "", &[])).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied);
    assert!(e.message().contains("command"), "{}", e.message());
    // Shared robots take any number of sessions.
    let a = open(&ch, OP, start("paper", "", &[])).await.unwrap();
    let b = open(&ch, OP, start("paper", "", &[])).await.unwrap();
    // Take-over: the holder's stream ends with ABORTED naming the new holder.
    let take = pb::SessionStart {
        take_over: true,
        ..start("arm", "", &[])
    };
    let (tx2, _rx2, id2) = open(&ch, ADMIN, take).await.unwrap();
    assert_ne!(id1, id2);
    let e = next(&mut rx1).await.unwrap_err();
    assert_eq!(e.code(), Code::Aborted);
    assert!(
        e.message().contains(&format!("session {id2}")),
        "{}",
        e.message()
    );
    drop(tx1);
    // The lease ends with the session: once the second closes, a new one gets it.
    drop(tx2);
    let mut got = None;
    for _ in 0..100 {
        match open(&ch, ADMIN, start("arm", "", &[])).await {
            Ok(s) => {
                got = Some(s);
                break;
            }
            Err(e) => {
                assert_eq!(e.code(), Code::FailedPrecondition);
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
    assert!(got.is_some(), "the lease is released when its session ends");
    drop((a, b, got));
    srv.stop().await;
}

#[tokio::test]
async fn listing_follows_scope_and_tokens_are_taken_exactly() {
    let dir = Dir::new("tokens");
    let srv = cell(&dir).await;
    let ch = srv.channel().await;
    let mut r = RobotsClient::new(ch.clone());
    let names =
        |l: pb::ListRobotsResponse| l.robots.into_iter().map(|r| r.name).collect::<Vec<_>>();
    let op = r
        .list_robots(authed(pb::ListRobotsRequest {}, OP))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(names(op), ["paper"]);
    let planner = r
        .list_robots(authed(pb::ListRobotsRequest {}, PLANNER))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(names(planner), ["paper", "arm"]);
    let all = r
        .list_robots(authed(pb::ListRobotsRequest {}, ADMIN))
        .await
        .unwrap()
        .into_inner();
    let exclusive: Vec<_> = all
        .robots
        .iter()
        .map(|r| (r.name.as_str(), r.exclusive))
        .collect();
    assert_eq!(
        exclusive,
        [
            ("paper", false),
            ("iiwa7", false),
            ("iiwa14", false),
            ("arm", true)
        ]
    );
    // Every token form works (digest, file, environment); padding and near misses do not.
    let k = |t: &str| {
        let mut k = KinematicsClient::new(ch.clone());
        let t = t.to_owned();
        async move {
            code(
                k.elbow_angle(authed(
                    pb::ElbowAngleRequest {
                        robot: "paper".into(),
                        q: Q.to_vec(),
                    },
                    &t,
                ))
                .await,
            )
        }
    };
    for t in [OP, ADMIN, PLANNER] {
        assert_eq!(k(t).await, Code::Ok, "{t}");
    }
    for t in [&format!("{OP} "), &format!(" {OP}"), &OP[1..], "nope"] {
        assert_eq!(k(t).await, Code::Unauthenticated, "{t:?}");
    }
    let mut raw = Request::new(pb::ElbowAngleRequest {
        robot: "paper".into(),
        q: Q.to_vec(),
    });
    raw.metadata_mut()
        .insert("authorization", format!("bearer {OP}").parse().unwrap());
    let e = KinematicsClient::new(ch.clone())
        .elbow_angle(raw)
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    assert!(e.message().contains("Bearer <token>"), "{}", e.message());
    // Health stays open without a token.
    let h = tonic_health::pb::health_client::HealthClient::new(ch)
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await;
    assert!(h.is_ok());
    srv.stop().await;
}

#[test]
fn token_configuration_errors_name_the_entry_and_never_the_secret() {
    let parse = |text: &str| -> Result<(), String> {
        let f: ServeFile = toml::from_str(text).map_err(|e| e.to_string())?;
        f.credentials(|_| None).map(|_| ())
    };
    let e = parse(
        "[tokens.a]\ntoken = \"x\"\nsha256 = \"y\"\nrobots = [\"*\"]\npermissions = [\"use\"]\n",
    )
    .unwrap_err();
    assert!(e.contains("[tokens.a]") && e.contains("exactly one"), "{e}");
    let e = parse("[tokens.a]\ntoken = \"x\"\nrobots = [\"*\"]\npermissions = [\"write\"]\n")
        .unwrap_err();
    assert!(e.contains("unknown permission \"write\""), "{e}");
    let e = parse("[tokens.a]\ntoken = \"x\"\nrobots = [\"*\"]\n").unwrap_err();
    assert!(e.contains("permissions"), "{e}");
    let e = parse("[tokens.a]\ntoken_env = \"NOPE\"\nrobots = [\"*\"]\npermissions = [\"use\"]\n")
        .unwrap_err();
    assert!(e.contains("NOPE is not set"), "{e}");
    let e = parse("[tokens.a]\ntoken = \"x\"\nrobots = [\"*\"]\npermissions = [\"use\"]\n[tokens.b]\ntoken = \"x\"\nrobots = [\"*\"]\npermissions = [\"use\"]\n").unwrap_err();
    assert!(e.contains("same secret"), "{e}");
    let e = parse("[tokens]\n\"sec ret\" = [\"paper\"]\n").unwrap_err();
    assert!(
        !e.contains("sec ret"),
        "the secret stays out of messages: {e}"
    );
    assert!(parse("[tokens]\n\"s3cret\" = [\"paper\"]\n").is_ok());
}
