//! Stamps the binary with the commit it was built from (`WAYFASTER_COMMIT`), so that a
//! recording, a report and the console name the exact software; `unknown` outside a git
//! checkout (an unpacked source archive, a container build without `.git`).

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_owned())
        .filter(|s| !s.is_empty())
}

fn main() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=WAYFASTER_COMMIT={commit}");
    // A new commit (HEAD moving, or the branch it names) builds a new stamp.
    // Only files that exist are named: cargo reruns a script whose named file is missing on
    // every build.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let reference = git(&["symbolic-ref", "-q", "HEAD"]);
        let watched = [
            "HEAD",
            reference.as_deref().unwrap_or("HEAD"),
            "packed-refs",
        ];
        for file in watched {
            let path = std::path::Path::new(&dir).join(file);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
