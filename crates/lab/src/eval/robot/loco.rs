//! Leave one category out: does the server call a category it never learned unknown, and does it
//! keep calling a new instance of a learned category by that category? One fresh network per
//! held-out category.

use std::time::Instant;

use rand::seq::SliceRandom;
use serde::Serialize;

use super::answer::{AnswerChecks, ServedAnswer};
use super::metrics::{auroc, rate, ratio};
use super::pooled::Sample;
use super::split;
use super::Ctx;
use crate::eval::View;

/// Views learned per instance of a known category.
pub const VIEWS_PER_INSTANCE: usize = 10;

#[derive(Debug, Clone, Serialize)]
pub struct LocoFold {
    pub seed: u64,
    pub held_out_category: String,
    pub learned: usize,
    /// Views of the held-out instance of each known category ("known category, new instance").
    pub known_views: usize,
    /// Views of the held-out category ("new category").
    pub novel_views: usize,
    /// AUROC of the category-level score, new category positive.
    pub auroc: Option<f64>,
    /// `unknown: true` on new-category views (true positives) and new-instance views (false
    /// positives), at the server's own threshold.
    pub tpr: Option<f64>,
    pub fpr: Option<f64>,
    /// Category accuracy on the new-instance views.
    pub known_accuracy: Option<f64>,
    /// Answers that carried `unknown_score`; the rest were scored by `novelty`, where present.
    pub with_unknown_score: usize,
    #[serde(skip)]
    pub scores: (Vec<f64>, Vec<f64>),
    /// Every answer with its truth, for the figures pooled over folds.
    #[serde(skip)]
    pub samples: Vec<Sample>,
}

/// Fold `index` of the run with `seed`: `held_category` is never learned.
pub fn fold(
    ctx: &Ctx,
    seed: u64,
    index: usize,
    held_category: &str,
    checks: &mut AnswerChecks,
) -> anyhow::Result<LocoFold> {
    let started = Instant::now();
    let mut rng = super::rng(seed, super::Stream::Loco(index));
    let mut learn: Vec<(usize, Vec<usize>)> = Vec::new();
    let mut known_test: Vec<usize> = Vec::new();
    let mut novel_test: Vec<usize> = Vec::new();
    for (category, objects) in split::by_category(ctx.objects) {
        if category == held_category {
            novel_test.extend(objects.iter().flat_map(|&o| ctx.objects[o].views.clone()));
            continue;
        }
        let order = split::shuffled(&objects, &mut rng);
        if let Some((held, rest)) = order.split_first() {
            known_test.extend_from_slice(&ctx.objects[*held].views);
            for &o in rest {
                let mut views = split::shuffled(&ctx.objects[o].views, &mut rng);
                views.truncate(VIEWS_PER_INSTANCE);
                learn.push((o, views));
            }
        }
    }
    // A tutor bulk-loading: instances in random order, categories mixed.
    learn.shuffle(&mut rng);
    let (server, api, learned) = ctx.bulk_loaded(seed, &learn)?;
    let ask = |vs: &[usize], checks: &mut AnswerChecks| -> Vec<(usize, ServedAnswer)> {
        let refs: Vec<&View> = vs.iter().map(|&v| &ctx.views[v]).collect();
        vs.iter()
            .copied()
            .zip(api.classify_all(&refs, ctx.clients, checks))
            .filter_map(|(v, a)| a.map(|a| (v, a)))
            .collect()
    };
    let known = ask(&known_test, checks);
    let novel = ask(&novel_test, checks);
    server.stop()?;
    let score = |xs: &[(usize, ServedAnswer)]| -> Vec<f64> {
        xs.iter().filter_map(|(_, a)| a.category_score()).collect()
    };
    let scores = (score(&novel), score(&known));
    let right = known
        .iter()
        .filter(|(v, a)| a.category_right(&ctx.views[*v].category))
        .count();
    // Known views: the category was learned, the instance not; novel views: neither.
    let samples = known
        .iter()
        .map(|(v, a)| Sample::new(a, &ctx.views[*v], true, false))
        .chain(
            novel
                .iter()
                .map(|(v, a)| Sample::new(a, &ctx.views[*v], false, false)),
        )
        .collect();
    let out = LocoFold {
        seed,
        held_out_category: held_category.to_string(),
        learned,
        known_views: known.len(),
        novel_views: novel.len(),
        auroc: auroc(&scores.0, &scores.1),
        tpr: rate(novel.iter().map(|(_, a)| a.unknown)),
        fpr: rate(known.iter().map(|(_, a)| a.unknown)),
        known_accuracy: ratio(right, known.len()),
        with_unknown_score: known
            .iter()
            .chain(&novel)
            .filter(|(_, a)| a.unknown_score.is_some())
            .count(),
        scores,
        samples,
    };
    eprintln!(
        "[loco seed {seed}] {held_category} held out: {learned} learned, AUROC {}, TPR {}, FPR {} ({:.1} s)",
        out.auroc.map_or("–".into(), |x| format!("{x:.3}")),
        out.tpr.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x)),
        out.fpr.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x)),
        started.elapsed().as_secs_f64()
    );
    Ok(out)
}
