//! The service under abuse: malformed bytes, huge names, heavy requests, deadlines, shutdown,
//! silent clients, memory budgets. Each test drives a real server through a real client.

use std::time::Duration;

use elbowroom::service::pb;
use elbowroom::service::pb::redundancy_client::RedundancyClient;
use elbowroom::service::pb::robots_client::RobotsClient;
use elbowroom::service::pb::teleop_client::TeleopClient;
use elbowroom::service::pb::worlds_client::WorldsClient;
use elbowroom::service::{Limits, ServiceConfig, Timeouts};
use prost::Message;
use prost::bytes::{Buf, BufMut};
use tonic::Code;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::transport::Channel;

use crate::util::server::{Session, TestServer, flange, pose_cmd, start};

/// A codec that sends and receives raw message bytes, so a test can put anything on the wire.
#[derive(Debug, Clone, Copy, Default)]
struct RawCodec;

#[derive(Debug, Clone, Copy, Default)]
struct Raw;

impl Encoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(&mut self, item: Vec<u8>, dst: &mut EncodeBuf<'_>) -> Result<(), tonic::Status> {
        dst.put_slice(&item);
        Ok(())
    }
}

impl Decoder for Raw {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        let mut v = vec![0; src.remaining()];
        src.copy_to_slice(&mut v);
        Ok(Some(v))
    }
}

impl Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = Raw;
    type Decoder = Raw;
    fn encoder(&mut self) -> Raw {
        Raw
    }
    fn decoder(&mut self) -> Raw {
        Raw
    }
}

async fn raw_unary(
    ch: &Channel,
    path: &'static str,
    body: Vec<u8>,
) -> Result<Vec<u8>, tonic::Status> {
    let mut g = tonic::client::Grpc::new(ch.clone());
    g.ready().await.unwrap();
    g.unary(
        tonic::Request::new(body),
        tonic::codegen::http::uri::PathAndQuery::from_static(path),
        RawCodec,
    )
    .await
    .map(tonic::Response::into_inner)
}

const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

#[tokio::test]
async fn malformed_protobuf_is_invalid_argument_naming_the_field() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    // Field 1 (robot, a string) holding bytes that are not UTF-8.
    let e = raw_unary(
        &ch,
        "/elbowroom.v1.Kinematics/ForwardKinematics",
        vec![0x0a, 0x02, 0xff, 0xfe],
    )
    .await
    .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    assert!(e.message().contains("robot"), "{}", e.message());
    // A length running past the end of the body.
    let e = raw_unary(
        &ch,
        "/elbowroom.v1.Robots/DescribeRobot",
        vec![0x0a, 0x7f, b'x'],
    )
    .await
    .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    // The same well-formed request is answered.
    let ok = pb::DescribeRobotRequest {
        robot: "paper".into(),
    };
    let bytes = raw_unary(
        &ch,
        "/elbowroom.v1.Robots/DescribeRobot",
        ok.encode_to_vec(),
    )
    .await
    .unwrap();
    assert_eq!(pb::RobotInfo::decode(&*bytes).unwrap().name, "paper");
    srv.stop().await;
}

#[tokio::test]
async fn a_bad_message_mid_stream_ends_it_invalid_argument_after_answering_the_rest() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let msg = |m: pb::teleop_request::Msg| pb::TeleopRequest { msg: Some(m) }.encode_to_vec();
    let start = msg(pb::teleop_request::Msg::Start(crate::util::server::start(
        "paper", "", &Q,
    )));
    let cmd = |seq| msg(crate::util::server::pose_cmd(seq, p0, 0.01));
    // Field 2 (command) whose length runs past the end of the message.
    let garbage = vec![0x12, 0x40, 0x08];
    let outbound = tokio_stream::iter(vec![start, cmd(1), cmd(2), garbage, cmd(3)]);
    let mut g = tonic::client::Grpc::new(ch.clone());
    g.ready().await.unwrap();
    let mut inbound = g
        .streaming(
            tonic::Request::new(outbound),
            tonic::codegen::http::uri::PathAndQuery::from_static(
                "/elbowroom.v1.Teleop/Teleoperate",
            ),
            RawCodec,
        )
        .await
        .unwrap()
        .into_inner();
    let mut seqs = Vec::new();
    let end = loop {
        match tokio::time::timeout(Duration::from_secs(20), inbound.message())
            .await
            .expect("an answer within 20 s")
        {
            Ok(Some(bytes)) => match pb::TeleopResponse::decode(&*bytes).unwrap().msg {
                Some(pb::teleop_response::Msg::Solution(s)) => seqs.push(s.seq),
                other => panic!("a solution expected, got {other:?}"),
            },
            Ok(None) => panic!("the stream ended OK after {seqs:?}"),
            Err(e) => break e,
        }
    };
    assert_eq!(seqs, [1, 2]);
    assert_eq!(end.code(), Code::InvalidArgument, "{}", end.message());
    assert!(end.message().contains("TeleopRequest"), "{}", end.message());
    srv.stop().await;
}

#[tokio::test]
async fn echoed_names_are_truncated() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let name = "r".repeat(100_000);
    let e = RobotsClient::new(ch.clone())
        .describe_robot(pb::DescribeRobotRequest {
            robot: name.clone(),
        })
        .await
        .unwrap_err();
    assert_eq!(
        e.code(),
        Code::NotFound,
        "{}",
        &e.message()[..100.min(e.message().len())]
    );
    assert!(e.message().len() < 256, "{} bytes", e.message().len());
    assert!(
        e.message().contains(&format!("\"{}\"…", &name[..64])),
        "{}",
        e.message()
    );
    srv.stop().await;
}

/// A server with these limits and timings.
async fn server(limits: Limits, timeouts: Timeouts) -> TestServer {
    TestServer::start_with(
        elbowroom::robot::Catalogue::builtin(),
        ServiceConfig {
            limits,
            timeouts,
            ..ServiceConfig::default()
        },
    )
    .await
}

/// Limits that let any PlanPath through.
fn unlimited_paths() -> Limits {
    Limits {
        max_path_samples: usize::MAX,
        max_path_transitions: usize::MAX,
        ..Limits::default()
    }
}

/// A straight path of `n` waypoints from `p0`, 10 ms apart, asking for `samples` samples: with
/// 65 536 samples the planner's programme needs minutes of CPU.
fn heavy_path(p0: pb::Pose, n: usize, samples: u32) -> pb::PlanPathRequest {
    let t = p0.translation.unwrap();
    pb::PlanPathRequest {
        robot: "paper".into(),
        waypoints: (0..n)
            .map(|i| pb::PathPoint {
                base_from_flange: Some(pb::Pose {
                    translation: Some(pb::Vec3 {
                        z: t.z + 1e-4 * i as f64,
                        ..t
                    }),
                    ..p0
                }),
                dt: 0.01,
                preferred_alpha: None,
            })
            .collect(),
        samples,
        ..Default::default()
    }
}

/// Waits (at most 20 s, polling) until `f` holds.
async fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(20), "{what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test]
async fn a_deadline_stops_the_work_it_started() {
    let srv = server(unlimited_paths(), Timeouts::default()).await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let mut req = tonic::Request::new(heavy_path(p0, 200, 65536));
    req.set_timeout(Duration::from_millis(300));
    let e = RedundancyClient::new(ch.clone())
        .plan_path(req)
        .await
        .unwrap_err();
    // The server stops the work a little before the deadline and says DEADLINE_EXCEEDED;
    // should tonic's own timer around the handler win the race, it says CANCELLED.
    assert!(
        matches!(e.code(), Code::DeadlineExceeded | Code::Cancelled),
        "{:?} {}",
        e.code(),
        e.message()
    );
    // Without cancellation this plan would keep a compute thread busy for minutes.
    eventually("the abandoned plan stops", || {
        srv.service.computations() == 0
    })
    .await;
    // A client that cancels (drops the call) stops its work the same way.
    let call = tokio::spawn({
        let ch = ch.clone();
        async move {
            RedundancyClient::new(ch)
                .plan_path(heavy_path(p0, 200, 65536))
                .await
        }
    });
    eventually("the plan runs", || srv.service.computations() == 1).await;
    call.abort();
    eventually("the cancelled plan stops", || {
        srv.service.computations() == 0
    })
    .await;
    srv.stop().await;
}

#[tokio::test]
async fn over_cost_requests_are_refused_before_any_work() {
    let srv = server(
        Limits {
            max_hull_points: 100,
            max_mesh_triangles: 10,
            max_batch_length: 5,
            ..Limits::default()
        },
        Timeouts::default(),
    )
    .await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    // 1000 waypoints × 65 536 samples: the default limits refuse it (it ran 88 s before).
    let e = RedundancyClient::new(ch.clone())
        .plan_path(heavy_path(p0, 1000, 65536))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("path samples"), "{}", e.message());
    assert_eq!(srv.service.computations(), 0);
    let e = RedundancyClient::new(ch.clone())
        .resolve_batch(pb::ResolveBatchRequest {
            robot: "paper".into(),
            commands: vec![pb::PathPoint::default(); 6],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("batch length"), "{}", e.message());
    let hull = |n: usize| pb::Obstacle {
        name: "hull".into(),
        world_from_shape: Some(identity()),
        shape: Some(pb::obstacle::Shape::ConvexHull(pb::obstacle::ConvexHull {
            points: sphere_points(n),
            xyz: Vec::new(),
        })),
    };
    let mut worlds = WorldsClient::new(ch.clone());
    let e = worlds
        .put_world(pb::PutWorldRequest {
            world: "w".into(),
            obstacles: vec![hull(101)],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("convex hull"), "{}", e.message());
    worlds
        .put_world(pb::PutWorldRequest {
            world: "w".into(),
            obstacles: vec![hull(100)],
            ..Default::default()
        })
        .await
        .unwrap();
    // A replacement by name is held to the same limits as an added obstacle.
    let e = worlds
        .update_world(pb::UpdateWorldRequest {
            world: "w".into(),
            replace_obstacles: vec![hull(101)],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("convex hull"), "{}", e.message());
    worlds
        .update_world(pb::UpdateWorldRequest {
            world: "w".into(),
            replace_obstacles: vec![hull(90)],
            ..Default::default()
        })
        .await
        .unwrap();
    srv.stop().await;
}

fn identity() -> pb::Pose {
    pb::Pose {
        translation: Some(pb::Vec3 {
            x: 1.5,
            y: 0.0,
            z: 0.0,
        }),
        rotation: Some(pb::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

/// `n` points on a sphere of radius 0.1 m (a golden-angle spiral): every one is a hull vertex.
fn sphere_points(n: usize) -> Vec<pb::Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            pb::Vec3 {
                x: 0.1 * r * a.cos(),
                y: 0.1 * r * a.sin(),
                z: 0.1 * z,
            }
        })
        .collect()
}

#[tokio::test]
async fn the_world_memory_budget_is_enforced_across_worlds_and_freed_by_delete() {
    // Room for one 2000-point hull but not two (each is estimated at ~320 kB).
    let srv = server(
        Limits {
            max_world_bytes: 500_000,
            ..Limits::default()
        },
        Timeouts::default(),
    )
    .await;
    let ch = srv.channel().await;
    let mut worlds = WorldsClient::new(ch.clone());
    let put = |name: &str| pb::PutWorldRequest {
        world: name.into(),
        obstacles: vec![pb::Obstacle {
            name: "hull".into(),
            world_from_shape: Some(identity()),
            shape: Some(pb::obstacle::Shape::ConvexHull(pb::obstacle::ConvexHull {
                points: sphere_points(2000),
                xyz: Vec::new(),
            })),
        }],
        ..Default::default()
    };
    worlds.put_world(put("a")).await.unwrap();
    // Replacing a world's content does not count its old content.
    worlds.put_world(put("a")).await.unwrap();
    let e = worlds.put_world(put("b")).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(
        e.message().contains("world geometry bytes"),
        "{}",
        e.message()
    );
    worlds
        .delete_world(pb::DeleteWorldRequest { world: "a".into() })
        .await
        .unwrap();
    worlds.put_world(put("b")).await.unwrap();
    srv.stop().await;
}

#[tokio::test]
async fn a_full_compute_queue_is_resource_exhausted_with_a_retry_hint() {
    let srv = server(
        Limits {
            compute_threads: 1,
            compute_queue: 0,
            ..unlimited_paths()
        },
        Timeouts::default(),
    )
    .await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let call = tokio::spawn({
        let ch = ch.clone();
        async move {
            RedundancyClient::new(ch)
                .plan_path(heavy_path(p0, 200, 65536))
                .await
        }
    });
    eventually("the plan runs", || srv.service.computations() == 1).await;
    let e = RedundancyClient::new(ch.clone())
        .plan_path(heavy_path(p0, 10, 0))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    assert!(e.message().contains("retry"), "{}", e.message());
    let hint: u64 = e
        .metadata()
        .get("grpc-retry-pushback-ms")
        .expect("a retry hint")
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(hint >= 50, "{hint}");
    // Streams are not computations: a session still starts and is answered.
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    s.send(pose_cmd(1, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 1);
    call.abort();
    eventually("the cancelled plan stops", || {
        srv.service.computations() == 0
    })
    .await;
    srv.stop().await;
}

#[tokio::test]
async fn drain_ends_sessions_and_calls_left_with_unavailable() {
    let srv = server(
        unlimited_paths(),
        Timeouts {
            drain: Duration::from_millis(300),
            ..Timeouts::default()
        },
    )
    .await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    s.send(pose_cmd(1, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 1);
    let call = tokio::spawn({
        let ch = ch.clone();
        async move {
            RedundancyClient::new(ch)
                .plan_path(heavy_path(p0, 200, 65536))
                .await
        }
    });
    eventually("the plan runs", || srv.service.computations() == 1).await;
    let service = srv.service.clone();
    let stopping = tokio::spawn(srv.stop());
    // During the drain the session is still served.
    s.send(pose_cmd(2, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 2);
    let end = tokio::time::timeout(Duration::from_secs(10), s.rx.message())
        .await
        .expect("the stream ends after the drain")
        .unwrap_err();
    assert_eq!(end.code(), Code::Unavailable, "{}", end.message());
    assert!(end.message().contains("shutting down"), "{}", end.message());
    let e = call.await.unwrap().unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "{}", e.message());
    assert!(e.message().contains("drain"), "{}", e.message());
    stopping.await.unwrap();
    assert_eq!((service.sessions(), service.computations()), (0, 0));
}

/// The binary drains on SIGINT (Ctrl-C) as on SIGTERM: a session in flight is still answered
/// during `[timeouts] drain`, then ends with UNAVAILABLE and a reason; new connections are
/// refused, and the process exits 0.
#[cfg(unix)]
#[tokio::test]
async fn sigint_answers_what_is_in_flight_then_ends_it_with_unavailable() {
    let dir = std::env::temp_dir().join(format!("elbowroom-sigint-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("serve.toml");
    std::fs::write(&cfg, "[timeouts]\ndrain = 1.5\n").unwrap();
    let (mut child, addr) = crate::util::server::spawn_serve(&cfg);
    let ch = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let p0 = flange(&ch, "paper", &Q).await;
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    s.send(pose_cmd(1, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 1);
    let sent = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    tokio::time::sleep(Duration::from_millis(200)).await;
    s.send(pose_cmd(2, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 2, "answered during the drain");
    let refused = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect_timeout(Duration::from_secs(2))
        .connect()
        .await;
    assert!(
        refused.is_err(),
        "a new connection was accepted while draining"
    );
    let end = tokio::time::timeout(Duration::from_secs(10), s.rx.message())
        .await
        .expect("the stream ends after the drain")
        .unwrap_err();
    assert_eq!(end.code(), Code::Unavailable, "{}", end.message());
    assert!(end.message().contains("shutting down"), "{}", end.message());
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("server did not exit within 10 s of the drain");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(status.success(), "{status:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn a_silent_session_ends_after_its_timeout_and_frees_its_slot() {
    let srv = server(
        Limits {
            max_sessions: 1,
            ..Limits::default()
        },
        Timeouts {
            start_message: Duration::from_millis(200),
            ..Timeouts::default()
        },
    )
    .await;
    let ch = srv.channel().await;
    let p0 = flange(&ch, "paper", &Q).await;
    let with_timeout = |t: f64| pb::SessionStart {
        session_timeout: Some(t),
        ..start("paper", "", &Q)
    };
    let e = Session::open(&ch, with_timeout(120.0)).await.err().unwrap();
    assert_eq!(e.code(), Code::InvalidArgument, "{}", e.message());
    assert!(e.message().contains("session_timeout"), "{}", e.message());
    let mut s = Session::open(&ch, with_timeout(0.1)).await.unwrap();
    // A client that keeps talking keeps its session, however long it lasts in total.
    for seq in 0..10 {
        s.send(pose_cmd(seq, p0, 0.01)).await;
        assert_eq!(s.solution().await.seq, seq);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Then it goes silent without closing anything (like a frozen process).
    let end = tokio::time::timeout(Duration::from_secs(10), s.rx.message())
        .await
        .expect("the session ends")
        .unwrap_err();
    assert_eq!(end.code(), Code::DeadlineExceeded, "{}", end.message());
    assert!(
        end.message().contains("session_timeout"),
        "{}",
        end.message()
    );
    assert_eq!(srv.service.sessions(), 0);
    // The slot is free for the next session (the old stream's sender is still open).
    let mut again = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    again.send(pose_cmd(7, p0, 0.01)).await;
    assert_eq!(again.solution().await.seq, 7);
    drop((s, again));
    // A stream that never sends `start` is ended after the start deadline.
    let (_tx, rx) = tokio::sync::mpsc::channel::<pb::TeleopRequest>(1);
    let e = TeleopClient::new(ch.clone())
        .teleoperate(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .expect_err("no stream without a start");
    assert_eq!(e.code(), Code::DeadlineExceeded, "{}", e.message());
    assert!(e.message().contains("start"), "{}", e.message());
    srv.stop().await;
}

#[tokio::test]
async fn the_background_scenario_runs_heavy_calls_beside_the_streams() {
    use elbowroom::bench_client::background::BackgroundLoad;
    use elbowroom::bench_client::{BenchSettings, run_bench};
    let srv = server(Limits::default(), Timeouts::default()).await;
    let settings = BenchSettings {
        endpoint: format!("http://{}", srv.addr),
        robot: "paper".into(),
        seed: Q.to_vec(),
        streams: 2,
        connections: 2,
        tls_ca_pem: None,
        tls_domain: None,
        rate: 100.0,
        seconds: 1.0,
        radius: 0.02,
        period: 2.0,
        token: None,
        background: Some(BackgroundLoad {
            plan_paths: 1,
            waypoints: 300,
            hull_points: 200,
            deadline: None,
        }),
        viewers: None,
        cloud: None,
    };
    let r = run_bench(&settings).await.unwrap();
    assert_eq!((r.missing, r.out_of_order), (0, 0), "{}", r.summary());
    assert!(r.errors.is_empty(), "{}", r.summary());
    // Each kind was sent, and none failed (a call may still be running when the streams end).
    for what in ["PlanPath", "PutWorld"] {
        assert!(
            r.background.iter().any(|c| c.what == what),
            "{what}: {}",
            r.summary()
        );
    }
    assert!(
        r.background
            .iter()
            .all(|c| c.status == "OK" || c.status == "still running"),
        "{}",
        r.summary()
    );
    assert!(
        r.summary().contains("background PlanPath"),
        "{}",
        r.summary()
    );
    srv.stop().await;
}

#[tokio::test]
async fn connections_are_capped_and_idle_ones_closed() {
    let srv = server(
        Limits {
            max_connections: 1,
            ..Limits::default()
        },
        Timeouts {
            idle_connection: Duration::from_millis(300),
            ..Timeouts::default()
        },
    )
    .await;
    let first = srv.channel().await;
    let p0 = flange(&first, "paper", &Q).await;
    assert_eq!(srv.service.connections(), 1);
    // A second connection is closed as soon as it is accepted.
    let second = Channel::from_shared(format!("http://{}", srv.addr))
        .unwrap()
        .connect_lazy();
    let e = RobotsClient::new(second)
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap_err();
    // The transport failure as the client's library spells a connection closed under it.
    assert!(
        matches!(e.code(), Code::Unavailable | Code::Cancelled),
        "{:?} {}",
        e.code(),
        e.message()
    );
    // A connection carrying a stream is not idle, however quiet the stream.
    let mut s = Session::open(&first, start("paper", "", &Q)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(900)).await;
    s.send(pose_cmd(1, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 1);
    assert_eq!(srv.service.connections(), 1);
    // Once nothing is in flight, the connection is closed after the idle time.
    drop(s);
    eventually("the idle connection is closed", || {
        srv.service.connections() == 0
    })
    .await;
    srv.stop().await;
}
