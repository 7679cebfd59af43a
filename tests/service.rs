//! The gRPC service end to end: a real tonic client against a server on `127.0.0.1:0`, shut
//! down with a oneshot (STYLE.md: never fixed ports).

use std::time::Duration;

use elbowroom::bench_client::BenchSettings;
use elbowroom::robot::Catalogue;
use elbowroom::service::pb;
use elbowroom::service::pb::kinematics_client::KinematicsClient;
use elbowroom::service::pb::redundancy_client::RedundancyClient;
use elbowroom::service::pb::robots_client::RobotsClient;
use elbowroom::service::pb::teleop_client::TeleopClient;
use elbowroom::service::pb::worlds_client::WorldsClient;
use elbowroom::service::{Limits, Service, ServiceConfig};
use tokio::sync::{mpsc, oneshot};

use crate::util::server::{
    Session, TestServer, assert_every_reply_in_order, pose_cmd, spawn_serve, start,
};
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

/// A configuration of the `paper` arm well inside its limits, away from singularities.
const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

fn joints(q: &[f64]) -> pb::Joints {
    pb::Joints { q: q.to_vec() }
}

async fn fk(ch: &Channel, robot: &str, q: &[f64]) -> pb::FkResult {
    KinematicsClient::new(ch.clone())
        .forward_kinematics(pb::ForwardKinematicsRequest {
            robot: robot.into(),
            configurations: vec![joints(q)],
        })
        .await
        .unwrap()
        .into_inner()
        .results
        .remove(0)
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| elbowroom::math::angle_diff(*x, *y).abs())
        .fold(0.0, f64::max)
}

fn shifted(p: &pb::Pose, dx: f64) -> pb::Pose {
    let mut p = *p;
    p.translation.as_mut().unwrap().x += dx;
    p
}

#[tokio::test]
async fn robots_list_and_describe_and_unknown_is_not_found() {
    let srv = TestServer::start(Limits::default()).await;
    let mut c = RobotsClient::new(srv.channel().await);
    let list = c
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap()
        .into_inner();
    let names: Vec<_> = list.robots.iter().map(|r| r.name.as_str()).collect();
    assert!(names.contains(&"paper"), "{names:?}");
    let paper = c
        .describe_robot(pb::DescribeRobotRequest {
            robot: "paper".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(paper.dh.len(), 7);
    assert_eq!(paper.lower_limits.len(), 7);
    assert!((paper.d_se - 0.328).abs() < 1e-12, "d_se = {}", paper.d_se);
    assert!(paper.reference.is_some());
    let e = c
        .describe_robot(pb::DescribeRobotRequest {
            robot: "nope".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert!(e.message().contains("nope"), "{}", e.message());
    srv.stop().await;
}

#[tokio::test]
async fn fk_ik_round_trip_elbow_angle_and_jacobian() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let f = fk(&ch, "paper", &Q).await;
    let mut k = KinematicsClient::new(ch.clone());
    let ik = k
        .inverse_kinematics(pb::InverseKinematicsRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            alpha: f.alpha,
            branch: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(ik.reachable);
    assert_eq!(ik.solutions.len(), 8);
    let same = ik
        .solutions
        .iter()
        .find(|s| s.branch == f.branch)
        .expect("the configuration's own branch");
    // Tolerance: closed-form IK round trip, 1e-9 rad.
    assert!(max_diff(&same.q, &Q) < 1e-9, "{:?} vs {Q:?}", same.q);
    let one = k
        .inverse_kinematics(pb::InverseKinematicsRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            alpha: f.alpha,
            branch: Some(f.branch),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(one.solutions.len(), 1);
    let far = k
        .inverse_kinematics(pb::InverseKinematicsRequest {
            robot: "paper".into(),
            base_from_flange: Some(shifted(f.base_from_flange.as_ref().unwrap(), 5.0)),
            alpha: 0.0,
            branch: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!far.reachable && far.solutions.is_empty() && !far.reason.is_empty());

    let a = k
        .elbow_angle(pb::ElbowAngleRequest {
            robot: "paper".into(),
            q: Q.to_vec(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!((a.alpha - f.alpha).abs() < 1e-12);
    let j = k
        .jacobian(pb::JacobianRequest {
            robot: "paper".into(),
            q: Q.to_vec(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(j.rows.len(), 49);
    assert!(j.condition_number.is_finite() && j.condition_number >= 1.0);
    srv.stop().await;
}

#[tokio::test]
async fn malformed_requests_are_invalid_argument_naming_the_field() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let f = fk(&ch, "paper", &Q).await;
    let mut k = KinematicsClient::new(ch.clone());
    let mut off_unit = f.base_from_flange.unwrap();
    off_unit.rotation.as_mut().unwrap().w += 1e-3;
    let cases: Vec<(pb::InverseKinematicsRequest, &str)> = vec![
        (
            pb::InverseKinematicsRequest {
                robot: "paper".into(),
                base_from_flange: Some(off_unit),
                alpha: 0.0,
                branch: None,
            },
            "base_from_flange.rotation",
        ),
        (
            pb::InverseKinematicsRequest {
                robot: "paper".into(),
                base_from_flange: f.base_from_flange,
                alpha: f64::NAN,
                branch: None,
            },
            "alpha",
        ),
        (
            pb::InverseKinematicsRequest {
                robot: "paper".into(),
                base_from_flange: None,
                alpha: 0.0,
                branch: None,
            },
            "base_from_flange",
        ),
        (
            pb::InverseKinematicsRequest {
                robot: "paper".into(),
                base_from_flange: f.base_from_flange,
                alpha: 0.0,
                branch: Some(8),
            },
            "branch",
        ),
    ];
    for (req, field) in cases {
        let e = k.inverse_kinematics(req).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{field}: {}", e.message());
        assert!(e.message().starts_with(field), "{field}: {}", e.message());
    }
    let e = k
        .jacobian(pb::JacobianRequest {
            robot: "paper".into(),
            q: vec![0.0; 6],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().starts_with("q:") && e.message().contains("7"));
    let e = k
        .forward_kinematics(pb::ForwardKinematicsRequest {
            robot: "paper".into(),
            configurations: vec![
                joints(&Q),
                joints(&[0.0, 0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0]),
            ],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(
        e.message().starts_with("configurations[1].q[2]"),
        "{}",
        e.message()
    );
    srv.stop().await;
}

#[tokio::test]
async fn safe_arcs_resolve_chain_and_batch() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let f = fk(&ch, "paper", &Q).await;
    let mut r = RedundancyClient::new(ch.clone());
    let arcs = r
        .safe_arcs(pb::SafeArcsRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            world: String::new(),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(arcs.outcome, pb::Outcome::Ok as i32);
    assert_eq!(arcs.branches.len(), 8);
    let own = &arcs.branches[f.branch as usize];
    assert!(
        own.safe_arcs.iter().any(|a| {
            let d = (f.alpha - a.start).rem_euclid(2.0 * std::f64::consts::PI);
            d <= a.end - a.start + 1e-9
        }),
        "the configuration's own α {} is inside its joint limits: {:?}",
        f.alpha,
        own.safe_arcs
    );

    let first = r
        .resolve(pb::ResolveRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            dt: 0.01,
            preferred_alpha: None,
            measured: Vec::new(),
            state: None,
            world: String::new(),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    let s1 = first.solution.unwrap();
    assert_eq!(s1.outcome, pb::Outcome::Ok as i32);
    let state = first.state.expect("a safe solution gives a state");
    let next_pose = shifted(f.base_from_flange.as_ref().unwrap(), 0.002);
    let second = r
        .resolve(pb::ResolveRequest {
            robot: "paper".into(),
            base_from_flange: Some(next_pose),
            dt: 0.01,
            preferred_alpha: None,
            measured: Vec::new(),
            state: Some(state.clone()),
            world: String::new(),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    let s2 = second.solution.unwrap();
    assert_eq!(s2.outcome, pb::Outcome::Ok as i32);
    assert_eq!(s2.branch, s1.branch, "continuity keeps the branch");
    // Rate limit: |Δα| ≤ alpha_rate·dt = 2 rad/s · 0.01 s.
    assert!((s2.alpha.unwrap() - s1.alpha.unwrap()).abs() <= 0.02 + 1e-9);

    let batch = r
        .resolve_batch(pb::ResolveBatchRequest {
            robot: "paper".into(),
            commands: vec![
                pb::PathPoint {
                    base_from_flange: f.base_from_flange,
                    dt: 0.01,
                    preferred_alpha: None,
                },
                pb::PathPoint {
                    base_from_flange: Some(next_pose),
                    dt: 0.01,
                    preferred_alpha: None,
                },
            ],
            state: None,
            world: String::new(),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(batch.solutions.len(), 2);
    // Same chain as the two stateless calls.
    assert!(max_diff(&batch.solutions[1].q, &s2.q) < 1e-9);

    let mut bad = state;
    bad.q.pop();
    let e = r
        .resolve(pb::ResolveRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            dt: 0.01,
            preferred_alpha: None,
            measured: Vec::new(),
            state: Some(bad),
            world: String::new(),
            options: None,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().starts_with("state.q"), "{}", e.message());
    let e = r
        .resolve(pb::ResolveRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            dt: 0.0,
            preferred_alpha: None,
            measured: Vec::new(),
            state: None,
            world: "missing".into(),
            options: None,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound, "{}", e.message());
    srv.stop().await;
}

fn line_path(start: &pb::Pose, n: usize, step: f64) -> Vec<pb::PathPoint> {
    (0..n)
        .map(|i| pb::PathPoint {
            base_from_flange: Some(shifted(start, step * i as f64)),
            dt: 0.02,
            preferred_alpha: None,
        })
        .collect()
}

#[tokio::test]
async fn plan_path_reports_each_waypoint_and_enforces_the_length_limit() {
    let srv = TestServer::start(Limits {
        max_path_length: 20,
        ..Limits::default()
    })
    .await;
    let ch = srv.channel().await;
    let f = fk(&ch, "paper", &Q).await;
    let start = f.base_from_flange.unwrap();
    let mut r = RedundancyClient::new(ch);
    let mut waypoints = line_path(&start, 10, 0.002);
    // One unreachable waypoint in the middle: an outcome, not an error.
    waypoints[5].base_from_flange = Some(shifted(&start, 5.0));
    let plan = r
        .plan_path(pb::PlanPathRequest {
            robot: "paper".into(),
            waypoints,
            start: Q.to_vec(),
            world: String::new(),
            options: None,
            samples: 90,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(plan.waypoints.len(), 10);
    assert_eq!(plan.waypoints[5].outcome, pb::Outcome::Unreachable as i32);
    assert!(plan.waypoints[5].q.is_empty());
    assert_eq!(plan.waypoints[0].outcome, pb::Outcome::Ok as i32);
    assert_eq!(plan.waypoints[0].q.len(), 7);
    assert_eq!(plan.branch, Some(f.branch));

    let e = r
        .plan_path(pb::PlanPathRequest {
            robot: "paper".into(),
            waypoints: line_path(&start, 21, 0.001),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    srv.stop().await;
}

fn ball(name: &str, x: f64, y: f64, z: f64, r: f64) -> pb::Obstacle {
    pb::Obstacle {
        name: name.into(),
        world_from_shape: Some(pb::Pose {
            translation: Some(pb::Vec3 { x, y, z }),
            rotation: Some(pb::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        shape: Some(pb::obstacle::Shape::Ball(pb::obstacle::Ball { radius: r })),
    }
}

#[tokio::test]
async fn worlds_create_update_delete_with_versions_and_limits() {
    let srv = TestServer::start(Limits {
        max_obstacles_per_world: 2,
        ..Limits::default()
    })
    .await;
    let ch = srv.channel().await;
    let mut w = WorldsClient::new(ch.clone());
    let v1 = w
        .put_world(pb::PutWorldRequest {
            world: "cell".into(),
            planes: vec![pb::Plane {
                normal: Some(pb::Vec3 {
                    x: 0.0,
                    y: 0.0,
                    z: 1.0,
                }),
                offset: 0.0,
                ..Default::default()
            }],
            obstacles: vec![ball("b0", 2.0, 2.0, 2.0, 0.1)],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((v1.planes, v1.obstacles), (1, 1));
    let v2 = w
        .update_world(pb::UpdateWorldRequest {
            world: "cell".into(),
            add_obstacles: vec![ball("b1", -2.0, 2.0, 2.0, 0.1)],
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(v2.version > v1.version);
    assert_eq!(v2.obstacles, 2);
    let e = w
        .update_world(pb::UpdateWorldRequest {
            world: "cell".into(),
            add_obstacles: vec![ball("b2", -2.0, -2.0, 2.0, 0.1)],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let e = w
        .update_world(pb::UpdateWorldRequest {
            world: "cell".into(),
            add_obstacles: vec![ball("bad", 0.0, 0.0, 0.0, -1.0)],
            clear_obstacles: true,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(
        e.message().starts_with("add_obstacles[0].ball.radius"),
        "{}",
        e.message()
    );
    let got = w
        .get_world(pb::GetWorldRequest {
            world: "cell".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got.version, v2.version, "a refused update changes nothing");

    // Every solution reports the version it saw.
    let f = fk(&ch, "paper", &Q).await;
    let s = RedundancyClient::new(ch.clone())
        .resolve(pb::ResolveRequest {
            robot: "paper".into(),
            base_from_flange: f.base_from_flange,
            dt: 0.01,
            world: "cell".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        s.solution.unwrap().diagnostics.unwrap().world_version,
        v2.version
    );

    w.delete_world(pb::DeleteWorldRequest {
        world: "cell".into(),
    })
    .await
    .unwrap();
    let e = w
        .get_world(pb::GetWorldRequest {
            world: "cell".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e = w
        .delete_world(pb::DeleteWorldRequest {
            world: "cell".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    srv.stop().await;
}

/// The services a reflection answer lists, through `v1` or `v1alpha` (the two packages
/// generate the same messages under different paths, hence the macro).
macro_rules! reflected_services {
    ($v:ident, $ch:expr) => {{
        use tonic_reflection::pb::$v::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::$v::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::$v::server_reflection_response::MessageResponse;
        let mut rc = ServerReflectionClient::new($ch);
        let mut inb = rc
            .server_reflection_info(tokio_stream::once(
                tonic_reflection::pb::$v::ServerReflectionRequest {
                    host: String::new(),
                    message_request: Some(MessageRequest::ListServices(String::new())),
                },
            ))
            .await
            .unwrap()
            .into_inner();
        let resp = inb.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = resp.message_response else {
            panic!("list services answer expected");
        };
        list.service
            .into_iter()
            .map(|s| s.name)
            .collect::<Vec<String>>()
    }};
}

#[tokio::test]
async fn health_and_both_reflection_versions_list_the_services() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let mut h = tonic_health::pb::health_client::HealthClient::new(ch.clone());
    for s in ["elbowroom.v1.Robots", "elbowroom.v1.Teleop", ""] {
        let r = h
            .check(tonic_health::pb::HealthCheckRequest { service: s.into() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status, 1, "{s} is SERVING");
    }
    let v1 = reflected_services!(v1, ch.clone());
    let v1alpha = reflected_services!(v1alpha, ch);
    for names in [&v1, &v1alpha] {
        for want in [
            "elbowroom.v1.Robots",
            "elbowroom.v1.Kinematics",
            "elbowroom.v1.Redundancy",
            "elbowroom.v1.Worlds",
            "elbowroom.v1.Teleop",
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection",
        ] {
            assert!(names.iter().any(|n| n == want), "{want} in {names:?}");
        }
    }
    srv.stop().await;
}

#[tokio::test]
async fn teleop_survives_bad_commands_in_order_with_twists() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let f = fk(&ch, "paper", &Q).await;
    let p0 = f.base_from_flange.unwrap();
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    let mut off_unit = p0;
    off_unit.rotation.as_mut().unwrap().x += 0.01;
    // Pipelined: all sent before any reply is read.
    s.send(pose_cmd(1, p0, 0.01)).await;
    s.send(pose_cmd(2, off_unit, 0.01)).await;
    s.send(pose_cmd(3, shifted(&p0, 0.001), f64::NAN)).await;
    s.send(pb::teleop_request::Msg::Command(pb::TeleopCommand {
        seq: 4,
        target: Some(pb::teleop_command::Target::Twist(pb::Twist {
            linear: Some(pb::Vec3 {
                x: 0.1,
                y: 0.0,
                z: 0.0,
            }),
            // Left out: a missing part of a twist is zero.
            angular: None,
        })),
        dt: 0.01,
        preferred_alpha: None,
        measured: Vec::new(),
    }))
    .await;
    s.send(pb::teleop_request::Msg::Command(pb::TeleopCommand {
        seq: 5,
        target: None,
        dt: 0.01,
        preferred_alpha: None,
        measured: Vec::new(),
    }))
    .await;
    s.send(pose_cmd(6, shifted(&p0, 0.002), 0.01)).await;
    let replies = [
        s.solution().await,
        s.solution().await,
        s.solution().await,
        s.solution().await,
        s.solution().await,
        s.solution().await,
    ];
    let seqs: Vec<_> = replies.iter().map(|r| r.seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4, 5, 6], "one reply per command, in order");
    let outcome = |i: usize| replies[i].solution.as_ref().unwrap().outcome;
    assert_eq!(outcome(0), pb::Outcome::Ok as i32);
    assert_eq!(outcome(1), pb::Outcome::InvalidCommand as i32);
    assert!(
        replies[1]
            .error
            .starts_with("command.base_from_flange.rotation"),
        "{}",
        replies[1].error
    );
    assert_eq!(outcome(2), pb::Outcome::InvalidCommand as i32);
    assert!(
        replies[2].error.starts_with("command.dt"),
        "{}",
        replies[2].error
    );
    assert_eq!(outcome(3), pb::Outcome::Ok as i32);
    // The twist integrated the last accepted target p0 by 0.1 m/s · 0.01 s along base x.
    let x0 = p0.translation.as_ref().unwrap().x;
    let x4 = replies[3]
        .base_from_flange
        .as_ref()
        .unwrap()
        .translation
        .as_ref()
        .unwrap()
        .x;
    assert!((x4 - x0 - 0.001).abs() < 1e-12, "{x4} vs {x0}");
    assert_eq!(outcome(4), pb::Outcome::InvalidCommand as i32);
    assert_eq!(outcome(5), pb::Outcome::Ok as i32);
    let b = |i: usize| replies[i].solution.as_ref().unwrap().branch;
    assert_eq!(b(0), b(5), "branch continuity across bad commands");
    drop(s);
    srv.stop().await;
}

#[tokio::test]
async fn teleop_world_update_mid_stream_is_seen_by_the_next_command() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let mut w = WorldsClient::new(ch.clone());
    let v = w
        .put_world(pb::PutWorldRequest {
            world: "shared".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .version;
    let p0 = fk(&ch, "paper", &Q).await.base_from_flange.unwrap();
    let mut s = Session::open(&ch, start("paper", "shared", &Q))
        .await
        .unwrap();
    s.send(pose_cmd(1, p0, 0.01)).await;
    let a = s.solution().await;
    assert_eq!(a.solution.unwrap().diagnostics.unwrap().world_version, v);
    s.send(pb::teleop_request::Msg::WorldUpdate(
        pb::UpdateWorldRequest {
            world: "shared".into(),
            add_obstacles: vec![ball("far", 3.0, 3.0, 3.0, 0.1)],
            ..Default::default()
        },
    ))
    .await;
    let pb::teleop_response::Msg::WorldApplied(ack) = s.next().await else {
        panic!("world_applied expected");
    };
    assert!(ack.error.is_empty() && ack.version > v, "{ack:?}");
    s.send(pose_cmd(2, p0, 0.01)).await;
    let b = s.solution().await;
    let d = b.solution.unwrap().diagnostics.unwrap();
    assert_eq!(d.world_version, ack.version);
    assert!(d.min_clearance.is_some(), "the new obstacle is measured");
    // The update went to the shared world, visible to unary calls too.
    let got = w
        .get_world(pb::GetWorldRequest {
            world: "shared".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((got.version, got.obstacles), (ack.version, 1));
    // A refused update is reported on the stream, which goes on.
    s.send(pb::teleop_request::Msg::WorldUpdate(
        pb::UpdateWorldRequest {
            add_obstacles: vec![ball("bad", 0.0, 0.0, 0.0, f64::NAN)],
            ..Default::default()
        },
    ))
    .await;
    let pb::teleop_response::Msg::WorldApplied(nack) = s.next().await else {
        panic!("world_applied expected");
    };
    assert!(
        nack.error.starts_with("world_update.add_obstacles[0]"),
        "{nack:?}"
    );
    s.send(pose_cmd(3, p0, 0.01)).await;
    assert_eq!(s.solution().await.seq, 3);
    srv.stop().await;
}

#[tokio::test]
async fn teleop_sessions_are_limited_and_freed_on_disconnect() {
    let srv = TestServer::start(Limits {
        max_sessions: 1,
        ..Limits::default()
    })
    .await;
    let ch = srv.channel().await;
    let p0 = fk(&ch, "paper", &Q).await.base_from_flange.unwrap();
    let mut s = Session::open(&ch, start("paper", "", &[])).await.unwrap();
    s.send(pose_cmd(1, p0, 0.01)).await;
    s.solution().await;
    assert_eq!(srv.service.sessions(), 1);
    let e = Session::open(&ch, start("paper", "", &[]))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    drop(s); // the client goes away
    let t0 = std::time::Instant::now();
    while srv.service.sessions() != 0 {
        assert!(t0.elapsed() < Duration::from_secs(10), "session freed");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let mut again = Session::open(&ch, start("paper", "", &[])).await.unwrap();
    again.send(pose_cmd(7, p0, 0.01)).await;
    assert_eq!(again.solution().await.seq, 7);

    // Start errors end the call with a status.
    drop(again);
    let e = Session::open(&ch, start("nope", "", &[]))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::NotFound);
    let e = Session::open(&ch, start("paper", "no-world", &[]))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::NotFound);
    srv.stop().await;
}

#[tokio::test]
async fn teleop_two_robots_at_once() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let qi = [0.2, 0.5, 0.1, -1.0, 0.2, 0.6, 0.0];
    let pa = fk(&ch, "paper", &Q).await.base_from_flange.unwrap();
    let pi = fk(&ch, "iiwa14", &qi).await.base_from_flange.unwrap();
    let mut a = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    let mut b = Session::open(&ch, start("iiwa14", "", &qi)).await.unwrap();
    assert_eq!(srv.service.sessions(), 2);
    for i in 0..5u64 {
        a.send(pose_cmd(i, shifted(&pa, 0.001 * i as f64), 0.01))
            .await;
        b.send(pose_cmd(100 + i, shifted(&pi, -0.001 * i as f64), 0.01))
            .await;
    }
    for i in 0..5u64 {
        let sa = a.solution().await;
        let sb = b.solution().await;
        assert_eq!((sa.seq, sb.seq), (i, 100 + i));
        assert_eq!(sa.solution.unwrap().outcome, pb::Outcome::Ok as i32);
        assert_eq!(sb.solution.unwrap().outcome, pb::Outcome::Ok as i32);
    }
    srv.stop().await;
}

/// Starts the real binary as `serve --addr 127.0.0.1:0 --config CFG` and reads the bound address
/// from its first stdout line.
#[cfg(unix)]
/// `elbowroom serve --addr 127.0.0.1:0` prints its address, answers, and exits 0 on SIGTERM.
#[cfg(unix)]
#[tokio::test]
async fn serve_subcommand_binds_port_zero_and_stops_on_sigterm() {
    let dir = std::env::temp_dir().join(format!("elbowroom-serve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("serve.toml");
    // A named world loaded at start, its path relative to the config file.
    std::fs::write(
        dir.join("cell.toml"),
        "[[plane]]\nnormal = [0.0, 0.0, 1.0]\noffset = 0.1\n\n\
         [[obstacle]]\nname = \"post\"\nshape = \"ball\"\nradius = 0.05\n\
         pose = { xyz = [1.5, 0.0, 0.5] }\n",
    )
    .unwrap();
    std::fs::write(
        &cfg,
        "[limits]\nmax_sessions = 1\n\n[worlds]\ncell = \"cell.toml\"\n",
    )
    .unwrap();
    let (mut child, addr) = spawn_serve(&cfg);
    let ch = Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let n = RobotsClient::new(ch.clone())
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap()
        .into_inner()
        .robots
        .len();
    assert!(n >= 3);
    let cell = WorldsClient::new(ch.clone())
        .get_world(pb::GetWorldRequest {
            world: "cell".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((cell.planes, cell.obstacles), (1, 1), "{cell:?}");
    // The configured session limit is in force.
    let _s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    let e = Session::open(&ch, start("paper", "", &Q))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let ok = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("server did not stop within 10 s of SIGTERM");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(status.success(), "{status:?}");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(
        err.contains("session start") && err.contains("session end"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn oversized_messages_are_resource_exhausted() {
    let srv = TestServer::start(Limits {
        max_message_bytes: 1024,
        ..Limits::default()
    })
    .await;
    let ch = srv.channel().await;
    let e = KinematicsClient::new(ch.clone())
        .forward_kinematics(pb::ForwardKinematicsRequest {
            robot: "paper".into(),
            configurations: vec![joints(&Q); 50],
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    // Small requests still pass.
    fk(&ch, "paper", &Q).await;
    // An oversized message in the middle of a Teleoperate stream ends it the same way, after
    // the replies to everything before it.
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    let p = fk(&ch, "paper", &Q).await.base_from_flange.unwrap();
    s.send(pose_cmd(1, p, 0.01)).await;
    assert_eq!(s.solution().await.seq, 1);
    let big = pb::UpdateWorldRequest {
        add_obstacles: (0..40)
            .map(|i| ball(&format!("ball {i}"), 3.0, 3.0, 3.0, 0.1))
            .collect(),
        ..Default::default()
    };
    s.send(pb::teleop_request::Msg::WorldUpdate(big)).await;
    let e = tokio::time::timeout(Duration::from_secs(20), s.rx.message())
        .await
        .expect("an answer within 20 s")
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{}", e.message());
    srv.stop().await;
}

/// A short load-generator run on the paper arm against `endpoint`: two streams on two
/// connections at 100 Hz for 0.3 s; tests override what they exercise.
fn bench_settings(endpoint: String) -> BenchSettings {
    BenchSettings {
        endpoint,
        robot: "paper".into(),
        seed: Q.to_vec(),
        streams: 2,
        connections: 2,
        tls_ca_pem: None,
        tls_domain: None,
        rate: 100.0,
        seconds: 0.3,
        radius: 0.02,
        period: 2.0,
        token: None,
        background: None,
        viewers: None,
        cloud: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bench_client_gets_every_reply_in_order() {
    use elbowroom::bench_client::run_bench;
    let srv = TestServer::start(Limits::default()).await;
    let report = run_bench(&bench_settings(format!("http://{}", srv.addr)))
        .await
        .unwrap();
    assert_eq!(report.sent, 60, "{}", report.summary());
    assert_eq!(report.received, 60);
    assert_every_reply_in_order(&report);
    assert_eq!(report.rtts.len(), 60);
    assert!(report.quantile(0.5) > 0.0 && report.quantile(0.999) >= report.quantile(0.5));
    srv.stop().await;
}

/// The sensor scenario: the streams run on a world whose point cloud another connection
/// replaces by name at a fixed rate, its points sent packed or one message each; every reply
/// arrives in order, every update is applied (the world's version and its cloud afterwards
/// are the last update's, returned packed), and the arm moves beside it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bench_client_replaces_a_cloud_under_running_streams() {
    use elbowroom::bench_client::{cloud, run_bench};
    let srv = TestServer::start(Limits::default()).await;
    for encoding in [cloud::CloudEncoding::Packed, cloud::CloudEncoding::Vec3] {
        let load = cloud::CloudLoad {
            points: 5000,
            rate: 20.0,
            encoding,
        };
        let report = run_bench(&BenchSettings {
            robot: "iiwa14".into(),
            seconds: 1.0,
            cloud: Some(load),
            ..bench_settings(format!("http://{}", srv.addr))
        })
        .await
        .unwrap();
        assert_every_reply_in_order(&report);
        assert!(report.errors.is_empty(), "{}", report.summary());
        assert!(
            report.outcomes.get("OUTCOME_OK").copied().unwrap_or(0) > 0,
            "{}",
            report.summary()
        );
        let (_, c) = report.cloud.as_ref().unwrap();
        assert_eq!(c.failed, 0, "{}", report.summary());
        assert!(c.updates >= 5, "{}", report.summary());
        let info = WorldsClient::new(srv.channel().await)
            .get_world(pb::GetWorldRequest {
                world: cloud::WORLD.into(),
                include_geometry: true,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(info.version, c.last_version);
        let obstacles = info.geometry.unwrap().obstacles;
        assert_eq!(obstacles.len(), 1);
        assert_eq!(obstacles[0].name, cloud::OBSTACLE);
        match &obstacles[0].shape {
            Some(pb::obstacle::Shape::PointCloud(pc)) => {
                assert!(pc.points.is_empty(), "GetWorld returns clouds packed");
                assert_eq!(pc.xyz.len(), 3 * load.points);
                assert_eq!(pc.radius, cloud::RADIUS);
            }
            other => panic!("{other:?}"),
        }
    }
    srv.stop().await;
}

/// A target 3 cm away at dt = 1 ms is beyond every joint's speed: the reply over gRPC is
/// TRACKING, says how it moved, and its pose is nearer the target than where the arm was; an
/// exact reply names no tracking path.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tracking_reply_says_how_it_moved() {
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let f = fk(&ch, "iiwa14", &Q).await;
    let mut r = RedundancyClient::new(ch);
    let request = |pose: Option<pb::Pose>, state: Option<pb::SessionState>| pb::ResolveRequest {
        robot: "iiwa14".into(),
        base_from_flange: pose,
        dt: 0.001,
        preferred_alpha: None,
        measured: Vec::new(),
        state,
        world: String::new(),
        options: None,
    };
    let first = r
        .resolve(request(f.base_from_flange, None))
        .await
        .unwrap()
        .into_inner();
    let s1 = first.solution.unwrap();
    assert_eq!(s1.outcome, pb::Outcome::Ok as i32);
    let d1 = s1.diagnostics.unwrap();
    assert_eq!((d1.tracking_path.as_str(), d1.tracking_probes), ("", 0));
    let start = s1.reached.unwrap();
    let target = shifted(&start, 0.03);
    let second = r
        .resolve(request(Some(target), first.state))
        .await
        .unwrap()
        .into_inner();
    let s2 = second.solution.unwrap();
    assert_eq!(s2.outcome, pb::Outcome::Tracking as i32, "{s2:?}");
    let d2 = s2.diagnostics.as_ref().unwrap();
    let path = d2.tracking_path.as_str();
    assert!(
        ["geodesic", "elbow_only", "joint_line"].contains(&path),
        "{path:?}"
    );
    // A tracking step searched the geodesic, and says how many fractions it tried.
    assert!(d2.tracking_probes >= 1, "{d2:?}");
    let gap = |p: &pb::Pose| {
        let (a, b) = (p.translation.unwrap(), target.translation.unwrap());
        ((a.x - b.x).powi(2) + (a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt()
    };
    assert!(gap(&s2.reached.unwrap()) <= gap(&start) + 1e-12);
    assert!((s2.position_error - gap(&s2.reached.unwrap())).abs() < 1e-9);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unary_bench_chains_resolve_calls() {
    use elbowroom::bench_client::run_unary_bench;
    let srv = TestServer::start(Limits::default()).await;
    let report = run_unary_bench(&BenchSettings {
        connections: 1,
        seconds: 0.2,
        ..bench_settings(format!("http://{}", srv.addr))
    })
    .await
    .unwrap();
    assert!(report.errors.is_empty(), "{}", report.summary());
    assert!(
        report.sent >= 2 && report.received == report.sent,
        "{}",
        report.summary()
    );
    assert_eq!(report.outcomes.get("OUTCOME_OK"), Some(&report.received));
    assert_eq!(report.rtts.len() as u64, report.received);
    srv.stop().await;
}

/// 32 streams on one connection, each sending 300 commands at 1 kHz ahead of a debug-build
/// server that cannot keep up, before reading any reply: every command is answered, in order,
/// and the connection survives. A smoke test of pipelining on one connection: it does not
/// reproduce the h2 GOAWAY ("too_many_data_frames") that `CONNECTION_WINDOW` in
/// `src/service/mod.rs` prevents (it passes with h2's default window too); that one needs a
/// release client at 32 streams × 1 kHz (`bench-client --connections 1`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pipelined_streams_on_one_connection_are_all_answered_in_order() {
    const STREAMS: usize = 32;
    const COMMANDS: u64 = 300;
    let srv = TestServer::start(Limits::default()).await;
    let ch = srv.channel().await;
    let p0 = fk(&ch, "paper", &Q).await.base_from_flange.unwrap();
    let mut senders = Vec::new();
    let mut receivers = Vec::new();
    for _ in 0..STREAMS {
        let (tx, rx) = mpsc::channel(COMMANDS as usize + 1);
        tx.send(pb::TeleopRequest {
            msg: Some(pb::teleop_request::Msg::Start(start("paper", "", &Q))),
        })
        .await
        .unwrap();
        let replies = TeleopClient::new(ch.clone())
            .teleoperate(ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        senders.push(tx);
        receivers.push(replies);
    }
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    for k in 0..COMMANDS {
        tick.tick().await;
        for tx in &senders {
            tx.send(pb::TeleopRequest {
                msg: Some(pose_cmd(k, p0, 0.001)),
            })
            .await
            .unwrap();
        }
    }
    for (i, replies) in receivers.iter_mut().enumerate() {
        for k in 0..COMMANDS {
            let r = tokio::time::timeout(Duration::from_secs(60), replies.message())
                .await
                .expect("a reply within 60 s")
                .unwrap_or_else(|e| panic!("stream {i}, reply {k}: {e}"))
                .expect("the stream stays open");
            match r.msg {
                Some(pb::teleop_response::Msg::Solution(s)) => assert_eq!(s.seq, k),
                other => panic!("stream {i}: {other:?}"),
            }
        }
    }
    drop(senders);
    srv.stop().await;
}

/// A self-signed certificate for `localhost`, written as PEM files under a fresh temporary
/// directory (generated per run: no key is ever committed). Returns (dir, cert PEM, cert, key).
fn self_signed_localhost(
    tag: &str,
) -> (
    std::path::PathBuf,
    String,
    std::path::PathBuf,
    std::path::PathBuf,
) {
    let ck = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let dir = std::env::temp_dir().join(format!("elbowroom-tls-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (cert, key) = (dir.join("server.pem"), dir.join("server.key"));
    let pem = ck.cert.pem();
    std::fs::write(&cert, &pem).unwrap();
    std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
    (dir, pem, cert, key)
}

#[tokio::test]
async fn tls_server_answers_a_tls_client_and_refuses_plaintext() {
    use elbowroom::service::TlsIdentity;
    use tonic::transport::{Certificate, ClientTlsConfig};
    let (dir, pem, cert, key) = self_signed_localhost("serve");
    let tls = TlsIdentity::from_pem_files(&cert, &key).unwrap();
    let service = Service::new(Catalogue::builtin(), ServiceConfig::default());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, rx) = oneshot::channel::<()>();
    let task = tokio::spawn(service.serve_with_tls(listener, Some(tls), async {
        let _ = rx.await;
    }));

    let ch = Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(&pem))
                .domain_name("localhost"),
        )
        .unwrap()
        .connect()
        .await
        .unwrap();
    let n = RobotsClient::new(ch)
        .list_robots(pb::ListRobotsRequest {})
        .await
        .unwrap()
        .into_inner()
        .robots
        .len();
    assert!(n >= 3, "{n}");

    // Plaintext HTTP/2 to the TLS port: the handshake fails, so either connecting or the call does.
    let plain = tokio::time::timeout(Duration::from_secs(10), async {
        let ch = Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .map_err(|e| e.to_string())?;
        RobotsClient::new(ch)
            .list_robots(pb::ListRobotsRequest {})
            .await
            .map_err(|e| e.to_string())
    })
    .await
    .expect("the plaintext attempt ends within 10 s");
    assert!(
        plain.is_err(),
        "a plaintext client got an answer from the TLS port"
    );

    // A client that does not trust the certificate fails too.
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let untrusted = Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(other.cert.pem()))
                .domain_name("localhost"),
        )
        .unwrap()
        .connect()
        .await;
    assert!(untrusted.is_err());

    // The load generator speaks TLS too: two streams on two connections, every reply in order.
    use elbowroom::bench_client::run_bench;
    let report = run_bench(&BenchSettings {
        tls_ca_pem: Some(pem.clone()),
        tls_domain: Some("localhost".into()),
        seconds: 0.1,
        ..bench_settings(format!("https://{addr}"))
    })
    .await
    .unwrap();
    assert_eq!(
        (report.sent, report.received),
        (20, 20),
        "{}",
        report.summary()
    );
    assert_every_reply_in_order(&report);
    assert!(report.errors.is_empty(), "{}", report.summary());

    let _ = stop.send(());
    task.await.unwrap().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tls_bad_files_are_errors_naming_the_file() {
    use elbowroom::service::TlsIdentity;
    let (dir, _pem, cert, key) = self_signed_localhost("bad");
    let missing = dir.join("missing.key");
    let e = TlsIdentity::from_pem_files(&cert, &missing).unwrap_err();
    assert!(e.contains("TLS key") && e.contains("missing.key"), "{e}");
    let e = TlsIdentity::from_pem_files(&dir.join("missing.pem"), &key).unwrap_err();
    assert!(
        e.contains("TLS certificate") && e.contains("missing.pem"),
        "{e}"
    );
    // Malformed PEM: a key file that holds no key, a certificate file that holds garbage.
    let junk = dir.join("junk.pem");
    std::fs::write(&junk, "not a pem file\n").unwrap();
    let e = TlsIdentity::from_pem_files(&cert, &junk).unwrap_err();
    assert!(e.contains("junk.pem"), "{e}");
    let e = TlsIdentity::from_pem_files(&junk, &key).unwrap_err();
    assert!(e.contains("junk.pem"), "{e}");
    // The certificate given as the key.
    assert!(TlsIdentity::from_pem_files(&cert, &cert).is_err());
    // A well-formed key that does not belong to the certificate.
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let other_key = dir.join("other.key");
    std::fs::write(&other_key, other.signing_key.serialize_pem()).unwrap();
    let e = TlsIdentity::from_pem_files(&cert, &other_key).unwrap_err();
    assert!(e.contains("other.key"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `elbowroom serve` with a bad TLS set-up exits 1 with a message, never a panic.
#[test]
fn serve_subcommand_reports_tls_misconfiguration() {
    let (dir, _pem, cert, _key) = self_signed_localhost("cli");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_elbowroom"))
            .args(["serve", "--addr", "127.0.0.1:0", "--ephemeral"])
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!out.status.success(), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        err
    };
    let err = run(&["--tls-cert".as_ref(), cert.as_os_str()]);
    assert!(err.contains("--tls-key"), "{err}");
    let missing = dir.join("missing.key");
    let err = run(&[
        "--tls-cert".as_ref(),
        cert.as_os_str(),
        "--tls-key".as_ref(),
        missing.as_os_str(),
    ]);
    assert!(err.contains("missing.key"), "{err}");
    let cfg = dir.join("serve.toml");
    std::fs::write(&cfg, "[tls]\nkey = \"server.key\"\n").unwrap();
    let err = run(&["--config".as_ref(), cfg.as_os_str()]);
    assert!(err.contains("[tls] cert"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `elbowroom serve --config` with a `[tls]` table (paths relative to the file) serves TLS,
/// says so in its log, and stops on SIGTERM.
#[cfg(unix)]
#[tokio::test]
async fn serve_subcommand_serves_tls_from_the_config() {
    use tonic::transport::{Certificate, ClientTlsConfig};
    let (dir, pem, _cert, _key) = self_signed_localhost("cli-ok");
    let cfg = dir.join("serve.toml");
    std::fs::write(&cfg, "[tls]\ncert = \"server.pem\"\nkey = \"server.key\"\n").unwrap();
    let (mut child, addr) = spawn_serve(&cfg);
    let ch = Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(
            ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(&pem))
                .domain_name("localhost"),
        )
        .unwrap()
        .connect()
        .await
        .unwrap();
    let listed = RobotsClient::new(ch)
        .list_robots(pb::ListRobotsRequest {})
        .await;
    let ok = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    assert!(listed.unwrap().into_inner().robots.len() >= 3);
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("server did not stop within 10 s of SIGTERM");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(status.success(), "{status:?}");
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert!(err.contains("serving over TLS"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
