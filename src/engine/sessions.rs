//! Open sessions (teaching, observation) by id, bounded in number, dropped after an idle time.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;

use crate::error::{Error, Result};

struct Entry<T> {
    session: Arc<Mutex<T>>,
    last_used: Instant,
}

/// Called with each session that expires, outside the registry's lock.
pub type OnExpire<T> = Box<dyn Fn(&str, &Arc<Mutex<T>>) + Send + Sync>;

pub struct Sessions<T> {
    kind: &'static str,
    entries: Mutex<HashMap<String, Entry<T>>>,
    capacity: usize,
    idle: Duration,
    on_expire: Option<OnExpire<T>>,
}

impl<T> Sessions<T> {
    pub fn new(kind: &'static str, capacity: usize, idle: Duration) -> Self {
        Self {
            kind,
            entries: Mutex::new(HashMap::new()),
            capacity: capacity.max(1),
            idle,
            on_expire: None,
        }
    }

    /// Runs `hook` for every session that expires (an observation that ends unsure queues a view).
    pub fn with_on_expire(mut self, hook: OnExpire<T>) -> Self {
        self.on_expire = Some(hook);
        self
    }

    /// Drops idle sessions; returns them so the caller can log or clean up.
    pub fn expire(&self) -> Vec<(String, Arc<Mutex<T>>)> {
        let now = Instant::now();
        let mut entries = self.entries.lock();
        let expired: Vec<String> = entries
            .iter()
            .filter(|(_, e)| now.duration_since(e.last_used) > self.idle)
            .map(|(id, _)| id.clone())
            .collect();
        let expired: Vec<(String, Arc<Mutex<T>>)> = expired
            .into_iter()
            .filter_map(|id| entries.remove(&id).map(|e| (id, e.session)))
            .collect();
        drop(entries);
        if let Some(hook) = &self.on_expire {
            for (id, session) in &expired {
                hook(id, session);
            }
        }
        expired
    }

    pub fn insert(&self, session: T) -> Result<String> {
        self.expire();
        let mut entries = self.entries.lock();
        if entries.len() >= self.capacity {
            return Err(Error::Overloaded(format!(
                "{} {} sessions are open; close one or wait for one to expire",
                entries.len(),
                self.kind
            )));
        }
        let id = uuid::Uuid::new_v4().simple().to_string();
        entries.insert(
            id.clone(),
            Entry {
                session: Arc::new(Mutex::new(session)),
                last_used: Instant::now(),
            },
        );
        Ok(id)
    }

    /// The session, marked as used now.
    pub fn get(&self, id: &str) -> Result<Arc<Mutex<T>>> {
        self.expire();
        let mut entries = self.entries.lock();
        let entry = entries
            .get_mut(id)
            .ok_or_else(|| Error::NotFound(format!("no open {} session {id}", self.kind)))?;
        entry.last_used = Instant::now();
        Ok(entry.session.clone())
    }

    pub fn remove(&self, id: &str) -> Result<Arc<Mutex<T>>> {
        self.entries
            .lock()
            .remove(id)
            .map(|e| e.session)
            .ok_or_else(|| Error::NotFound(format!("no open {} session {id}", self.kind)))
    }

    pub fn len(&self) -> usize {
        self.entries.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_expire_and_are_bounded() {
        let sessions = Sessions::new("test", 2, Duration::from_millis(50));
        let a = sessions.insert(1).unwrap();
        sessions.insert(2).unwrap();
        assert_eq!(sessions.insert(3).unwrap_err().code(), "overloaded");
        assert_eq!(*sessions.get(&a).unwrap().lock(), 1);
        std::thread::sleep(Duration::from_millis(80));
        assert_eq!(sessions.get(&a).unwrap_err().code(), "not_found");
        assert!(sessions.is_empty());
        assert_eq!(sessions.remove("nope").unwrap_err().code(), "not_found");
    }
}
