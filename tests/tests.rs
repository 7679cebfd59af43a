//! The integration tests, one binary (ripgrep's and parry's layout).
//!
//! - `fk_reference`: FK of the paper's arm against independently computed reference data.
//! - `ik_round_trip`: FK∘IK on every branch, for the presets and random SRS arms (proptest).
//! - `singularities`: the neighbourhoods of every singularity give finite, flagged answers.
//! - `cli`: the batch command line end to end.
//! - `service`: the gRPC service through a real tonic client on `127.0.0.1:0` (issue 5).

mod util;

mod cli;
mod fk_reference;
mod ik_round_trip;
mod service;
mod singularities;
