//! The integration tests, one binary (ripgrep's and parry's layout).
//!
//! - `access`: world scopes, command leases, listings and tokens, over gRPC from a `serve.toml`.
//! - `fk_reference`: FK of the paper's arm against independently computed reference data.
//! - `ik_round_trip`: FK∘IK on every branch, for the presets and random SRS arms (proptest).
//! - `singularities`: the neighbourhoods of every singularity give finite, flagged answers.
//! - `cli`: the batch command line end to end.
//! - `conventions`: the iiwa presets' joints, limits and flange against a public description.
//! - `deploy`: the Kubernetes ConfigMap and Secret start a server that answers as the manifests
//!   say (health without a token, the robots with one).
//! - `doors`: a world means the same through every door (files, each RPC, a stream), and no
//!   `OK` over gRPC or from the CLI is unsafe by geometry computed in the test.
//! - `resolver`: the online resolver is safe (independent check), continuous, follows world
//!   changes, and reports every outcome honestly; the paper demo's rows are safe.
//! - `mesh_clearance`: mesh and point-cloud clearance against brute force over every triangle
//!   and point (proptest), inside closed meshes included.
//! - `metrics`: the Prometheus endpoint counts what a client sent.
//! - `path`: whole-path plans are feasible, rate limited and smoother than the online resolver.
//! - `store`: the durable world store across restarts and `kill -9`, through the binary.
//! - `store_interface`: one suite for the world-store interface against the embedded store and
//!   the shared (Redis) one, whose part skips with a printed reason without `redis-server`.
//! - `shared_leases`: command leases in the shared store between two servers: one holder at a
//!   time, take-over after the holder let go, and a holder without its store gives up first.
//! - `service`: the gRPC service through a real tonic client on `127.0.0.1:0`.
//! - `tracking`: the resolver's contract when the target runs ahead of the limits: every move
//!   exact, safe and within every limit, tracking only toward the target, holds released, and
//!   each refusal classified exactly.
//! - `web`: the live view's JSON over HTTP: tokens and scopes, snapshots equal to the replies.

mod util;

mod access;
mod cli;
mod conventions;
mod deploy;
mod doors;
mod fk_reference;
mod ik_round_trip;
mod mesh_clearance;
mod metrics;
mod path;
mod resolver;
mod robust;
mod service;
mod shared_leases;
mod singularities;
mod store;
mod store_interface;
mod tracking;
mod web;
