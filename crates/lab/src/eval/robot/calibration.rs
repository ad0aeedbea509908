//! How far the answers' confidences can be trusted: leave one instance per category out, the rest
//! learned from a few views each, and reliability of `confidence` (category) and
//! `instance_confidence` (instance) on views the server never saw.

use rand::seq::SliceRandom;
use serde::Serialize;

use super::answer::AnswerChecks;
use super::metrics::{calibration, event_calibration, ratio, Calibration};
use super::pooled::Sample;
use super::split;
use super::Ctx;
use crate::eval::View;

/// Views learned per instance, one network each.
pub const VIEW_COUNTS: [usize; 2] = [6, 3];

/// One run at one view count: `(confidence, correct)` per answer.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationRun {
    pub seed: u64,
    pub views_per_instance: usize,
    pub learned: usize,
    /// Category accuracy on the held-out instances.
    pub accuracy: Option<f64>,
    pub category: Calibration,
    pub instance: Calibration,
    /// Reliability of `p_unknown` (every view asked is of a learned category, so the event never
    /// holds here: this is how far `p_unknown` stays from 0) and of `p_new_instance` (held-out
    /// instances new, not-learned views of learned instances not); `None` from servers without them.
    pub p_unknown: Option<Calibration>,
    pub p_new_instance: Option<Calibration>,
    /// Every answer with its truth, for the figures pooled over runs.
    #[serde(skip)]
    pub samples: Vec<Sample>,
    #[serde(skip)]
    pub category_samples: Vec<(Option<f64>, bool)>,
    #[serde(skip)]
    pub instance_samples: Vec<(Option<f64>, bool)>,
}

pub fn run(
    ctx: &Ctx,
    seed: u64,
    views_per_instance: usize,
    checks: &mut AnswerChecks,
) -> anyhow::Result<CalibrationRun> {
    let mut rng = super::rng(seed, super::Stream::Calibration(views_per_instance));
    let mut learn: Vec<(usize, Vec<usize>)> = Vec::new();
    let mut held_views: Vec<usize> = Vec::new();
    let mut unlearned_views: Vec<usize> = Vec::new();
    for objects in split::by_category(ctx.objects).values() {
        let order = split::shuffled(objects, &mut rng);
        if let Some((held, rest)) = order.split_first() {
            held_views.extend_from_slice(&ctx.objects[*held].views);
            for &o in rest {
                let views = split::shuffled(&ctx.objects[o].views, &mut rng);
                let (taught, unseen) = views.split_at(views_per_instance.min(views.len()));
                learn.push((o, taught.to_vec()));
                unlearned_views.extend_from_slice(unseen);
            }
        }
    }
    learn.shuffle(&mut rng);
    let (server, api, learned) = ctx.bulk_loaded(seed, &learn)?;
    let refs: Vec<&View> = held_views
        .iter()
        .chain(&unlearned_views)
        .map(|&v| &ctx.views[v])
        .collect();
    let answers = api.classify_all(&refs, ctx.clients, checks);
    server.stop()?;
    let (held, unlearned) = answers.split_at(held_views.len());
    let mut category_samples = Vec::new();
    let mut instance_samples = Vec::new();
    let mut samples = Vec::new();
    for (&v, a) in held_views.iter().zip(held) {
        if let Some(a) = a {
            samples.push(Sample::new(a, &ctx.views[v], true, false));
            category_samples.push((a.confidence, a.category_right(&ctx.views[v].category)));
            // No instance answer can be right for an instance never learned.
            instance_samples.push((a.instance_confidence, false));
        }
    }
    for (&v, a) in unlearned_views.iter().zip(unlearned) {
        if let Some(a) = a {
            samples.push(Sample::new(a, &ctx.views[v], true, true));
            instance_samples.push((
                a.instance_confidence,
                a.instance_right(&ctx.views[v].instance),
            ));
        }
    }
    let probability = |p: fn(&Sample) -> (Option<f64>, bool)| {
        let events: Vec<(Option<f64>, bool)> = samples.iter().map(p).collect();
        let c = event_calibration(&events);
        (c.absent < events.len()).then_some(c)
    };
    let p_unknown = probability(|s| (s.answer.p_unknown, !s.category_learned));
    let p_new_instance = probability(|s| (s.answer.p_new_instance, !s.instance_learned));
    let out = CalibrationRun {
        seed,
        views_per_instance,
        learned,
        accuracy: ratio(
            category_samples.iter().filter(|s| s.1).count(),
            category_samples.len(),
        ),
        category: calibration(&category_samples),
        instance: calibration(&instance_samples),
        p_unknown,
        p_new_instance,
        samples,
        category_samples,
        instance_samples,
    };
    eprintln!(
        "[calibration seed {seed}] {views_per_instance} views per instance: {learned} learned, category ECE {:.3}, instance ECE {:.3}",
        out.category.reliability.ece, out.instance.reliability.ece
    );
    Ok(out)
}
