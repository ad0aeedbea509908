//! What an answer may claim: calibrated category and instance probabilities, and the two levels of novelty,
//! all set from what the network has learned.
//!
//! A robot meets three situations: a new view of an object it knows, a new object of a category it knows,
//! and a category it has never seen. The held-out samples of [`lore_learner::HeldOutSet`] stand for all
//! three: a learned view scored without itself, without its whole instance label, and (leaving out every
//! label of its category) without its category. From them this module fits, per level:
//!
//! - a **scale** per group (category, or finest label): a quantile of how far its held-out members lie from
//!   it, shrunk towards the pooled scale, so that tight groups (three apples) and spread ones (ten dog
//!   figures) are judged partly by their own spread;
//! - a **novelty score**: with `r₁ ≤ r₂` the two smallest scaled distances, `2r₁ − r₂`, the distance to the
//!   nearest group discounted by how clearly it is nearer than the next. A new instance of a known category
//!   sits clearly nearest its category; a new category usually falls between two. On ETH-80
//!   leave-one-category-out (Leibe & Schiele 2003; 9 instances × 10 views per known category) the AUROC of
//!   new-category views against new instances of known categories rises from 0.93 for the plain nearest
//!   distance to 0.96;
//! - a **threshold**: the `coverage` quantile of the held-out new instances' category scores (new views'
//!   instance scores at the instance level), taken with a one-sided binomial margin so that at least that
//!   share of the population they stand for scores below it; while no
//!   category has two instances, the point below which only the least novel `1 − coverage` of the held-out
//!   new categories lie ([`CategoryEvidence`]). Scores are reported relative to it: 0 for a typical held-out
//!   sample, above 1 flagged;
//! - the **probability of novelty** at each level, logistic in the score, its slope fitted on the held-out
//!   novel samples against the known ones and its midpoint at the threshold, so a flag, its score and its
//!   probability always agree;
//! - a **temperature** for `softmax(−distance/T)`, fitted by likelihood on the held-out samples, and a
//!   ceiling that keeps a probability estimated from `n` held-out answers about `1/n` away from certainty.
//!
//! Until a category has a second instance nothing says how far its other instances lie; its scale is then
//! its instances' spread times the ratio other categories show, or the spread itself. With no held-out
//! samples at all the learner's own novelty test (distance over the nearest node's similarity threshold)
//! stands in.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use lore_calibration::{fit_temperature, DistanceSample};
use lore_learner::{HeldOut, HeldOutSet, Label};

/// Settings of the held-out fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenSetConfig {
    /// Share of held-out samples that must score below each novelty threshold.
    pub coverage: f32,
    /// Quantile of a group's held-out distances taken as its scale.
    pub scale_quantile: f32,
    /// Temperature used while the held-out samples cannot fit one.
    pub fallback_temperature: f32,
    /// Whether the novelty scores discount a query's distance to the background beyond what new views of
    /// learned objects reach ([`Background`]). Off by default.
    pub background: bool,
}

impl Default for OpenSetConfig {
    fn default() -> Self {
        Self {
            coverage: 0.9,
            scale_quantile: 0.9,
            fallback_temperature: 0.33,
            background: false,
        }
    }
}

/// The background reference of the novelty scores, after the relative Mahalanobis distance (Ren et al.
/// 2021): a change of scene (another table, light, backdrop) moves a query away from every learned node and
/// from the inputs' mean alike, while a new object in the learned scene lies far from the nodes but no
/// farther from the mean than learned objects' new views do. So the part of a query's squared distance to
/// the background (`b²`) beyond `reach`, the coverage quantile of held-out new views' `b²`, is taken for a
/// change of scene and taken off every squared distance the novelty scores see: `d → √(d² − max(0, b² −
/// reach))`. A query within the learned scene is scored on its plain distances; the category probabilities
/// and temperatures keep the plain distances throughout.
///
/// Measured through the server (docs/evaluation.md), it helps where the scene changes and the labels have
/// several views each (COIL-100 objects on other backgrounds read `unknown` on 9.1 % of right answers instead
/// of 19.7 %; a crop without the depth the store was learned with, 55 % instead of 73 %) and costs elsewhere
/// (the RGB-D Object Dataset's highest camera height 15 % instead of 9 %, where every category has one
/// instance and the held-out new categories that set the threshold are discounted too), so it is an option.
/// Subtracting the whole background distance, as the relative Mahalanobis distance does, cost ETH-80's
/// leave-one-category-out 4 points of AUROC (apples and tomatoes differ along directions the background takes
/// out).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Background {
    /// Squared background distance that held-out new views of learned objects stay within.
    pub reach: f32,
}

impl Background {
    fn fit(set: &HeldOutSet, coverage: f32) -> Option<Self> {
        let mut reached: Vec<f32> = set
            .samples
            .iter()
            .filter_map(|s| s.background_without_view)
            .map(|b| b * b)
            .collect();
        if reached.len() < MIN_THRESHOLD_SAMPLES {
            return None;
        }
        quantile(&mut reached, coverage).map(|reach| Self { reach })
    }

    fn relative(&self, d: f32, background: f32) -> f32 {
        if !d.is_finite() {
            return d;
        }
        let sq = d * d;
        let shift = (background * background - self.reach).max(0.0);
        // A floor keeps the distances' order and positivity where the shift exceeds them.
        (sq - shift).max(1e-3 * sq).sqrt()
    }

    /// `distances` as the novelty scores see them, for a query at `background` from the background.
    fn apply(&self, distances: &[f32], background: Option<f32>) -> Vec<f32> {
        match background {
            Some(b) => distances.iter().map(|&d| self.relative(d, b)).collect(),
            None => distances.to_vec(),
        }
    }

    /// The held-out set as the novelty scores see it.
    fn apply_to(&self, set: &HeldOutSet) -> HeldOutSet {
        HeldOutSet {
            labels: set.labels.clone(),
            samples: set
                .samples
                .iter()
                .map(|s| HeldOut {
                    without_view: s
                        .without_view
                        .as_ref()
                        .map(|d| self.apply(d, s.background_without_view)),
                    without_label: self.apply(&s.without_label, s.background_without_label),
                    ..s.clone()
                })
                .collect(),
        }
    }
}

/// Groups with fewer held-out distances keep the pooled scale.
const MIN_SCALE_SAMPLES: usize = 3;
/// A threshold needs this many held-out scores.
const MIN_THRESHOLD_SAMPLES: usize = 10;
/// A temperature fit needs this many samples; a fit by likelihood also needs this many wrong answers among
/// them (without mistakes the likelihood keeps rising as the temperature falls).
const MIN_FIT_SAMPLES: usize = 20;
const MIN_FIT_MISTAKES: usize = 3;
/// Each kind of sample the new-instance probability needs.
const MIN_LOGISTIC_SAMPLES: usize = 5;

/// Where a level's temperature came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TemperatureSource {
    /// Fitted on the held-out samples: by likelihood, or, with too few mistakes among them to pin that
    /// down, so that their mean confidence is their smoothed accuracy.
    HeldOut,
    /// Too few held-out samples: the configured (or operator-fitted) value.
    Fallback,
}

/// Everything one level (categories, or finest labels) needs to score an answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Level {
    /// Scale of each group that has its own.
    pub scales: BTreeMap<String, f32>,
    /// Scale of groups without their own; `None` when the level has no held-out distances at all.
    pub pooled_scale: Option<f32>,
    /// Held-out scores the threshold was taken from.
    pub threshold_samples: usize,
    /// The novelty threshold on the raw score and the median held-out score; `None` without enough samples.
    /// Reported scores are `(s − median)/(threshold − median)`: 0 for a typical held-out sample, 1 at the
    /// threshold (raw scores may be negative, so a plain ratio would not do).
    pub threshold: Option<Threshold>,
    pub temperature: f32,
    pub temperature_source: TemperatureSource,
    /// Held-out samples behind the temperature (and the probability ceiling).
    pub fit_samples: usize,
    pub fit_mistakes: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    pub at: f32,
    pub median: f32,
}

impl Threshold {
    /// The threshold that `coverage` of the population the held-out `scores` were drawn from lies below,
    /// with [`THRESHOLD_CONFIDENCE`]: not the sample quantile, which half of the time leaves more than
    /// `1 − coverage` above it, but the order statistic a one-sided binomial bound puts above the population
    /// quantile. The margin shrinks as samples accumulate.
    fn from_scores(scores: &mut [f32], coverage: f32) -> Option<Self> {
        if scores.len() < MIN_THRESHOLD_SAMPLES {
            return None;
        }
        let at = upper_quantile(scores, coverage)?;
        let median = median(scores)?;
        (at > median).then_some(Self { at, median })
    }

    /// A threshold below which all but the least novel `1 − coverage` of the `novel` scores lie, measured
    /// from the median of `typical` (scores of known objects).
    fn below_novel(novel: &mut [f32], typical: &mut [f32], coverage: f32) -> Option<Self> {
        if novel.len() < MIN_THRESHOLD_SAMPLES || typical.len() < MIN_THRESHOLD_SAMPLES {
            return None;
        }
        let at = quantile(novel, 1.0 - coverage)?;
        let median = median(typical)?;
        (at > median).then_some(Self { at, median })
    }

    /// 0 for a typical held-out sample, above 1 beyond the threshold.
    pub fn relative(&self, score: f32) -> f64 {
        f64::from(score - self.median) / f64::from(self.at - self.median)
    }
}

impl Level {
    /// The scale a group's distances are divided by: the geometric mean of its own spread and the pooled
    /// one. A group's own spread says how far its new members lie, but judged by it alone a broad group
    /// (ten dog figures) swallows a new category that lies near it; shrinking towards the pooled spread keeps
    /// both effects. On ETH-80 leave-one-category-out the AUROC is 0.951 without scaling, 0.940 with the
    /// own spread and 0.966 with this.
    fn scale_of(&self, key: &str) -> Option<f32> {
        let pooled = self.pooled_scale?;
        let own = self.scales.get(key).copied().unwrap_or(pooled);
        Some((own * pooled).sqrt())
    }

    /// Fits the temperature on `samples` (those with a right and a wrong label), or keeps `fallback` when
    /// too few of them can pin one down.
    fn fit_temperature(&mut self, samples: &[DistanceSample], fallback: f32) {
        let samples: Vec<DistanceSample> = samples
            .iter()
            .filter(|s| lore_calibration::informative(s))
            .cloned()
            .collect();
        let mistakes = lore_calibration::mistakes(&samples);
        let n = samples.len();
        let fitted = (n >= MIN_FIT_SAMPLES)
            .then(|| {
                if mistakes >= MIN_FIT_MISTAKES {
                    fit_temperature(&samples)
                } else {
                    // Laplace's rule of succession: `n − mistakes` right of `n` says the next is right
                    // with probability `(n − mistakes + 1)/(n + 2)`.
                    let accuracy = (n - mistakes + 1) as f64 / (n + 2) as f64;
                    lore_calibration::temperature_for_accuracy(&samples, accuracy)
                }
            })
            .filter(|t| t.is_finite() && *t > 0.0);
        (self.temperature, self.temperature_source) = match fitted {
            Some(t) => (t, TemperatureSource::HeldOut),
            None => (fallback, TemperatureSource::Fallback),
        };
        (self.fit_samples, self.fit_mistakes) = (samples.len(), mistakes);
    }
}

/// `P(new instance) = σ(a·(score − b))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Logistic {
    pub slope: f64,
    pub offset: f64,
}

impl Logistic {
    pub fn probability(&self, score: f64) -> f64 {
        1.0 / (1.0 + (-self.slope * (score - self.offset)).exp())
    }

    /// The slope of a balanced fit of `novel` against `known` scores, centred at `at`: a probability whose
    /// decision point is the documented threshold, and whose steepness is what the held-out samples show.
    fn centred(known: &[f32], novel: &[f32], at: f32) -> Option<Self> {
        let fit = fit_logistic(known, novel, 0.5)?;
        Some(Self {
            slope: fit.slope,
            offset: f64::from(at),
        })
    }
}

/// The fitted model: computed from a network and the views it learned, used by every answer until the next
/// fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OpenSetModel {
    pub category: Level,
    pub instance: Level,
    /// `P(new instance | instance score)`: its slope fitted on held-out new instances against new views,
    /// its midpoint at the instance threshold, so `new_instance` ⟺ `p_new_instance > 0.5`.
    pub new_instance: Option<Logistic>,
    /// `P(unknown | category score)`: its slope fitted on held-out new categories against new instances
    /// (or new views), its midpoint at the category threshold, so `unknown` ⟺ `p_unknown > 0.5`.
    pub unknown: Option<Logistic>,
    /// Where the category threshold came from.
    pub category_evidence: CategoryEvidence,
    /// Held-out samples of each kind the fit saw.
    pub samples: SampleCounts,
    /// The background the novelty scores are relative to; `None` when the config leaves it out or the
    /// held-out samples carry no background distances. (A model persisted by a build without this field
    /// cannot be decoded and is refitted when the store opens.)
    pub background: Option<Background>,
}

/// What the category-level threshold was set against.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CategoryEvidence {
    /// Held-out new instances of categories that keep another instance: the `coverage` share of them
    /// scores below the threshold.
    NewInstances,
    /// No category has two instances, so nothing says how far a category's other instances lie: an object
    /// is called unknown only when it is as far from every category as the held-out new categories are (all
    /// but the least novel `1 − coverage` of them score above the threshold); nearer ones are new instances.
    NewCategories,
    /// Too few held-out samples: the learner's own novelty test stands in.
    #[default]
    None,
}

impl CategoryEvidence {
    pub fn name(self) -> &'static str {
        match self {
            CategoryEvidence::NewInstances => "new_instances",
            CategoryEvidence::NewCategories => "new_categories",
            CategoryEvidence::None => "none",
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SampleCounts {
    /// Learned views scored without themselves.
    pub new_views: usize,
    /// Learned views scored without their instance, while their category keeps another.
    pub new_instances: usize,
    /// Learned views scored without their instance, which was their category's only one.
    pub new_categories: usize,
}

/// One answer, before the front-ends shape it.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// Categories with calibrated probabilities, best first: those of an object of a learned category, times
    /// `1 − unknown_probability` when `unknown` is set.
    pub categories: Vec<(String, f64)>,
    /// The same ranking with the probabilities of an object known to be of a learned category (what
    /// fusing several views of one object combines).
    pub categories_if_known: Vec<(String, f64)>,
    /// Finest labels with the probability that the object is that one (new instances taken into account),
    /// best first.
    pub labels: Vec<(Label, f64)>,
    /// The top of `categories`.
    pub category: String,
    pub confidence: f64,
    /// The most probable finest label of `category`.
    pub label: Label,
    pub label_confidence: f64,
    pub unknown: bool,
    pub unknown_score: f64,
    pub new_instance: bool,
    pub new_instance_score: f64,
    /// Probability that the object is none of the learned instances (at least `unknown_probability`).
    pub new_instance_probability: f64,
    /// Probability that the object belongs to no learned category; the category probabilities sum to one
    /// minus it.
    pub unknown_probability: f64,
}

/// Key of a finest label in the instance level's tables.
pub fn label_key(label: &Label) -> String {
    match &label.instance {
        Some(i) => format!("{}/{}", label.category, i),
        None => label.category.clone(),
    }
}

fn quantile(values: &mut [f32], q: f32) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    let pos = (q.clamp(0.0, 1.0) * (values.len() - 1) as f32).round() as usize;
    Some(values[pos.min(values.len() - 1)])
}

/// One-sided confidence that a threshold from [`Threshold::from_scores`] lies above the population quantile.
pub const THRESHOLD_CONFIDENCE: f64 = 0.9;
/// The standard normal quantile of [`THRESHOLD_CONFIDENCE`].
const THRESHOLD_Z: f64 = 1.281_551_565_5;

/// The order statistic of `values` that lies above their population's `q` quantile with
/// [`THRESHOLD_CONFIDENCE`]: the number of samples below that quantile is Binomial(n, q), and the rank is its
/// upper bound `nq + z·√(nq(1 − q))` (normal approximation, rounded up, at most the largest value).
fn upper_quantile(values: &mut [f32], q: f32) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f32::total_cmp);
    let (n, q) = (values.len() as f64, f64::from(q.clamp(0.0, 1.0)));
    let rank = (n * q + THRESHOLD_Z * (n * q * (1.0 - q)).sqrt()).ceil() as usize;
    Some(values[rank.clamp(1, values.len()) - 1])
}

fn median(values: &mut [f32]) -> Option<f32> {
    quantile(values, 0.5)
}

/// `2r₁ − r₂` over the finite scaled distances (`r₁` alone when only one is finite).
fn novelty(scaled: impl Iterator<Item = f32>) -> Option<f32> {
    let (mut r1, mut r2) = (f32::INFINITY, f32::INFINITY);
    for r in scaled.filter(|r| r.is_finite()) {
        if r < r1 {
            r2 = r1;
            r1 = r;
        } else if r < r2 {
            r2 = r;
        }
    }
    if !r1.is_finite() {
        return None;
    }
    Some(if r2.is_finite() { 2.0 * r1 - r2 } else { r1 })
}

/// Category distances (nearest label of each category) from label distances.
fn category_distances(labels: &[Label], distances: &[f32]) -> BTreeMap<String, f32> {
    let mut out: BTreeMap<String, f32> = BTreeMap::new();
    for (l, &d) in labels.iter().zip(distances) {
        let e = out.entry(l.category.clone()).or_insert(f32::INFINITY);
        *e = e.min(d);
    }
    out
}

fn category_score(level: &Level, distances: &BTreeMap<String, f32>) -> Option<f32> {
    novelty(
        distances
            .iter()
            .filter_map(|(c, &d)| level.scale_of(c).map(|s| d / s)),
    )
}

fn label_score(level: &Level, labels: &[Label], distances: &[f32]) -> Option<f32> {
    novelty(
        labels
            .iter()
            .zip(distances)
            .filter_map(|(l, &d)| level.scale_of(&label_key(l)).map(|s| d / s)),
    )
}

/// Temperature by likelihood on the samples, or the fallback when they cannot fit one.
/// A sample with only the finite entries, which are all a softmax sees.
fn finite_sample(
    labels: &[Label],
    distances: &[f32],
    right: impl Fn(&Label) -> bool,
) -> DistanceSample {
    let (d, c): (Vec<f32>, Vec<bool>) = labels
        .iter()
        .zip(distances)
        .filter(|(_, d)| d.is_finite())
        .map(|(l, &d)| (d, right(l)))
        .unzip();
    DistanceSample {
        distances: d,
        correct: c,
    }
}

/// Weighted logistic regression of `y` on one score, by Newton's method with a small ridge on the slope; the
/// two kinds weigh `1 − prior` and `prior` in all.
fn fit_logistic(negatives: &[f32], positives: &[f32], prior: f64) -> Option<Logistic> {
    if negatives.len() < MIN_LOGISTIC_SAMPLES || positives.len() < MIN_LOGISTIC_SAMPLES {
        return None;
    }
    let (wn, wp) = (
        (1.0 - prior) / negatives.len() as f64,
        prior / positives.len() as f64,
    );
    let points: Vec<(f64, f64, f64)> = negatives
        .iter()
        .map(|&s| (f64::from(s), 0.0, wn))
        .chain(positives.iter().map(|&s| (f64::from(s), 1.0, wp)))
        .collect();
    // In terms of σ(w·s + c); the ridge keeps perfectly separated samples finite.
    let (mut w, mut c) = (1.0f64, -1.0f64);
    let ridge = 1e-3;
    for _ in 0..50 {
        let (mut gw, mut gc, mut hww, mut hwc, mut hcc) = (ridge * w, 0.0, ridge, 0.0, 0.0);
        for &(s, y, wt) in &points {
            let p = 1.0 / (1.0 + (-(w * s + c)).exp());
            let r = wt * (p - y);
            gw += r * s;
            gc += r;
            let h = wt * p * (1.0 - p);
            hww += h * s * s;
            hwc += h * s;
            hcc += h;
        }
        let det = hww * hcc - hwc * hwc;
        if det.is_nan() || det.abs() <= 1e-18 {
            break;
        }
        let dw = (hcc * gw - hwc * gc) / det;
        let dc = (hww * gc - hwc * gw) / det;
        w -= dw;
        c -= dc;
        if dw.abs() < 1e-9 && dc.abs() < 1e-9 {
            break;
        }
    }
    (w.is_finite() && c.is_finite() && w > 0.0).then(|| Logistic {
        slope: w,
        offset: -c / w,
    })
}

impl OpenSetModel {
    /// A model with no held-out samples: the fallback temperature and the learner's own novelty test.
    pub fn empty(config: &OpenSetConfig) -> Self {
        let level = Level {
            scales: BTreeMap::new(),
            pooled_scale: None,
            threshold_samples: 0,
            threshold: None,
            temperature: config.fallback_temperature,
            temperature_source: TemperatureSource::Fallback,
            fit_samples: 0,
            fit_mistakes: 0,
        };
        Self {
            category: level.clone(),
            instance: level,
            new_instance: None,
            unknown: None,
            category_evidence: CategoryEvidence::None,
            samples: SampleCounts::default(),
            background: None,
        }
    }

    /// Fits both levels on a network's held-out samples.
    pub fn fit(raw: &HeldOutSet, config: &OpenSetConfig) -> Self {
        let background = config
            .background
            .then(|| Background::fit(raw, config.coverage))
            .flatten();
        // Scales, thresholds and the novelty curves are fitted on the distances the novelty scores see;
        // temperatures on the plain ones, which the category and instance probabilities use.
        let relative = background.map(|b| b.apply_to(raw));
        let set = relative.as_ref().unwrap_or(raw);
        let labels = &set.labels;
        let mut counts = SampleCounts::default();
        // Instance level: spreads of new views around their own label.
        let mut own: BTreeMap<String, Vec<f32>> = BTreeMap::new();
        for s in &set.samples {
            if let Some(d) = s
                .without_view
                .as_ref()
                .map(|d| d[s.label])
                .filter(|d| d.is_finite())
            {
                own.entry(label_key(&labels[s.label])).or_default().push(d);
                counts.new_views += 1;
            }
        }
        let instance_scales = scales(&mut own, config.scale_quantile);
        let mut instance = Level {
            pooled_scale: pooled(&own, config.scale_quantile),
            scales: instance_scales,
            ..Self::empty(config).instance
        };
        // Category level: how far a learned view lies from its category's other instances.
        let mut spread: BTreeMap<String, Vec<f32>> = BTreeMap::new();
        let mut loio_categories = Vec::with_capacity(set.samples.len());
        for s in &set.samples {
            let cats = category_distances(labels, &s.without_label);
            let own_category = &labels[s.label].category;
            match cats.get(own_category).filter(|d| d.is_finite()) {
                Some(&d) => {
                    spread.entry(own_category.clone()).or_default().push(d);
                    counts.new_instances += 1;
                    loio_categories.push(Some(cats));
                }
                None => {
                    counts.new_categories += 1;
                    loio_categories.push(None);
                }
            }
        }
        let mut category_scales = scales(&mut spread, config.scale_quantile);
        // Categories with one instance: their instances' spread, times the ratio of category to instance
        // spread where both are known.
        let mut ratios: Vec<f32> = category_scales
            .iter()
            .filter_map(|(c, &sc)| {
                let inst = category_instance_scale(&instance, c)?;
                Some(sc / inst)
            })
            .collect();
        let ratio = median(&mut ratios).unwrap_or(1.0);
        for l in labels {
            if !category_scales.contains_key(&l.category) {
                if let Some(inst) = category_instance_scale(&instance, &l.category) {
                    category_scales.insert(l.category.clone(), ratio * inst);
                }
            }
        }
        let pooled_category = pooled(&spread, config.scale_quantile)
            .or_else(|| median(&mut category_scales.values().copied().collect::<Vec<_>>()));
        let mut category = Level {
            pooled_scale: pooled_category,
            scales: category_scales,
            ..Self::empty(config).category
        };
        // Thresholds: category scores of new instances of known categories (or, without any, of new views),
        // and instance scores of new views.
        let mut cat_scores: Vec<f32> = loio_categories
            .iter()
            .flatten()
            .filter_map(|cats| category_score(&category, cats))
            .collect();
        // New categories: every sampled view scored without its whole category (its instance's removal is
        // exact; its sibling instances only lose their nodes).
        let mut novel_scores: Vec<f32> = set
            .samples
            .iter()
            .filter_map(|s| {
                let mut cats = category_distances(labels, &s.without_label);
                cats.remove(&labels[s.label].category);
                category_score(&category, &cats)
            })
            .collect();
        let (mut unknown, mut category_evidence) = (None, CategoryEvidence::None);
        if cat_scores.len() >= MIN_THRESHOLD_SAMPLES {
            category.threshold_samples = cat_scores.len();
            category.threshold = Threshold::from_scores(&mut cat_scores, config.coverage);
            if let Some(t) = category.threshold {
                category_evidence = CategoryEvidence::NewInstances;
                unknown = Logistic::centred(&cat_scores, &novel_scores, t.at);
            }
        } else {
            let mut view_scores: Vec<f32> = set
                .samples
                .iter()
                .filter_map(|s| s.without_view.as_ref())
                .filter_map(|d| category_score(&category, &category_distances(labels, d)))
                .collect();
            category.threshold_samples = novel_scores.len();
            category.threshold =
                Threshold::below_novel(&mut novel_scores, &mut view_scores, config.coverage);
            if let Some(t) = category.threshold {
                category_evidence = CategoryEvidence::NewCategories;
                unknown = Logistic::centred(&view_scores, &novel_scores, t.at);
            }
        }
        let mut view_scores: Vec<f32> = set
            .samples
            .iter()
            .filter_map(|s| s.without_view.as_ref())
            .filter_map(|d| label_score(&instance, labels, d))
            .collect();
        let instance_positive: Vec<f32> = set
            .samples
            .iter()
            .filter_map(|s| label_score(&instance, labels, &s.without_label))
            .collect();
        instance.threshold_samples = view_scores.len();
        instance.threshold = Threshold::from_scores(&mut view_scores, config.coverage);
        let new_instance = instance
            .threshold
            .and_then(|t| Logistic::centred(&view_scores, &instance_positive, t.at));
        // Temperatures: categories on new instances, finest labels on new views.
        let cat_samples: Vec<DistanceSample> = raw
            .samples
            .iter()
            .zip(&loio_categories)
            .filter(|(_, c)| c.is_some())
            .map(|(s, _)| {
                let truth = &labels[s.label].category;
                finite_sample(labels, &s.without_label, |l| &l.category == truth)
            })
            .collect();
        category.fit_temperature(&cat_samples, config.fallback_temperature);
        let view_samples: Vec<DistanceSample> = raw
            .samples
            .iter()
            .filter_map(|s| {
                let d = s.without_view.as_ref()?;
                let truth = &labels[s.label];
                Some(finite_sample(labels, d, |l| l == truth))
            })
            .collect();
        instance.fit_temperature(&view_samples, config.fallback_temperature);
        Self {
            category,
            instance,
            new_instance,
            unknown,
            category_evidence,
            samples: counts,
            background,
        }
    }

    /// The answer for a query's distances to every label's nearest node and its distance to the network's
    /// background (`None` where the network has none). `fallback_novelty` is the learner's
    /// own novelty (distance over the nearest node's similarity threshold), used where a level has no
    /// threshold yet; `category_temperature` overrides the fitted one (an operator's fit on online evidence
    /// wins). `None` for an empty distance list.
    pub fn answer(
        &self,
        hits: &[(Label, f32)],
        background: Option<f32>,
        fallback_novelty: impl Fn() -> f32,
        category_temperature: Option<f32>,
    ) -> Option<Answer> {
        let hits: Vec<&(Label, f32)> = hits.iter().filter(|h| h.1.is_finite()).collect();
        if hits.is_empty() {
            return None;
        }
        let labels: Vec<Label> = hits.iter().map(|h| h.0.clone()).collect();
        let distances: Vec<f32> = hits.iter().map(|h| h.1).collect();
        // A category answer is backed by every held-out answer (a view scored without itself also names its
        // category), an instance answer by the new views only.
        let ceiling_cat = self.category.fit_samples + self.instance.fit_samples;
        let ceiling_inst = self.instance.fit_samples;
        // Category probabilities: a softmax over labels, summed per category.
        let p_labels = softmax(
            &distances,
            category_temperature.unwrap_or(self.category.temperature),
        );
        let mut cats: BTreeMap<&str, f64> = BTreeMap::new();
        for (l, p) in labels.iter().zip(&p_labels) {
            *cats.entry(l.category.as_str()).or_insert(0.0) += p;
        }
        // Novelty at both levels, on the distances relative to the background.
        let novelty_distances = match &self.background {
            Some(b) => b.apply(&distances, background),
            None => distances.clone(),
        };
        let cat_d = category_distances(&labels, &novelty_distances);
        let cat_raw = category_score(&self.category, &cat_d);
        let unknown_score = match (self.category.threshold, cat_raw) {
            (Some(t), Some(s)) => t.relative(s),
            _ => f64::from(fallback_novelty()),
        };
        let inst_raw = label_score(&self.instance, &labels, &novelty_distances);
        let new_instance_score = match (self.instance.threshold, inst_raw) {
            (Some(t), Some(s)) => t.relative(s),
            _ => unknown_score,
        };
        let unknown = unknown_score > 1.0;
        let new_instance = unknown || new_instance_score > 1.0;
        // A fitted curve is bounded as the categories are, by the held-out answers it was fitted on (the
        // bound's midpoint is one half, so the flags stay where they are); without one the flag is all that is
        // known, which a probability of 0 or 1 says.
        let p_unknown = match (self.unknown, cat_raw) {
            (Some(f), Some(s)) => {
                ceiling(f.probability(f64::from(s)), self.unknown_fit_samples(), 2)
            }
            _ => f64::from(u8::from(unknown)),
        };
        // An object of no learned category is none of the learned instances either.
        let p_new = match (self.new_instance, inst_raw) {
            (Some(f), Some(s)) => ceiling(
                f.probability(f64::from(s)),
                self.new_instance_fit_samples(),
                2,
            ),
            _ => f64::from(u8::from(new_instance)),
        }
        .max(p_unknown);
        // Category probabilities are those of an object of a learned category. Once the answer says the object
        // is of none, they are weighed by the chance that it is one after all, so `confidence` is below one
        // half whenever `unknown` is set. (Weighing every answer so would make the answers on known objects
        // under-confident: the held-out new categories, scored without their category's inputs in the
        // covariance only approximately, lie nearer the known ones than real new categories do, which keeps
        // `p_unknown` of a typical new instance near 0.2 on ETH-80 where it should be near 0.)
        let k = cats.len();
        let mut categories: Vec<(String, f64)> = cats
            .into_iter()
            .map(|(c, p)| (c.to_string(), ceiling(p, ceiling_cat, k)))
            .collect();
        // Ranked before scaling, so a certain unknown (every probability 0) keeps the ranking.
        categories.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let categories_if_known = categories.clone();
        if unknown {
            for (_, p) in &mut categories {
                *p *= 1.0 - p_unknown;
            }
        }
        let (category, confidence) = categories[0].clone();
        let p_inst = softmax(&distances, self.instance.temperature);
        let n = labels.len();
        let mut ranked: Vec<(Label, f64)> = labels
            .iter()
            .zip(&p_inst)
            .map(|(l, p)| (l.clone(), (1.0 - p_new) * ceiling(*p, ceiling_inst, n)))
            .collect();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let (label, label_confidence) = ranked
            .iter()
            .find(|(l, _)| l.category == category)
            .cloned()
            .unwrap_or((Label::category(category.clone()), 0.0));
        Some(Answer {
            categories,
            categories_if_known,
            labels: ranked,
            category,
            confidence,
            label,
            label_confidence,
            unknown,
            unknown_score,
            new_instance,
            new_instance_score,
            new_instance_probability: p_new,
            unknown_probability: p_unknown,
        })
    }
}

impl OpenSetModel {
    /// Held-out answers behind `P(unknown)`: the new categories against the new instances (or, without any,
    /// the new views).
    fn unknown_fit_samples(&self) -> usize {
        let known = match self.category_evidence {
            CategoryEvidence::NewInstances => self.samples.new_instances,
            CategoryEvidence::NewCategories | CategoryEvidence::None => self.samples.new_views,
        };
        self.samples.new_categories + known
    }

    /// Held-out answers behind `P(new instance)`: every view scored without its instance against the views
    /// scored without themselves.
    fn new_instance_fit_samples(&self) -> usize {
        self.samples.new_views + self.samples.new_instances + self.samples.new_categories
    }
}

/// Median instance scale of a category's labels.
fn category_instance_scale(instance: &Level, category: &str) -> Option<f32> {
    let prefix = format!("{category}/");
    let mut v: Vec<f32> = instance
        .scales
        .iter()
        .filter(|(k, _)| k.as_str() == category || k.starts_with(&prefix))
        .map(|(_, &s)| s)
        .collect();
    median(&mut v).or(instance.pooled_scale)
}

/// The quantile of every group's distances together: the scale of a group without enough of its own.
fn pooled(groups: &BTreeMap<String, Vec<f32>>, q: f32) -> Option<f32> {
    let mut all: Vec<f32> = groups.values().flatten().copied().collect();
    quantile(&mut all, q).filter(|s| *s > 0.0)
}

fn scales(groups: &mut BTreeMap<String, Vec<f32>>, q: f32) -> BTreeMap<String, f32> {
    groups
        .iter_mut()
        .filter(|(_, v)| v.len() >= MIN_SCALE_SAMPLES)
        .filter_map(|(k, v)| quantile(v, q).filter(|s| *s > 0.0).map(|s| (k.clone(), s)))
        .collect()
}

fn softmax(distances: &[f32], temperature: f32) -> Vec<f64> {
    lore_calibration::log_softmax_distances(distances, temperature)
        .into_iter()
        .map(f64::exp)
        .collect()
}

/// A probability estimated from `n` held-out answers, moved `1/(n + 2)` of the way towards uniform over `k`
/// classes: it cannot claim more certainty than that many answers can show (and the map is increasing, so
/// no ranking changes).
fn ceiling(p: f64, n: usize, k: usize) -> f64 {
    if k <= 1 {
        return p;
    }
    let n = n as f64 + 1.0;
    (n * p + 1.0 / k as f64) / (n + 1.0)
}

#[cfg(test)]
mod tests;
