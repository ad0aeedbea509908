//! Figures pooled over every fold's (or run's) answers.
//!
//! A robot has one threshold, the server's: it reads `unknown` and `new_instance` as they come and
//! never sees a fold. The per-fold mean ± std says how much the figures move from network to
//! network; the pooled figures say what a robot meets over all of them together, under that one
//! threshold (and one score scale for the AUROC).

use std::fmt::Write;

use serde::Serialize;

use super::answer::ServedAnswer;
use super::metrics::{auroc, calibration, event_calibration, rate, ratio, Calibration};

/// One answer with the truth about the view it was about.
#[derive(Debug, Clone)]
pub struct Sample {
    pub answer: ServedAnswer,
    pub category: String,
    pub instance: String,
    /// Whether the network learned the view's category, and its instance.
    pub category_learned: bool,
    pub instance_learned: bool,
}

impl Sample {
    pub fn new(
        answer: &ServedAnswer,
        view: &crate::eval::View,
        category_learned: bool,
        instance_learned: bool,
    ) -> Self {
        Self {
            answer: answer.clone(),
            category: view.category.clone(),
            instance: view.instance.clone(),
            category_learned,
            instance_learned,
        }
    }
}

/// The figures of one novelty level over pooled answers.
#[derive(Debug, Clone, Serialize)]
pub struct Level {
    /// Answers about objects new at this level (positives) and about learned ones.
    pub novel: usize,
    pub learned: usize,
    /// AUROC of the level's score (`unknown_score`, else `novelty`; `new_instance_score`), new
    /// positive.
    pub auroc: Option<f64>,
    /// The level's flag (`unknown`; `new_instance`) on new and on learned answers.
    pub flag_rate_novel: Option<f64>,
    pub flag_rate_learned: Option<f64>,
    /// The label's accuracy (`category`; `instance`) on learned answers.
    pub accuracy_learned: Option<f64>,
    /// Reliability of `confidence` (`instance_confidence`) on answers about learned categories;
    /// `None` when no answer carried it.
    pub confidence: Option<Calibration>,
    /// Reliability of `p_unknown` (`p_new_instance`) against the object being new at this level;
    /// `None` when no answer carried it (servers before these fields).
    pub probability: Option<Calibration>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Pooled {
    pub answers: usize,
    pub category: Level,
    pub instance: Level,
}

/// `None` for a calibration no sample had a value for.
fn present(c: Calibration, samples: usize) -> Option<Calibration> {
    (c.absent < samples).then_some(c)
}

fn level(
    samples: &[&Sample],
    learned: impl Fn(&Sample) -> bool,
    score: impl Fn(&ServedAnswer) -> Option<f64>,
    flag: impl Fn(&ServedAnswer) -> Option<bool>,
    right: impl Fn(&Sample) -> bool,
    confidence: impl Fn(&ServedAnswer) -> Option<f64>,
    probability: impl Fn(&ServedAnswer) -> Option<f64>,
) -> Level {
    let (old, new): (Vec<&Sample>, Vec<&Sample>) = samples.iter().partition(|s| learned(s));
    let scores = |xs: &[&Sample]| -> Vec<f64> {
        xs.iter()
            .filter_map(|s| score(&s.answer))
            .filter(|x| x.is_finite())
            .collect()
    };
    // Confidence is judged where a right answer exists: on views of learned categories.
    let confident: Vec<(Option<f64>, bool)> = samples
        .iter()
        .filter(|s| s.category_learned)
        .map(|s| (confidence(&s.answer), right(s)))
        .collect();
    let events: Vec<(Option<f64>, bool)> = samples
        .iter()
        .map(|s| (probability(&s.answer), !learned(s)))
        .collect();
    Level {
        novel: new.len(),
        learned: old.len(),
        auroc: auroc(&scores(&new), &scores(&old)),
        flag_rate_novel: rate(new.iter().map(|s| flag(&s.answer))),
        flag_rate_learned: rate(old.iter().map(|s| flag(&s.answer))),
        accuracy_learned: ratio(old.iter().filter(|s| right(s)).count(), old.len()),
        confidence: present(calibration(&confident), confident.len()),
        probability: present(event_calibration(&events), events.len()),
    }
}

/// The pooled figures of every sample of every fold.
pub fn pooled<'a>(samples: impl IntoIterator<Item = &'a Sample>) -> Pooled {
    let all: Vec<&Sample> = samples.into_iter().collect();
    Pooled {
        answers: all.len(),
        category: level(
            &all,
            |s| s.category_learned,
            ServedAnswer::category_score,
            |a| a.unknown,
            |s| s.answer.category_right(&s.category),
            |a| a.confidence,
            |a| a.p_unknown,
        ),
        instance: level(
            &all,
            |s| s.instance_learned,
            |a| a.new_instance_score,
            |a| a.new_instance,
            |s| s.answer.instance_right(&s.instance),
            |a| a.instance_confidence,
            |a| a.p_new_instance,
        ),
    }
}

fn pct(x: Option<f64>) -> String {
    x.map_or("–".into(), |x| format!("{:.1}", 100.0 * x))
}

fn ece(c: &Option<Calibration>) -> String {
    c.as_ref()
        .map_or("–".into(), |c| format!("{:.4}", c.reliability.ece))
}

fn wrong(c: &Option<Calibration>) -> String {
    c.as_ref()
        .map_or("–".into(), |c| c.overconfident_wrong.to_string())
}

/// The pooled table: one row per level, `what` naming what was pooled.
pub fn markdown(o: &mut String, what: &str, p: &Pooled) {
    let _ = writeln!(
        o,
        "Pooled over {what} ({} answers), at the server's one threshold: flags as answered, one AUROC of the score over every answer, one ECE over every answer (\"wrong ≥ 0.999\": wrong answers at confidence ≥ 0.999; for a probability, on the wrong side of 0.999 / 0.001).\n",
        p.answers
    );
    let _ = writeln!(
        o,
        "| level | new / learned answers | AUROC of the score | flag on new % | flag on learned % | accuracy on learned % | ECE of confidence | wrong ≥ 0.999 | ECE of probability | wrong ≥ 0.999 |"
    );
    let _ = writeln!(o, "|---|---|---|---|---|---|---|---|---|---|");
    for (name, l) in [
        (
            "category (`unknown`, `confidence`, `p_unknown`)",
            &p.category,
        ),
        (
            "instance (`new_instance`, `instance_confidence`, `p_new_instance`)",
            &p.instance,
        ),
    ] {
        let _ = writeln!(
            o,
            "| {name} | {} / {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            l.novel,
            l.learned,
            l.auroc.map_or("–".into(), |x| format!("{x:.3}")),
            pct(l.flag_rate_novel),
            pct(l.flag_rate_learned),
            pct(l.accuracy_learned),
            ece(&l.confidence),
            wrong(&l.confidence),
            ece(&l.probability),
            wrong(&l.probability),
        );
    }
    let _ = writeln!(o);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(
        category: &str,
        answer: &str,
        score: f64,
        unknown: bool,
        category_learned: bool,
    ) -> Sample {
        Sample {
            answer: ServedAnswer {
                category: Some(answer.into()),
                confidence: Some(0.9),
                unknown: Some(unknown),
                unknown_score: Some(score),
                ..ServedAnswer::default()
            },
            category: category.into(),
            instance: format!("{category}1"),
            category_learned,
            instance_learned: false,
        }
    }

    #[test]
    fn folds_are_pooled_under_one_threshold() {
        let fold_a = [
            sample("cup", "cup", 0.2, false, true),
            sample("cow", "dog", 1.5, true, false),
        ];
        let fold_b = [
            sample("pear", "apple", 0.9, true, true),
            sample("dog", "cow", 1.1, false, false),
        ];
        let p = pooled(fold_a.iter().chain(&fold_b));
        assert_eq!((p.answers, p.category.novel, p.category.learned), (4, 2, 2));
        assert_eq!(p.category.auroc, Some(1.0));
        assert_eq!(p.category.flag_rate_novel, Some(0.5));
        assert_eq!(p.category.flag_rate_learned, Some(0.5));
        assert_eq!(p.category.accuracy_learned, Some(0.5));
        assert!(p.category.confidence.is_some());
        // No answer carried p_unknown: no probability figures rather than zeros.
        assert!(p.category.probability.is_none());
        assert_eq!(p.instance.auroc, None);
        let mut md = String::new();
        markdown(&mut md, "2 folds", &p);
        assert!(
            md.contains("| 2 / 2 | 1.000 | 50.0 | 50.0 | 50.0 |"),
            "{md}"
        );
    }
}
