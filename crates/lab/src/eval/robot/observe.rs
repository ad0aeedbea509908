//! Looking again: observation sessions on the taught network, random views posted one at a time
//! until the server says the fused belief is settled.

use serde::Serialize;

use super::answer::{AnswerChecks, ServedAnswer};
use super::metrics::{rate, ratio};
use super::teach::Taught;
use super::Ctx;
use crate::eval::split::{self, Layout};

/// Views a session may use, as the server's default observation policy.
pub const MAX_VIEWS: usize = 5;

/// Which objects a group of sessions looks at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Group {
    /// Held-out instances of taught categories: accuracy is the category's.
    NewInstances,
    /// Odd (never offered) poses of taught objects.
    TaughtObjects,
    /// Objects never taught: only the unknown and new-instance rates mean anything.
    NewObjects,
}

impl Group {
    pub fn label(self) -> &'static str {
        match self {
            Group::NewInstances => "held-out instances of taught categories",
            Group::TaughtObjects => "taught objects, unseen poses",
            Group::NewObjects => "objects never taught",
        }
    }

    fn known_category(self) -> bool {
        self != Group::NewObjects
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ObserveGroup {
    pub group: Group,
    pub sessions: usize,
    /// Fused category right (taught categories only).
    pub accuracy: Option<f64>,
    /// Category right on the first view alone, for comparison.
    pub first_view_accuracy: Option<f64>,
    pub mean_views: Option<f64>,
    /// Sessions the server called done within `MAX_VIEWS`.
    pub done_rate: Option<f64>,
    /// Sessions done because the evidence was enough, not because the views ran out (`stop_reason`
    /// other than `max_views`).
    pub settled_rate: Option<f64>,
    pub unknown_rate: Option<f64>,
    pub new_instance_rate: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObserveRun {
    pub seed: u64,
    pub groups: Vec<ObserveGroup>,
}

struct Outcome {
    category: String,
    first: Option<ServedAnswer>,
    last: Option<ServedAnswer>,
    posted: usize,
}

fn session(
    taught: &Taught,
    views: &[usize],
    ctx: &Ctx,
    checks: &mut AnswerChecks,
) -> anyhow::Result<Outcome> {
    let id = taught.api.observe_open()?;
    let (mut first, mut last, mut posted) = (None, None, 0);
    for &v in views.iter().take(MAX_VIEWS) {
        let answer = taught.api.observe_view(&id, &ctx.views[v])?;
        posted += 1;
        checks.add(&answer, &ctx.views[v].rgb);
        let done = answer.done == Some(true);
        if first.is_none() {
            first = Some(answer.clone());
        }
        last = Some(answer);
        if done {
            break;
        }
    }
    taught.api.observe_close(&id)?;
    Ok(Outcome {
        category: views
            .first()
            .map(|&v| ctx.views[v].category.clone())
            .unwrap_or_default(),
        first,
        last,
        posted,
    })
}

fn summarise(group: Group, outcomes: &[Outcome]) -> ObserveGroup {
    let known = group.known_category();
    let right = |pick: fn(&Outcome) -> Option<&ServedAnswer>| {
        known
            .then(|| {
                ratio(
                    outcomes
                        .iter()
                        .filter(|o| pick(o).is_some_and(|a| a.category_right(&o.category)))
                        .count(),
                    outcomes.len(),
                )
            })
            .flatten()
    };
    ObserveGroup {
        group,
        sessions: outcomes.len(),
        accuracy: right(|o| o.last.as_ref()),
        first_view_accuracy: right(|o| o.first.as_ref()),
        mean_views: ratio(outcomes.iter().map(|o| o.posted).sum(), outcomes.len()),
        done_rate: rate(
            outcomes
                .iter()
                .map(|o| o.last.as_ref().and_then(|a| a.done)),
        ),
        settled_rate: rate(outcomes.iter().map(|o| {
            o.last
                .as_ref()
                .and_then(|a| match (a.done, a.stop_reason.as_deref()) {
                    (Some(false), _) => Some(false),
                    (_, Some(reason)) => Some(reason != "max_views"),
                    _ => None,
                })
        })),
        unknown_rate: rate(
            outcomes
                .iter()
                .map(|o| o.last.as_ref().and_then(|a| a.unknown)),
        ),
        new_instance_rate: rate(
            outcomes
                .iter()
                .map(|o| o.last.as_ref().and_then(|a| a.new_instance)),
        ),
    }
}

pub fn observe(
    ctx: &Ctx,
    taught: &Taught,
    run: usize,
    checks: &mut AnswerChecks,
) -> anyhow::Result<ObserveRun> {
    let mut rng = super::rng(taught.seed, super::Stream::Observe);
    let held: Vec<Vec<usize>> = taught
        .plan
        .held_out
        .iter()
        .map(|&o| ctx.objects[o].views.clone())
        .collect();
    let groups: Vec<(Group, Vec<Vec<usize>>)> = match ctx.layout {
        Layout::Instances => vec![(Group::NewInstances, held)],
        Layout::Turntable => vec![
            (
                Group::TaughtObjects,
                taught
                    .plan
                    .taught
                    .iter()
                    .map(|(o, _)| {
                        ctx.objects[*o]
                            .views
                            .iter()
                            .copied()
                            .filter(|&v| !split::even_pose(&ctx.views[v]))
                            .collect()
                    })
                    .collect(),
            ),
            (Group::NewObjects, held),
        ],
    };
    let mut out = Vec::new();
    for (group, objects) in groups {
        let mut outcomes = Vec::with_capacity(objects.len());
        for views in objects {
            let order = split::shuffled(&views, &mut rng);
            outcomes.push(session(taught, &order, ctx, checks)?);
        }
        let g = summarise(group, &outcomes);
        eprintln!(
            "[observe run {run}] {}: {} sessions, fused accuracy {}, {:.2} views per session",
            group.label(),
            g.sessions,
            g.accuracy
                .map_or("–".into(), |a| format!("{:.1} %", 100.0 * a)),
            g.mean_views.unwrap_or(0.0)
        );
        out.push(g);
    }
    Ok(ObserveRun {
        seed: taught.seed,
        groups: out,
    })
}
