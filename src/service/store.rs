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
}

/// A durable home for named worlds. Every method returns only once the change is durable.
pub trait WorldStore: Send + Sync + fmt::Debug {
    /// Everything stored.
    ///
    /// # Errors
    /// [`StoreError`] when the store cannot be read or holds a record it cannot decode.
    fn load(&self) -> Result<Snapshot, StoreError>;

    /// Stores `world` as `name`, replacing what was there, and raises the revision to its
    /// version.
    ///
    /// # Errors
    /// [`StoreError`]; nothing changed.
    fn put(&self, name: &str, world: &StoredWorld) -> Result<(), StoreError>;

    /// Removes `name` (if present) and raises the revision to `revision`.
    ///
    /// # Errors
    /// [`StoreError`]; nothing changed.
    fn delete(&self, name: &str, revision: u64) -> Result<(), StoreError>;

    /// Where the store is, for messages.
    fn location(&self) -> String;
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
        let err = |message: String| StoreError {
            location: path.display().to_string(),
            message,
        };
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
        StoreError {
            location: self.path.display().to_string(),
            message: e.to_string(),
        }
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

    fn raise_revision(meta: &mut redb::Table<'_, &str, u64>, to: u64) -> Result<(), redb::Error> {
        use redb::ReadableTable as _;
        let current = meta.get(REVISION)?.map(|v| v.value()).unwrap_or(0);
        if to > current {
            meta.insert(REVISION, to)?;
        }
        Ok(())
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

    fn put(&self, name: &str, world: &StoredWorld) -> Result<(), StoreError> {
        use prost::Message as _;
        let bytes = world.encode_to_vec();
        self.write(|w| {
            w.open_table(WORLDS)?.insert(name, bytes.as_slice())?;
            Self::raise_revision(&mut w.open_table(META)?, world.version)
        })
    }

    fn delete(&self, name: &str, revision: u64) -> Result<(), StoreError> {
        self.write(|w| {
            w.open_table(WORLDS)?.remove(name)?;
            Self::raise_revision(&mut w.open_table(META)?, revision)
        })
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
    fn what_is_stored_is_what_is_loaded_after_reopening_and_revisions_only_grow() {
        let dir = std::env::temp_dir().join(format!("elbowroom-store-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        {
            let s = RedbStore::open(&dir).unwrap();
            assert_eq!(s.load().unwrap(), Snapshot::default());
            s.put("cell", &world(3, 2)).unwrap();
            s.put("other", &world(5, 1)).unwrap();
            s.delete("other", 7).unwrap();
            // A put with an older version does not lower the revision.
            s.put("cell", &world(4, 3)).unwrap();
            // A second opener is refused with a message saying what to do.
            let e = RedbStore::open(&dir).unwrap_err();
            assert!(e.to_string().contains("--data-dir"), "{e}");
        }
        let s = RedbStore::open(&dir).unwrap();
        let snap = s.load().unwrap();
        assert_eq!(snap.revision, 7);
        assert_eq!(snap.worlds, vec![("cell".to_owned(), world(4, 3))]);
        assert!(s.location().ends_with(RedbStore::FILE));
        drop(s);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
