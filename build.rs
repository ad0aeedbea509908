// Generates the server side of the gRPC contract over the messages of `lore-proto` (with a pure-Rust protobuf
// compiler, so no system `protoc` is needed), decoding with the service's own codec. It also lists the
// browser console's files for the binary to embed.
use std::path::{Path, PathBuf};

const CONSOLE_ASSETS: &str = "src/api/console/assets";

/// Writes `console_assets.rs`: a slice of (file name, bytes) with every file of the console folder, so adding
/// a file to the console needs no change in Rust.
fn embed_console_assets(out_dir: &Path) -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed={CONSOLE_ASSETS}");
    let folder = Path::new(CONSOLE_ASSETS);
    let mut names = Vec::new();
    if folder.is_dir() {
        for entry in std::fs::read_dir(folder)? {
            let entry = entry?;
            if entry.file_type()?.is_file() {
                let name = entry
                    .file_name()
                    .into_string()
                    .map_err(|n| format!("console asset {n:?} has a name that is not UTF-8"))?;
                println!("cargo:rerun-if-changed={CONSOLE_ASSETS}/{name}");
                names.push(name);
            }
        }
    }
    names.sort();
    let root = std::fs::canonicalize(".")?;
    let mut code = String::from("&[\n");
    for name in names {
        let path = root.join(CONSOLE_ASSETS).join(&name);
        code.push_str(&format!(
            "    ({name:?}, include_bytes!({:?})),\n",
            path.display().to_string()
        ));
    }
    code.push_str("]\n");
    std::fs::write(out_dir.join("console_assets.rs"), code)?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let mut compiler = protox::Compiler::new(["proto"])?;
    compiler
        .include_source_info(true)
        .include_imports(true)
        .open_file("lore/v1/lore.proto")?;
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    embed_console_assets(&out_dir)?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(false)
        .extern_path(".lore.v1", "::lore_proto::pb")
        // Undecodable requests are the client's error, not an internal one (see the codec's comment).
        .codec_path("crate::api::grpc::codec::LoreCodec")
        .compile_fds(compiler.file_descriptor_set())?;
    Ok(())
}
