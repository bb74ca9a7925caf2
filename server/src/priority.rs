//! Thread priorities: the control loop (the pipeline thread and MPPI's workers) runs above the
//! work that may wait a few milliseconds, so on a robot's few cores a burst of that work delays
//! the next command as little as the kernel allows.
//!
//! - Without privileges a thread can only lower its own priority: the network and the route
//!   planner go to nice 5, the simulator's camera to 19, and the control loop stays at 0.
//! - With them (root, or `CAP_SYS_NICE`: `setcap cap_sys_nice+ep wayfaster`, or systemd's
//!   `AmbientCapabilities=CAP_SYS_NICE`) the control loop is raised to [`CONTROL_NICE`] as well.
//!   `/diagnostics` says which (the "pacing" item).
//!
//! On a 2-core machine at four times real time with eleven clients, these took the soak's late
//! steps from 130 to 6 (lowered only) and to 0 (raised too) in 120 s (docs/reliability.md).

/// The network: the async runtime's workers (WebSocket, HTTP, the live link's timers). A viewer's
/// frame may be a few milliseconds late; the command may not.
pub const NETWORK_NICE: i32 = 5;
/// The route planner's thread: a route may be a step late.
pub const PLANNER_NICE: i32 = 5;

/// The control loop's nice value when the process may raise it.
pub const CONTROL_NICE: i32 = -5;

/// Raises the calling thread to [`CONTROL_NICE`] when the process may; returns the nice value it
/// runs at, or why it was not raised (the thread is then as it was).
pub fn raise_this_thread() -> Result<i32, String> {
    #[cfg(target_os = "linux")]
    {
        let tid = rustix::thread::gettid();
        match rustix::process::setpriority_process(Some(tid), CONTROL_NICE) {
            Ok(()) => Ok(CONTROL_NICE),
            Err(e) => Err(format!(
                "nice {} (raising it to {CONTROL_NICE} needs CAP_SYS_NICE: {e})",
                rustix::process::getpriority_process(Some(tid)).unwrap_or(0)
            )),
        }
    }
    #[cfg(not(target_os = "linux"))]
    Err("nice 0 (priorities are set on Linux only)".to_owned())
}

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
