//! Where named worlds outlive the process: the [`WorldStore`] interface and its embedded,
//! crash-safe implementation on [redb](https://docs.rs/redb) ([`RedbStore`]).
//!
//! A world is stored as the proto's own description of it (`WorldGeometry`, the message
//! `GetWorld` returns, plus its robots and version) and rebuilt at start through the same
//! constructor as every other door, so a stored world means exactly what it meant when it was
//! acknowledged. The store also keeps the server-wide revision, so versions of a world name only
//! grow for the life of the store, across restarts, deletes and new puts.
//!
//! A change is acknowledged to the client only after the store's transaction is durable
//! (redb commits with `Durability::Immediate`: fsync before `commit` returns). A crash at any
//! moment leaves either the old or the new world, never half of one.

use std::fmt;
use std::path::{Path, PathBuf};

use super::pb;

/// One stored world.
#[derive(Clone, PartialEq, prost::Message)]
pub struct StoredWorld {
    /// The version it was acknowledged with.
    #[prost(uint64, tag = "1")]
    pub version: u64,
    /// The robots it belongs to (empty: every robot).
    #[prost(string, repeated, tag = "2")]
    pub robots: Vec<String>,
    /// Its planes and obstacles, world frame, as `GetWorld` returns them.
    #[prost(message, optional, tag = "3")]
    pub geometry: Option<pb::WorldGeometry>,
}

/// Everything a store holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// The largest revision ever taken (0 for a new store).
    pub revision: u64,
    /// The worlds, by name, sorted.
    pub worlds: Vec<(String, StoredWorld)>,
}

/// Why the store could not do what was asked.
#[derive(Debug, thiserror::Error)]
#[error("world store {location}: {message}")]
pub struct StoreError {
    /// Where the store is (a path, a URL).
    pub location: String,
    /// What went wrong.
    pub message: String,
    /// Set when a change was refused because the world is not at the version it was based on
    /// (another server changed it): its version in the store, 0 when absent.
    pub conflict: Option<u64>,
}

impl StoreError {
    /// A failure of the store itself (unreachable, unreadable), at `location`.
    pub fn failed(location: impl Into<String>, message: impl Into<String>) -> Self {
        StoreError {
            location: location.into(),
            message: message.into(),
            conflict: None,
        }
    }
}

/// One change to commit.
#[derive(Debug, Clone, Copy)]
pub enum Change<'a> {
    /// Store this world (its `version` is ignored: the store gives it the next revision).
    Put(&'a StoredWorld),
    /// Remove the world.
    Delete,
}

/// A change heard from the store, in commit order (see [`WorldStore::watch`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Heard {
    /// Everything the store holds now: sent when watching starts and after every reconnect, so
    /// that a change missed while disconnected is never lost.
    Snapshot(Snapshot),
    /// World `name` was stored with the version in `world`.
    Put {
        /// The world's name.
        name: String,
        /// The world, with its version.
        world: StoredWorld,
    },
    /// World `name` was deleted at revision `version`.
    Deleted {
        /// The world's name.
        name: String,
        /// The revision of the deletion.
        version: u64,
    },
}

/// What a watcher hands every change to; it returns `false` to stop watching.
pub type Sink = Box<dyn FnMut(Heard) -> bool + Send>;

/// A durable home for named worlds. Every method returns only once the change is durable.
///
/// A store is the one source of versions: every commit takes the next value of its revision,
/// so versions of a name only grow, whichever server commits.
pub trait WorldStore: Send + Sync + fmt::Debug {
    /// Everything stored.
    ///
    /// # Errors
    /// [`StoreError`] when the store cannot be read or holds a record it cannot decode.
    fn load(&self) -> Result<Snapshot, StoreError>;

    /// Applies `change` to world `name` if its stored version is `expect` (0: absent; `None`:
    /// whatever it is), giving it the next revision; returns that revision.
    ///
    /// # Errors
    /// [`StoreError`] with `conflict` set when the version differs; any other
    /// [`StoreError`] when the store failed. Nothing changed either way.
    fn commit(
        &self,
        name: &str,
        expect: Option<u64>,
        change: Change<'_>,
    ) -> Result<u64, StoreError>;

    /// Where the store is, for messages.
    fn location(&self) -> String;

    /// Starts handing `sink` every change committed by anyone (this process too), beginning
    /// with a [`Heard::Snapshot`], on a thread of the store's own, until `sink` returns `false`.
    /// A store that only one process can open has nothing to tell and drops `sink`.
    ///
    /// # Errors
    /// [`StoreError`] when watching cannot start.
    fn watch(&self, sink: Sink) -> Result<(), StoreError> {
        drop(sink);
        Ok(())
    }
}

const WORLDS: redb::TableDefinition<'_, &str, &[u8]> = redb::TableDefinition::new("worlds");
const META: redb::TableDefinition<'_, &str, u64> = redb::TableDefinition::new("meta");
const REVISION: &str = "revision";

/// The embedded store: one redb file.
pub struct RedbStore {
    db: redb::Database,
    path: PathBuf,
}

impl fmt::Debug for RedbStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RedbStore")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl RedbStore {
    /// The file name of the store inside its data directory.
    pub const FILE: &'static str = "worlds.redb";

    /// Opens (creating it and its directory if needed) the store in directory `dir`.
    ///
    /// # Errors
    /// [`StoreError`] naming the file, e.g. when another server has it open.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        let path = dir.join(Self::FILE);
        let err = |message: String| StoreError::failed(path.display().to_string(), message);
        std::fs::create_dir_all(dir).map_err(|e| err(format!("cannot create directory: {e}")))?;
        let db = redb::Database::create(&path).map_err(|e| match e {
            redb::DatabaseError::DatabaseAlreadyOpen => err(
                "in use by another process (another server?); give each server its own \
                 --data-dir, or --ephemeral"
                    .into(),
            ),
            e => err(e.to_string()),
        })?;
        let store = RedbStore { db, path };
        // Create the tables, so that a read of a new store finds them.
        store.write(|w| {
            w.open_table(WORLDS)?;
            w.open_table(META)?;
            Ok(())
        })?;
        Ok(store)
    }

    fn err(&self, e: impl fmt::Display) -> StoreError {
        StoreError::failed(self.path.display().to_string(), e.to_string())
    }

    fn write(
        &self,
        f: impl FnOnce(&redb::WriteTransaction) -> Result<(), redb::Error>,
    ) -> Result<(), StoreError> {
        let txn = self.db.begin_write().map_err(|e| self.err(e))?;
        f(&txn).map_err(|e| self.err(e))?;
        // Durability::Immediate is redb's default: durable when commit returns.
        txn.commit().map_err(|e| self.err(e))
    }
}

impl WorldStore for RedbStore {
    fn load(&self) -> Result<Snapshot, StoreError> {
        use prost::Message as _;
        use redb::{ReadableDatabase as _, ReadableTable as _};
        let txn = self.db.begin_read().map_err(|e| self.err(e))?;
        let worlds = txn.open_table(WORLDS).map_err(|e| self.err(e))?;
        let meta = txn.open_table(META).map_err(|e| self.err(e))?;
        let revision = meta
            .get(REVISION)
            .map_err(|e| self.err(e))?
            .map(|v| v.value())
            .unwrap_or(0);
        let mut out = Snapshot {
            revision,
            worlds: Vec::new(),
        };
        for row in worlds.iter().map_err(|e| self.err(e))? {
            let (k, v) = row.map_err(|e| self.err(e))?;
            let name = k.value().to_owned();
            let w = StoredWorld::decode(v.value())
                .map_err(|e| self.err(format!("world {name:?} cannot be decoded: {e}")))?;
            out.worlds.push((name, w));
        }
        Ok(out)
    }

    fn commit(
        &self,
        name: &str,
        expect: Option<u64>,
        change: Change<'_>,
    ) -> Result<u64, StoreError> {
        use prost::Message as _;
        use redb::ReadableTable as _;
        let mut outcome = Ok(0);
        self.write(|w| {
            let mut worlds = w.open_table(WORLDS)?;
            let mut meta = w.open_table(META)?;
            let current = match worlds.get(name)? {
                // A record that cannot be decoded is at no version anyone could expect.
                Some(v) => StoredWorld::decode(v.value()).map_or(u64::MAX, |s| s.version),
                None => 0,
            };
            if let Some(e) = expect.filter(|&e| e != current) {
                outcome = Err(StoreError {
                    location: self.path.display().to_string(),
                    message: format!(
                        "world {name:?} is at version {current}, not {e}: changed meanwhile"
                    ),
                    conflict: Some(current),
                });
                return Ok(());
            }
            let revision = meta.get(REVISION)?.map(|v| v.value()).unwrap_or(0) + 1;
            match change {
                Change::Put(world) => {
                    let record = StoredWorld {
                        version: revision,
                        ..world.clone()
                    };
                    worlds.insert(name, record.encode_to_vec().as_slice())?;
                }
                Change::Delete => {
                    worlds.remove(name)?;
                }
            }
            meta.insert(REVISION, revision)?;
            outcome = Ok(revision);
            Ok(())
        })?;
        // A refused change wrote nothing; its empty transaction committed harmlessly.
        outcome
    }

    fn location(&self) -> String {
        self.path.display().to_string()
    }
}

/// The default data directory: the platform's local data directory (on Linux
/// `$XDG_DATA_HOME/elbowroom`, else `~/.local/share/elbowroom`).
pub fn default_data_dir() -> Option<PathBuf> {
    dirs::data_local_dir().map(|d| d.join("elbowroom"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(version: u64, obstacles: usize) -> StoredWorld {
        StoredWorld {
            version,
            robots: vec!["paper".into()],
            geometry: Some(pb::WorldGeometry {
                planes: vec![],
                obstacles: (0..obstacles)
                    .map(|i| pb::Obstacle {
                        name: format!("b{i}"),
                        ..Default::default()
                    })
                    .collect(),
            }),
        }
    }

    #[test]
    fn what_is_stored_is_what_is_loaded_after_reopening_and_one_process_opens_it() {
        let dir = std::env::temp_dir().join(format!("elbowroom-store-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        {
            let s = RedbStore::open(&dir).unwrap();
            assert_eq!(s.load().unwrap(), Snapshot::default());
            assert_eq!(
                s.commit("cell", Some(0), Change::Put(&world(0, 2)))
                    .unwrap(),
                1
            );
            assert_eq!(
                s.commit("other", None, Change::Put(&world(0, 1))).unwrap(),
                2
            );
            assert_eq!(s.commit("other", Some(2), Change::Delete).unwrap(), 3);
            assert_eq!(
                s.commit("cell", Some(1), Change::Put(&world(9, 3)))
                    .unwrap(),
                4
            );
            // A second opener is refused with a message saying what to do.
            let e = RedbStore::open(&dir).unwrap_err();
            assert!(e.to_string().contains("--data-dir"), "{e}");
        }
        let s = RedbStore::open(&dir).unwrap();
        let snap = s.load().unwrap();
        assert_eq!(snap.revision, 4);
        assert_eq!(snap.worlds, vec![("cell".to_owned(), world(4, 3))]);
        assert!(s.location().ends_with(RedbStore::FILE));
        drop(s);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
