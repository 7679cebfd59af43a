//! The gRPC service (`proto/elbowroom/v1/elbowroom.proto`): the only module that knows tonic and
//! prost.
//!
//! - [`pb`]: the generated messages and stubs.
//! - [`convert`]: validation of raw messages into library values, once, and conversions back.
//! - [`error`]: the service [`Error`] and its one mapping onto [`tonic::Status`].
//! - [`config`]: the `serve` TOML file; `compute`: the pool heavy requests run on.
//! - `unary`: Robots, Kinematics, Redundancy and Worlds handlers; `teleop`: the bidi stream.
//! - `web`: the live view's HTTP routes (`serve --web-addr`).
//!
//! The catalogue is immutable and shared through an [`Arc`]. Worlds are [`Arc`] snapshots held
//! in an `ArcSwap`: readers (every step of every session) load the current snapshot without a
//! lock; writers clone, change and swap it under a per-world mutex, bumping its version. A
//! teleoperation session owns its [`Resolver`](crate::redundancy::Resolver) inside the task that
//! serves it, so steps take no lock either.

mod calls;
mod codec;
mod compute;
pub mod config;
mod conn;
pub mod convert;
pub mod error;
mod metrics;
pub mod pb;
pub mod shared;
pub mod store;
mod teleop;
mod unary;
mod web;
mod worlds;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tokio::net::TcpListener;

pub use error::Error;
pub(crate) use worlds::WorldEntry;

use crate::access::lease::{LeaseStore, LocalLeases};
use crate::access::token::Credentials;
use crate::access::{Permission, Principal, WorldAccess, WorldScope};

use crate::redundancy::ResolverSettings;
use crate::robot::{ArmModel, Catalogue};
use crate::world::World;

/// Configured limits; a request past one is refused with `RESOURCE_EXHAUSTED`.
///
/// The cost limits keep one request's work and memory bounded; the defaults let a
/// 100 000-waypoint PlanPath at the default 360 samples and 10 ms steps through.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Limits {
    /// Concurrent teleoperation sessions.
    pub max_sessions: usize,
    /// Obstacles in one world.
    pub max_obstacles_per_world: usize,
    /// Waypoints of a PlanPath.
    pub max_path_length: usize,
    /// Commands of a ResolveBatch, configurations of a ForwardKinematics batch.
    pub max_batch_length: usize,
    /// PlanPath: waypoints × samples (elbow-angle samples checked for clearance, and the
    /// planner's memory: ~3 bytes each). Default 36 000 000 (100 000 × 360).
    pub max_path_samples: usize,
    /// PlanPath: the dynamic programme's transitions, Σ over waypoints of samples × the samples
    /// within one step's α budget (`alpha_rate`·dt). Default 500 000 000.
    pub max_path_transitions: usize,
    /// Points of one convex hull obstacle (its construction grows faster than linearly).
    pub max_hull_points: usize,
    /// Triangles of one tri_mesh obstacle.
    pub max_mesh_triangles: usize,
    /// Geometry held by all worlds together, bytes (estimated from the points, vertices and
    /// triangles with the collision structures built on them), checked at every insertion.
    pub max_world_bytes: usize,
    /// Largest encoded message, bytes (decoding and encoding).
    pub max_message_bytes: usize,
    /// Named worlds held by the server.
    pub max_worlds: usize,
    /// Threads of the compute pool that runs heavy requests (0: one per core).
    pub compute_threads: usize,
    /// Heavy requests waiting for a compute thread at most; one more is refused with
    /// `RESOURCE_EXHAUSTED` and a retry hint.
    pub compute_queue: usize,
    /// Whether the compute threads run under Linux's `SCHED_IDLE` policy (only CPU time no
    /// other thread wants: a stream's command preempts a heavy request at once), else at nice
    /// 19 (a share of a machine that other work keeps busy). Default true; elsewhere than on
    /// Linux neither applies and only the pool's size bounds the threads.
    pub compute_idle: bool,
    /// Open client connections at most; further connections are closed as soon as accepted.
    pub max_connections: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_sessions: 64,
            max_obstacles_per_world: 1024,
            max_path_length: 100_000,
            max_batch_length: 100_000,
            max_path_samples: 36_000_000,
            max_path_transitions: 500_000_000,
            max_hull_points: 20_000,
            max_mesh_triangles: 200_000,
            max_world_bytes: 512 << 20,
            max_message_bytes: 16 << 20,
            max_worlds: 1024,
            compute_threads: 0,
            compute_queue: 16,
            compute_idle: true,
            max_connections: 1024,
        }
    }
}

/// Liveness and shutdown timings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timeouts {
    /// On SIGTERM / shutdown: how long calls and sessions in flight may go on before what is
    /// left is ended with `UNAVAILABLE`.
    pub drain: Duration,
    /// HTTP/2 keepalive: a PING after this long without frames from the client...
    pub keepalive_interval: Duration,
    /// ...and the connection is closed when its answer takes longer than this.
    pub keepalive_timeout: Duration,
    /// A connection with no call in flight for this long is closed.
    pub idle_connection: Duration,
    /// A Teleoperate stream must send its `start` within this long of opening.
    pub start_message: Duration,
    /// A session's `session_timeout` when its start gives none (see [`SESSION_TIMEOUT_RANGE`]).
    pub session_default: Duration,
}

/// The range a session's `session_timeout` must lie in (what robot controllers use for a
/// command watchdog), seconds.
pub const SESSION_TIMEOUT_RANGE: (f64, f64) = (0.01, 60.0);

impl Default for Timeouts {
    fn default() -> Self {
        Timeouts {
            drain: Duration::from_secs(5),
            keepalive_interval: Duration::from_secs(10),
            keepalive_timeout: Duration::from_secs(10),
            idle_connection: Duration::from_secs(60),
            start_message: Duration::from_secs(5),
            session_default: Duration::from_secs(10),
        }
    }
}

/// Everything the service needs besides the catalogue.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Limits.
    pub limits: Limits,
    /// Bearer tokens and what they may do. Empty: no authentication (every caller may do
    /// everything). Otherwise every call needs `authorization: Bearer <token>`; health (and
    /// reflection, when on) stay open.
    pub credentials: Credentials,
    /// Default resolver settings; requests override `safety_distance` and `alpha_rate`.
    pub resolver: ResolverSettings,
    /// Serve gRPC reflection (v1 and v1alpha).
    pub reflection: bool,
    /// Liveness and shutdown timings.
    pub timeouts: Timeouts,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            limits: Limits::default(),
            credentials: Credentials::default(),
            resolver: ResolverSettings::default(),
            reflection: true,
            timeouts: Timeouts::default(),
        }
    }
}

/// The server's TLS identity: a certificate chain and its private key, read from PEM files
/// and checked when loaded, so a bad file stops start-up with a message instead of failing
/// the first handshake.
#[derive(Debug, Clone)]
pub struct TlsIdentity {
    identity: tonic::transport::Identity,
}

impl TlsIdentity {
    /// Reads and checks the PEM certificate chain `cert` and private key `key`.
    ///
    /// # Errors
    /// A message naming the file that cannot be read, or both files when rustls rejects them
    /// (no certificate, no key, malformed PEM).
    pub fn from_pem_files(cert: &std::path::Path, key: &std::path::Path) -> Result<Self, String> {
        let read = |what: &str, p: &std::path::Path| {
            std::fs::read(p).map_err(|e| format!("TLS {what} {}: {e}", p.display()))
        };
        let (c, k) = (read("certificate", cert)?, read("key", key)?);
        Self::from_pem(c, k).map_err(|e| {
            format!(
                "TLS certificate {} / key {}: {e}",
                cert.display(),
                key.display()
            )
        })
    }

    /// Checks a PEM certificate chain and private key given in memory.
    ///
    /// # Errors
    /// rustls's reason for rejecting them.
    pub fn from_pem(cert: impl AsRef<[u8]>, key: impl AsRef<[u8]>) -> Result<Self, String> {
        let identity = tonic::transport::Identity::from_pem(cert, key);
        // Building the acceptor parses both PEMs and pairs the key with the certificate.
        tonic::transport::Server::builder()
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(identity.clone()))
            .map_err(|e| error_chain(&e))?;
        Ok(TlsIdentity { identity })
    }
}

/// `e` and its sources, `: `-separated (tonic's transport error alone says only "transport error").
fn error_chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut src = e.source();
    while let Some(c) = src {
        s.push_str(": ");
        s.push_str(&c.to_string());
        src = c.source();
    }
    s
}

/// Shared state of the handlers.
#[derive(Debug)]
pub(crate) struct State {
    pub(crate) catalogue: Arc<Catalogue>,
    pub(crate) config: ServiceConfig,
    pub(crate) worlds: worlds::Worlds,
    /// Command leases of exclusive robots.
    pub(crate) leases: Arc<dyn LeaseStore>,
    sessions: AtomicUsize,
    /// The last session id handed out.
    session_ids: AtomicU64,
    /// The empty world used when a request names none.
    empty: Arc<World>,
    /// Turns `true` when the drain time after a shutdown request is over; sessions (and
    /// streams still waiting for their start) end their streams on it.
    pub(crate) shutting_down: tokio::sync::watch::Sender<bool>,
    /// The heavy requests' threads.
    compute: compute::ComputePool,
    /// The parent of every computation's token, cancelled when the drain time is over.
    drain: crate::cancel::Cancel,
    /// One permit per connection that may still be opened.
    connections: Arc<tokio::sync::Semaphore>,
    /// Prometheus series.
    pub(crate) metrics: Arc<metrics::Metrics>,
    /// Sessions the live view may show (used once `serve_web` runs).
    pub(crate) viewers: Arc<web::Viewers>,
}

impl State {
    pub(crate) fn robot(&self, name: &str) -> Result<&ArmModel, Error> {
        self.catalogue.get(name).map_err(|_| Error::NotFound {
            kind: "robot",
            name: name.to_owned(),
            hint: "Robots.ListRobots lists the catalogue",
        })
    }

    /// The caller of a request, from its `authorization` header.
    ///
    /// # Errors
    /// [`Error::Unauthenticated`] for a missing, malformed or unknown token.
    pub(crate) fn principal(
        &self,
        metadata: &tonic::metadata::MetadataMap,
    ) -> Result<Principal, Error> {
        let header = metadata.get("authorization").map(|v| v.as_bytes());
        let p = self.config.credentials.authenticate(header);
        if let Err(e) = &p {
            tracing::info!(target: "audit", refused = %e, "unauthenticated call");
        }
        Ok(p?)
    }

    /// The caller, checked for `permission` on `robot`.
    ///
    /// # Errors
    /// [`Error::Unauthenticated`] or [`Error::PermissionDenied`] naming the robot.
    pub(crate) fn authorize(
        &self,
        metadata: &tonic::metadata::MetadataMap,
        permission: Permission,
        robot: &str,
    ) -> Result<Principal, Error> {
        let p = self.principal(metadata)?;
        p.check(permission, robot).map_err(|d| self.refused(d))?;
        Ok(p)
    }

    /// Logs a refusal on the audit target and makes it the error.
    pub(crate) fn refused(&self, d: crate::access::Denied) -> Error {
        tracing::info!(
            target: "audit",
            token = %d.principal,
            permission = %d.permission,
            robot = %error::echo(&d.robot),
            world = %error::echo(d.world.as_deref().unwrap_or("")),
            "access refused"
        );
        Error::PermissionDenied(d)
    }

    /// The check of `access` to world `name` of `scope` by `who`, as the registry asks it.
    pub(crate) fn world_check<'a>(
        &'a self,
        who: &'a Principal,
        access: WorldAccess,
        name: &'a str,
    ) -> impl Fn(&WorldScope) -> Result<(), Error> + 'a {
        move |scope| {
            who.check_world(access, name, scope)
                .map_err(|d| self.refused(d))
        }
    }

    /// The snapshot of world `name` for a request by `who` on `robot`: the empty world for
    /// `""`; else a world `who` may read and that admits `robot`.
    ///
    /// # Errors
    /// [`Error::NotFound`], [`Error::PermissionDenied`] or [`Error::FailedPrecondition`].
    pub(crate) fn world_for(
        &self,
        who: &Principal,
        robot: &str,
        name: &str,
    ) -> Result<Arc<World>, Error> {
        if name.is_empty() {
            return Ok(self.empty.clone());
        }
        let entry = self.world_entry_for(who, robot, name)?;
        Ok(entry.load())
    }

    /// [`State::world_for`], the entry itself (a session keeps it).
    pub(crate) fn world_entry_for(
        &self,
        who: &Principal,
        robot: &str,
        name: &str,
    ) -> Result<Arc<WorldEntry>, Error> {
        let entry = self.worlds.get(name)?;
        let scope = entry.scope();
        self.world_check(who, WorldAccess::Read, name)(&scope)?;
        if !scope.admits(robot) {
            return Err(Error::FailedPrecondition(format!(
                "world {name:?} belongs to robots [{}], not {robot:?}",
                scope.robots().collect::<Vec<_>>().join(", ")
            )));
        }
        Ok(entry)
    }

    /// A new session id.
    pub(crate) fn next_session_id(&self) -> u64 {
        self.session_ids.fetch_add(1, Ordering::Relaxed) + 1
    }

    /// Claims a session slot, released when the guard drops.
    pub(crate) fn claim_session(self: &Arc<Self>) -> Result<SessionSlot, Error> {
        let max = self.config.limits.max_sessions;
        let r = self
            .sessions
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| {
                (n < max).then_some(n + 1)
            });
        match r {
            Ok(_) => Ok(SessionSlot(self.clone())),
            Err(n) => Err(Error::ResourceExhausted {
                limit: "sessions",
                max,
                requested: n + 1,
            }),
        }
    }

    /// Runs `work` on the compute pool, cancelled when the call's `grpc-timeout` passes, when
    /// the caller goes away and when the drain time after a shutdown request is over.
    pub(crate) async fn compute<T, F>(
        &self,
        metadata: &tonic::metadata::MetadataMap,
        work: F,
    ) -> Result<T, Error>
    where
        T: Send + 'static,
        F: FnOnce(&crate::cancel::Cancel) -> Result<T, Error> + Send + 'static,
    {
        let began = Instant::now();
        let mut cancel = self.drain.child();
        if let Some(d) = grpc_timeout(metadata) {
            // tonic enforces the same deadline around the handler and answers CANCELLED when
            // its timer wins; stopping a little earlier lets the caller hear DEADLINE_EXCEEDED.
            let margin = (d / 10).min(Duration::from_millis(20));
            cancel = cancel.with_deadline(began + d.saturating_sub(margin));
        }
        match self.compute.run(cancel, work).await {
            Err(Error::DeadlineExceeded { .. }) if self.drain.is_cancelled() => {
                Err(Error::Unavailable {
                    reason: format!(
                        "server shutting down: the call was stopped when the drain time of {:.1} s ran out; retry on another instance",
                        self.config.timeouts.drain.as_secs_f64()
                    ),
                    retry_after_ms: None,
                })
            }
            Err(Error::DeadlineExceeded { .. }) => Err(Error::DeadlineExceeded {
                elapsed_ms: began.elapsed().as_millis() as u64,
            }),
            r => r,
        }
    }

    /// Refuses a count past a limit.
    pub(crate) fn check_limit(
        &self,
        limit: &'static str,
        max: usize,
        requested: usize,
    ) -> Result<(), Error> {
        if requested > max {
            Err(Error::ResourceExhausted {
                limit,
                max,
                requested,
            })
        } else {
            Ok(())
        }
    }
}

/// An estimate of the memory one obstacle's geometry takes in the server, bytes: its points as
/// given (24 bytes each) plus the collision structures built on them (a hull's faces and
/// adjacency, a mesh's copy and bounding-volume tree), with a fixed part per obstacle.
pub(crate) fn geometry_bytes(shape: &crate::world::ObstacleShape) -> usize {
    use crate::world::ObstacleShape as S;
    const PER_OBSTACLE: usize = 512;
    PER_OBSTACLE
        + match shape {
            S::ConvexHull { points } => points.len().saturating_mul(160),
            S::TriMesh { vertices, indices } => vertices
                .len()
                .saturating_mul(48)
                .saturating_add(indices.len().saturating_mul(140)),
            // The points as given, sorted in world frame, and their share of the tree.
            S::PointCloud { points, .. } => points.len().saturating_mul(80),
            _ => 0,
        }
}

/// [`geometry_bytes`] of every obstacle of `w`.
pub(crate) fn world_bytes(w: &World) -> usize {
    w.scene()
        .obstacles()
        .map(|o| geometry_bytes(&o.shape))
        .fold(0, usize::saturating_add)
}

/// A stored world rebuilt through the same constructor as every other door, so it means what
/// it meant when it was acknowledged.
fn rebuild(stored: &store::StoredWorld) -> Result<World, Error> {
    let geometry = stored.geometry.clone().unwrap_or_default();
    let u = pb::UpdateWorldRequest {
        planes: geometry.planes,
        add_obstacles: geometry.obstacles,
        replace_planes: true,
        clear_obstacles: true,
        ..Default::default()
    };
    let mut w = World::new();
    // What was acknowledged is kept even if a limit was lowered since.
    convert::world_edit("", &u)?
        .apply(&mut w)
        .map_err(|e| convert::edit_error("", e, &u))?;
    Ok(w)
}

/// Freed buffers of up to this many bytes are kept by the allocator for reuse rather than
/// given back to the system (see [`keep_freed_memory`]).
pub const KEPT_ALLOCATION_BYTES: usize = 32 << 20;
/// Free memory at the top of one allocator heap beyond which it goes back to the system
/// (see [`keep_freed_memory`]).
pub const KEPT_FREE_BYTES: usize = 64 << 20;

/// Makes the process allocator keep the memory of large freed buffers for the next ones (glibc;
/// nothing elsewhere), for a server whose world updates allocate the same large buffers again
/// and again: a 10⁵-point cloud's replacement allocates buffers of megabytes (the request, its
/// points in two frames, the sort, the tree) and frees them, or the world they replace, a
/// moment later. By default glibc maps each buffer above an adaptive threshold afresh and hands
/// freed heap tops back to the system, so every page of every update was faulted in again:
/// 4.5–6.6 ms of kernel time an update, a third of its cost (README, "Performance"). Buffers
/// up to [`KEPT_ALLOCATION_BYTES`] now come from the heaps, and a heap keeps up to
/// [`KEPT_FREE_BYTES`] free at its top; the process stays near its peak (DeleteWorld still
/// trims explicitly). Process-wide: call once at start-up, before the runtime's threads exist
/// (`elbowroom serve` does).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets the allocator's parameters; called before other threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, KEPT_ALLOCATION_BYTES as libc::c_int);
        libc::mallopt(libc::M_TRIM_THRESHOLD, KEPT_FREE_BYTES as libc::c_int);
    }
}

/// Hands memory freed by a dropped world back to the system (glibc keeps large freed heaps in
/// its free lists otherwise, so the process stays at its peak after DeleteWorld).
pub(crate) fn release_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only walks the allocator's own free lists; it is thread-safe.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// The call's deadline from its `grpc-timeout` header (`<digits><unit>`, unit H M S m u n).
fn grpc_timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let v = metadata.get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// HTTP/2 connection flow-control window of the server, bytes (see [`Service::serve`]).
const CONNECTION_WINDOW: u32 = 32 << 20;

/// Rewrites the trailers-only answer of a call tonic refused before any handler ran (a unary
/// request, or a stream's first message) to the code the API promises:
///
/// - a message above the decoding limit is `OUT_OF_RANGE` in tonic; the API (like grpc-go and
///   grpc-core) reports it as `RESOURCE_EXHAUSTED`;
/// - a message that is not valid protobuf is `INTERNAL` in tonic; it is the client's fault, so
///   `INVALID_ARGUMENT` (the message already names the field that could not be decoded).
///
/// A Teleoperate session that receives either later ends its stream with the same code itself.
fn honest_refusals<B>(
    mut res: tonic::codegen::http::Response<B>,
) -> tonic::codegen::http::Response<B> {
    let h = res.headers_mut();
    let message = || {
        h.get("grpc-message")
            .and_then(|v| v.to_str().ok())
            // grpc-message is percent-encoded; tonic encodes spaces too.
            .map(|m| m.replace("%20", " "))
            .unwrap_or_default()
    };
    let code = match h.get("grpc-status").and_then(|v| v.to_str().ok()) {
        Some("11") if message().contains("message length too large") => {
            Some(tonic::Code::ResourceExhausted)
        }
        Some("13") if message().starts_with("failed to decode Protobuf message") => {
            Some(tonic::Code::InvalidArgument)
        }

        _ => None,
    };
    if let Some(code) = code {
        h.insert(
            "grpc-status",
            tonic::codegen::http::HeaderValue::from(code as i32),
        );
    }
    res
}

/// A claimed session slot; dropping it frees the slot.
#[derive(Debug)]
pub(crate) struct SessionSlot(Arc<State>);

impl Drop for SessionSlot {
    fn drop(&mut self) {
        self.0.sessions.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The elbowroom gRPC service: catalogue, worlds and sessions of one server.
#[derive(Debug, Clone)]
pub struct Service {
    state: Arc<State>,
}

impl Service {
    /// A service over `catalogue` with `config`, its worlds in memory only (lost when the
    /// process ends).
    pub fn new(catalogue: Catalogue, config: ServiceConfig) -> Self {
        Self::build(catalogue, config, None, Arc::new(LocalLeases::default()))
    }

    /// A service whose worlds live in `store`: what it holds is loaded now, and every change
    /// is durable in it before it is acknowledged.
    ///
    /// # Errors
    /// [`Error::Unavailable`] when the store cannot be read, [`Error::Internal`] naming a stored
    /// world that no longer builds.
    pub fn with_store(
        catalogue: Catalogue,
        config: ServiceConfig,
        store: Arc<dyn store::WorldStore>,
    ) -> Result<Self, Error> {
        Self::with_stores(catalogue, config, store, Arc::new(LocalLeases::default()))
    }

    /// A service whose worlds live in `store` and whose command leases live in `leases`: a
    /// fleet's servers share both (see [`shared`] and [`crate::access::shared_lease`]).
    ///
    /// # Errors
    /// As [`Service::with_store`].
    pub fn with_stores(
        catalogue: Catalogue,
        config: ServiceConfig,
        store: Arc<dyn store::WorldStore>,
        leases: Arc<dyn LeaseStore>,
    ) -> Result<Self, Error> {
        let snapshot = store.load().map_err(|e| Error::Unavailable {
            reason: e.to_string(),
            retry_after_ms: None,
        })?;
        let service = Self::build(catalogue, config, Some(store.clone()), leases);
        service.state.worlds.restore(snapshot, rebuild)?;
        // A shared store tells of every change, other servers' too; the watcher holds the
        // state weakly, so it stops once the service is gone.
        let state = Arc::downgrade(&service.state);
        store
            .watch(Box::new(move |heard| match state.upgrade() {
                Some(s) => {
                    s.worlds.apply_heard(heard, &rebuild);
                    true
                }
                None => false,
            }))
            .map_err(|e| Error::Unavailable {
                reason: e.to_string(),
                retry_after_ms: None,
            })?;
        Ok(service)
    }

    /// Whether a live world called `name` exists.
    pub fn has_world(&self, name: &str) -> bool {
        self.state.worlds.get(name).is_ok()
    }

    /// Where the worlds are kept: the store's location, or `None` in memory.
    pub fn store_location(&self) -> Option<String> {
        self.state.worlds.store_location()
    }

    fn build(
        catalogue: Catalogue,
        config: ServiceConfig,
        store: Option<Arc<dyn store::WorldStore>>,
        leases: Arc<dyn LeaseStore>,
    ) -> Self {
        let threads = match config.limits.compute_threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let compute = compute::ComputePool::new(
            threads,
            config.limits.compute_queue,
            config.limits.compute_idle,
        );
        Service {
            state: Arc::new(State {
                catalogue: Arc::new(catalogue),
                worlds: worlds::Worlds::new(config.limits.max_worlds, store),
                leases,
                sessions: AtomicUsize::new(0),
                session_ids: AtomicU64::new(0),
                empty: Arc::new(World::new()),
                shutting_down: tokio::sync::watch::Sender::new(false),
                compute,
                metrics: Arc::new(metrics::Metrics::new()),
                viewers: Arc::new(web::Viewers::default()),
                drain: crate::cancel::Cancel::new(),
                connections: Arc::new(tokio::sync::Semaphore::new(config.limits.max_connections)),
                config,
            }),
        }
    }

    /// Creates or replaces the named world (e.g. from the `serve` configuration), belonging to
    /// `robots` (none: every robot).
    ///
    /// # Errors
    /// [`Error::ResourceExhausted`] past the obstacle or world limits,
    /// [`Error::InvalidArgument`] for an empty name.
    pub fn put_world(&self, name: &str, world: World, robots: &[String]) -> Result<(), Error> {
        if name.is_empty() {
            return Err(Error::invalid("world", "must be a non-empty name"));
        }
        let limits = &self.state.config.limits;
        self.state.check_limit(
            "obstacles per world",
            limits.max_obstacles_per_world,
            world.scene().len(),
        )?;
        self.state.check_limit(
            "world geometry bytes (all worlds)",
            limits.max_world_bytes,
            self.state
                .worlds
                .bytes_except(name)
                .saturating_add(world_bytes(&world)),
        )?;
        for (i, r) in robots.iter().enumerate() {
            self.state.robot(r).map_err(|_| {
                Error::invalid(format!("robots[{i}]"), format!("unknown robot {r:?}"))
            })?;
        }
        let scope = WorldScope::new(robots.iter().cloned());
        self.state
            .worlds
            .put(name, Some(scope), |_| Ok(()), || Ok(world))?;
        Ok(())
    }

    /// Open client connections right now.
    pub fn connections(&self) -> usize {
        self.state.config.limits.max_connections - self.state.connections.available_permits()
    }

    /// Heavy requests running or waiting on the compute pool right now.
    pub fn computations(&self) -> usize {
        self.state.compute.busy()
    }

    /// Serves the Prometheus metrics (`GET /metrics`, text format) on `listener` until
    /// `shutdown` completes.
    ///
    /// # Errors
    /// An I/O error of the listener.
    pub async fn serve_metrics(
        &self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let me = self.clone();
        let app = axum::Router::new().route(
            "/metrics",
            axum::routing::get(move || {
                let me = me.clone();
                async move {
                    (
                        [(
                            axum::http::header::CONTENT_TYPE,
                            "text/plain; version=0.0.4; charset=utf-8",
                        )],
                        me.scrape(),
                    )
                }
            }),
        );
        axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
    }

    /// The metrics text, with the gauges read now.
    pub fn scrape(&self) -> String {
        let m = &self.state.metrics;
        m.sessions.set(self.sessions() as i64);
        m.connections.set(self.connections() as i64);
        m.compute_queue.set(self.computations() as i64);
        m.world_version.reset();
        for (name, version) in self.state.worlds.versions() {
            m.world_version
                .with_label_values(&[name.as_str()])
                .set(version as i64);
        }
        m.encode()
    }

    /// Open teleoperation sessions right now.
    pub fn sessions(&self) -> usize {
        self.state.sessions.load(Ordering::Acquire)
    }

    /// Serves every API service plus gRPC health and reflection on `listener` until `shutdown`
    /// completes, then drains: unary calls finish, each teleoperation session finishes the
    /// command in hand and ends its stream, and the call returns.
    ///
    /// # Errors
    /// A transport error of the server, or a bad reflection descriptor set.
    pub async fn serve(
        self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        self.serve_with_tls(listener, None, shutdown).await
    }

    /// [`Service::serve`], over TLS when `tls` is given (HTTP/2 negotiated by ALPN; plaintext
    /// clients fail their handshake).
    ///
    /// # Errors
    /// As [`Service::serve`], or a TLS identity rustls rejects.
    pub async fn serve_with_tls(
        self,
        listener: TcpListener,
        tls: Option<TlsIdentity>,
        shutdown: impl Future<Output = ()> + Send,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = tls {
            builder = builder
                .tls_config(tonic::transport::ServerTlsConfig::new().identity(tls.identity))?;
            tracing::info!("TLS on: clients must connect with https");
        }
        let max = self.state.config.limits.max_message_bytes;
        let (reporter, health) = tonic_health::server::health_reporter();
        reporter
            .set_serving::<pb::robots_server::RobotsServer<unary::Handlers>>()
            .await;
        reporter
            .set_serving::<pb::kinematics_server::KinematicsServer<unary::Handlers>>()
            .await;
        reporter
            .set_serving::<pb::redundancy_server::RedundancyServer<unary::Handlers>>()
            .await;
        reporter
            .set_serving::<pb::worlds_server::WorldsServer<unary::Handlers>>()
            .await;
        reporter
            .set_serving::<pb::teleop_server::TeleopServer<teleop::TeleopHandler>>()
            .await;
        // Both reflection versions: grpcurl before 1.9 and many other tools speak only v1alpha.
        let reflection = || {
            tonic_reflection::server::Builder::configure()
                .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(
                    tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET,
                )
                // Registered above, so that each version lists both.
                .include_reflection_service(false)
        };
        let on = self.state.config.reflection;
        let reflection_v1 = on.then(|| reflection().build_v1()).transpose()?;
        let reflection_v1alpha = on.then(|| reflection().build_v1alpha()).transpose()?;
        let timeouts = self.state.config.timeouts;
        let state = self.state.clone();
        // Accepted connections: at most `max_connections`, each closed after `idle_connection`
        // without a call in flight. Accept errors (e.g. out of file descriptors) skip one
        // connection, they do not stop the server.
        let registry = Arc::new(conn::Registry::default());
        let permits = self.state.connections.clone();
        let incoming = {
            use tokio_stream::StreamExt as _;
            let registry = registry.clone();
            let idle = timeouts.idle_connection;
            tokio_stream::wrappers::TcpListenerStream::new(listener).filter_map(move |r| match r {
                Ok(io) => {
                    let c = conn::Conn::accept(io, &permits, &registry, idle);
                    if c.is_none() {
                        tracing::warn!("connection limit reached: a new connection was closed");
                    }
                    c.map(Ok::<_, std::io::Error>)
                }
                Err(e) => {
                    tracing::warn!(error = %e, "accept failed");
                    None
                }
            })
        };
        let (requested_tx, requested_rx) = tokio::sync::oneshot::channel::<()>();
        let h = unary::Handlers(self.state.clone());
        let t = teleop::TeleopHandler(self.state.clone());
        macro_rules! limited {
            ($s:expr) => {
                $s.max_decoding_message_size(max)
                    .max_encoding_message_size(max)
            };
        }
        let server = builder
            // A dead peer (no FIN, no RST: a frozen or unplugged controller) is found by
            // its missing PING answers and its connection closed, which ends its sessions.
            .http2_keepalive_interval(Some(timeouts.keepalive_interval))
            .http2_keepalive_timeout(Some(timeouts.keepalive_timeout))
            // h2 sends GOAWAY(ENHANCE_YOUR_CALM, "too_many_data_frames") once the small DATA
            // frames buffered on a connection cost more than half its window (each frame under
            // 256 B counts as 256 B). Teleop commands are ~100 B, so a client running ahead of
            // its sessions on the default 64 KiB window lost every stream of its connection
            // after ~170 frames (found with bench-client, 32 streams at 1 kHz). A 32 MiB
            // connection window raises the budget to 16 MiB: ~100 000 buffered commands.
            .initial_connection_window_size(Some(CONNECTION_WINDOW))
            .layer(tower::util::MapResponseLayer::new(honest_refusals))
            .layer(calls::CallLayer {
                connections: registry.clone(),
                metrics: self.state.metrics.clone(),
            })
            .add_service(health)
            .add_optional_service(reflection_v1)
            .add_optional_service(reflection_v1alpha)
            .add_service(limited!(pb::robots_server::RobotsServer::new(h.clone())))
            .add_service(limited!(pb::kinematics_server::KinematicsServer::new(
                h.clone()
            )))
            .add_service(limited!(pb::redundancy_server::RedundancyServer::new(
                h.clone()
            )))
            .add_service(limited!(pb::worlds_server::WorldsServer::new(h)))
            .add_service(limited!(pb::teleop_server::TeleopServer::new(t)))
            .serve_with_incoming_shutdown(incoming, async move {
                shutdown.await;
                tracing::info!(
                    drain_s = timeouts.drain.as_secs_f64(),
                    "shutting down: no new connections; draining calls and sessions"
                );
                // Load balancers polling health stop sending new calls while we drain.
                reporter
                    .set_service_status("", tonic_health::ServingStatus::NotServing)
                    .await;
                let _ = requested_tx.send(());
            });
        tokio::pin!(server);
        let drain_over = async {
            if requested_rx.await.is_err() {
                std::future::pending::<()>().await;
            }
            tokio::time::sleep(timeouts.drain).await;
        };
        tokio::select! {
            r = &mut server => return r.map_err(Into::into),
            () = drain_over => {}
        }
        // The drain time is over: what is left ends with UNAVAILABLE (sessions on the watch,
        // computations through their tokens), and the connections close once it has been said.
        tracing::warn!("drain time over: ending the calls and sessions that are left");
        state.shutting_down.send_replace(true);
        state.drain.cancel();
        state.compute.close();
        match tokio::time::timeout(Duration::from_secs(2), &mut server).await {
            Ok(r) => r?,
            Err(_) => tracing::warn!("connections still open 2 s after the drain; closing them"),
        }
        Ok(())
    }
}
