//! Where MPPI's work runs: spread over the current rayon pool, or on the calling thread alone.
//!
//! Spreading the blocks hands work to other threads and waits for it: at least two wake-ups
//! across CPUs per phase. On an idle machine each costs microseconds. Where the other CPU is
//! busy and the wake-up's interrupt waits for that CPU's next timer tick (a virtual machine, a
//! kernel that does not preempt), each can cost milliseconds, and a real-time control loop
//! waits for all of them. [`Threads::Caller`] keeps the whole optimisation on the caller's
//! thread, so nothing else has to be woken. The blocks are the same either way and are summed
//! in the same order, so the result does not depend on the choice.

use rayon::prelude::*;

/// Where [`crate::control::Mppi`] runs its blocks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Threads {
    /// Over the current rayon pool: the global one, or the pool a caller `install`s it in.
    #[default]
    Pool,
    /// On the calling thread alone: no other thread is woken.
    Caller,
}

impl Threads {
    /// Runs `f` on every item.
    pub(super) fn for_each<T: Send>(self, items: &mut [T], f: impl Fn(&mut T) + Sync + Send) {
        match self {
            Self::Pool => items.par_iter_mut().for_each(f),
            Self::Caller => items.iter_mut().for_each(f),
        }
    }

    /// Runs `a` and `b`, side by side where allowed.
    pub(super) fn join<RA: Send, RB: Send>(
        self,
        a: impl FnOnce() -> RA + Send,
        b: impl FnOnce() -> RB + Send,
    ) -> (RA, RB) {
        match self {
            Self::Pool => rayon::join(a, b),
            Self::Caller => (a(), b()),
        }
    }
}
