//! The robot's teaching loop: one session per object, views posted one at a time until the server
//! says it has enough, then commit; and the same objects bulk-loaded with every view as the
//! reference.

use std::collections::{BTreeSet, HashMap};
use std::time::Instant;

use rand::seq::SliceRandom;
use serde::Serialize;

use super::answer::{AnswerChecks, ServedAnswer};
use super::http::Api;
use super::metrics::ratio;
use super::Ctx;
use crate::eval::split::{self, Layout};
use lore_client::launcher::Server;

/// Instances drawn per category on an instance layout: three taught, one held out.
const DRAWN_PER_CATEGORY: usize = 4;

/// Which objects a run teaches and with which views, and what it tests on.
#[derive(Debug, Clone)]
pub struct TeachPlan {
    /// Objects in teaching order, each with its offered views in offering order.
    pub taught: Vec<(usize, Vec<usize>)>,
    /// Objects never taught.
    pub held_out: Vec<usize>,
    /// Views whose category accuracy is the run's accuracy.
    pub test: Vec<usize>,
}

pub fn plan(ctx: &Ctx, seed: u64) -> TeachPlan {
    let mut rng = super::rng(seed, super::Stream::Teach);
    let views = ctx.views;
    match ctx.layout {
        Layout::Instances => {
            let (mut taught, mut held_out) = (Vec::new(), Vec::new());
            for objects in split::by_category(ctx.objects).values() {
                if objects.len() < 2 {
                    continue;
                }
                let drawn = split::shuffled(objects, &mut rng);
                let drawn = &drawn[..drawn.len().min(DRAWN_PER_CATEGORY)];
                if let Some((held, rest)) = drawn.split_last() {
                    held_out.push(*held);
                    taught.extend_from_slice(rest);
                }
            }
            taught.shuffle(&mut rng);
            let taught = taught
                .into_iter()
                .map(|o| (o, split::shuffled(&ctx.objects[o].views, &mut rng)))
                .collect();
            let test = held_out
                .iter()
                .flat_map(|&o| ctx.objects[o].views.iter().copied())
                .collect();
            TeachPlan {
                taught,
                held_out,
                test,
            }
        }
        Layout::Turntable => {
            let order = split::shuffled(&(0..ctx.objects.len()).collect::<Vec<_>>(), &mut rng);
            let (held_out, taught) = order.split_at(split::turntable_held_out(order.len()));
            let taught: Vec<(usize, Vec<usize>)> = taught
                .iter()
                .map(|&o| {
                    let even: Vec<usize> = ctx.objects[o]
                        .views
                        .iter()
                        .copied()
                        .filter(|&v| split::even_pose(&views[v]))
                        .collect();
                    (o, split::shuffled(&even, &mut rng))
                })
                .collect();
            let test = taught
                .iter()
                .flat_map(|(o, _)| ctx.objects[*o].views.iter().copied())
                .filter(|&v| !split::even_pose(&views[v]))
                .collect();
            TeachPlan {
                taught,
                held_out: held_out.to_vec(),
                test,
            }
        }
    }
}

/// One teaching session.
#[derive(Debug, Clone, Serialize)]
pub struct SessionRecord {
    pub category: String,
    pub instance: String,
    pub offered: usize,
    /// Views posted before the server said `capture_more: false` (or the views ran out).
    pub captured: usize,
    /// `stored` of the commit answer.
    pub stored: Option<usize>,
    pub discarded: Option<usize>,
    /// Why the session stopped, as the server said.
    pub stop: Option<String>,
    /// Views whose answer came before training, so the status was polled.
    pub polled_views: usize,
    pub seconds: f64,
}

/// The all-views reference of one run.
#[derive(Debug, Clone, Serialize)]
pub struct BaselineRun {
    pub learned: usize,
    pub accuracy: Option<f64>,
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TeachRun {
    pub seed: u64,
    pub sessions: Vec<SessionRecord>,
    pub offered: usize,
    pub captured: usize,
    pub stored: usize,
    pub test_views: usize,
    pub accuracy: Option<f64>,
    pub baseline: Option<BaselineRun>,
    /// Accuracy as a fraction of the all-views accuracy.
    pub accuracy_vs_all: Option<f64>,
    /// Whether the server answered `?wait=true` view posts after processing them.
    pub wait_honoured: Option<bool>,
    pub seconds: f64,
}

impl TeachRun {
    pub fn stored_fraction(&self) -> Option<f64> {
        ratio(self.stored, self.offered)
    }

    pub fn captured_fraction(&self) -> Option<f64> {
        ratio(self.captured, self.offered)
    }
}

/// A network taught by sessions, kept running for the protocols that test on it.
pub struct Taught {
    pub seed: u64,
    pub server: Server,
    pub api: Api,
    pub plan: TeachPlan,
    /// Views posted to a session.
    pub captured: BTreeSet<usize>,
    /// Answers already given on this network, by view.
    pub answers: HashMap<usize, ServedAnswer>,
    pub checks: AnswerChecks,
}

impl Taught {
    /// Answers for `views`, classifying those not asked yet.
    pub fn answers_for(&mut self, views: &[usize], clients: usize, all: &[crate::eval::View]) {
        let ask: Vec<usize> = views
            .iter()
            .copied()
            .filter(|v| !self.answers.contains_key(v))
            .collect();
        let refs: Vec<&crate::eval::View> = ask.iter().map(|&v| &all[v]).collect();
        let got = self.api.classify_all(&refs, clients, &mut self.checks);
        for (v, a) in ask.into_iter().zip(got) {
            if let Some(a) = a {
                self.answers.insert(v, a);
            }
        }
    }

    /// Category accuracy over `views` among those answered.
    pub fn accuracy(&self, views: &[usize], all: &[crate::eval::View]) -> Option<f64> {
        let answered: Vec<(usize, &ServedAnswer)> = views
            .iter()
            .filter_map(|v| self.answers.get(v).map(|a| (*v, a)))
            .collect();
        let right = answered
            .iter()
            .filter(|(v, a)| a.category_right(&all[*v].category))
            .count();
        ratio(right, answered.len())
    }
}

/// Teaches the plan's objects through sessions and classifies the test views.
pub fn teach(ctx: &Ctx, seed: u64, run: usize) -> anyhow::Result<(Taught, TeachRun)> {
    let started = Instant::now();
    let plan = plan(ctx, seed);
    let server = ctx.networks.fresh(seed)?;
    let api = Api::new(server.client());
    let mut sessions = Vec::with_capacity(plan.taught.len());
    let mut captured_views = BTreeSet::new();
    for (k, (o, offered)) in plan.taught.iter().enumerate() {
        if offered.is_empty() {
            // Nothing to teach from; commit would refuse an empty session.
            continue;
        }
        let object = &ctx.objects[*o];
        let t = Instant::now();
        let id = api.teach_open(&object.category, &object.instance)?;
        let (mut captured, mut polled_views, mut stop) = (0, 0, None);
        for &v in offered {
            let step = api.teach_view(&id, &ctx.views[v])?;
            captured += 1;
            captured_views.insert(v);
            polled_views += usize::from(step.polls > 0);
            if step.status["capture_more"] == false {
                stop = step.status["stop"].as_str().map(str::to_string);
                break;
            }
        }
        let committed = api.teach_commit(&id)?;
        let record = SessionRecord {
            category: object.category.clone(),
            instance: object.instance.clone(),
            offered: offered.len(),
            captured,
            stored: committed["stored"].as_u64().map(|n| n as usize),
            discarded: committed["discarded"].as_u64().map(|n| n as usize),
            stop: stop.or_else(|| committed["report"]["stop"].as_str().map(str::to_string)),
            polled_views,
            seconds: t.elapsed().as_secs_f64(),
        };
        eprintln!(
            "[teach run {run}] {}/{} {}/{}: offered {}, captured {}, stored {}",
            k + 1,
            plan.taught.len(),
            record.category,
            record.instance,
            record.offered,
            record.captured,
            record.stored.map_or("?".into(), |n| n.to_string())
        );
        sessions.push(record);
    }
    // Asked at once after the last commit, as a robot would.
    let mut taught = Taught {
        seed,
        server,
        api,
        plan,
        captured: captured_views,
        answers: HashMap::new(),
        checks: AnswerChecks::default(),
    };
    let test = taught.plan.test.clone();
    taught.answers_for(&test, ctx.clients, ctx.views);
    let accuracy = taught.accuracy(&test, ctx.views);
    eprintln!(
        "[teach run {run}] accuracy {} on {} test views",
        accuracy.map_or("–".into(), |a| format!("{:.1} %", 100.0 * a)),
        test.len()
    );
    let record = TeachRun {
        seed,
        offered: sessions.iter().map(|s| s.offered).sum(),
        captured: sessions.iter().map(|s| s.captured).sum(),
        stored: sessions.iter().filter_map(|s| s.stored).sum(),
        sessions,
        test_views: test.len(),
        accuracy,
        baseline: None,
        accuracy_vs_all: None,
        wait_honoured: taught.api.wait_honoured(),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((taught, record))
}

/// The reference: a fresh network bulk-loaded with every offered view of the same objects (a
/// tutor's batches through `/v1/examples`), tested on the same views.
pub fn all_views(
    ctx: &Ctx,
    plan: &TeachPlan,
    seed: u64,
    run: usize,
    checks: &mut AnswerChecks,
) -> anyhow::Result<BaselineRun> {
    let started = Instant::now();
    let server = ctx.networks.fresh(seed)?;
    let api = Api::new(server.client());
    let mut learned = 0;
    for (o, offered) in &plan.taught {
        let object = &ctx.objects[*o];
        let views: Vec<&crate::eval::View> = offered.iter().map(|&v| &ctx.views[v]).collect();
        learned += api.learn(&object.category, Some(&object.instance), &views)?;
    }
    // Asked at once after the last acknowledged learn, as a robot would.
    let test: Vec<&crate::eval::View> = plan.test.iter().map(|&v| &ctx.views[v]).collect();
    let answers = api.classify_all(&test, ctx.clients, checks);
    let answered: Vec<(&crate::eval::View, &ServedAnswer)> = test
        .iter()
        .zip(&answers)
        .filter_map(|(v, a)| a.as_ref().map(|a| (*v, a)))
        .collect();
    let right = answered
        .iter()
        .filter(|(v, a)| a.category_right(&v.category))
        .count();
    let accuracy = ratio(right, answered.len());
    server.stop()?;
    eprintln!(
        "[teach run {run}] all views: {learned} learned, accuracy {}",
        accuracy.map_or("–".into(), |a| format!("{:.1} %", 100.0 * a))
    );
    Ok(BaselineRun {
        learned,
        accuracy,
        seconds: started.elapsed().as_secs_f64(),
    })
}
