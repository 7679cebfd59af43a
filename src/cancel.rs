//! Cooperative cancellation of long computations (path planning, batches).
//!
//! A [`Cancel`] is a shared flag plus an optional deadline. The long loops (the path planner's
//! dynamic programme, its QP's interior-point iterations, a batch of resolver steps) ask
//! [`Cancel::is_cancelled`] every few hundred microseconds of work and stop when it says so. The
//! per-command online resolver never looks at one: a single step is short and must stay free of
//! any extra work.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// A cancellation token: cancelled once [`Cancel::cancel`] is called on any clone, or once its
/// deadline (a monotonic instant) has passed. Cloning shares the flag.
#[derive(Debug, Clone, Default)]
pub struct Cancel {
    flag: Option<Arc<AtomicBool>>,
    /// A parent's flag: cancelling the parent cancels this token too (not the reverse).
    parent: Option<Arc<AtomicBool>>,
    deadline: Option<Instant>,
}

impl Cancel {
    /// A token that is never cancelled (and costs one branch to ask).
    pub fn never() -> Self {
        Cancel::default()
    }

    /// A fresh token, cancelled only by [`Cancel::cancel`] (or its deadline, if one is set).
    pub fn new() -> Self {
        Cancel {
            flag: Some(Arc::new(AtomicBool::new(false))),
            parent: None,
            deadline: None,
        }
    }

    /// A fresh token that is also cancelled when this one is (its own cancellation does not
    /// reach this one). It keeps this token's deadline. A child of a child only follows its
    /// own parent's flag.
    pub fn child(&self) -> Self {
        Cancel {
            flag: Some(Arc::new(AtomicBool::new(false))),
            parent: self.flag.clone(),
            deadline: self.deadline,
        }
    }

    /// The same flag, and also cancelled from `deadline` on (the earlier of two deadlines).
    #[must_use]
    pub fn with_deadline(mut self, deadline: Instant) -> Self {
        self.deadline = Some(self.deadline.map_or(deadline, |d| d.min(deadline)));
        self
    }

    /// Cancels this token and every clone of it (no effect on [`Cancel::never`]).
    pub fn cancel(&self) {
        if let Some(f) = &self.flag {
            f.store(true, Ordering::Release);
        }
    }

    /// Whether the work should stop now: cancelled, or past the deadline.
    #[inline]
    pub fn is_cancelled(&self) -> bool {
        if let Some(f) = &self.flag
            && f.load(Ordering::Acquire)
        {
            return true;
        }
        if let Some(f) = &self.parent
            && f.load(Ordering::Acquire)
        {
            return true;
        }
        self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// The deadline, if one is set.
    pub fn deadline(&self) -> Option<Instant> {
        self.deadline
    }

    /// Whether this token can ever be cancelled.
    pub fn can_cancel(&self) -> bool {
        self.flag.is_some() || self.parent.is_some() || self.deadline.is_some()
    }
}

/// Work stopped because its [`Cancel`] was cancelled or its deadline passed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled: the caller cancelled the work or its deadline passed")]
pub struct Cancelled;

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn clones_share_the_flag_and_deadlines_combine() {
        let a = Cancel::new();
        let b = a.clone();
        assert!(!b.is_cancelled());
        a.cancel();
        assert!(b.is_cancelled());
        let parent = Cancel::new();
        let child = parent.child();
        child.cancel();
        assert!(!parent.is_cancelled());
        let child = parent.child();
        parent.cancel();
        assert!(child.is_cancelled());
        let never = Cancel::never();
        never.cancel();
        assert!(!never.is_cancelled() && !never.can_cancel());
        let now = Instant::now();
        let past = Cancel::new()
            .with_deadline(now + Duration::from_secs(3600))
            .with_deadline(now);
        assert!(past.is_cancelled());
        let future = Cancel::never().with_deadline(now + Duration::from_secs(3600));
        assert!(!future.is_cancelled() && future.can_cancel());
    }
}
