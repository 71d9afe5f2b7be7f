//! What every target shares: the property a rejection must have, and a scratch checkpoint
//! directory for the loaders that read files.

use std::path::{Path, PathBuf};

/// The repository root (this crate lives in `fuzz/`).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A case's outcome: accepted, or refused with one non-empty line (what the seeded tests ask;
/// a panic, including this one, is a finding libFuzzer saves).
pub fn check(outcome: Result<(), String>) {
    if let Err(message) = outcome {
        assert!(
            !message.trim().is_empty() && !message.contains('\n'),
            "error message not one non-empty line: {message:?}"
        );
    }
}

/// A directory of this process on tmpfs where there is one (cases are written per run),
/// holding copies of `files` (paths from the repository root); created on first use.
pub fn scratch(name: &str, files: &[&str]) -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("vla-fuzz-{name}-{}", std::process::id()));
    if !dir.is_dir() {
        std::fs::create_dir_all(&dir).expect("scratch directory");
        for f in files {
            let from = repo().join(f);
            let to = dir.join(from.file_name().expect("a file"));
            std::fs::copy(&from, &to).unwrap_or_else(|e| panic!("{}: {e}", from.display()));
        }
    }
    dir
}
