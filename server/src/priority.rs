//! Thread priorities: the control loop (the pipeline thread, and MPPI's workers where it has
//! any: `--control-threads`) runs at a
//! real-time priority where the process may take one (`wayfaster run`, paced or live; else at
//! nice 0), and the work that may wait a few milliseconds runs below it (the network and the
//! route planner at nice 5, the simulator's camera at 19), so on a robot's few cores a burst of
//! that work delays the next command as little as the kernel allows.
//!
//! Real time is `SCHED_FIFO` at [`CONTROL_RT_PRIORITY`] with `SCHED_RESET_ON_FORK`: the threads
//! the pipeline's thread creates (the route planner, the camera, a live link's) start as
//! ordinary threads, and MPPI's workers raise themselves. Measured on this 2-core machine at four
//! times real time with eleven clients, it removed the control ticks that waited for a CPU (1
//! late step in 600 s, where 385 came in 1800 s at nice 0) and ran as many missions (see
//! docs/reliability.md). The Linux kernel keeps 5 % of each second for ordinary threads
//! whatever a real-time thread does (`sched_rt_runtime_us`), and a headless run (`--speed 0`,
//! which runs flat out) is never raised.
//!
//! A nice value below 0 was tried first and dropped: at nice -5 the soak ran half as many
//! missions. A real-time thread that sleeps between steps takes a CPU only when it wakes; with
//! it the soak ran as many missions as at nice 0.

/// The network: the async runtime's workers (WebSocket, HTTP, the live link's timers). A viewer's
/// frame may be a few milliseconds late; the command may not.
pub const NETWORK_NICE: i32 = 5;
/// The route planner's thread: a route may be a step late.
pub const PLANNER_NICE: i32 = 5;

/// The control loop's real-time priority (`SCHED_FIFO`, 1–99): above every ordinary thread, and
/// low among real-time ones, so the kernel's own real-time threads keep precedence.
pub const CONTROL_RT_PRIORITY: i32 = 10;

/// The priority the control loop got.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControlPriority {
    /// `SCHED_FIFO` at this priority.
    RealTime(i32),
    /// An ordinary thread at nice 0, and why.
    Normal(String),
}

impl std::fmt::Display for ControlPriority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::RealTime(p) => write!(f, "control loop real-time (SCHED_FIFO {p})"),
            Self::Normal(why) => write!(f, "control loop at nice 0 ({why})"),
        }
    }
}

/// Raises the calling thread to the control loop's real-time priority, threads it creates
/// starting as ordinary ones. A refusal (no `CAP_SYS_NICE` or real-time limit, another OS)
/// leaves it as it was and says why.
pub fn raise_control_thread() -> ControlPriority {
    match set_fifo(CONTROL_RT_PRIORITY) {
        Ok(()) => ControlPriority::RealTime(CONTROL_RT_PRIORITY),
        Err(e) => ControlPriority::Normal(format!("real time refused: {e}")),
    }
}

#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn set_fifo(priority: i32) -> std::io::Result<()> {
    // `rustix` has no sched_setscheduler; this is the one call into libc.
    // SAFETY: an all-zero `sched_param` is a valid value of that plain C struct.
    let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
    param.sched_priority = priority;
    // SAFETY: pid 0 names the calling thread; `param` lives across the call, which only reads
    // it.
    let rc = unsafe {
        libc::sched_setscheduler(0, libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK, &param)
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn set_fifo(_priority: i32) -> std::io::Result<()> {
    Err(std::io::Error::other("not Linux"))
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

    /// The calling thread's scheduling policy, from /proc (its `policy` field, the 41st).
    fn policy_of(tid: rustix::thread::Pid) -> Option<u32> {
        let stat = std::fs::read_to_string(format!("/proc/thread-self/../{tid}/stat")).ok()?;
        let after_name = &stat[stat.rfind(')')? + 2..];
        after_name.split(' ').nth(38)?.parse().ok()
    }

    #[test]
    fn a_raised_thread_is_fifo_or_says_why_and_the_threads_it_makes_are_ordinary() {
        let got = std::thread::spawn(|| {
            let got = raise_control_thread();
            let me = policy_of(rustix::thread::gettid());
            let child = std::thread::spawn(|| policy_of(rustix::thread::gettid()))
                .join()
                .expect("the child");
            (got, me, child)
        })
        .join()
        .expect("the thread");
        match got {
            (ControlPriority::RealTime(p), me, child) => {
                assert_eq!(p, CONTROL_RT_PRIORITY);
                assert_eq!(me, Some(1), "SCHED_FIFO is policy 1");
                assert_eq!(child, Some(0), "a thread it makes is SCHED_OTHER");
            }
            (ControlPriority::Normal(why), me, _) => {
                assert!(why.contains("real time refused"), "{why}");
                assert_eq!(me, Some(0));
            }
        }
        // This thread is untouched.
        assert_eq!(policy_of(rustix::thread::gettid()), Some(0));
    }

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
