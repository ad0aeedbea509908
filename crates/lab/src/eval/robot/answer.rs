//! The server's answers, read leniently: a field the server does not (yet) send is recorded as
//! absent rather than failing the evaluation, and every answer is checked for consistency.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::Value;

/// One `POST /v1/classify` answer, or one observation step (its fused belief).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServedAnswer {
    pub category: Option<String>,
    pub confidence: Option<f64>,
    pub instance: Option<String>,
    pub instance_confidence: Option<f64>,
    pub unknown: Option<bool>,
    pub unknown_score: Option<f64>,
    /// Servers before `unknown_score` sent the same measure (distance over the nearest node's
    /// threshold, > 1 outside it) under this name.
    pub novelty: Option<f64>,
    pub new_instance: Option<bool>,
    pub new_instance_score: Option<f64>,
    /// Probability that the object is of no learned category; newer servers only.
    pub p_unknown: Option<f64>,
    /// Probability that the object is none of the learned instances; newer servers only.
    pub p_new_instance: Option<f64>,
    /// The knowledge generation the answer was computed on; newer servers only.
    pub generation: Option<u64>,
    /// `Some(false)` when `category` is not the best of the ranked list (`top_k`, or an observation's
    /// `categories`); `None` without a ranked list.
    pub top_consistent: Option<bool>,
    /// The head of that ranked list, to show a violation.
    pub ranked: Vec<(String, f64)>,
    /// Observation steps only.
    pub done: Option<bool>,
    /// Why the session is done (`confidence`, `entropy`, `max_views`).
    pub stop_reason: Option<String>,
    pub views: Option<u64>,
    /// Fields expected but absent.
    pub missing: Vec<&'static str>,
}

/// Entries of a ranked list kept to show a violation.
const RANKED_KEPT: usize = 3;
/// Violations described in full per set of answers.
const EXAMPLES_KEPT: usize = 5;

/// Fields every classification answer should carry under the API contract.
const CLASSIFY_FIELDS: [&str; 8] = [
    "category",
    "confidence",
    "instance_confidence",
    "unknown",
    "unknown_score",
    "new_instance",
    "new_instance_score",
    "top_k",
];

/// Fields every observation step should carry.
const OBSERVE_FIELDS: [&str; 6] = [
    "done",
    "category",
    "confidence",
    "unknown",
    "new_instance",
    "views",
];

fn missing(v: &Value, fields: &[&'static str]) -> Vec<&'static str> {
    fields
        .iter()
        .copied()
        .filter(|f| v.get(f).is_none_or(Value::is_null))
        .collect()
}

/// Whether `category` is (one of the equally) best entries of a ranked list of `(name, probability)`.
fn is_top(category: Option<&str>, ranked: &[(String, f64)]) -> Option<bool> {
    let category = category?;
    let best = ranked.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    if ranked.is_empty() {
        // Nothing learned yet: an empty answer is consistent with an empty list.
        return Some(category.is_empty());
    }
    Some(ranked.iter().any(|(c, p)| c == category && *p >= best))
}

/// `top_k` entries: `{"category", "confidence"}`.
fn top_k(v: &Value) -> Option<Vec<(String, f64)>> {
    v.get("top_k")?.as_array().map(|list| {
        list.iter()
            .map(|e| {
                (
                    e["category"].as_str().unwrap_or_default().to_string(),
                    e["confidence"].as_f64().unwrap_or(f64::NAN),
                )
            })
            .collect()
    })
}

/// An observation's `categories`: `[[name, probability], ...]` (or objects, should that change).
fn fused_categories(v: &Value) -> Option<Vec<(String, f64)>> {
    v.get("categories")?.as_array().map(|list| {
        list.iter()
            .map(|e| match e {
                Value::Array(pair) => (
                    pair.first()
                        .and_then(Value::as_str)
                        .unwrap_or_default()
                        .to_string(),
                    pair.get(1).and_then(Value::as_f64).unwrap_or(f64::NAN),
                ),
                _ => (
                    e["category"].as_str().unwrap_or_default().to_string(),
                    e["confidence"].as_f64().unwrap_or(f64::NAN),
                ),
            })
            .collect()
    })
}

fn common(v: &Value) -> ServedAnswer {
    ServedAnswer {
        category: v["category"].as_str().map(str::to_string),
        confidence: v["confidence"].as_f64(),
        instance: v["instance"].as_str().map(str::to_string),
        instance_confidence: v["instance_confidence"].as_f64(),
        unknown: v["unknown"].as_bool(),
        unknown_score: v["unknown_score"].as_f64(),
        novelty: v["novelty"].as_f64(),
        new_instance: v["new_instance"].as_bool(),
        new_instance_score: v["new_instance_score"].as_f64(),
        p_unknown: v["p_unknown"].as_f64(),
        p_new_instance: v["p_new_instance"].as_f64(),
        generation: v["generation"].as_u64(),
        ..ServedAnswer::default()
    }
}

impl ServedAnswer {
    pub fn classification(v: &Value) -> Self {
        let mut a = common(v);
        a.rank(top_k(v));
        a.missing = missing(v, &CLASSIFY_FIELDS);
        a
    }

    pub fn observation(v: &Value) -> Self {
        let mut a = common(v);
        a.rank(fused_categories(v));
        a.done = v["done"].as_bool();
        a.stop_reason = v["stop_reason"].as_str().map(str::to_string);
        a.views = v["views"].as_u64();
        a.missing = missing(v, &OBSERVE_FIELDS);
        a
    }

    fn rank(&mut self, ranked: Option<Vec<(String, f64)>>) {
        if let Some(mut r) = ranked {
            self.top_consistent = is_top(self.category.as_deref(), &r);
            r.truncate(RANKED_KEPT);
            self.ranked = r;
        }
    }

    /// The category-level novelty score: `unknown_score`, else the older `novelty`.
    pub fn category_score(&self) -> Option<f64> {
        self.unknown_score.or(self.novelty)
    }

    pub fn category_right(&self, category: &str) -> bool {
        self.category.as_deref() == Some(category)
    }

    pub fn instance_right(&self, instance: &str) -> bool {
        self.instance.as_deref() == Some(instance)
    }
}

/// Consistency and completeness of a set of answers.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct AnswerChecks {
    pub answers: usize,
    /// Answers whose `category` is not the top of their ranked list; must be 0.
    pub top_k_violations: usize,
    /// Answers without a ranked list to check against.
    pub top_k_unchecked: usize,
    /// Requests that failed (counted, not fatal, for test views).
    pub failed_requests: usize,
    /// Answers lacking each expected field.
    pub missing: BTreeMap<String, usize>,
    /// Answers carrying each optional field of newer servers (`p_unknown`, `p_new_instance`,
    /// `generation`); absent ones are not failures, so they are counted apart from `missing`.
    pub optional: BTreeMap<String, usize>,
    /// Lowest and highest `generation` answered on, where answers carried one.
    pub generations: Option<(u64, u64)>,
    /// The first few violations: what was asked, the answer's category and its ranked list.
    pub violation_examples: Vec<String>,
}

impl AnswerChecks {
    /// Counts `a`, the answer about `what` (a view's file).
    pub fn add(&mut self, a: &ServedAnswer, what: &std::path::Path) {
        self.answers += 1;
        match a.top_consistent {
            Some(false) => {
                self.top_k_violations += 1;
                if self.violation_examples.len() < EXAMPLES_KEPT {
                    let ranked: Vec<String> = a
                        .ranked
                        .iter()
                        .map(|(c, p)| format!("{c} {p:.4}"))
                        .collect();
                    self.violation_examples.push(format!(
                        "{}: category {:?}, ranked [{}]",
                        what.display(),
                        a.category.as_deref().unwrap_or(""),
                        ranked.join(", ")
                    ));
                }
            }
            None => self.top_k_unchecked += 1,
            Some(true) => {}
        }
        for f in &a.missing {
            *self.missing.entry((*f).to_string()).or_insert(0) += 1;
        }
        for (f, present) in [
            ("p_unknown", a.p_unknown.is_some()),
            ("p_new_instance", a.p_new_instance.is_some()),
            ("generation", a.generation.is_some()),
        ] {
            if present {
                *self.optional.entry(f.to_string()).or_insert(0) += 1;
            }
        }
        if let Some(g) = a.generation {
            self.widen_generations(g, g);
        }
    }

    fn widen_generations(&mut self, lo: u64, hi: u64) {
        self.generations = Some(match self.generations {
            Some((a, b)) => (a.min(lo), b.max(hi)),
            None => (lo, hi),
        });
    }

    pub fn merge(&mut self, other: &AnswerChecks) {
        self.answers += other.answers;
        self.top_k_violations += other.top_k_violations;
        self.top_k_unchecked += other.top_k_unchecked;
        self.failed_requests += other.failed_requests;
        for (f, n) in &other.missing {
            *self.missing.entry(f.clone()).or_insert(0) += n;
        }
        for (f, n) in &other.optional {
            *self.optional.entry(f.clone()).or_insert(0) += n;
        }
        if let Some((lo, hi)) = other.generations {
            self.widen_generations(lo, hi);
        }
        let room = EXAMPLES_KEPT.saturating_sub(self.violation_examples.len());
        self.violation_examples
            .extend(other.violation_examples.iter().take(room).cloned());
    }

    /// Fields no answer carried at all.
    pub fn never_sent(&self) -> Vec<&str> {
        self.missing
            .iter()
            .filter(|(_, &n)| n == self.answers && n > 0)
            .map(|(f, _)| f.as_str())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn old_answers_are_read_with_their_gaps_recorded() {
        let v = json!({
            "category": "cup", "instance": "cup1", "confidence": 0.9, "instance_confidence": 0.8,
            "unknown": false, "novelty": 0.4,
            "top_k": [{"category": "cup", "confidence": 0.9}, {"category": "pear", "confidence": 0.1}]
        });
        let a = ServedAnswer::classification(&v);
        assert_eq!(a.top_consistent, Some(true));
        assert_eq!(a.category_score(), Some(0.4));
        assert_eq!(a.new_instance, None);
        assert_eq!((a.p_unknown, a.generation), (None, None));
        assert_eq!(
            a.missing,
            vec!["unknown_score", "new_instance", "new_instance_score"]
        );
        let mut checks = AnswerChecks::default();
        checks.add(&a, std::path::Path::new("cup1-000-000.jpg"));
        assert_eq!(checks.top_k_violations, 0);
        assert_eq!(
            checks.never_sent(),
            vec!["new_instance", "new_instance_score", "unknown_score"]
        );
    }

    #[test]
    fn a_category_below_the_top_is_a_violation() {
        let v = json!({"category": "pear",
            "top_k": [{"category": "cup", "confidence": 0.6}, {"category": "pear", "confidence": 0.4}]});
        let wrong = ServedAnswer::classification(&v);
        assert_eq!(wrong.top_consistent, Some(false));
        let mut checks = AnswerChecks::default();
        checks.add(&wrong, std::path::Path::new("pear1.jpg"));
        assert_eq!(checks.top_k_violations, 1);
        assert_eq!(
            checks.violation_examples,
            vec![r#"pear1.jpg: category "pear", ranked [cup 0.6000, pear 0.4000]"#]
        );
        let tie = json!({"category": "pear",
            "top_k": [{"category": "cup", "confidence": 0.5}, {"category": "pear", "confidence": 0.5}]});
        assert_eq!(
            ServedAnswer::classification(&tie).top_consistent,
            Some(true)
        );
        let fused = json!({"category": "cup", "done": true, "views": 2,
            "categories": [["cup", 0.97], ["pear", 0.03]]});
        let newer = json!({"category": "cup", "p_unknown": 0.01, "p_new_instance": 0.2,
            "generation": 7, "top_k": [{"category": "cup", "confidence": 1.0}]});
        let n = ServedAnswer::classification(&newer);
        assert_eq!(
            (n.p_unknown, n.p_new_instance, n.generation),
            (Some(0.01), Some(0.2), Some(7))
        );
        checks.add(&n, std::path::Path::new("cup1.jpg"));
        assert_eq!(
            (checks.optional["generation"], checks.generations),
            (1, Some((7, 7)))
        );
        let o = ServedAnswer::observation(&fused);
        assert_eq!(
            (o.top_consistent, o.done, o.views),
            (Some(true), Some(true), Some(2))
        );
    }
}
