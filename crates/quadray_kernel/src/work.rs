//! Counts of the work the closest-hit walks do, for finding out why one kernel is faster
//! than another: node steps, leaf visits, triangle tests and the lanes active in them.
//!
//! Compiled in only with the `counters` feature, which puts a relaxed atomic add on every
//! step and test (it slows every kernel, so its timings are not the kernels' own); without
//! it the counting statements are compiled out and [`take_work_counts`] returns `None`.
//! The counts are global: every thread and every scene adds to the same totals until they
//! are taken.

/// What the closest-hit walks did since the last [`take_work_counts`]. A packet's walk
/// counts once however many lanes it carries; a lane that a packet kernel hands to the
/// mono kernel (an incoherent packet, or a sheared test the lanes cannot share) counts as
/// a mono walk of its own.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WorkCounts {
    /// Walks of one tree by one ray or one packet.
    pub walks: u64,
    /// Inner nodes stepped through.
    pub node_steps: u64,
    /// Leaves reached (empty ones included).
    pub leaf_visits: u64,
    /// Triangle tests, one a triangle for a whole packet.
    pub triangle_tests: u64,
    /// The active lanes of those tests, summed: `lanes_tested / triangle_tests` is how full
    /// a packet's tests are (1 for mono).
    pub lanes_tested: u64,
}

/// The counts since the last call, which start again from zero; `None` when the kernels
/// were built without the `counters` feature.
pub fn take_work_counts() -> Option<WorkCounts> {
    imp::take()
}

/// Counts with `$count` (one of the functions below) in builds with the `counters`
/// feature; in the others the statement is not there at all, so that they compile exactly
/// the kernels they would without this module.
macro_rules! count {
    ($count:expr) => {
        #[cfg(feature = "counters")]
        {
            $count;
        }
    };
}
pub(crate) use count;

#[cfg(feature = "counters")]
pub(crate) use imp::{count_leaf, count_step, count_test, count_walk};

#[cfg(feature = "counters")]
mod imp {
    use std::sync::atomic::{AtomicU64, Ordering};

    use super::WorkCounts;

    const WALKS: usize = 0;
    const STEPS: usize = 1;
    const LEAVES: usize = 2;
    const TESTS: usize = 3;
    const LANES: usize = 4;

    static COUNTS: [AtomicU64; 5] = [const { AtomicU64::new(0) }; 5];

    #[inline(always)]
    fn add(which: usize, n: u64) {
        COUNTS[which].fetch_add(n, Ordering::Relaxed);
    }

    /// One walk started.
    #[inline(always)]
    pub(crate) fn count_walk() {
        add(WALKS, 1);
    }

    /// One inner node stepped through.
    #[inline(always)]
    pub(crate) fn count_step() {
        add(STEPS, 1);
    }

    /// One leaf reached.
    #[inline(always)]
    pub(crate) fn count_leaf() {
        add(LEAVES, 1);
    }

    /// One triangle tested against `lanes` active lanes.
    #[inline(always)]
    pub(crate) fn count_test(lanes: u32) {
        add(TESTS, 1);
        add(LANES, u64::from(lanes));
    }

    pub(super) fn take() -> Option<WorkCounts> {
        let take = |i: usize| COUNTS[i].swap(0, Ordering::Relaxed);
        Some(WorkCounts {
            walks: take(WALKS),
            node_steps: take(STEPS),
            leaf_visits: take(LEAVES),
            triangle_tests: take(TESTS),
            lanes_tested: take(LANES),
        })
    }
}

#[cfg(not(feature = "counters"))]
mod imp {
    use super::WorkCounts;

    pub(super) fn take() -> Option<WorkCounts> {
        None
    }
}
