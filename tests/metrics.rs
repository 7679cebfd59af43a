//! The Prometheus endpoint of a served instance, scraped over plain HTTP as Prometheus does, its
//! counts compared with what the test itself sent.

use std::collections::BTreeMap;

use elbowroom::service::Limits;
use elbowroom::service::pb;
use elbowroom::service::pb::kinematics_client::KinematicsClient;
use elbowroom::service::pb::robots_client::RobotsClient;
use elbowroom::service::pb::worlds_client::WorldsClient;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};

use crate::util::server::{Session, TestServer, pose_cmd, start};

/// `GET /metrics` over HTTP/1.0 and the body.
async fn scrape(addr: std::net::SocketAddr) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /metrics HTTP/1.0\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).await.unwrap();
    let (head, body) = text.split_once("\r\n\r\n").expect("an HTTP answer");
    assert!(
        head.starts_with("HTTP/1.0 200") || head.starts_with("HTTP/1.1 200"),
        "{head}"
    );
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: text/plain"),
        "{head}"
    );
    body.to_owned()
}

/// Every sample of the exposition: (name, labels) → value, parsed here.
fn samples(text: &str) -> BTreeMap<(String, BTreeMap<String, String>), f64> {
    let mut out = BTreeMap::new();
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let (series, value) = line.rsplit_once(' ').unwrap();
        let (name, labels) = match series.split_once('{') {
            Some((n, rest)) => {
                let rest = rest.strip_suffix('}').unwrap();
                let labels = rest
                    .split("\",")
                    .filter(|p| !p.is_empty())
                    .map(|p| {
                        let (k, v) = p.split_once("=\"").unwrap();
                        (k.to_owned(), v.trim_end_matches('"').to_owned())
                    })
                    .collect();
                (n.to_owned(), labels)
            }
            None => (series.to_owned(), BTreeMap::new()),
        };
        out.insert((name, labels), value.parse().unwrap());
    }
    out
}

fn get(
    s: &BTreeMap<(String, BTreeMap<String, String>), f64>,
    name: &str,
    labels: &[(&str, &str)],
) -> f64 {
    let want: BTreeMap<String, String> = labels
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect();
    *s.get(&(name.to_owned(), want.clone()))
        .unwrap_or_else(|| panic!("{name}{want:?} not in the exposition"))
}

const Q: [f64; 7] = [0.3, 0.6, -0.2, 1.1, 0.4, 0.7, -0.3];

#[tokio::test]
async fn the_metrics_count_what_was_sent() {
    let srv = TestServer::start(Limits::default()).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let maddr = listener.local_addr().unwrap();
    let svc = srv.service.clone();
    tokio::spawn(async move { svc.serve_metrics(listener, std::future::pending()).await });
    let ch = srv.channel().await;
    let f = KinematicsClient::new(ch.clone())
        .forward_kinematics(pb::ForwardKinematicsRequest {
            robot: "paper".into(),
            configurations: vec![pb::Joints { q: Q.to_vec() }],
        })
        .await
        .unwrap()
        .into_inner();
    let pose = f.results[0].base_from_flange.unwrap();
    let missing = RobotsClient::new(ch.clone())
        .describe_robot(pb::DescribeRobotRequest {
            robot: "nope".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(missing.code(), tonic::Code::NotFound);
    let v = WorldsClient::new(ch.clone())
        .put_world(pb::PutWorldRequest {
            world: "cell".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
        .version;
    let mut s = Session::open(&ch, start("paper", "", &Q)).await.unwrap();
    const N: u64 = 25;
    for i in 1..=N {
        s.send(pose_cmd(i, pose, 0.01)).await;
        s.solution().await;
    }
    s.send(pose_cmd(N + 1, pose, f64::NAN)).await;
    let bad = s.solution().await;
    assert_eq!(
        bad.solution.unwrap().outcome,
        pb::Outcome::InvalidCommand as i32
    );

    let m = samples(&scrape(maddr).await);
    let robot = [("robot", "paper")];
    let resolved: f64 = m
        .iter()
        .filter(|((n, l), _)| {
            n == "elbowroom_outcomes_total"
                && l.get("robot").map(String::as_str) == Some("paper")
                && l.get("outcome").map(String::as_str) != Some("OUTCOME_INVALID_COMMAND")
        })
        .map(|(_, v)| v)
        .sum();
    assert_eq!(resolved, N as f64, "one outcome per resolved command");
    assert_eq!(
        get(
            &m,
            "elbowroom_outcomes_total",
            &[("robot", "paper"), ("outcome", "OUTCOME_INVALID_COMMAND")]
        ),
        1.0
    );
    assert_eq!(get(&m, "elbowroom_step_seconds_count", &robot), N as f64);
    assert!(get(&m, "elbowroom_step_seconds_sum", &robot) > 0.0);
    let fk = "/elbowroom.v1.Kinematics/ForwardKinematics";
    assert_eq!(
        get(
            &m,
            "elbowroom_rpc_seconds_count",
            &[("method", fk), ("code", "0")]
        ),
        1.0
    );
    let describe = "/elbowroom.v1.Robots/DescribeRobot";
    assert_eq!(
        get(
            &m,
            "elbowroom_rpc_seconds_count",
            &[("method", describe), ("code", "5")]
        ),
        1.0
    );
    assert_eq!(get(&m, "elbowroom_sessions", &[]), 1.0);
    assert!(get(&m, "elbowroom_connections", &[]) >= 1.0);
    assert_eq!(
        get(&m, "elbowroom_world_version", &[("world", "cell")]),
        v as f64
    );
    assert_eq!(get(&m, "elbowroom_compute_queue", &[]), 0.0);
    // A closed stream is one timed Teleoperate call, and the session gauge goes back to 0.
    drop(s);
    let teleop = "/elbowroom.v1.Teleop/Teleoperate";
    let mut closed = None;
    for _ in 0..100 {
        let m = samples(&scrape(maddr).await);
        let n: f64 = m
            .iter()
            .filter(|((n, l), _)| {
                n == "elbowroom_rpc_seconds_count"
                    && l.get("method").map(String::as_str) == Some(teleop)
            })
            .map(|(_, v)| v)
            .sum();
        if n == 1.0 && get(&m, "elbowroom_sessions", &[]) == 0.0 {
            closed = Some(m);
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert!(closed.is_some(), "the stream's end is recorded");
    srv.stop().await;
}
