//! Compiles `proto/neonav/v1` with protox (pure Rust), so no system `protoc` is needed, and
//! keeps the descriptor set for server reflection.

use std::path::PathBuf;

use prost::Message;

const FILES: [&str; 3] = [
    "neonav/v1/shard.proto",
    "neonav/v1/learner.proto",
    "neonav/v1/evaluator.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    for file in FILES {
        println!("cargo:rerun-if-changed={}", root.join(file).display());
    }
    let descriptors = protox::compile(FILES, [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("neonav_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .bytes(".neonav.v1")
        .compile_fds(descriptors)?;
    Ok(())
}
