//! lore's lab, beside the service rather than in it: the papers' evaluation protocols on cached features and
//! the robot loop through a real server (`eval`), the reference learners lore is compared with
//! (`baselines`), and the speed benchmark against the bare feature model (`bench`). Nothing here is on the
//! serving path; what it measures of the service it measures through the service's own client.

pub mod baselines;
pub mod bench;
pub mod eval;
