//! The `wayfaster` binary: the console server on the simulator, and the command-line tools
//! (recording, labelling, planning, benchmarks). It is the only crate that knows the wire and
//! the disk.

/// Every Rust allocation of the binary goes through mimalloc, whose threads allocate from their
/// own heaps and free another thread's memory without a lock. With glibc's allocator a thread
/// that frees memory from another thread's arena takes that arena's lock: a kernel trace showed
/// the real-time control loop waiting 13 ms on the arena lock of the camera's render thread
/// (nice 19), which the scheduler had set aside while it held it (docs/reliability.md).
///
/// mimalloc asks for transparent huge pages on its large regions; a first touch of one then
/// zeroes 2 MiB at once, which made the first maps of a run take 140 ms instead of 1 ms.
/// `main` turns them off for the process before any work starts.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    // Without it, the first touches of the allocator's regions are slow, not wrong.
    let _ = rustix::thread::disable_transparent_huge_pages(true);
    match server::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
