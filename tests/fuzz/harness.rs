//! Shared by every crate's `tests/fuzz.rs` (included with `#[path]`): a seeded xorshift RNG,
//! byte/text/format-aware mutators, an allocation guard and the case loop that turns panics,
//! huge allocations and empty error messages into a reported failure with its seed and input.
//!
//! Stable Rust, no dependencies: each target is an ordinary `cargo test` integration test.
#![allow(dead_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::time::Instant;

// ---- allocation guard ----------------------------------------------------------------------

/// A single allocation above this is a failure of the case that made it (a parser must check a
/// claimed size against the bytes it has before allocating for it).
pub const SOFT_ALLOC_LIMIT: usize = 256 << 20;
/// Above this the allocator refuses (the process aborts after naming the case): the machine
/// running the tests must not be pushed into swap by a 10^12-element header.
pub const HARD_ALLOC_LIMIT: usize = 2 << 30;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
    static CASE: Cell<(&'static str, usize)> = const { Cell::new(("", 0)) };
}

pub struct GuardedAlloc;

impl GuardedAlloc {
    fn note(size: usize) -> bool {
        let _ = LARGEST.try_with(|l| {
            if size > l.get() {
                l.set(size)
            }
        });
        if size > HARD_ALLOC_LIMIT {
            let (target, case) = CASE.try_with(|c| c.get()).unwrap_or(("?", 0));
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "fuzz target `{target}` case {case}: refused an allocation of {size} bytes"
            );
            return false;
        }
        true
    }
}

unsafe impl GlobalAlloc for GuardedAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !Self::note(layout.size()) {
            return std::ptr::null_mut();
        }
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !Self::note(layout.size()) {
            return std::ptr::null_mut();
        }
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !Self::note(new_size) {
            return std::ptr::null_mut();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOC: GuardedAlloc = GuardedAlloc;

// ---- RNG -----------------------------------------------------------------------------------

// Its own file, so the soak test of the server (which must not get this allocation guard)
// draws from the same generator.
#[path = "rng.rs"]
mod rng;
pub use rng::Rng;

// ---- generic byte mutations ----------------------------------------------------------------

/// Integers that break length and size checks.
pub const INTERESTING: &[u64] = &[
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0xffff_ffff,
    0x1_0000_0000,
    1_000_000_000_000,
    1 << 62,
    i64::MAX as u64,
    u64::MAX,
    u64::MAX - 7,
];

/// Number spellings that JSON parsers and size checks trip over.
pub const NUMBERS: &[&str] = &[
    "0",
    "-0",
    "-1",
    "1",
    "3",
    "1000000000000",
    "1e12",
    "1e309",
    "-1e309",
    "1.0e-400",
    "NaN",
    "Infinity",
    "-Infinity",
    "0.5",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "18446744073709551616",
    "99999999999999999999999999",
];

/// A position in `0..len`, three times in four inside `0..hot` when `hot` is non-zero
/// (the header of a file, where a mutation is worth most).
fn position(rng: &mut Rng, len: usize, hot: usize) -> usize {
    if hot > 0 && rng.chance(3, 4) {
        rng.below(hot.min(len))
    } else {
        rng.below(len)
    }
}

/// Digit runs (with a leading `-`) in `data`, as byte ranges.
pub fn number_spans(data: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i < data.len() {
        if data[i].is_ascii_digit() {
            let start = if i > 0 && data[i - 1] == b'-' {
                i - 1
            } else {
                i
            };
            let mut end = i;
            while end < data.len() && (data[end].is_ascii_digit() || b".eE+-".contains(&data[end]))
            {
                end += 1;
            }
            spans.push((start, end));
            i = end;
        } else {
            i += 1;
        }
    }
    spans
}

/// Replace one number in text-like `data` with a huge / negative / NaN-like spelling.
pub fn replace_number(rng: &mut Rng, data: &mut Vec<u8>, hot: usize) -> bool {
    let spans = number_spans(data);
    let in_hot: Vec<_> = spans.iter().filter(|s| hot == 0 || s.1 <= hot).collect();
    let pool: Vec<_> = if !in_hot.is_empty() && rng.chance(3, 4) {
        in_hot
    } else {
        spans.iter().collect()
    };
    if pool.is_empty() {
        return false;
    }
    let &&(start, end) = rng.pick(&pool);
    let with = rng.pick(NUMBERS).as_bytes();
    data.splice(start..end, with.iter().copied());
    true
}

/// One random edit of `data`; `other` is another input to splice from, `hot` the length of the
/// prefix to favour (0: none).
pub fn mutate_once(rng: &mut Rng, data: &mut Vec<u8>, other: &[u8], hot: usize) {
    if data.is_empty() {
        data.extend_from_slice(&other[..other.len().min(16)]);
        data.push(rng.next_u64() as u8);
        return;
    }
    let len = data.len();
    match rng.below(11) {
        0 => {
            let p = position(rng, len, hot);
            data[p] ^= 1 << rng.below(8);
        }
        1 => {
            let p = position(rng, len, hot);
            data[p] = *rng.pick(&[0u8, 0xff, 0x7f, 0x80, b'{', b'"', b'[', b'-', b'9', 0x01]);
        }
        2 => {
            let p = position(rng, len, hot);
            data[p] = rng.next_u64() as u8;
        }
        3 => {
            // truncate (often near the end, sometimes anywhere)
            let keep = if rng.chance(1, 2) {
                len.saturating_sub(1 + rng.below(16))
            } else {
                rng.below(len)
            };
            data.truncate(keep);
        }
        4 => {
            // splice: our head, the other's tail
            let cut = position(rng, len, hot);
            let from = rng.below(other.len() + 1);
            data.truncate(cut);
            data.extend_from_slice(&other[from..]);
        }
        5 => {
            // insert junk
            let p = position(rng, len + 1, hot);
            let n = if rng.chance(1, 8) {
                1 + rng.below(4096)
            } else {
                1 + rng.below(32)
            };
            let junk: Vec<u8> = if rng.chance(1, 2) {
                (0..n).map(|_| rng.next_u64() as u8).collect()
            } else {
                vec![rng.next_u64() as u8; n]
            };
            data.splice(p..p, junk);
        }
        6 => {
            // delete a range
            let p = position(rng, len, hot);
            let n = 1 + rng.below((len - p).min(64));
            data.drain(p..p + n);
        }
        7 => {
            // duplicate a range somewhere else
            let p = rng.below(len);
            let n = 1 + rng.below((len - p).min(64));
            let chunk = data[p..p + n].to_vec();
            let q = position(rng, data.len() + 1, hot);
            data.splice(q..q, chunk);
        }
        8 => {
            // an interesting integer, 1/2/4/8 bytes, either endianness
            let width = *rng.pick(&[1usize, 2, 4, 8]);
            let p = position(rng, len, hot);
            let mut v = *rng.pick(INTERESTING);
            if rng.chance(1, 4) {
                v = (len as u64)
                    .wrapping_add(rng.below(3) as u64)
                    .wrapping_sub(1);
            }
            let (le, be) = (v.to_le_bytes(), v.to_be_bytes());
            let bytes = if rng.chance(1, 2) {
                &le[..width]
            } else {
                &be[8 - width..]
            };
            for (k, b) in bytes.iter().enumerate() {
                if let Some(slot) = data.get_mut(p + k) {
                    *slot = *b;
                }
            }
        }
        9 => {
            if !replace_number(rng, data, hot) {
                data[position(rng, len, hot)] ^= 0x20;
            }
        }
        _ => {
            // swap two bytes
            let (a, b) = (position(rng, len, hot), rng.below(len));
            data.swap(a, b);
        }
    }
}

/// One to four stacked edits of a random seed.
pub fn mutate(rng: &mut Rng, seeds: &[Vec<u8>], hot: impl Fn(&[u8]) -> usize) -> Vec<u8> {
    let mut data = rng.pick(seeds).clone();
    let other = rng.pick(seeds).clone();
    let rounds = *rng.pick(&[1usize, 1, 1, 2, 2, 3, 4]);
    for _ in 0..rounds {
        let h = hot(&data);
        mutate_once(rng, &mut data, &other, h);
    }
    data
}

// ---- safetensors-aware mutations -----------------------------------------------------------

/// `8 + header length` when the prefix is plausible, else the whole input.
pub fn safetensors_hot(data: &[u8]) -> usize {
    if data.len() < 8 {
        return data.len();
    }
    let n = u64::from_le_bytes(data[..8].try_into().unwrap());
    (n.min(data.len() as u64 - 8) as usize) + 8
}

fn replace_after(rng: &mut Rng, text: &mut String, key: &str, close: char, with: &[&str]) -> bool {
    let starts: Vec<usize> = text
        .match_indices(key)
        .map(|(i, _)| i + key.len())
        .collect();
    if starts.is_empty() {
        return false;
    }
    let start = *rng.pick(&starts);
    let Some(end) = text[start..].find(close).map(|e| start + e) else {
        return false;
    };
    let with: &&str = rng.pick(with);
    text.replace_range(start..end, with);
    true
}

/// Structural edits of a safetensors file: its 8-byte length, and its JSON header's shapes,
/// offsets, dtypes and numbers (rewritten with a matching length prefix, or not).
pub fn mutate_safetensors(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let seed = rng.pick(seeds).clone();
    if seed.len() < 8 || rng.chance(2, 5) {
        return mutate(rng, seeds, safetensors_hot);
    }
    let hot = safetensors_hot(&seed);
    let (header, body) = seed.split_at(hot);
    let mut text = String::from_utf8_lossy(&header[8..]).into_owned();
    match rng.below(6) {
        0 => {
            let v = *rng.pick(INTERESTING);
            let v = if rng.chance(1, 3) {
                (text.len() as u64)
                    .wrapping_add(rng.below(5) as u64)
                    .wrapping_sub(2)
            } else {
                v
            };
            let mut out = v.to_le_bytes().to_vec();
            out.extend_from_slice(text.as_bytes());
            out.extend_from_slice(body);
            return out;
        }
        1 => {
            replace_after(
                rng,
                &mut text,
                "\"shape\":[",
                ']',
                &[
                    "1000000,1000000",
                    "1000000000000",
                    "0",
                    "",
                    "-1",
                    "4294967296,4294967296",
                    "18446744073709551615",
                    "1,1,1,1,1",
                    "2,2,2,2,2",
                    "1,1",
                    "1.5",
                    "null",
                ],
            );
        }
        2 => {
            replace_after(
                rng,
                &mut text,
                "\"data_offsets\":[",
                ']',
                &[
                    "0,1000000000000",
                    "5,3",
                    "0,18446744073709551615",
                    "18446744073709551615,0",
                    "0,0",
                    "0",
                    "-4,0",
                    "1,2,3",
                ],
            );
        }
        3 => {
            replace_after(
                rng,
                &mut text,
                "\"dtype\":\"",
                '"',
                &[
                    "F64", "F16", "BF16", "I8", "U8", "BOOL", "F8_E4M3", "I64", "XX", "", "F4",
                ],
            );
        }
        4 => {
            replace_number(rng, &mut text_bytes(&mut text), 0);
        }
        _ => {
            // drop or duplicate an entry's key
            let quotes: Vec<usize> = text.match_indices('"').map(|(i, _)| i).collect();
            if quotes.len() >= 2 {
                let i = rng.below(quotes.len() - 1);
                let (a, b) = (quotes[i], quotes[i + 1]);
                if rng.chance(1, 2) {
                    text.replace_range(a..=b, "\"__metadata__\"");
                } else {
                    text.replace_range(a..=b, "");
                }
            }
        }
    }
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    if rng.chance(1, 8) {
        out = (hot as u64 - 8).to_le_bytes().to_vec(); // stale length
    }
    out.extend_from_slice(text.as_bytes());
    out.extend_from_slice(body);
    out
}

/// Byte-level access to a `String` that the caller turns back into valid UTF-8.
fn text_bytes(text: &mut String) -> StringBytes<'_> {
    StringBytes {
        bytes: std::mem::take(text).into_bytes(),
        text,
    }
}

/// Edits bytes of a `String` and puts it back (lossily) on drop.
struct StringBytes<'a> {
    bytes: Vec<u8>,
    text: &'a mut String,
}

impl std::ops::Deref for StringBytes<'_> {
    type Target = Vec<u8>;
    fn deref(&self) -> &Vec<u8> {
        &self.bytes
    }
}
impl std::ops::DerefMut for StringBytes<'_> {
    fn deref_mut(&mut self) -> &mut Vec<u8> {
        &mut self.bytes
    }
}
impl Drop for StringBytes<'_> {
    fn drop(&mut self) {
        *self.text = String::from_utf8_lossy(&self.bytes).into_owned();
    }
}

// ---- the case loop -------------------------------------------------------------------------

/// What one case did, as the target's check reports it.
pub enum Outcome {
    /// The input was accepted.
    Accepted,
    /// The input was refused with this (typed) error's message.
    Rejected(String),
}

/// The shared case bodies (`tests/fuzz/entry.rs` of each crate) answer `Err(message)`.
impl From<Result<(), String>> for Outcome {
    fn from(r: Result<(), String>) -> Self {
        match r {
            Ok(()) => Outcome::Accepted,
            Err(m) => Outcome::Rejected(m),
        }
    }
}

struct Failure {
    case: String,
    reason: String,
    saved: PathBuf,
}

fn preview(input: &[u8]) -> String {
    let head: String = input.iter().take(48).map(|b| format!("{b:02x}")).collect();
    format!("{} bytes, starts {head}", input.len())
}

/// Runs `check` on every input, each under `catch_unwind` and the allocation guard. A panic,
/// an allocation above [`SOFT_ALLOC_LIMIT`], an empty or multi-line error message fails the
/// case; failing inputs are written under `CARGO_TARGET_TMPDIR/fuzz-failures/<target>/`.
/// Panics at the end, listing every failing case, if there was any.
pub fn run_cases(
    target: &'static str,
    seed: u64,
    inputs: impl IntoIterator<Item = (String, Vec<u8>)>,
    check: impl Fn(&[u8]) -> Outcome,
) {
    let started = Instant::now();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("fuzz-failures")
        .join(target);
    let (mut accepted, mut rejected, mut total) = (0usize, 0usize, 0usize);
    let mut failures: Vec<Failure> = Vec::new();
    // FUZZ_VERBOSE=1: how often each kind of error came up (digits blanked), to see what the
    // mutations reach.
    let verbose = std::env::var_os("FUZZ_VERBOSE").is_some();
    let mut kinds: std::collections::BTreeMap<String, usize> = Default::default();
    for (index, (case, input)) in inputs.into_iter().enumerate() {
        total += 1;
        CASE.with(|c| c.set((target, index)));
        LARGEST.with(|l| l.set(0));
        let result = catch_unwind(AssertUnwindSafe(|| check(&input)));
        let largest = LARGEST.with(|l| l.get());
        let reason = match result {
            Err(payload) => {
                let msg = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_else(|| "non-string panic".into());
                Some(format!("panicked: {msg}"))
            }
            Ok(_) if largest > SOFT_ALLOC_LIMIT => {
                Some(format!("allocated {largest} bytes at once"))
            }
            Ok(Outcome::Accepted) => {
                accepted += 1;
                None
            }
            Ok(Outcome::Rejected(msg)) => {
                rejected += 1;
                if verbose {
                    let kind: String = msg
                        .chars()
                        .map(|c| if c.is_ascii_digit() { '#' } else { c })
                        .take(90)
                        .collect();
                    *kinds.entry(kind).or_default() += 1;
                }
                if msg.trim().is_empty() {
                    Some("error with an empty message".into())
                } else if msg.contains('\n') {
                    Some(format!("error message is not one line: {msg:?}"))
                } else {
                    None
                }
            }
        };
        if let Some(reason) = reason {
            let _ = std::fs::create_dir_all(&dir);
            let saved = dir.join(format!("case-{index}.bin"));
            let _ = std::fs::write(&saved, &input);
            failures.push(Failure {
                case: format!("{case} (index {index}, {})", preview(&input)),
                reason,
                saved,
            });
        }
    }
    eprintln!(
        "fuzz {target}: seed {seed:#x}, {total} cases ({accepted} accepted, {rejected} rejected, {} failed) in {:.2} s",
        failures.len(),
        started.elapsed().as_secs_f64()
    );
    for (kind, n) in &kinds {
        eprintln!("  {n:6} x {kind}");
    }
    if !failures.is_empty() {
        let list: Vec<String> = failures
            .iter()
            .take(20)
            .map(|f| {
                format!(
                    "  {}: {}\n    input saved to {}",
                    f.case,
                    f.reason,
                    f.saved.display()
                )
            })
            .collect();
        panic!(
            "fuzz target `{target}` (seed {seed:#x}): {} of {total} cases failed:\n{}",
            failures.len(),
            list.join("\n")
        );
    }
}

/// `cases` mutated inputs named `seed S case I`, from the generator `gen`.
pub fn generated(
    seed: u64,
    cases: usize,
    mut gen: impl FnMut(&mut Rng) -> Vec<u8>,
) -> impl Iterator<Item = (String, Vec<u8>)> {
    let mut rng = Rng::new(seed);
    (0..cases).map(move |i| (format!("seed {seed:#x} case {i}"), gen(&mut rng)))
}

/// The unmutated seeds, then named regression inputs, then `cases` mutations.
pub fn corpus(
    seed: u64,
    cases: usize,
    seeds: &[Vec<u8>],
    regressions: &[(&str, Vec<u8>)],
    gen: impl FnMut(&mut Rng) -> Vec<u8>,
) -> Vec<(String, Vec<u8>)> {
    let mut all: Vec<(String, Vec<u8>)> = seeds
        .iter()
        .enumerate()
        .map(|(i, s)| (format!("unmutated seed {i}"), s.clone()))
        .collect();
    all.extend(
        regressions
            .iter()
            .map(|(name, bytes)| (format!("regression `{name}`"), bytes.clone())),
    );
    all.extend(generated(seed, cases, gen));
    all
}

/// Cases per target: `default`, or `FUZZ_CASES_SCALE` times it (e.g. 10 for a longer local run).
pub fn cases(default: usize) -> usize {
    std::env::var("FUZZ_CASES_SCALE")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .map(|k| ((default as f64) * k).max(1.0) as usize)
        .unwrap_or(default)
}
