//! A served instance for the gRPC tests: a real server on `127.0.0.1:0`, shut down with a
//! oneshot (never fixed ports).

use std::net::SocketAddr;
use std::time::Duration;

use elbowroom::robot::Catalogue;
use elbowroom::service::pb;
use elbowroom::service::pb::kinematics_client::KinematicsClient;
use elbowroom::service::pb::teleop_client::TeleopClient;
use elbowroom::service::{Limits, Service, ServiceConfig};
use tokio::sync::{mpsc, oneshot};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Channel;

/// A server on an ephemeral port; dropping it shuts the server down.
pub(crate) struct TestServer {
    pub(crate) addr: SocketAddr,
    pub(crate) service: Service,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl TestServer {
    /// The built-in catalogue with `limits`.
    pub(crate) async fn start(limits: Limits) -> TestServer {
        TestServer::start_with(
            Catalogue::builtin(),
            ServiceConfig {
                limits,
                ..ServiceConfig::default()
            },
        )
        .await
    }

    /// Any catalogue and configuration.
    pub(crate) async fn start_with(catalogue: Catalogue, config: ServiceConfig) -> TestServer {
        let service = Service::new(catalogue, config);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, rx) = oneshot::channel();
        let s = service.clone();
        let task = tokio::spawn(async move {
            s.serve(listener, async {
                let _ = rx.await;
            })
            .await
            .expect("server runs until stopped");
        });
        TestServer {
            addr,
            service,
            stop: Some(stop),
            task: Some(task),
        }
    }

    pub(crate) async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.addr))
            .unwrap()
            .connect()
            .await
            .unwrap()
    }

    pub(crate) async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), self.task.take().unwrap())
            .await
            .expect("graceful shutdown within 10 s")
            .unwrap();
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

/// An open teleop stream: send requests, read responses.
pub(crate) struct Session {
    pub(crate) tx: mpsc::Sender<pb::TeleopRequest>,
    pub(crate) rx: tonic::Streaming<pb::TeleopResponse>,
}

impl Session {
    pub(crate) async fn open(
        ch: &Channel,
        start: pb::SessionStart,
    ) -> Result<Session, tonic::Status> {
        let (tx, rx) = mpsc::channel(16);
        tx.send(pb::TeleopRequest {
            msg: Some(pb::teleop_request::Msg::Start(start)),
        })
        .await
        .unwrap();
        let rx = TeleopClient::new(ch.clone())
            .teleoperate(ReceiverStream::new(rx))
            .await?
            .into_inner();
        Ok(Session { tx, rx })
    }

    pub(crate) async fn send(&self, msg: pb::teleop_request::Msg) {
        self.tx
            .send(pb::TeleopRequest { msg: Some(msg) })
            .await
            .unwrap();
    }

    pub(crate) async fn next(&mut self) -> pb::teleop_response::Msg {
        tokio::time::timeout(Duration::from_secs(20), self.rx.message())
            .await
            .expect("a reply within 20 s")
            .unwrap()
            .expect("the stream stays open")
            .msg
            .unwrap()
    }

    pub(crate) async fn solution(&mut self) -> pb::TeleopSolution {
        match self.next().await {
            pb::teleop_response::Msg::Solution(s) => s,
            other => panic!("solution expected, got {other:?}"),
        }
    }
}

/// A pose command.
pub(crate) fn pose_cmd(seq: u64, p: pb::Pose, dt: f64) -> pb::teleop_request::Msg {
    pb::teleop_request::Msg::Command(pb::TeleopCommand {
        seq,
        target: Some(pb::teleop_command::Target::BaseFromFlange(p)),
        dt,
        preferred_alpha: None,
        measured: Vec::new(),
    })
}

/// A session start with default options.
pub(crate) fn start(robot: &str, world: &str, seed: &[f64]) -> pb::SessionStart {
    pb::SessionStart {
        robot: robot.into(),
        world: world.into(),
        options: None,
        seed: seed.to_vec(),
        ..Default::default()
    }
}

/// `elbowroom serve --addr 127.0.0.1:0 --ephemeral --config CFG` as a child process, and the
/// address it prints.
pub(crate) fn spawn_serve(cfg: &std::path::Path) -> (std::process::Child, String) {
    spawn_serve_with(cfg, &["--ephemeral"])
}

/// `elbowroom serve --addr 127.0.0.1:0 --config CFG ARGS…`, and the address it prints.
pub(crate) fn spawn_serve_with(
    cfg: &std::path::Path,
    args: &[&str],
) -> (std::process::Child, String) {
    use std::io::BufRead as _;
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_elbowroom"))
        .args(["serve", "--addr", "127.0.0.1:0", "--config"])
        .arg(cfg)
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on ")
        .expect(&line)
        .to_owned();
    (child, addr)
}

/// The flange pose of configuration `q` (robot convention, rad) of `robot`, by the server's FK.
pub(crate) async fn flange(ch: &Channel, robot: &str, q: &[f64]) -> pb::Pose {
    flange_with(ch, robot, q, |r| r).await
}

/// [`flange`], with `wrap` dressing the request (e.g. with a token) before it is sent.
pub(crate) async fn flange_with(
    ch: &Channel,
    robot: &str,
    q: &[f64],
    wrap: impl FnOnce(
        tonic::Request<pb::ForwardKinematicsRequest>,
    ) -> tonic::Request<pb::ForwardKinematicsRequest>,
) -> pb::Pose {
    KinematicsClient::new(ch.clone())
        .forward_kinematics(wrap(tonic::Request::new(pb::ForwardKinematicsRequest {
            robot: robot.into(),
            configurations: vec![pb::Joints { q: q.to_vec() }],
        })))
        .await
        .unwrap()
        .into_inner()
        .results[0]
        .base_from_flange
        .unwrap()
}

/// A bench run lost no reply and got none out of order (the report's summary on failure).
pub(crate) fn assert_every_reply_in_order(report: &elbowroom::bench_client::BenchReport) {
    assert_eq!(
        (report.missing, report.out_of_order),
        (0, 0),
        "{}",
        report.summary()
    );
}
