//! The bounds of what a robot may send a session, observing or teaching, and the one check of each: a view's
//! feature vector, the views a teaching session holds, the counts a policy asks for, the elevation of a
//! viewpoint ([`super::Viewpoint::validate`]). The policies, the sessions and the engine all check through
//! here, so a bound is written once and its refusal reads the same everywhere. (The OpenAPI document states
//! the bounds again in the types' `schema` attributes, which must be literals.)

use std::ops::RangeInclusive;

use lore_learner::SoinnError;

/// Largest view count, patience or per-arrival count a policy may ask for: far beyond any real session, so
/// a count in the billions (a client's bug, or a negative number wrapped around on its way here) is refused
/// instead of pinning a session's thread.
pub const MAX_COUNT: usize = 1000;
/// Most replay passes a teaching policy may ask for.
pub const MAX_REPLAY_PASSES: usize = 100;
/// Most categories an observation report may list.
pub const MAX_TOP_K: usize = 100;
/// Captured views one teaching session may hold.
pub const MAX_CAPTURED_VIEWS: usize = 2000;
/// Elevations a viewpoint may have, in degrees: straight up to straight down.
pub const ELEVATION_DEG: RangeInclusive<f32> = -90.0..=90.0;

/// Refuses a count outside `range`, naming the setting and the range.
pub fn count_in(name: &str, value: usize, range: RangeInclusive<usize>) -> Result<(), String> {
    if range.contains(&value) {
        Ok(())
    } else {
        Err(format!(
            "{name} must lie in {}..={}",
            range.start(),
            range.end()
        ))
    }
}

/// Views a teaching session may still take, holding `held` and offered `offered` more.
pub fn check_captured(held: usize, offered: usize) -> Result<(), String> {
    if held + offered > MAX_CAPTURED_VIEWS {
        return Err(format!(
            "a session holds at most {MAX_CAPTURED_VIEWS} captured views"
        ));
    }
    Ok(())
}

/// A view's feature vector as the learner takes it: `dim` components (of a network with dimensions), all
/// finite, not all zero.
pub fn check_vector(vector: &[f32], dim: usize) -> Result<(), SoinnError> {
    if vector.len() != dim || dim == 0 {
        return Err(SoinnError::DimensionMismatch {
            expected: dim,
            got: vector.len(),
        });
    }
    if let Some(index) = vector.iter().position(|v| !v.is_finite()) {
        return Err(SoinnError::NonFinite { index });
    }
    if vector.iter().all(|v| *v == 0.0) {
        return Err(SoinnError::ZeroVector);
    }
    Ok(())
}
