//! The gRPC service (`proto/elbowroom/v1/elbowroom.proto`): the only module that knows tonic and
//! prost.
//!
//! - [`pb`]: the generated messages and stubs.
//! - [`convert`]: validation of raw messages into library values, once, and conversions back.
//! - [`error`]: the service [`Error`] and its one mapping onto [`tonic::Status`].
//! - [`bench`](mod@bench): the `bench-client` load generator; [`config`]: the `serve` TOML file.
//! - `unary`: Robots, Kinematics, Redundancy and Worlds handlers; `teleop`: the bidi stream.
//!
//! The catalogue is immutable and shared through an [`Arc`]. Worlds are [`Arc`] snapshots held
//! in an [`ArcSwap`]: readers (every step of every session) load the current snapshot without a
//! lock; writers clone, change and swap it under a per-world mutex, bumping its version. A
//! teleoperation session owns its [`Resolver`](crate::redundancy::Resolver) inside the task that
//! serves it, so steps take no lock either.

pub mod bench;
pub mod config;
pub mod convert;
pub mod error;
pub mod pb;
pub mod store;
mod teleop;
mod unary;
mod worlds;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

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
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Limits {
    /// Concurrent teleoperation sessions.
    pub max_sessions: usize,
    /// Obstacles in one world.
    pub max_obstacles_per_world: usize,
    /// Waypoints of a PlanPath / ResolveBatch, configurations of a ForwardKinematics batch.
    pub max_path_length: usize,
    /// Largest encoded message, bytes (decoding and encoding).
    pub max_message_bytes: usize,
    /// Named worlds held by the server.
    pub max_worlds: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_sessions: 64,
            max_obstacles_per_world: 1024,
            max_path_length: 100_000,
            max_message_bytes: 16 << 20,
            max_worlds: 1024,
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
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            limits: Limits::default(),
            credentials: Credentials::default(),
            resolver: ResolverSettings::default(),
            reflection: true,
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
    /// Turns `true` when the server begins to shut down; sessions end their streams on it.
    pub(crate) shutting_down: tokio::sync::watch::Sender<bool>,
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
            robot = %d.robot,
            world = d.world.as_deref().unwrap_or(""),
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

/// HTTP/2 connection flow-control window of the server, bytes (see [`Service::serve`]).
const CONNECTION_WINDOW: u32 = 32 << 20;

/// tonic refuses a request message above the decoding limit with `OUT_OF_RANGE`; the API (like
/// grpc-go and grpc-core) reports it as `RESOURCE_EXHAUSTED`. This rewrites the trailers-only
/// answer of such a refusal (a unary call, or a stream's first message); a Teleoperate session
/// that receives one later ends its stream with `RESOURCE_EXHAUSTED` itself.
fn oversize_is_resource_exhausted<B>(
    mut res: tonic::codegen::http::Response<B>,
) -> tonic::codegen::http::Response<B> {
    let h = res.headers_mut();
    let oversize = h.get("grpc-status").is_some_and(|v| v == "11")
        && h.get("grpc-message")
            .and_then(|v| v.to_str().ok())
            // grpc-message is percent-encoded; tonic encodes spaces too.
            .is_some_and(|m| m.replace("%20", " ").contains("message length too large"));
    if oversize {
        let code = (tonic::Code::ResourceExhausted as i32).to_string();
        h.insert(
            "grpc-status",
            code.parse()
                .expect("a decimal number is a valid header value"),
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
        Self::build(catalogue, config, None)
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
        let snapshot = store
            .load()
            .map_err(|e| Error::Unavailable(e.to_string()))?;
        let service = Self::build(catalogue, config, Some(store));
        service.state.worlds.restore(snapshot, |stored| {
            let u = pb::UpdateWorldRequest {
                planes: stored.geometry.clone().unwrap_or_default().planes,
                add_obstacles: stored.geometry.clone().unwrap_or_default().obstacles,
                replace_planes: true,
                clear_obstacles: true,
                ..Default::default()
            };
            let mut w = World::new();
            // What was acknowledged is kept even if a limit was lowered since.
            unary::apply_update(&mut w, &u, usize::MAX, "")?;
            Ok(w)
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
    ) -> Self {
        Service {
            state: Arc::new(State {
                catalogue: Arc::new(catalogue),
                worlds: worlds::Worlds::new(config.limits.max_worlds, store),
                config,
                leases: Arc::new(LocalLeases::default()),
                sessions: AtomicUsize::new(0),
                session_ids: AtomicU64::new(0),
                empty: Arc::new(World::new()),
                shutting_down: tokio::sync::watch::Sender::new(false),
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
        let h = unary::Handlers(self.state.clone());
        let t = teleop::TeleopHandler(self.state.clone());
        macro_rules! limited {
            ($s:expr) => {
                $s.max_decoding_message_size(max)
                    .max_encoding_message_size(max)
            };
        }
        builder
            // h2 sends GOAWAY(ENHANCE_YOUR_CALM, "too_many_data_frames") once the small DATA
            // frames buffered on a connection cost more than half its window (each frame under
            // 256 B counts as 256 B). Teleop commands are ~100 B, so a client running ahead of
            // its sessions on the default 64 KiB window lost every stream of its connection
            // after ~170 frames (found with bench-client, 32 streams at 1 kHz). A 32 MiB
            // connection window raises the budget to 16 MiB: ~100 000 buffered commands.
            .initial_connection_window_size(Some(CONNECTION_WINDOW))
            .layer(tower::util::MapResponseLayer::new(
                oversize_is_resource_exhausted,
            ))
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
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                async move {
                    shutdown.await;
                    tracing::info!("shutting down: draining calls and sessions");
                    // Load balancers polling health stop sending new calls while we drain.
                    reporter
                        .set_service_status("", tonic_health::ServingStatus::NotServing)
                        .await;
                    self.state.shutting_down.send_replace(true);
                },
            )
            .await?;
        Ok(())
    }
}
