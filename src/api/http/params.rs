//! Numbers of the path and query. The document types every id as int64, the widest integer every client
//! has, so a larger one is refused like any other malformed number.

use crate::error::Error;

/// A numeric id from the path; a malformed one is `invalid_request`, like every other bad input.
pub(super) fn numeric_id(what: &str, text: &str) -> Result<u64, Error> {
    text.parse::<u64>()
        .ok()
        .filter(|n| i64::try_from(*n).is_ok())
        .ok_or_else(|| Error::InvalidRequest(format!("`{text}` is not {what} id (a number)")))
}

/// An id the query parameter `name` gave, within int64.
pub(super) fn int64_id(name: &str, id: Option<u64>) -> Result<Option<u64>, Error> {
    match id {
        Some(id) if i64::try_from(id).is_err() => Err(Error::InvalidRequest(format!(
            "`{name}` must be an id between 0 and 2^63 - 1"
        ))),
        id => Ok(id),
    }
}
