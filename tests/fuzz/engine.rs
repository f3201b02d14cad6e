//! The fuzzing engine: mutations of seed files, the harness that runs a target within
//! its budget and saves panicking inputs, and the fixtures the targets share.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Replacements for number tokens and insertions: the values that break parsers.
pub(crate) const TOKENS: [&str; 24] = [
    "nan",
    "-nan",
    "inf",
    "-1",
    "0",
    "-0",
    "1e400",
    "-1e400",
    "18446744073709551616",
    "4294967296",
    "\n",
    " ",
    ",",
    "{",
    "}",
    "[",
    "]",
    "\"",
    ":",
    "../",
    "#",
    "\t",
    "\u{feff}",
    "é",
];
/// Bytes a mutation sets.
pub(crate) const BYTES: [u8; 12] = [
    0, 0xff, b'-', b'.', b'\n', b' ', b'9', b'e', b'"', b',', 0x7f, 0x80,
];

/// A mutation of `seeds` (or random bytes), from `rng`.
pub(crate) fn input(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if seeds.is_empty() || rng.random_bool(0.08) {
        let n = rng.random_range(0..96);
        return (0..n).map(|_| rng.random()).collect();
    }
    let mut b = seeds[rng.random_range(0..seeds.len())].clone();
    for _ in 0..rng.random_range(1..=6) {
        let at = |rng: &mut ChaCha8Rng, b: &Vec<u8>| rng.random_range(0..=b.len());
        match rng.random_range(0..9) {
            0 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] = BYTES[rng.random_range(0..BYTES.len())];
            }
            2 => {
                let i = at(rng, &b);
                let j = (i + rng.random_range(0..16)).min(b.len());
                b.drain(i..j);
            }
            3 => {
                let i = at(rng, &b);
                let j = (i + rng.random_range(0..32)).min(b.len());
                let copy = b[i..j].to_vec();
                let k = at(rng, &b);
                b.splice(k..k, copy);
            }
            4 => {
                let i = at(rng, &b);
                b.truncate(i);
            }
            5 => {
                let t = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                let k = at(rng, &b);
                b.splice(k..k, t.iter().copied());
            }
            6 | 7 => {
                // Replace the number at or after a random place.
                let start = at(rng, &b);
                let Some(i) = (start..b.len()).find(|&i| b[i].is_ascii_digit()) else {
                    continue;
                };
                let is_num = |c: u8| c.is_ascii_digit() || matches!(c, b'.' | b'e' | b'-' | b'+');
                let mut lo = i;
                while lo > 0 && is_num(b[lo - 1]) {
                    lo -= 1;
                }
                let hi = (i..b.len()).find(|&k| !is_num(b[k])).unwrap_or(b.len());
                let t = TOKENS[rng.random_range(0..10)].as_bytes();
                b.splice(lo..hi, t.iter().copied());
            }
            _ => {
                let other = &seeds[rng.random_range(0..seeds.len())];
                let i = rng.random_range(0..=other.len());
                let j = (i + rng.random_range(0..64)).min(other.len());
                let k = at(rng, &b);
                b.splice(k..k, other[i..j].iter().copied());
            }
        }
    }
    b
}

thread_local! {
    /// The message of the last panic on this thread (the hook prints nothing: caught
    /// panics inside readers are expected, and backtraces would slow fuzzing down).
    static LAST_PANIC: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
    /// Whether this thread is inside a reader under test.
    static IN_READER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

pub(crate) fn quiet_panics() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_READER.with(|r| r.get()) {
                return default(info);
            }
            let at = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            let message = info
                .payload()
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| info.payload().downcast_ref::<String>().cloned())
                .unwrap_or_default();
            LAST_PANIC.with(|p| *p.borrow_mut() = format!("{message}{at}"));
        }));
    });
}

/// Runs `run` on the regression inputs of `name`, then on generated inputs for the
/// budget; `run` returns whether the reader accepted the input.
pub(crate) fn fuzz(name: &str, seeds: Vec<Vec<u8>>, mut run: impl FnMut(&[u8]) -> bool) {
    let seconds = std::env::var("F2M_FUZZ_SECONDS").ok().map(|s| {
        s.parse::<u64>()
            .unwrap_or_else(|e| panic!("F2M_FUZZ_SECONDS={s:?}: {e}"))
    });
    let (max_cases, budget) = match seconds {
        Some(s) => (usize::MAX, Duration::from_secs(s)),
        None => (10_000, Duration::from_secs(60)),
    };
    let regressions = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz-regressions")
        .join(name);
    let mut replay: Vec<(String, Vec<u8>)> = std::fs::read_dir(&regressions)
        .into_iter()
        .flatten()
        .map(|e| {
            let p = e.unwrap().path();
            (p.display().to_string(), std::fs::read(&p).unwrap())
        })
        .collect();
    replay.sort();
    let mut seed_bytes = [0u8; 32];
    for (k, c) in name.bytes().enumerate() {
        seed_bytes[k % 32] ^= c;
    }
    let mut rng = ChaCha8Rng::from_seed(seed_bytes);
    quiet_panics();
    let t0 = Instant::now();
    let (mut cases, mut refused) = (0usize, 0usize);
    let trace = std::env::var_os("F2M_FUZZ_TRACE").is_some();
    let crashes = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/fuzz-crashes")
        .join(name);
    let mut check = |label: &str, bytes: &[u8], refused: &mut usize| {
        if trace {
            // What a process killed from outside (memory, time) was reading.
            std::fs::create_dir_all(&crashes).unwrap();
            std::fs::write(crashes.join("current.bin"), bytes).unwrap();
        }
        IN_READER.with(|r| r.set(true));
        let outcome = catch_unwind(AssertUnwindSafe(|| run(bytes)));
        IN_READER.with(|r| r.set(false));
        match outcome {
            Ok(accepted) => *refused += usize::from(!accepted),
            Err(_) => {
                std::fs::create_dir_all(&crashes).unwrap();
                let p = crashes.join(format!("{label}.bin"));
                std::fs::write(&p, bytes).unwrap();
                let why = LAST_PANIC.with(|m| m.borrow().clone());
                panic!(
                    "fuzz {name}: input {label} panicked ({why}); it is saved as {} (copy it into {} to keep it)",
                    p.display(),
                    regressions.display()
                );
            }
        }
    };
    for (k, s) in seeds.iter().enumerate() {
        let before = refused;
        check(&format!("seed-{k}"), s, &mut refused);
        assert_eq!(refused, before, "fuzz {name}: seed {k} is refused");
    }
    for (label, bytes) in &replay {
        check(label, bytes, &mut refused);
    }
    while cases < max_cases && t0.elapsed() < budget {
        let bytes = input(&mut rng, &seeds);
        check(&format!("case-{cases}"), &bytes, &mut refused);
        cases += 1;
    }
    eprintln!(
        "fuzz {name}: {cases} inputs in {:.1} s ({refused} refused, {} regression inputs, 0 panics)",
        t0.elapsed().as_secs_f64(),
        replay.len()
    );
    assert!(
        cases >= 1000.min(max_cases),
        "fuzz {name}: only {cases} inputs ran"
    );
}

/// Splits an input into a selector (its first byte) and the rest.
pub(crate) fn select(bytes: &[u8], n: usize) -> (usize, &[u8]) {
    match bytes.split_first() {
        Some((s, rest)) => (*s as usize % n, rest),
        None => (0, bytes),
    }
}

/// `files` as seeds for a selector target: one seed per file, selector byte first.
pub(crate) fn selector_seeds(files: &[&[u8]]) -> Vec<Vec<u8>> {
    files
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let mut v = vec![k as u8];
            v.extend_from_slice(f);
            v
        })
        .collect()
}

pub(crate) fn write(path: &Path, bytes: &[u8]) {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).unwrap();
    }
    std::fs::write(path, bytes).unwrap();
}

/// Two 8x6 frames of the synthetic room, and their poses.
pub(crate) fn frames() -> Vec<rgbd::RgbdFrame> {
    let k = rgbd::Intrinsics::PRIMESENSE_640X480.resized(8, 6);
    (0..2)
        .map(|i| rgbd::synthetic::room_frame(i, &k, 3.0))
        .collect()
}

pub(crate) fn pose_rows(p: &rgbd::Pose) -> String {
    let m = p.matrix();
    (0..4)
        .map(|r| {
            (0..4)
                .map(|c| format!("{:.9}", m[(r, c)]))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Opens a sequence and reads every pose and the first frame.
pub(crate) fn exercise(seq: rgbd::Result<rgbd::Sequence>) -> bool {
    match seq {
        Ok(s) => {
            let _ = s.poses();
            s.load(0).is_ok()
        }
        Err(_) => false,
    }
}

/// Opens a sequence and reads every pose (its frames are not the size its
/// intrinsics file states).
pub(crate) fn exercise_poses(seq: rgbd::Result<rgbd::Sequence>) -> bool {
    seq.map(|s| s.poses()).is_ok()
}
