//! Open sessions (teaching, observation) by id, bounded in number, dropped after an idle time, and together
//! bounded in the memory they hold ([`SessionMemory`]).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;

use super::perceive::CropInput;
use crate::error::{Error, Result};
use lore_vision::ImageInput;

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
    /// Sessions opened, closed or expired since start, for live front-ends.
    changes: AtomicU64,
}

impl<T> Sessions<T> {
    pub fn new(kind: &'static str, capacity: usize, idle: Duration) -> Self {
        Self {
            kind,
            entries: Mutex::new(HashMap::new()),
            capacity: capacity.max(1),
            idle,
            on_expire: None,
            changes: AtomicU64::new(0),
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
        if !expired.is_empty() {
            self.changes.fetch_add(1, Ordering::Relaxed);
        }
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
        self.changes.fetch_add(1, Ordering::Relaxed);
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
        let removed = self
            .entries
            .lock()
            .remove(id)
            .map(|e| e.session)
            .ok_or_else(|| Error::NotFound(format!("no open {} session {id}", self.kind)))?;
        self.changes.fetch_add(1, Ordering::Relaxed);
        Ok(removed)
    }

    /// Sessions opened, closed or expired since start.
    pub fn changes(&self) -> u64 {
        self.changes.load(Ordering::Relaxed)
    }

    pub fn len(&self) -> usize {
        self.entries.lock().len()
    }

    /// Every open session, oldest first by last use. Listing does not count as use: a session a console
    /// watches still expires when its robot or tutor leaves it.
    pub fn list(&self) -> Vec<(String, Arc<Mutex<T>>)> {
        self.expire();
        let entries = self.entries.lock();
        let mut open: Vec<(Instant, String, Arc<Mutex<T>>)> = entries
            .iter()
            .map(|(id, e)| (e.last_used, id.clone(), e.session.clone()))
            .collect();
        drop(entries);
        open.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.1.cmp(&b.1)));
        open.into_iter().map(|(_, id, s)| (id, s)).collect()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Bytes a session keeps of a crop: the uploaded images as they came.
pub fn crop_bytes(crop: &CropInput) -> u64 {
    let image = |i: &ImageInput| match i {
        ImageInput::Encoded(bytes) => bytes.len() as u64,
        ImageInput::Raw { data, .. } => data.len() as u64,
    };
    image(&crop.rgb) + crop.depth.as_ref().map_or(0, image) + crop.mask.as_ref().map_or(0, image)
}

/// Bytes of one feature vector of `dim` floats.
pub fn vector_bytes(dim: usize) -> u64 {
    (dim * std::mem::size_of::<f32>()) as u64
}

/// Seconds a client refused for session memory is told to wait: sessions free memory when they close,
/// which a robot's loop does within seconds.
const MEMORY_RETRY_AFTER_SECS: u64 = 5;

/// The budget of bytes all open sessions may hold together, and what they hold now. Sessions hold
/// [`Held`] reservations, released when dropped (commit, abort, close, expiry), so an accounting leak
/// cannot outlive the session that holds it.
#[derive(Debug)]
pub struct SessionMemory {
    budget: u64,
    held: AtomicU64,
}

impl SessionMemory {
    pub fn new(budget: u64) -> Arc<Self> {
        Arc::new(Self {
            budget,
            held: AtomicU64::new(0),
        })
    }

    pub fn budget(&self) -> u64 {
        self.budget
    }

    /// Bytes held by all open sessions (and by requests being admitted).
    pub fn held(&self) -> u64 {
        self.held.load(Ordering::Relaxed)
    }

    /// Reserves `bytes`, or says why not: more than the whole budget can never fit (413), more than is
    /// left fits once sessions close (429). A refusal reserves nothing.
    pub fn reserve(self: &Arc<Self>, bytes: u64) -> Result<Held> {
        if bytes > self.budget {
            return Err(Error::PayloadTooLarge(format!(
                "{bytes} bytes of session data exceed the whole session memory budget of {} bytes",
                self.budget
            )));
        }
        self.held
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |held| {
                (held + bytes <= self.budget).then_some(held + bytes)
            })
            .map_err(|held| Error::SessionMemoryExhausted {
                needed: bytes,
                held,
                budget: self.budget,
                retry_after_secs: MEMORY_RETRY_AFTER_SECS,
            })?;
        Ok(Held {
            memory: self.clone(),
            bytes,
        })
    }

    /// An empty reservation, to absorb others into.
    pub fn none(self: &Arc<Self>) -> Held {
        Held {
            memory: self.clone(),
            bytes: 0,
        }
    }
}

/// Bytes reserved in a [`SessionMemory`], given back when dropped.
#[derive(Debug)]
pub struct Held {
    memory: Arc<SessionMemory>,
    bytes: u64,
}

impl Held {
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Takes over `other`'s bytes (of the same budget), so they are released with these.
    pub fn absorb(&mut self, mut other: Held) {
        debug_assert!(Arc::ptr_eq(&self.memory, &other.memory));
        self.bytes += std::mem::take(&mut other.bytes);
    }
}

impl Drop for Held {
    fn drop(&mut self) {
        if self.bytes > 0 {
            self.memory.held.fetch_sub(self.bytes, Ordering::AcqRel);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn listing_is_not_use_and_every_open_close_or_expiry_counts() {
        let sessions: Sessions<u32> = Sessions::new("test", 4, Duration::from_millis(200));
        let a = sessions.insert(1).unwrap();
        let b = sessions.insert(2).unwrap();
        assert_eq!(sessions.changes(), 2);
        sessions.remove(&b).unwrap();
        assert_eq!(sessions.changes(), 3);
        assert!(sessions.remove(&b).is_err());
        assert_eq!(sessions.changes(), 3, "a failed close changes nothing");
        let listed: Vec<String> = sessions.list().into_iter().map(|(id, _)| id).collect();
        assert_eq!(listed, [a]);
        // Watched but not used, the session still expires.
        let deadline = Instant::now() + Duration::from_secs(5);
        while !sessions.list().is_empty() {
            assert!(Instant::now() < deadline, "a listed session never expired");
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(sessions.changes(), 4);
    }

    #[test]
    fn session_memory_is_reserved_refused_and_released() {
        let memory = SessionMemory::new(100);
        let a = memory.reserve(60).unwrap();
        assert_eq!(memory.held(), 60);
        let refused = memory.reserve(50).unwrap_err();
        assert_eq!(refused.code(), "session_memory_exhausted");
        assert_eq!(memory.held(), 60, "a refusal reserves nothing");
        assert_eq!(memory.reserve(101).unwrap_err().code(), "payload_too_large");
        let mut b = memory.none();
        b.absorb(memory.reserve(40).unwrap());
        assert_eq!((b.bytes(), memory.held()), (40, 100));
        drop(a);
        assert_eq!(memory.held(), 40);
        drop(b);
        assert_eq!(memory.held(), 0);
    }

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
