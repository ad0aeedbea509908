//! The evaluation's results, as JSON (serde) and as Markdown tables.

use std::fmt::Write;

use serde::Serialize;

use super::cache::{ExtractionStats, Preprocess};
use super::calibration::CalibrationResult;
use super::dataset::Summary;
use super::protocols::{Cell, LearnerKind, Modality, Protocol, SplitKind};
use lore_calibration::stats::mean_std;

/// Results of one protocol under one preprocessing.
#[derive(Debug, Clone, Serialize)]
pub struct Section {
    pub preprocess: Preprocess,
    pub protocol: Protocol,
    /// For `lso`: the sequence (camera height) tested on.
    pub held_out_sequence: Option<String>,
    /// Wall time of its runs, summed over the threads that ran them.
    pub seconds: f64,
    pub cells: Vec<Cell>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub dataset: String,
    pub summary: Summary,
    pub model: String,
    pub runs: usize,
    pub soinn_k: usize,
    pub slda_shrinkage: f64,
    pub extraction: Vec<ExtractionStats>,
    /// Protocols that do not apply to the dataset, with the reason.
    pub skipped: Vec<String>,
    pub sections: Vec<Section>,
    /// LB-SOINN's probabilities on held-out instances, before and after fitting the temperature.
    pub calibration: Vec<CalibrationResult>,
    /// Wall time of the whole evaluation, extraction included.
    pub seconds: f64,
}

/// Aggregates of one cell over its runs.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Aggregate {
    pub accuracy_mean: f64,
    pub accuracy_std: f64,
    pub stored_vectors: f64,
    pub train_views: f64,
    pub memory_bytes: f64,
    pub learn_seconds: f64,
    pub predict_ms: f64,
}

impl Cell {
    /// Final accuracy (after the whole stream) and mean costs.
    pub fn aggregate(&self) -> Aggregate {
        let finals: Vec<f64> = self
            .runs
            .iter()
            .filter_map(|r| r.accuracy.last().copied())
            .collect();
        let (m, s) = mean_std(&finals);
        let avg = |f: &dyn Fn(&super::protocols::RunMeasure) -> f64| {
            self.runs.iter().map(f).sum::<f64>() / self.runs.len().max(1) as f64
        };
        Aggregate {
            accuracy_mean: m,
            accuracy_std: s,
            stored_vectors: avg(&|r| r.stored_vectors as f64),
            train_views: avg(&|r| r.train_views as f64),
            memory_bytes: avg(&|r| r.memory_bytes as f64),
            learn_seconds: avg(&|r| r.learn_seconds),
            predict_ms: avg(&|r| r.predict_ms),
        }
    }

    /// Mean and std of the accuracy at each checkpoint (the incremental curve).
    pub fn curve(&self) -> Vec<(f64, f64)> {
        let steps = self
            .runs
            .iter()
            .map(|r| r.accuracy.len())
            .min()
            .unwrap_or(0);
        (0..steps)
            .map(|k| {
                let xs: Vec<f64> = self.runs.iter().map(|r| r.accuracy[k]).collect();
                mean_std(&xs)
            })
            .collect()
    }
}

pub fn learner_label(l: LearnerKind) -> &'static str {
    match l {
        LearnerKind::LbSoinn => "LB-SOINN (lore)",
        LearnerKind::Slda => "streaming LDA",
        LearnerKind::Ncm => "nearest class mean",
        LearnerKind::OneNn => "1-NN (all views)",
        LearnerKind::Logreg => "logistic regression (offline)",
    }
}

fn bytes(b: f64) -> String {
    if b >= 1024.0 * 1024.0 {
        format!("{:.1} MiB", b / (1024.0 * 1024.0))
    } else {
        format!("{:.0} KiB", b / 1024.0)
    }
}

fn pct(m: f64, s: f64) -> String {
    format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * s)
}

fn describe(p: &Protocol, held: Option<&str>) -> String {
    let base = match p.split {
        SplitKind::Loo => "category recognition, one random instance per category held out".to_string(),
        SplitKind::Percent => "category recognition, 60 % of each instance's views taught, 40 % tested".to_string(),
        SplitKind::Lso => format!(
            "instance recognition, sequence {} held out",
            held.unwrap_or("?")
        ),
        SplitKind::Incremental => {
            "category recognition after each new category, on all categories learned so far (held-out instances)".to_string()
        }
    };
    let mut extra = Vec::new();
    if p.subsampled {
        extra.push("subsampled".to_string());
    }
    if p.passes > 1 {
        extra.push(format!("{} passes over each instance", p.passes));
    }
    if extra.is_empty() {
        base
    } else {
        format!("{base}; {}", extra.join(", "))
    }
}

impl Report {
    fn calibration_markdown(&self, o: &mut String) {
        if self.calibration.is_empty() {
            return;
        }
        let _ = writeln!(
            o,
            "### Calibration of LB-SOINN's probabilities on held-out instances\n\n\
             `softmax(−distance / T)` over the distances to each class's nearest node; T fitted per run on \
             one further instance per category held out of the training views (a run whose fit split has fewer \
             than {} mistakes keeps the default T = {}); {} equal-width bins.\n",
            lore::engine::calibration::MIN_FIT_MISTAKES,
            lore::config::DEFAULT_TEMPERATURE,
            lore_calibration::RELIABILITY_BINS
        );
        let _ = writeln!(
            o,
            "| preprocessing | protocol | modality | test views | fitted T: mean (range) | runs unfitted | ECE, T = 1 | MCE, T = 1 | ECE, fitted | MCE, fitted | NLL, T = 1 | NLL, fitted |"
        );
        let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|---|---|---|");
        for c in &self.calibration {
            let (lo, hi) = c
                .temperatures
                .iter()
                .fold((f32::INFINITY, 0.0f32), |(l, h), &t| (l.min(t), h.max(t)));
            let _ = writeln!(
                o,
                "| {} | {} | {} | {} | {:.3} ({:.3}–{:.3}) | {} | {:.4} | {:.3} | {:.4} | {:.3} | {:.3} | {:.3} |",
                c.preprocess.name(),
                c.protocol,
                c.modality.name(),
                c.test_views,
                c.mean_temperature(),
                lo,
                hi,
                c.unfitted_runs,
                c.before.ece,
                c.before.mce,
                c.after.ece,
                c.after.mce,
                c.nll_before,
                c.nll_after
            );
        }
        let _ = writeln!(o);
        for c in &self.calibration {
            let _ = writeln!(
                o,
                "Reliability bins, `{}` / `{}` / {} (views, mean confidence, accuracy):\n",
                c.preprocess.name(),
                c.protocol,
                c.modality.name()
            );
            let _ = writeln!(o, "| confidence | T = 1 | fitted T |");
            let _ = writeln!(o, "|---|---|---|");
            let cell = |b: &lore_calibration::ReliabilityBin| {
                if b.count == 0 {
                    "–".to_string()
                } else {
                    format!("{}, {:.3}, {:.3}", b.count, b.mean_confidence, b.accuracy)
                }
            };
            for (b, a) in c.before.bins.iter().zip(&c.after.bins) {
                let _ = writeln!(
                    o,
                    "| {:.1}–{:.1} | {} | {} |",
                    b.lower,
                    b.upper,
                    cell(b),
                    cell(a)
                );
            }
            let _ = writeln!(o);
        }
    }

    /// Modalities present, in their canonical order.
    pub fn modalities(&self) -> Vec<Modality> {
        let mut m: Vec<Modality> = self
            .sections
            .iter()
            .flat_map(|s| s.cells.iter().map(|c| c.modality))
            .collect();
        m.sort();
        m.dedup();
        m
    }

    pub fn learners(&self) -> Vec<LearnerKind> {
        let mut l: Vec<LearnerKind> = self
            .sections
            .iter()
            .flat_map(|s| s.cells.iter().map(|c| c.learner))
            .collect();
        l.sort();
        l.dedup();
        l
    }

    pub fn markdown(&self) -> String {
        let mut o = String::new();
        let s = &self.summary;
        let _ = writeln!(o, "## Evaluation of `{}`\n", self.dataset);
        let _ = writeln!(
            o,
            "{} categories, {} instances, {} views ({} with depth, {} with a mask){}. Model `{}`, {} runs per protocol, LB-SOINN k = {}, streaming LDA shrinkage {}.\n",
            s.categories,
            s.instances,
            s.views,
            s.with_depth,
            s.with_mask,
            if s.sequences.is_empty() {
                String::new()
            } else {
                format!(", sequences {}", s.sequences.join(", "))
            },
            self.model,
            self.runs,
            self.soinn_k,
            self.slda_shrinkage
        );
        for e in &self.extraction {
            let _ = writeln!(
                o,
                "- features, preprocessing `{}`: {} views, {} from the cache, {} extracted in {:.1} s ({:.0} ms per view)",
                e.preprocess, e.views, e.from_cache, e.extracted, e.seconds, e.ms_per_view
            );
        }
        for sk in &self.skipped {
            let _ = writeln!(o, "- not applicable: {sk}");
        }
        let _ = writeln!(o, "- total wall time {:.1} s\n", self.seconds);

        // Overview: accuracy per protocol and learner, one table per preprocessing × modality.
        let learners = self.learners();
        let mut pres: Vec<Preprocess> = self.sections.iter().map(|s| s.preprocess).collect();
        pres.dedup();
        for &pre in &pres {
            for m in self.modalities() {
                let _ = writeln!(
                    o,
                    "### Accuracy (%), preprocessing `{}`, modality {}\n",
                    pre.name(),
                    m.name()
                );
                let _ = write!(o, "| protocol |");
                for l in &learners {
                    let _ = write!(o, " {} |", learner_label(*l));
                }
                let _ = writeln!(o);
                let _ = writeln!(o, "|---|{}", "---|".repeat(learners.len()));
                for sec in self.sections.iter().filter(|s| s.preprocess == pre) {
                    let _ = write!(o, "| {} |", sec.protocol.name());
                    for l in &learners {
                        match sec
                            .cells
                            .iter()
                            .find(|c| c.learner == *l && c.modality == m)
                        {
                            Some(c) => {
                                let a = c.aggregate();
                                let _ = write!(o, " {} |", pct(a.accuracy_mean, a.accuracy_std));
                            }
                            None => {
                                let _ = write!(o, " – |");
                            }
                        }
                    }
                    let _ = writeln!(o);
                }
                let _ = writeln!(o);
            }
        }

        self.calibration_markdown(&mut o);

        for sec in &self.sections {
            let _ = writeln!(
                o,
                "### `{}` / `{}`: {}\n",
                sec.preprocess.name(),
                sec.protocol.name(),
                describe(&sec.protocol, sec.held_out_sequence.as_deref())
            );
            let _ = writeln!(
                o,
                "| learner | modality | accuracy % | stored vectors | of taught views | memory | learning s/run | learning ms/view | prediction ms/view |"
            );
            let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|");
            for c in &sec.cells {
                let a = c.aggregate();
                let _ = writeln!(
                    o,
                    "| {} | {} | {} | {:.0} | {:.1} % | {} | {:.2} | {:.3} | {:.3} |",
                    learner_label(c.learner),
                    c.modality.name(),
                    pct(a.accuracy_mean, a.accuracy_std),
                    a.stored_vectors,
                    100.0 * a.stored_vectors / a.train_views.max(1.0),
                    bytes(a.memory_bytes),
                    a.learn_seconds,
                    1000.0 * a.learn_seconds / a.train_views.max(1.0),
                    a.predict_ms
                );
            }
            let _ = writeln!(o);
            if sec.protocol.split == SplitKind::Incremental {
                let steps = sec.cells.first().map_or(0, |c| c.curve().len());
                let _ = writeln!(o, "Accuracy (%) after each new category:\n");
                let _ = write!(o, "| learner | modality |");
                for k in 1..=steps {
                    let _ = write!(o, " {k} |");
                }
                let _ = writeln!(o);
                let _ = writeln!(o, "|---|---|{}", "---|".repeat(steps));
                for c in &sec.cells {
                    let _ = write!(
                        o,
                        "| {} | {} |",
                        learner_label(c.learner),
                        c.modality.name()
                    );
                    for (m, _) in c.curve() {
                        let _ = write!(o, " {:.1} |", 100.0 * m);
                    }
                    let _ = writeln!(o);
                }
                let _ = writeln!(o);
            }
        }
        o
    }
}
