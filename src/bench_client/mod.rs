//! A load generator for the Teleoperate stream (`elbowroom bench-client`), for unary
//! `Resolve` calls (`--unary`), and heavy background requests during the streams
//! (`--background`, [`background`]). A client of the service, not part of it.
//!
//! N concurrent sessions each send pose commands at a fixed rate: the flange traces a circle of
//! radius `radius` (metres) in the base y–z plane around the pose of a seed configuration, one
//! revolution every `period` seconds. Each reply is matched to its command by `seq`; the round
//! trip time (RTT) is measured from just before the command is queued to when the reply arrives.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::service::pb;

pub mod background;
pub mod cloud;
pub mod viewers;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchSettings {
    /// `http://host:port`.
    pub endpoint: String,
    /// Robot name.
    pub robot: String,
    /// Seed configuration, robot convention, radians.
    pub seed: Vec<f64>,
    /// Concurrent streams.
    pub streams: usize,
    /// HTTP/2 connections the streams are spread over, round robin (1 ..= `streams`). One per
    /// stream is what separate robot controllers look like; 1 multiplexes every stream over a
    /// single connection, which one task on the server then serves.
    pub connections: usize,
    /// PEM certificate(s) to trust for a TLS server (`endpoint` must then be `https://`).
    pub tls_ca_pem: Option<String>,
    /// The name the server's certificate must carry, when it differs from the endpoint's host.
    pub tls_domain: Option<String>,
    /// Commands per second per stream.
    pub rate: f64,
    /// How long to send, seconds.
    pub seconds: f64,
    /// Circle radius, metres.
    pub radius: f64,
    /// Circle period, seconds.
    pub period: f64,
    /// Bearer token, if the server needs one.
    pub token: Option<String>,
    /// Heavy requests sent on their own connection while the streams run.
    pub background: Option<background::BackgroundLoad>,
    /// Live-view pollers while the streams run: how many, and the web address (`host:port`)
    /// they poll at 30 Hz each.
    pub viewers: Option<(usize, String)>,
    /// A point cloud replaced at sensor rate in the world the streams run on.
    pub cloud: Option<cloud::CloudLoad>,
}

/// What happened.
#[derive(Debug, Clone, Default)]
pub struct BenchReport {
    /// Commands sent.
    pub sent: u64,
    /// Replies received.
    pub received: u64,
    /// Commands with no reply by the end (sent − matched).
    pub missing: u64,
    /// Replies whose seq was not the next one expected on their stream.
    pub out_of_order: u64,
    /// Replies by outcome name.
    pub outcomes: HashMap<String, u64>,
    /// Sorted RTTs, seconds.
    pub rtts: Vec<f64>,
    /// Wall time from the first send to the last reply, seconds.
    pub elapsed: f64,
    /// Statuses that ended streams early, one per stream that failed.
    pub errors: Vec<String>,
    /// What the background requests did (empty without `--background`).
    pub background: Vec<background::CallReport>,
    /// What the live-view pollers did, and how many there were (`None` without `--viewers`).
    pub viewers: Option<(usize, viewers::ViewerReport)>,
    /// What the cloud updater did (`None` without `--cloud-points`).
    pub cloud: Option<(cloud::CloudLoad, cloud::CloudReport)>,
}

impl BenchReport {
    /// The `p`-quantile (0..=1) of the RTTs, seconds (NaN with none).
    pub fn quantile(&self, p: f64) -> f64 {
        if self.rtts.is_empty() {
            return f64::NAN;
        }
        let i = ((self.rtts.len() as f64 - 1.0) * p).round() as usize;
        self.rtts[i.min(self.rtts.len() - 1)]
    }

    /// A human-readable summary.
    pub fn summary(&self) -> String {
        let mut outcomes: Vec<_> = self.outcomes.iter().collect();
        outcomes.sort();
        format!(
            "sent {} received {} missing {} out_of_order {}\n\
             rtt p50 {:.1} us  p99 {:.1} us  p99.9 {:.1} us  max {:.1} us\n\
             throughput {:.0} replies/s over {:.2} s\noutcomes {:?}{}",
            self.sent,
            self.received,
            self.missing,
            self.out_of_order,
            self.quantile(0.5) * 1e6,
            self.quantile(0.99) * 1e6,
            self.quantile(0.999) * 1e6,
            self.rtts.last().copied().unwrap_or(f64::NAN) * 1e6,
            self.received as f64 / self.elapsed.max(1e-9),
            self.elapsed,
            outcomes,
            if self.errors.is_empty() {
                String::new()
            } else {
                format!("\nstream errors {:?}", self.errors)
            }
        ) + &background::summary(&self.background)
            + &self
                .viewers
                .as_ref()
                .map(|(n, r)| r.summary(*n))
                .unwrap_or_default()
            + &self
                .cloud
                .as_ref()
                .map(|(l, r)| r.summary(l))
                .unwrap_or_default()
    }
}

impl BenchReport {
    /// Adds one stream's or caller's counts to the run's.
    fn absorb(&mut self, r: BenchReport) {
        self.sent += r.sent;
        self.received += r.received;
        self.missing += r.missing;
        self.out_of_order += r.out_of_order;
        self.rtts.extend(r.rtts);
        self.errors.extend(r.errors);
        for (k, v) in r.outcomes {
            *self.outcomes.entry(k).or_default() += v;
        }
    }

    /// Counts a reply's outcome by name (`"?"` without one).
    fn count_outcome(&mut self, solution: Option<pb::Solution>) {
        let name = solution
            .and_then(|x| pb::Outcome::try_from(x.outcome).ok())
            .map(|o| o.as_str_name().to_owned())
            .unwrap_or_else(|| "?".into());
        *self.outcomes.entry(name).or_default() += 1;
    }
}

/// The `k`-th commanded pose, `k / rate` seconds in: `p0` moved along the circle of
/// `s.radius` in the base y–z plane, one revolution every `s.period` seconds.
fn circle_pose(s: &BenchSettings, p0: &pb::Pose, k: u64) -> pb::Pose {
    let phase = 2.0 * std::f64::consts::PI * (k as f64 / s.rate) / s.period;
    let t = p0.translation.unwrap_or_default();
    pb::Pose {
        translation: Some(pb::Vec3 {
            x: t.x,
            y: t.y + s.radius * phase.sin(),
            z: t.z + s.radius * (1.0 - phase.cos()),
        }),
        ..*p0
    }
}

fn authed<T>(msg: T, token: &Option<String>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    if let Some(t) = token
        && let Ok(v) = format!("Bearer {t}").parse()
    {
        r.metadata_mut().insert("authorization", v);
    }
    r
}

/// The server's endpoint, with TLS when a CA is given.
fn endpoint(s: &BenchSettings) -> Result<Endpoint, String> {
    let mut endpoint = Endpoint::from_shared(s.endpoint.clone()).map_err(|e| e.to_string())?;
    if let Some(pem) = &s.tls_ca_pem {
        let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
        if let Some(d) = &s.tls_domain {
            tls = tls.domain_name(d.clone());
        }
        endpoint = endpoint.tls_config(tls).map_err(|e| format!("tls: {e}"))?;
    }
    Ok(endpoint)
}

/// The connections of a run, and the flange pose of the seed (the circle's start).
async fn connect(s: &BenchSettings) -> Result<(Vec<Channel>, pb::Pose), String> {
    if !(1..=s.streams.max(1)).contains(&s.connections) {
        return Err(format!(
            "connections = {} must be in 1..={}",
            s.connections,
            s.streams.max(1)
        ));
    }
    let endpoint = endpoint(s)?;
    let mut channels = Vec::with_capacity(s.connections);
    for _ in 0..s.connections {
        channels.push(
            endpoint
                .connect()
                .await
                .map_err(|e| format!("connect {}: {e}", s.endpoint))?,
        );
    }
    let fk = pb::kinematics_client::KinematicsClient::new(channels[0].clone())
        .forward_kinematics(authed(
            pb::ForwardKinematicsRequest {
                robot: s.robot.clone(),
                configurations: vec![pb::Joints { q: s.seed.clone() }],
            },
            &s.token,
        ))
        .await
        .map_err(|e| e.message().to_owned())?
        .into_inner();
    let p0 = fk
        .results
        .first()
        .and_then(|r| r.base_from_flange)
        .ok_or("forward kinematics gave no pose")?;
    Ok((channels, p0))
}

/// Runs the benchmark.
///
/// # Errors
/// A connection error, or a refused session start (the status's message).
pub async fn run_bench(s: &BenchSettings) -> Result<BenchReport, String> {
    let (channels, p0) = connect(s).await?;
    // The cloud's world is put, and its updater's connection made, before anything starts: a
    // refusal then leaves nothing running. The updater, like the background load, is another
    // client on a connection of its own.
    let cloud_channel = match &s.cloud {
        Some(load) => {
            cloud::put(channels[0].clone(), s, load, p0).await?;
            Some(
                endpoint(s)?
                    .connect()
                    .await
                    .map_err(|e| format!("connect {}: {e}", s.endpoint))?,
            )
        }
        None => None,
    };
    // The background load starts first (on its own connection, like another client) and runs
    // until the streams are done.
    let (stop_background, stopped) = tokio::sync::watch::channel(false);
    let background = match &s.background {
        Some(load) => {
            let ch = endpoint(s)?
                .connect()
                .await
                .map_err(|e| format!("connect {}: {e}", s.endpoint))?;
            let started = background::start(ch, s, load, p0, stopped).await?;
            Some(started)
        }
        None => None,
    };
    let viewers = s.viewers.clone().map(|(n, addr)| {
        let stopped = stop_background.subscribe();
        (
            n,
            tokio::spawn(viewers::run(addr, n, s.token.clone(), stopped)),
        )
    });
    let cloud = s.cloud.zip(cloud_channel).map(|(load, ch)| {
        let stopped = stop_background.subscribe();
        (
            load,
            tokio::spawn(cloud::run(ch, s.token.clone(), load, p0, stopped)),
        )
    });
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..s.streams {
        let ch = channels[i % channels.len()].clone();
        tasks.push(tokio::spawn(one_stream(ch, s.clone(), p0)));
    }
    let mut report = BenchReport::default();
    for t in tasks {
        report.absorb(t.await.map_err(|e| e.to_string())??);
    }
    report.elapsed = t0.elapsed().as_secs_f64();
    let _ = stop_background.send(true);
    if let Some(b) = background {
        report.background = b.finish().await;
    }
    if let Some((n, v)) = viewers {
        report.viewers = Some((n, v.await.map_err(|e| e.to_string())?));
    }
    if let Some((load, c)) = cloud {
        report.cloud = Some((load, c.await.map_err(|e| e.to_string())?));
    }
    report.rtts.sort_by(f64::total_cmp);
    Ok(report)
}

async fn one_stream(ch: Channel, s: BenchSettings, p0: pb::Pose) -> Result<BenchReport, String> {
    let (tx, rx) = mpsc::channel(1024);
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Start(pb::SessionStart {
            robot: s.robot.clone(),
            world: if s.cloud.is_some() {
                cloud::WORLD.into()
            } else {
                String::new()
            },
            options: None,
            seed: s.seed.clone(),
            ..Default::default()
        })),
    })
    .await
    .map_err(|e| e.to_string())?;
    let mut request = authed(ReceiverStream::new(rx), &s.token);
    // The robot in a header, for a proxy that routes a robot's streams to one server.
    if let Ok(v) = s.robot.parse() {
        request.metadata_mut().insert("elbowroom-robot", v);
    }
    let mut inbound = pb::teleop_client::TeleopClient::new(ch)
        .teleoperate(request)
        .await
        .map_err(|e| e.message().to_owned())?
        .into_inner();
    let sent_at: Arc<Mutex<HashMap<u64, Instant>>> = Arc::default();
    let sender = {
        let sent_at = sent_at.clone();
        let s = s.clone();
        tokio::spawn(async move {
            let dt = 1.0 / s.rate;
            let n = (s.seconds * s.rate).round() as u64;
            let mut tick = tokio::time::interval(Duration::from_secs_f64(dt));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            for seq in 0..n {
                tick.tick().await;
                let p = circle_pose(&s, &p0, seq);
                let cmd = pb::TeleopRequest {
                    msg: Some(pb::teleop_request::Msg::Command(pb::TeleopCommand {
                        seq,
                        target: Some(pb::teleop_command::Target::BaseFromFlange(p)),
                        dt,
                        preferred_alpha: None,
                        measured: Vec::new(),
                    })),
                };
                sent_at
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .insert(seq, Instant::now());
                if tx.send(cmd).await.is_err() {
                    return seq;
                }
            }
            // Dropping `tx` half-closes the stream; the server answers what it has, then ends.
            n
        })
    };
    let mut r = BenchReport::default();
    let mut expected = 0u64;
    loop {
        let msg = match inbound.message().await {
            Ok(Some(m)) => m,
            Ok(None) => break,
            Err(e) => {
                r.errors.push(format!("{:?}: {}", e.code(), e.message()));
                break;
            }
        };
        let Some(pb::teleop_response::Msg::Solution(sol)) = msg.msg else {
            continue;
        };
        let now = Instant::now();
        r.received += 1;
        if sol.seq != expected {
            r.out_of_order += 1;
        }
        expected = sol.seq + 1;
        if let Some(t) = sent_at
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&sol.seq)
        {
            r.rtts.push((now - t).as_secs_f64());
        }
        r.count_outcome(sol.solution);
    }
    r.sent = sender.await.map_err(|e| e.to_string())?;
    r.missing = sent_at.lock().unwrap_or_else(|e| e.into_inner()).len() as u64;
    Ok(r)
}

/// Unary throughput: `s.streams` concurrent callers (spread over `s.connections` connections)
/// each call `Resolve` back to back for `s.seconds`, chaining the returned state, on the same
/// circle as the stream benchmark (one point per call, `1 / s.rate` seconds apart). `rate` only
/// sets the commanded `dt` and the step along the circle; calls are not paced. In the report,
/// `sent` counts calls, `received` answers, `errors` failed calls' statuses (first 10).
///
/// # Errors
/// A connection error, or a failed first forward-kinematics call.
pub async fn run_unary_bench(s: &BenchSettings) -> Result<BenchReport, String> {
    let (channels, p0) = connect(s).await?;
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs_f64(s.seconds);
    let mut tasks = Vec::new();
    for i in 0..s.streams {
        let ch = channels[i % channels.len()].clone();
        let s = s.clone();
        tasks.push(tokio::spawn(async move {
            let mut client = pb::redundancy_client::RedundancyClient::new(ch);
            let mut r = BenchReport::default();
            let mut state = None;
            let dt = 1.0 / s.rate;
            let mut k = 0u64;
            while Instant::now() < deadline {
                let p = circle_pose(&s, &p0, k);
                k += 1;
                let req = pb::ResolveRequest {
                    robot: s.robot.clone(),
                    base_from_flange: Some(p),
                    dt,
                    preferred_alpha: None,
                    state: state.clone(),
                    world: String::new(),
                    options: None,
                    measured: Vec::new(),
                };
                r.sent += 1;
                let started = Instant::now();
                match client.resolve(authed(req, &s.token)).await {
                    Ok(res) => {
                        r.rtts.push(started.elapsed().as_secs_f64());
                        r.received += 1;
                        let res = res.into_inner();
                        r.count_outcome(res.solution);
                        if res.state.is_some() {
                            state = res.state;
                        }
                    }
                    Err(e) => {
                        if r.errors.len() < 10 {
                            r.errors.push(format!("{:?}: {}", e.code(), e.message()));
                        }
                    }
                }
            }
            r
        }));
    }
    let mut report = BenchReport::default();
    for t in tasks {
        report.absorb(t.await.map_err(|e| e.to_string())?);
    }
    report.missing = report.sent - report.received;
    report.elapsed = t0.elapsed().as_secs_f64();
    report.rtts.sort_by(f64::total_cmp);
    Ok(report)
}
