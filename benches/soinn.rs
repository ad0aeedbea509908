//! Search and learning cost of the SOINN at 1k, 10k and 100k nodes (d = 1280).
//! Networks are assembled directly through `Soinn::from_parts`, which is how a
//! stored network is loaded, so the sizes are reached without learning them.
//! The vectors come from `common` (shaped like pooled CNN features); the
//! `scattered` case uses mutually orthogonal centres instead, to show what a
//! graph index costs when the data has no structure to navigate by.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use lore::soinn::{
    ClassEntry, Counters, GlobalState, Label, Metric, Node, NodeRecord, Soinn, SoinnConfig,
    WhitenState, STATE_FORMAT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

mod common;
use common::{centres, unit, DIM, NODE_SPREAD};

const NODES_PER_CLASS: usize = 20;

/// A network of `n` nodes in `n / NODES_PER_CLASS` labels, plus its centres.
fn network(n: usize, metric: Metric, index_from: usize, scattered: bool) -> (Soinn, Vec<Vec<f32>>) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let classes = n.div_ceil(NODES_PER_CLASS);
    let centres = centres(&mut rng, classes, scattered);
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
    let shrink = config.whiten.shrinkage;
    let metric_state = (metric == Metric::Whitened).then(|| WhitenState::new(DIM, &config.whiten));
    let nodes: Vec<NodeRecord> = (0..n)
        .map(|i| {
            let class = i / NODES_PER_CLASS;
            let weight = unit(&mut rng, &centres[class], NODE_SPREAD);
            let row = match &metric_state {
                Some(m) => {
                    let mut r = vec![0.0; DIM];
                    m.whiten(&weight, shrink, &mut r);
                    r
                }
                None => weight.clone(),
            };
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
    let net = match Soinn::from_parts(global, metric_state, nodes) {
        Ok(net) => net,
        Err(e) => panic!("benchmark network is inconsistent: {e}"),
    };
    (net, centres)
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

criterion_group!(benches, bench_classify, bench_learn);
criterion_main!(benches);
