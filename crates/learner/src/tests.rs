use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;

const DIM: usize = 24;

fn unit(v: &mut [f32]) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= n);
}

fn gauss(rng: &mut ChaCha8Rng) -> f32 {
    // Sum of uniforms: close enough to normal for synthetic clusters.
    (0..6).map(|_| rng.random::<f32>()).sum::<f32>() - 3.0
}

/// Categories of instances of noisy views, L2-normalised like CNN features.
fn dataset(seed: u64, cats: usize, insts: usize, views: usize) -> Vec<(Vec<f32>, Label)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for c in 0..cats {
        let centre: Vec<f32> = (0..DIM).map(|_| gauss(&mut rng)).collect();
        for i in 0..insts {
            let inst: Vec<f32> = centre.iter().map(|m| m + 0.4 * gauss(&mut rng)).collect();
            for _ in 0..views {
                let mut v: Vec<f32> = inst.iter().map(|m| m + 0.25 * gauss(&mut rng)).collect();
                unit(&mut v);
                out.push((v, Label::instance(format!("c{c}"), format!("c{c}i{i}"))));
            }
        }
    }
    out
}

/// Small periods, and the permissive LB-SOINN insertion rule so that the
/// graph machinery (edges, splits, noise removal) is exercised.
fn small_config(metric: Metric) -> SoinnConfig {
    SoinnConfig {
        metric,
        insertion: InsertionRule::NoveltyOrMismatch,
        bootstrap_nodes: 2,
        lambda: 10,
        protect_young: 10,
        whiten: WhitenConfig {
            shrinkage: 1e-2,
            refresh_base: 16,
            ..WhitenConfig::default()
        },
        ..SoinnConfig::default()
    }
}

fn train(metric: Metric, data: &[(Vec<f32>, Label)]) -> Soinn {
    let mut s = Soinn::new(DIM, small_config(metric)).unwrap();
    for (x, l) in data {
        s.learn(x, l).unwrap();
    }
    s
}

#[test]
fn learns_separable_categories_with_few_nodes() {
    // Both metrics and both the default and the permissive insertion rule.
    let all = dataset(1, 4, 3, 70);
    let (data, test): (Vec<_>, Vec<_>) = all.into_iter().enumerate().partition(|(i, _)| i % 7 < 3);
    let data: Vec<_> = data.into_iter().map(|p| p.1).collect();
    let test: Vec<_> = test.into_iter().map(|p| p.1).collect();
    for (metric, rule) in [
        (Metric::Cosine, InsertionRule::NoveltyAndMismatch),
        (Metric::Whitened, InsertionRule::NoveltyAndMismatch),
        (Metric::Whitened, InsertionRule::NoveltyOrMismatch),
        (Metric::Whitened, InsertionRule::MismatchOnly),
    ] {
        let mut s = Soinn::new(
            DIM,
            SoinnConfig {
                insertion: rule,
                ..small_config(metric)
            },
        )
        .unwrap();
        for (x, l) in &data {
            s.learn(x, l).unwrap();
        }
        let correct = test
            .iter()
            .filter(|(x, l)| s.classify(x, 3).unwrap().category == l.category)
            .count();
        let acc = correct as f64 / test.len() as f64;
        assert!(acc > 0.9, "{metric:?}/{rule:?} accuracy {acc}");
        let nodes = s.node_count();
        assert!(nodes < data.len() / 2, "{metric:?}/{rule:?} nodes {nodes}");
        if rule == InsertionRule::NoveltyOrMismatch {
            assert!(s.stats().edges > 0);
        }
    }
}

#[test]
fn same_inputs_give_the_same_network() {
    let data = dataset(2, 3, 2, 25);
    for metric in [Metric::Cosine, Metric::Whitened] {
        assert_eq!(
            train(metric, &data).snapshot(),
            train(metric, &data).snapshot()
        );
    }
}

#[test]
fn bad_inputs_leave_the_network_unchanged() {
    let data = dataset(3, 2, 2, 10);
    let mut s = train(Metric::Whitened, &data);
    let before = s.snapshot();
    let l = Label::category("c0");
    let mut nan = data[0].0.clone();
    nan[3] = f32::NAN;
    let e = s.learn(&nan, &l).unwrap_err();
    assert_eq!(e, SoinnError::NonFinite { index: 3 });
    assert_eq!(e.code(), "invalid_vector");
    let e = s.learn(&[1.0; 3], &l).unwrap_err();
    assert_eq!(
        e,
        SoinnError::DimensionMismatch {
            expected: DIM,
            got: 3
        }
    );
    let e = s.learn(&data[0].0, &Label::category(" ")).unwrap_err();
    assert_eq!(e.code(), "invalid_label");
    let e = s.learn(&data[0].0, &Label::instance("c0", "")).unwrap_err();
    assert_eq!(e, SoinnError::EmptyLabel);
    let batch: Vec<(&[f32], &Label)> = vec![(&data[0].0, &l), (&nan, &l)];
    assert!(s.learn_batch(&batch).is_err());
    assert_eq!(s.forget("nope", None).unwrap_err().code(), "not_found");
    assert!(s.classify(&nan, 1).is_err());
    assert_eq!(s.snapshot(), before);

    let mut c = Soinn::new(DIM, small_config(Metric::Cosine)).unwrap();
    assert_eq!(
        c.learn(&[0.0; DIM], &l).unwrap_err(),
        SoinnError::ZeroVector
    );
    assert_eq!(
        c.classify(&data[0].0, 1).unwrap_err().code(),
        "empty_network"
    );
}

#[test]
fn invalid_config_is_rejected() {
    let cfg = SoinnConfig {
        protect_min_nodes: 0,
        ..SoinnConfig::default()
    };
    assert_eq!(Soinn::new(8, cfg).unwrap_err().code(), "invalid_config");
    assert!(Soinn::new(0, SoinnConfig::default()).is_err());
}

#[test]
fn save_load_then_continue_equals_uninterrupted() {
    let data = dataset(4, 3, 3, 20);
    let (a, b) = data.split_at(97);
    for metric in [Metric::Cosine, Metric::Whitened] {
        let mut straight = train(metric, a);
        let saved = bincode::serialize(&straight).unwrap();
        let mut loaded: Soinn = bincode::deserialize(&saved).unwrap();
        for (x, l) in b {
            straight.learn(x, l).unwrap();
            loaded.learn(x, l).unwrap();
        }
        assert_eq!(straight.snapshot(), loaded.snapshot());
    }
}

#[test]
fn deltas_rebuild_an_identical_network() {
    let data = dataset(5, 3, 3, 20);
    let mut s = Soinn::new(DIM, small_config(Metric::Whitened)).unwrap();
    let mut store: HashMap<NodeId, Vec<u8>> = HashMap::new();
    let (mut global, mut metric) = (Vec::new(), Vec::new());
    let mut apply = |s: &mut Soinn| {
        let ch = s.take_changes();
        for id in &ch.upserted_nodes {
            store.insert(
                *id,
                bincode::serialize(&s.node_record(*id).unwrap()).unwrap(),
            );
        }
        for id in &ch.removed_nodes {
            store.remove(id);
        }
        if ch.global_changed {
            global = bincode::serialize(&s.global_state()).unwrap();
        }
        if ch.metric_changed {
            metric = bincode::serialize(&s.metric_state()).unwrap();
        }
        let nodes: Vec<NodeRecord> = store
            .values()
            .map(|b| bincode::deserialize(b).unwrap())
            .collect();
        Soinn::from_parts(
            bincode::deserialize(&global).unwrap(),
            bincode::deserialize(&metric).unwrap(),
            nodes,
        )
        .unwrap()
    };
    let (a, b) = data.split_at(90);
    for (x, l) in a {
        s.learn(x, l).unwrap();
        let rebuilt = apply(&mut s);
        assert_eq!(rebuilt.snapshot(), s.snapshot());
    }
    s.forget("c1", Some("c1i0")).unwrap();
    let mut rebuilt = apply(&mut s);
    assert_eq!(rebuilt.snapshot(), s.snapshot());
    for (x, l) in b {
        s.learn(x, l).unwrap();
        rebuilt.learn(x, l).unwrap();
    }
    assert_eq!(rebuilt.snapshot(), s.snapshot());
    assert!(s.stats().counters.noise_removed + s.stats().counters.splits > 0);
}

#[test]
fn a_class_shown_once_survives_every_period() {
    let data = dataset(6, 3, 2, 40);
    let mut s = Soinn::new(DIM, small_config(Metric::Cosine)).unwrap();
    let once = Label::category("seen-once");
    s.learn(&data[5].0.iter().map(|v| -v).collect::<Vec<_>>(), &once)
        .unwrap();
    for (x, l) in &data {
        s.learn(x, l).unwrap();
    }
    let st = s.stats();
    let c = st.classes.iter().find(|c| c.label == once).unwrap();
    assert_eq!(c.nodes, 1);
    assert!(st.counters.noise_removed > 0 || st.counters.updated > 0);
}

#[test]
fn noise_removal_respects_protections() {
    let data = dataset(7, 2, 2, 60);
    let mut cfg = small_config(Metric::Cosine);
    cfg.protect_young = 0;
    cfg.protect_border = false;
    let mut s = Soinn::new(DIM, cfg).unwrap();
    for (x, l) in &data {
        s.learn(x, l).unwrap();
    }
    for c in s.stats().classes {
        assert!(c.nodes >= 1, "{:?} lost all nodes", c.label);
    }
}

#[test]
fn classification_reports_both_levels_and_unknown() {
    let data = dataset(8, 3, 2, 30);
    let mut cfg = small_config(Metric::Whitened);
    cfg.unknown_slack = 1.0;
    let mut s = Soinn::new(DIM, cfg).unwrap();
    for (x, l) in &data {
        s.learn(x, l).unwrap();
    }
    let p = s.classify(&data[0].0, 5).unwrap();
    assert_eq!(p.category, "c0");
    assert_eq!(p.label.category, "c0");
    assert!(p.label.instance.is_some());
    assert!((0.0..=1.0).contains(&p.confidence));
    let total: f32 = p.categories.iter().map(|c| c.score).sum();
    assert!((total - 1.0).abs() < 1e-4);
    let unknown = data
        .iter()
        .filter(|(x, _)| s.classify(x, 1).unwrap().unknown)
        .count();
    assert!(
        unknown * 3 < data.len(),
        "{unknown} of {} training views unknown",
        data.len()
    );
    let far: Vec<f32> = (0..DIM)
        .map(|i| if i % 2 == 0 { 3.0 } else { -3.0 })
        .collect();
    assert!(s.classify(&far, 3).unwrap().unknown);
    let probs = s.class_probabilities(&data[0].0, 1.0).unwrap();
    assert_eq!(probs.categories[0].0, "c0");
    let sum: f32 = probs.labels.iter().map(|l| l.1).sum();
    assert!((sum - 1.0).abs() < 1e-4);
    assert!(s.class_probabilities(&data[0].0, 0.0).is_err());
    for (x, _) in data.iter().take(10) {
        let (p, probs) = s.classify_with_probabilities(x, 5, 1.0).unwrap();
        assert_eq!(p, s.classify(x, 5).unwrap());
        assert_eq!(probs, s.class_probabilities(x, 1.0).unwrap());
    }
    assert_eq!(
        s.class_distances(&data[0].0).unwrap().len(),
        s.classes().len()
    );
}

#[test]
fn forget_removes_labels() {
    let data = dataset(9, 3, 2, 20);
    let mut s = train(Metric::Cosine, &data);
    let n = s
        .stats()
        .classes
        .iter()
        .filter(|c| c.label.category == "c1")
        .map(|c| c.nodes)
        .sum::<usize>();
    assert_eq!(s.forget("c1", None).unwrap(), n);
    assert!(s.classes().iter().all(|l| l.category != "c1"));
    assert!(matches!(
        s.forget("c1", None),
        Err(SoinnError::UnknownClass { .. })
    ));
    let before = s.node_count();
    let removed = s.forget("c2", Some("c2i1")).unwrap();
    assert_eq!(s.node_count(), before - removed);
    assert!(s.classes().contains(&Label::instance("c2", "c2i0")));
    for (x, _) in &data {
        assert_ne!(s.classify(x, 1).unwrap().category, "c1");
    }
}

#[test]
fn load_balancing_splits_overloaded_nodes() {
    let mut cfg = small_config(Metric::Cosine);
    cfg.load_shrink = Some(0.5);
    cfg.max_splits = 2;
    cfg.noise_removal = false;
    let mut s = Soinn::new(DIM, cfg).unwrap();
    let data = dataset(10, 1, 1, 200);
    for (x, l) in &data {
        s.learn(x, l).unwrap();
    }
    let st = s.stats();
    assert!(st.counters.splits > 0, "{st:?}");
}

#[test]
fn subclass_separation_keeps_network_consistent() {
    let mut cfg = small_config(Metric::Whitened);
    cfg.subclass_separation = true;
    let mut s = Soinn::new(DIM, cfg).unwrap();
    for (x, l) in &dataset(11, 2, 3, 30) {
        s.learn(x, l).unwrap();
    }
    let snap = s.snapshot();
    assert_eq!(Soinn::from_snapshot(snap.clone()).unwrap().snapshot(), snap);
    assert!(snap.nodes.iter().any(|n| n.node.subclass >= 0));
}

#[test]
fn index_answers_match_exact_scan() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let dim = 48;
    for metric in [Metric::Cosine, Metric::Whitened] {
        let mut cfg = small_config(metric);
        cfg.index.min_nodes = 1500;
        // The permissive rule grows the network quickly to a realistic size.
        cfg.insertion = InsertionRule::NoveltyOrMismatch;
        cfg.lambda = 50;
        cfg.noise_removal = false;
        let mut s = Soinn::new(dim, cfg).unwrap();
        // Many small labels in a realistic spread: clustered unit vectors.
        let centres: Vec<Vec<f32>> = (0..300)
            .map(|_| {
                let mut c: Vec<f32> = (0..dim).map(|_| gauss(&mut rng)).collect();
                unit(&mut c);
                c
            })
            .collect();
        let sample = |rng: &mut ChaCha8Rng, c: &[f32]| {
            let mut v: Vec<f32> = c
                .iter()
                .map(|m| m + 0.8 * gauss(rng) / (dim as f32).sqrt())
                .collect();
            unit(&mut v);
            v
        };
        let mut k = 0;
        while s.node_count() < 2500 && k < 60_000 {
            let c = k % centres.len();
            let v = sample(&mut rng, &centres[c]);
            s.learn(&v, &Label::category(format!("l{c}"))).unwrap();
            k += 1;
        }
        assert!(
            s.stats().index_active,
            "{metric:?}: index not active at {} nodes",
            s.node_count()
        );
        let mut hit = 0;
        let queries = 400;
        for i in 0..queries {
            let v = sample(&mut rng, &centres[i % centres.len()]);
            let exact = s.nearest_exact(&v, 1).unwrap();
            let approx = s.nearest_nodes(&v, 1).unwrap();
            if exact[0].0 == approx[0].0 {
                hit += 1;
            }
        }
        let recall = hit as f64 / queries as f64;
        assert!(recall >= 0.99, "{metric:?}: winner recall {recall}");
    }
}

/// A fork shares the whitening statistics instead of copying them, yet learning into it, across scheduled
/// refreshes and a forgotten label, gives exactly what learning into a clone gives; the original is untouched.
#[test]
fn a_fork_learns_exactly_like_a_clone_without_copying_the_covariance() {
    let data = dataset(7, 3, 2, 30);
    let live = train(Metric::Whitened, &data[..40]);
    let before = live.snapshot();
    let mut fork = live.fork();
    let mut clone = live.clone();
    assert!(std::sync::Arc::ptr_eq(
        fork.whiten.as_ref().unwrap(),
        live.whiten.as_ref().unwrap()
    ));
    // A few inputs stay deferred: the statistics are still shared.
    for (x, l) in &data[40..43] {
        fork.learn(x, l).unwrap();
        clone.learn(x, l).unwrap();
    }
    assert!(std::sync::Arc::ptr_eq(
        fork.whiten.as_ref().unwrap(),
        live.whiten.as_ref().unwrap()
    ));
    assert_eq!(fork.snapshot(), clone.snapshot());
    // Past the next scheduled refresh (and the deferral bound) and through a forgotten label.
    for (x, l) in &data[43..] {
        fork.learn(x, l).unwrap();
        clone.learn(x, l).unwrap();
    }
    assert_eq!(fork.snapshot(), clone.snapshot());
    let label = data[0].1.clone();
    fork.forget(&label.category, None).unwrap();
    clone.forget(&label.category, None).unwrap();
    assert_eq!(fork.snapshot(), clone.snapshot());
    assert_eq!(live.snapshot(), before);
}

/// A held metric is the one a refresh on every input learned so far gives; forks of the held copy share it
/// and keep it while they learn past the schedule's next refresh (where a plain fork refreshes); the original
/// is left as it was.
#[test]
fn a_held_metric_is_refreshed_once_and_then_kept_by_its_forks() {
    let data = dataset(9, 3, 2, 40);
    let live = train(Metric::Whitened, &data[..50]);
    let before = live.snapshot();
    let mut refreshed = live.clone();
    refreshed.refresh_metric();
    let mut base = live.fork();
    base.hold_metric();
    let mut held = base.fork();
    assert!(std::sync::Arc::ptr_eq(
        held.whiten.as_ref().unwrap(),
        base.whiten.as_ref().unwrap()
    ));
    let query = &data[3].0;
    assert_eq!(
        held.metric_row(query).unwrap(),
        refreshed.metric_row(query).unwrap(),
        "the held metric is the one a refresh on everything learned gives"
    );
    let mut plain = live.fork();
    let (refreshes_held, refreshes_plain) = (
        held.stats().metric_refreshes,
        plain.stats().metric_refreshes,
    );
    for (x, l) in &data[50..] {
        held.learn(x, l).unwrap();
        plain.learn(x, l).unwrap();
    }
    assert!(plain.stats().metric_refreshes > refreshes_plain);
    assert_eq!(held.stats().metric_refreshes, refreshes_held);
    assert_eq!(
        held.metric_row(query).unwrap(),
        refreshed.metric_row(query).unwrap()
    );
    assert_eq!(live.snapshot(), before);
}

/// A refresh prepared from a shared network and installed afterwards leaves exactly the network an in-place
/// refresh leaves, scheduled (inside a learning step) or on demand, in the live network and in a fork.
#[test]
fn prepared_refreshes_equal_in_place_ones() {
    let data = dataset(41, 3, 2, 30);
    let mut in_place = Soinn::new(DIM, small_config(Metric::Whitened)).unwrap();
    let mut prepared = in_place.clone();
    let mut scheduled = 0;
    for (i, (x, l)) in data.iter().enumerate() {
        let before = prepared.stats().metric_refreshes;
        in_place.learn(x, l).unwrap();
        let refresh = prepared.prepare_learning_refresh(x, l);
        prepared.learn_prepared(x, l, refresh).unwrap();
        scheduled += usize::from(prepared.stats().metric_refreshes > before);
        if i % 25 == 24 {
            in_place.refresh_metric();
            let refresh = prepared.prepare_metric_refresh().unwrap();
            prepared.install_metric_refresh(refresh);
        }
        assert_eq!(prepared.snapshot(), in_place.snapshot(), "after input {i}");
    }
    assert!(scheduled >= 2, "the schedule refreshed {scheduled} times");
    let query = &data[7].0;
    assert_eq!(
        prepared.metric_row(query).unwrap(),
        in_place.metric_row(query).unwrap()
    );

    // A fork defers its covariance updates; the prepared refresh folds them in as the in-place one does.
    let (mut fork_in_place, mut fork_prepared) = (in_place.fork(), prepared.fork());
    for (x, l) in dataset(42, 2, 2, 20) {
        fork_in_place.learn(&x, &l).unwrap();
        let refresh = fork_prepared.prepare_learning_refresh(&x, &l);
        fork_prepared.learn_prepared(&x, &l, refresh).unwrap();
    }
    fork_in_place.refresh_metric();
    let refresh = fork_prepared.prepare_metric_refresh().unwrap();
    fork_prepared.install_metric_refresh(refresh);
    assert_eq!(fork_prepared.snapshot(), fork_in_place.snapshot());
}

#[test]
fn a_refresh_prepared_for_another_input_is_refused() {
    let data = dataset(43, 2, 1, 20);
    let mut s = Soinn::new(DIM, small_config(Metric::Whitened)).unwrap();
    let mut refresh = None;
    for (x, l) in &data {
        refresh = s.prepare_learning_refresh(x, l);
        if refresh.is_some() {
            break;
        }
        s.learn(x, l).unwrap();
    }
    let refresh = refresh.expect("the schedule asks for a refresh within 20 inputs");
    let before = s.snapshot();
    assert!(s
        .learn_prepared(&data[0].0, &data[0].1, Some(refresh))
        .is_err());
    assert_eq!(s.snapshot(), before);
}

/// A whitened network of `n` nodes in labels of 20, its factor refreshed from
/// clustered unit vectors whose noise scale differs per dimension (as pooled
/// CNN features do), assembled as a stored network is loaded; with the
/// sampler of further inputs.
fn whitened_network(
    n: usize,
    dim: usize,
    index: crate::IndexConfig,
) -> (Soinn, impl Fn(&mut ChaCha8Rng) -> Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let per_class = 20;
    let classes = n.div_ceil(per_class);
    let scale: Vec<f32> = (0..dim)
        .map(|_| 0.3 * (0.8 * gauss(&mut rng)).exp() / (dim as f32).sqrt())
        .collect();
    let mean: Vec<f32> = (0..dim).map(|_| gauss(&mut rng).abs()).collect();
    let centres: Vec<Vec<f32>> = (0..classes)
        .map(|_| {
            let mut c: Vec<f32> = mean.iter().map(|m| m + 0.6 * gauss(&mut rng)).collect();
            unit(&mut c);
            c
        })
        .collect();
    let draw = move |rng: &mut ChaCha8Rng, c: usize| {
        let mut v: Vec<f32> = centres[c]
            .iter()
            .zip(&scale)
            .map(|(m, s)| m + s * gauss(rng))
            .collect();
        unit(&mut v);
        v
    };
    let config = SoinnConfig {
        metric: Metric::Whitened,
        index,
        ..SoinnConfig::default()
    };
    let mut st = WhitenState::new(dim, &config.whiten);
    for i in 0..classes.min(200) * 8 {
        let c = i % classes.min(200);
        st.observe(&draw(&mut rng, c), &format!("l{c}"));
    }
    assert!(st.refresh(&config.whiten));
    let nodes: Vec<NodeRecord> = (0..n)
        .map(|i| {
            let class = i / per_class;
            let weight = draw(&mut rng, class);
            let mut row = vec![0.0; dim];
            st.whiten(&weight, config.whiten.shrinkage, &mut row);
            NodeRecord {
                node: Node {
                    id: i as u64,
                    class: class as u32,
                    weight,
                    wins: 10.0,
                    density_sum: 1.0,
                    periods: 1,
                    got_points: false,
                    subclass: -1,
                    born_at: 0,
                    last_win: 0,
                },
                row,
                edges: Vec::new(),
            }
        })
        .collect();
    let global = GlobalState {
        format: STATE_FORMAT,
        dim,
        config,
        inputs: n as u64,
        next_id: n as u64,
        classes: (0..classes)
            .map(|c| ClassEntry {
                label: Label::category(format!("l{c}")),
                inputs: per_class as u64,
                active: true,
            })
            .collect(),
        counters: Counters::default(),
    };
    let net = Soinn::from_parts(global, Some(st), nodes).unwrap();
    let sample = move |rng: &mut ChaCha8Rng| {
        let c = rng.random_range(0..classes);
        draw(rng, c)
    };
    (net, sample)
}

/// Share of queries whose exact nearest and exact second nearest node the
/// index-backed search also returns as its two nearest.
fn top2_recall(net: &Soinn, sample: impl Fn(&mut ChaCha8Rng) -> Vec<f32>) -> (f64, f64) {
    assert!(net.stats().index_active);
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let queries = 300;
    let (mut first, mut second) = (0, 0);
    for _ in 0..queries {
        let q = sample(&mut rng);
        let exact = net.nearest_exact(&q, 2).unwrap();
        let found: Vec<NodeId> = net
            .nearest_nodes(&q, 2)
            .unwrap()
            .iter()
            .map(|h| h.0)
            .collect();
        first += usize::from(found.first() == Some(&exact[0].0));
        second += usize::from(found.contains(&exact[1].0));
    }
    (
        first as f64 / queries as f64,
        second as f64 / queries as f64,
    )
}

/// The index's default search settings find the exact nearest and second
/// nearest node (SOINN's thresholds use both) in whitened space at 1280
/// dimensions; at 3k nodes (the index switched on early) to stay fast.
#[test]
fn index_recall_of_two_nearest_whitened() {
    let index = crate::IndexConfig {
        min_nodes: 2_000,
        parallel_build: true,
        ..Default::default()
    };
    let (net, sample) = whitened_network(3_000, 1280, index);
    let (first, second) = top2_recall(&net, sample);
    assert!(first >= 0.99 && second >= 0.99, "recall {first} / {second}");
}

/// As above at the size the index starts at by default, 20k nodes:
/// `cargo test --release --lib index_recall -- --ignored`.
#[test]
#[ignore = "about a minute in release on two cores; the 3k-node test above runs in the suite"]
fn index_recall_of_two_nearest_whitened_20k() {
    let index = crate::IndexConfig {
        parallel_build: true,
        ..Default::default()
    };
    let (net, sample) = whitened_network(20_000, 1280, index);
    let (first, second) = top2_recall(&net, sample);
    eprintln!("recall at 20k nodes: nearest {first}, second nearest {second}");
    assert!(first >= 0.99 && second >= 0.99, "recall {first} / {second}");
}
