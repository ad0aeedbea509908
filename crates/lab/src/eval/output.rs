//! Where a finished report goes: `report.md` and `report.json` in the output folder, its plots beside them,
//! and one of the two on stdout.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

/// Writes the report files and the plots `write_plots` draws into `out`, then prints the JSON (`json`) or
/// the Markdown on stdout.
pub fn publish(
    out: &Path,
    markdown: &str,
    json: &str,
    print_json: bool,
    write_plots: impl FnOnce(&Path) -> anyhow::Result<Vec<PathBuf>>,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (name, text) in [("report.md", markdown), ("report.json", json)] {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    let plots = write_plots(out)?;
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{}", if print_json { json } else { markdown })?;
    eprintln!(
        "wrote {} plots and the report to {}",
        plots.len(),
        out.display()
    );
    Ok(())
}
