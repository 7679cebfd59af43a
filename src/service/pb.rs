//! The generated protobuf messages and tonic stubs of `proto/elbowroom/v1/elbowroom.proto`.

#![allow(missing_docs, unreachable_pub)] // reason: generated code; the proto documents each field
#![allow(clippy::all)] // reason: generated code

tonic::include_proto!("elbowroom.v1");

/// The encoded file descriptor set of the API, for gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/elbowroom_descriptor.bin"));
