//! SVG plots of a [`Report`]: the incremental curve and accuracy against stored vectors. Written as
//! plain SVG text (lines, circles, text), so no plotting library or font files are needed.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use super::protocols::{LearnerKind, SplitKind};
use super::report::{learner_label, Report};
use lore_calibration::Reliability;

pub(crate) const W: f64 = 720.0;
pub(crate) const H: f64 = 440.0;
pub(crate) const LEFT: f64 = 64.0;
pub(crate) const RIGHT: f64 = 200.0;
pub(crate) const TOP: f64 = 40.0;
pub(crate) const BOTTOM: f64 = 56.0;

fn colour(l: LearnerKind) -> &'static str {
    match l {
        LearnerKind::LbSoinn => "#d62728",
        LearnerKind::Slda => "#1f77b4",
        LearnerKind::Ncm => "#2ca02c",
        LearnerKind::OneNn => "#9467bd",
        LearnerKind::Logreg => "#7f7f7f",
    }
}

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A plot area mapping data coordinates to pixels.
pub(crate) struct Frame {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
    pub log_x: bool,
}

impl Frame {
    pub(crate) fn px(&self, x: f64) -> f64 {
        let (x, a, b) = if self.log_x {
            (x.max(1e-9).log10(), self.x0.log10(), self.x1.log10())
        } else {
            (x, self.x0, self.x1)
        };
        LEFT + (x - a) / (b - a).max(1e-12) * (W - LEFT - RIGHT)
    }

    pub(crate) fn py(&self, y: f64) -> f64 {
        H - BOTTOM - (y - self.y0) / (self.y1 - self.y0).max(1e-12) * (H - TOP - BOTTOM)
    }
}

fn header(o: &mut String, title: &str) {
    let _ = writeln!(
        o,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(o, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(
        o,
        r#"<text x="{}" y="22" text-anchor="middle" font-size="14">{}</text>"#,
        (LEFT + W - RIGHT) / 2.0,
        esc(title)
    );
}

/// A new plot's text, up to its title.
pub(crate) fn begin(title: &str) -> String {
    let mut o = String::new();
    header(&mut o, title);
    o
}

/// A line through `points` (pixel coordinates) with a dot at each.
pub(crate) fn line_with_dots(o: &mut String, points: &[(f64, f64)], col: &str) {
    let line: Vec<String> = points
        .iter()
        .map(|(x, y)| format!("{x:.1},{y:.1}"))
        .collect();
    let _ = writeln!(
        o,
        r#"<polyline points="{}" fill="none" stroke="{col}" stroke-width="2"/>"#,
        line.join(" ")
    );
    for (x, y) in points {
        let _ = writeln!(o, r#"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{col}"/>"#);
    }
}

/// The dashed reference line from the origin to `(x, y)` in data coordinates (chance, perfect calibration).
pub(crate) fn diagonal(o: &mut String, f: &Frame, (x, y): (f64, f64)) {
    let _ = writeln!(
        o,
        r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="black" stroke-dasharray="4 3"/>"#,
        f.px(0.0),
        f.py(0.0),
        f.px(x),
        f.py(y)
    );
}

pub(crate) fn axes(
    o: &mut String,
    f: &Frame,
    xticks: &[(f64, String)],
    xlabel: &str,
    ylabel: &str,
) {
    let (l, r, t, b) = (LEFT, W - RIGHT, TOP, H - BOTTOM);
    let _ = writeln!(
        o,
        r#"<rect x="{l}" y="{t}" width="{}" height="{}" fill="none" stroke="black"/>"#,
        r - l,
        b - t
    );
    let steps = 5;
    for k in 0..=steps {
        let y = f.y0 + (f.y1 - f.y0) * k as f64 / steps as f64;
        let py = f.py(y);
        let _ = writeln!(
            o,
            "<line x1=\"{l}\" y1=\"{py:.1}\" x2=\"{r}\" y2=\"{py:.1}\" stroke=\"#ddd\"/>"
        );
        let _ = writeln!(
            o,
            r#"<text x="{}" y="{:.1}" text-anchor="end">{y:.0}</text>"#,
            l - 6.0,
            py + 4.0
        );
    }
    for (x, label) in xticks {
        let px = f.px(*x);
        let _ = writeln!(
            o,
            "<line x1=\"{px:.1}\" y1=\"{t}\" x2=\"{px:.1}\" y2=\"{b}\" stroke=\"#eee\"/>"
        );
        let _ = writeln!(
            o,
            r#"<text x="{px:.1}" y="{}" text-anchor="middle">{}</text>"#,
            b + 16.0,
            esc(label)
        );
    }
    let _ = writeln!(
        o,
        r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
        (l + r) / 2.0,
        H - 14.0,
        esc(xlabel)
    );
    let _ = writeln!(
        o,
        r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#,
        (t + b) / 2.0,
        (t + b) / 2.0,
        esc(ylabel)
    );
}

fn legend(o: &mut String, learners: &[LearnerKind]) {
    let entries: Vec<(&str, &str)> = learners
        .iter()
        .map(|&l| (colour(l), learner_label(l)))
        .collect();
    legend_entries(o, &entries);
}

/// A legend of `(colour, label)` lines right of the plot area.
pub(crate) fn legend_entries(o: &mut String, entries: &[(&str, &str)]) {
    for (i, (col, label)) in entries.iter().enumerate() {
        let y = TOP + 14.0 + 20.0 * i as f64;
        let x = W - RIGHT + 14.0;
        let _ = writeln!(
            o,
            r#"<rect x="{x}" y="{}" width="14" height="4" fill="{col}"/><text x="{}" y="{y}">{}</text>"#,
            y - 6.0,
            x + 20.0,
            esc(label)
        );
    }
}

/// `incremental-<pre>-<protocol>-<modality>.svg`: mean accuracy after each new category, with a
/// ± one standard deviation band.
fn incremental(report: &Report, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for sec in report
        .sections
        .iter()
        .filter(|s| s.protocol.split == SplitKind::Incremental)
    {
        for m in report.modalities() {
            let cells: Vec<_> = sec.cells.iter().filter(|c| c.modality == m).collect();
            let Some(steps) = cells.iter().map(|c| c.curve().len()).min() else {
                continue;
            };
            if steps == 0 {
                continue;
            }
            let lo = cells
                .iter()
                .flat_map(|c| c.curve())
                .map(|(m, s)| 100.0 * (m - s))
                .fold(100.0f64, f64::min);
            let f = Frame {
                x0: 0.5,
                x1: steps as f64 + 0.5,
                y0: ((lo / 10.0).floor() * 10.0).clamp(0.0, 90.0),
                y1: 100.0,
                log_x: false,
            };
            let mut o = begin(&format!(
                "Incremental categories, {} / {} / {} ({} runs)",
                sec.preprocess.name(),
                sec.protocol.name(),
                m.name(),
                report.runs
            ));
            let ticks: Vec<(f64, String)> =
                (1..=steps).map(|k| (k as f64, k.to_string())).collect();
            axes(
                &mut o,
                &f,
                &ticks,
                "categories learned",
                "accuracy on learned categories (%)",
            );
            for c in &cells {
                let curve = c.curve();
                let col = colour(c.learner);
                let upper: Vec<String> = curve
                    .iter()
                    .enumerate()
                    .map(|(k, (m, s))| {
                        format!(
                            "{:.1},{:.1}",
                            f.px(k as f64 + 1.0),
                            f.py((100.0 * (m + s)).min(100.0))
                        )
                    })
                    .collect();
                let lower: Vec<String> = curve
                    .iter()
                    .enumerate()
                    .rev()
                    .map(|(k, (m, s))| {
                        format!(
                            "{:.1},{:.1}",
                            f.px(k as f64 + 1.0),
                            f.py((100.0 * (m - s)).max(f.y0))
                        )
                    })
                    .collect();
                let _ = writeln!(
                    o,
                    r#"<polygon points="{} {}" fill="{col}" fill-opacity="0.12" stroke="none"/>"#,
                    upper.join(" "),
                    lower.join(" ")
                );
                let points: Vec<(f64, f64)> = curve
                    .iter()
                    .enumerate()
                    .map(|(k, (m, _))| (f.px(k as f64 + 1.0), f.py(100.0 * m)))
                    .collect();
                line_with_dots(&mut o, &points, col);
            }
            let learners: Vec<LearnerKind> = cells.iter().map(|c| c.learner).collect();
            legend(&mut o, &learners);
            o.push_str("</svg>\n");
            let path = dir.join(format!(
                "incremental-{}-{}-{}.svg",
                sec.preprocess.name(),
                sec.protocol.name(),
                m.name()
            ));
            std::fs::write(&path, o)?;
            out.push(path);
        }
    }
    Ok(out)
}

/// `accuracy-vs-stored-<pre>-<modality>.svg`: each learner under each protocol as a point.
fn accuracy_vs_stored(report: &Report, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut pres: Vec<_> = report.sections.iter().map(|s| s.preprocess).collect();
    pres.dedup();
    for pre in pres {
        for m in report.modalities() {
            let mut points = Vec::new();
            for sec in report
                .sections
                .iter()
                .filter(|s| s.preprocess == pre && s.protocol.split != SplitKind::Incremental)
            {
                for c in sec.cells.iter().filter(|c| c.modality == m) {
                    let a = c.aggregate();
                    points.push((
                        c.learner,
                        sec.protocol.name(),
                        a.stored_vectors.max(1.0),
                        100.0 * a.accuracy_mean,
                    ));
                }
            }
            if points.is_empty() {
                continue;
            }
            let xmax = points.iter().map(|p| p.2).fold(1.0f64, f64::max);
            let ymin = points.iter().map(|p| p.3).fold(100.0f64, f64::min);
            let decades = xmax.log10().ceil().max(1.0) as i32;
            let f = Frame {
                x0: 1.0,
                x1: 10f64.powi(decades),
                y0: ((ymin / 10.0).floor() * 10.0).clamp(0.0, 90.0),
                y1: 100.0,
                log_x: true,
            };
            let mut o = begin(&format!(
                "Accuracy against stored vectors, {} / {} ({} runs)",
                pre.name(),
                m.name(),
                report.runs
            ));
            let ticks: Vec<(f64, String)> = (0..=decades)
                .map(|d| (10f64.powi(d), format!("{}", 10u64.pow(d as u32))))
                .collect();
            axes(
                &mut o,
                &f,
                &ticks,
                "stored vectors (log scale)",
                "accuracy (%)",
            );
            for (l, proto, x, y) in &points {
                let (px, py) = (f.px(*x), f.py(*y));
                let _ = writeln!(
                    o,
                    r#"<circle cx="{px:.1}" cy="{py:.1}" r="4" fill="{}"/><text x="{:.1}" y="{:.1}" font-size="9" fill="{}">{}</text>"#,
                    colour(*l),
                    px + 6.0,
                    py - 4.0,
                    colour(*l),
                    esc(proto)
                );
            }
            let mut learners: Vec<LearnerKind> = points.iter().map(|p| p.0).collect();
            learners.sort();
            learners.dedup();
            legend(&mut o, &learners);
            o.push_str("</svg>\n");
            let path = dir.join(format!(
                "accuracy-vs-stored-{}-{}.svg",
                pre.name(),
                m.name()
            ));
            std::fs::write(&path, o)?;
            out.push(path);
        }
    }
    Ok(out)
}

/// One series of a reliability diagram.
pub(crate) struct ReliabilitySeries<'a> {
    pub colour: &'a str,
    pub name: String,
    pub reliability: &'a Reliability,
}

/// A reliability diagram: for each confidence bin, the accuracy of the predictions in it, one bar per
/// series side by side within the bin, each series' mean confidence and accuracy per bin as a line,
/// the diagonal of perfect calibration, and the bins' prediction counts along the top (`note`
/// explains them in the legend).
pub(crate) fn reliability_svg(
    title: &str,
    xlabel: &str,
    series: &[ReliabilitySeries],
    note: &[&str],
) -> String {
    let f = Frame {
        x0: 0.0,
        x1: 1.0,
        y0: 0.0,
        y1: 100.0,
        log_x: false,
    };
    let mut o = begin(title);
    let ticks: Vec<(f64, String)> = (0..=10)
        .map(|k| (k as f64 / 10.0, format!("{:.1}", k as f64 / 10.0)))
        .collect();
    axes(&mut o, &f, &ticks, xlabel, "accuracy (%)");
    diagonal(&mut o, &f, (1.0, 100.0));
    // Drawn last, over the bars.
    let mut counts = String::new();
    let n = series.len().max(1) as f64;
    for (k, s) in series.iter().enumerate() {
        let col = s.colour;
        let mut line = Vec::new();
        for b in &s.reliability.bins {
            let width = (f64::from(b.upper) - f64::from(b.lower)) / n;
            let x = f64::from(b.lower) + width * k as f64;
            let count_y = TOP + 12.0 + 12.0 * k as f64;
            let _ = writeln!(
                counts,
                r#"<text x="{:.1}" y="{count_y:.1}" text-anchor="middle" font-size="9" fill="{col}">{}</text>"#,
                f.px(x + width / 2.0),
                b.count
            );
            if b.count == 0 {
                continue;
            }
            let acc = 100.0 * f64::from(b.accuracy);
            let _ = writeln!(
                o,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{col}" fill-opacity="0.35" stroke="{col}"/>"#,
                f.px(x) + 1.0,
                f.py(acc),
                f.px(x + width) - f.px(x) - 2.0,
                f.py(0.0) - f.py(acc)
            );
            line.push((f.px(f64::from(b.mean_confidence)), f.py(acc)));
        }
        line_with_dots(&mut o, &line, col);
    }
    o.push_str(&counts);
    let x = W - RIGHT + 14.0;
    for (i, s) in series.iter().enumerate() {
        let (col, y) = (s.colour, TOP + 14.0 + 36.0 * i as f64);
        let errors = format!("ECE {:.3}, MCE {:.3}", s.reliability.ece, s.reliability.mce);
        let _ = writeln!(
            o,
            r#"<rect x="{x}" y="{}" width="14" height="10" fill="{col}" fill-opacity="0.35" stroke="{col}"/><text x="{}" y="{y}">{}</text><text x="{}" y="{}" font-size="10">{}</text>"#,
            y - 9.0,
            x + 20.0,
            esc(&s.name),
            x + 20.0,
            y + 14.0,
            esc(&errors)
        );
    }
    let y = TOP + 14.0 + 36.0 * series.len() as f64;
    let _ = writeln!(
        o,
        r#"<line x1="{x}" y1="{}" x2="{}" y2="{}" stroke="black" stroke-dasharray="4 3"/><text x="{}" y="{y}">perfect calibration</text>"#,
        y - 4.0,
        x + 14.0,
        y - 4.0,
        x + 20.0
    );
    for (i, line) in note.iter().enumerate() {
        let _ = write!(
            o,
            r#"<text x="{x}" y="{}" font-size="10">{}</text>"#,
            y + 24.0 + 14.0 * i as f64,
            esc(line)
        );
    }
    if !note.is_empty() {
        o.push('\n');
    }
    o.push_str("</svg>\n");
    o
}

/// `reliability-<pre>-<protocol>-<modality>.svg`: LB-SOINN's probabilities at `T = 1` and at the
/// fitted temperature.
fn reliability_diagrams(report: &Report, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    const BEFORE: &str = "#7f7f7f";
    const AFTER: &str = "#d62728";
    let mut out = Vec::new();
    for c in &report.calibration {
        let title = format!(
            "Reliability of LB-SOINN, {} / {} / {} ({} held-out views, {} runs)",
            c.preprocess.name(),
            c.protocol,
            c.modality.name(),
            c.test_views,
            c.temperatures.len()
        );
        let series = [
            ReliabilitySeries {
                colour: BEFORE,
                name: "T = 1".to_string(),
                reliability: &c.before,
            },
            ReliabilitySeries {
                colour: AFTER,
                name: format!("fitted T (mean {:.2})", c.mean_temperature()),
                reliability: &c.after,
            },
        ];
        let o = reliability_svg(
            &title,
            "confidence of the top category",
            &series,
            &[
                "numbers along the top:",
                "views per bin (grey T = 1,",
                "red fitted)",
            ],
        );
        let path = dir.join(format!(
            "reliability-{}-{}-{}.svg",
            c.preprocess.name(),
            c.protocol,
            c.modality.name()
        ));
        std::fs::write(&path, o)?;
        out.push(path);
    }
    Ok(out)
}

/// Writes every plot into `dir`, returning the paths.
pub fn write_all(report: &Report, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut out = incremental(report, dir)?;
    out.extend(accuracy_vs_stored(report, dir)?);
    out.extend(reliability_diagrams(report, dir)?);
    Ok(out)
}
