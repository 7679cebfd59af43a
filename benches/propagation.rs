//! How long a world change committed by one server takes to reach another server's watcher
//! through the shared store (Redis on loopback): `cargo bench --bench propagation`.
//!
//! Starts its own `redis-server` on a free port (skips, saying so, without one), then commits
//! 2000 changes from one `RedisStore` at about 500 Hz while a second one watches, and prints the
//! delay from each commit's acknowledgement to its arrival at the watcher (p50, p99, max). The
//! registry's own work on arrival (rebuilding the world, one atomic swap) comes on top and is
//! measured by the `resolver` benches' world updates; sessions read the swapped world on their
//! next command.

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use elbowroom::service::pb;
use elbowroom::service::shared::RedisStore;
use elbowroom::service::store::{Change, Heard, StoredWorld, WorldStore};

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let Some(bin) = [
        "/usr/bin/redis-server",
        "/usr/local/bin/redis-server",
        "/usr/sbin/redis-server",
    ]
    .into_iter()
    .find(|p| std::path::Path::new(p).is_file()) else {
        println!("propagation: SKIPPED, no redis-server installed (apt-get install redis-server)");
        return;
    };
    let dir = std::env::temp_dir().join(format!("elbowroom-propagation-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut redis = Command::new(bin)
        .args([
            "--port",
            &port.to_string(),
            "--bind",
            "127.0.0.1",
            "--save",
            "",
        ])
        .args(["--appendonly", "yes", "--appendfsync", "always", "--dir"])
        .arg(&dir)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let url = format!("redis://127.0.0.1:{port}/0");
    let t0 = Instant::now();
    let writer = loop {
        match RedisStore::open(&url) {
            Ok(s) => break s,
            Err(e) if t0.elapsed() < Duration::from_secs(10) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("{e}"),
        }
    };
    let reader = RedisStore::open(&url).unwrap();
    let arrived: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
    let (tx, rx) = mpsc::channel();
    let seen = arrived.clone();
    reader
        .watch(Box::new(move |h| {
            let now = Instant::now();
            match h {
                Heard::Put { world, .. } => {
                    seen.lock().unwrap().insert(world.version, now);
                }
                Heard::Snapshot(_) => {
                    let _ = tx.send(());
                }
                Heard::Deleted { .. } => {}
            }
            true
        }))
        .unwrap();
    rx.recv_timeout(Duration::from_secs(5)).unwrap();
    let world = StoredWorld {
        version: 0,
        robots: vec![],
        geometry: Some(pb::WorldGeometry {
            planes: vec![],
            obstacles: (0..20)
                .map(|i| pb::Obstacle {
                    name: format!("box{i}"),
                    ..Default::default()
                })
                .collect(),
        }),
    };
    let n = 2000;
    let mut acked = Vec::with_capacity(n);
    for _ in 0..n {
        let v = writer.commit("cell", None, Change::Put(&world)).unwrap();
        acked.push((v, Instant::now()));
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(200));
    let arrived = arrived.lock().unwrap();
    let mut delays: Vec<f64> = acked
        .iter()
        .map(|(v, t)| {
            arrived.get(v).map_or(f64::INFINITY, |a| {
                a.saturating_duration_since(*t).as_secs_f64()
            })
        })
        .collect();
    delays.sort_by(f64::total_cmp);
    let pct = |p: f64| delays[((delays.len() - 1) as f64 * p).round() as usize] * 1e3;
    let missing = delays.iter().filter(|d| d.is_infinite()).count();
    println!(
        "propagation (commit acknowledged on one store → heard by another's watcher, {n} changes, loopback): \
         p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms, {missing} not heard",
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    let _ = redis.kill();
    let _ = redis.wait();
    let _ = std::fs::remove_dir_all(&dir);
}
