//! The live view's HTTP side against a served instance: the page and its JSON, tokens refused
//! and scoped as over gRPC, and the snapshot of a session equal to what its stream answered
//! (its points against the independent FK of `util::geometry`).

use std::net::SocketAddr;

use elbowroom::access::token::{Credential, Credentials, Digest};
use elbowroom::access::{Permission, Permissions, Principal, Robots};
use elbowroom::math::{Pose, Vec3};
use elbowroom::redundancy::Plane;
use elbowroom::robot::Catalogue;
use elbowroom::service::ServiceConfig;
use elbowroom::service::pb;
use elbowroom::world::{Obstacle, ObstacleShape, World};
use nalgebra::{Translation3, UnitQuaternion};
use serde_json::Value;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

use crate::util::geometry::IndependentArm;
use crate::util::server::{
    Session, TestServer, assert_every_reply_in_order, flange, pose_cmd, start,
};

const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

/// `GET path` over HTTP/1.0 with an optional `authorization` value: status and body.
async fn get(addr: SocketAddr, path: &str, auth: Option<&str>) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let auth = auth
        .map(|a| format!("authorization: {a}\r\n"))
        .unwrap_or_default();
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: x\r\n{auth}\r\n").as_bytes())
        .await
        .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).await.unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP answer");
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .expect(head);
    (status, body.to_owned())
}

async fn get_json(addr: SocketAddr, path: &str, auth: Option<&str>) -> Value {
    let (status, body) = get(addr, path, auth).await;
    assert_eq!(status, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// A server with the live view on its own port.
async fn serve(config: ServiceConfig) -> (TestServer, SocketAddr) {
    let srv = TestServer::start_with(Catalogue::builtin(), config).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let web = listener.local_addr().unwrap();
    srv.service.enable_web();
    let svc = srv.service.clone();
    tokio::spawn(async move { svc.serve_web(listener, std::future::pending()).await });
    (srv, web)
}

fn at(x: f64, y: f64, z: f64) -> Pose {
    Pose::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
}

/// A cell with a plane and two obstacles near the arm at `Q`.
fn cell() -> World {
    World::from_parts(
        vec![Plane::new(Vec3::new(0.0, 0.0, 1.0), 0.05).unwrap()],
        [
            Obstacle::new(
                "table",
                ObstacleShape::Cuboid {
                    half_extents: Vec3::new(0.3, 0.3, 0.02),
                },
                at(0.6, 0.0, 0.1),
            ),
            Obstacle::new(
                "lamp",
                ObstacleShape::Ball { radius: 0.05 },
                at(-0.3, 0.4, 0.9),
            ),
        ],
    )
    .unwrap()
}

fn nudged(p: pb::Pose, k: u64) -> pb::Pose {
    let mut p = p;
    let t = p.translation.as_mut().unwrap();
    t.x += 0.002 * (k as f64 * 0.3).sin();
    t.z -= 0.0005 * k as f64;
    p
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("a number, got {v}"))
}

#[tokio::test]
async fn the_page_and_the_json_it_draws_from() {
    let (srv, web) = serve(ServiceConfig::default()).await;
    let (status, html) = get(web, "/", None).await;
    assert_eq!(status, 200);
    assert!(
        html.contains("view.js") && html.contains("view.css"),
        "{html}"
    );
    for asset in ["/view.js", "/view.css"] {
        let (status, body) = get(web, asset, None).await;
        assert_eq!(status, 200, "{asset}");
        assert!(!body.is_empty(), "{asset}");
    }
    assert_eq!(get(web, "/nothing", None).await.0, 404);

    // Every built-in robot, with the geometry of its spec.
    let robots = get_json(web, "/api/robots", None).await;
    let cat = Catalogue::builtin();
    let list = robots["robots"].as_array().unwrap();
    assert_eq!(list.len(), cat.robots().len());
    for r in list {
        let m = cat.get(r["name"].as_str().unwrap()).unwrap();
        assert_eq!(f(&r["link_radii"]["forearm"]), m.link_radii().forearm);
        for (i, row) in m.spec().dh.iter().enumerate() {
            assert_eq!(f(&r["dh"][i]["d"]), row.d);
            assert_eq!(f(&r["dh"][i]["alpha"]), row.alpha);
        }
    }

    // No session yet: nothing live.
    let live = get_json(web, "/api/live", None).await;
    assert_eq!(live["sessions"].as_array().unwrap().len(), 0);

    let world = cell();
    srv.service.put_world("cell", world.clone(), &[]).unwrap();
    let ch = srv.channel().await;
    let pose = flange(&srv.channel().await, "paper", &Q).await;
    let mut s = Session::open(&ch, start("paper", "cell", &Q))
        .await
        .unwrap();
    s.send(pose_cmd(1, pose, 0.01)).await;
    s.solution().await;
    let live = get_json(web, "/api/live", None).await;
    let sessions = live["sessions"].as_array().unwrap();
    assert_eq!(sessions.len(), 1);
    let id = sessions[0]["id"].as_u64().unwrap();
    assert_eq!(sessions[0]["robot"], "paper");
    assert_eq!(sessions[0]["world"], "cell");

    // The session's world: its planes and named obstacles, as put.
    let w = get_json(web, &format!("/api/sessions/{id}/world"), None).await;
    let obstacles = w["obstacles"].as_array().unwrap();
    assert_eq!(obstacles.len(), world.scene().len());
    for (o, want) in obstacles.iter().zip(world.scene().obstacles()) {
        assert_eq!(o["name"], want.name.as_str());
        assert_eq!(o["kind"], want.shape.key());
        let t = &o["pose"]["translation"];
        let wt = want.world_from_shape.translation.vector;
        assert_eq!([f(&t[0]), f(&t[1]), f(&t[2])], [wt.x, wt.y, wt.z]);
    }
    assert_eq!(f(&obstacles[1]["shape"]["radius"]), 0.05);
    let plane = &w["planes"][0];
    assert_eq!(f(&plane["offset"]), world.planes()[0].offset());
    assert_eq!(w["version"].as_u64(), sessions[0]["world_version"].as_u64());
    assert_eq!(
        get(web, "/api/sessions/999999/world", None).await.0,
        404,
        "no such session"
    );

    // A closed stream is no longer listed.
    drop(s);
    let mut gone = false;
    for _ in 0..100 {
        let live = get_json(web, "/api/live", None).await;
        if live["sessions"].as_array().unwrap().is_empty() {
            gone = true;
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert!(gone, "the session's end unlists it");
    srv.stop().await;
}

/// What the snapshot says is what the stream answered last: outcome, seq, joints, α_E, branch,
/// clearance, binding, world version; and its points are the independent FK of those joints.
#[tokio::test]
async fn the_snapshot_is_the_streams_last_reply() {
    let (srv, web) = serve(ServiceConfig::default()).await;
    let world = cell();
    srv.service.put_world("cell", world, &[]).unwrap();
    let ch = srv.channel().await;
    let cat = Catalogue::builtin();
    for robot in ["paper", "iiwa14"] {
        let model = cat.get(robot).unwrap();
        let arm = IndependentArm::new(model.spec());
        let pose = flange(&srv.channel().await, robot, &Q).await;
        let mut s = Session::open(&ch, start(robot, "cell", &Q)).await.unwrap();
        let mut last = None;
        for k in 1..=40u64 {
            s.send(pose_cmd(k, nudged(pose, k), 0.01)).await;
            let reply = s.solution().await;
            assert_eq!(reply.seq, k);
            last = Some(reply);
            // Every few replies, the snapshot read between two commands is the reply just sent.
            if k % 10 != 0 {
                continue;
            }
            let reply = last.clone().unwrap();
            let sol = reply.solution.unwrap();
            let live = get_json(web, "/api/live", None).await;
            let entry = live["sessions"]
                .as_array()
                .unwrap()
                .iter()
                .find(|e| e["robot"] == robot)
                .expect("the session is listed")
                .clone();
            let fr = &entry["frame"];
            assert_eq!(fr["seq"].as_u64(), Some(k));
            assert_eq!(fr["replies"].as_u64(), Some(k));
            let outcome = pb::Outcome::try_from(sol.outcome).unwrap();
            assert_eq!(
                fr["outcome"].as_str().unwrap(),
                outcome
                    .as_str_name()
                    .trim_start_matches("OUTCOME_")
                    .to_ascii_lowercase()
            );
            // Shortest round-trip digits both ways: equal bits.
            assert_eq!(f(&fr["alpha"]), sol.alpha.unwrap(), "{robot} α_E");
            let q: Vec<f64> = fr["q"].as_array().unwrap().iter().map(f).collect();
            assert_eq!(q, sol.q, "{robot} q");
            assert_eq!(
                fr["branch"].as_u64(),
                sol.branch.map(u64::from),
                "{robot} branch"
            );
            let d = sol.diagnostics.unwrap();
            assert_eq!(fr["world_version"].as_u64(), Some(d.world_version));
            let mc = d.min_clearance.expect("obstacles: a clearance");
            assert_eq!(f(&fr["min_clearance"]["value"]), mc.value);
            assert_eq!(
                fr["min_clearance"]["obstacle"].as_u64(),
                Some(mc.obstacle as u64)
            );
            let names = ["table", "lamp"];
            assert_eq!(
                fr["min_clearance"]["obstacle_name"],
                names[mc.obstacle as usize]
            );
            match sol.binding.as_str() {
                "" => assert!(fr["binding"].is_null()),
                b => assert_eq!(fr["binding"]["text"], b),
            }
            // Points: the independent DH product of the reply's joints, world frame.
            let q7: [f64; 7] = q.try_into().unwrap();
            let want = arm.points(&arm.dh_angles(&q7));
            for (name, w) in ["shoulder", "elbow", "wrist", "tool"].iter().zip(want) {
                let p = &fr["points"][name];
                let got = Vec3::new(f(&p[0]), f(&p[1]), f(&p[2]));
                assert!((got - w).norm() < 1e-12, "{robot} {name}: {got} vs {w}");
            }
            // α_E lies in its band.
            let band = &fr["band"];
            assert!(f(&band[0]) <= sol.alpha.unwrap() && sol.alpha.unwrap() <= f(&band[1]));
        }
        // A malformed command is shown as such, the configuration kept.
        s.send(pose_cmd(41, pose, f64::NAN)).await;
        let bad = s.solution().await;
        assert_eq!(
            bad.solution.unwrap().outcome,
            pb::Outcome::InvalidCommand as i32
        );
        let live = get_json(web, "/api/live", None).await;
        let fr = live["sessions"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["robot"] == robot)
            .unwrap()["frame"]
            .clone();
        assert_eq!(fr["outcome"], "invalid_command");
        assert_eq!(fr["seq"].as_u64(), Some(41));
        let kept = last.unwrap().solution.unwrap();
        assert_eq!(f(&fr["alpha"]), kept.alpha.unwrap());
        drop(s);
    }
    srv.stop().await;
}

fn token(name: &str, secret: &str, robots: &[&str], ps: &[Permission]) -> Credential {
    Credential::new(
        Digest::of(secret),
        Principal {
            name: name.into(),
            robots: Robots::from_names(robots.iter().copied()),
            permissions: Permissions::of(ps.iter().copied()),
        },
    )
}

/// The gRPC tokens, read-only: none or a wrong one is 401 on every API route, `use` scopes the
/// robots and sessions listed, and another robot's session is 403.
#[tokio::test]
async fn tokens_are_checked_and_scope_what_is_shown() {
    let credentials = Credentials::new(vec![
        token(
            "driver",
            "drive-all",
            &["*"],
            &[Permission::Use, Permission::Command],
        ),
        token("paper-viewer", "see-paper", &["paper"], &[Permission::Use]),
        token(
            "no-use",
            "see-nothing",
            &["paper"],
            &[Permission::EditWorld],
        ),
    ])
    .unwrap();
    let (srv, web) = serve(ServiceConfig {
        credentials,
        ..ServiceConfig::default()
    })
    .await;
    // The page itself holds no data: open.
    assert_eq!(get(web, "/", None).await.0, 200);
    for path in ["/api/robots", "/api/live", "/api/sessions/1/world"] {
        for auth in [
            None,
            Some("Bearer wrong-token"),
            Some("Bearer  see-paper"),
            Some("see-paper"),
        ] {
            let (status, body) = get(web, path, auth).await;
            assert_eq!(status, 401, "{path} {auth:?}: {body}");
            let v: Value = serde_json::from_str(&body).unwrap();
            assert!(v["error"].as_str().unwrap().contains("token"), "{body}");
        }
    }

    // Two sessions, opened with the driver's token.
    let ch = srv.channel().await;
    let open = |robot: &'static str| {
        let ch = ch.clone();
        async move {
            let (tx, rx) = tokio::sync::mpsc::channel(16);
            tx.send(pb::TeleopRequest {
                msg: Some(pb::teleop_request::Msg::Start(start(robot, "", &Q))),
            })
            .await
            .unwrap();
            let mut req = tonic::Request::new(tokio_stream::wrappers::ReceiverStream::new(rx));
            req.metadata_mut()
                .insert("authorization", "Bearer drive-all".parse().unwrap());
            let resp = pb::teleop_client::TeleopClient::new(ch)
                .teleoperate(req)
                .await
                .unwrap();
            let id: u64 = resp
                .metadata()
                .get("elbowroom-session-id")
                .unwrap()
                .to_str()
                .unwrap()
                .parse()
                .unwrap();
            (tx, resp.into_inner(), id)
        }
    };
    let (_paper_tx, _paper_rx, paper_id) = open("paper").await;
    let (_iiwa_tx, _iiwa_rx, iiwa_id) = open("iiwa14").await;

    let names = |v: &Value, key: &str, field: &str| -> Vec<String> {
        let mut n: Vec<String> = v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r[field].as_str().unwrap().to_owned())
            .collect();
        n.sort();
        n
    };
    let driver = Some("Bearer drive-all");
    let viewer = Some("Bearer see-paper");
    let none = Some("Bearer see-nothing");
    let robots = get_json(web, "/api/robots", driver).await;
    assert_eq!(
        names(&robots, "robots", "name"),
        ["iiwa14", "iiwa7", "paper"]
    );
    let live = get_json(web, "/api/live", driver).await;
    assert_eq!(names(&live, "sessions", "robot"), ["iiwa14", "paper"]);

    let robots = get_json(web, "/api/robots", viewer).await;
    assert_eq!(names(&robots, "robots", "name"), ["paper"]);
    let live = get_json(web, "/api/live", viewer).await;
    assert_eq!(names(&live, "sessions", "robot"), ["paper"]);
    get_json(web, &format!("/api/sessions/{paper_id}/world"), viewer).await;
    let (status, body) = get(web, &format!("/api/sessions/{iiwa_id}/world"), viewer).await;
    assert_eq!(status, 403, "{body}");
    assert!(body.contains("iiwa14") && body.contains("use"), "{body}");

    // A token without `use` sees no robot and no session.
    let robots = get_json(web, "/api/robots", none).await;
    assert!(robots["robots"].as_array().unwrap().is_empty());
    let live = get_json(web, "/api/live", none).await;
    assert!(live["sessions"].as_array().unwrap().is_empty());
    assert_eq!(
        get(web, &format!("/api/sessions/{paper_id}/world"), none)
            .await
            .0,
        403
    );
    srv.stop().await;
}

/// The load generator's viewers poll the live view while its streams run, and every reply
/// still arrives in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bench_client_viewers_poll_beside_the_streams() {
    use elbowroom::bench_client::{BenchSettings, run_bench};
    let (srv, web) = serve(ServiceConfig::default()).await;
    let report = run_bench(&BenchSettings {
        endpoint: format!("http://{}", srv.addr),
        robot: "paper".into(),
        seed: Q.to_vec(),
        streams: 2,
        connections: 2,
        tls_ca_pem: None,
        tls_domain: None,
        rate: 100.0,
        seconds: 0.5,
        radius: 0.02,
        period: 2.0,
        token: None,
        background: None,
        viewers: Some((2, web.to_string())),
        cloud: None,
    })
    .await
    .unwrap();
    assert_every_reply_in_order(&report);
    let (n, v) = report.viewers.as_ref().unwrap();
    assert_eq!(*n, 2);
    assert!(v.polls >= 2, "{}", report.summary());
    assert_eq!(v.failed, 0, "{}", report.summary());
    assert!(v.bytes > 0);
    srv.stop().await;
}
