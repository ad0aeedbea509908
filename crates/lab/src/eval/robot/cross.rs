//! Cross-condition recognition: objects learned in one condition and asked in another, through the
//! server, right after the last acknowledged learn.
//!
//! A robot is taught at one table, with one camera set-up, and then asked elsewhere. Each condition
//! is measured against the same objects' unlearned views in the learned condition, so the ratio of
//! the two accuracies is what the change of condition costs, not what the views' difficulty does.
//! Which conditions apply follows from the dataset:
//!
//! - the RGB-D Object Dataset (Lai, Bo, Ren & Fox 2011): other camera heights (its turntable
//!   sequences), and RGB only against RGB-D with masks, both ways;
//! - ETH-80 (Leibe & Schiele 2003): learned with masks and asked without, and the reverse;
//! - COIL-100 (Nene, Nayar & Murase 1996): learned plain, asked relit and in front of other
//!   backgrounds (copies made by the server's own augmentation, `lore_vision::augment`).

use std::collections::BTreeSet;
use std::io::Cursor;
use std::path::PathBuf;
use std::time::Instant;

use image::{GrayImage, Luma};
use rand::seq::SliceRandom;
use serde::Serialize;

use super::answer::{AnswerChecks, ServedAnswer};
use super::http::{Api, MadeCrop};
use super::metrics::{rate, ratio};
use super::Ctx;
use crate::eval::split::{self, Layout};
use crate::eval::View;
use lore_vision::augment::{augment_rgb, copy_seed, AugmentOptions};

/// Crops learned per object from the learned camera height (RGB-D Object Dataset).
pub const HEIGHT_LEARNED: usize = 12;
/// Also measured for the modality pair: the few crops per object of the modality test the issue
/// describes.
pub const HEIGHT_LEARNED_FEW: usize = 3;
/// ETH-80: instances learned per category (one more is held out), views learned per instance.
pub const MASK_INSTANCES: usize = 2;
pub const MASK_VIEWS: usize = 10;
/// COIL-100: objects learned, evenly spaced poses learned per object, and every this many of the
/// other poses asked.
pub const LIGHT_OBJECTS: usize = 20;
pub const LIGHT_POSES: usize = 8;
pub const LIGHT_QUERY_STEP: usize = 4;
/// COIL-100 is photographed on black: pixels with every channel at or below this are background,
/// which gives the silhouette the background replacement needs (the dataset has no masks).
const COIL_BLACK: u8 = 30;

/// Which family of conditions a dataset allows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Turntable sequences at several camera heights, with depth and masks.
    Heights,
    /// Masks on several instances per category.
    Masks,
    /// One object per category on a turntable, plain: relit and re-backgrounded.
    Lighting,
}

/// The kind of conditions `views` allow.
pub fn kind(views: &[View], layout: Layout) -> Option<Kind> {
    let sequences: BTreeSet<&str> = views.iter().filter_map(|v| v.sequence.as_deref()).collect();
    if sequences.len() >= 2 && views.iter().any(|v| v.depth.is_some()) {
        Some(Kind::Heights)
    } else if layout == Layout::Instances && views.iter().any(|v| v.mask.is_some()) {
        Some(Kind::Masks)
    } else if layout == Layout::Turntable {
        Some(Kind::Lighting)
    } else {
        None
    }
}

pub fn not_applicable(views: &[View], layout: Layout) -> Option<String> {
    kind(views, layout).is_none().then(|| {
        "needs a second condition: camera heights with depth (RGB-D Object Dataset), masks on several instances per category (ETH-80), or one object per category on a turntable to relight (COIL-100)".into()
    })
}

/// One learned condition asked in one other condition.
#[derive(Debug, Clone, Serialize)]
pub struct Condition {
    pub learned: String,
    pub asked: String,
    pub learned_per_object: usize,
    /// Views the server acknowledged.
    pub learned_views: usize,
    /// Answers in the new condition, and in the learned one (same objects, views not learned).
    pub asked_views: usize,
    pub same_views: usize,
    /// Category accuracy in the new condition and in the learned one, and their ratio.
    pub accuracy: Option<f64>,
    pub same_accuracy: Option<f64>,
    pub ratio: Option<f64>,
    /// Among answers whose category is right: `unknown: true`, and `new_instance: true` on views of
    /// learned instances (where it is wrong); new condition, then learned condition.
    pub unknown_when_right: Option<f64>,
    pub new_instance_when_right: Option<f64>,
    pub same_unknown_when_right: Option<f64>,
    pub same_new_instance_when_right: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CrossRun {
    pub seed: u64,
    pub kind: Kind,
    pub conditions: Vec<Condition>,
    pub seconds: f64,
}

/// One object's category, instance and learned views, in the learned condition.
type Lesson = (String, String, Vec<View>);
/// A view's position in its object's pose order, and the view.
type Posed = (usize, usize);

/// The truth about an asked crop.
#[derive(Debug, Clone)]
struct Truth {
    category: String,
    instance_learned: bool,
}

/// A set of answers in one condition.
struct Asked {
    truth: Vec<Truth>,
    answers: Vec<Option<ServedAnswer>>,
}

/// Accuracy, and the flags among right answers, of one set.
struct Figures {
    answered: usize,
    accuracy: Option<f64>,
    unknown_when_right: Option<f64>,
    new_instance_when_right: Option<f64>,
}

impl Asked {
    fn figures(&self) -> Figures {
        let answered: Vec<(&Truth, &ServedAnswer)> = self
            .truth
            .iter()
            .zip(&self.answers)
            .filter_map(|(t, a)| a.as_ref().map(|a| (t, a)))
            .collect();
        let right: Vec<&(&Truth, &ServedAnswer)> = answered
            .iter()
            .filter(|(t, a)| a.category_right(&t.category))
            .collect();
        Figures {
            answered: answered.len(),
            accuracy: ratio(right.len(), answered.len()),
            unknown_when_right: rate(right.iter().map(|(_, a)| a.unknown)),
            new_instance_when_right: rate(
                right
                    .iter()
                    .filter(|(t, _)| t.instance_learned)
                    .map(|(_, a)| a.new_instance),
            ),
        }
    }
}

fn condition(
    learned: &str,
    asked: &str,
    learned_per_object: usize,
    learned_views: usize,
    new: &Asked,
    same: &Asked,
) -> Condition {
    let (n, s) = (new.figures(), same.figures());
    Condition {
        learned: learned.into(),
        asked: asked.into(),
        learned_per_object,
        learned_views,
        asked_views: n.answered,
        same_views: s.answered,
        accuracy: n.accuracy,
        same_accuracy: s.accuracy,
        ratio: n
            .accuracy
            .zip(s.accuracy)
            .and_then(|(a, b)| (b > 0.0).then(|| a / b)),
        unknown_when_right: n.unknown_when_right,
        new_instance_when_right: n.new_instance_when_right,
        same_unknown_when_right: s.unknown_when_right,
        same_new_instance_when_right: s.new_instance_when_right,
    }
}

fn rgb_only(v: &View) -> View {
    View {
        depth: None,
        mask: None,
        ..v.clone()
    }
}

fn unmasked(v: &View) -> View {
    View {
        mask: None,
        ..v.clone()
    }
}

/// `n` indices spread evenly over `0..len` (all of them when `len <= n`).
fn evenly(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    (0..n).map(|i| i * len / n).collect()
}

/// A fresh network that learned `learn` (objects' views, already in the learned condition).
fn learned_network(
    ctx: &Ctx,
    seed: u64,
    learn: &[Lesson],
) -> anyhow::Result<(lore_client::launcher::Server, Api, usize)> {
    let server = ctx.networks.fresh(seed)?;
    let api = Api::new(server.client());
    let mut learned = 0;
    for (category, instance, views) in learn {
        let refs: Vec<&View> = views.iter().collect();
        learned += api.learn(category, Some(instance), &refs)?;
    }
    Ok((server, api, learned))
}

/// Asks every set at once after the last learn: one batch, new conditions first.
fn ask_views(
    ctx: &Ctx,
    api: &Api,
    sets: &[&[(View, Truth)]],
    checks: &mut AnswerChecks,
) -> Vec<Asked> {
    let all: Vec<&View> = sets.iter().flat_map(|s| s.iter().map(|(v, _)| v)).collect();
    let mut answers = api.classify_all(&all, ctx.clients, checks).into_iter();
    sets.iter()
        .map(|s| Asked {
            truth: s.iter().map(|(_, t)| t.clone()).collect(),
            answers: answers.by_ref().take(s.len()).collect(),
        })
        .collect()
}

fn truth(v: &View, instance_learned: bool) -> Truth {
    Truth {
        category: v.category.clone(),
        instance_learned,
    }
}

/// RGB-D Object Dataset: learned at the lowest camera height, RGB-D with masks (and, for the
/// modality pair, RGB only); asked at the other heights and in the other modality.
fn heights(ctx: &Ctx, seed: u64, checks: &mut AnswerChecks) -> anyhow::Result<Vec<Condition>> {
    let views = ctx.scanned;
    let mut sequences: Vec<&str> = views.iter().filter_map(|v| v.sequence.as_deref()).collect();
    sequences.sort_by_key(|s| (s.parse::<u64>().unwrap_or(u64::MAX), s.to_string()));
    sequences.dedup();
    let Some((&base, others)) = sequences.split_first() else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for per_object in [HEIGHT_LEARNED, HEIGHT_LEARNED_FEW] {
        let (mut learn, mut same, mut other) = (Vec::new(), Vec::new(), Vec::new());
        for o in ctx.objects {
            let at_base: Vec<&View> = o
                .views
                .iter()
                .map(|&v| &views[v])
                .filter(|v| v.sequence.as_deref() == Some(base))
                .collect();
            let picked: BTreeSet<usize> = evenly(at_base.len(), per_object).into_iter().collect();
            let mut taught = Vec::new();
            for (k, v) in at_base.iter().enumerate() {
                if picked.contains(&k) {
                    taught.push((*v).clone());
                } else {
                    same.push(((*v).clone(), truth(v, true)));
                }
            }
            if !taught.is_empty() {
                learn.push((o.category.clone(), o.instance.clone(), taught));
            }
            other.extend(o.views.iter().map(|&v| &views[v]).filter_map(|v| {
                let s = v.sequence.as_deref()?;
                (s != base).then(|| (s.to_string(), (v.clone(), truth(v, true))))
            }));
        }
        if learn.is_empty() {
            continue;
        }
        let rgbd = format!("height {base}, RGB-D + mask");
        let rgb = format!("height {base}, RGB only");
        let same_rgb: Vec<(View, Truth)> =
            same.iter().map(|(v, t)| (rgb_only(v), t.clone())).collect();
        // Learned RGB-D with masks: other heights, and RGB only at the learned height.
        let (server, api, learned) = learned_network(ctx, seed, &learn)?;
        let mut sets: Vec<Vec<(View, Truth)>> = others
            .iter()
            .map(|h| {
                other
                    .iter()
                    .filter(|(s, _)| s == h)
                    .map(|(_, x)| x.clone())
                    .collect()
            })
            .collect();
        sets.push(same_rgb.clone());
        sets.push(same.clone());
        let refs: Vec<&[(View, Truth)]> = sets.iter().map(Vec::as_slice).collect();
        let asked = ask_views(ctx, &api, &refs, checks);
        server.stop()?;
        let same_asked = &asked[asked.len() - 1];
        for (h, a) in others.iter().zip(&asked) {
            if !a.truth.is_empty() {
                out.push(condition(
                    &rgbd,
                    &format!("height {h}, RGB-D + mask"),
                    per_object,
                    learned,
                    a,
                    same_asked,
                ));
            }
        }
        out.push(condition(
            &rgbd,
            &rgb,
            per_object,
            learned,
            &asked[others.len()],
            same_asked,
        ));
        // Learned RGB only: RGB-D with masks at the learned height.
        let learn_rgb: Vec<Lesson> = learn
            .iter()
            .map(|(c, i, vs)| (c.clone(), i.clone(), vs.iter().map(rgb_only).collect()))
            .collect();
        let (server, api, learned) = learned_network(ctx, seed, &learn_rgb)?;
        let asked = ask_views(ctx, &api, &[&same, &same_rgb], checks);
        server.stop()?;
        out.push(condition(
            &rgb, &rgbd, per_object, learned, &asked[0], &asked[1],
        ));
    }
    Ok(out)
}

/// ETH-80: per category two instances learned (ten random views each) and one held out; learned
/// with masks and asked without, and the reverse, on the held-out instance's views and the learned
/// instances' other views.
fn masks(ctx: &Ctx, seed: u64, checks: &mut AnswerChecks) -> anyhow::Result<Vec<Condition>> {
    let views = ctx.scanned;
    let mut rng = super::rng(seed, super::Stream::Cross);
    let (mut learn, mut ask) = (Vec::new(), Vec::new());
    for objects in split::by_category(ctx.objects).values() {
        let drawn = split::shuffled(objects, &mut rng);
        let drawn = &drawn[..drawn.len().min(MASK_INSTANCES + 1)];
        let Some((held, taught)) = drawn.split_first() else {
            continue;
        };
        ask.extend(
            ctx.objects[*held]
                .views
                .iter()
                .map(|&v| (views[v].clone(), truth(&views[v], false))),
        );
        for &o in taught {
            let order = split::shuffled(&ctx.objects[o].views, &mut rng);
            let (t, rest) = order.split_at(MASK_VIEWS.min(order.len()));
            learn.push((
                ctx.objects[o].category.clone(),
                ctx.objects[o].instance.clone(),
                t.iter().map(|&v| views[v].clone()).collect::<Vec<_>>(),
            ));
            ask.extend(
                rest.iter()
                    .map(|&v| (views[v].clone(), truth(&views[v], true))),
            );
        }
    }
    learn.shuffle(&mut rng);
    let plain_ask: Vec<(View, Truth)> = ask.iter().map(|(v, t)| (unmasked(v), t.clone())).collect();
    let learn_plain: Vec<Lesson> = learn
        .iter()
        .map(|(c, i, vs)| (c.clone(), i.clone(), vs.iter().map(unmasked).collect()))
        .collect();
    let mut out = Vec::new();
    for (learned_name, asked_name, learn, new, same) in [
        ("with masks", "without masks", &learn, &plain_ask, &ask),
        (
            "without masks",
            "with masks",
            &learn_plain,
            &ask,
            &plain_ask,
        ),
    ] {
        let (server, api, learned) = learned_network(ctx, seed, learn)?;
        let asked = ask_views(ctx, &api, &[new, same], checks);
        server.stop()?;
        out.push(condition(
            learned_name,
            asked_name,
            MASK_VIEWS,
            learned,
            &asked[0],
            &asked[1],
        ));
    }
    Ok(out)
}

/// COIL-100's silhouette: everything brighter than its black backdrop.
fn silhouette(rgb: &image::RgbImage) -> GrayImage {
    GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
        let p = rgb.get_pixel(x, y).0;
        Luma([if p.iter().any(|&c| c > COIL_BLACK) {
            255
        } else {
            0
        }])
    })
}

fn png(img: &image::RgbImage) -> anyhow::Result<Vec<u8>> {
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

/// A relit or re-backgrounded copy of `view`, seeded by the view's index so a run is reproducible.
fn copy(view: &View, opts: &AugmentOptions, seed: u64) -> anyhow::Result<MadeCrop> {
    let rgb = image::open(&view.rgb)
        .map_err(|e| anyhow::anyhow!("reading {}: {e}", view.rgb.display()))?
        .to_rgb8();
    let mask = opts.background.then(|| silhouette(&rgb));
    let out = augment_rgb(&rgb, mask.as_ref(), opts, seed);
    Ok((
        PathBuf::from(format!("{}#copy", view.rgb.display())),
        lore_client::Crop::rgb(png(&out)?),
    ))
}

/// COIL-100: 20 objects learned from 8 evenly spaced poses, plain; asked at other poses plain,
/// relit and in front of other backgrounds.
fn lighting(ctx: &Ctx, seed: u64, checks: &mut AnswerChecks) -> anyhow::Result<Vec<Condition>> {
    let views = ctx.scanned;
    let mut rng = super::rng(seed, super::Stream::Cross);
    let all: Vec<usize> = (0..ctx.objects.len()).collect();
    let mut chosen = split::shuffled(&all, &mut rng);
    chosen.truncate(LIGHT_OBJECTS);
    let (mut learn, mut ask) = (Vec::new(), Vec::new());
    for &o in &chosen {
        let mut vs = ctx.objects[o].views.clone();
        vs.sort_by_key(|&v| (split::pose_deg(&views[v]), views[v].frame));
        let picked: BTreeSet<usize> = evenly(vs.len(), LIGHT_POSES).into_iter().collect();
        let (taught, rest): (Vec<Posed>, Vec<Posed>) = vs
            .iter()
            .copied()
            .enumerate()
            .partition(|(k, _)| picked.contains(k));
        learn.push((
            ctx.objects[o].category.clone(),
            ctx.objects[o].instance.clone(),
            taught
                .iter()
                .map(|&(_, v)| views[v].clone())
                .collect::<Vec<_>>(),
        ));
        ask.extend(rest.iter().step_by(LIGHT_QUERY_STEP).map(|&(_, v)| v));
    }
    let (server, api, learned) = learned_network(ctx, seed, &learn)?;
    let plain: Vec<(View, Truth)> = ask
        .iter()
        .map(|&v| (views[v].clone(), truth(&views[v], true)))
        .collect();
    let plain_asked = ask_views(ctx, &api, &[&plain], checks);
    let mut out = Vec::new();
    let relit = AugmentOptions {
        copies: 1,
        lighting: true,
        background: false,
        ..AugmentOptions::default()
    };
    let background = AugmentOptions {
        copies: 1,
        lighting: false,
        background: true,
        ..AugmentOptions::default()
    };
    for (name, opts) in [("relit", &relit), ("other backgrounds", &background)] {
        let mut crops = Vec::new();
        let mut truths = Vec::new();
        for &v in &ask {
            match copy(&views[v], opts, copy_seed(seed, v)) {
                Ok(c) => {
                    crops.push(c);
                    truths.push(truth(&views[v], true));
                }
                Err(e) => eprintln!(
                    "warning: no {name} copy of {}: {e:#}",
                    views[v].rgb.display()
                ),
            }
        }
        let answers = api.classify_all_made(&crops, ctx.clients, checks);
        out.push(condition(
            "plain, 8 poses",
            &format!("other poses, {name}"),
            LIGHT_POSES,
            learned,
            &Asked {
                truth: truths,
                answers,
            },
            &plain_asked[0],
        ));
    }
    server.stop()?;
    Ok(out)
}

pub fn run(ctx: &Ctx, seed: u64, checks: &mut AnswerChecks) -> anyhow::Result<CrossRun> {
    let started = Instant::now();
    let Some(kind) = kind(ctx.scanned, ctx.layout) else {
        anyhow::bail!(
            "{}",
            not_applicable(ctx.scanned, ctx.layout).unwrap_or_default()
        );
    };
    let conditions = match kind {
        Kind::Heights => heights(ctx, seed, checks)?,
        Kind::Masks => masks(ctx, seed, checks)?,
        Kind::Lighting => lighting(ctx, seed, checks)?,
    };
    for c in &conditions {
        eprintln!(
            "[cross seed {seed}] learned {} ({} per object), asked {}: accuracy {} against {} in the learned condition",
            c.learned,
            c.learned_per_object,
            c.asked,
            c.accuracy.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x)),
            c.same_accuracy.map_or("–".into(), |x| format!("{:.1} %", 100.0 * x)),
        );
    }
    Ok(CrossRun {
        seed,
        kind,
        conditions,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evenly_spread_and_silhouette() {
        assert_eq!(evenly(24, 12), (0..12).map(|i| 2 * i).collect::<Vec<_>>());
        assert_eq!(evenly(3, 12), vec![0, 1, 2]);
        assert_eq!(evenly(72, 8), vec![0, 9, 18, 27, 36, 45, 54, 63]);
        let mut img = image::RgbImage::new(2, 1);
        img.put_pixel(1, 0, image::Rgb([200, 10, 10]));
        assert_eq!(silhouette(&img).as_raw(), &vec![0, 255]);
    }

    #[test]
    fn right_answers_flagged_are_counted_among_right_ones() {
        let answer = |c: &str, unknown: bool, new_instance: bool| {
            Some(ServedAnswer {
                category: Some(c.into()),
                unknown: Some(unknown),
                new_instance: Some(new_instance),
                ..ServedAnswer::default()
            })
        };
        let t = |c: &str, learned: bool| Truth {
            category: c.into(),
            instance_learned: learned,
        };
        let new = Asked {
            truth: vec![
                t("cup", true),
                t("cup", false),
                t("pear", true),
                t("pear", true),
            ],
            answers: vec![
                answer("cup", true, false),
                answer("cup", false, true),
                answer("apple", false, false),
                None,
            ],
        };
        let same = Asked {
            truth: vec![t("cup", true)],
            answers: vec![answer("cup", false, false)],
        };
        let c = condition("a", "b", 1, 1, &new, &same);
        assert_eq!((c.asked_views, c.same_views), (3, 1));
        assert_eq!(c.accuracy, Some(2.0 / 3.0));
        assert_eq!(c.ratio, Some(2.0 / 3.0));
        assert_eq!(c.unknown_when_right, Some(0.5));
        // The held-out instance's `new_instance: true` is right, so it is not counted.
        assert_eq!(c.new_instance_when_right, Some(0.0));
    }
}
