//! A point cloud replaced at sensor rate while the streams run on its world
//! (`bench-client --cloud-points N --cloud-rate HZ`): what a depth camera feeding the server
//! looks like.
//!
//! Before the streams start, the world [`WORLD`] is put with one `point_cloud` obstacle named
//! [`OBSTACLE`]: `points` points on a vertical square 0.8 m wide, [`BEHIND`] behind the seed's
//! flange (−x of the world frame) from its height down, 5 mm balls: beside the links of an arm
//! leaning forward and in their influence, so every step computes its clearance. The
//! streams are then started on that world, and one caller on a connection of its own replaces
//! the cloud by name (`UpdateWorld.replace_obstacles`) `rate` times a second with a wave that
//! moves across it, each message built before its call is timed. What counts is what the
//! streams see meanwhile; each update's duration and the world version reached are reported.
//! The points go packed (`PointCloud.xyz`) unless the load says `vec3` (one `Vec3` message a
//! point), so that both encodings can be measured side by side.

use std::time::{Duration, Instant};

use tokio::sync::watch;
use tonic::transport::Channel;

use super::{BenchSettings, authed};
use crate::math::Pose;
use crate::service::{convert, pb};

/// The world the streams run on.
pub const WORLD: &str = "bench-cloud";
/// The cloud's obstacle name.
pub const OBSTACLE: &str = "depth-camera";
/// How far behind the seed's flange (along −x of the world frame) the cloud stands, metres.
pub const BEHIND: f64 = 0.25;
/// The ball radius of every point, metres.
pub const RADIUS: f64 = 0.005;
/// The side of the square the points cover, metres.
pub const SIDE: f64 = 0.8;

/// The sensor load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudLoad {
    /// Points per cloud.
    pub points: usize,
    /// Replacements per second.
    pub rate: f64,
    /// How the points are written in the messages.
    pub encoding: CloudEncoding,
}

/// How a cloud's points are written in `Obstacle.PointCloud`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CloudEncoding {
    /// One `Vec3` message a point (`points`).
    Vec3,
    /// Packed coordinates (`xyz`: x0, y0, z0, x1, …).
    #[default]
    Packed,
}

impl CloudEncoding {
    /// The name on the command line (`vec3`, `packed`).
    pub fn name(self) -> &'static str {
        match self {
            CloudEncoding::Vec3 => "vec3",
            CloudEncoding::Packed => "packed",
        }
    }
}

/// What the updater did.
#[derive(Debug, Clone, Default)]
pub struct CloudReport {
    /// Updates answered OK.
    pub updates: u64,
    /// Updates refused or failed, with the first reason.
    pub failed: u64,
    /// The first failure.
    pub first_error: Option<String>,
    /// Sorted durations of the answered updates, seconds.
    pub durations: Vec<f64>,
    /// The world version after the last update.
    pub last_version: u64,
    /// Seconds the updater ran.
    pub seconds: f64,
}

impl CloudReport {
    /// One line for the summary.
    pub fn summary(&self, load: &CloudLoad) -> String {
        let q = |p: f64| {
            if self.durations.is_empty() {
                return f64::NAN;
            }
            let i = ((self.durations.len() as f64 - 1.0) * p).round() as usize;
            self.durations[i] * 1e3
        };
        format!(
            "\ncloud {} points ({}) at {} Hz: {} updates ({:.1}/s), {} failed{}, update p50 {:.1} ms p99 {:.1} ms, world version {}",
            load.points,
            load.encoding.name(),
            load.rate,
            self.updates,
            self.updates as f64 / self.seconds.max(1e-9),
            self.failed,
            self.first_error
                .as_deref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default(),
            q(0.5),
            q(0.99),
            self.last_version,
        )
    }
}

/// The cloud of update `k`: a grid over the square with a 1 cm wave (along x) whose phase moves
/// with `k`, its points written as `encoding` says (the same numbers either way).
pub fn cloud(p0: &pb::Pose, load: &CloudLoad, k: u64) -> pb::Obstacle {
    let t = p0.translation.unwrap_or_default();
    let n = (load.points as f64).sqrt().ceil().max(1.0) as usize;
    let phase = k as f64 * 0.3;
    let point = |i: usize| {
        let (u, v) = ((i % n) as f64 / n as f64, (i / n) as f64 / n as f64);
        [
            t.x - BEHIND + 0.01 * (10.0 * u + phase).sin(),
            t.y + SIDE * (u - 0.5),
            t.z - SIDE * v,
        ]
    };
    let (points, xyz) = match load.encoding {
        CloudEncoding::Vec3 => (
            (0..load.points)
                .map(|i| {
                    let [x, y, z] = point(i);
                    pb::Vec3 { x, y, z }
                })
                .collect(),
            Vec::new(),
        ),
        CloudEncoding::Packed => (Vec::new(), (0..load.points).flat_map(point).collect()),
    };
    pb::Obstacle {
        name: OBSTACLE.into(),
        // The points are world coordinates already.
        world_from_shape: Some(convert::pose_out(&Pose::identity())),
        shape: Some(pb::obstacle::Shape::PointCloud(pb::obstacle::PointCloud {
            points,
            radius: RADIUS,
            xyz,
        })),
    }
}

/// Puts [`WORLD`] with the first cloud.
///
/// # Errors
/// The status of a refused PutWorld.
pub(super) async fn put(
    ch: Channel,
    s: &BenchSettings,
    load: &CloudLoad,
    p0: pb::Pose,
) -> Result<(), String> {
    pb::worlds_client::WorldsClient::new(ch)
        .max_decoding_message_size(usize::MAX)
        .put_world(authed(
            pb::PutWorldRequest {
                world: WORLD.into(),
                planes: vec![],
                obstacles: vec![cloud(&p0, load, 0)],
                robots: vec![],
            },
            &s.token,
        ))
        .await
        .map(drop)
        .map_err(|e| format!("PutWorld {WORLD}: {}", e.message()))
}

/// Replaces the cloud `load.rate` times a second until `stop` turns true.
pub(super) async fn run(
    ch: Channel,
    token: Option<String>,
    load: CloudLoad,
    p0: pb::Pose,
    mut stop: watch::Receiver<bool>,
) -> CloudReport {
    let mut client = pb::worlds_client::WorldsClient::new(ch).max_decoding_message_size(usize::MAX);
    let mut report = CloudReport::default();
    let period = Duration::from_secs_f64(1.0 / load.rate.max(1e-3));
    let t0 = Instant::now();
    let mut next = tokio::time::Instant::now();
    for k in 1u64.. {
        if *stop.borrow() {
            break;
        }
        let req = pb::UpdateWorldRequest {
            world: WORLD.into(),
            replace_obstacles: vec![cloud(&p0, &load, k)],
            ..Default::default()
        };
        let sent = Instant::now();
        match client.update_world(authed(req, &token)).await {
            Ok(r) => {
                report.updates += 1;
                report.durations.push(sent.elapsed().as_secs_f64());
                report.last_version = r.into_inner().version;
            }
            Err(e) => {
                report.failed += 1;
                report
                    .first_error
                    .get_or_insert_with(|| format!("{:?}: {}", e.code(), e.message()));
            }
        }
        next += period;
        tokio::select! {
            () = tokio::time::sleep_until(next) => {}
            _ = stop.changed() => {}
        }
    }
    report.seconds = t0.elapsed().as_secs_f64();
    report.durations.sort_by(f64::total_cmp);
    report
}
