//! The Teleoperate bidi stream: one session per stream, owning its resolver.
//!
//! Commands are handled one at a time by the task that owns the session, so solutions leave in
//! command order, exactly one per command. A malformed command is answered with
//! `OUTCOME_INVALID_COMMAND` and leaves the session state untouched. When the client goes away
//! (its stream ends or errors, or the response channel closes) the task ends and frees the slot.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Translation3, UnitQuaternion};
use tokio::sync::mpsc;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::convert as cv;
use super::error::Error;
use super::pb;
use super::unary::{apply_update, positive_dt};
use super::{SESSION_TIMEOUT_RANGE, SessionSlot, State, WorldEntry};
use crate::access::lease::{AcquireError, Holder, Lease, Revoked};
use crate::access::{Permission, Principal, WorldAccess};
use crate::kinematics::forward_kinematics;
use crate::math::Pose;
use crate::redundancy::{Command, Resolver, ResolverSettings};
use crate::robot::CommandMode;
use crate::web::live::{Frame, LiveOutcome};
use crate::world::World;

/// The Teleop service.
#[derive(Debug, Clone)]
pub(crate) struct TeleopHandler(pub(crate) Arc<State>);

type Out = Result<pb::TeleopResponse, Status>;

/// A validated session start.
struct Start {
    id: u64,
    who: Principal,
    robot: String,
    world_name: String,
    world: Arc<WorldEntry>,
    settings: ResolverSettings,
    seed: Option<crate::math::JointVector>,
    /// The command lease of an exclusive robot.
    lease: Option<Lease>,
    /// Silence after which the session ends.
    timeout: Duration,
}

fn validate_start(state: &State, who: Principal, s: &pb::SessionStart) -> Result<Start, Error> {
    let m = state.robot(&s.robot)?;
    let world = if s.world.is_empty() {
        Arc::new(WorldEntry::private(World::new()))
    } else {
        state.world_entry_for(&who, &s.robot, &s.world)?
    };
    let settings = cv::settings(&state.config.resolver, s.options.as_ref())?;
    let seed = if s.seed.is_empty() {
        None
    } else {
        Some(cv::joints("start.seed", m, &s.seed)?)
    };
    let timeout = match s.session_timeout {
        None | Some(0.0) => state.config.timeouts.session_default,
        Some(t) => {
            let (lo, hi) = SESSION_TIMEOUT_RANGE;
            if !(lo..=hi).contains(&t) {
                return Err(Error::invalid(
                    "start.session_timeout",
                    format!("must be 0 (the server's default) or in {lo}..={hi} s, got {t}"),
                ));
            }
            Duration::from_secs_f64(t)
        }
    };
    Ok(Start {
        id: state.next_session_id(),
        who,
        timeout,
        robot: s.robot.clone(),
        world_name: s.world.clone(),
        world,
        settings,
        seed,
        lease: None,
    })
}

/// Takes the command lease of an exclusive robot for the session (taking it over when asked
/// and allowed); nothing for a shared robot.
async fn take_lease(state: &State, start: &mut Start, take_over: bool) -> Result<(), Error> {
    if state.catalogue.command_mode(&start.robot) != CommandMode::Exclusive {
        return Ok(());
    }
    if take_over {
        start
            .who
            .check(Permission::TakeOver, &start.robot)
            .map_err(|d| state.refused(d))?;
    }
    let holder = Holder {
        session: start.id,
        principal: start.who.name.clone(),
        since: Instant::now(),
    };
    // A shared store answers over the network and a take-over waits for the holder to let
    // go: off the runtime's threads.
    let (leases, robot) = (state.leases.clone(), start.robot.clone());
    let (previous, acquired) = tokio::task::spawn_blocking(move || {
        (
            leases.holder(&robot),
            leases.acquire(&robot, holder, take_over),
        )
    })
    .await
    .map_err(|e| Error::Internal(format!("lease task: {e}")))?;
    let lease = acquired.map_err(|e| match e {
        AcquireError::Held(held) => Error::FailedPrecondition(held.to_string()),
        e @ AcquireError::Unavailable { .. } => Error::Unavailable {
            reason: e.to_string(),
            retry_after_ms: None,
        },
    })?;
    if let Some(p) = previous.filter(|_| take_over) {
        tracing::info!(
            target: "audit",
            token = %start.who.name,
            robot = %start.robot,
            session = start.id,
            from_session = p.session,
            from_token = %p.principal,
            "command lease taken over"
        );
    }
    start.lease = Some(lease);
    Ok(())
}

#[tonic::async_trait]
impl pb::teleop_server::Teleop for TeleopHandler {
    type TeleoperateStream = Pin<Box<dyn Stream<Item = Out> + Send + 'static>>;

    async fn teleoperate(
        &self,
        request: Request<Streaming<pb::TeleopRequest>>,
    ) -> Result<Response<Self::TeleoperateStream>, Status> {
        let peer = request
            .remote_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|| "in-process".into());
        // Any valid token to open the stream; the robot scope is checked on `start`.
        let who = self.0.principal(request.metadata())?;
        let mut inbound = request.into_inner();
        let wait = self.0.config.timeouts.start_message;
        let mut stop = self.0.shutting_down.subscribe();
        let first = tokio::select! {
            m = tokio::time::timeout(wait, inbound.message()) => match m {
                Ok(m) => m.map_err(|e| super::error::receive_status(&e))?,
                Err(_) => {
                    return Err(Status::deadline_exceeded(format!(
                        "no `start` message within {:.3} s of opening the stream",
                        wait.as_secs_f64()
                    )));
                }
            },
            _ = stop.wait_for(|s| *s) => {
                return Err(Status::unavailable("server shutting down before the session started"));
            }
        };
        let first = first
            .ok_or_else(|| Error::invalid("start", "stream ended before the start message"))?;
        let Some(pb::teleop_request::Msg::Start(start)) = first.msg else {
            return Err(Error::invalid("start", "the first message must be `start`").into());
        };
        who.check(Permission::Command, &start.robot)
            .map_err(|d| self.0.refused(d))?;
        let take_over = start.take_over;
        let mut start = validate_start(&self.0, who, &start)?;
        let slot = self.0.claim_session()?;
        take_lease(&self.0, &mut start, take_over).await?;
        let id = start.id;
        let (tx, rx) = mpsc::channel(64);
        let state = self.0.clone();
        let last_word = tx.clone();
        supervise(
            tokio::spawn(run_session(state, start, inbound, tx, slot, peer)),
            last_word,
        );
        let mut response =
            Response::new(Box::pin(ReceiverStream::new(rx)) as Self::TeleoperateStream);
        response.metadata_mut().insert(
            "elbowroom-session-id",
            id.to_string()
                .parse()
                .expect("a decimal number is a valid header value"),
        );
        Ok(response)
    }
}

/// The twist integration documented on `Twist` in the proto: base-frame linear and angular
/// velocity, angular about the flange origin; a part left out is zero.
fn integrate_twist(current: &Pose, t: &pb::Twist, dt: f64) -> Result<Pose, Error> {
    let v = cv::vec3_or_zero("command.twist.linear", t.linear.as_ref())?;
    let w = cv::vec3_or_zero("command.twist.angular", t.angular.as_ref())?;
    let rotation = UnitQuaternion::from_scaled_axis(w * dt) * current.rotation;
    let translation = Translation3::from(current.translation.vector + v * dt);
    Ok(Pose::from_parts(translation, rotation))
}

async fn run_session(
    state: Arc<State>,
    mut start: Start,
    mut inbound: Streaming<pb::TeleopRequest>,
    tx: mpsc::Sender<Out>,
    slot: SessionSlot,
    peer: String,
) {
    let began = Instant::now();
    let catalogue = state.catalogue.clone();
    // The catalogue is immutable, so this is the model `validate_start` found.
    let Ok(model) = catalogue.get(&start.robot) else {
        let _ = tx
            .send(Err(
                Error::Internal("the session's robot is gone".into()).into()
            ))
            .await;
        return;
    };
    let mut resolver = match Resolver::new(model, start.settings.clone()) {
        Ok(r) => r,
        Err(e) => {
            let _ = tx.send(Err(Error::Internal(e.to_string()).into())).await;
            return;
        }
    };
    let mut target: Option<Pose> = None;
    if let Some(q) = &start.seed {
        resolver.seed(q, start.world.load().version());
        target = Some(forward_kinematics(model, q));
    }
    tracing::info!(
        robot = %start.robot,
        world = %start.world_name,
        session = start.id,
        token = %start.who.name,
        lease = start.lease.is_some(),
        %peer,
        "session start"
    );
    let mut lease = start.lease.take();
    let metrics = state.metrics.session(&start.robot);
    // The live view's cell, when a web endpoint is served; `frame` is the last one published.
    let watch = state
        .viewers
        .watch(start.id, &start.robot, &start.world_name, &start.world);
    let mut frame = Frame::default();
    let mut replies = 0u64;
    let mut taken_by: Option<Revoked> = None;
    let (mut commands, mut invalid) = (0u64, 0u64);
    let mut stop = state.shutting_down.subscribe();
    // Why a broken stream broke, for the one line that ends the session.
    let mut cause: Option<String> = None;
    // The heartbeat: re-armed whenever the session waits for the client again (no allocation).
    let silence = tokio::time::sleep(start.timeout);
    tokio::pin!(silence);
    let end_reason = loop {
        silence
            .as_mut()
            .reset(tokio::time::Instant::now() + start.timeout);
        let msg = tokio::select! {
            // In this order: a message that has arrived is heard even when the task is polled
            // late (a busy runtime) and the silence timer has run out meanwhile.
            biased;
            m = inbound.message() => m,
            () = tx.closed() => break "client gone",
            by = async {
                match lease.as_mut() {
                    Some(l) => l.revoked().await,
                    None => std::future::pending().await,
                }
            } => {
                taken_by = Some(by);
                break "lease taken over";
            }
            _ = stop.wait_for(|s| *s) => break "server shutdown",
            () = &mut silence => break "session timeout",
        };
        let msg = match msg {
            Ok(Some(m)) => m,
            Ok(None) => break "client closed",
            Err(e) if is_oversize(&e) => {
                // The decoder cannot resume after a refused frame, so the stream ends; with
                // RESOURCE_EXHAUSTED, as for an oversized first message or unary request.
                tracing::warn!(robot = %start.robot, %peer, status = %e.message(), "oversized message");
                let _ = tokio::time::timeout(
                    Duration::from_secs(1),
                    tx.send(Err(Status::resource_exhausted(e.message().to_owned()))),
                )
                .await;
                break "oversized message";
            }
            Err(e) => {
                // The status message already spells the error chain; its root cause alone says
                // what happened (typically the connection reset by a client that left).
                let mut root: &dyn std::error::Error = &e;
                while let Some(c) = root.source() {
                    root = c;
                }
                cause = Some(root.to_string());
                // Every message before this one has been answered; the stream cannot go on (the
                // decoder does not resume), so it ends with the reason: INVALID_ARGUMENT for a
                // message that is not valid protobuf, else the transport's own status (the
                // client may be gone, and then nobody reads it).
                let _ = tokio::time::timeout(
                    Duration::from_secs(1),
                    tx.send(Err(super::error::receive_status(&e))),
                )
                .await;
                break if super::error::is_decode_error(&e) {
                    "malformed message"
                } else {
                    "client error"
                };
            }
        };
        let reply = match msg.msg {
            Some(pb::teleop_request::Msg::Command(c)) => {
                commands += 1;
                replies += 1;
                let world = start.world.load();
                if start.world.is_deleted() {
                    metrics.reply(pb::Outcome::WorldDeleted as i32, None);
                    if let Some(w) = &watch {
                        frame = frame.unresolved(
                            LiveOutcome::WorldDeleted,
                            c.seq,
                            replies,
                            state.viewers.time(Instant::now()),
                            world.version(),
                        );
                        w.view().publish(&frame);
                    }
                    let reply = world_deleted(&start.world_name, c.seq, world.version());
                    if tx.send(Ok(reply)).await.is_err() {
                        break "client gone";
                    }
                    continue;
                }
                let began = Instant::now();
                let stepped = step(&mut resolver, &world, &mut target, &c);
                let took = began.elapsed();
                let sol = match stepped {
                    Ok((s, pose)) => {
                        let solution = cv::solution_out(model, &s);
                        metrics.reply(solution.outcome, Some(took));
                        if let Some(w) = &watch {
                            let t = state.viewers.time(began);
                            frame = Frame::resolved(model, &s, c.seq, replies, t);
                            w.view().publish(&frame);
                        }
                        pb::TeleopSolution {
                            seq: c.seq,
                            solution: Some(solution),
                            error: String::new(),
                            base_from_flange: Some(cv::pose_out(&pose)),
                        }
                    }
                    Err(e) => {
                        invalid += 1;
                        metrics.reply(pb::Outcome::InvalidCommand as i32, None);
                        if let Some(w) = &watch {
                            let t = state.viewers.time(began);
                            frame = frame.unresolved(
                                LiveOutcome::InvalidCommand,
                                c.seq,
                                replies,
                                t,
                                world.version(),
                            );
                            w.view().publish(&frame);
                        }
                        pb::TeleopSolution {
                            seq: c.seq,
                            solution: Some(pb::Solution {
                                outcome: pb::Outcome::InvalidCommand as i32,
                                diagnostics: Some(pb::Diagnostics {
                                    world_version: world.version(),
                                    ..Default::default()
                                }),
                                ..Default::default()
                            }),
                            error: e.to_string(),
                            base_from_flange: None,
                        }
                    }
                };
                pb::teleop_response::Msg::Solution(sol)
            }
            Some(pb::teleop_request::Msg::WorldUpdate(u)) => {
                // Building hulls and meshes grows with the update: on the compute pool (the
                // session waits, so its answers stay in order).
                let entry = start.world.clone();
                let (st, name, who) = (state.clone(), start.world_name.clone(), start.who.clone());
                let applied = state
                    .compute(&tonic::metadata::MetadataMap::new(), move |_| {
                        let check = st.world_check(&who, WorldAccess::Edit, &name);
                        let r = st.worlds.update_entry(
                            &entry,
                            &name,
                            // A session's private world is its own.
                            |scope| {
                                if name.is_empty() {
                                    Ok(())
                                } else {
                                    check(scope)
                                }
                            },
                            |w| apply_update(&st, &name, w, &u, "world_update."),
                        );
                        if let Ok(((), w)) = &r
                            && !name.is_empty()
                        {
                            super::unary::audit_world(&who, "world_update", &name, w.version());
                        }
                        r
                    })
                    .await;
                pb::teleop_response::Msg::WorldApplied(match applied {
                    Ok(((), w)) => pb::WorldApplied {
                        version: w.version(),
                        error: String::new(),
                    },
                    Err(e) => pb::WorldApplied {
                        version: 0,
                        error: e.to_string(),
                    },
                })
            }
            Some(pb::teleop_request::Msg::Start(_)) => {
                invalid += 1;
                invalid_without_seq("start: the session has already started")
            }
            None => {
                invalid += 1;
                invalid_without_seq("msg: is required")
            }
        };
        if tx
            .send(Ok(pb::TeleopResponse { msg: Some(reply) }))
            .await
            .is_err()
        {
            break "client gone";
        }
    };
    drop(lease);
    drop(watch);
    // The slot is free before the last word: a client that reads nothing cannot hold it.
    drop(slot);
    let last_word = match end_reason {
        "lease taken over" => taken_by.map(|by| match by {
            Revoked::TakenOver(_) => Status::aborted(format!(
                "the command lease of robot {:?} {by}; the robot now follows that session",
                start.robot
            )),
            Revoked::Lost(_) => Status::aborted(format!(
                "the command lease of robot {:?} {by}: this server stops commanding it and the robot holds its last commanded configuration; start a new session to continue",
                start.robot
            )),
        }),
        // A stream the server ends is never OK: the client must know no more answers come.
        "server shutdown" => Some(Status::unavailable(
            "server shutting down: the session is closed; the robot holds its last commanded configuration, reconnect to continue",
        )),
        "session timeout" => Some(Status::deadline_exceeded(format!(
            "session_timeout: nothing heard from the client for {:.3} s; the session is closed and its slot freed, the robot holds its last commanded configuration",
            start.timeout.as_secs_f64()
        ))),
        _ => None,
    };
    if let Some(status) = last_word {
        let _ = tokio::time::timeout(Duration::from_secs(1), tx.send(Err(status))).await;
    }
    tracing::info!(
        robot = %start.robot,
        session = start.id,
        %peer,
        commands,
        invalid,
        secs = began.elapsed().as_secs_f64(),
        reason = end_reason,
        cause = cause.as_deref().unwrap_or(""),
        "session end"
    );
}

/// The answer to a command on a deleted world: nothing resolved, the stale world unused.
fn world_deleted(world: &str, seq: u64, version: u64) -> pb::TeleopResponse {
    pb::TeleopResponse {
        msg: Some(pb::teleop_response::Msg::Solution(pb::TeleopSolution {
            seq,
            solution: Some(pb::Solution {
                outcome: pb::Outcome::WorldDeleted as i32,
                diagnostics: Some(pb::Diagnostics {
                    world_version: version,
                    ..Default::default()
                }),
                ..Default::default()
            }),
            error: format!(
                "world {} was deleted; put it again to go on",
                super::error::echo(world)
            ),
            base_from_flange: None,
        })),
    }
}

/// The answer to a message that is not a command: like a bad command's, so the client can match
/// it, but with no seq to echo.
fn invalid_without_seq(error: &str) -> pb::teleop_response::Msg {
    pb::teleop_response::Msg::Solution(pb::TeleopSolution {
        seq: 0,
        solution: Some(pb::Solution {
            outcome: pb::Outcome::InvalidCommand as i32,
            ..Default::default()
        }),
        error: error.into(),
        base_from_flange: None,
    })
}

/// Whether a receive error is tonic refusing a message above the decoding limit.
fn is_oversize(e: &Status) -> bool {
    e.code() == tonic::Code::OutOfRange && e.message().contains("message length too large")
}

/// Validates and resolves one command; the target pose is only advanced when it is valid.
fn step(
    resolver: &mut Resolver<'_>,
    world: &World,
    target: &mut Option<Pose>,
    c: &pb::TeleopCommand,
) -> Result<(crate::redundancy::Solution, Pose), Error> {
    use pb::teleop_command::Target;
    let dt = positive_dt("command.dt", c.dt)?;
    let preferred_alpha = c
        .preferred_alpha
        .map(|a| cv::finite("command.preferred_alpha", a))
        .transpose()?;
    let pose = match c.target.as_ref() {
        None => return Err(Error::invalid("command.target", "is required")),
        Some(Target::BaseFromFlange(p)) => cv::pose("command.base_from_flange", Some(p))?,
        Some(Target::Twist(t)) => {
            let current = target.as_ref().ok_or_else(|| {
                Error::invalid(
                    "command.twist",
                    "needs a current pose: send a pose first or seed the session",
                )
            })?;
            integrate_twist(current, t, dt)?
        }
    };
    let measured = cv::measured("command.measured", resolver.model(), &c.measured)?;
    let s = resolver
        .step(
            world,
            &Command {
                base_from_flange: pose,
                dt,
                preferred_alpha,
                measured,
            },
        )
        .map_err(|e| Error::invalid("command", e.to_string()))?;
    *target = Some(pose);
    Ok((s, pose))
}

/// Watches a session task: should it panic (a bug: no request reaches a panic by design), its
/// slot and lease are freed as it unwinds, and the stream ends with INTERNAL after the answers
/// already queued, rather than with a silent OK.
fn supervise<T: Send + 'static>(
    session: tokio::task::JoinHandle<()>,
    last_word: mpsc::Sender<Result<T, Status>>,
) {
    tokio::spawn(async move {
        if let Err(e) = session.await
            && e.is_panic()
        {
            tracing::error!("session task panicked");
            let _ = last_word
                .send(Err(Status::internal(
                    "internal error: the session failed; its last answer stands, start a new session",
                )))
                .await;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Catalogue;
    use crate::service::{Service, ServiceConfig};

    /// A session task that panics after answering once: the answer arrives, then INTERNAL, then
    /// the stream ends, and the session's slot is free again.
    #[tokio::test]
    async fn a_panicking_session_ends_its_stream_with_internal_and_frees_its_slot() {
        let service = Service::new(Catalogue::builtin(), ServiceConfig::default());
        let slot = service.state.claim_session().unwrap();
        assert_eq!(service.sessions(), 1);
        let (tx, mut rx) = mpsc::channel::<Result<u32, Status>>(4);
        let task = tokio::spawn({
            let tx = tx.clone();
            async move {
                let _slot = slot;
                tx.send(Ok(1)).await.unwrap();
                panic!("a bug in a session task");
            }
        });
        supervise(task, tx);
        assert_eq!(rx.recv().await.unwrap().unwrap(), 1);
        let end = rx.recv().await.unwrap().unwrap_err();
        assert_eq!(end.code(), tonic::Code::Internal, "{}", end.message());
        assert!(end.message().contains("start a new session"));
        assert!(rx.recv().await.is_none(), "the stream ends after INTERNAL");
        assert_eq!(service.sessions(), 0);
    }

    /// A session that ends normally gets no extra word: its stream just ends.
    #[tokio::test]
    async fn a_session_that_ends_normally_adds_nothing() {
        let (tx, mut rx) = mpsc::channel::<Result<u32, Status>>(4);
        let task = tokio::spawn({
            let tx = tx.clone();
            async move {
                tx.send(Ok(7)).await.unwrap();
            }
        });
        supervise(task, tx);
        assert_eq!(rx.recv().await.unwrap().unwrap(), 7);
        assert!(rx.recv().await.is_none());
    }
}
