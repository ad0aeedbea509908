//! The core every front-end shares. `Engine` knows nothing about HTTP or gRPC: the front-ends translate wire
//! types into these calls and [`crate::error::Error`] back into wire errors.

pub mod stats;

use std::sync::Arc;
use std::time::Instant;

use crate::config::Config;
use crate::error::Result;
use crate::store::Store;

pub use stats::{ClassInfo, InstanceInfo, StatsReport};

/// Cheap to clone; all state lives behind one `Arc`.
#[derive(Clone)]
pub struct Engine {
    inner: Arc<Inner>,
}

struct Inner {
    config: Config,
    store: Store,
    started: Instant,
}

impl Engine {
    /// Opens the store (running migrations) and brings up every part the service needs.
    pub fn open(config: Config) -> Result<Self> {
        let store = Store::open(&config.data_dir)?;
        tracing::info!(
            data_dir = %config.data_dir.display(),
            schema_version = store.schema_version(),
            "store open"
        );
        Ok(Self {
            inner: Arc::new(Inner {
                config,
                store,
                started: Instant::now(),
            }),
        })
    }

    pub fn config(&self) -> &Config {
        &self.inner.config
    }

    pub fn store(&self) -> &Store {
        &self.inner.store
    }

    pub fn uptime_seconds(&self) -> f64 {
        self.inner.started.elapsed().as_secs_f64()
    }

    /// Whether every part needed to answer requests is up; the reason when not.
    pub fn readiness(&self) -> std::result::Result<(), String> {
        Ok(())
    }

    pub fn stats(&self) -> Result<StatsReport> {
        stats::collect(self)
    }

    pub fn classes(&self) -> Result<Vec<ClassInfo>> {
        stats::classes(self)
    }

    /// Flushes everything to disk; called once the front-ends have stopped.
    pub fn shutdown(&self) -> Result<()> {
        self.inner.store.flush()?;
        tracing::info!("store flushed");
        Ok(())
    }
}
