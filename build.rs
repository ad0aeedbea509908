// Compiles the gRPC contract with a pure-Rust protobuf compiler so no system `protoc` is needed, and keeps the
// encoded descriptor set (comments included) for the reflection service, so clients can discover the contract
// without the .proto file.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let mut compiler = protox::Compiler::new(["proto"])?;
    compiler
        .include_source_info(true)
        .include_imports(true)
        .open_file("lore/v1/lore.proto")?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out_dir.join("lore_descriptor.bin"),
        compiler.encode_file_descriptor_set(),
    )?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // Undecodable requests are the client's error, not an internal one (see the codec's comment).
        .codec_path("crate::api::grpc::codec::LoreCodec")
        .compile_fds(compiler.file_descriptor_set())?;
    Ok(())
}
