//! Classification latency while the learner runs flat out.
//!
//! A network is grown through the real single writer (every step journaled in
//! a sled store on disk and flushed before it is applied). One thread then
//! classifies back to back, first alone and then while another thread keeps
//! the writer saturated with learning requests. The two latency distributions
//! show what a reader waits for the writer; the writer's throughput is reported
//! beside them.
//!
//! `cargo bench --bench learner_contention -- [--inputs N] [--seconds S] [--batch B]`

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use lore::engine::learner::{LearnItem, Learner};
use lore::store::learner::LearnerStore;
use lore::store::Store;
use lore_learner::{Label, SoinnConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::{centres, numeric_flags, unit, DIM, NODE_SPREAD};

struct Options {
    inputs: usize,
    seconds: f64,
    batch: usize,
    classes: usize,
}

fn options() -> Options {
    let f = numeric_flags();
    let get = |name: &str, default: f64| f.get(name).copied().unwrap_or(default);
    Options {
        inputs: get("inputs", 20_000.0) as usize,
        seconds: get("seconds", 10.0),
        batch: get("batch", 1.0).max(1.0) as usize,
        classes: get("classes", 400.0).max(1.0) as usize,
    }
}

fn sample(rng: &mut ChaCha8Rng, centres: &[Vec<f32>]) -> LearnItem {
    let c = rng.random_range(0..centres.len());
    LearnItem {
        vector: unit(rng, &centres[c], NODE_SPREAD),
        label: Label::category(format!("class-{c}")),
        view: None,
    }
}

/// The nearest-rank percentile of latencies sorted ascending, in milliseconds (the definition every lore report uses).
fn percentile_ms(sorted: &[Duration], p: f64) -> f64 {
    let ms: Vec<f64> = sorted.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    lore_calibration::stats::nearest_rank(&ms, p).unwrap_or(f64::NAN)
}

fn report(name: &str, mut lat: Vec<Duration>, elapsed: Duration) {
    lat.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{name:<28} n={:>6}  {:>8.0}/s  p50 {:>6.3} ms  p90 {:>6.3} ms  p99 {:>6.3} ms  max {:>7.3} ms",
        lat.len(),
        lat.len() as f64 / elapsed.as_secs_f64(),
        percentile_ms(&lat, 0.5),
        percentile_ms(&lat, 0.9),
        percentile_ms(&lat, 0.99),
        ms(*lat.last().unwrap()),
    );
}

/// Classifies random queries back to back for `seconds`.
fn classify_for(
    learner: &Learner,
    centres: &[Vec<f32>],
    seconds: f64,
) -> (Vec<Duration>, Duration) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut lat = Vec::new();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        let c = rng.random_range(0..centres.len());
        let q = unit(&mut rng, &centres[c], NODE_SPREAD);
        let t = Instant::now();
        let network = learner.read();
        let prediction = network.classify(&q, 5).expect("classify");
        drop(network);
        lat.push(t.elapsed());
        std::hint::black_box(prediction);
    }
    (lat, start.elapsed())
}

fn main() {
    let o = options();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(dir.path()).expect("store");
    let learner = Arc::new(
        Learner::open(
            LearnerStore::open(&store).expect("learner store"),
            DIM,
            SoinnConfig::default(),
            256,
            None,
        )
        .expect("learner"),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let centres = centres(&mut rng, o.classes, false);

    let grow = Instant::now();
    let mut left = o.inputs;
    while left > 0 {
        let n = left.min(256);
        let items = (0..n).map(|_| sample(&mut rng, &centres)).collect();
        runtime.block_on(learner.learn(items)).expect("learn");
        left -= n;
    }
    let nodes = learner.read().node_count();
    println!(
        "network: {} inputs in {} classes -> {nodes} nodes (d = {DIM}, whitened metric), grown in {:.1} s",
        o.inputs,
        o.classes,
        grow.elapsed().as_secs_f64()
    );

    let (lat, elapsed) = classify_for(&learner, &centres, o.seconds);
    report("classify, learner idle", lat, elapsed);

    let stop = Arc::new(AtomicBool::new(false));
    let learned = Arc::new(AtomicU64::new(0));
    let writer_lat = {
        let (learner, stop, learned) = (learner.clone(), stop.clone(), learned.clone());
        let centres = centres.clone();
        let batch = o.batch;
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime");
            let mut rng = ChaCha8Rng::seed_from_u64(6);
            let mut lat = Vec::new();
            let start = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                let items = (0..batch).map(|_| sample(&mut rng, &centres)).collect();
                let t = Instant::now();
                rt.block_on(learner.learn(items)).expect("learn");
                lat.push(t.elapsed());
                learned.fetch_add(batch as u64, Ordering::Relaxed);
            }
            (lat, start.elapsed())
        })
    };
    let (lat, elapsed) = classify_for(&learner, &centres, o.seconds);
    stop.store(true, Ordering::Relaxed);
    let (wlat, welapsed) = writer_lat.join().expect("writer thread");
    report("classify, learner flat out", lat, elapsed);
    report(
        &format!("learn request (batch {})", o.batch),
        wlat,
        welapsed,
    );
    println!(
        "learned {} inputs while classifying; network now {} nodes",
        learned.load(Ordering::Relaxed),
        learner.read().node_count()
    );
    learner.shutdown();
}
