//! The named worlds a server holds: their content, the robots they belong to, and one revision
//! counter for all of them.
//!
//! Every change to any world takes the next value of a server-wide revision and the world
//! reports it as its version, so a name's versions only grow — across a delete and a new put
//! too — and two different contents never share a version.
//!
//! A deleted world that a session still holds stays in the map as a tombstone: the session
//! sees it as deleted on its next command (never the stale content), and a later put of the
//! same name revives that entry, which the session then picks up without a lookup. A tombstone
//! nobody holds is dropped at the next change of the map.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use arc_swap::ArcSwap;

use super::Error;
use super::convert as cv;
use super::store::{Change, Heard, Snapshot, StoreError, StoredWorld, WorldStore};
use crate::access::WorldScope;
use crate::world::World;

/// One named world: the current snapshot, its scope, whether it is deleted, and a writers'
/// lock.
#[derive(Debug, Default)]
pub(crate) struct WorldEntry {
    current: ArcSwap<World>,
    scope: ArcSwap<WorldScope>,
    deleted: AtomicBool,
    write: Mutex<()>,
}

impl WorldEntry {
    /// An entry outside any registry (a session's private world).
    pub(crate) fn private(world: World) -> Self {
        WorldEntry {
            current: ArcSwap::from_pointee(world),
            ..WorldEntry::default()
        }
    }

    /// The current snapshot (lock-free).
    pub(crate) fn load(&self) -> Arc<World> {
        self.current.load_full()
    }

    /// The robots the world belongs to (lock-free).
    pub(crate) fn scope(&self) -> Arc<WorldScope> {
        self.scope.load_full()
    }

    /// Whether the world was deleted and not put again (lock-free).
    pub(crate) fn is_deleted(&self) -> bool {
        self.deleted.load(Ordering::Acquire)
    }
}

/// The registry of named worlds.
#[derive(Debug)]
pub(crate) struct Worlds {
    map: RwLock<HashMap<String, Arc<WorldEntry>>>,
    revision: AtomicU64,
    max_worlds: usize,
    /// Where changes are made durable before they are published; `None`: memory only.
    store: Option<Arc<dyn WorldStore>>,
}

/// A store's refusal as the client sees it: a conflict is retryable at once (the other
/// server's change is on its way here), a failed store is unavailable.
fn store_error(name: &str, e: StoreError) -> Error {
    match e.conflict {
        Some(now) => Error::Aborted(format!(
            "world {} was changed by another server meanwhile (now version {now}); nothing \
             changed, retry",
            super::error::echo(name)
        )),
        None => Error::Unavailable {
            reason: e.to_string(),
            retry_after_ms: None,
        },
    }
}

fn not_found(name: &str) -> Error {
    Error::NotFound {
        kind: "world",
        name: name.to_owned(),
        hint: "create it with Worlds.PutWorld",
    }
}

impl Worlds {
    /// An empty registry holding at most `max_worlds` live worlds.
    pub(crate) fn new(max_worlds: usize, store: Option<Arc<dyn WorldStore>>) -> Self {
        Worlds {
            map: RwLock::new(HashMap::new()),
            revision: AtomicU64::new(0),
            max_worlds,
            store,
        }
    }

    /// Where the worlds are kept, for the start-up line: the store's location, or `None`.
    pub(crate) fn store_location(&self) -> Option<String> {
        self.store.as_ref().map(|s| s.location())
    }

    /// Fills an empty registry from a store's snapshot, each world rebuilt by `build` (the one
    /// constructor every door uses); nothing is written back.
    ///
    /// # Errors
    /// The first world `build` refuses, named.
    pub(crate) fn restore(
        &self,
        snapshot: Snapshot,
        build: impl Fn(&StoredWorld) -> Result<World, Error>,
    ) -> Result<(), Error> {
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        let mut revision = snapshot.revision;
        for (name, stored) in &snapshot.worlds {
            let mut w = build(stored).map_err(|e| {
                Error::Internal(format!("stored world {name:?} cannot be rebuilt: {e}"))
            })?;
            w.set_version(stored.version);
            revision = revision.max(stored.version);
            map.insert(
                name.clone(),
                Arc::new(WorldEntry {
                    current: ArcSwap::from_pointee(w),
                    scope: ArcSwap::from_pointee(WorldScope::new(stored.robots.iter().cloned())),
                    ..WorldEntry::default()
                }),
            );
        }
        self.revision.fetch_max(revision, Ordering::AcqRel);
        Ok(())
    }

    /// The version of a change of world `name` whose content was at version `expect` (0:
    /// absent): committed to the store first when there is one (which then gives the version),
    /// else the next local revision. An unnamed private world never reaches the store.
    fn commit(&self, name: &str, expect: u64, change: Change<'_>) -> Result<u64, Error> {
        let Some(store) = self.store_for(name) else {
            return Ok(self.next_revision());
        };
        let version = store
            .commit(name, Some(expect), change)
            .map_err(|e| store_error(name, e))?;
        // Private worlds take later revisions than every stored one this server has seen.
        self.revision.fetch_max(version, Ordering::AcqRel);
        Ok(version)
    }

    fn record(world: &World, scope: &WorldScope) -> StoredWorld {
        StoredWorld {
            version: 0,
            robots: scope.robots().map(str::to_owned).collect(),
            geometry: Some(cv::geometry_out(world)),
        }
    }

    /// [`Worlds::commit`] of a put of `world`, whose record (a copy of all its geometry as a
    /// message) is made only when there is a store to take it.
    fn commit_put(
        &self,
        name: &str,
        expect: u64,
        world: &World,
        scope: &WorldScope,
    ) -> Result<u64, Error> {
        if self.store_for(name).is_none() {
            return Ok(self.next_revision());
        }
        self.commit(name, expect, Change::Put(&Self::record(world, scope)))
    }

    /// The store a change of world `name` goes to: none without a store, and none for an
    /// unnamed private world.
    fn store_for(&self, name: &str) -> Option<&dyn WorldStore> {
        self.store.as_deref().filter(|_| !name.is_empty())
    }

    fn next_revision(&self) -> u64 {
        self.revision.fetch_add(1, Ordering::AcqRel) + 1
    }

    /// Applies a change heard from a shared store (another server's, or this one's own coming
    /// back) to the registry, under each world's writers' lock; an entry already at that
    /// version or later is left alone, so changes apply once and versions never go back.
    /// Worlds are rebuilt by `build`, as in [`Worlds::restore`]; one that does not build is
    /// logged and left as it was.
    pub(crate) fn apply_heard(
        &self,
        heard: Heard,
        build: &impl Fn(&StoredWorld) -> Result<World, Error>,
    ) {
        match heard {
            Heard::Put { name, world } => self.apply_put(&name, &world, build),
            Heard::Deleted { name, version } => self.apply_delete(&name, version),
            Heard::Snapshot(snap) => {
                for (name, world) in &snap.worlds {
                    self.apply_put(name, world, build);
                }
                // A live world the store no longer holds was deleted while we were not
                // listening (unless it is newer than the snapshot).
                let gone: Vec<String> = {
                    let map = self.map.read().unwrap_or_else(|p| p.into_inner());
                    map.iter()
                        .filter(|(n, e)| {
                            !e.is_deleted()
                                && e.load().version() <= snap.revision
                                && snap.worlds.binary_search_by(|(s, _)| s.cmp(n)).is_err()
                        })
                        .map(|(n, _)| n.clone())
                        .collect()
                };
                for name in gone {
                    self.apply_delete(&name, snap.revision);
                }
                self.revision.fetch_max(snap.revision, Ordering::AcqRel);
            }
        }
    }

    fn apply_put(
        &self,
        name: &str,
        stored: &StoredWorld,
        build: &impl Fn(&StoredWorld) -> Result<World, Error>,
    ) {
        self.revision.fetch_max(stored.version, Ordering::AcqRel);
        let entry = {
            let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
            map.entry(name.to_owned())
                .or_insert_with(|| {
                    Arc::new(WorldEntry {
                        deleted: AtomicBool::new(true),
                        ..WorldEntry::default()
                    })
                })
                .clone()
        };
        let _guard = entry.write.lock().unwrap_or_else(|p| p.into_inner());
        if entry.load().version() >= stored.version {
            return;
        }
        match build(stored) {
            Ok(mut w) => {
                w.set_version(stored.version);
                entry.current.store(Arc::new(w));
                entry
                    .scope
                    .store(Arc::new(WorldScope::new(stored.robots.iter().cloned())));
                entry.deleted.store(false, Ordering::Release);
            }
            Err(e) => tracing::error!(
                world = %name,
                version = stored.version,
                "a world from the shared store does not build here, kept as it was: {e}"
            ),
        }
    }

    fn apply_delete(&self, name: &str, version: u64) {
        self.revision.fetch_max(version, Ordering::AcqRel);
        let Some(entry) = self
            .map
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(name)
            .cloned()
        else {
            return;
        };
        {
            let _guard = entry.write.lock().unwrap_or_else(|p| p.into_inner());
            if entry.load().version() >= version {
                return;
            }
            entry.deleted.store(true, Ordering::Release);
            let mut empty = World::new();
            empty.set_version(version);
            entry.current.store(Arc::new(empty));
        }
        drop(entry);
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        map.retain(|_, e| !e.is_deleted() || Arc::strong_count(e) > 1);
    }

    /// The geometry bytes of every live world but `name` (see [`super::geometry_bytes`]).
    pub(crate) fn bytes_except(&self, name: &str) -> usize {
        self.map
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .filter(|(n, e)| n.as_str() != name && !e.is_deleted())
            .map(|(_, e)| super::world_bytes(&e.load()))
            .fold(0, usize::saturating_add)
    }

    /// Each live world's name and version.
    pub(crate) fn versions(&self) -> Vec<(String, u64)> {
        self.map
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .filter(|(_, e)| !e.is_deleted())
            .map(|(n, e)| (n.clone(), e.load().version()))
            .collect()
    }

    /// The live world `name`.
    ///
    /// # Errors
    /// [`Error::NotFound`] for an unknown or deleted name.
    pub(crate) fn get(&self, name: &str) -> Result<Arc<WorldEntry>, Error> {
        self.map
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .get(name)
            .filter(|e| !e.is_deleted())
            .cloned()
            .ok_or_else(|| not_found(name))
    }

    /// Creates world `name` or replaces its content. `scope` is the declared scope (`None`:
    /// keep an existing world's scope; a new world then belongs to every robot). `authorize`
    /// is asked about the existing scope (when replacing) and the new one, under the world's
    /// write lock, before anything changes.
    ///
    /// # Errors
    /// What `authorize` or `build` return; [`Error::ResourceExhausted`] past `max_worlds`.
    pub(crate) fn put(
        &self,
        name: &str,
        scope: Option<WorldScope>,
        authorize: impl Fn(&WorldScope) -> Result<(), Error>,
        build: impl FnOnce() -> Result<World, Error>,
    ) -> Result<Arc<World>, Error> {
        let entry = {
            let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
            map.retain(|_, e| !e.is_deleted() || Arc::strong_count(e) > 1);
            match map.get(name) {
                Some(e) => e.clone(),
                None => {
                    let live = map.values().filter(|e| !e.is_deleted()).count();
                    if live + 1 > self.max_worlds {
                        return Err(Error::ResourceExhausted {
                            limit: "worlds",
                            max: self.max_worlds,
                            requested: live + 1,
                        });
                    }
                    // Born deleted: it becomes visible once its first content is in.
                    let e = Arc::new(WorldEntry {
                        deleted: AtomicBool::new(true),
                        ..WorldEntry::default()
                    });
                    map.insert(name.to_owned(), e.clone());
                    e
                }
            }
        };
        let _guard = entry.write.lock().unwrap_or_else(|p| p.into_inner());
        let replacing = !entry.is_deleted();
        let old = entry.scope();
        let new = match scope {
            Some(s) => s,
            None if replacing => WorldScope::clone(&old),
            None => WorldScope::default(),
        };
        let result = (|| {
            if replacing {
                authorize(&old)?;
            }
            authorize(&new)?;
            build()
        })();
        let mut world = match result {
            Ok(w) => w,
            Err(e) => {
                drop(_guard);
                self.forget_if_unborn(name, &entry);
                return Err(e);
            }
        };
        let expect = if replacing { entry.load().version() } else { 0 };
        match self.commit_put(name, expect, &world, &new) {
            Ok(v) => world.set_version(v),
            Err(e) => {
                drop(_guard);
                self.forget_if_unborn(name, &entry);
                return Err(e);
            }
        }
        let world = Arc::new(world);
        entry.current.store(world.clone());
        entry.scope.store(Arc::new(new));
        entry.deleted.store(false, Ordering::Release);
        Ok(world)
    }

    /// Drops an entry that `put` created but could not fill, unless a concurrent put filled it.
    fn forget_if_unborn(&self, name: &str, entry: &Arc<WorldEntry>) {
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        if map
            .get(name)
            .is_some_and(|e| Arc::ptr_eq(e, entry) && e.is_deleted() && Arc::strong_count(e) <= 2)
        {
            map.remove(name);
        }
    }

    /// Applies `change` to a copy of the world of `entry` (called `name`; a session's private
    /// world is unnamed) after `authorize` accepts its scope, and publishes it; nothing changes
    /// on error.
    ///
    /// # Errors
    /// [`Error::NotFound`] for a deleted world, or what `authorize` or `change` return.
    pub(crate) fn update_entry<T>(
        &self,
        entry: &WorldEntry,
        name: &str,
        authorize: impl FnOnce(&WorldScope) -> Result<(), Error>,
        change: impl FnOnce(&mut World) -> Result<T, Error>,
    ) -> Result<(T, Arc<World>), Error> {
        let _guard = entry.write.lock().unwrap_or_else(|p| p.into_inner());
        if entry.is_deleted() {
            return Err(not_found(name));
        }
        authorize(&entry.scope())?;
        let mut w = World::clone(&entry.current.load());
        let t = change(&mut w)?;
        let version = self.commit_put(name, entry.load().version(), &w, &entry.scope())?;
        w.set_version(version);
        let w = Arc::new(w);
        entry.current.store(w.clone());
        Ok((t, w))
    }

    /// Deletes world `name` after `authorize` accepts its scope; returns the revision of the
    /// deletion.
    ///
    /// # Errors
    /// [`Error::NotFound`], or what `authorize` returns.
    pub(crate) fn delete(
        &self,
        name: &str,
        authorize: impl FnOnce(&WorldScope) -> Result<(), Error>,
    ) -> Result<u64, Error> {
        let entry = self.get(name)?;
        {
            let _guard = entry.write.lock().unwrap_or_else(|p| p.into_inner());
            if entry.is_deleted() {
                return Err(not_found(name));
            }
            authorize(&entry.scope())?;
            let revision = self.commit(name, entry.load().version(), Change::Delete)?;
            entry.deleted.store(true, Ordering::Release);
            // The geometry goes now; a session holding the tombstone sees it deleted.
            let mut empty = World::new();
            empty.set_version(revision);
            entry.current.store(Arc::new(empty));
        }
        let revision = entry.load().version();
        drop(entry);
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        map.retain(|_, e| !e.is_deleted() || Arc::strong_count(e) > 1);
        Ok(revision)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open(_: &WorldScope) -> Result<(), Error> {
        Ok(())
    }

    fn one_plane() -> Result<World, Error> {
        let mut w = World::new();
        w.set_planes(vec![
            crate::redundancy::Plane::new(crate::math::Vec3::z(), 0.5).unwrap(),
        ]);
        Ok(w)
    }

    #[test]
    fn versions_only_grow_across_delete_and_put_and_sessions_see_both() {
        let worlds = Worlds::new(4, None);
        let v1 = worlds.put("cell", None, open, one_plane).unwrap().version();
        let held = worlds.get("cell").unwrap();
        let (_, w2) = worlds
            .update_entry(&held, "cell", open, |_| Ok(()))
            .unwrap();
        assert!(w2.version() > v1);
        let vd = worlds.delete("cell", open).unwrap();
        assert!(vd > w2.version());
        assert!(
            held.is_deleted() && held.load().is_empty(),
            "no stale content"
        );
        assert!(matches!(worlds.get("cell"), Err(Error::NotFound { .. })));
        assert!(
            worlds
                .update_entry(&held, "cell", open, |_| Ok(()))
                .is_err()
        );
        let v3 = worlds
            .put("cell", Some(WorldScope::new(["paper"])), open, one_plane)
            .unwrap()
            .version();
        assert!(v3 > vd);
        assert!(!held.is_deleted(), "the holder picks the new world up");
        assert_eq!(held.load().version(), v3);
        assert!(held.scope().admits("paper") && !held.scope().admits("iiwa14"));
    }

    #[test]
    fn refused_puts_change_nothing_and_the_limit_counts_live_worlds() {
        let worlds = Worlds::new(1, None);
        let deny = |_: &WorldScope| Err(Error::invalid("x", "no"));
        assert!(worlds.put("a", None, deny, one_plane).is_err());
        assert!(worlds.get("a").is_err());
        worlds.put("a", None, open, one_plane).unwrap();
        let e = worlds.put("b", None, open, one_plane).unwrap_err();
        assert!(matches!(e, Error::ResourceExhausted { .. }), "{e}");
        worlds.delete("a", open).unwrap();
        worlds.put("b", None, open, one_plane).unwrap();
        assert!(worlds.get("a").is_err() && worlds.get("b").is_ok());
        // A replace keeps the scope unless a new one is declared, and asks about both.
        worlds
            .put("b", Some(WorldScope::new(["paper"])), open, one_plane)
            .unwrap();
        let asked = Mutex::new(Vec::new());
        worlds
            .put(
                "b",
                None,
                |s| {
                    asked.lock().unwrap().push(s.clone());
                    Ok(())
                },
                one_plane,
            )
            .unwrap();
        assert_eq!(
            *asked.lock().unwrap(),
            [WorldScope::new(["paper"]), WorldScope::new(["paper"])]
        );
    }
}
