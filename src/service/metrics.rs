//! Prometheus metrics of a server, served on their own address (`serve --metrics-addr`).
//!
//! Series (all prefixed `elbowroom_`):
//! - `rpc_seconds{method, code}`: histogram of each call's duration, from its request to the end
//!   of its response (for a Teleop stream: the whole session), by gRPC method path and status.
//! - `step_seconds{robot}`: histogram of one Teleop command's resolution time.
//! - `outcomes_total{robot, outcome}`: Teleop replies by outcome (`OUTCOME_OK`, …).
//! - `sessions`: open Teleop sessions; `connections`: open client connections;
//!   `compute_queue`: heavy requests running or waiting on the compute pool;
//!   `world_version{world}`: each live world's version. These are read when scraped.
//!
//! The per-command path only touches handles taken when its session starts: a histogram
//! observation and a counter increment, both atomic (no lock, no allocation).

use prometheus::{
    Histogram, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry,
};

use super::pb;

/// Buckets of the step-time histogram, seconds: 5 µs … 10 ms.
const STEP_BUCKETS: [f64; 12] = [
    5e-6, 10e-6, 20e-6, 40e-6, 60e-6, 100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3,
];

/// Buckets of the call-duration histogram, seconds: 50 µs … 60 s.
const RPC_BUCKETS: [f64; 14] = [
    50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 50e-3, 0.1, 0.5, 1.0, 10.0, 60.0,
];

/// The server's metrics.
#[derive(Debug, Clone)]
pub(crate) struct Metrics {
    registry: Registry,
    pub(super) rpc_seconds: HistogramVec,
    step_seconds: HistogramVec,
    outcomes: IntCounterVec,
    pub(crate) sessions: IntGauge,
    pub(crate) connections: IntGauge,
    pub(crate) compute_queue: IntGauge,
    pub(crate) world_version: IntGaugeVec,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// Every series, registered.
    pub(crate) fn new() -> Self {
        let registry =
            Registry::new_custom(Some("elbowroom".into()), None).expect("a static prefix is valid");
        let rpc_seconds = HistogramVec::new(
            HistogramOpts::new(
                "rpc_seconds",
                "Duration of each call, request to end of response (a stream: its session)",
            )
            .buckets(RPC_BUCKETS.to_vec()),
            &["method", "code"],
        )
        .expect("valid metric");
        let step_seconds = HistogramVec::new(
            HistogramOpts::new("step_seconds", "Time to resolve one Teleop command")
                .buckets(STEP_BUCKETS.to_vec()),
            &["robot"],
        )
        .expect("valid metric");
        let outcomes = IntCounterVec::new(
            Opts::new("outcomes_total", "Teleop replies by outcome"),
            &["robot", "outcome"],
        )
        .expect("valid metric");
        let sessions = IntGauge::new("sessions", "Open Teleop sessions").expect("valid metric");
        let connections =
            IntGauge::new("connections", "Open client connections").expect("valid metric");
        let compute_queue = IntGauge::new(
            "compute_queue",
            "Heavy requests running or waiting on the compute pool",
        )
        .expect("valid metric");
        let world_version = IntGaugeVec::new(
            Opts::new("world_version", "Version of each live world"),
            &["world"],
        )
        .expect("valid metric");
        for c in [
            Box::new(rpc_seconds.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(step_seconds.clone()),
            Box::new(outcomes.clone()),
            Box::new(sessions.clone()),
            Box::new(connections.clone()),
            Box::new(compute_queue.clone()),
            Box::new(world_version.clone()),
        ] {
            registry.register(c).expect("each series registered once");
        }
        Metrics {
            registry,
            rpc_seconds,
            step_seconds,
            outcomes,
            sessions,
            connections,
            compute_queue,
            world_version,
        }
    }

    /// The handles one session records into, taken once at its start.
    pub(crate) fn session(&self, robot: &str) -> SessionMetrics {
        let outcomes = (0..)
            .map_while(|i| pb::Outcome::try_from(i).ok())
            .map(|o| self.outcomes.with_label_values(&[robot, o.as_str_name()]))
            .collect();
        SessionMetrics {
            step: self.step_seconds.with_label_values(&[robot]),
            outcomes,
        }
    }

    /// The text exposition of every series.
    pub(crate) fn encode(&self) -> String {
        let mut out = String::new();
        prometheus::TextEncoder::new()
            .encode_utf8(&self.registry.gather(), &mut out)
            .expect("the text encoder writes to a String");
        out
    }
}

/// One session's handles.
#[derive(Debug, Clone)]
pub(crate) struct SessionMetrics {
    step: Histogram,
    outcomes: Vec<IntCounter>,
}

impl SessionMetrics {
    /// Records one reply: its outcome (a `pb::Outcome` value) and, when it was resolved, the
    /// time the resolution took.
    pub(crate) fn reply(&self, outcome: i32, step: Option<std::time::Duration>) {
        if let Some(c) = usize::try_from(outcome)
            .ok()
            .and_then(|i| self.outcomes.get(i))
        {
            c.inc();
        }
        if let Some(d) = step {
            self.step.observe(d.as_secs_f64());
        }
    }
}
