//! Consoles watching while the benchmark runs: each holds `GET /v1/events` open and reads every event, as the
//! browser console does, so a run with `--consoles N` beside one without shows what watching costs classify.

use std::io::{BufRead, BufReader};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{bail, Context};

pub struct Watchers {
    stop: Arc<AtomicBool>,
    events: Arc<AtomicU64>,
    threads: Vec<JoinHandle<anyhow::Result<()>>>,
}

impl Watchers {
    /// Opens `n` event streams and waits until each has its first event, so the timed phases start with every
    /// console already watching.
    pub fn start(client: &lore_client::Client, n: usize) -> anyhow::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let events = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::with_capacity(n);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        for _ in 0..n {
            let client = client.separate()?;
            let (stop, events, ready) = (stop.clone(), events.clone(), ready_tx.clone());
            threads.push(std::thread::spawn(move || {
                watch(&client, &stop, &events, ready)
            }));
        }
        drop(ready_tx);
        for _ in 0..n {
            ready_rx
                .recv_timeout(std::time::Duration::from_secs(60))
                .context("an event stream gave no first event within 60 s (does the key have the tutor role?)")?;
        }
        Ok(Self {
            stop,
            events,
            threads,
        })
    }

    /// Tells the consoles the run is over, before the server stops and ends their streams (they would
    /// otherwise try to reconnect).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Events the consoles read; call once the server has stopped, which ends their streams.
    pub fn finish(self) -> anyhow::Result<u64> {
        self.stop();
        for thread in self.threads {
            thread
                .join()
                .map_err(|_| anyhow::anyhow!("a console thread panicked"))??;
        }
        Ok(self.events.load(Ordering::Relaxed))
    }
}

/// One console: reads events until told to stop, reconnecting when a stream ends before that (the client's
/// request timeout ends long ones).
fn watch(
    client: &lore_client::Client,
    stop: &AtomicBool,
    events: &AtomicU64,
    ready: std::sync::mpsc::Sender<()>,
) -> anyhow::Result<()> {
    let mut ready = Some(ready);
    while !stop.load(Ordering::Relaxed) {
        let response = match client.inner().get(client.url("/v1/events")).send() {
            Ok(response) => response,
            // The server has gone: the run is over.
            Err(_) if stop.load(Ordering::Relaxed) => break,
            Err(e) => return Err(e).context("opening the event stream"),
        };
        if !response.status().is_success() {
            bail!("the event stream answered {}", response.status());
        }
        for line in BufReader::new(response).lines() {
            let Ok(line) = line else {
                break;
            };
            if line.starts_with("event:") {
                events.fetch_add(1, Ordering::Relaxed);
                if let Some(ready) = ready.take() {
                    let _ = ready.send(());
                }
            }
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
        }
    }
    Ok(())
}
