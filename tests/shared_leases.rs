//! Command leases in the shared store, between two servers' lease stores on one private
//! `redis-server`: one holder at a time, take-over only after the holder has let go, and a
//! holder that cannot renew gives up before anyone else can take the robot.

use std::time::{Duration, Instant};

use elbowroom::access::lease::{AcquireError, Holder, LeaseStore, Revoked};
use elbowroom::access::shared_lease::SharedLeases;

use crate::util::redis::RedisServer;

fn holder(session: u64) -> Holder {
    Holder {
        session,
        principal: format!("op{session}"),
        since: Instant::now(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_servers_never_both_hold_a_robot_and_take_over_waits_for_the_holder() {
    let Some(redis) = RedisServer::start("leases") else {
        return;
    };
    let ttl = Duration::from_millis(800);
    let a = SharedLeases::open(&redis.url(), ttl).unwrap();
    let b = std::sync::Arc::new(SharedLeases::open(&redis.url(), ttl).unwrap());
    let mut first = a.acquire("iiwa14", holder(1), false).unwrap();
    // The other server sees the holder and is refused.
    assert_eq!(b.holder("iiwa14").unwrap().session, 1);
    match b.acquire("iiwa14", holder(2), false) {
        Err(AcquireError::Held(h)) => assert_eq!(h.holder.principal, "op1"),
        other => panic!("expected Held, got {other:?}"),
    }
    // Renewals keep it past its time to live.
    let kept = tokio::time::timeout(ttl * 2, first.revoked()).await;
    assert!(kept.is_err(), "a renewed lease is not lost: {kept:?}");
    assert_eq!(b.holder("iiwa14").unwrap().session, 1);
    // Take-over from the other server: granted only after the holder has let go.
    let taker = b.clone();
    let took = tokio::task::spawn_blocking(move || {
        let lease = taker.acquire("iiwa14", holder(3), true);
        (lease, Instant::now())
    });
    let by = tokio::time::timeout(ttl * 2, first.revoked())
        .await
        .expect("the holder hears of the take-over within its renewal period");
    assert!(
        matches!(&by, Revoked::TakenOver(h) if h.session == 3),
        "{by:?}"
    );
    let let_go = Instant::now();
    drop(first);
    let (second, granted) = took.await.unwrap();
    let mut second = second.unwrap();
    assert!(
        granted >= let_go,
        "the taker was granted the lease before the holder let go"
    );
    assert_eq!(a.holder("iiwa14").unwrap().session, 3);
    // Released on drop: free for anyone.
    assert!(tokio::time::timeout(ttl, second.revoked()).await.is_err());
    drop(second);
    let t0 = Instant::now();
    let third = loop {
        match a.acquire("iiwa14", holder(4), false) {
            Ok(l) => break l,
            Err(e) => {
                assert!(t0.elapsed() < ttl, "released at once, not by expiry: {e}");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    };
    drop(third);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_holder_that_cannot_renew_stops_before_the_lease_can_be_given_away() {
    let Some(redis) = RedisServer::start("lost") else {
        return;
    };
    let ttl = Duration::from_millis(600);
    let a = SharedLeases::open(&redis.url(), ttl).unwrap();
    let mut lease = a.acquire("paper", holder(1), false).unwrap();
    // The store freezes (SIGSTOP): no renewal gets through.
    let pid = redis.pid().to_string();
    let frozen = Instant::now();
    assert!(
        std::process::Command::new("kill")
            .args(["-STOP", &pid])
            .status()
            .unwrap()
            .success()
    );
    let why = tokio::time::timeout(ttl * 2, lease.revoked()).await;
    let gave_up = Instant::now();
    assert!(
        std::process::Command::new("kill")
            .args(["-CONT", &pid])
            .status()
            .unwrap()
            .success()
    );
    let why = why.expect("the holder gives the lease up without its store");
    assert!(matches!(why, Revoked::Lost(_)), "{why:?}");
    assert!(
        gave_up.duration_since(frozen) < ttl,
        "given up before the key could expire in the store"
    );
    drop(lease);
    // After the thaw another server can take it (released, or expired).
    let b = SharedLeases::open(&redis.url(), ttl).unwrap();
    let t0 = Instant::now();
    loop {
        match b.acquire("paper", holder(2), false) {
            Ok(_) => break,
            Err(e) => {
                assert!(t0.elapsed() < ttl * 3, "the lease comes free: {e}");
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}
