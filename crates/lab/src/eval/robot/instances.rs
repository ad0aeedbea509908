//! Instance-level novelty on the taught network: does the server tell an object it was never taught
//! from an unseen view of one it was?

use serde::Serialize;

use super::metrics::{auroc, rate, ratio};
use super::pooled::Sample;
use super::teach::Taught;
use super::Ctx;
use crate::eval::split::{self, Layout};

/// Which views are the negatives, (b).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SeenViews {
    /// Views of taught instances never posted to their session.
    NotCaptured,
    /// Odd poses of taught objects (only even ones are offered).
    OddPoses,
}

#[derive(Debug, Clone, Serialize)]
pub struct InstancesRun {
    pub seed: u64,
    pub negatives: SeenViews,
    /// (a): views of objects never taught.
    pub new_views: usize,
    /// (b): unseen views of taught objects.
    pub seen_views: usize,
    /// AUROC of `new_instance_score`, (a) positive.
    pub auroc: Option<f64>,
    /// `new_instance: true` on (a) and on (b).
    pub new_instance_rate_new: Option<f64>,
    pub new_instance_rate_seen: Option<f64>,
    /// `unknown: true` on (a) and (b): a new instance should not be a new category on an instance
    /// layout, while on a turntable layout it is one.
    pub unknown_rate_new: Option<f64>,
    pub unknown_rate_seen: Option<f64>,
    /// Instance accuracy on (b).
    pub instance_accuracy_seen: Option<f64>,
    #[serde(skip)]
    pub scores: (Vec<f64>, Vec<f64>),
    /// Every answer with its truth, for the figures pooled over runs.
    #[serde(skip)]
    pub samples: Vec<Sample>,
}

pub fn instances(ctx: &Ctx, taught: &mut Taught, run: usize) -> InstancesRun {
    let new: Vec<usize> = taught
        .plan
        .held_out
        .iter()
        .flat_map(|&o| ctx.objects[o].views.iter().copied())
        .collect();
    let (negatives, seen): (SeenViews, Vec<usize>) = match ctx.layout {
        Layout::Instances => (
            SeenViews::NotCaptured,
            taught
                .plan
                .taught
                .iter()
                .flat_map(|(_, offered)| offered.iter().copied())
                .filter(|v| !taught.captured.contains(v))
                .collect(),
        ),
        Layout::Turntable => (
            SeenViews::OddPoses,
            taught
                .plan
                .taught
                .iter()
                .flat_map(|(o, _)| ctx.objects[*o].views.iter().copied())
                .filter(|&v| !split::even_pose(&ctx.views[v]))
                .collect(),
        ),
    };
    let mut ask = new.clone();
    ask.extend_from_slice(&seen);
    taught.answers_for(&ask, ctx.clients, ctx.views);
    let answers = |vs: &[usize]| -> Vec<(usize, &super::answer::ServedAnswer)> {
        vs.iter()
            .filter_map(|v| taught.answers.get(v).map(|a| (*v, a)))
            .collect()
    };
    let (a, b) = (answers(&new), answers(&seen));
    let score = |xs: &[(usize, &super::answer::ServedAnswer)]| -> Vec<f64> {
        xs.iter()
            .filter_map(|(_, a)| a.new_instance_score)
            .collect()
    };
    let scores = (score(&a), score(&b));
    let right = b
        .iter()
        .filter(|(v, ans)| ans.instance_right(&ctx.views[*v].instance))
        .count();
    // (a) are new instances, and new categories too where every category has one instance.
    let new_category_learned = ctx.layout == Layout::Instances;
    let samples = a
        .iter()
        .map(|(v, x)| Sample::new(x, &ctx.views[*v], new_category_learned, false))
        .chain(
            b.iter()
                .map(|(v, x)| Sample::new(x, &ctx.views[*v], true, true)),
        )
        .collect();
    let out = InstancesRun {
        seed: taught.seed,
        negatives,
        new_views: a.len(),
        seen_views: b.len(),
        auroc: auroc(&scores.0, &scores.1),
        new_instance_rate_new: rate(a.iter().map(|(_, x)| x.new_instance)),
        new_instance_rate_seen: rate(b.iter().map(|(_, x)| x.new_instance)),
        unknown_rate_new: rate(a.iter().map(|(_, x)| x.unknown)),
        unknown_rate_seen: rate(b.iter().map(|(_, x)| x.unknown)),
        instance_accuracy_seen: ratio(right, b.len()),
        scores,
        samples,
    };
    eprintln!(
        "[instances run {run}] {} new-object views, {} unseen views of taught objects, AUROC {}",
        out.new_views,
        out.seen_views,
        out.auroc
            .map_or("– (no new_instance_score)".into(), |x| format!("{x:.3}"))
    );
    out
}
