//! The teaching session: a state machine over the views a tutor's robot captures of one object, one at a
//! time, training a private copy of the network.
//!
//! Each arriving view is first *tested*: scored by the session's network as it stands, before anything is
//! learned from it, which is an honest estimate of how well the object is already covered. Then the
//! session *trains*: it learns the hardest captured view that is not recognised with the policy's margin
//! (at most `per_arrival` of them), and re-measures. It stops once `patience` arrivals in a row were
//! recognised on arrival: new views no longer teach it anything.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::measure::Measure;
use super::policy::{Selection, StopRule, TeachPolicy};
use super::TeachError;
use crate::observe::{bounds, StepRule, ViewSphere, Viewpoint};
use lore_learner::{Label, Soinn};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionState {
    /// No view yet.
    Capturing,
    /// Learning from the views as they arrive.
    Training,
    /// Stopped; waiting for commit or abort. A new view that is not recognised reopens training.
    Plateaued,
    Committed,
    Aborted,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TeachingStop {
    /// `patience` arrivals in a row recognised on arrival (or, for the comparison rule, no improvement).
    Plateau,
    /// `max_views` learned.
    MaxViews,
}

/// What the session made of one arriving view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Views captured so far, this one included.
    pub captured: usize,
    /// Views learned after processing it.
    pub selected: usize,
    /// Its margin under the session's network before anything was learned from it.
    pub arrival_margin: f32,
    /// Whether that margin reached the policy's.
    pub recognised: bool,
    /// Arrivals in a row recognised, this one included.
    pub streak: usize,
    /// Category accuracy over all captured views after training.
    pub accuracy: f32,
    /// Captured views recognised with the margin after training.
    pub covered: f32,
    /// Category accuracy over the interference probe after training.
    pub probe_accuracy: Option<f32>,
    /// Probe accuracy lost since the session started (positive is damage).
    pub interference: Option<f32>,
}

/// Status of a session, for the API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeachReport {
    pub label: Label,
    pub state: SessionState,
    pub captured: usize,
    pub selected: usize,
    /// Whether the robot should capture another view.
    pub capture_more: bool,
    pub stop: Option<TeachingStop>,
    /// Arrivals in a row recognised on arrival, and how many the policy wants.
    pub streak: usize,
    pub patience: usize,
    pub interference: Option<f32>,
    pub probe_accuracy_before: Option<f32>,
    /// Where to capture next, when the views came with viewpoints: the direction farthest from every
    /// captured one and its mirror image.
    pub next_view: Option<Viewpoint>,
    /// One point per arrival.
    pub curve: Vec<CurvePoint>,
    pub policy: TeachPolicy,
}

/// What commit must do to the live network: learning `views[i]` for each `i` of `learn_order`, in order,
/// reproduces the session's network when nothing else was learned meanwhile and the session started from the
/// live network as it stood (a copy whose metric was refreshed first can place nodes differently).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CommitPlan {
    pub label: Label,
    /// The selected views, in selection order: the ones to store.
    pub views: Vec<Vec<f32>>,
    /// Captured index of each of `views`.
    pub captured_indices: Vec<usize>,
    /// Indices into `views`; replay passes repeat them.
    pub learn_order: Vec<usize>,
}

impl CommitPlan {
    /// Learns the plan into `network` through one validated batch.
    pub fn apply(&self, network: &mut Soinn) -> Result<(), TeachError> {
        let items: Vec<(&[f32], &Label)> = self
            .learn_order
            .iter()
            .map(|&i| (self.views[i].as_slice(), &self.label))
            .collect();
        network.learn_batch(&items)?;
        Ok(())
    }
}

/// A session teaching one label. Pure state: no I/O, no threads, and deterministic given its seed and the
/// network it started from.
#[derive(Debug, Clone)]
pub struct TeachSession {
    label: Label,
    policy: TeachPolicy,
    rng: ChaCha8Rng,
    views: Vec<Vec<f32>>,
    sphere: ViewSphere,
    visited: Vec<Viewpoint>,
    /// Random rank of each view, breaking ties between equally hard views.
    rank: Vec<u64>,
    is_selected: Vec<bool>,
    selected: Vec<usize>,
    /// Captured indices in the order they were learned, replays included.
    sequence: Vec<usize>,
    network: Option<Soinn>,
    measure: Measure,
    probe: Vec<(Vec<f32>, Label)>,
    /// Current margin of every captured view.
    margins: Vec<f32>,
    curve: Vec<CurvePoint>,
    streak: usize,
    /// Comparison rule: best captured accuracy so far and additions since.
    best_accuracy: Option<f32>,
    since_best: usize,
    probe_before: Option<f32>,
    state: SessionState,
    stop: Option<TeachingStop>,
}

impl TeachSession {
    pub fn new(label: Label, policy: TeachPolicy, seed: u64) -> Result<Self, TeachError> {
        policy.validate()?;
        if label.category.trim().is_empty()
            || label
                .instance
                .as_deref()
                .is_some_and(|i| i.trim().is_empty())
        {
            return Err(TeachError::Network(lore_learner::SoinnError::EmptyLabel));
        }
        Ok(Self {
            label,
            policy,
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: Vec::new(),
            sphere: ViewSphere::default(),
            visited: Vec::new(),
            rank: Vec::new(),
            is_selected: Vec::new(),
            selected: Vec::new(),
            sequence: Vec::new(),
            network: None,
            measure: Measure::default(),
            probe: Vec::new(),
            margins: Vec::new(),
            curve: Vec::new(),
            streak: 0,
            best_accuracy: None,
            since_best: 0,
            probe_before: None,
            state: SessionState::Capturing,
            stop: None,
        })
    }

    pub fn label(&self) -> &Label {
        &self.label
    }

    pub fn policy(&self) -> &TeachPolicy {
        &self.policy
    }

    pub fn state(&self) -> SessionState {
        self.state
    }

    pub fn stop_reason(&self) -> Option<TeachingStop> {
        self.stop
    }

    pub fn captured(&self) -> usize {
        self.views.len()
    }

    /// Captured indices of the selected views, in selection order.
    pub fn selected(&self) -> &[usize] {
        &self.selected
    }

    pub fn curve(&self) -> &[CurvePoint] {
        &self.curve
    }

    /// The session's private network, once a view arrived. Classification must keep using the live
    /// network: the half-taught label exists only here.
    pub fn network(&self) -> Option<&Soinn> {
        self.network.as_ref()
    }

    /// Whether the robot should keep capturing.
    pub fn capture_more(&self) -> bool {
        matches!(self.state, SessionState::Capturing | SessionState::Training)
    }

    fn open(&self) -> Result<(), TeachError> {
        match self.state {
            SessionState::Committed | SessionState::Aborted => Err(TeachError::Closed(self.state)),
            _ => Ok(()),
        }
    }

    /// Sets the sample of other classes' stored views whose accuracy is tracked as interference. Only
    /// before the first view.
    pub fn set_probe(&mut self, probe: Vec<(Vec<f32>, Label)>) -> Result<(), TeachError> {
        // Interference is measured against the network the session started from.
        if self.state != SessionState::Capturing {
            return Err(TeachError::Closed(self.state));
        }
        if let Some(dim) = probe.first().map(|p| p.0.len()) {
            for (v, _) in &probe {
                check_vector(v, dim)?;
            }
        }
        self.probe = probe;
        self.probe_before = None;
        self.measure.invalidate();
        Ok(())
    }

    /// Processes views as they arrive, each tested before it may be learned; `live` is the network the
    /// session starts from on its first view. Every view is checked before any is taken, so a bad one
    /// leaves the session unchanged.
    pub fn offer(
        &mut self,
        views: Vec<(Vec<f32>, Option<Viewpoint>)>,
        live: &Soinn,
    ) -> Result<(), TeachError> {
        self.offer_with(views, live.dim(), || live.fork())
    }

    /// [`offer`](Self::offer) for a caller that shares the live network with others: `fork` is called only
    /// when the session has no network yet, so a shared lock on the live one can be held just for the copy
    /// and not for the training and measuring that follow.
    pub fn offer_with(
        &mut self,
        views: Vec<(Vec<f32>, Option<Viewpoint>)>,
        dim: usize,
        fork: impl FnOnce() -> Soinn,
    ) -> Result<(), TeachError> {
        self.open()?;
        for (v, _) in &views {
            check_vector(v, dim)?;
        }
        if self.network.is_none() && !views.is_empty() {
            self.network = Some(fork());
            self.measure.invalidate();
        }
        for (vector, viewpoint) in views {
            self.arrive(vector, viewpoint)?;
        }
        Ok(())
    }

    fn arrive(&mut self, vector: Vec<f32>, viewpoint: Option<Viewpoint>) -> Result<(), TeachError> {
        self.rank.push(self.rng.random());
        self.views.push(vector);
        self.is_selected.push(false);
        if let Some(v) = viewpoint {
            self.visited.push(v);
        }
        // Test: the new view's margin before it can have taught anything.
        self.remeasure()?;
        let i = self.views.len() - 1;
        let arrival_margin = self.margins[i];
        let recognised = arrival_margin > 0.0 && arrival_margin >= self.policy.margin;
        self.streak = if recognised { self.streak + 1 } else { 0 };
        if self.state == SessionState::Plateaued && !recognised {
            // A side the session had not covered: keep teaching.
            self.state = SessionState::Training;
            self.stop = None;
        }
        if self.state == SessionState::Capturing {
            self.state = SessionState::Training;
        }
        if self.state == SessionState::Training {
            self.train()?;
        }
        let point = self.point(arrival_margin, recognised);
        self.curve.push(point);
        self.check_stop();
        Ok(())
    }

    /// Train: the hardest views not yet recognised, up to `per_arrival` of them.
    fn train(&mut self) -> Result<(), TeachError> {
        for _ in 0..self.policy.per_arrival {
            if self
                .policy
                .max_views
                .is_some_and(|m| self.selected.len() >= m)
            {
                return Ok(());
            }
            let Some(next) = self.pick() else {
                return Ok(());
            };
            self.learn(next)?;
            self.remeasure()?;
        }
        Ok(())
    }

    fn pick(&mut self) -> Option<usize> {
        let margin = self.policy.margin;
        let uncovered = |i: usize| self.margins[i] <= 0.0 || self.margins[i] < margin;
        let candidates: Vec<usize> = (0..self.views.len())
            .filter(|&i| !self.is_selected[i])
            .filter(|&i| match self.policy.stop {
                StopRule::Arrivals => uncovered(i),
                // The comparison rule adds a view per arrival whatever the margins say.
                StopRule::CapturedAccuracy => true,
            })
            .collect();
        if candidates.is_empty() {
            return None;
        }
        match self.policy.selection {
            Selection::Random => Some(candidates[self.rng.random_range(0..candidates.len())]),
            Selection::HardestFirst => candidates.into_iter().min_by(|&a, &b| {
                self.margins[a]
                    .total_cmp(&self.margins[b])
                    .then(self.rank[a].cmp(&self.rank[b]))
            }),
        }
    }

    fn learn(&mut self, next: usize) -> Result<(), TeachError> {
        let Some(net) = self.network.as_mut() else {
            return Err(TeachError::Closed(self.state));
        };
        net.learn(&self.views[next], &self.label)?;
        self.is_selected[next] = true;
        self.selected.push(next);
        self.sequence.push(next);
        for _ in 0..self.policy.replay_passes {
            for &i in &self.selected {
                net.learn(&self.views[i], &self.label)?;
                self.sequence.push(i);
            }
        }
        Ok(())
    }

    fn remeasure(&mut self) -> Result<(), TeachError> {
        let Some(net) = self.network.as_ref() else {
            return Err(TeachError::Closed(self.state));
        };
        self.measure
            .sync(net, &self.label, &self.views, &self.probe)?;
        let own = Measure::own_rows(net, &self.label);
        self.margins = self.measure.margins(
            net.config().metric,
            &own,
            self.label.instance.is_some(),
            self.policy.margin,
        );
        if self.probe_before.is_none() && self.selected.is_empty() {
            self.probe_before = self.measure.probe_accuracy(net.config().metric, &own);
        }
        Ok(())
    }

    fn point(&self, arrival_margin: f32, recognised: bool) -> CurvePoint {
        let n = self.margins.len().max(1) as f32;
        let probe_accuracy = self.network.as_ref().and_then(|net| {
            let own = Measure::own_rows(net, &self.label);
            self.measure.probe_accuracy(net.config().metric, &own)
        });
        let accuracy = match self.network.as_ref() {
            Some(net) => self
                .measure
                .category_accuracy(net.config().metric, &Measure::own_rows(net, &self.label)),
            None => 0.0,
        };
        CurvePoint {
            captured: self.views.len(),
            selected: self.selected.len(),
            arrival_margin,
            recognised,
            streak: self.streak,
            accuracy,
            covered: self
                .margins
                .iter()
                .filter(|&&m| m > 0.0 && m >= self.policy.margin)
                .count() as f32
                / n,
            probe_accuracy,
            interference: self.probe_before.zip(probe_accuracy).map(|(b, a)| b - a),
        }
    }

    fn check_stop(&mut self) {
        if self.state != SessionState::Training {
            return;
        }
        let n = self.selected.len();
        let enough = n >= self.policy.min_views;
        let plateau = match self.policy.stop {
            StopRule::Arrivals => self.streak >= self.policy.patience,
            StopRule::CapturedAccuracy => {
                let accuracy = self.curve.last().map_or(0.0, |p| p.accuracy);
                match self.best_accuracy {
                    Some(b) if accuracy <= b => self.since_best += 1,
                    _ => {
                        self.best_accuracy = Some(accuracy);
                        self.since_best = 0;
                    }
                }
                self.since_best >= self.policy.patience
            }
        };
        let reason = if self.policy.max_views.is_some_and(|m| n >= m) {
            Some(TeachingStop::MaxViews)
        } else if enough && plateau {
            Some(TeachingStop::Plateau)
        } else {
            None
        };
        if let Some(r) = reason {
            self.state = SessionState::Plateaued;
            self.stop = Some(r);
        }
    }

    pub fn report(&self) -> TeachReport {
        TeachReport {
            label: self.label.clone(),
            state: self.state,
            captured: self.views.len(),
            selected: self.selected.len(),
            capture_more: self.capture_more(),
            stop: self.stop,
            streak: self.streak,
            patience: self.policy.patience,
            interference: self.curve.last().and_then(|p| p.interference),
            probe_accuracy_before: self.probe_before,
            next_view: if self.capture_more() {
                self.sphere
                    .next_view(&self.visited, StepRule::LargeStepMirrored)
            } else {
                None
            },
            curve: self.curve.clone(),
            policy: self.policy.clone(),
        }
    }

    /// Ends the session, handing over what the live network must learn (an empty plan when no view was
    /// learned). The private network is dropped.
    pub fn commit(&mut self) -> Result<CommitPlan, TeachError> {
        self.open()?;
        // Committing nothing would report success for a session that taught nothing.
        if self.views.is_empty() {
            return Err(TeachError::NoViews);
        }
        let position: std::collections::BTreeMap<usize, usize> = self
            .selected
            .iter()
            .enumerate()
            .map(|(k, &i)| (i, k))
            .collect();
        let plan = CommitPlan {
            label: self.label.clone(),
            views: self
                .selected
                .iter()
                .map(|&i| self.views[i].clone())
                .collect(),
            captured_indices: self.selected.clone(),
            learn_order: self.sequence.iter().map(|i| position[i]).collect(),
        };
        self.state = SessionState::Committed;
        self.network = None;
        Ok(plan)
    }

    /// Ends the session without learning anything.
    pub fn abort(&mut self) -> Result<(), TeachError> {
        self.open()?;
        self.state = SessionState::Aborted;
        self.network = None;
        Ok(())
    }
}

/// A captured view's vector, checked as the learner will check it when the session commits.
fn check_vector(v: &[f32], dim: usize) -> Result<(), TeachError> {
    bounds::check_vector(v, dim).map_err(TeachError::Network)
}

#[cfg(test)]
mod tests;
