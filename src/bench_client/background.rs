//! Heavy requests while the streams run (`bench-client --background`): the isolation scenario.
//!
//! Each worker repeats one heavy call on a connection of its own until the streams are done:
//! `plan_paths` workers send a PlanPath of `waypoints` waypoints (a slow line through the seed
//! pose, 10 ms apart), and, when `hull_points > 0`, one worker sends a PutWorld whose one obstacle
//! is the convex hull of `hull_points` points on a sphere (every point a vertex: the worst case
//! for hull construction). What counts is what the streams see meanwhile; each call's status and
//! duration is reported too.

use std::time::{Duration, Instant};

use tokio::sync::watch;
use tonic::transport::Channel;

use super::{BenchSettings, authed};
use crate::service::pb;

/// The background load.
#[derive(Debug, Clone, PartialEq)]
pub struct BackgroundLoad {
    /// Concurrent PlanPath callers.
    pub plan_paths: usize,
    /// Waypoints per PlanPath.
    pub waypoints: usize,
    /// Points of the PutWorld hull (0: no PutWorld caller).
    pub hull_points: usize,
    /// A deadline for each PlanPath (`grpc-timeout`), to see the server stop the work.
    pub deadline: Option<Duration>,
}

impl Default for BackgroundLoad {
    /// The scenario of the README: two 100 000-waypoint PlanPaths and a 100 000-point hull.
    fn default() -> Self {
        BackgroundLoad {
            plan_paths: 2,
            waypoints: 100_000,
            hull_points: 100_000,
            deadline: None,
        }
    }
}

/// One background call.
#[derive(Debug, Clone, PartialEq)]
pub struct CallReport {
    /// `PlanPath` or `PutWorld`.
    pub what: &'static str,
    /// `OK`, or the status code and message (`still running` when the streams ended first).
    pub status: String,
    /// Seconds from sending to the answer (or to the end of the streams).
    pub seconds: f64,
}

/// The running background workers.
pub struct Running {
    tasks: Vec<tokio::task::JoinHandle<Vec<CallReport>>>,
}

/// Builds the requests (outside the timed part) and starts the workers; they stop starting
/// calls once `stop` turns true, and a call still running then is abandoned (the server is
/// expected to stop its work).
///
/// # Errors
/// A failed forward-kinematics call for the path's start pose.
pub(super) async fn start(
    ch: Channel,
    s: &BenchSettings,
    load: &BackgroundLoad,
    p0: pb::Pose,
    stop: watch::Receiver<bool>,
) -> Result<Running, String> {
    let mut tasks = Vec::new();
    for _ in 0..load.plan_paths {
        let req = plan_request(&s.robot, p0, load.waypoints);
        let (ch, token, stop) = (ch.clone(), s.token.clone(), stop.clone());
        let deadline = load.deadline;
        tasks.push(tokio::spawn(repeat("PlanPath", stop, move || {
            let (mut c, req, token) = (
                pb::redundancy_client::RedundancyClient::new(ch.clone())
                    .max_decoding_message_size(usize::MAX)
                    .max_encoding_message_size(usize::MAX),
                req.clone(),
                token.clone(),
            );
            async move {
                let mut req = authed(req, &token);
                if let Some(d) = deadline {
                    req.set_timeout(d);
                }
                c.plan_path(req).await.map(|_| ())
            }
        })));
    }
    if load.hull_points > 0 {
        let req = hull_request(load.hull_points);
        let (ch, token, stop) = (ch.clone(), s.token.clone(), stop.clone());
        tasks.push(tokio::spawn(repeat("PutWorld", stop, move || {
            let (mut c, req, token) = (
                pb::worlds_client::WorldsClient::new(ch.clone())
                    .max_encoding_message_size(usize::MAX),
                req.clone(),
                token.clone(),
            );
            async move { c.put_world(authed(req, &token)).await.map(|_| ()) }
        })));
    }
    Ok(Running { tasks })
}

impl Running {
    /// The reports of every call, once each worker has seen the stop.
    pub(super) async fn finish(self) -> Vec<CallReport> {
        let mut out = Vec::new();
        for t in self.tasks {
            if let Ok(r) = t.await {
                out.extend(r);
            }
        }
        out
    }
}

/// Calls `call` back to back until `stop`; a call in flight when `stop` turns is dropped.
async fn repeat<F, Fut>(
    what: &'static str,
    mut stop: watch::Receiver<bool>,
    mut call: F,
) -> Vec<CallReport>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<(), tonic::Status>>,
{
    let mut out = Vec::new();
    while !*stop.borrow() {
        let began = Instant::now();
        let status = tokio::select! {
            r = call() => match r {
                Ok(()) => "OK".to_owned(),
                Err(e) => format!("{:?}: {}", e.code(), e.message()),
            },
            _ = stop.wait_for(|s| *s) => "still running".to_owned(),
        };
        let refused = status.starts_with("ResourceExhausted");
        out.push(CallReport {
            what,
            status,
            seconds: began.elapsed().as_secs_f64(),
        });
        if refused {
            // The server asked to come back later; do so, like a polite client.
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }
    out
}

/// A PlanPath along a slow line from `p0` (0.1 mm per 10 ms step, up and back).
fn plan_request(robot: &str, p0: pb::Pose, n: usize) -> pb::PlanPathRequest {
    let t = p0.translation.unwrap_or_default();
    pb::PlanPathRequest {
        robot: robot.to_owned(),
        waypoints: (0..n)
            .map(|i| {
                let k = (i % 2000) as f64;
                let z = if k < 1000.0 { k } else { 2000.0 - k };
                pb::PathPoint {
                    base_from_flange: Some(pb::Pose {
                        translation: Some(pb::Vec3 {
                            z: t.z + 1e-4 * z,
                            ..t
                        }),
                        ..p0
                    }),
                    dt: 0.01,
                    preferred_alpha: None,
                }
            })
            .collect(),
        ..Default::default()
    }
}

/// A PutWorld of one convex hull of `n` points on a 0.1 m sphere far from the arm.
fn hull_request(n: usize) -> pb::PutWorldRequest {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let points = (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            pb::Vec3 {
                x: 0.1 * r * a.cos(),
                y: 0.1 * r * a.sin(),
                z: 0.1 * z,
            }
        })
        .collect();
    pb::PutWorldRequest {
        world: "bench-background".into(),
        obstacles: vec![pb::Obstacle {
            name: "hull".into(),
            world_from_shape: Some(pb::Pose {
                translation: Some(pb::Vec3 {
                    x: 3.0,
                    y: 0.0,
                    z: 0.0,
                }),
                rotation: Some(pb::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            }),
            shape: Some(pb::obstacle::Shape::ConvexHull(pb::obstacle::ConvexHull {
                points,
                xyz: Vec::new(),
            })),
        }],
        ..Default::default()
    }
}

/// The background calls, grouped by kind and status, as summary lines.
pub(super) fn summary(calls: &[CallReport]) -> String {
    let mut groups: Vec<(&str, &str, usize, f64)> = Vec::new();
    for c in calls {
        // Group refusals and errors by code, not by their varying messages.
        let key = c.status.split(':').next().unwrap_or("");
        match groups.iter_mut().find(|g| g.0 == c.what && g.1 == key) {
            Some(g) => {
                g.2 += 1;
                g.3 = g.3.max(c.seconds);
            }
            None => groups.push((c.what, key, 1, c.seconds)),
        }
    }
    groups
        .iter()
        .map(|(what, status, n, max)| {
            format!("\nbackground {what}: {n} × {status} (longest {max:.2} s)")
        })
        .collect()
}
