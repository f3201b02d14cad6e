//! Command-line numbers (feature `cli`): the value parsers the toolkit's binaries share,
//! which refuse an out-of-range number when the command line is parsed (so that no
//! value reaches an `assert!` or a silent no-op), and [`audit_numeric_flags`], the
//! check each binary's tests run over its whole `clap` command.

use clap::error::ErrorKind;

/// Why a command-line value was refused (clap prints it after the flag's name).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ArgError {
    /// The text is not a number of the expected kind.
    #[error("{value:?}: {why}")]
    NotANumber {
        /// The text given.
        value: String,
        /// What the number parser said.
        why: String,
    },
    /// A number outside what the flag takes.
    #[error("{value} is {expected}")]
    OutOfRange {
        /// The number given.
        value: String,
        /// What the flag takes, as a phrase (`not a fraction in [0, 1]`).
        expected: String,
    },
    /// Not two comma-separated values.
    #[error("{0:?}: expected two comma-separated numbers")]
    NotAPair(String),
    /// A range whose low end is above its high end.
    #[error("{value:?}: the range's low end {lo} is above its high end {hi}")]
    Reversed {
        /// The text given.
        value: String,
        /// Its low end.
        lo: f64,
        /// Its high end.
        hi: f64,
    },
}

/// `s` read as a `T`, or [`ArgError::NotANumber`].
fn number<T: std::str::FromStr>(s: &str) -> Result<T, ArgError>
where
    T::Err: std::fmt::Display,
{
    s.trim().parse::<T>().map_err(|e| ArgError::NotANumber {
        value: s.to_string(),
        why: e.to_string(),
    })
}

/// `x` when `ok(x)`, else [`ArgError::OutOfRange`] saying `expected`.
fn within<T: std::fmt::Display>(
    x: T,
    ok: impl FnOnce(&T) -> bool,
    expected: impl FnOnce() -> String,
) -> Result<T, ArgError> {
    if ok(&x) {
        Ok(x)
    } else {
        Err(ArgError::OutOfRange {
            value: x.to_string(),
            expected: expected(),
        })
    }
}

/// A whole number of at least `N` (counts and sizes).
pub fn at_least<const N: usize>(s: &str) -> Result<usize, ArgError> {
    within(
        number(s)?,
        |n| *n >= N,
        || format!("too small: at least {N}"),
    )
}

/// A finite number of 0 or more (noise magnitudes, thresholds that may be off).
pub fn non_negative_finite(s: &str) -> Result<f64, ArgError> {
    within(
        number(s)?,
        |x: &f64| x.is_finite() && *x >= 0.0,
        || "not a finite number of 0 or more".into(),
    )
}

/// A positive, finite number (rates, factors, lengths, time limits).
pub fn positive_finite(s: &str) -> Result<f64, ArgError> {
    within(
        number(s)?,
        |x: &f64| x.is_finite() && *x > 0.0,
        || "not a positive, finite number".into(),
    )
}

/// A fraction in [0, 1] (overlaps, probabilities).
pub fn fraction(s: &str) -> Result<f64, ArgError> {
    within(
        number(s)?,
        |x| (0.0..=1.0).contains(x),
        || "not a fraction in [0, 1]".into(),
    )
}

/// A fraction in [0, 1) (thresholds a value must exceed, such as overlaps).
pub fn fraction_below_one(s: &str) -> Result<f64, ArgError> {
    within(
        number(s)?,
        |x| (0.0..1.0).contains(x),
        || "not in [0, 1): a value must be able to exceed it".into(),
    )
}

/// Two comma-separated values, each read by `one` (`60,30`).
pub fn pair<T>(s: &str, one: impl Fn(&str) -> Result<T, ArgError>) -> Result<[T; 2], ArgError> {
    let parts: Vec<&str> = s.split(',').collect();
    let [a, b] = parts[..] else {
        return Err(ArgError::NotAPair(s.to_string()));
    };
    Ok([one(a)?, one(b)?])
}

/// Two comma-separated whole numbers of 0 or more (`60,30`).
pub fn whole_pair(s: &str) -> Result<[u32; 2], ArgError> {
    pair(s, number::<u32>)
}

/// A range `lo,hi` of positive finite numbers with `lo <= hi` (`0.3,1.2`).
pub fn positive_range(s: &str) -> Result<[f64; 2], ArgError> {
    let [lo, hi] = pair(s, positive_finite)?;
    if lo > hi {
        return Err(ArgError::Reversed {
            value: s.to_string(),
            lo,
            hi,
        });
    }
    Ok([lo, hi])
}

/// What a numeric flag may legitimately take beyond positive finite values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accepts {
    /// 0 is meaningful (a seed, a first index, a threshold that is off at 0).
    Zero,
}

/// What [`audit_numeric_flags`] found.
#[derive(Debug, Default)]
pub struct Audit {
    /// Every flag that reads a number, as `subcommand --flag`.
    pub numeric: Vec<String>,
    /// Every value a flag accepted that it must refuse, and allowances that are stale.
    pub problems: Vec<String>,
}

/// Values no number flag may take: not a number, infinite, past `f64`.
const NEVER: [&str; 5] = ["nan", "NaN", "inf", "-inf", "1e400"];
/// Values only a flag allowed [`Accepts::Zero`] may take.
const ZERO: [&str; 2] = ["0", "-0"];
/// Values no flag of the toolkit takes (all its numbers are counts, sizes, rates).
const NEGATIVE: [&str; 2] = ["-1", "-0.5"];
/// Values a number flag takes when it is well formed (one of them must be accepted).
const WELL_FORMED: [&str; 6] = ["1", "2", "10", "0.5", "1,1", "0.3,1.2"];

/// Walks every flag of `cmd` and its subcommands that takes a value, finds those
/// that read numbers (they refuse `abc` and accept one of a few well-formed
/// numbers), and checks that each refuses NaN, infinities, overflow and negative
/// numbers, and 0 unless `allow` lists it (`("train --seed", Accepts::Zero)`); for
/// a flag that reads two numbers (`1,1`), each of its two places is checked. Only
/// parsing runs: nothing is executed.
pub fn audit_numeric_flags(cmd: &clap::Command, allow: &[(&str, Accepts)]) -> Audit {
    let mut audit = Audit::default();
    let mut used = vec![false; allow.len()];
    let mut stack = vec![(Vec::<String>::new(), cmd.clone())];
    while let Some((path, sub)) = stack.pop() {
        for s in sub.get_subcommands() {
            let mut p = path.clone();
            p.push(s.get_name().to_string());
            stack.push((p, s.clone()));
        }
        for arg in sub.get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            if !arg.get_action().takes_values() || !arg.get_possible_values().is_empty() {
                continue;
            }
            let accepts = |value: &str| {
                let mut argv = vec![cmd.get_name().to_string()];
                argv.extend(path.iter().cloned());
                argv.push(format!("--{long}={value}"));
                !matches!(
                    cmd.clone().try_get_matches_from(argv),
                    Err(e) if matches!(e.kind(), ErrorKind::ValueValidation | ErrorKind::InvalidValue)
                )
            };
            if accepts("abc") || !WELL_FORMED.iter().any(|v| accepts(v)) {
                continue;
            }
            let name = if path.is_empty() {
                format!("--{long}")
            } else {
                format!("{} --{long}", path.join(" "))
            };
            let zero_ok = allow.iter().enumerate().any(|(k, (n, a))| {
                let hit = *n == name && *a == Accepts::Zero;
                used[k] |= hit;
                hit
            });
            let two = accepts("1,1") && !accepts("1");
            let forms = |v: &str| -> Vec<String> {
                if two {
                    vec![format!("{v},1"), format!("1,{v}")]
                } else {
                    vec![v.to_string()]
                }
            };
            let mut refuse = |values: &[&str], why: &str| {
                for v in values.iter().flat_map(|v| forms(v)) {
                    if accepts(&v) {
                        audit
                            .problems
                            .push(format!("{name}={v} is accepted ({why})"));
                    }
                }
            };
            refuse(&NEVER, "not a finite number");
            refuse(&NEGATIVE, "negative");
            if !zero_ok {
                refuse(&ZERO, "0, and the flag is not allowed 0");
            }
            audit.numeric.push(name);
        }
    }
    for (k, (n, _)) in allow.iter().enumerate() {
        if !used[k] {
            audit.problems.push(format!(
                "{n}: allowed 0, but it is not a number flag of this command"
            ));
        }
    }
    audit.numeric.sort();
    audit
}

/// What [`probe_parser`] ran and found.
#[derive(Debug, Default)]
pub struct Probe {
    /// Every (sub)command probed, as `subcommand path`.
    pub commands: Vec<String>,
    /// Command lines parsed.
    pub runs: usize,
    /// Every command line that did not end in a clean usage error.
    pub problems: Vec<String>,
}

/// Values that have broken hand-written parsers elsewhere: empty, signs, non-finite,
/// overflow, separators alone, non-ASCII digits and letters, a byte-order mark.
pub const HOSTILE_VALUES: [&str; 14] = [
    "",
    "-1",
    "0",
    "nan",
    "-inf",
    "1e400",
    "18446744073709551616",
    ",",
    "1,",
    "1/0",
    "auto/0",
    "\u{663}",
    "é,é",
    "\u{feff}1",
];

/// Parses, with a binary's own `clap` command `cmd`, every value-taking `--flag` of every
/// subcommand, once per [`HOSTILE_VALUES`] entry, each followed by an argument no command
/// takes (so that the command line can only be a usage error, as in the binary, where
/// nothing would run). Each must end in a usage error (exit code 2) that renders an
/// `error:` line, never a panic in a value parser.
///
/// In process rather than by running the binary hundreds of times: the learning binaries
/// link libtorch, whose loading costs about a second per process start.
pub fn probe_parser(cmd: &clap::Command) -> Probe {
    let mut root = cmd.clone();
    // Propagates global flags to the subcommands, as parsing does.
    root.build();
    let mut probe = Probe::default();
    let mut stack = vec![(Vec::<String>::new(), root.clone())];
    while let Some((path, sub)) = stack.pop() {
        for s in sub.get_subcommands().filter(|s| s.get_name() != "help") {
            let mut p = path.clone();
            p.push(s.get_name().to_string());
            stack.push((p, s.clone()));
        }
        let flags = sub
            .get_arguments()
            .filter(|a| a.get_action().takes_values())
            .filter_map(|a| a.get_long());
        for flag in flags {
            for value in HOSTILE_VALUES {
                let mut argv = vec![root.get_name().to_string()];
                argv.extend(path.iter().cloned());
                argv.push(format!("--{flag}={value}"));
                argv.push("--no-such-flag-f2m-probe".to_string());
                probe.runs += 1;
                let parsed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    root.clone().try_get_matches_from(&argv)
                }));
                let problem = match parsed {
                    Err(_) => Some("panicked".to_string()),
                    Ok(Ok(_)) => Some("parsed without an error".to_string()),
                    Ok(Err(e)) => {
                        let text = e.render().to_string();
                        (e.exit_code() != 2 || !text.contains("error:")).then(|| {
                            format!(
                                "exit code {}: {}",
                                e.exit_code(),
                                text.lines().next().unwrap_or("")
                            )
                        })
                    }
                };
                if let Some(problem) = problem {
                    probe
                        .problems
                        .push(format!("{} --{flag}={value:?}: {problem}", path.join(" ")));
                }
            }
        }
        probe.commands.push(path.join(" "));
    }
    probe.commands.sort();
    probe
}

/// Starts `command` (output discarded) and SIGKILLs it `after` once `ready()` holds
/// (checked every 2 ms from the start); returns whether it was killed (false: it
/// finished first). For the tests that kill a long writer at chosen points and check
/// that a rerun ends with the bytes of an uninterrupted run: `ready` can wait for the
/// run to make progress (a record line written) so that every kill interrupts work.
pub fn kill_when(
    mut command: std::process::Command,
    ready: impl Fn() -> bool,
    after: std::time::Duration,
) -> std::io::Result<bool> {
    use std::process::Stdio;
    let mut child = command
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let mut since: Option<std::time::Instant> = None;
    loop {
        if child.try_wait()?.is_some() {
            return Ok(false);
        }
        match since {
            None if ready() => since = Some(std::time::Instant::now()),
            Some(t) if t.elapsed() >= after => {
                child.kill()?;
                child.wait()?;
                return Ok(true);
            }
            _ => {}
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{Arg, Command};

    fn toy() -> Command {
        Command::new("toy")
            .arg(Arg::new("name").long("name"))
            .arg(Arg::new("count").long("count").value_parser(at_least::<1>))
            .arg(Arg::new("rate").long("rate").value_parser(positive_finite))
            .arg(
                Arg::new("loose")
                    .long("loose")
                    .value_parser(clap::value_parser!(f64)),
            )
            .arg(
                Arg::new("seed")
                    .long("seed")
                    .value_parser(clap::value_parser!(u64)),
            )
            .subcommand(
                Command::new("run")
                    .arg(
                        Arg::new("size")
                            .long("size")
                            .required(true)
                            .value_parser(positive_range),
                    )
                    .arg(Arg::new("grid").long("grid").value_parser(whole_pair)),
            )
    }

    #[test]
    fn the_audit_finds_number_flags_and_the_values_they_wrongly_accept() {
        let audit = audit_numeric_flags(
            &toy(),
            &[("--seed", Accepts::Zero), ("--gone", Accepts::Zero)],
        );
        assert_eq!(
            audit.numeric,
            [
                "--count",
                "--loose",
                "--rate",
                "--seed",
                "run --grid",
                "run --size"
            ]
        );
        let p = audit.problems.join("\n");
        // A bare f64 takes NaN, infinities and negatives; u32 pairs take 0 in each place.
        for expected in [
            "--loose=nan",
            "--loose=inf",
            "--loose=-1",
            "--loose=0",
            "run --grid=0,1",
            "run --grid=1,0",
        ] {
            assert!(
                p.contains(&format!("{expected} is accepted")),
                "{expected}: {p}"
            );
        }
        assert!(p.contains("--gone: allowed 0"), "{p}");
        // The validated flags, the string flag and the allowed seed raise nothing.
        for quiet in ["--count", "--rate", "--name", "--seed", "run --size"] {
            assert!(!p.contains(&format!("{quiet}=")), "{quiet}: {p}");
        }
        // --loose: 5 non-finite, 2 negative, 2 zero; --grid: 0 in each place; the stale allowance.
        assert_eq!(audit.problems.len(), 9 + 2 + 1, "{p}");
    }

    #[test]
    fn the_probe_walks_every_command_and_finds_a_panicking_parser() {
        let calm = probe_parser(&toy());
        assert!(calm.problems.is_empty(), "{}", calm.problems.join("\n"));
        assert_eq!(calm.commands, ["", "run"]);
        // 5 flags at the root, 2 under run, each with every hostile value.
        assert_eq!(calm.runs, 7 * HOSTILE_VALUES.len());
        let touchy = toy().subcommand(
            Command::new("sub").arg(Arg::new("ratio").long("ratio").value_parser(
                |v: &str| -> Result<f64, String> {
                    let x: f64 = v.parse().map_err(|e| format!("{e}"))?;
                    assert!(x >= 0.0, "a negative ratio");
                    Ok(x)
                },
            )),
        );
        let found = probe_parser(&touchy);
        let p = found.problems.join("\n");
        // "-1", "-inf" and "nan" reach the assert; the rest are refused by the parse.
        assert_eq!(found.problems.len(), 3, "{p}");
        assert!(p.contains("sub --ratio=\"-1\": panicked"), "{p}");
    }

    #[test]
    fn the_shared_parsers_refuse_what_they_name() {
        assert_eq!(at_least::<2>("2"), Ok(2));
        assert_eq!(
            at_least::<2>("1").unwrap_err().to_string(),
            "1 is too small: at least 2"
        );
        assert_eq!(
            at_least::<2>("x").unwrap_err().to_string(),
            "\"x\": invalid digit found in string"
        );
        assert!(positive_finite("0").is_err() && positive_finite("inf").is_err());
        assert_eq!(non_negative_finite("0"), Ok(0.0));
        assert!(fraction("1.5").is_err() && fraction("nan").is_err());
        assert!(fraction_below_one("1").is_err() && fraction_below_one("0") == Ok(0.0));
        assert_eq!(positive_range("0.3,1.2"), Ok([0.3, 1.2]));
        assert_eq!(
            positive_range("1.2,0.3").unwrap_err().to_string(),
            "\"1.2,0.3\": the range's low end 1.2 is above its high end 0.3"
        );
        assert_eq!(
            positive_range("1").unwrap_err(),
            ArgError::NotAPair("1".into())
        );
        assert_eq!(
            fraction_below_one("1").unwrap_err().to_string(),
            "1 is not in [0, 1): a value must be able to exceed it"
        );
        assert_eq!(whole_pair("60, 30"), Ok([60, 30]));
        assert!(whole_pair("60,-1").is_err());
    }
}
