//! SVG plots of a [`RobotReport`], drawn with the frame, axes and legends of [`crate::eval::plot`].

use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::report::RobotReport;
use crate::eval::plot::{
    axes, begin, diagonal, legend_entries, line_with_dots, reliability_svg, Frame,
    ReliabilitySeries,
};

const STORED: &str = "#d62728";
const CAPTURED: &str = "#1f77b4";
const ALL_VIEWS: &str = "#7f7f7f";
const SERIES: [&str; 4] = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"];

/// The dataset's folder name, for file names.
fn slug(report: &RobotReport) -> String {
    Path::new(&report.dataset)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into())
}

fn percent_ticks() -> Vec<(f64, String)> {
    (0..=10)
        .map(|k| (10.0 * k as f64, format!("{}", 10 * k)))
        .collect()
}

/// A point with ± one standard deviation whiskers in both directions.
fn cross(o: &mut String, f: &Frame, x: (f64, f64), y: (f64, f64), col: &str) {
    let (px, py) = (f.px(x.0), f.py(y.0));
    let _ = writeln!(
        o,
        r#"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="{col}" stroke-width="1.5"/><line x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{:.1}" stroke="{col}" stroke-width="1.5"/><circle cx="{px:.1}" cy="{py:.1}" r="5" fill="{col}"/>"#,
        f.px((x.0 - x.1).max(f.x0)),
        f.px((x.0 + x.1).min(f.x1)),
        f.py((y.0 - y.1).max(f.y0)),
        f.py((y.0 + y.1).min(f.y1)),
    );
}

/// `robot-teach-<dataset>.svg`: accuracy against the share of offered views captured and stored,
/// each run as a small dot, the mean ± std as a cross, and the all-views reference at 100 %.
fn teach(report: &RobotReport, dir: &Path) -> anyhow::Result<Option<PathBuf>> {
    let Some(t) = &report.aggregates.teach else {
        return Ok(None);
    };
    let mut ys: Vec<f64> = report
        .teach
        .iter()
        .flat_map(|r| {
            [r.accuracy, r.baseline.as_ref().and_then(|b| b.accuracy)]
                .into_iter()
                .flatten()
        })
        .map(|a| 100.0 * a)
        .collect();
    ys.push(100.0);
    let lo = ys.iter().copied().fold(100.0f64, f64::min);
    let f = Frame {
        x0: 0.0,
        x1: 100.0,
        y0: ((lo / 10.0).floor() * 10.0 - 10.0).clamp(0.0, 90.0),
        y1: 100.0,
        log_x: false,
    };
    let mut o = begin(&format!(
        "Teaching sessions against all views, {} ({} runs)",
        slug(report),
        report.teach.len()
    ));
    axes(
        &mut o,
        &f,
        &percent_ticks(),
        "views kept, % of offered",
        "accuracy on held-out views (%)",
    );
    for r in &report.teach {
        let Some(acc) = r.accuracy else { continue };
        for (x, col) in [
            (r.stored_fraction(), STORED),
            (r.captured_fraction(), CAPTURED),
        ] {
            if let Some(x) = x {
                let _ = writeln!(
                    o,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{col}" fill-opacity="0.5"/>"#,
                    f.px(100.0 * x),
                    f.py(100.0 * acc)
                );
            }
        }
        if let Some(b) = r.baseline.as_ref().and_then(|b| b.accuracy) {
            let _ = writeln!(
                o,
                r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{ALL_VIEWS}" fill-opacity="0.5"/>"#,
                f.px(100.0),
                f.py(100.0 * b)
            );
        }
    }
    let pct = |m: &super::metrics::MeanStd| m.mean.zip(m.std).map(|(m, s)| (100.0 * m, 100.0 * s));
    let mut entries = Vec::new();
    if let Some(acc) = pct(&t.accuracy) {
        for (x, col, name) in [
            (pct(&t.stored_fraction), STORED, "stored"),
            (pct(&t.captured_fraction), CAPTURED, "captured"),
        ] {
            if let Some(x) = x {
                cross(&mut o, &f, x, acc, col);
                entries.push((col, name));
            }
        }
    }
    if let Some(acc) = pct(&t.all_views_accuracy) {
        cross(&mut o, &f, (100.0, 0.0), acc, ALL_VIEWS);
        entries.push((ALL_VIEWS, "all views (tutor)"));
    }
    legend_entries(&mut o, &entries);
    o.push_str("</svg>\n");
    let path = dir.join(format!("robot-teach-{}.svg", slug(report)));
    std::fs::write(&path, o).with_context(|| format!("writing {}", path.display()))?;
    Ok(Some(path))
}

/// A ROC curve in percent, the chance diagonal, and the server's own operating point.
fn roc(
    title: &str,
    curve: &[(f64, f64)],
    auroc: Option<f64>,
    operating: Option<(f64, f64)>,
) -> String {
    let f = Frame {
        x0: 0.0,
        x1: 100.0,
        y0: 0.0,
        y1: 100.0,
        log_x: false,
    };
    let mut o = begin(title);
    axes(
        &mut o,
        &f,
        &percent_ticks(),
        "false positive rate (%)",
        "true positive rate (%)",
    );
    diagonal(&mut o, &f, (100.0, 100.0));
    let points: Vec<String> = curve
        .iter()
        .map(|(x, y)| format!("{:.1},{:.1}", f.px(100.0 * x), f.py(100.0 * y)))
        .collect();
    let _ = writeln!(
        o,
        r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="2"/>"#,
        points.join(" "),
        SERIES[0]
    );
    let name = format!(
        "score, AUROC {}",
        auroc.map_or("–".into(), |a| format!("{a:.3}"))
    );
    let mut entries = vec![(SERIES[0], name.as_str())];
    if let Some((x, y)) = operating {
        line_with_dots(&mut o, &[(f.px(100.0 * x), f.py(100.0 * y))], SERIES[1]);
        entries.push((SERIES[1], "server's flag"));
    }
    legend_entries(&mut o, &entries);
    o.push_str("</svg>\n");
    o
}

fn rocs(report: &RobotReport, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let a = &report.aggregates;
    if let Some(l) = a.loco.as_ref().filter(|l| !l.roc.is_empty()) {
        let o = roc(
            &format!(
                "New categories: ROC of {}, {} ({} folds)",
                l.score
                    .split(' ')
                    .next()
                    .unwrap_or("score")
                    .trim_matches('`'),
                slug(report),
                report.loco.len()
            ),
            &l.roc,
            l.pooled_auroc,
            l.overall.fpr.mean.zip(l.overall.tpr.mean),
        );
        let path = dir.join(format!("robot-roc-category-{}.svg", slug(report)));
        std::fs::write(&path, o).with_context(|| format!("writing {}", path.display()))?;
        out.push(path);
    }
    if let Some(i) = a.instances.as_ref().filter(|i| !i.roc.is_empty()) {
        let o = roc(
            &format!(
                "New instances: ROC of new_instance_score, {} ({} runs)",
                slug(report),
                report.instances.len()
            ),
            &i.roc,
            i.pooled_auroc,
            i.new_instance_rate_seen
                .mean
                .zip(i.new_instance_rate_new.mean),
        );
        let path = dir.join(format!("robot-roc-instance-{}.svg", slug(report)));
        std::fs::write(&path, o).with_context(|| format!("writing {}", path.display()))?;
        out.push(path);
    }
    Ok(out)
}

/// `robot-reliability-<level>-<dataset>.svg`: one series per view count.
fn reliability(report: &RobotReport, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let cal = &report.aggregates.calibration;
    if cal.is_empty() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for level in ["category", "instance"] {
        let series: Vec<ReliabilitySeries> = cal
            .iter()
            .zip(SERIES.iter().cycle())
            .map(|(c, col)| ReliabilitySeries {
                colour: col,
                name: format!("{} views per instance", c.views_per_instance),
                reliability: if level == "category" {
                    &c.category.reliability
                } else {
                    &c.instance.reliability
                },
            })
            .collect();
        let answers: usize = series.iter().map(|s| s.reliability.count).sum();
        let o = reliability_svg(
            &format!(
                "Reliability of {level} answers, {} ({answers} answers, {} runs)",
                slug(report),
                cal.first().map_or(0, |c| c.runs)
            ),
            if level == "category" {
                "confidence (of the answer's category)"
            } else {
                "instance_confidence (of the answer's instance)"
            },
            &series,
            &[
                "numbers along the top:",
                "answers per bin, in",
                "each series' colour",
            ],
        );
        let path = dir.join(format!("robot-reliability-{level}-{}.svg", slug(report)));
        std::fs::write(&path, o).with_context(|| format!("writing {}", path.display()))?;
        out.push(path);
    }
    Ok(out)
}

/// Writes every plot that has data into `dir`, returning the paths.
pub fn write_all(report: &RobotReport, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out: Vec<PathBuf> = teach(report, dir)?.into_iter().collect();
    out.extend(rocs(report, dir)?);
    out.extend(reliability(report, dir)?);
    Ok(out)
}
