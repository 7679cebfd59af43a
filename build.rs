//! Compiles `proto/elbowroom/v1/*.proto` with protox (pure Rust, no system `protoc`) and writes
//! the encoded descriptor set for gRPC reflection (tonic-prost-build's `file_descriptor_set_path` is ignored on the `compile_fds` path, so the bytes are written here).

use std::{env, path::PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out_dir = PathBuf::from(env::var("OUT_DIR")?);
    let fds = protox::compile(["elbowroom/v1/elbowroom.proto"], ["proto"])?;
    use protox::prost::Message as _;
    std::fs::write(
        out_dir.join("elbowroom_descriptor.bin"),
        fds.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        // Prost's codec, with large messages converted off the runtime's queue (see
        // `src/service/codec.rs`).
        .codec_path("crate::service::codec::Codec")
        .build_server(true)
        .build_client(true)
        .compile_fds(fds)?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
