//! The teaching session: a state machine over the views a tutor's robot
//! captures of one object, training a private copy of the network.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::measure::Measure;
use super::policy::{Plateau, Selection, TeachPolicy};
use super::TeachError;
use crate::soinn::{Label, Soinn};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionState {
    /// Views are arriving; nothing learned yet.
    Capturing,
    /// Learning selected views into the session's network.
    Training,
    /// Stopped; waiting for commit or abort. New views reopen training.
    Plateaued,
    Committed,
    Aborted,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// No improvement above `min_delta` for `patience` additions.
    Plateau,
    /// The criterion reached the policy's target.
    Target,
    /// `max_views` selected.
    MaxViews,
    /// Every captured view is selected; more views could still help.
    Exhausted,
}

/// One measurement of the session's network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Views learned when measured.
    pub selected: usize,
    /// The captured view added just before (index into captured views).
    pub view: Option<usize>,
    /// Category accuracy over all captured views.
    pub accuracy: f32,
    /// The policy's criterion.
    pub criterion: f32,
    pub mean_margin: f32,
    /// Category accuracy over the interference probe.
    pub probe_accuracy: Option<f32>,
    /// Probe accuracy lost since the session started (positive is damage).
    pub interference: Option<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    pub state: SessionState,
    /// Whether this step learned a view.
    pub learned: bool,
    /// The latest measurement.
    pub point: CurvePoint,
    pub stop: Option<StopReason>,
}

/// Status of a session, for the API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeachReport {
    pub label: Label,
    pub state: SessionState,
    pub captured: usize,
    pub selected: usize,
    pub accuracy: Option<f32>,
    pub criterion: Option<f32>,
    pub interference: Option<f32>,
    pub probe_accuracy_before: Option<f32>,
    pub capture_more: bool,
    pub stop: Option<StopReason>,
    pub curve: Vec<CurvePoint>,
    pub policy: TeachPolicy,
}

/// What commit must do to the live network: learning `views[i]` for each `i`
/// of `learn_order`, in order, reproduces the session's network when nothing
/// else was learned meanwhile.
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

/// A session teaching one label. Pure state: no I/O, no threads, and
/// deterministic given its seed and the networks it is stepped against.
#[derive(Debug, Clone)]
pub struct TeachSession {
    label: Label,
    policy: TeachPolicy,
    rng: ChaCha8Rng,
    views: Vec<Vec<f32>>,
    /// Random rank of each view, breaking ties between equally hard views.
    rank: Vec<u64>,
    is_selected: Vec<bool>,
    selected: Vec<usize>,
    /// Captured indices in the order they were learned, replays included.
    sequence: Vec<usize>,
    /// `sequence` length after each selection.
    marks: Vec<usize>,
    network: Option<Soinn>,
    measure: Measure,
    probe: Vec<(Vec<f32>, Label)>,
    margins: Vec<f32>,
    curve: Vec<CurvePoint>,
    plateau: Plateau,
    probe_before: Option<f32>,
    state: SessionState,
    stop: Option<StopReason>,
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
            return Err(TeachError::Network(crate::soinn::SoinnError::EmptyLabel));
        }
        Ok(Self {
            label,
            policy,
            rng: ChaCha8Rng::seed_from_u64(seed),
            views: Vec::new(),
            rank: Vec::new(),
            is_selected: Vec::new(),
            selected: Vec::new(),
            sequence: Vec::new(),
            marks: Vec::new(),
            network: None,
            measure: Measure::default(),
            probe: Vec::new(),
            margins: Vec::new(),
            curve: Vec::new(),
            plateau: Plateau::default(),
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

    pub fn stop_reason(&self) -> Option<StopReason> {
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

    /// The session's private network, once training started. Classification
    /// must keep using the live network: the half-taught label exists only here.
    pub fn network(&self) -> Option<&Soinn> {
        self.network.as_ref()
    }

    /// Whether the robot should keep capturing: while training, and after
    /// running out of views while still improving.
    pub fn capture_more(&self) -> bool {
        match self.state {
            SessionState::Capturing | SessionState::Training => true,
            SessionState::Plateaued => self.stop == Some(StopReason::Exhausted),
            SessionState::Committed | SessionState::Aborted => false,
        }
    }

    fn open(&self) -> Result<(), TeachError> {
        match self.state {
            SessionState::Committed | SessionState::Aborted => Err(TeachError::Closed(self.state)),
            _ => Ok(()),
        }
    }

    /// Adds captured views. Allowed while training; after a stop the new
    /// views reopen training, since they may show sides not covered yet.
    pub fn add_views(&mut self, vectors: Vec<Vec<f32>>) -> Result<(), TeachError> {
        self.open()?;
        let dim = self.views.first().or(vectors.first()).map_or(0, Vec::len);
        for v in &vectors {
            check_vector(v, dim)?;
        }
        if vectors.is_empty() {
            return Ok(());
        }
        for v in vectors {
            self.rank.push(self.rng.random());
            self.views.push(v);
            self.is_selected.push(false);
        }
        if self.state == SessionState::Plateaued {
            self.state = SessionState::Training;
            self.stop = None;
        }
        Ok(())
    }

    /// Sets the sample of other classes' stored views whose accuracy is
    /// tracked as interference. Only before the first step.
    pub fn set_probe(&mut self, probe: Vec<(Vec<f32>, Label)>) -> Result<(), TeachError> {
        // Interference is measured against the network the session started
        // from, which is gone once training began.
        if self.state != SessionState::Capturing {
            return Err(TeachError::Closed(self.state));
        }
        let dim = self.views.first().map_or(0, Vec::len);
        let dim = if dim == 0 {
            probe.first().map_or(0, |p| p.0.len())
        } else {
            dim
        };
        for (v, _) in &probe {
            check_vector(v, dim)?;
        }
        self.probe = probe;
        self.probe_before = None;
        self.measure.invalidate();
        Ok(())
    }

    /// One selection, learning step and re-measurement. The first call clones
    /// `live`; later calls ignore it except to rebuild the copy when
    /// `keep_best` rolls back. In `Plateaued` it only re-reports.
    pub fn step(&mut self, live: &Soinn) -> Result<StepReport, TeachError> {
        self.open()?;
        if self.views.is_empty() {
            return Err(TeachError::NoViews);
        }
        if self.views[0].len() != live.dim() {
            return Err(TeachError::Network(
                crate::soinn::SoinnError::DimensionMismatch {
                    expected: live.dim(),
                    got: self.views[0].len(),
                },
            ));
        }
        if self.network.is_none() {
            self.network = Some(live.clone());
            self.measure.invalidate();
            self.state = SessionState::Training;
            self.remeasure(None)?;
            self.observe_latest();
            if self.check_stop(live)? {
                return Ok(self.report_step(false));
            }
        } else if self.state == SessionState::Plateaued {
            return Ok(self.report_step(false));
        } else if self.margins.len() < self.views.len() {
            // New views lower the criterion; patience restarts from here
            // instead of comparing against a best measured on fewer views.
            self.remeasure(None)?;
            self.plateau = Plateau::default();
            self.observe_latest();
            if self.check_stop(live)? {
                return Ok(self.report_step(false));
            }
        }
        let Some(next) = self.pick() else {
            self.finish(StopReason::Exhausted, live)?;
            return Ok(self.report_step(false));
        };
        self.learn(next)?;
        self.remeasure(Some(next))?;
        self.observe_latest();
        self.check_stop(live)?;
        Ok(self.report_step(true))
    }

    fn observe_latest(&mut self) {
        if let Some(p) = self.curve.last() {
            self.plateau
                .observe(p.criterion, p.selected, self.policy.min_delta);
        }
    }

    fn pick(&mut self) -> Option<usize> {
        let candidates = (0..self.views.len()).filter(|&i| !self.is_selected[i]);
        match self.policy.selection {
            Selection::Random => {
                let c: Vec<usize> = candidates.collect();
                if c.is_empty() {
                    None
                } else {
                    Some(c[self.rng.random_range(0..c.len())])
                }
            }
            Selection::HardestFirst => candidates.min_by(|&a, &b| {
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
        self.marks.push(self.sequence.len());
        Ok(())
    }

    fn remeasure(&mut self, view: Option<usize>) -> Result<(), TeachError> {
        let Some(net) = self.network.as_ref() else {
            return Err(TeachError::Closed(self.state));
        };
        self.measure
            .sync(net, &self.label, &self.views, &self.probe)?;
        let metric = net.config().metric;
        let own = Measure::own_rows(net, &self.label);
        self.margins = self.measure.margins(metric, &own);
        let probe_accuracy = self.measure.probe_accuracy(metric, &own);
        if self.probe_before.is_none() && self.selected.is_empty() {
            self.probe_before = probe_accuracy;
        }
        let n = self.margins.len().max(1) as f32;
        let point = CurvePoint {
            selected: self.selected.len(),
            view,
            accuracy: self.margins.iter().filter(|&&m| m > 0.0).count() as f32 / n,
            criterion: self.policy.score(&self.margins, &self.is_selected),
            mean_margin: self.margins.iter().sum::<f32>() / n,
            probe_accuracy,
            interference: self.probe_before.zip(probe_accuracy).map(|(b, a)| b - a),
        };
        self.curve.push(point);
        Ok(())
    }

    /// Applies the stopping rules to the latest measurement.
    fn check_stop(&mut self, live: &Soinn) -> Result<bool, TeachError> {
        let Some(point) = self.curve.last() else {
            return Ok(false);
        };
        let n = self.selected.len();
        let enough = n >= self.policy.min_views;
        let reason = if enough && point.criterion >= self.policy.target {
            Some(StopReason::Target)
        } else if self.policy.max_views.is_some_and(|m| n >= m) {
            Some(StopReason::MaxViews)
        } else if enough && self.plateau.since >= self.policy.patience {
            Some(StopReason::Plateau)
        } else if n == self.views.len() {
            Some(StopReason::Exhausted)
        } else {
            None
        };
        match reason {
            Some(r) => {
                self.finish(r, live)?;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    fn finish(&mut self, reason: StopReason, live: &Soinn) -> Result<(), TeachError> {
        self.state = SessionState::Plateaued;
        self.stop = Some(reason);
        let keep = self.plateau.best_at.max(self.policy.min_views);
        if self.policy.keep_best && reason == StopReason::Plateau && keep < self.selected.len() {
            self.rollback(keep, live)?;
        }
        Ok(())
    }

    /// Rebuilds the session's network from `live` with the first `keep`
    /// selections only; the later ones are returned to the unselected pool.
    fn rollback(&mut self, keep: usize, live: &Soinn) -> Result<(), TeachError> {
        let len = if keep == 0 { 0 } else { self.marks[keep - 1] };
        let mut net = live.clone();
        for &i in &self.sequence[..len] {
            net.learn(&self.views[i], &self.label)?;
        }
        for &i in &self.selected[keep..] {
            self.is_selected[i] = false;
        }
        self.selected.truncate(keep);
        self.marks.truncate(keep);
        self.sequence.truncate(len);
        self.network = Some(net);
        self.measure.invalidate();
        self.remeasure(None)
    }

    fn report_step(&self, learned: bool) -> StepReport {
        StepReport {
            state: self.state,
            learned,
            point: self.curve.last().cloned().unwrap_or(CurvePoint {
                selected: 0,
                view: None,
                accuracy: 0.0,
                criterion: 0.0,
                mean_margin: 0.0,
                probe_accuracy: None,
                interference: None,
            }),
            stop: self.stop,
        }
    }

    pub fn report(&self) -> TeachReport {
        let last = self.curve.last();
        TeachReport {
            label: self.label.clone(),
            state: self.state,
            captured: self.views.len(),
            selected: self.selected.len(),
            accuracy: last.map(|p| p.accuracy),
            criterion: last.map(|p| p.criterion),
            interference: last.and_then(|p| p.interference),
            probe_accuracy_before: self.probe_before,
            capture_more: self.capture_more(),
            stop: self.stop,
            curve: self.curve.clone(),
            policy: self.policy.clone(),
        }
    }

    /// Ends the session, handing over what the live network must learn (an
    /// empty plan when `min_views` is 0 and the object needed no view). The
    /// private network is dropped.
    pub fn commit(&mut self) -> Result<CommitPlan, TeachError> {
        self.open()?;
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

fn check_vector(v: &[f32], dim: usize) -> Result<(), TeachError> {
    use crate::soinn::SoinnError;
    if v.len() != dim || dim == 0 {
        return Err(TeachError::Network(SoinnError::DimensionMismatch {
            expected: dim,
            got: v.len(),
        }));
    }
    if let Some(index) = v.iter().position(|x| !x.is_finite()) {
        return Err(TeachError::Network(SoinnError::NonFinite { index }));
    }
    if v.iter().all(|&x| x == 0.0) {
        return Err(TeachError::Network(SoinnError::ZeroVector));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::teach::Criterion;
    use crate::soinn::{Metric, SoinnConfig};

    const DIM: usize = 8;

    /// A point near axis `axis`, jittered deterministically by `k`.
    fn view(axis: usize, k: usize, spread: f32) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64((axis * 1000 + k) as u64);
        let mut v: Vec<f32> = (0..DIM)
            .map(|_| spread * (rng.random::<f32>() - 0.5))
            .collect();
        v[axis] += 1.0;
        v
    }

    fn live() -> Soinn {
        let cfg = SoinnConfig {
            metric: Metric::Cosine,
            ..SoinnConfig::default()
        };
        let mut net = Soinn::new(DIM, cfg).unwrap();
        for k in 0..20 {
            net.learn(&view(0, k, 0.6), &Label::instance("cup", "a"))
                .unwrap();
            net.learn(&view(1, k, 0.6), &Label::instance("box", "a"))
                .unwrap();
        }
        net
    }

    fn views(n: usize) -> Vec<Vec<f32>> {
        // Half-way between the cup and box axes, with a third direction: a
        // new cup that some views confuse with a box.
        (0..n)
            .map(|k| {
                let mut v = view(2, k + 100, 1.2);
                v[0] += 0.6;
                v[1] += 0.3 * ((k % 5) as f32);
                v
            })
            .collect()
    }

    fn run(policy: TeachPolicy, seed: u64, live: &Soinn) -> TeachSession {
        let mut s = TeachSession::new(Label::instance("cup", "b"), policy, seed).unwrap();
        s.add_views(views(30)).unwrap();
        let probe = (0..10)
            .map(|k| (view(1, k, 0.6), Label::instance("box", "a")))
            .collect();
        s.set_probe(probe).unwrap();
        let mut steps = 0;
        while s.state() == SessionState::Training || s.state() == SessionState::Capturing {
            s.step(live).unwrap();
            steps += 1;
            assert!(steps <= 31, "a session ends once its views run out");
        }
        s
    }

    #[test]
    fn sessions_are_deterministic_given_a_seed() {
        let net = live();
        for selection in [Selection::Random, Selection::HardestFirst] {
            let policy = TeachPolicy {
                selection,
                ..TeachPolicy::default()
            };
            let a = run(policy.clone(), 7, &net);
            let b = run(policy, 7, &net);
            assert_eq!(a.selected(), b.selected());
            assert_eq!(a.curve(), b.curve());
        }
    }

    #[test]
    fn commit_reproduces_the_private_network() {
        let net = live();
        for (keep_best, replay_passes) in [(false, 0), (true, 0), (true, 2)] {
            let policy = TeachPolicy {
                keep_best,
                replay_passes,
                ..TeachPolicy::default()
            };
            let mut s = run(policy, 3, &net);
            let private = s.network().unwrap().snapshot();
            let selected = s.selected().to_vec();
            let plan = s.commit().unwrap();
            assert_eq!(plan.captured_indices, selected);
            assert_eq!(plan.views.len(), selected.len());
            assert_eq!(
                plan.learn_order.len(),
                selected.len() + replay_passes * selected.len() * (selected.len() + 1) / 2
            );
            let mut committed = net.clone();
            plan.apply(&mut committed).unwrap();
            assert_eq!(committed.snapshot(), private);
            assert_eq!(s.state(), SessionState::Committed);
            assert!(s.network().is_none());
        }
    }

    #[test]
    fn the_live_network_never_sees_a_half_taught_label() {
        let net = live();
        let before = net.snapshot();
        let mut s =
            TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
        s.add_views(views(10)).unwrap();
        s.step(&net).unwrap();
        assert!(s
            .network()
            .unwrap()
            .classes()
            .contains(&Label::instance("cup", "b")));
        assert!(!net.classes().contains(&Label::instance("cup", "b")));
        s.abort().unwrap();
        assert_eq!(net.snapshot(), before);
        assert_eq!(s.step(&net), Err(TeachError::Closed(SessionState::Aborted)));
    }

    #[test]
    fn state_machine_and_capture_more() {
        let net = live();
        let mut s =
            TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 2).unwrap();
        assert_eq!(s.state(), SessionState::Capturing);
        assert_eq!(s.step(&net), Err(TeachError::NoViews));
        assert!(s.capture_more());
        s.add_views(views(3)).unwrap();
        let r = s.step(&net).unwrap();
        assert!(r.learned);
        assert_eq!(s.curve().len(), 2, "baseline and one addition");
        assert_eq!(s.curve()[0].selected, 0);
        while s.state() == SessionState::Training {
            s.step(&net).unwrap();
        }
        assert_eq!(s.state(), SessionState::Plateaued);
        let stopped_by = s.stop_reason().unwrap();
        assert_eq!(s.capture_more(), stopped_by == StopReason::Exhausted);
        let again = s.step(&net).unwrap();
        assert!(!again.learned, "a plateaued session only re-reports");
        s.add_views(views(12)[3..].to_vec()).unwrap();
        assert_eq!(s.state(), SessionState::Training);
        assert!(s.capture_more());
        while s.state() == SessionState::Training {
            s.step(&net).unwrap();
        }
        let report = s.report();
        assert_eq!(report.captured, 12);
        assert_eq!(report.selected, s.selected().len());
        let json = serde_json::to_string(&report).unwrap();
        assert!(json.contains("\"state\":\"plateaued\""));
        s.commit().unwrap();
        assert!(!s.capture_more());
        assert!(s.add_views(views(1)).is_err());
        assert!(s.commit().is_err());
    }

    #[test]
    fn hardest_first_learns_the_lowest_margin_view() {
        let net = live();
        let mut s =
            TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 5).unwrap();
        s.add_views(views(20)).unwrap();
        s.step(&net).unwrap();
        // Re-measure the baseline independently: the first pick must be a
        // view of minimal margin under the starting network.
        let mut m = Measure::default();
        m.sync(&net, s.label(), &views(20), &[]).unwrap();
        let margins = m.margins(Metric::Cosine, &[]);
        let lowest = margins.iter().copied().fold(f32::INFINITY, f32::min);
        assert_eq!(margins[s.selected()[0]], lowest);
    }

    #[test]
    fn stopping_rules() {
        let net = live();
        let capped = run(
            TeachPolicy {
                max_views: Some(2),
                target: 2.0,
                patience: 100,
                ..TeachPolicy::default()
            },
            1,
            &net,
        );
        assert_eq!(capped.selected().len(), 2);
        assert_eq!(capped.stop_reason(), Some(StopReason::MaxViews));
        let easy = run(
            TeachPolicy {
                criterion: Criterion::CapturedAccuracy,
                target: 0.0,
                ..TeachPolicy::default()
            },
            1,
            &net,
        );
        assert_eq!(easy.selected().len(), 1, "min_views holds even at target");
        assert_eq!(easy.stop_reason(), Some(StopReason::Target));
        let all = run(
            TeachPolicy {
                target: 2.0,
                patience: 100,
                ..TeachPolicy::default()
            },
            1,
            &net,
        );
        assert_eq!(all.selected().len(), 30);
        assert_eq!(all.stop_reason(), Some(StopReason::Exhausted));
        assert!(all.capture_more());
        let patient = run(
            TeachPolicy {
                target: 2.0,
                patience: 2,
                min_delta: 0.5,
                keep_best: true,
                ..TeachPolicy::default()
            },
            1,
            &net,
        );
        assert_eq!(patient.stop_reason(), Some(StopReason::Plateau));
        // Nothing improves by 0.5, so everything after min_views is dropped.
        assert_eq!(patient.selected().len(), 1);
        assert!(!patient.capture_more());
    }

    #[test]
    fn bad_views_are_rejected() {
        let mut s =
            TeachSession::new(Label::instance("cup", "b"), TeachPolicy::default(), 1).unwrap();
        assert!(s.add_views(vec![vec![0.0; DIM]]).is_err());
        assert!(s.add_views(vec![vec![f32::NAN; DIM]]).is_err());
        s.add_views(views(2)).unwrap();
        assert!(s.add_views(vec![vec![1.0; DIM + 1]]).is_err());
        let wrong = Soinn::new(DIM + 1, SoinnConfig::default()).unwrap();
        assert!(matches!(s.step(&wrong), Err(TeachError::Network(_))));
        assert!(TeachSession::new(Label::category(" "), TeachPolicy::default(), 1).is_err());
    }
}
