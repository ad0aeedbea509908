//! The robot loop's requests over the client of lore-client: dataset views in, typed answers out, many
//! at once, and teaching views that wait until the session has processed them.

use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use serde_json::Value;

use super::answer::{AnswerChecks, ServedAnswer};
use crate::eval::dataset::View;
use lore_client::{Client, Crop};

/// Crops per `/v1/examples` request; below the server's default `--max-examples-per-request`.
const LEARN_BATCH: usize = 48;
/// How long the fallback waits for a teaching session to finish training on its views.
const TRAIN_TIMEOUT: Duration = Duration::from_secs(120);
/// How long the first teaching view's status is watched for moving on by itself.
const WAIT_PROBE: Duration = Duration::from_secs(1);
/// A status unchanged this long is settled whatever its state says: a guard against waiting on a
/// session that rests in `training` or `capturing` because it wants more views.
const SETTLED: Duration = Duration::from_secs(2);

/// What the server does with `?wait=true`, learned from its first teaching view.
const WAIT_UNKNOWN: u8 = 0;
const WAIT_HONOURED: u8 = 1;
const WAIT_IGNORED: u8 = 2;

/// A crop the evaluation made (a relit or re-backgrounded copy), with what it is a copy of, for
/// messages and checks.
pub type MadeCrop = (std::path::PathBuf, Crop);

/// `f` of every item from `threads` threads at once, in the order of `items`; `None` only where a
/// thread stopped (a panic in `f`).
pub fn parallel<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<Option<R>> {
    let next = AtomicUsize::new(0);
    let mut slots: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads.max(1))
            .map(|_| {
                s.spawn(|| {
                    let mut got = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= items.len() {
                            break got;
                        }
                        got.push((i, f(&items[i])));
                    }
                })
            })
            .collect();
        for w in workers {
            // A worker only panics if `f` does; its items stay `None`.
            for (i, r) in w.join().unwrap_or_default() {
                slots[i] = Some(r);
            }
        }
    });
    slots
}

/// Answers from results, failures counted in `checks` and the first one reported.
fn tally<'a>(
    got: Vec<Option<anyhow::Result<ServedAnswer>>>,
    names: impl Iterator<Item = &'a std::path::Path>,
    checks: &mut AnswerChecks,
) -> Vec<Option<ServedAnswer>> {
    let total = got.len();
    let mut failures = Vec::new();
    let slots: Vec<Option<ServedAnswer>> = got
        .into_iter()
        .zip(names)
        .map(|(r, name)| {
            match r.unwrap_or_else(|| Err(anyhow::anyhow!("a client thread stopped"))) {
                Ok(a) => {
                    checks.add(&a, name);
                    Some(a)
                }
                Err(e) => {
                    failures.push(e);
                    None
                }
            }
        })
        .collect();
    checks.failed_requests += failures.len();
    if let Some(e) = failures.first() {
        eprintln!(
            "warning: {} of {total} classifications failed, first: {e:#}",
            failures.len()
        );
    }
    slots
}

pub struct Api {
    client: Client,
    wait: AtomicU8,
}

/// A teaching session's status after it processed a view.
#[derive(Debug, Clone)]
pub struct TeachStep {
    pub status: Value,
    /// Status requests needed because the view answer came before training (servers that ignore
    /// `?wait=true`).
    pub polls: usize,
}

fn crop(view: &View) -> anyhow::Result<Crop> {
    Crop::read(&view.rgb, view.depth.as_deref(), view.mask.as_deref())
}

/// What changes while a session trains on its own.
fn progress(status: &Value) -> (Value, Value, Value, usize) {
    (
        status["state"].clone(),
        status["selected"].clone(),
        status["capture_more"].clone(),
        status["curve"].as_array().map_or(0, Vec::len),
    )
}

fn in_training(status: &Value) -> bool {
    matches!(status["state"].as_str(), Some("training" | "capturing"))
}

impl Api {
    pub fn new(client: &Client) -> Self {
        Self {
            client: client.clone(),
            wait: AtomicU8::new(WAIT_UNKNOWN),
        }
    }

    /// `POST /v1/classify` of one view.
    pub fn classify(&self, view: &View) -> anyhow::Result<ServedAnswer> {
        Ok(ServedAnswer::classification(&self.classify_raw(view)?))
    }

    /// The whole `POST /v1/classify` answer for one view, as sent (for comparing answers verbatim).
    pub fn classify_raw(&self, view: &View) -> anyhow::Result<Value> {
        self.client
            .classify(&crop(view)?, None)
            .with_context(|| format!("classifying {}", view.rgb.display()))
    }

    /// `POST /v1/classify` of a crop made in memory, posted the way a robot posts a file.
    pub fn classify_made(&self, (name, crop): &MadeCrop) -> anyhow::Result<ServedAnswer> {
        let body = self
            .client
            .classify(crop, None)
            .with_context(|| format!("classifying {}", name.display()))?;
        Ok(ServedAnswer::classification(&body))
    }

    /// Classifies `views` from `threads` clients at once; answers in the order of `views`, `None`
    /// where the request failed (counted in `checks`, since one unreadable view should not end a
    /// long evaluation).
    pub fn classify_all(
        &self,
        views: &[&View],
        threads: usize,
        checks: &mut AnswerChecks,
    ) -> Vec<Option<ServedAnswer>> {
        let got = parallel(views, threads, |v| self.classify(v));
        tally(got, views.iter().map(|v| v.rgb.as_path()), checks)
    }

    /// [`classify_all`](Self::classify_all) for crops made in memory.
    pub fn classify_all_made(
        &self,
        crops: &[MadeCrop],
        threads: usize,
        checks: &mut AnswerChecks,
    ) -> Vec<Option<ServedAnswer>> {
        let got = parallel(crops, threads, |c| self.classify_made(c));
        tally(got, crops.iter().map(|(name, _)| name.as_path()), checks)
    }

    /// `POST /v1/examples`: a tutor bulk-loading labelled views, in batches. Returns the views the
    /// server acknowledged.
    pub fn learn(
        &self,
        category: &str,
        instance: Option<&str>,
        views: &[&View],
    ) -> anyhow::Result<usize> {
        let mut learned = 0;
        for chunk in views.chunks(LEARN_BATCH) {
            let crops = chunk
                .iter()
                .map(|v| crop(v))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let body = self
                .client
                .learn(category, instance, &crops)
                .with_context(|| format!("learning {} views of {category}", chunk.len()))?;
            learned += body["results"].as_array().map_or(0, Vec::len);
        }
        Ok(learned)
    }

    /// `POST /v1/teach`; returns the session id.
    pub fn teach_open(&self, category: &str, instance: &str) -> anyhow::Result<String> {
        self.client
            .teach_open(category, Some(instance))
            .with_context(|| format!("opening a teaching session for {category}/{instance}"))
    }

    /// `POST /v1/teach/{id}/views?wait=true` with one view, then the status once the session has
    /// processed it. A server that ignores `wait` answers before training; its session is then
    /// polled until it is no longer `training` or `capturing`, so the `capture_more` read afterwards
    /// is about this view either way.
    pub fn teach_view(&self, id: &str, view: &View) -> anyhow::Result<TeachStep> {
        let answer = self
            .client
            .teach_views(id, &[crop(view)?], true)
            .with_context(|| format!("posting {} to session {id}", view.rgb.display()))?;
        if self.wait.load(Ordering::Relaxed) == WAIT_UNKNOWN {
            if let Some(honoured) = self.answer_is_final(id, &answer)? {
                self.wait.store(
                    if honoured {
                        WAIT_HONOURED
                    } else {
                        WAIT_IGNORED
                    },
                    Ordering::Relaxed,
                );
            }
        }
        // Until the server has shown what it does, the fallback below is also right for a server
        // that honours `wait`: its answer is already settled.
        if self.wait.load(Ordering::Relaxed) == WAIT_HONOURED {
            return Ok(TeachStep {
                status: answer,
                polls: 0,
            });
        }
        let started = Instant::now();
        let (mut status, mut polls) = (answer, 0);
        let (mut last, mut since) = (progress(&status), Instant::now());
        while in_training(&status) && since.elapsed() < SETTLED {
            if started.elapsed() > TRAIN_TIMEOUT {
                bail!(
                    "session {id} still {} after {} s",
                    status["state"],
                    TRAIN_TIMEOUT.as_secs()
                );
            }
            std::thread::sleep(Duration::from_millis(if polls == 0 { 5 } else { 20 }));
            status = self.teach_status(id)?;
            polls += 1;
            if progress(&status) != last {
                (last, since) = (progress(&status), Instant::now());
            }
        }
        Ok(TeachStep { status, polls })
    }

    /// Whether a view answer was the status after processing: a session that trains in the
    /// background after answering moves on by itself within moments, while one that answered after
    /// processing rests. `None` when the answer cannot tell: a session no longer training may have
    /// finished in the background before the answer was written.
    fn answer_is_final(&self, id: &str, answer: &Value) -> anyhow::Result<Option<bool>> {
        if !in_training(answer) {
            return Ok(None);
        }
        let started = Instant::now();
        while started.elapsed() < WAIT_PROBE {
            std::thread::sleep(Duration::from_millis(20));
            if progress(&self.teach_status(id)?) != progress(answer) {
                return Ok(Some(false));
            }
        }
        Ok(Some(true))
    }

    /// Whether this server honours `?wait=true`, once a teaching view has shown it.
    pub fn wait_honoured(&self) -> Option<bool> {
        match self.wait.load(Ordering::Relaxed) {
            WAIT_HONOURED => Some(true),
            WAIT_IGNORED => Some(false),
            _ => None,
        }
    }

    fn teach_status(&self, id: &str) -> anyhow::Result<Value> {
        self.client
            .teach_status(id)
            .with_context(|| format!("status of session {id}"))
    }

    pub fn teach_commit(&self, id: &str) -> anyhow::Result<Value> {
        self.client
            .teach_commit(id)
            .with_context(|| format!("committing session {id}"))
    }

    /// `POST /v1/observe`; returns the session id.
    pub fn observe_open(&self) -> anyhow::Result<String> {
        self.client
            .observe_open()
            .context("opening an observation session")
    }

    pub fn observe_view(&self, id: &str, view: &View) -> anyhow::Result<ServedAnswer> {
        let body = self
            .client
            .observe_view(id, &crop(view)?)
            .with_context(|| format!("posting {} to observation {id}", view.rgb.display()))?;
        Ok(ServedAnswer::observation(&body))
    }

    pub fn observe_close(&self, id: &str) -> anyhow::Result<Value> {
        self.client
            .observe_close(id)
            .with_context(|| format!("closing observation {id}"))
    }

    pub fn stats(&self) -> anyhow::Result<Value> {
        self.client.stats().context("reading /v1/stats")
    }

    /// This server's place in its fleet (`GET /v1/fleet`).
    pub fn fleet(&self) -> anyhow::Result<Value> {
        self.client.fleet(true).context("reading /v1/fleet")
    }

    /// Classes the network already knows (a running server may not be empty).
    pub fn class_count(&self) -> anyhow::Result<usize> {
        let body = self.client.classes().context("reading /v1/classes")?;
        Ok(body["classes"].as_array().map_or(0, Vec::len))
    }
}
