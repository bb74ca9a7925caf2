//! The `wayfaster` binary: the console server on the simulator, and the command-line tools
//! (recording, labelling, planning, benchmarks). It is the only crate that knows the wire and
//! the disk.

fn main() -> std::process::ExitCode {
    match server::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
