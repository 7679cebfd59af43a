//! One suite for the world-store interface, run against the embedded store and the shared
//! (Redis) one: commits checked against a reference model of versions and conflicts, versions
//! that only grow across reopening, and (shared store) every change heard by another process's
//! watcher in order, across dropped connections, with nothing lost.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use elbowroom::service::pb;
use elbowroom::service::shared::RedisStore;
use elbowroom::service::store::{Change, Heard, RedbStore, Snapshot, StoredWorld, WorldStore};

use crate::util::Rng;
use crate::util::redis::RedisServer;

fn world(tag: u64) -> StoredWorld {
    StoredWorld {
        version: 0,
        robots: vec![format!("robot{}", tag % 3)],
        geometry: Some(pb::WorldGeometry {
            planes: vec![],
            obstacles: (0..=(tag % 4))
                .map(|i| pb::Obstacle {
                    name: format!("o{tag}-{i}"),
                    ..Default::default()
                })
                .collect(),
        }),
    }
}

/// What a store must hold after a sequence of commits: computed without any store.
#[derive(Default, Debug)]
struct Model {
    revision: u64,
    worlds: BTreeMap<String, StoredWorld>,
}

impl Model {
    fn version(&self, name: &str) -> u64 {
        self.worlds.get(name).map_or(0, |w| w.version)
    }

    fn snapshot(&self) -> Snapshot {
        Snapshot {
            revision: self.revision,
            worlds: self
                .worlds
                .iter()
                .map(|(n, w)| (n.clone(), w.clone()))
                .collect(),
        }
    }
}

/// Random commits (right and wrong expectations, puts and deletes over a few names) against
/// `store`, each checked against the model; then `reopen` (drop and open the same store) must
/// hold exactly the model, and go on from its revision.
fn suite(mut reopen: impl FnMut() -> Box<dyn WorldStore>, seed: u64) {
    let mut store = reopen();
    assert_eq!(
        store.load().unwrap(),
        Snapshot::default(),
        "a new store is empty"
    );
    let mut model = Model::default();
    let mut rng = Rng::new(seed);
    let names = ["cell", "table", "line-3"];
    for step in 0..300u64 {
        let name = names[rng.below(names.len())];
        let current = model.version(name);
        let expect = match rng.below(4) {
            0 => None,
            1 => Some(current + 1 + rng.below(3) as u64),
            _ => Some(current),
        };
        let delete = rng.below(4) == 0;
        let w = world(step);
        let change = if delete {
            Change::Delete
        } else {
            Change::Put(&w)
        };
        let got = store.commit(name, expect, change);
        if expect.is_some_and(|e| e != current) {
            let e = got.expect_err("a wrong expectation is refused");
            assert_eq!(e.conflict, Some(current), "step {step}: {e}");
        } else {
            let v = got.unwrap_or_else(|e| panic!("step {step}: {e}"));
            assert_eq!(v, model.revision + 1, "step {step}: the next revision");
            model.revision = v;
            if delete {
                model.worlds.remove(name);
            } else {
                model.worlds.insert(
                    name.to_owned(),
                    StoredWorld {
                        version: v,
                        ..w.clone()
                    },
                );
            }
        }
        if step % 50 == 0 {
            assert_eq!(store.load().unwrap(), model.snapshot(), "step {step}");
        }
    }
    drop(store);
    store = reopen();
    assert_eq!(store.load().unwrap(), model.snapshot(), "after reopening");
    let v = store.commit("cell", None, Change::Delete).unwrap();
    assert_eq!(v, model.revision + 1, "revisions go on after reopening");
    assert!(!store.location().is_empty());
}

#[test]
fn the_embedded_store_keeps_the_interface() {
    let dir = std::env::temp_dir().join(format!("elbowroom-suite-redb-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    suite(
        || Box::new(RedbStore::open(&dir).unwrap()) as Box<dyn WorldStore>,
        11,
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_shared_store_keeps_the_interface() {
    let Some(redis) = RedisServer::start("interface") else {
        return;
    };
    let url = redis.url();
    suite(
        || Box::new(RedisStore::open(&url).unwrap()) as Box<dyn WorldStore>,
        11,
    );
}

/// Applies heard changes as a server's registry does: by version, never backwards.
fn fold(state: &mut BTreeMap<String, StoredWorld>, heard: Heard) {
    match heard {
        Heard::Snapshot(s) => {
            *state = s.worlds.into_iter().collect();
        }
        Heard::Put { name, world } => {
            let newer = state.get(&name).is_none_or(|w| w.version < world.version);
            if newer {
                state.insert(name, world);
            }
        }
        Heard::Deleted { name, version } => {
            if state.get(&name).is_some_and(|w| w.version < version) {
                state.remove(&name);
            }
        }
    }
}

/// Checks that versions only grow between snapshots, and counts the puts heard one by one.
#[derive(Default)]
struct Order {
    last: u64,
    puts: usize,
}

impl Order {
    fn check(&mut self, h: &Heard) {
        match h {
            Heard::Put { world, .. } => {
                assert!(world.version > self.last, "in commit order: {h:?}");
                self.last = world.version;
                self.puts += 1;
            }
            Heard::Deleted { version, .. } => {
                assert!(*version > self.last, "in commit order: {h:?}");
                self.last = *version;
            }
            Heard::Snapshot(s) => self.last = s.revision,
        }
    }
}

#[test]
fn another_process_hears_every_change_in_order_across_dropped_connections() {
    let Some(redis) = RedisServer::start("watch") else {
        return;
    };
    let writer = RedisStore::open(&redis.url()).unwrap();
    writer
        .commit("before", Some(0), Change::Put(&world(1)))
        .unwrap();
    let reader = RedisStore::open(&redis.url()).unwrap();
    let (tx, rx) = mpsc::channel();
    reader.watch(Box::new(move |h| tx.send(h).is_ok())).unwrap();
    let first = rx.recv_timeout(Duration::from_secs(5)).unwrap();
    let Heard::Snapshot(s) = &first else {
        panic!("watching starts with a snapshot, not {first:?}");
    };
    assert_eq!(s.worlds.len(), 1);
    let mut heard = BTreeMap::new();
    fold(&mut heard, first);
    let mut rng = Rng::new(5);
    let mut order = Order::default();
    for step in 0..200u64 {
        let name = ["a", "b", "before"][rng.below(3)];
        let change = if rng.below(5) == 0 {
            Change::Delete
        } else {
            Change::Put(&world(step))
        };
        // A dropped connection now and then: the writer's next commit may fail (it says so
        // and changes nothing), the watcher catches up from a snapshot.
        if step % 40 == 20 {
            redis.kill_clients();
        }
        let _ = writer.commit(name, None, change);
        // At a pace the watcher follows entry by entry between the disturbances.
        std::thread::sleep(Duration::from_millis(2));
        while let Ok(h) = rx.try_recv() {
            order.check(&h);
            fold(&mut heard, h);
        }
    }
    // Every acknowledged change arrives: the watcher's state converges on the store's.
    let want: BTreeMap<String, StoredWorld> = writer.load().unwrap().worlds.into_iter().collect();
    let t0 = Instant::now();
    while heard != want {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the watcher did not catch up within 10 s:\n heard {heard:?}\n store {want:?}"
        );
        if let Ok(h) = rx.recv_timeout(Duration::from_millis(100)) {
            order.check(&h);
            fold(&mut heard, h);
        }
    }
    assert!(
        order.puts > 50,
        "changes were heard one by one, not only in snapshots"
    );
    // Dropping the store stops its watcher (its sink is dropped with the thread).
    drop(reader);
    let t0 = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_secs(2)) {
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
            _ => assert!(t0.elapsed() < Duration::from_secs(5), "the watcher stops"),
        }
    }
}
