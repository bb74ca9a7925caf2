//! Thread priorities: the control loop (the pipeline thread and MPPI's workers) keeps nice 0,
//! and the work that may wait a few milliseconds runs below it (the network and the route
//! planner at nice 5, the simulator's camera at 19), so on a robot's few cores a burst of that
//! work delays the next command as little as the kernel allows.
//!
//! The control loop is not raised above 0, even where the process may: measured on this 2-core
//! machine at four times real time with eleven clients, nice -5 starved the network (the soak's
//! memory grew 32 % in 120 s as the clients' queues filled, and half as many missions ran) and
//! left more late steps, not fewer (docs/reliability.md).

/// The network: the async runtime's workers (WebSocket, HTTP, the live link's timers). A viewer's
/// frame may be a few milliseconds late; the command may not.
pub const NETWORK_NICE: i32 = 5;
/// The route planner's thread: a route may be a step late.
pub const PLANNER_NICE: i32 = 5;

/// Lowers the calling thread's priority to `nice` (Linux; elsewhere nothing). A refusal leaves
/// it as it was: the thread then competes with the control loop on equal terms, which is only
/// slower.
pub fn lower_this_thread(nice: i32) {
    #[cfg(target_os = "linux")]
    {
        let tid = rustix::thread::gettid();
        let _ = rustix::process::setpriority_process(Some(tid), nice);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn a_thread_lowers_its_own_priority_and_no_other() {
        let tid = rustix::thread::gettid();
        let before = rustix::process::getpriority_process(Some(tid)).unwrap_or(0);
        let lowered = std::thread::spawn(move || {
            lower_this_thread(before + 3);
            rustix::process::getpriority_process(Some(rustix::thread::gettid()))
        })
        .join()
        .expect("the thread");
        assert_eq!(lowered.ok(), Some((before + 3).min(19)));
        // This thread is untouched (on Linux a nice value is a thread's own).
        assert_eq!(
            rustix::process::getpriority_process(Some(tid)).ok(),
            Some(before)
        );
    }
}
