//! The live view over HTTP (`serve --web-addr`): the page, and the JSON it polls.
//!
//! Routes (all `GET`):
//! - `/`, `/view.js`, `/view.css`: the page (no token needed: it holds no data).
//! - `/api/robots`: the robots the token may `use`, with their geometry.
//! - `/api/live`: every open session on those robots with its latest snapshot.
//! - `/api/sessions/{id}/world`: that session's world (named or private), planes and obstacles.
//!
//! The API takes the gRPC API's tokens (`authorization: Bearer <token>`), read-only: `use` on a
//! robot shows its sessions, and a token without it sees none of them. With no tokens
//! configured it is open, like the gRPC API. Refusals: 401 for a missing, malformed or unknown
//! token, 403 for a session of a robot the token may not use, 404 for no such session.
//!
//! Sessions register when they start (a lock, once per session) and publish each reply to their
//! own [`LiveView`] (no lock, no allocation); this side reads the views when asked, which the
//! page does at most 30 times a second.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::extract::{Path, State as AxumState};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};
use tokio::net::TcpListener;

use super::{Service, State, WorldEntry};
use crate::access::{Permission, Principal};
use crate::web::live::LiveView;
use crate::web::{page, scene};

/// One watched session.
#[derive(Debug)]
pub(crate) struct Watched {
    /// The session id (as in the `elbowroom-session-id` header).
    pub(crate) id: u64,
    pub(crate) robot: String,
    /// The world's name, `""` for the session's private world.
    pub(crate) world_name: String,
    pub(crate) world: Arc<WorldEntry>,
    /// Written by the session only.
    pub(crate) view: LiveView,
}

/// The sessions viewers may watch; empty and unused until a web endpoint is served.
#[derive(Debug)]
pub(crate) struct Viewers {
    enabled: AtomicBool,
    /// Frame times count from here.
    epoch: Instant,
    sessions: Mutex<Vec<Arc<Watched>>>,
}

impl Default for Viewers {
    fn default() -> Self {
        Viewers {
            enabled: AtomicBool::new(false),
            epoch: Instant::now(),
            sessions: Mutex::new(Vec::new()),
        }
    }
}

impl Viewers {
    /// Registers a starting session, when a web endpoint is served; it is unlisted when the
    /// guard drops.
    pub(crate) fn watch(
        self: &Arc<Self>,
        id: u64,
        robot: &str,
        world_name: &str,
        world: &Arc<WorldEntry>,
    ) -> Option<WatchGuard> {
        if !self.enabled.load(Ordering::Acquire) {
            return None;
        }
        let w = Arc::new(Watched {
            id,
            robot: robot.to_owned(),
            world_name: world_name.to_owned(),
            world: world.clone(),
            view: LiveView::new(),
        });
        self.lock().push(w.clone());
        Some(WatchGuard {
            viewers: self.clone(),
            watched: w,
        })
    }

    /// Seconds since the registry started, the time axis of every frame.
    pub(crate) fn time(&self, at: Instant) -> f64 {
        at.saturating_duration_since(self.epoch).as_secs_f64()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Arc<Watched>>> {
        // A panic while holding it cannot leave the list half-changed (push and retain).
        self.sessions
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn list(&self) -> Vec<Arc<Watched>> {
        self.lock().clone()
    }
}

/// A registered session; dropping it unlists the session.
#[derive(Debug)]
pub(crate) struct WatchGuard {
    viewers: Arc<Viewers>,
    watched: Arc<Watched>,
}

impl WatchGuard {
    /// The session's cell.
    pub(crate) fn view(&self) -> &LiveView {
        &self.watched.view
    }
}

impl Drop for WatchGuard {
    fn drop(&mut self) {
        let me = &self.watched;
        self.viewers.lock().retain(|w| !Arc::ptr_eq(w, me));
    }
}

/// A refusal as the API answers it: a status and `{"error": "..."}`.
struct Refusal(StatusCode, String);

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        let body = json!({ "error": self.1 }).to_string();
        let mut r = (self.0, [(header::CONTENT_TYPE, "application/json")], body).into_response();
        if self.0 == StatusCode::UNAUTHORIZED {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        r
    }
}

fn caller(state: &State, headers: &HeaderMap) -> Result<Principal, Refusal> {
    let h = headers.get(header::AUTHORIZATION).map(|v| v.as_bytes());
    state.config.credentials.authenticate(h).map_err(|e| {
        tracing::info!(target: "audit", refused = %e, "unauthenticated web request");
        Refusal(StatusCode::UNAUTHORIZED, e.to_string())
    })
}

/// JSON that no cache keeps: every poll must see the latest state.
fn fresh(v: Value) -> Response {
    (
        [
            (header::CONTENT_TYPE, "application/json"),
            (header::CACHE_CONTROL, "no-store"),
        ],
        v.to_string(),
    )
        .into_response()
}

type Shared = AxumState<Arc<State>>;

async fn robots(AxumState(state): Shared, headers: HeaderMap) -> Result<Response, Refusal> {
    let who = caller(&state, &headers)?;
    let list: Vec<Value> = state
        .catalogue
        .robots()
        .iter()
        .filter(|m| who.may(Permission::Use, m.name()))
        .map(scene::robot_json)
        .collect();
    Ok(fresh(json!({ "robots": list })))
}

async fn live(AxumState(state): Shared, headers: HeaderMap) -> Result<Response, Refusal> {
    let who = caller(&state, &headers)?;
    let sessions: Vec<Value> = state
        .viewers
        .list()
        .iter()
        .filter(|w| who.may(Permission::Use, &w.robot))
        .map(|w| {
            let world = w.world.load();
            let frame = w.view.read().map(|f| scene::frame_json(&f, Some(&world)));
            json!({
                "id": w.id,
                "robot": w.robot,
                "world": w.world_name,
                "world_version": world.version(),
                "world_deleted": w.world.is_deleted(),
                "frame": frame,
            })
        })
        .collect();
    Ok(fresh(json!({
        "time": state.viewers.time(Instant::now()),
        "sessions": sessions,
    })))
}

async fn session_world(
    AxumState(state): Shared,
    Path(id): Path<u64>,
    headers: HeaderMap,
) -> Result<Response, Refusal> {
    let who = caller(&state, &headers)?;
    let Some(w) = state.viewers.list().into_iter().find(|w| w.id == id) else {
        return Err(Refusal(
            StatusCode::NOT_FOUND,
            format!("no open session {id}"),
        ));
    };
    if let Err(d) = who.check(Permission::Use, &w.robot) {
        let _ = state.refused(d.clone());
        return Err(Refusal(StatusCode::FORBIDDEN, d.to_string()));
    }
    let world = w.world.load();
    Ok(fresh(scene::world_json(&w.world_name, &world)))
}

fn asset(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

impl Service {
    /// Serves the live view (the page and its JSON, see `service::web`) on `listener` until
    /// `shutdown` completes. From this call on, sessions that start publish their replies
    /// for it.
    ///
    /// # Errors
    /// An I/O error of the listener.
    pub async fn serve_web(
        &self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        self.enable_web();
        let app = axum::Router::new()
            .route(
                "/",
                axum::routing::get(|| async {
                    asset("text/html; charset=utf-8", page::INDEX_HTML)
                }),
            )
            .route(
                "/view.js",
                axum::routing::get(|| async {
                    asset("text/javascript; charset=utf-8", page::VIEW_JS)
                }),
            )
            .route(
                "/view.css",
                axum::routing::get(|| async { asset("text/css; charset=utf-8", page::VIEW_CSS) }),
            )
            .route("/api/robots", axum::routing::get(robots))
            .route("/api/live", axum::routing::get(live))
            .route(
                "/api/sessions/{id}/world",
                axum::routing::get(session_world),
            )
            .with_state(self.state.clone());
        axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
    }

    /// Makes sessions that start from now on publish their replies for the live view (what
    /// [`Service::serve_web`] does first; sessions already open stay unwatched).
    pub fn enable_web(&self) {
        self.state.viewers.enabled.store(true, Ordering::Release);
    }
}
