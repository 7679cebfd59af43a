//! Command leases shared by a fleet of servers, in Redis ([`SharedLeases`]).
//!
//! The lease of robot R is the key `elbowroom:lease:R`, set with `SET NX PX` to its holder
//! (`server|session|since_ms|token`) and renewed by the holder's server every quarter of its
//! time to live by a script that extends it only while it is still the holder's. Releasing is a
//! compare-and-delete, so a server never removes a lease that is no longer its own.
//!
//! A take-over does not delete the holder's key: it leaves its request in
//! `elbowroom:takeover:R`, the holder's server sees it at its next renewal, ends its session
//! (ABORTED) and releases, and only then does the new session get the key. A holder that
//! cannot renew (its server lost the store) treats the lease as lost at three quarters of its
//! time to live after the last renewal it sent, before Redis could let the key expire and give
//! it to anyone else: so two servers never both command one robot, whatever fails.

use std::collections::HashMap;
use std::fmt;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use redis::Value;
use tokio::sync::watch;

use super::lease::{AcquireError, Held, Holder, Lease, LeaseStore, Revoked};
use crate::service::shared::{PREFIX, redacted};

const ACQUIRE: &str = r"
local cur = redis.call('GET', KEYS[1])
if not cur then
  redis.call('SET', KEYS[1], ARGV[1], 'PX', ARGV[2])
  if redis.call('GET', KEYS[2]) == ARGV[1] then redis.call('DEL', KEYS[2]) end
  return {1, ''}
end
if ARGV[3] == '1' then
  redis.call('SET', KEYS[2], ARGV[1], 'PX', ARGV[2])
  return {2, cur}
end
return {0, cur}
";

const RENEW: &str = r"
local cur = redis.call('GET', KEYS[1])
if cur ~= ARGV[1] then return {0, cur or ''} end
local t = redis.call('GET', KEYS[2])
if t and t ~= ARGV[1] then return {2, t} end
redis.call('PEXPIRE', KEYS[1], ARGV[2])
return {1, ''}
";

const RELEASE: &str = r"
if redis.call('GET', KEYS[1]) == ARGV[1] then redis.call('DEL', KEYS[1]) end
if redis.call('GET', KEYS[2]) == ARGV[1] then redis.call('DEL', KEYS[2]) end
return 1
";

/// How often a waiting take-over looks whether the holder has let go.
const TAKE_OVER_POLL: Duration = Duration::from_millis(5);

struct Entry {
    value: String,
    revoke: watch::Sender<Option<Revoked>>,
    valid_until: watch::Sender<Instant>,
}

enum Job {
    Release { robot: String, value: String },
}

/// The leases of a fleet, in a Redis database shared by its servers.
pub struct SharedLeases {
    client: redis::Client,
    conn: Mutex<Option<redis::Connection>>,
    location: String,
    /// This server, in holders' values: distinct for every process of the fleet.
    server: String,
    ttl: Duration,
    held: Arc<Mutex<HashMap<String, Entry>>>,
    jobs: Mutex<mpsc::Sender<Job>>,
    acquire: redis::Script,
}

impl fmt::Debug for SharedLeases {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SharedLeases")
            .field("location", &self.location)
            .field("server", &self.server)
            .field("ttl", &self.ttl)
            .finish_non_exhaustive()
    }
}

fn connect(client: &redis::Client, ttl: Duration) -> redis::RedisResult<redis::Connection> {
    // Shorter than a lease's life, so a stuck store is noticed while the lease still holds.
    let t = (ttl / 4).max(Duration::from_millis(50));
    let c = client.get_connection_with_timeout(t)?;
    c.set_read_timeout(Some(t))?;
    c.set_write_timeout(Some(t))?;
    Ok(c)
}

fn keys(robot: &str) -> (String, String) {
    (
        format!("{PREFIX}lease:{robot}"),
        format!("{PREFIX}takeover:{robot}"),
    )
}

fn encode(server: &str, h: &Holder) -> String {
    let age = h.since.elapsed();
    let since = SystemTime::now()
        .checked_sub(age)
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_millis());
    format!("{server}|{}|{since}|{}", h.session, h.principal)
}

fn decode(value: &str) -> Option<Holder> {
    let mut parts = value.splitn(4, '|');
    let (_server, session, since, principal) =
        (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    let since_ms: u64 = since.parse().ok()?;
    let now = SystemTime::now().duration_since(UNIX_EPOCH).ok()?;
    let age = now.saturating_sub(Duration::from_millis(since_ms));
    Some(Holder {
        session: session.parse().ok()?,
        principal: principal.to_owned(),
        since: Instant::now().checked_sub(age).unwrap_or_else(Instant::now),
    })
}

fn reply(v: &[Value]) -> Option<(i64, String)> {
    let code = match v.first()? {
        Value::Int(i) => *i,
        _ => return None,
    };
    let text = match v.get(1)? {
        Value::BulkString(b) => String::from_utf8_lossy(b).into_owned(),
        Value::SimpleString(s) => s.clone(),
        _ => String::new(),
    };
    Some((code, text))
}

impl SharedLeases {
    /// Connects to the Redis database at `url`; leases live `ttl` without renewal (at least
    /// 200 ms). Starts the renewing thread.
    ///
    /// # Errors
    /// A message naming the URL when it is malformed or the server does not answer.
    pub fn open(url: &str, ttl: Duration) -> Result<Self, String> {
        let location = redacted(url);
        let ttl = ttl.max(Duration::from_millis(200));
        let client = redis::Client::open(url).map_err(|e| format!("{location}: bad URL: {e}"))?;
        let conn = connect(&client, ttl).map_err(|e| format!("{location}: {e}"))?;
        let server = format!(
            "{:x}-{}",
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos()),
            std::process::id()
        );
        let held: Arc<Mutex<HashMap<String, Entry>>> = Arc::default();
        let (tx, rx) = mpsc::channel();
        let renewer = Renewer {
            client: client.clone(),
            location: location.clone(),
            ttl,
            held: Arc::downgrade(&held),
            renew: redis::Script::new(RENEW),
            release: redis::Script::new(RELEASE),
        };
        std::thread::Builder::new()
            .name("lease-renew".into())
            .spawn(move || renewer.run(rx))
            .map_err(|e| format!("cannot start the lease renewer: {e}"))?;
        Ok(SharedLeases {
            client,
            conn: Mutex::new(Some(conn)),
            location,
            server,
            ttl,
            held,
            jobs: Mutex::new(tx),
            acquire: redis::Script::new(ACQUIRE),
        })
    }

    /// A lease's time to live without renewal.
    pub fn ttl(&self) -> Duration {
        self.ttl
    }

    fn unavailable(&self, robot: &str, e: impl fmt::Display) -> AcquireError {
        AcquireError::Unavailable {
            robot: robot.to_owned(),
            reason: format!("the shared lease store {} failed: {e}", self.location),
        }
    }

    fn run_acquire(
        &self,
        robot: &str,
        value: &str,
        take_over: bool,
    ) -> Result<(i64, String), AcquireError> {
        let (lease, takeover) = keys(robot);
        let mut guard = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = Some(connect(&self.client, self.ttl).map_err(|e| self.unavailable(robot, e))?);
        }
        let r: redis::RedisResult<Vec<Value>> = self
            .acquire
            .key(&lease)
            .key(&takeover)
            .arg(value)
            .arg(self.ttl.as_millis() as u64)
            .arg(if take_over { "1" } else { "0" })
            .invoke(guard.as_mut().expect("connected"));
        match r {
            Ok(v) => reply(&v).ok_or_else(|| self.unavailable(robot, "unexpected answer")),
            Err(e) => {
                *guard = None;
                Err(self.unavailable(robot, e))
            }
        }
    }
}

impl LeaseStore for SharedLeases {
    fn acquire(&self, robot: &str, holder: Holder, take_over: bool) -> Result<Lease, AcquireError> {
        let value = encode(&self.server, &holder);
        // Sent before asking: the lease is surely ours until this plus the time to live.
        let mut asked = Instant::now();
        // A take-over waits for the holder's server to see the request (at its next renewal)
        // and let go, or for the lease to expire; a little longer than a lease's life.
        let give_up = asked + self.ttl + self.ttl / 2;
        loop {
            let (code, current) = self.run_acquire(robot, &value, take_over)?;
            match code {
                1 => break,
                2 if Instant::now() < give_up => {
                    std::thread::sleep(TAKE_OVER_POLL);
                    asked = Instant::now();
                }
                2 => {
                    return Err(AcquireError::Unavailable {
                        robot: robot.to_owned(),
                        reason: format!(
                            "take-over: the holder ({}) did not let go within {:.1} s",
                            decode(&current).map_or(current.clone(), |h| h.to_string()),
                            (self.ttl + self.ttl / 2).as_secs_f64()
                        ),
                    });
                }
                _ => {
                    let Some(h) = decode(&current) else {
                        return Err(self.unavailable(robot, "the lease holds an unreadable value"));
                    };
                    return Err(Held {
                        robot: robot.to_owned(),
                        holder: h,
                    }
                    .into());
                }
            }
        }
        let (revoke, revoked) = watch::channel(None);
        // Three quarters of the life: Redis keeps the key for the whole of it after the
        // renewal, which was carried out after it was sent.
        let (valid_until, until_rx) = watch::channel(asked + self.ttl * 3 / 4);
        self.held.lock().unwrap_or_else(|p| p.into_inner()).insert(
            robot.to_owned(),
            Entry {
                value: value.clone(),
                revoke,
                valid_until,
            },
        );
        let jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let held = self.held.clone();
        let name = robot.to_owned();
        let release = Box::new(move || {
            let mut map = held.lock().unwrap_or_else(|p| p.into_inner());
            if map.get(&name).is_some_and(|e| e.value == value) {
                map.remove(&name);
            }
            drop(map);
            let _ = jobs.send(Job::Release { robot: name, value });
        });
        Ok(Lease::new(robot, holder, revoked, release).expiring(until_rx))
    }

    fn holder(&self, robot: &str) -> Option<Holder> {
        let mut guard = self.conn.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            *guard = connect(&self.client, self.ttl).ok();
        }
        let conn = guard.as_mut()?;
        match redis::cmd("GET")
            .arg(keys(robot).0)
            .query::<Option<String>>(conn)
        {
            Ok(v) => v.as_deref().and_then(decode),
            Err(_) => {
                *guard = None;
                None
            }
        }
    }
}

struct Renewer {
    client: redis::Client,
    location: String,
    ttl: Duration,
    held: std::sync::Weak<Mutex<HashMap<String, Entry>>>,
    renew: redis::Script,
    release: redis::Script,
}

impl Renewer {
    fn run(self, jobs: mpsc::Receiver<Job>) {
        let every = self.ttl / 4;
        let mut conn: Option<redis::Connection> = None;
        let mut next = Instant::now() + every;
        loop {
            match jobs.recv_timeout(next.saturating_duration_since(Instant::now())) {
                Ok(Job::Release { robot, value }) => {
                    let (lease, takeover) = keys(&robot);
                    let r: redis::RedisResult<i64> = self.with(&mut conn, |c| {
                        self.release
                            .key(&lease)
                            .key(&takeover)
                            .arg(&value)
                            .invoke(c)
                    });
                    if let Err(e) = r {
                        // It expires by itself within its time to live.
                        tracing::warn!(robot = %robot, store = %self.location, "lease release failed: {e}");
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    next = Instant::now() + every;
                    let Some(held) = self.held.upgrade() else {
                        return;
                    };
                    self.renew_all(&held, &mut conn);
                }
                // The store is gone (and every lease with it).
                Err(mpsc::RecvTimeoutError::Disconnected) => return,
            }
        }
    }

    fn with<T>(
        &self,
        conn: &mut Option<redis::Connection>,
        f: impl FnOnce(&mut redis::Connection) -> redis::RedisResult<T>,
    ) -> redis::RedisResult<T> {
        if conn.is_none() {
            *conn = Some(connect(&self.client, self.ttl)?);
        }
        let r = f(conn.as_mut().expect("connected"));
        if r.is_err() {
            *conn = None;
        }
        r
    }

    fn renew_all(
        &self,
        held: &Mutex<HashMap<String, Entry>>,
        conn: &mut Option<redis::Connection>,
    ) {
        let robots: Vec<(String, String)> = held
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .map(|(r, e)| (r.clone(), e.value.clone()))
            .collect();
        for (robot, value) in robots {
            let (lease, takeover) = keys(&robot);
            let sent = Instant::now();
            let r: redis::RedisResult<Vec<Value>> = self.with(conn, |c| {
                self.renew
                    .key(&lease)
                    .key(&takeover)
                    .arg(&value)
                    .arg(self.ttl.as_millis() as u64)
                    .invoke(c)
            });
            let map = held.lock().unwrap_or_else(|p| p.into_inner());
            let Some(entry) = map.get(&robot).filter(|e| e.value == value) else {
                continue;
            };
            match r.as_deref().ok().and_then(reply) {
                Some((1, _)) => {
                    entry.valid_until.send_replace(sent + self.ttl * 3 / 4);
                }
                Some((2, by)) => {
                    let by = decode(&by).unwrap_or(Holder {
                        session: 0,
                        principal: "?".into(),
                        since: Instant::now(),
                    });
                    entry.revoke.send_replace(Some(Revoked::TakenOver(by)));
                }
                Some((_, now)) => {
                    let why = if now.is_empty() {
                        "it expired in the shared store".to_owned()
                    } else {
                        "the shared store gives it to another holder".to_owned()
                    };
                    entry.revoke.send_replace(Some(Revoked::Lost(why)));
                }
                // Not renewed: the session's own deadline ends it if this goes on.
                None => {
                    if let Err(e) = &r {
                        tracing::warn!(robot = %robot, store = %self.location, "lease renewal failed: {e}");
                    }
                }
            }
        }
    }
}
