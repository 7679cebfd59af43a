//! The durable world store, through the served binary: worlds survive a restart exactly (the
//! geometry `GetWorld` returns, robots and version), versions only grow for the life of the
//! store, world files seed only what the store lacks, and `kill -9` during a stream of
//! acknowledged changes loses none of them and never leaves half a world.

use std::path::PathBuf;
use std::time::Duration;

use elbowroom::service::pb;
use elbowroom::service::pb::worlds_client::WorldsClient;
use tonic::Code;
use tonic::transport::Channel;

use crate::doors::every_kind;
use crate::util::Rng;
use crate::util::server::spawn_serve_with;

struct Dir(PathBuf);

impl Dir {
    fn new(tag: &str) -> Dir {
        let d = std::env::temp_dir().join(format!("elbowroom-store-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Dir(d)
    }
}

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A served binary on the store in `dir/data`, its config `dir/serve.toml`.
struct Served {
    child: std::process::Child,
    ch: Channel,
    /// The server's log, for the message of a failed stop.
    log: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
}

impl Served {
    async fn start(dir: &Dir) -> Served {
        let cfg = dir.0.join("serve.toml");
        if !cfg.exists() {
            std::fs::write(&cfg, "").unwrap();
        }
        let data = dir.0.join("data");
        let (mut child, addr) = spawn_serve_with(&cfg, &["--data-dir", data.to_str().unwrap()]);
        // Every change logs an audit line: drain them, or a full pipe stalls the server.
        let mut err = child.stderr.take().unwrap();
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = log.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = std::io::Read::read(&mut err, &mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock().unwrap().extend_from_slice(&buf[..n]);
            }
        });
        let ch = Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .unwrap();
        Served { child, ch, log }
    }

    fn worlds(&self) -> WorldsClient<Channel> {
        WorldsClient::new(self.ch.clone())
    }

    /// SIGTERM, and wait for the exit (without blocking the runtime that drives the client's
    /// side of the connection the server is draining).
    async fn stop(self) {
        let Served { mut child, ch, log } = self;
        drop(ch);
        let pid = child.id().to_string();
        std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap();
        let t0 = std::time::Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if t0.elapsed() > Duration::from_secs(20) {
                let _ = child.kill();
                panic!("server did not stop within 20 s of SIGTERM");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        // The log thread sees the pipe close once the process is gone.
        std::thread::sleep(Duration::from_millis(50));
        let log = String::from_utf8_lossy(&log.lock().unwrap()).into_owned();
        let tail: String = {
            let mut t: Vec<char> = log.chars().rev().take(3000).collect();
            t.reverse();
            t.into_iter().collect()
        };
        assert!(status.success(), "{status}; the server's log ends:\n{tail}");
    }

    /// SIGKILL: no chance to flush anything.
    fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

async fn info(w: &mut WorldsClient<Channel>, name: &str) -> Result<pb::WorldInfo, tonic::Status> {
    w.get_world(pb::GetWorldRequest {
        world: name.into(),
        include_geometry: true,
    })
    .await
    .map(|r| r.into_inner())
}

fn ball(name: &str, x: f64) -> pb::Obstacle {
    pb::Obstacle {
        name: name.into(),
        world_from_shape: Some(pb::Pose {
            translation: Some(pb::Vec3 { x, y: 2.0, z: 2.0 }),
            rotation: Some(pb::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        shape: Some(pb::obstacle::Shape::Ball(pb::obstacle::Ball {
            radius: 0.05,
        })),
    }
}

#[tokio::test]
async fn worlds_survive_a_restart_exactly_and_versions_only_grow() {
    let dir = Dir::new("restart");
    let raw = every_kind(&mut Rng::new(0x5703E));
    let s = Served::start(&dir).await;
    let mut w = s.worlds();
    let put = w
        .put_world(pb::PutWorldRequest {
            world: "cell".into(),
            planes: raw.pb_planes(),
            obstacles: raw.pb_obstacles(),
            robots: vec!["iiwa14".into(), "paper".into()],
        })
        .await
        .unwrap()
        .into_inner();
    let before = info(&mut w, "cell").await.unwrap();
    assert_eq!(before.version, put.version);
    w.put_world(pb::PutWorldRequest {
        world: "gone".into(),
        ..Default::default()
    })
    .await
    .unwrap();
    let deleted_at = {
        w.delete_world(pb::DeleteWorldRequest {
            world: "gone".into(),
        })
        .await
        .unwrap();
        info(&mut w, "cell").await.unwrap().version
    };
    s.stop().await;

    let s = Served::start(&dir).await;
    let mut w = s.worlds();
    let after = info(&mut w, "cell").await.unwrap();
    assert_eq!(
        after, before,
        "the same geometry, robots and version after a restart"
    );
    assert_eq!(
        info(&mut w, "gone").await.unwrap_err().code(),
        Code::NotFound
    );
    let again = w
        .put_world(pb::PutWorldRequest {
            world: "gone".into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(again.version > deleted_at.max(before.version), "{again:?}");
    s.kill();
}

#[tokio::test]
async fn world_files_seed_only_what_the_store_lacks() {
    let dir = Dir::new("seed");
    std::fs::write(
        dir.0.join("cell.toml"),
        "robots = [\"paper\"]\n[[obstacle]]\nname = \"post\"\nshape = \"ball\"\nradius = 0.05\n\
         pose = { xyz = [1.5, 0.0, 0.5] }\n",
    )
    .unwrap();
    std::fs::write(dir.0.join("serve.toml"), "[worlds]\ncell = \"cell.toml\"\n").unwrap();
    let s = Served::start(&dir).await;
    let mut w = s.worlds();
    let seeded = info(&mut w, "cell").await.unwrap();
    assert_eq!(
        (seeded.obstacles, seeded.robots.clone()),
        (1, vec!["paper".to_owned()])
    );
    let cleared = w
        .update_world(pb::UpdateWorldRequest {
            world: "cell".into(),
            clear_obstacles: true,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    drop(w);
    s.stop().await;
    let s = Served::start(&dir).await;
    let kept = info(&mut s.worlds(), "cell").await.unwrap();
    assert_eq!(
        (kept.version, kept.obstacles),
        (cleared.version, 0),
        "the gRPC change is kept; the file does not overwrite it"
    );
    s.stop().await;
}

#[tokio::test]
async fn kill_9_during_changes_loses_no_acknowledged_change_and_no_world_is_half_written() {
    let dir = Dir::new("kill");
    let mut rng = Rng::new(0xC1A5);
    for round in 0..3 {
        let s = Served::start(&dir).await;
        let mut w = s.worlds();
        // Where the previous round's acknowledged changes left the world.
        let mut acked = match info(&mut w, "log").await {
            Ok(i) => {
                assert_eq!(i.obstacles as usize, i.geometry.unwrap().obstacles.len());
                i.obstacles as usize
            }
            Err(e) => {
                assert_eq!((round, e.code()), (0, Code::NotFound));
                w.put_world(pb::PutWorldRequest {
                    world: "log".into(),
                    ..Default::default()
                })
                .await
                .unwrap();
                0
            }
        };
        let mut acked_version = info(&mut w, "log").await.unwrap().version;
        // Changes as fast as they are acknowledged, each adding two obstacles in one update,
        // until SIGKILL lands at a random moment.
        let deadline = tokio::time::Instant::now()
            + Duration::from_millis((50.0 + 250.0 * rng.range(0.0, 1.0)) as u64);
        while tokio::time::Instant::now() < deadline {
            let n = acked;
            let r = w
                .update_world(pb::UpdateWorldRequest {
                    world: "log".into(),
                    add_obstacles: vec![
                        ball(&format!("b{n}"), n as f64),
                        ball(&format!("b{}", n + 1), n as f64),
                    ],
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner();
            assert!(r.version > acked_version);
            acked += 2;
            acked_version = r.version;
        }
        // One more in flight when the process dies.
        let mut w2 = s.worlds();
        let n = acked;
        let in_flight = tokio::spawn(async move {
            w2.update_world(pb::UpdateWorldRequest {
                world: "log".into(),
                add_obstacles: vec![
                    ball(&format!("b{n}"), 0.0),
                    ball(&format!("b{}", n + 1), 0.0),
                ],
                ..Default::default()
            })
            .await
        });
        tokio::time::sleep(Duration::from_micros(200)).await;
        s.kill();
        let _ = in_flight.await;

        let s = Served::start(&dir).await;
        let got = info(&mut s.worlds(), "log").await.unwrap();
        let g = got.geometry.unwrap();
        assert!(
            g.obstacles.len() == acked || g.obstacles.len() == acked + 2,
            "round {round}: {} obstacles after {acked} acknowledged",
            g.obstacles.len()
        );
        assert!(got.version >= acked_version);
        for (i, o) in g.obstacles.iter().enumerate() {
            assert_eq!(
                o.name,
                format!("b{i}"),
                "round {round}: every obstacle, in order"
            );
        }
        s.stop().await;
    }
}
