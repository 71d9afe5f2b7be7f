//! Where `--model` points: a local checkpoint directory, or a Hugging Face hub repository
//! (`owner/name`) resolved through the hub cache — [`vla_hub::resolve`], shared with the
//! Python package; the hub cache and its variables are described there. What stays here is
//! the terminal's progress bar.

use std::fs::File;
use std::io::{IsTerminal, Read};
use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};

pub use vla_hub::resolve;

/// Bytes above which reading the weights gets a progress bar.
const LARGE: u64 = 1 << 30;

/// For checkpoints over 1 GB and an interactive terminal: reads the weight files once
/// with a progress bar, so the (memory-mapped) load that follows finds them in the page
/// cache instead of stalling silently on a cold disk.
pub fn preload_with_progress(dir: &Path) {
    if !std::io::stderr().is_terminal() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut files: Vec<(PathBuf, u64)> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .filter_map(|p| std::fs::metadata(&p).ok().map(|m| (p, m.len())))
        .collect();
    files.sort();
    let total: u64 = files.iter().map(|(_, n)| n).sum();
    if total <= LARGE {
        return;
    }
    let bar = ProgressBar::new(total).with_style(
        ProgressStyle::with_template(
            "loading weights {bar:40} {bytes}/{total_bytes} ({bytes_per_sec}, {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut buffer = vec![0u8; 8 << 20];
    for (path, _) in &files {
        let Ok(mut file) = File::open(path) else {
            continue;
        };
        while let Ok(n) = file.read(&mut buffer) {
            if n == 0 {
                break;
            }
            bar.inc(n as u64);
        }
    }
    bar.finish_and_clear();
}
