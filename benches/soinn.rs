//! Search and learning cost of the SOINN at 1k, 10k and 100k nodes (d = 1280).
//! Networks are assembled directly through `Soinn::from_parts`, which is how a
//! stored network is loaded, so the sizes are reached without learning them.
//! The vectors come from `common` (shaped like pooled CNN features); the
//! `scattered` case uses mutually orthogonal centres instead, to show what a
//! graph index costs when the data has no structure to navigate by.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use lore_learner::{
    ClassEntry, Counters, GlobalState, Label, Metric, Node, NodeRecord, Soinn, SoinnConfig,
    WhitenState, STATE_FORMAT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

mod common;
use common::{centres, gaussian, normalised, unit, DIM, NODE_SPREAD};
use std::cell::OnceCell;

const NODES_PER_CLASS: usize = 20;

/// A network of `n` nodes in `n / NODES_PER_CLASS` labels, plus its centres.
fn network(n: usize, metric: Metric, index_from: usize, scattered: bool) -> (Soinn, Vec<Vec<f32>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let classes = n.div_ceil(NODES_PER_CLASS);
    let centres = centres(&mut rng, classes, scattered);
    let weights: Vec<Vec<f32>> = (0..n)
        .map(|i| unit(&mut rng, &centres[i / NODES_PER_CLASS], NODE_SPREAD))
        .collect();
    let config = bench_config(metric, index_from);
    let state = (metric == Metric::Whitened).then(|| WhitenState::new(DIM, &config.whiten));
    (assemble(config, state, weights), centres)
}

fn bench_config(metric: Metric, index_from: usize) -> SoinnConfig {
    let mut config = SoinnConfig {
        metric,
        ..SoinnConfig::default()
    };
    config.index.min_nodes = index_from;
    config.index.parallel_build = true;
    config.index.ef_construction = 200;
    // A refresh would re-whiten every node inside the measured loop; a loaded
    // network past its freeze point behaves like this.
    config.whiten.freeze_after = 0;
    config
}

/// A network over the given node weights (`NODES_PER_CLASS` consecutive
/// weights per label), its rows mapped by `metric_state`.
fn assemble(
    config: SoinnConfig,
    metric_state: Option<WhitenState>,
    weights: Vec<Vec<f32>>,
) -> Soinn {
    let n = weights.len();
    let classes = n.div_ceil(NODES_PER_CLASS);
    let shrink = config.whiten.shrinkage;
    let rows = whiten_all(metric_state.as_ref(), shrink, &weights);
    let nodes: Vec<NodeRecord> = weights
        .into_iter()
        .zip(rows)
        .enumerate()
        .map(|(i, (weight, row))| {
            let class = i / NODES_PER_CLASS;
            // Chain the nodes of a label so thresholds come from edges.
            let mut edges = Vec::new();
            if i % NODES_PER_CLASS > 0 {
                edges.push(((i - 1) as u64, 0));
            }
            if (i + 1) % NODES_PER_CLASS > 0 && i + 1 < n {
                edges.push(((i + 1) as u64, 0));
            }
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
                edges,
            }
        })
        .collect();
    let global = GlobalState {
        format: STATE_FORMAT,
        dim: DIM,
        config,
        inputs: n as u64,
        next_id: n as u64,
        classes: (0..classes)
            .map(|c| ClassEntry {
                label: Label::category(format!("class-{c}")),
                inputs: NODES_PER_CLASS as u64,
                active: true,
            })
            .collect(),
        counters: Counters::default(),
    };
    match Soinn::from_parts(global, metric_state, nodes) {
        Ok(net) => net,
        Err(e) => panic!("benchmark network is inconsistent: {e}"),
    }
}

/// The node rows, on both cores (at 100k nodes they are most of the set-up).
fn whiten_all(state: Option<&WhitenState>, shrink: f64, weights: &[Vec<f32>]) -> Vec<Vec<f32>> {
    let Some(m) = state else {
        return weights.to_vec();
    };
    let map = |ws: &[Vec<f32>]| -> Vec<Vec<f32>> {
        ws.iter()
            .map(|w| {
                let mut r = vec![0.0; DIM];
                m.whiten(w, shrink, &mut r);
                r
            })
            .collect()
    };
    let (a, b) = weights.split_at(weights.len() / 2);
    std::thread::scope(|s| {
        let first = s.spawn(|| map(a));
        let second = map(b);
        let mut rows = match first.join() {
            Ok(rows) => rows,
            Err(_) => panic!("whitening thread panicked"),
        };
        rows.extend(second);
        rows
    })
}

/// How often the index finds the exact scan's winner, so that its speed is
/// read beside its accuracy.
fn report_recall(name: &str, net: &Soinn, centres: &[Vec<f32>]) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let queries = 300;
    let (mut same_node, mut same_label) = (0, 0);
    for _ in 0..queries {
        let c = rng.random_range(0..centres.len());
        let q = unit(&mut rng, &centres[c], NODE_SPREAD);
        let exact = net.nearest_exact(&q, 1).expect("exact search")[0].0;
        let indexed = net.nearest_nodes(&q, 1).expect("index search")[0].0;
        same_node += usize::from(exact == indexed);
        same_label += usize::from(net.node_label(exact) == net.node_label(indexed));
    }
    eprintln!(
        "{name}: over {queries} queries the index finds the exact winner {:.3}, a winner of its label {:.3}",
        same_node as f64 / queries as f64,
        same_label as f64 / queries as f64
    );
}

fn bench_classify(c: &mut Criterion) {
    let mut g = c.benchmark_group("classify");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    for (n, metric, index_from, scattered, name) in [
        (1_000, Metric::Cosine, usize::MAX, false, "exact-cosine-1k"),
        (
            10_000,
            Metric::Cosine,
            usize::MAX,
            false,
            "exact-cosine-10k",
        ),
        (
            10_000,
            Metric::Whitened,
            usize::MAX,
            false,
            "exact-whitened-10k",
        ),
        (
            100_000,
            Metric::Cosine,
            usize::MAX,
            false,
            "exact-cosine-100k",
        ),
        (100_000, Metric::Cosine, 50_000, false, "index-cosine-100k"),
        (
            100_000,
            Metric::Cosine,
            50_000,
            true,
            "index-cosine-100k-scattered",
        ),
    ] {
        // Built on first use so that a filtered run skips unwanted sizes.
        let mut built: Option<(Soinn, Vec<Vec<f32>>)> = None;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        g.bench_function(name, |b| {
            let (net, centres) = built.get_or_insert_with(|| {
                let (net, centres) = network(n, metric, index_from, scattered);
                if index_from <= n {
                    report_recall(name, &net, &centres);
                }
                (net, centres)
            });
            b.iter_batched(
                || {
                    let c = rng.random_range(0..centres.len());
                    unit(&mut rng, &centres[c], NODE_SPREAD)
                },
                |q| net.classify(&q, 5),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn bench_learn(c: &mut Criterion) {
    let mut g = c.benchmark_group("learn");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    for (metric, name) in [
        (Metric::Cosine, "cosine-10k"),
        (Metric::Whitened, "whitened-10k"),
    ] {
        let mut built: Option<(Soinn, Vec<Vec<f32>>)> = None;
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        g.bench_function(name, |b| {
            let (net, centres) =
                built.get_or_insert_with(|| network(10_000, metric, usize::MAX, false));
            b.iter_batched(
                || {
                    let c = rng.random_range(0..centres.len());
                    (
                        unit(&mut rng, &centres[c], NODE_SPREAD),
                        Label::category(format!("class-{c}")),
                    )
                },
                |(x, l)| net.learn(&x, &l),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

/// Instances per label in the whitened query benchmarks.
const INSTANCES: usize = 4;

/// Feature vectors drawn like a CNN's: label centre, plus a per-instance
/// offset, plus noise whose scale differs per dimension, so the within-class
/// covariance is anisotropic and the whitening is far from a scaling.
struct Features {
    centres: Vec<Vec<f32>>,
    instances: Vec<Vec<f32>>,
    scale: Vec<f32>,
}

impl Features {
    fn new(rng: &mut ChaCha8Rng, classes: usize) -> Self {
        let centres = centres(rng, classes, false);
        let instances = (0..classes * INSTANCES)
            .map(|_| (0..DIM).map(|_| 0.006 * gaussian(rng)).collect())
            .collect();
        let scale = (0..DIM)
            .map(|_| NODE_SPREAD * (0.8 * gaussian(rng)).exp() * 0.6)
            .collect();
        Self {
            centres,
            instances,
            scale,
        }
    }

    fn sample(&self, rng: &mut ChaCha8Rng, class: usize) -> Vec<f32> {
        let inst = &self.instances[class * INSTANCES + rng.random_range(0..INSTANCES)];
        let v = self.centres[class]
            .iter()
            .zip(inst)
            .zip(&self.scale)
            .map(|((c, o), s)| c + o + s * gaussian(rng))
            .collect();
        normalised(v)
    }

    /// Whitening statistics of a few thousand inputs, refreshed.
    fn whitening(&self, rng: &mut ChaCha8Rng, config: &SoinnConfig) -> WhitenState {
        let mut st = WhitenState::new(DIM, &config.whiten);
        let classes = self.centres.len().min(300);
        for i in 0..classes * 12 {
            let c = i % classes;
            st.observe(&self.sample(rng, c), &format!("class-{c}"));
        }
        assert!(
            st.refresh(&config.whiten),
            "covariance not positive definite"
        );
        st
    }
}

/// A whitened network of `n` nodes over [`Features`], the factor refreshed
/// from them, with the index from `index_from` nodes.
fn whitened_network(n: usize, index_from: usize) -> (Soinn, Features) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64 + 1);
    let classes = n.div_ceil(NODES_PER_CLASS);
    let features = Features::new(&mut rng, classes);
    let config = bench_config(Metric::Whitened, index_from);
    let state = features.whitening(&mut rng, &config);
    let weights = (0..n)
        .map(|i| features.sample(&mut rng, i / NODES_PER_CLASS))
        .collect();
    (assemble(config, Some(state), weights), features)
}

/// Recall of the index against the exact scan, of the nearest node and of
/// the second nearest (which sets SOINN's thresholds).
fn report_recall_top2(name: &str, net: &Soinn, features: &Features) {
    let mut rng = ChaCha8Rng::seed_from_u64(98);
    let queries = 300;
    let (mut first, mut second) = (0, 0);
    for _ in 0..queries {
        let c = rng.random_range(0..features.centres.len());
        let q = features.sample(&mut rng, c);
        let exact = net.nearest_exact(&q, 2).expect("exact search");
        let indexed = net.nearest_nodes(&q, 2).expect("index search");
        let ids: Vec<u64> = indexed.iter().map(|h| h.0).collect();
        first += usize::from(ids.first() == Some(&exact[0].0));
        second += usize::from(ids.contains(&exact[1].0));
    }
    eprintln!(
        "{name}: recall over {queries} queries: nearest {:.3}, second nearest {:.3}",
        first as f64 / queries as f64,
        second as f64 / queries as f64
    );
}

/// The classify path's search with the whitened metric, the query's whitening
/// included: the whitening alone, the k-NN answer, and the nearest node of
/// every label (what the service's open-set answer is made of).
fn bench_query(c: &mut Criterion) {
    let mut g = c.benchmark_group("query");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    let build = |n: usize| {
        let (net, features) = whitened_network(n, 20_000);
        if n >= 20_000 {
            report_recall_top2(&format!("query/whitened/{}k", n / 1000), &net, &features);
        }
        (net, features)
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for n in [1_000, 100_000] {
        // Built on first use so that a filtered run skips unwanted sizes.
        let built: OnceCell<(Soinn, Features)> = OnceCell::new();
        let net_of = || built.get_or_init(|| build(n));
        if n == 1_000 {
            g.bench_function("whiten/1280", |b| {
                let (net, features) = net_of();
                b.iter_batched(
                    || features.sample(&mut rng, 0),
                    |q| net.metric_row(&q),
                    BatchSize::SmallInput,
                )
            });
        }
        let tag = format!("{}k", n / 1000);
        g.bench_function(format!("whitened/{tag}"), |b| {
            let (net, features) = net_of();
            b.iter_batched(
                || {
                    let c = rng.random_range(0..features.centres.len());
                    features.sample(&mut rng, c)
                },
                |q| net.classify(&q, 5),
                BatchSize::SmallInput,
            )
        });
        g.bench_function(format!("whitened-labels/{tag}"), |b| {
            let (net, features) = net_of();
            b.iter_batched(
                || {
                    let c = rng.random_range(0..features.centres.len());
                    features.sample(&mut rng, c)
                },
                |q| net.label_hits(&q),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

/// The whitened metric's refresh at the feature dimension: the shared covariance factorised and the
/// factor inverted, what the learner runs each time its input count grows by a quarter; and the
/// streaming covariance update every learned input pays.
fn bench_metric(c: &mut Criterion) {
    let mut g = c.benchmark_group("metric");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let features = Features::new(&mut rng, 100);
    let config = bench_config(Metric::Whitened, 20_000);
    let state = features.whitening(&mut rng, &config);
    g.bench_function("refresh/1280", |b| {
        b.iter_batched(
            || state.clone(),
            |mut st| assert!(st.refresh(&config.whiten)),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("observe/1280", |b| {
        let mut st = state.clone();
        b.iter_batched(
            || {
                let c = rng.random_range(0..100);
                features.sample(&mut rng, c)
            },
            |x| st.observe(&x, "class-0"),
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(
    benches,
    bench_classify,
    bench_learn,
    bench_query,
    bench_metric
);
criterion_main!(benches);
