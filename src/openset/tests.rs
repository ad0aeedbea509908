use super::*;
use lore_learner::HeldOut;

fn label(c: &str, i: &str) -> Label {
    Label::instance(c, i)
}

/// Two categories with three instances each; distances laid out so that a new view lies clearly nearest
/// its own label, a new instance about as near its category's other instances, and one new instance in four
/// nearer the other category (mistakes to fit a temperature on).
fn synthetic() -> HeldOutSet {
    let labels = vec![
        label("cup", "a"),
        label("cup", "b"),
        label("cup", "c"),
        label("box", "a"),
        label("box", "b"),
        label("box", "c"),
    ];
    let mut samples = Vec::new();
    for own in 0..6 {
        let category = own / 3;
        for k in 0..12 {
            let jitter = (k as f32) * 0.1;
            let mut view = vec![20.0 + jitter; 6];
            for (j, d) in view.iter_mut().enumerate() {
                if j / 3 == category {
                    *d = 6.0 + jitter + 0.3 * (j % 3) as f32;
                }
            }
            view[own] = 2.0 + jitter;
            let mut label_out = view.clone();
            label_out[own] = f32::INFINITY;
            if k % 4 == 0 {
                label_out[3 * (1 - category)] = 5.0;
            }
            samples.push(HeldOut {
                view: samples.len(),
                label: own,
                without_view: Some(view),
                without_label: label_out,
                background_without_view: None,
                background_without_label: None,
            });
        }
    }
    HeldOutSet { labels, samples }
}

/// Distances to the synthetic set's six labels, in its order.
fn hits(d: [f32; 6]) -> Vec<(Label, f32)> {
    synthetic().labels.into_iter().zip(d).collect()
}

/// The learner's novelty, for a model that must not ask for it.
fn never() -> f32 {
    panic!("the model has thresholds; the fallback must not be asked")
}

#[test]
fn fit_sets_scales_thresholds_and_temperatures() {
    let model = OpenSetModel::fit(&synthetic(), &OpenSetConfig::default());
    assert_eq!(model.samples.new_views, 72);
    assert_eq!(model.samples.new_instances, 72);
    assert_eq!(model.samples.new_categories, 0);
    assert_eq!(model.instance.scales.len(), 6);
    assert_eq!(model.category.scales.len(), 2);
    assert!(model.category.threshold.is_some() && model.instance.threshold.is_some());
    assert_eq!(
        model.category.temperature_source,
        TemperatureSource::HeldOut
    );
    assert!(model.new_instance.is_some());
}

#[test]
fn answers_separate_the_three_situations() {
    let model = OpenSetModel::fit(&synthetic(), &OpenSetConfig::default());
    let known = model
        .answer(&hits([2.5, 6.5, 6.8, 20.0, 20.0, 20.0]), None, never, None)
        .unwrap();
    assert_eq!(known.category, "cup");
    assert_eq!(known.label, label("cup", "a"));
    assert!(!known.unknown && !known.new_instance);
    let new_instance = model
        .answer(&hits([6.5, 6.4, 6.6, 20.0, 20.0, 20.0]), None, never, None)
        .unwrap();
    assert_eq!(new_instance.category, "cup");
    assert!(!new_instance.unknown && new_instance.new_instance);
    assert!(new_instance.label_confidence < known.label_confidence);
    let new_category = model
        .answer(
            &hits([30.0, 31.0, 30.5, 31.5, 30.2, 30.9]),
            None,
            never,
            None,
        )
        .unwrap();
    assert!(new_category.unknown && new_category.new_instance);
    assert!(new_category.unknown_score > new_instance.unknown_score);
    for a in [&known, &new_instance, &new_category] {
        assert_eq!(
            a.categories[0].0, a.category,
            "the answer is the top of its ranking"
        );
        assert!(a.confidence < 1.0);
        let total: f64 = a.categories.iter().map(|c| c.1).sum();
        let expected = if a.unknown {
            1.0 - a.unknown_probability
        } else {
            1.0
        };
        assert!((total - expected).abs() < 1e-9);
        // One probability model: each flag is its probability past one half, its score past 1.
        assert_eq!(a.unknown, a.unknown_probability > 0.5);
        assert_eq!(a.unknown, a.unknown_score > 1.0);
        assert_eq!(a.new_instance, a.new_instance_probability > 0.5);
        assert!(a.new_instance_probability >= a.unknown_probability);
        if a.unknown {
            assert!(a.confidence < 0.5, "{a:?}");
        }
    }
    assert!(known.unknown_probability < 0.5 && known.new_instance_probability < 0.5);
}

/// `p_unknown` and `p_new_instance` claim no more certainty than the held-out answers they were fitted on
/// can show, however far the object lies, and the flags stay at one half.
#[test]
fn novelty_probabilities_are_bounded_by_their_evidence() {
    let model = OpenSetModel::fit(&synthetic(), &OpenSetConfig::default());
    let far = model
        .answer(&hits([1e4, 1e4, 1e4, 1e4, 1e4, 1e4]), None, never, None)
        .unwrap();
    let near = model
        .answer(&hits([0.0, 6.5, 6.8, 20.0, 20.0, 20.0]), None, never, None)
        .unwrap();
    // 72 new instances against no new category; 144 answers without an instance or a view.
    let unknown_bound = 0.5 / (72.0 + 2.0);
    let new_instance_bound = 0.5 / (144.0 + 2.0);
    assert!(far.unknown && far.new_instance);
    assert!(
        (far.unknown_probability - (1.0 - unknown_bound)).abs() < 1e-9,
        "{far:?}"
    );
    assert!(far.new_instance_probability >= far.unknown_probability);
    assert!(!near.unknown && !near.new_instance);
    assert!(
        near.unknown_probability >= unknown_bound - 1e-12,
        "{near:?}"
    );
    assert!(near.new_instance_probability >= new_instance_bound - 1e-12);
    assert!(near.new_instance_probability < 1e-2);
}

/// One instance per category: held-out new instances do not exist, so only an object as far from every
/// category as the categories are from each other is unknown; a new object nearer one category is a new
/// instance of it.
#[test]
fn with_one_instance_per_category_a_near_object_is_a_new_instance() {
    let labels = vec![label("cup", "a"), label("box", "a")];
    let mut samples = Vec::new();
    for own in 0..2 {
        for k in 0..16 {
            let jitter = (k as f32) * 0.1;
            let mut view = vec![20.0 + jitter; 2];
            view[own] = 2.0 + jitter;
            let mut label_out = view.clone();
            label_out[own] = f32::INFINITY;
            samples.push(HeldOut {
                view: samples.len(),
                label: own,
                without_view: Some(view),
                without_label: label_out,
                background_without_view: None,
                background_without_label: None,
            });
        }
    }
    let model = OpenSetModel::fit(&HeldOutSet { labels, samples }, &OpenSetConfig::default());
    assert_eq!(model.category_evidence, CategoryEvidence::NewCategories);
    assert_eq!(model.samples.new_categories, 32);
    let hits = |d: [f32; 2]| vec![(label("cup", "a"), d[0]), (label("box", "a"), d[1])];
    let never = || panic!("the model has thresholds");
    // Farther from its cup than any learned view, much nearer than the box is.
    let new_cup = model.answer(&hits([7.0, 21.0]), None, never, None).unwrap();
    assert_eq!(new_cup.category, "cup");
    assert!(!new_cup.unknown && new_cup.new_instance, "{new_cup:?}");
    let far = model
        .answer(&hits([40.0, 41.0]), None, never, None)
        .unwrap();
    assert!(far.unknown, "{far:?}");
}

#[test]
fn without_samples_the_learners_novelty_decides() {
    let model = OpenSetModel::empty(&OpenSetConfig::default());
    let hits = vec![(label("cup", "a"), 3.0), (label("box", "a"), 9.0)];
    let a = model.answer(&hits, None, || 1.5, None).unwrap();
    assert!(a.unknown && a.new_instance);
    assert_eq!(a.unknown_score, 1.5);
    let b = model.answer(&hits, None, || 0.5, None).unwrap();
    assert!(!b.unknown && !b.new_instance);
    assert_eq!(b.category, "cup");
    assert!(model.answer(&[], None, || 0.0, None).is_none());
}

#[test]
fn ceiling_keeps_order_and_distance_from_certainty() {
    assert!(ceiling(1.0, 0, 2) < 1.0);
    assert!(ceiling(1.0, 98, 2) > 0.99 && ceiling(1.0, 98, 2) < 0.999);
    assert!(ceiling(0.7, 10, 3) > ceiling(0.6, 10, 3));
    assert_eq!(ceiling(1.0, 0, 1), 1.0);
}

#[test]
fn novelty_discounts_a_clear_winner() {
    assert_eq!(novelty([1.0, 3.0].into_iter()), Some(-1.0));
    assert_eq!(novelty([2.0, 2.5].into_iter()), Some(1.5));
    assert_eq!(novelty([2.0, f32::INFINITY].into_iter()), Some(2.0));
    assert_eq!(novelty(std::iter::empty()), None);
}

#[test]
fn logistic_orders_scores() {
    let neg: Vec<f32> = (0..20).map(|i| i as f32 * 0.05).collect();
    let pos: Vec<f32> = (0..20).map(|i| 0.8 + i as f32 * 0.05).collect();
    let f = fit_logistic(&neg, &pos, 0.5).unwrap();
    assert!(f.probability(0.0) < 0.2 && f.probability(2.0) > 0.8);
    assert!(fit_logistic(&neg[..2], &pos, 0.5).is_none());
    // A lower prior of new objects moves the midpoint up.
    let rare = fit_logistic(&neg, &pos, 0.1).unwrap();
    assert!(rare.offset > f.offset);
}

#[test]
fn thresholds_lie_above_the_sample_quantile_by_a_margin_that_shrinks() {
    // Uniform scores: the sample 0.9 quantile of n is about 0.9; the bound is above it, by less as n grows.
    let margin = |n: usize| {
        let mut v: Vec<f32> = (0..n).map(|i| i as f32 / n as f32).collect();
        upper_quantile(&mut v, 0.9).unwrap() - 0.9
    };
    assert!(margin(50) > 0.04 && margin(50) < 0.08, "{}", margin(50));
    assert!(
        margin(5000) > 0.0 && margin(5000) < 0.01,
        "{}",
        margin(5000)
    );
    // Too few samples for a margin: the largest one.
    let mut few = vec![0.3, 0.1, 0.2];
    assert_eq!(upper_quantile(&mut few, 0.9), Some(0.3));
}

/// The synthetic set with background distances: new views of learned objects lie 10 to 11 from the
/// background, held-out new instances as far.
fn with_backgrounds() -> HeldOutSet {
    let mut set = synthetic();
    for (k, s) in set.samples.iter_mut().enumerate() {
        let b = 10.0 + (k % 12) as f32 / 11.0;
        s.background_without_view = Some(b);
        s.background_without_label = Some(b);
    }
    set
}

fn with_background() -> OpenSetConfig {
    OpenSetConfig {
        background: true,
        ..OpenSetConfig::default()
    }
}

/// A change of scene adds the same amount to the squared distance to every node and to the background: the
/// novelty scores take off what lies beyond the held-out new views' reach, so a known object in another scene
/// scores as it does in the learned one, where plain distances call it unknown.
#[test]
fn a_change_of_scene_is_taken_off_the_novelty_scores() {
    let set = with_backgrounds();
    let model = OpenSetModel::fit(&set, &with_background());
    let reach = model.background.expect("fitted with backgrounds").reach;
    assert!(
        (100.0..=121.0).contains(&reach),
        "the coverage quantile of 10..11 squared, got {reach}"
    );
    let near = [2.5f32, 6.5, 6.8, 20.0, 20.0, 20.0];
    let in_scene = model.answer(&hits(near), Some(10.0), never, None).unwrap();
    assert!(!in_scene.unknown && !in_scene.new_instance, "{in_scene:?}");
    // Within reach nothing is taken off.
    let background = model.background.unwrap();
    assert_eq!(background.apply(&near, Some(10.0)), near.to_vec());
    let plain = OpenSetModel::fit(&set, &OpenSetConfig::default());
    let shift = 400.0f32;
    let moved = near.map(|d| (d * d + shift).sqrt());
    // As far beyond the reach as the shift: all of it is taken off.
    let farther = (reach + shift).sqrt();
    let elsewhere = model
        .answer(&hits(moved), Some(farther), never, None)
        .unwrap();
    assert_eq!(elsewhere.category, "cup");
    assert!(!elsewhere.unknown, "{elsewhere:?}");
    assert!(
        (elsewhere.unknown_score - in_scene.unknown_score).abs() < 1e-3,
        "{} in the other scene against {} in the learned one",
        elsewhere.unknown_score,
        in_scene.unknown_score
    );
    let plain_elsewhere = plain
        .answer(&hits(moved), Some(farther), never, None)
        .unwrap();
    assert!(plain_elsewhere.unknown, "{plain_elsewhere:?}");
    // The probabilities of the categories keep the plain distances.
    assert_eq!(
        elsewhere.categories_if_known,
        plain_elsewhere.categories_if_known
    );
}

/// An object far from every node but no farther from the background than learned views are is still new.
#[test]
fn an_object_within_the_scene_far_from_every_node_stays_unknown() {
    let model = OpenSetModel::fit(&with_backgrounds(), &with_background());
    let far = model
        .answer(
            &hits([30.0, 31.0, 30.5, 31.5, 30.2, 30.9]),
            Some(10.5),
            never,
            None,
        )
        .unwrap();
    assert!(far.unknown && far.new_instance, "{far:?}");
}

/// Without background distances (a cosine network) or with the setting off (the default), the model has no
/// background, and its answers are those of plain distances.
#[test]
fn no_background_without_its_distances_or_when_switched_off() {
    assert!(OpenSetModel::fit(&synthetic(), &with_background())
        .background
        .is_none());
    let off = OpenSetModel::fit(&with_backgrounds(), &OpenSetConfig::default());
    assert!(off.background.is_none());
    assert_eq!(
        off,
        OpenSetModel::fit(&synthetic(), &OpenSetConfig::default())
    );
}
