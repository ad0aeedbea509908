//! The layering of the service (docs/architecture.md). Between crates the compiler keeps the boundaries;
//! what it cannot see is checked here:
//! - the libraries below the service depend on no web, RPC or API-description crate, and the server's own
//!   dependencies (its crate and the workspace crates it builds on) include no ROS 2, DDS, MCAP, SQLite or
//!   WebDriver crate (read from the manifests);
//! - inside `src/`, from the code's own paths (every `crate::`, `super::` and `self::` path in every source
//!   file, test modules excluded, resolved to the file it names), a top-level module imports only modules on
//!   a lower layer of [`LAYERS`];
//! - in every crate, no files import each other in a loop (a parent's `mod`/`pub use` of its own children is
//!   the module tree, not an import, and does not count).
//!
//! `cargo test --test architecture` runs it; it needs nothing but the source tree.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Top-level modules by layer, lowest first. A module may import only modules of a lower layer.
const LAYERS: &[&[&str]] = &[
    // The metrics registry. (The libraries that know nothing of the service, the learner, images, the CNN and
    // probability maths, are crates of their own, as are the client, the lab and the ROS 2 node: the compiler
    // keeps those boundaries.)
    &["telemetry"],
    // The one error type; the open-set model; the session algorithms' ground.
    &["error", "openset", "observe"],
    // Teaching sessions (they advise viewpoints) and durable state.
    &["teach", "store"],
    &["config"],
    // Who may do what: keys, roles, rate limits (read from the configuration); replication of the store
    // across a fleet over NATS.
    &["access", "fleet"],
    &["engine", "logging"],
    // The front-ends, which drive the engine.
    &["api"],
];

/// The crate roots: they declare every module and may use any.
const ROOTS: &[&str] = &["lib", "main"];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

/// A source file and its module path (`src/engine/teach.rs` is `engine::teach`).
struct Source {
    path: PathBuf,
    module: Vec<String>,
    text: String,
}

fn module_path(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).expect("under src");
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().expect("a file name");
    let stem = last.trim_end_matches(".rs").to_string();
    if stem != "mod" {
        parts.push(stem);
    }
    parts
}

fn sources(src: &Path) -> Vec<Source> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("readable source folder") {
            let path = entry.expect("directory entry").path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    files.sort();
    files
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path).expect("readable source file");
            Source {
                module: module_path(src, &path),
                text: code_of(&text),
                path,
            }
        })
        .collect()
}

/// The file's code without comments, string literals and test modules, which name paths they do not import.
fn code_of(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod ") {
        Some(i) => &text[..i],
        None => text,
    };
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for c in chars.by_ref() {
                    if c == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '"' => {
                let mut escaped = false;
                for c in chars.by_ref() {
                    if escaped {
                        escaped = false;
                    } else if c == '\\' {
                        escaped = true;
                    } else if c == '"' {
                        break;
                    }
                }
                out.push_str("\"\"");
            }
            c => out.push(c),
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Paths of a `use` tree or an inline path starting at `pos` (just after `crate`, `super` or `self`),
/// as segment lists relative to that keyword. Braces are expanded.
fn path_tree(code: &[char], pos: &mut usize) -> Vec<Vec<String>> {
    let mut prefix = Vec::new();
    loop {
        if code[*pos..].starts_with(&[':', ':']) {
            *pos += 2;
        } else {
            return vec![prefix];
        }
        while *pos < code.len() && code[*pos].is_whitespace() {
            *pos += 1;
        }
        if *pos < code.len() && code[*pos] == '{' {
            *pos += 1;
            let mut paths = Vec::new();
            loop {
                while *pos < code.len() && (code[*pos].is_whitespace() || code[*pos] == ',') {
                    *pos += 1;
                }
                if *pos >= code.len() || code[*pos] == '}' {
                    *pos += 1;
                    break;
                }
                let start = *pos;
                while *pos < code.len() && is_ident(code[*pos]) {
                    *pos += 1;
                }
                let first: String = code[start..*pos].iter().collect();
                let mut rest = path_tree(code, pos);
                for p in &mut rest {
                    p.insert(0, first.clone());
                }
                paths.extend(rest.into_iter().map(|p| {
                    let mut full = prefix.clone();
                    full.extend(p);
                    full
                }));
                // Skip `as name` and anything else up to the separator.
                while *pos < code.len() && code[*pos] != ',' && code[*pos] != '}' {
                    *pos += 1;
                }
            }
            return paths;
        }
        let start = *pos;
        while *pos < code.len() && is_ident(code[*pos]) {
            *pos += 1;
        }
        if start == *pos {
            return vec![prefix];
        }
        prefix.push(code[start..*pos].iter().collect());
    }
}

/// Every path the file names, absolute from the crate root.
fn paths_of(source: &Source) -> Vec<Vec<String>> {
    let code: Vec<char> = source.text.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    while i < code.len() {
        let boundary = i == 0 || !is_ident(code[i - 1]) && code[i - 1] != ':';
        let keyword = ["crate", "super", "self"]
            .into_iter()
            .find(|k| code[i..].starts_with(&k.chars().collect::<Vec<_>>()[..]));
        match (boundary, keyword) {
            (true, Some(k)) if code.get(i + k.len()) == Some(&':') => {
                let mut pos = i + k.len();
                let base: Vec<String> = match k {
                    "crate" => Vec::new(),
                    "super" => {
                        let mut m = source.module.clone();
                        m.pop();
                        m
                    }
                    _ => source.module.clone(),
                };
                for rel in path_tree(&code, &mut pos) {
                    let mut abs = base.clone();
                    let mut rel = rel.as_slice();
                    // `super::super::x`
                    while rel.first().is_some_and(|s| s == "super") {
                        abs.pop();
                        rel = &rel[1..];
                    }
                    abs.extend(rel.iter().cloned());
                    out.push(abs);
                }
                i = pos.max(i + 1);
            }
            _ => i += 1,
        }
    }
    out
}

struct House {
    files: Vec<Source>,
    /// Module path → index into `files`.
    by_module: BTreeMap<Vec<String>, usize>,
}

impl House {
    /// The service crate.
    fn read() -> Self {
        Self::read_crate(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
    }

    fn read_crate(src: &Path) -> Self {
        let files = sources(src);
        let by_module = files
            .iter()
            .enumerate()
            .map(|(i, f)| (f.module.clone(), i))
            .collect();
        Self { files, by_module }
    }

    fn top(&self, file: usize) -> String {
        let f = &self.files[file];
        match f.module.first() {
            Some(m) => m.clone(),
            None => f
                .path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
        }
    }

    /// The file a path names: its longest prefix that is a module with a file (`None` for the crate root).
    fn resolve(&self, path: &[String]) -> Option<usize> {
        (1..=path.len())
            .rev()
            .find_map(|k| self.by_module.get(&path[..k]).copied())
    }

    /// File → the files it imports, without a parent's own children.
    fn edges(&self) -> BTreeMap<usize, BTreeSet<usize>> {
        let mut edges: BTreeMap<usize, BTreeSet<usize>> = BTreeMap::new();
        for (i, f) in self.files.iter().enumerate() {
            for path in paths_of(f) {
                let Some(j) = self.resolve(&path) else {
                    continue;
                };
                let target = &self.files[j].module;
                let is_child = target.len() > f.module.len() && target.starts_with(&f.module);
                if j != i && !is_child {
                    edges.entry(i).or_default().insert(j);
                }
            }
        }
        edges
    }
}

#[test]
fn every_top_level_module_has_a_layer() {
    let house = House::read();
    let tops: BTreeSet<String> = (0..house.files.len()).map(|i| house.top(i)).collect();
    let missing: Vec<&String> = tops
        .iter()
        .filter(|t| layer_of(t).is_none() && !ROOTS.contains(&t.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "give these modules a layer in LAYERS (and docs/architecture.md): {missing:?}"
    );
}

#[test]
fn imports_point_down() {
    let house = House::read();
    let mut upward = Vec::new();
    for f in house.files.iter().enumerate() {
        let (i, source) = f;
        let from = house.top(i);
        if ROOTS.contains(&from.as_str()) {
            continue;
        }
        let from_layer = layer_of(&from);
        for path in paths_of(source) {
            let Some(j) = house.resolve(&path) else {
                upward.push(format!(
                    "{} names the crate root's re-export crate::{}",
                    source.path.display(),
                    path.join("::")
                ));
                continue;
            };
            let to = house.top(j);
            if to == from {
                continue;
            }
            if layer_of(&to) >= from_layer || ROOTS.contains(&to.as_str()) {
                upward.push(format!(
                    "{} ({from}) imports crate::{} ({to})",
                    source.path.display(),
                    path.join("::")
                ));
            }
        }
    }
    assert!(
        upward.is_empty(),
        "imports that do not point down:\n{}",
        upward.join("\n")
    );
}

/// Every crate's source folder: the service's and those of `crates/`.
fn crate_sources() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut folders = vec![root.join("src")];
    let mut members: Vec<PathBuf> = std::fs::read_dir(root.join("crates"))
        .expect("crates/")
        .map(|e| e.expect("directory entry").path().join("src"))
        .filter(|p| p.is_dir())
        .collect();
    members.sort();
    folders.extend(members);
    folders
}

#[test]
fn no_files_import_each_other_in_a_loop() {
    for src in crate_sources() {
        files_of_one_crate_import_no_loop(&House::read_crate(&src));
    }
}

fn files_of_one_crate_import_no_loop(house: &House) {
    let edges = house.edges();
    // Depth-first search for a back edge; report the loop it closes.
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        n: usize,
        edges: &BTreeMap<usize, BTreeSet<usize>>,
        marks: &mut [Mark],
        stack: &mut Vec<usize>,
        loops: &mut Vec<Vec<usize>>,
    ) {
        marks[n] = Mark::Open;
        stack.push(n);
        for &m in edges.get(&n).into_iter().flatten() {
            match marks[m] {
                Mark::New => visit(m, edges, marks, stack, loops),
                Mark::Open => {
                    let at = stack.iter().position(|&s| s == m).unwrap_or(0);
                    loops.push(stack[at..].to_vec());
                }
                Mark::Done => {}
            }
        }
        stack.pop();
        marks[n] = Mark::Done;
    }
    let mut marks = vec![Mark::New; house.files.len()];
    let mut loops = Vec::new();
    for n in 0..house.files.len() {
        if marks[n] == Mark::New {
            visit(n, &edges, &mut marks, &mut Vec::new(), &mut loops);
        }
    }
    let described: Vec<String> = loops
        .iter()
        .map(|l| {
            l.iter()
                .map(|&i| house.files[i].path.display().to_string())
                .collect::<Vec<_>>()
                .join(" -> ")
        })
        .collect();
    assert!(
        described.is_empty(),
        "files that import each other:\n{}",
        described.join("\n")
    );
}

/// A workspace member's manifest: its name and the names of its normal dependencies.
struct Manifest {
    name: String,
    dependencies: Vec<String>,
}

fn manifests() -> BTreeMap<String, Manifest> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut dirs = vec![root.to_path_buf()];
    dirs.extend(
        crate_sources()
            .into_iter()
            .skip(1)
            .map(|src| src.join("..")),
    );
    dirs.into_iter()
        .map(|dir| {
            let text = std::fs::read_to_string(dir.join("Cargo.toml")).expect("a manifest");
            let toml: toml::Table = text.parse().expect("a valid manifest");
            let name = toml["package"]["name"].as_str().expect("a name").to_owned();
            let dependencies = toml
                .get("dependencies")
                .and_then(|d| d.as_table())
                .map(|d| d.keys().cloned().collect())
                .unwrap_or_default();
            (name.clone(), Manifest { name, dependencies })
        })
        .collect()
}

/// `package` and the workspace crates it depends on, directly or not, with their external dependencies.
fn closure<'a>(
    package: &str,
    manifests: &'a BTreeMap<String, Manifest>,
) -> BTreeMap<&'a str, &'a Manifest> {
    let mut seen = BTreeMap::new();
    let mut todo = vec![package.to_owned()];
    while let Some(name) = todo.pop() {
        let Some(manifest) = manifests.get(&name) else {
            continue;
        };
        if seen.insert(manifest.name.as_str(), manifest).is_none() {
            todo.extend(manifest.dependencies.iter().cloned());
        }
    }
    seen
}

#[test]
fn libraries_know_nothing_of_the_wire_and_the_server_builds_no_robot_middleware() {
    let manifests = manifests();
    const WIRE: &[&str] = &[
        "axum",
        "tonic",
        "utoipa",
        "utoipa-axum",
        "reqwest",
        "tower-http",
    ];
    for library in [
        "lore-learner",
        "lore-vision",
        "lore-features",
        "lore-calibration",
    ] {
        for (crate_name, manifest) in closure(library, &manifests) {
            let wire: Vec<&String> = manifest
                .dependencies
                .iter()
                .filter(|d| WIRE.contains(&d.as_str()))
                .collect();
            assert!(
                wire.is_empty(),
                "{library} builds on {crate_name}, which depends on {wire:?}"
            );
        }
    }
    const ROBOT_MIDDLEWARE: &[&str] = &[
        "ros2-client",
        "rustdds",
        "mcap",
        "rusqlite",
        "fantoccini",
        "lore-ros2",
        "lore-lab",
    ];
    for (crate_name, manifest) in closure("lore", &manifests) {
        let heavy: Vec<&String> = manifest
            .dependencies
            .iter()
            .filter(|d| ROBOT_MIDDLEWARE.contains(&d.as_str()))
            .collect();
        assert!(
            heavy.is_empty(),
            "the server builds {crate_name}, which depends on {heavy:?}"
        );
    }
}

#[test]
fn the_checker_sees_grouped_and_relative_imports() {
    let source = Source {
        path: PathBuf::from("src/engine/teach.rs"),
        module: vec!["engine".into(), "teach".into()],
        text: code_of(
            "use super::{learner::LearnItem, Engine};\nuse crate::teach::{self as t, TeachError};\n\
             // crate::api::nothing\nfn f() { let _ = \"crate::api\"; crate::store::views::X; }\n",
        ),
    };
    let paths: Vec<String> = paths_of(&source).iter().map(|p| p.join("::")).collect();
    assert_eq!(
        paths,
        [
            "engine::learner::LearnItem",
            "engine::Engine",
            "teach::self",
            "teach::TeachError",
            "store::views::X",
        ]
    );
}
