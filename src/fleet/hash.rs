//! The network's fingerprint: SHA-256 of its snapshot (global state, metric statistics, every node in id
//! order), so two members hold the same network exactly when their hashes agree.

use sha2::{Digest, Sha256};

use lore_learner::Snapshot;

pub fn state_hash(snapshot: &Snapshot) -> String {
    let mut hasher = Sha256::new();
    // bincode of a fixed type is deterministic; the nodes come in id order from a BTreeMap.
    match bincode::serialize(snapshot) {
        Ok(bytes) => hasher.update(&bytes),
        Err(e) => hasher.update(e.to_string().as_bytes()),
    }
    let digest = hasher.finalize();
    digest.iter().map(|b| format!("{b:02x}")).collect()
}
