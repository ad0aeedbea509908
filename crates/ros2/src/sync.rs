//! Approximate-time matching of the three inputs (colour, depth, detections) by header stamp, with bounded
//! buffers: the detections are the anchor (a detector runs slower than the camera), and each is paired with
//! the colour and depth images nearest its stamp within the tolerance. A detection no image can match any
//! more (both image streams have moved past its stamp by more than the tolerance) is dropped, as is the
//! oldest entry of a full buffer.

use std::collections::VecDeque;

/// A message with its header stamp in nanoseconds.
#[derive(Debug, Clone)]
pub struct Stamped<T> {
    pub stamp: i64,
    pub value: T,
}

/// One matched triple.
#[derive(Debug, Clone)]
pub struct Matched<C, D, B> {
    pub colour: Stamped<C>,
    pub depth: Stamped<D>,
    pub detections: Stamped<B>,
}

/// What the synchroniser dropped, for the summary and the logs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SyncCounts {
    pub matched: u64,
    pub unmatched_detections: u64,
    pub overflowed: u64,
}

pub struct ApproxSync<C, D, B> {
    tolerance: i64,
    capacity: usize,
    colour: VecDeque<Stamped<C>>,
    depth: VecDeque<Stamped<D>>,
    detections: VecDeque<Stamped<B>>,
    pub counts: SyncCounts,
}

fn nearest<T>(queue: &VecDeque<Stamped<T>>, stamp: i64, tolerance: i64) -> Option<usize> {
    queue
        .iter()
        .enumerate()
        .map(|(i, m)| (i, (m.stamp - stamp).abs()))
        .filter(|&(_, d)| d <= tolerance)
        .min_by_key(|&(_, d)| d)
        .map(|(i, _)| i)
}

fn push_bounded<T>(queue: &mut VecDeque<Stamped<T>>, item: Stamped<T>, capacity: usize) -> bool {
    // Arrival order is usually stamp order; a late one is put in place so that "older" stays meaningful.
    let at = queue.partition_point(|m| m.stamp <= item.stamp);
    queue.insert(at, item);
    if queue.len() > capacity {
        queue.pop_front();
        return true;
    }
    false
}

impl<C: Clone, D: Clone, B> ApproxSync<C, D, B> {
    /// `tolerance_ns`: largest stamp difference between a detection and each image; `capacity`: messages kept
    /// per input.
    pub fn new(tolerance_ns: i64, capacity: usize) -> Self {
        Self {
            tolerance: tolerance_ns.max(0),
            capacity: capacity.max(1),
            colour: VecDeque::new(),
            depth: VecDeque::new(),
            detections: VecDeque::new(),
            counts: SyncCounts::default(),
        }
    }

    pub fn push_colour(&mut self, stamp: i64, value: C) -> Vec<Matched<C, D, B>> {
        if push_bounded(&mut self.colour, Stamped { stamp, value }, self.capacity) {
            self.counts.overflowed += 1;
        }
        self.drain()
    }

    pub fn push_depth(&mut self, stamp: i64, value: D) -> Vec<Matched<C, D, B>> {
        if push_bounded(&mut self.depth, Stamped { stamp, value }, self.capacity) {
            self.counts.overflowed += 1;
        }
        self.drain()
    }

    pub fn push_detections(&mut self, stamp: i64, value: B) -> Vec<Matched<C, D, B>> {
        if push_bounded(
            &mut self.detections,
            Stamped { stamp, value },
            self.capacity,
        ) {
            self.counts.overflowed += 1;
            self.counts.unmatched_detections += 1;
        }
        self.drain()
    }

    /// Whether a later image on `queue` could still come nearer to `stamp` than the tolerance: only while
    /// the newest image is not past it by more than the tolerance.
    fn may_still_come<T>(queue: &VecDeque<Stamped<T>>, stamp: i64, tolerance: i64) -> bool {
        queue.back().is_none_or(|m| m.stamp <= stamp + tolerance)
    }

    fn drain(&mut self) -> Vec<Matched<C, D, B>> {
        let mut out = Vec::new();
        while let Some(front) = self.detections.front() {
            let stamp = front.stamp;
            let colour = nearest(&self.colour, stamp, self.tolerance);
            let depth = nearest(&self.depth, stamp, self.tolerance);
            // Wait for a closer image while one may still come, so that the nearest is the one taken.
            let colour_final = !Self::may_still_come(&self.colour, stamp, self.tolerance)
                || self.colour.back().is_some_and(|m| m.stamp >= stamp);
            let depth_final = !Self::may_still_come(&self.depth, stamp, self.tolerance)
                || self.depth.back().is_some_and(|m| m.stamp >= stamp);
            match (colour, depth) {
                (Some(c), Some(d)) if colour_final && depth_final => {
                    let Some(detections) = self.detections.pop_front() else {
                        break;
                    };
                    let colour = self.colour[c].clone();
                    let depth = self.depth[d].clone();
                    // Images older than the ones taken serve no later detection better.
                    self.colour.drain(..c);
                    self.depth.drain(..d);
                    self.counts.matched += 1;
                    out.push(Matched {
                        colour,
                        depth,
                        detections,
                    });
                }
                _ if (colour.is_none() && colour_final) || (depth.is_none() && depth_final) => {
                    self.detections.pop_front();
                    self.counts.unmatched_detections += 1;
                }
                _ => break,
            }
        }
        // Images too old for the oldest waiting detection (or for any later one) are dropped.
        let horizon = self.detections.front().map(|m| m.stamp).unwrap_or(i64::MIN);
        let keep_after = horizon.saturating_sub(self.tolerance);
        if !self.detections.is_empty() {
            while self.colour.front().is_some_and(|m| m.stamp < keep_after) {
                self.colour.pop_front();
            }
            while self.depth.front().is_some_and(|m| m.stamp < keep_after) {
                self.depth.pop_front();
            }
        }
        out
    }

    /// At the end of a recording: every waiting detection gets the nearest images there are, or is dropped.
    pub fn flush(&mut self) -> Vec<Matched<C, D, B>> {
        let mut out = Vec::new();
        while let Some(front) = self.detections.pop_front() {
            let colour = nearest(&self.colour, front.stamp, self.tolerance);
            let depth = nearest(&self.depth, front.stamp, self.tolerance);
            match (colour, depth) {
                (Some(c), Some(d)) => {
                    self.counts.matched += 1;
                    out.push(Matched {
                        colour: self.colour[c].clone(),
                        depth: self.depth[d].clone(),
                        detections: front,
                    });
                }
                _ => self.counts.unmatched_detections += 1,
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn pairs_each_detection_with_the_nearest_images() {
        let mut sync = ApproxSync::<i64, i64, i64>::new(10 * MS, 8);
        assert!(sync.push_colour(100 * MS, 100).is_empty());
        assert!(sync.push_depth(103 * MS, 103).is_empty());
        // Colour 100 is before the stamp and a nearer one may still come.
        assert!(sync.push_detections(101 * MS, 101).is_empty());
        let out = sync.push_colour(133 * MS, 133);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].colour.value, 100);
        assert_eq!(out[0].depth.value, 103);
        assert_eq!(sync.counts.matched, 1);
    }

    #[test]
    fn waits_for_a_nearer_image() {
        let mut sync = ApproxSync::<i64, i64, i64>::new(20 * MS, 8);
        sync.push_depth(200 * MS, 200);
        sync.push_colour(190 * MS, 190);
        // Colour is before the stamp: one nearer may come.
        assert!(sync.push_detections(200 * MS, 200).is_empty());
        let out = sync.push_colour(199 * MS, 199);
        assert!(out.is_empty(), "199 is still before the stamp");
        let out = sync.push_colour(230 * MS, 230);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].colour.value, 199);
        assert_eq!(out[0].depth.value, 200);
    }

    #[test]
    fn drops_a_detection_no_image_can_match() {
        let mut sync = ApproxSync::<i64, i64, i64>::new(5 * MS, 8);
        sync.push_colour(100 * MS, 100);
        sync.push_depth(100 * MS, 100);
        assert!(sync.push_detections(50 * MS, 50).is_empty());
        assert_eq!(sync.counts.unmatched_detections, 1);
        assert_eq!(sync.counts.matched, 0);
        // Images just before the stamp: a nearer one may still come, until both streams move past it.
        assert!(sync.push_detections(101 * MS, 101).is_empty());
        assert!(sync.push_colour(140 * MS, 140).is_empty());
        let out = sync.push_depth(140 * MS, 140);
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].colour.value, out[0].depth.value), (100, 100));
    }

    #[test]
    fn buffers_stay_bounded() {
        let mut sync = ApproxSync::<i64, i64, i64>::new(MS, 4);
        for i in 0..100 {
            sync.push_colour(i * 100 * MS, i);
        }
        assert!(sync.colour.len() <= 4);
        assert_eq!(sync.counts.overflowed, 96);
    }

    #[test]
    fn flush_matches_what_is_left() {
        let mut sync = ApproxSync::<i64, i64, i64>::new(10 * MS, 8);
        sync.push_colour(100 * MS, 100);
        sync.push_depth(95 * MS, 95);
        sync.push_detections(104 * MS, 104);
        let out = sync.flush();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].depth.value, 95);
    }
}
