//! How long a world change committed by one server takes to reach another server's watcher
//! through the shared store (Redis on loopback): `cargo bench --bench propagation`.
//!
//! Starts its own `redis-server` on a free port, as the tests do (skips, saying so, without one), then commits
//! 2000 changes from one `RedisStore` at about 500 Hz while a second one watches, and prints the
//! delay from each commit (sent, and acknowledged) to its arrival at the watcher (p50, p99,
//! max); a change that never arrives fails the bench. The
//! registry's own work on arrival (rebuilding the world, one atomic swap) comes on top and is
//! measured by the `resolver` benches' world updates; sessions read the swapped world on their
//! next command.

use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use elbowroom::service::pb;
use elbowroom::service::shared::RedisStore;
use elbowroom::service::store::{Change, Heard, StoredWorld, WorldStore};

#[path = "../tests/util/redis.rs"]
#[allow(dead_code)]
mod redis_server;

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    // The tests' private redis-server: its own port and directory, killed when dropped (also
    // when an assertion below fails).
    let Some(redis) = redis_server::RedisServer::start("propagation") else {
        return;
    };
    let url = redis.url();
    let writer = RedisStore::open(&url).unwrap();
    let reader = RedisStore::open(&url).unwrap();
    // In the order heard: a version the watcher finds already superseded is not told of (the
    // newer one is, from its own entry), so a change is "heard" when it or a later version is.
    let arrived: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::default();
    let (tx, rx) = mpsc::channel();
    let seen = arrived.clone();
    reader
        .watch(Box::new(move |h| {
            let now = Instant::now();
            match h {
                Heard::Put { world, .. } => {
                    seen.lock().unwrap().push((world.version, now));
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
        let sent = Instant::now();
        let v = writer.commit("cell", None, Change::Put(&world)).unwrap();
        acked.push((v, sent, Instant::now()));
        std::thread::sleep(Duration::from_millis(2));
    }
    // Every change is waited for (up to 5 s after the last commit): one heard late is slow, not
    // lost, and shows in the maximum.
    let t_end = Instant::now();
    while t_end.elapsed() < Duration::from_secs(5)
        && acked
            .iter()
            .last()
            .is_some_and(|(v, ..)| !arrived.lock().unwrap().iter().any(|a| a.0 >= *v))
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    let arrived = arrived.lock().unwrap();
    assert!(
        arrived.windows(2).all(|w| w[0].0 < w[1].0),
        "the watcher heard versions out of order"
    );
    // When the watcher first held version `v` or a later one.
    let heard = |v: u64| {
        let i = arrived.partition_point(|a| a.0 < v);
        arrived.get(i).map(|a| a.1)
    };
    // The watcher often hears a change before the writer has read its acknowledgement, so the
    // delay is given from both ends of the commit: from when it was sent (an upper bound that
    // includes the commit's own round trip) and from its acknowledgement (0 when heard first).
    let delays = |from_ack: bool| {
        let mut d: Vec<f64> = acked
            .iter()
            .map(|(v, sent, ack)| {
                let t = if from_ack { ack } else { sent };
                heard(*v).map_or(f64::INFINITY, |a| {
                    a.saturating_duration_since(*t).as_secs_f64()
                })
            })
            .collect();
        d.sort_by(f64::total_cmp);
        d
    };
    let pct = |d: &[f64], p: f64| d[((d.len() - 1) as f64 * p).round() as usize] * 1e3;
    let (sent, ack) = (delays(false), delays(true));
    let missing = sent.iter().filter(|d| d.is_infinite()).count();
    let superseded = acked
        .iter()
        .filter(|(v, ..)| !arrived.iter().any(|a| a.0 == *v))
        .count();
    let heard_first = acked
        .iter()
        .filter(|(v, _, ack)| heard(*v).is_some_and(|a| a <= *ack))
        .count();
    println!(
        "propagation (a commit on one store → heard by another's watcher, {n} changes, loopback): \
         from the commit sent p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms; from its acknowledgement \
         p99 {:.3} ms, max {:.3} ms ({heard_first} heard before it); {superseded} reached it already superseded by a later \
         version; {missing} not heard",
        pct(&sent, 0.5),
        pct(&sent, 0.99),
        pct(&sent, 1.0),
        pct(&ack, 0.99),
        pct(&ack, 1.0)
    );
    drop(redis);
    let lost: Vec<u64> = acked
        .iter()
        .filter(|(v, ..)| heard(*v).is_none())
        .map(|(v, ..)| *v)
        .collect();
    assert!(
        lost.is_empty(),
        "committed changes never reached the other store's watcher: versions {lost:?} of {:?}..={:?}",
        acked.first().map(|a| a.0),
        acked.last().map(|a| a.0)
    );
}
