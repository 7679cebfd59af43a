//! The world store shared by several servers, on Redis 7 ([`RedisStore`]).
//!
//! Layout, under the key prefix `elbowroom:` of the URL's database:
//!
//! - `revision`: the store-wide revision, taken by `INCR` for every change;
//! - `world:NAME`: a hash, `v` (the world's version) and `data` (the [`StoredWorld`] record);
//! - `names`: the set of stored names;
//! - `changes`: a stream with one entry per change (`op` = `put` or `del`, `name`, `v`),
//!   trimmed to about [`STREAM_LENGTH`] entries.
//!
//! A commit is one Lua script, so the version check, the revision, the record and the stream
//! entry happen together or not at all, in one order for every server. A watcher reads the
//! stream with a blocking `XREAD` from the last entry it saw; after a disconnect it starts again
//! from a snapshot taken atomically with the stream position, so a change made meanwhile is
//! never lost (a trimmed stream is no loss either: the snapshot holds its result).
//!
//! Redis acknowledges a write once it is in memory; for the embedded store's guarantee (durable
//! before acknowledged) run it with `appendonly yes` and `appendfsync always`. The server warns
//! at start when the instance does not.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use redis::Value;

use super::store::{Change, Heard, Sink, Snapshot, StoreError, StoredWorld, WorldStore};

/// The key prefix of everything elbowroom keeps in the database.
pub const PREFIX: &str = "elbowroom:";

/// About how many change entries the stream keeps (older ones are trimmed; a watcher that fell
/// further behind starts again from a snapshot).
pub const STREAM_LENGTH: usize = 10_000;

/// How long connecting may take.
pub(crate) const CONNECT_TIMEOUT: Duration = Duration::from_secs(1);
/// How long one command may take to answer.
pub(crate) const IO_TIMEOUT: Duration = Duration::from_secs(2);
/// How long one blocking read of the stream waits before the watcher looks whether to stop.
const BLOCK: Duration = Duration::from_millis(500);

const COMMIT: &str = r"
local cur = tonumber(redis.call('HGET', KEYS[1], 'v') or '0')
if ARGV[1] ~= '' and tonumber(ARGV[1]) ~= cur then
  return {0, cur}
end
local rev = redis.call('INCR', KEYS[2])
if ARGV[2] == 'put' then
  redis.call('HSET', KEYS[1], 'v', rev, 'data', ARGV[4])
  redis.call('SADD', KEYS[3], ARGV[3])
else
  redis.call('DEL', KEYS[1])
  redis.call('SREM', KEYS[3], ARGV[3])
end
redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[5], '*', 'op', ARGV[2], 'name', ARGV[3], 'v', rev)
return {1, rev}
";

// The snapshot and the stream position it corresponds to, read atomically.
const LOAD: &str = r"
local rev = tonumber(redis.call('GET', KEYS[1]) or '0')
local last = redis.call('XREVRANGE', KEYS[3], '+', '-', 'COUNT', 1)
local out = {rev, '0-0'}
if #last > 0 then out[2] = last[1][1] end
for _, n in ipairs(redis.call('SMEMBERS', KEYS[2])) do
  local r = redis.call('HMGET', ARGV[1] .. n, 'v', 'data')
  if r[1] then
    table.insert(out, n)
    table.insert(out, r[1])
    table.insert(out, r[2])
  end
end
return out
";

/// The shared store: worlds in a Redis database that every server of a fleet uses.
pub struct RedisStore {
    client: redis::Client,
    /// The writers' connection, opened again after a failure.
    conn: Mutex<Option<redis::Connection>>,
    location: String,
    commit: redis::Script,
    load: redis::Script,
    /// Set when the store is dropped: its watcher stops.
    closed: Arc<AtomicBool>,
}

impl fmt::Debug for RedisStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RedisStore")
            .field("location", &self.location)
            .finish_non_exhaustive()
    }
}

impl Drop for RedisStore {
    fn drop(&mut self) {
        self.closed.store(true, Ordering::Release);
    }
}

/// `url` without a password, for messages and logs.
pub(crate) fn redacted(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(s), Some(at)) if at > s => format!("{}://…@{}", &url[..s], &url[at + 1..]),
        _ => url.to_owned(),
    }
}

/// A connection with the store's timeouts.
pub(crate) fn connect(client: &redis::Client) -> redis::RedisResult<redis::Connection> {
    let c = client.get_connection_with_timeout(CONNECT_TIMEOUT)?;
    c.set_read_timeout(Some(IO_TIMEOUT))?;
    c.set_write_timeout(Some(IO_TIMEOUT))?;
    Ok(c)
}

fn int(v: &Value) -> Option<u64> {
    match v {
        Value::Int(i) => u64::try_from(*i).ok(),
        Value::BulkString(b) => std::str::from_utf8(b).ok()?.parse().ok(),
        Value::SimpleString(s) => s.parse().ok(),
        _ => None,
    }
}

fn text(v: &Value) -> Option<String> {
    match v {
        Value::BulkString(b) => String::from_utf8(b.clone()).ok(),
        Value::SimpleString(s) => Some(s.clone()),
        _ => None,
    }
}

impl RedisStore {
    /// Connects to the Redis database at `url` (`redis://[:password@]host:port/db`), checking
    /// that it answers.
    ///
    /// # Errors
    /// [`StoreError`] naming the URL (without its password) when it is malformed or the
    /// server does not answer within a second.
    pub fn open(url: &str) -> Result<Self, StoreError> {
        let location = redacted(url);
        let client = redis::Client::open(url)
            .map_err(|e| StoreError::failed(&location, format!("bad URL: {e}")))?;
        let mut conn =
            connect(&client).map_err(|e| StoreError::failed(&location, e.to_string()))?;
        let durable: Vec<String> = redis::cmd("CONFIG")
            .arg("GET")
            .arg("appendfsync")
            .query(&mut conn)
            .unwrap_or_default();
        let aof: Vec<String> = redis::cmd("CONFIG")
            .arg("GET")
            .arg("appendonly")
            .query(&mut conn)
            .unwrap_or_default();
        if aof.get(1).map(String::as_str) != Some("yes")
            || durable.get(1).map(String::as_str) != Some("always")
        {
            tracing::warn!(
                store = %location,
                "the shared store acknowledges writes before they reach its disk: run Redis with \
                 appendonly yes and appendfsync always for acknowledged changes to survive its crash"
            );
        }
        Ok(RedisStore {
            client,
            conn: Mutex::new(Some(conn)),
            location,
            commit: redis::Script::new(COMMIT),
            load: redis::Script::new(LOAD),
            closed: Arc::new(AtomicBool::new(false)),
        })
    }

    fn err(&self, e: impl fmt::Display) -> StoreError {
        StoreError::failed(&self.location, e.to_string())
    }

    /// Runs `f` on the writers' connection, connecting first when needed; a failed command
    /// drops the connection (never retried here: it may have been carried out).
    fn with_conn<T>(
        &self,
        f: impl FnOnce(&mut redis::Connection) -> redis::RedisResult<T>,
    ) -> Result<T, StoreError> {
        let mut guard = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = Some(connect(&self.client).map_err(|e| self.err(e))?);
        }
        let conn = guard.as_mut().expect("connected just above");
        match f(conn) {
            Ok(t) => Ok(t),
            Err(e) => {
                if !matches!(e.kind(), redis::ErrorKind::Server(_)) {
                    *guard = None;
                }
                Err(self.err(e))
            }
        }
    }
}

/// The snapshot and the id of the last stream entry it includes.
fn load_on(
    script: &redis::Script,
    conn: &mut redis::Connection,
    location: &str,
) -> Result<(Snapshot, String), StoreError> {
    use prost::Message as _;
    let err = |m: String| StoreError::failed(location, m);
    let v: Vec<Value> = script
        .key(format!("{PREFIX}revision"))
        .key(format!("{PREFIX}names"))
        .key(format!("{PREFIX}changes"))
        .arg(format!("{PREFIX}world:"))
        .invoke(conn)
        .map_err(|e| err(e.to_string()))?;
    let bad = || err("unexpected answer to the load script".into());
    let revision = v.first().and_then(int).ok_or_else(bad)?;
    let last = v.get(1).and_then(text).ok_or_else(bad)?;
    let mut worlds = Vec::new();
    for r in v[2..].chunks(3) {
        let [name, version, data] = r else {
            return Err(bad());
        };
        let name = text(name).ok_or_else(bad)?;
        let version = int(version).ok_or_else(bad)?;
        let Value::BulkString(data) = data else {
            return Err(bad());
        };
        let mut w = StoredWorld::decode(data.as_slice())
            .map_err(|e| err(format!("world {name:?} cannot be decoded: {e}")))?;
        w.version = version;
        worlds.push((name, w));
    }
    worlds.sort_by(|a, b| a.0.cmp(&b.0));
    Ok((Snapshot { revision, worlds }, last))
}

impl WorldStore for RedisStore {
    fn load(&self) -> Result<Snapshot, StoreError> {
        let mut guard = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = Some(connect(&self.client).map_err(|e| self.err(e))?);
        }
        let r = load_on(
            &self.load,
            guard.as_mut().expect("connected"),
            &self.location,
        );
        if r.is_err() {
            *guard = None;
        }
        r.map(|(s, _)| s)
    }

    fn commit(
        &self,
        name: &str,
        expect: Option<u64>,
        change: Change<'_>,
    ) -> Result<u64, StoreError> {
        use prost::Message as _;
        let (op, data) = match change {
            Change::Put(w) => (
                "put",
                StoredWorld {
                    version: 0,
                    ..w.clone()
                }
                .encode_to_vec(),
            ),
            Change::Delete => ("del", Vec::new()),
        };
        let (done, version): (u64, u64) = self.with_conn(|c| {
            self.commit
                .key(format!("{PREFIX}world:{name}"))
                .key(format!("{PREFIX}revision"))
                .key(format!("{PREFIX}names"))
                .key(format!("{PREFIX}changes"))
                .arg(expect.map(|e| e.to_string()).unwrap_or_default())
                .arg(op)
                .arg(name)
                .arg(data.as_slice())
                .arg(STREAM_LENGTH)
                .invoke(c)
        })?;
        if done == 1 {
            Ok(version)
        } else {
            Err(StoreError {
                location: self.location.clone(),
                message: format!(
                    "world {name:?} is at version {version}, not {}: changed meanwhile",
                    expect.unwrap_or(0)
                ),
                conflict: Some(version),
            })
        }
    }

    fn location(&self) -> String {
        self.location.clone()
    }

    fn watch(&self, sink: Sink) -> Result<(), StoreError> {
        let watcher = Watcher {
            client: self.client.clone(),
            location: self.location.clone(),
            load: redis::Script::new(LOAD),
            closed: self.closed.clone(),
            sink,
            down_since: None,
        };
        std::thread::Builder::new()
            .name("store-watch".into())
            .spawn(move || watcher.run())
            .map(drop)
            .map_err(|e| self.err(format!("cannot start the watcher thread: {e}")))
    }
}

struct Watcher {
    client: redis::Client,
    location: String,
    load: redis::Script,
    closed: Arc<AtomicBool>,
    sink: Sink,
    /// Since when the connection is down, for one line per outage.
    down_since: Option<std::time::Instant>,
}

/// Why the watcher left its reading loop.
enum Stop {
    /// The store or the sink is gone: the thread ends.
    Done,
    /// The connection failed: connect again and start from a snapshot.
    Failed(String),
}

impl Watcher {
    fn run(mut self) {
        while !self.closed.load(Ordering::Acquire) {
            match self.session() {
                Stop::Done => return,
                Stop::Failed(why) => {
                    // A blip is retried at once; an outage every 100 ms, with one line.
                    if self.down_since.is_none() {
                        tracing::warn!(
                            store = %self.location,
                            "world changes from the shared store interrupted ({why}); \
                             reconnecting, then catching up from a snapshot"
                        );
                        self.down_since = Some(std::time::Instant::now());
                    } else {
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }
        }
    }

    /// One connection's life: a snapshot, then the stream from where the snapshot stands.
    fn session(&mut self) -> Stop {
        let mut conn = match connect(&self.client) {
            Ok(c) => c,
            Err(e) => return Stop::Failed(e.to_string()),
        };
        // The blocking read must not time out before the server answers it.
        if let Err(e) = conn.set_read_timeout(Some(IO_TIMEOUT + BLOCK)) {
            return Stop::Failed(e.to_string());
        }
        let (snapshot, mut last) = match load_on(&self.load, &mut conn, &self.location) {
            Ok(s) => s,
            Err(e) => return Stop::Failed(e.message),
        };
        if !(self.sink)(Heard::Snapshot(snapshot)) {
            return Stop::Done;
        }
        if let Some(t) = self.down_since.take() {
            tracing::info!(
                store = %self.location,
                secs = t.elapsed().as_secs_f64(),
                "world changes from the shared store resumed from a snapshot"
            );
        }
        tracing::debug!(store = %self.location, from = %last, "watching world changes");
        loop {
            if self.closed.load(Ordering::Acquire) {
                return Stop::Done;
            }
            let reply: Value = match redis::cmd("XREAD")
                .arg("COUNT")
                .arg(256)
                .arg("BLOCK")
                .arg(BLOCK.as_millis() as u64)
                .arg("STREAMS")
                .arg(format!("{PREFIX}changes"))
                .arg(&last)
                .query(&mut conn)
            {
                Ok(v) => v,
                Err(e) => return Stop::Failed(e.to_string()),
            };
            for (id, fields) in entries(&reply) {
                last = id;
                let get = |k: &str| {
                    fields
                        .chunks(2)
                        .find(|p| text(&p[0]).as_deref() == Some(k))
                        .and_then(|p| p.get(1))
                };
                let (Some(op), Some(name), Some(v)) = (
                    get("op").and_then(text),
                    get("name").and_then(text),
                    get("v").and_then(int),
                ) else {
                    tracing::warn!(store = %self.location, id = %last, "malformed change entry skipped");
                    continue;
                };
                let heard = if op == "del" {
                    Heard::Deleted { name, version: v }
                } else {
                    match self.fetch(&mut conn, &name) {
                        Ok(Some(world)) if world.version == v => Heard::Put { name, world },
                        // Changed or deleted since: a later entry tells of that, in order.
                        Ok(_) => continue,
                        Err(e) => return Stop::Failed(e),
                    }
                };
                if !(self.sink)(heard) {
                    return Stop::Done;
                }
            }
        }
    }

    /// The world as stored now.
    fn fetch(
        &self,
        conn: &mut redis::Connection,
        name: &str,
    ) -> Result<Option<StoredWorld>, String> {
        use prost::Message as _;
        let (v, data): (Option<u64>, Option<Vec<u8>>) = redis::cmd("HMGET")
            .arg(format!("{PREFIX}world:{name}"))
            .arg("v")
            .arg("data")
            .query(conn)
            .map_err(|e| e.to_string())?;
        let (Some(v), Some(data)) = (v, data) else {
            return Ok(None);
        };
        let mut w = StoredWorld::decode(data.as_slice())
            .map_err(|e| format!("world {name:?} cannot be decoded: {e}"))?;
        w.version = v;
        Ok(Some(w))
    }
}

/// The entries of an `XREAD` reply on one stream: (id, flat field list).
fn entries(reply: &Value) -> Vec<(String, &[Value])> {
    let mut out = Vec::new();
    // RESP2: [[stream, [[id, [f, v, …]], …]]]; RESP3 answers a map of stream → entries.
    let streams: Vec<&Value> = match reply {
        Value::Array(s) => s
            .iter()
            .filter_map(|s| match s {
                Value::Array(kv) => kv.get(1),
                _ => None,
            })
            .collect(),
        Value::Map(m) => m.iter().map(|(_, v)| v).collect(),
        _ => Vec::new(),
    };
    for s in streams {
        let Value::Array(list) = s else { continue };
        for e in list {
            if let Value::Array(pair) = e
                && let [id, Value::Array(fields)] = pair.as_slice()
                && let Some(id) = text(id)
            {
                out.push((id, fields.as_slice()));
            }
        }
    }
    out
}
