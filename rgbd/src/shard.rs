//! Shards: which slice of a job one process does, given explicitly (`--shard I/N`) or
//! read from the scheduler that started it (`--shard auto`).
//!
//! Shards are 1-based on the command line (`1/4` .. `4/4`); a scheduler's 0-based task
//! index `i` is shard `i + 1`. Item `k` (a scene, a pair) belongs to shard `(k mod N) + 1`,
//! so the shards of any `N` cover every item exactly once and each is deterministic.
//!
//! `--shard auto` reads, in this order:
//! - **Slurm job arrays**: shard `SLURM_ARRAY_TASK_ID + 1` (submit `--array=0-(N-1)`,
//!   optionally with `%LIMIT`); `auto` takes N from a full array, `auto/N` is given N,
//!   so that resubmitted tasks (`--array=3,7`) keep their shards;
//! - **Kubernetes Indexed Jobs**: shard `JOB_COMPLETION_INDEX + 1`, whose count the job
//!   does not expose, so it is given: `--shard auto/N`.
//!
//! An explicit `I/N` given inside a Slurm array task that disagrees with the task's own
//! shard is refused, since two sources of truth would silently drop or repeat work.

use std::fmt;

/// Shard `index` of `count` (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    /// 1 ..= `count`.
    pub index: u32,
    /// The number of shards (at least 1).
    pub count: u32,
}

impl Shard {
    /// The whole job in one process.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    /// Whether item `k` (0-based) is this shard's.
    pub fn owns(&self, k: u64) -> bool {
        k % u64::from(self.count) == u64::from(self.index - 1)
    }

    /// File-name part for this shard's outputs, e.g. `shard-02-of-04`.
    pub fn file_stem(&self) -> String {
        let w = self.count.to_string().len().max(2);
        format!("shard-{:0w$}-of-{:0w$}", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What `--shard` said.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShardArg {
    /// `I/N`.
    Explicit(Shard),
    /// `auto` (the count from the scheduler) or `auto/N` (the count given).
    Auto {
        /// `N` of `auto/N`.
        count: Option<u32>,
    },
}

impl std::str::FromStr for ShardArg {
    type Err = ShardParseError;

    /// `I/N` (1 <= I <= N), `auto` or `auto/N`.
    fn from_str(s: &str) -> Result<Self, ShardParseError> {
        let (i, n) = match s.split_once('/') {
            Some((i, n)) => (i.trim(), Some(n.trim())),
            None => (s.trim(), None),
        };
        let count = n
            .map(|n| match n.parse::<u32>() {
                Ok(0) => Err(ShardParseError::NoShards),
                Ok(n) => Ok(n),
                Err(e) => Err(ShardParseError::Count {
                    value: n.to_string(),
                    why: e.to_string(),
                }),
            })
            .transpose()?;
        if i == "auto" {
            return Ok(ShardArg::Auto { count });
        }
        let count = count.ok_or(ShardParseError::Form)?;
        let index: u32 =
            i.parse()
                .map_err(|e: std::num::ParseIntError| ShardParseError::Index {
                    value: i.to_string(),
                    why: e.to_string(),
                })?;
        if index == 0 || index > count {
            return Err(ShardParseError::OutOfRange { index, count });
        }
        Ok(ShardArg::Explicit(Shard { index, count }))
    }
}

/// Why a `--shard` value is not `I/N`, `auto` or `auto/N`.
#[derive(Clone, Debug, thiserror::Error, PartialEq, Eq)]
pub enum ShardParseError {
    /// `N` is not a whole number.
    #[error("shard count {value:?}: {why}")]
    Count {
        /// The text.
        value: String,
        /// What the number parser said.
        why: String,
    },
    /// `N` is 0.
    #[error("the shard count must be at least 1")]
    NoShards,
    /// Neither `I/N` nor `auto`.
    #[error("expected I/N (e.g. 1/4), auto or auto/N")]
    Form,
    /// `I` is not a whole number.
    #[error("shard index {value:?}: {why}")]
    Index {
        /// The text.
        value: String,
        /// What the number parser said.
        why: String,
    },
    /// `I` outside 1 ..= `N`.
    #[error("shard {index}/{count} is out of range: shards are 1/{count} .. {count}/{count}")]
    OutOfRange {
        /// `I`.
        index: u32,
        /// `N`.
        count: u32,
    },
}

/// Why no shard could be decided.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ShardError {
    /// `auto` outside any scheduler.
    #[error(
        "--shard auto: neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set; give --shard I/N"
    )]
    NoScheduler,
    /// A variable that is not a number, or missing beside its partner.
    #[error("--shard auto: {0}")]
    Environment(String),
    /// An explicit shard that the scheduler's disagrees with.
    #[error(
        "--shard {explicit} disagrees with this Slurm array task's shard {scheduler} ({detail}); give --shard auto, or unset SLURM_ARRAY_TASK_ID"
    )]
    Conflict {
        /// What `--shard` said.
        explicit: Shard,
        /// What the environment says.
        scheduler: Shard,
        /// The variables.
        detail: String,
    },
}

/// A Slurm array task, as its environment describes it.
struct SlurmTask {
    id: u64,
    min: u64,
    max: u64,
    count: Option<u64>,
    detail: String,
}

impl SlurmTask {
    /// The count of a full array `0-(N-1)` (every index present), if this is one.
    fn full_count(&self) -> Option<u32> {
        let count = self.count?;
        (self.min == 0 && count == self.max + 1)
            .then(|| u32::try_from(count).ok())
            .flatten()
    }
}

/// The Slurm array task this process is, if it is one.
fn slurm(var: &dyn Fn(&str) -> Option<String>) -> Result<Option<SlurmTask>, ShardError> {
    let Some(id) = var("SLURM_ARRAY_TASK_ID") else {
        return Ok(None);
    };
    let parse = |name: &str, v: &str| -> Result<u64, ShardError> {
        v.trim()
            .parse()
            .map_err(|e| ShardError::Environment(format!("{name}={v:?}: {e}")))
    };
    let required = |name: &str| -> Result<u64, ShardError> {
        let v = var(name).ok_or_else(|| {
            ShardError::Environment(format!("SLURM_ARRAY_TASK_ID is set but {name} is not"))
        })?;
        parse(name, &v)
    };
    let id = parse("SLURM_ARRAY_TASK_ID", &id)?;
    let (min, max) = (
        required("SLURM_ARRAY_TASK_MIN")?,
        required("SLURM_ARRAY_TASK_MAX")?,
    );
    let count = var("SLURM_ARRAY_TASK_COUNT")
        .map(|c| parse("SLURM_ARRAY_TASK_COUNT", &c))
        .transpose()?;
    let detail =
        format!("SLURM_ARRAY_TASK_ID={id}, SLURM_ARRAY_TASK_MIN={min}, SLURM_ARRAY_TASK_MAX={max}")
            + &count.map_or(String::new(), |c| format!(", SLURM_ARRAY_TASK_COUNT={c}"));
    if id < min || id > max || id >= u64::from(u32::MAX) {
        return Err(ShardError::Environment(format!(
            "the task index is out of the array's range ({detail})"
        )));
    }
    Ok(Some(SlurmTask {
        id,
        min,
        max,
        count,
        detail,
    }))
}

/// The shard this process does: `arg` resolved against the environment `var` (pass
/// `|k| std::env::var(k).ok()`). No `--shard` is the whole job.
///
/// A task's shard is its array index plus one (`--array=0-(N-1)`): `auto` takes N
/// from a full array (every index 0 .. N-1 submitted at once), `auto/N` takes it as
/// given, so that a resubmission of some tasks (`--array=3,7`) does the same shards.
pub fn resolve(
    arg: Option<ShardArg>,
    var: &dyn Fn(&str) -> Option<String>,
) -> Result<Shard, ShardError> {
    match arg {
        None => Ok(Shard::ALL),
        Some(ShardArg::Explicit(explicit)) => match slurm(var)? {
            Some(task)
                if task.id + 1 != u64::from(explicit.index)
                    || task.full_count().is_some_and(|n| n != explicit.count) =>
            {
                Err(ShardError::Conflict {
                    explicit,
                    scheduler: Shard {
                        index: task.id as u32 + 1,
                        count: task.full_count().unwrap_or(explicit.count),
                    },
                    detail: task.detail,
                })
            }
            _ => Ok(explicit),
        },
        Some(ShardArg::Auto { count }) => {
            if let Some(task) = slurm(var)? {
                let count = match (count, task.full_count()) {
                    (Some(n), Some(full)) if n != full => {
                        return Err(ShardError::Environment(format!(
                            "--shard auto/{n} disagrees with the Slurm array's {full} tasks ({})",
                            task.detail
                        )));
                    }
                    (Some(n), _) => n,
                    (None, Some(full)) => full,
                    (None, None) if task.count.is_none() => {
                        return Err(ShardError::Environment(format!(
                            "SLURM_ARRAY_TASK_COUNT is not set ({}), so the array's size is not known; give the shard count: --shard auto/N",
                            task.detail
                        )));
                    }
                    (None, None) => {
                        return Err(ShardError::Environment(format!(
                            "the Slurm array is not a full range 0-(N-1) ({}), so its size is not the shard count; give it: --shard auto/N (resubmitted tasks keep their index)",
                            task.detail
                        )));
                    }
                };
                if task.id >= u64::from(count) {
                    return Err(ShardError::Environment(format!(
                        "array index {} is out of range for {count} shards (indices 0-{}; {})",
                        task.id,
                        count - 1,
                        task.detail
                    )));
                }
                return Ok(Shard {
                    index: task.id as u32 + 1,
                    count,
                });
            }
            let Some(index) = var("JOB_COMPLETION_INDEX") else {
                return Err(ShardError::NoScheduler);
            };
            let index: u32 = index.trim().parse().map_err(|e| {
                ShardError::Environment(format!("JOB_COMPLETION_INDEX={index:?}: {e}"))
            })?;
            let count = count.ok_or_else(|| {
                ShardError::Environment(format!(
                    "JOB_COMPLETION_INDEX={index} gives this task's index but not the job's completions; give the count: --shard auto/N"
                ))
            })?;
            if index >= count {
                return Err(ShardError::Environment(format!(
                    "JOB_COMPLETION_INDEX={index} is out of range for --shard auto/{count} (0 ..= {})",
                    count - 1
                )));
            }
            Ok(Shard {
                index: index + 1,
                count,
            })
        }
    }
}

/// Whether this process runs inside a Slurm job array (a warning case when no
/// `--shard` is given: every task would do the whole job).
pub fn in_slurm_array(var: &dyn Fn(&str) -> Option<String>) -> bool {
    var("SLURM_ARRAY_TASK_ID").is_some()
}

/// The warning for a Slurm array task started without `--shard` (`arg` is `None`):
/// every task would do all of `work` ("every scene", "every pair"). `None` otherwise.
pub fn unsharded_array_warning(
    arg: Option<ShardArg>,
    var: &dyn Fn(&str) -> Option<String>,
    work: &str,
) -> Option<String> {
    (arg.is_none() && in_slurm_array(var)).then(|| {
        format!(
            "this is a Slurm array task but no --shard was given: it does {work} (give --shard auto to split them)"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> + use<> {
        let pairs: Vec<(String, String)> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k: &str| pairs.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone())
    }

    fn slurm_task(id: u32, min: u32, max: u32) -> impl Fn(&str) -> Option<String> {
        let (id, min, max, count) = (
            id.to_string(),
            min.to_string(),
            max.to_string(),
            (max - min + 1).to_string(),
        );
        env(&[
            ("SLURM_ARRAY_TASK_ID", &id),
            ("SLURM_ARRAY_TASK_MIN", &min),
            ("SLURM_ARRAY_TASK_MAX", &max),
            ("SLURM_ARRAY_TASK_COUNT", &count),
        ])
    }

    #[test]
    fn parses_explicit_and_auto_and_refuses_out_of_range() {
        assert_eq!(
            "2/4".parse::<ShardArg>(),
            Ok(ShardArg::Explicit(Shard { index: 2, count: 4 }))
        );
        assert_eq!(
            "auto".parse::<ShardArg>(),
            Ok(ShardArg::Auto { count: None })
        );
        assert_eq!(
            "auto/8".parse::<ShardArg>(),
            Ok(ShardArg::Auto { count: Some(8) })
        );
        for bad in ["0/4", "5/4", "1/0", "3", "a/4", "auto/0", "1/-2"] {
            assert!(bad.parse::<ShardArg>().is_err(), "{bad}");
        }
        assert_eq!(
            "5/4".parse::<ShardArg>().unwrap_err().to_string(),
            "shard 5/4 is out of range: shards are 1/4 .. 4/4"
        );
        assert_eq!("auto/0".parse::<ShardArg>(), Err(ShardParseError::NoShards));
    }

    #[test]
    fn shards_cover_every_item_once() {
        for count in 1..6u32 {
            for k in 0..40u64 {
                let owners = (1..=count)
                    .filter(|&index| Shard { index, count }.owns(k))
                    .count();
                assert_eq!(owners, 1, "item {k} of {count} shards");
            }
        }
        assert_eq!(Shard { index: 2, count: 4 }.file_stem(), "shard-02-of-04");
        assert_eq!(
            Shard {
                index: 7,
                count: 120
            }
            .file_stem(),
            "shard-007-of-120"
        );
    }

    #[test]
    fn auto_reads_slurm_arrays_and_resubmitted_tasks() {
        let s = resolve(Some(ShardArg::Auto { count: None }), &slurm_task(0, 0, 3)).unwrap();
        assert_eq!(s, Shard { index: 1, count: 4 });
        let s = resolve(Some(ShardArg::Auto { count: None }), &slurm_task(3, 0, 3)).unwrap();
        assert_eq!(s, Shard { index: 4, count: 4 });
        // A given count must agree with a full array.
        assert!(
            resolve(
                Some(ShardArg::Auto { count: Some(4) }),
                &slurm_task(1, 0, 3)
            )
            .is_ok()
        );
        let e = resolve(
            Some(ShardArg::Auto { count: Some(5) }),
            &slurm_task(1, 0, 3),
        );
        assert!(e.unwrap_err().to_string().contains("disagrees"));
        // A resubmission of tasks 3 and 7 of 8 (`--array=3,7`): only auto/N knows N.
        let resubmitted = env(&[
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_MIN", "3"),
            ("SLURM_ARRAY_TASK_MAX", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
        ]);
        assert_eq!(
            resolve(Some(ShardArg::Auto { count: Some(8) }), &resubmitted),
            Ok(Shard { index: 8, count: 8 })
        );
        let e = resolve(Some(ShardArg::Auto { count: None }), &resubmitted).unwrap_err();
        assert!(e.to_string().contains("--shard auto/N"), "{e}");
        let e = resolve(Some(ShardArg::Auto { count: Some(6) }), &resubmitted).unwrap_err();
        assert!(e.to_string().contains("out of range for 6 shards"), "{e}");
        // An array that starts at 1 is not a full 0-based one either.
        let e = resolve(Some(ShardArg::Auto { count: None }), &slurm_task(1, 1, 4)).unwrap_err();
        assert!(e.to_string().contains("not a full range"), "{e}");
        // Without SLURM_ARRAY_TASK_COUNT the message says so, not "not a full range".
        let no_count = env(&[
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ]);
        let e = resolve(Some(ShardArg::Auto { count: None }), &no_count).unwrap_err();
        assert!(
            e.to_string().contains("SLURM_ARRAY_TASK_COUNT is not set"),
            "{e}"
        );
        assert_eq!(
            resolve(Some(ShardArg::Auto { count: Some(4) }), &no_count),
            Ok(Shard { index: 2, count: 4 })
        );
    }

    #[test]
    fn auto_refuses_broken_variables() {
        let missing = env(&[("SLURM_ARRAY_TASK_ID", "2")]);
        let e = resolve(Some(ShardArg::Auto { count: None }), &missing).unwrap_err();
        assert!(e.to_string().contains("SLURM_ARRAY_TASK_MIN"), "{e}");
        let garbage = env(&[
            ("SLURM_ARRAY_TASK_ID", "two"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ]);
        let e = resolve(Some(ShardArg::Auto { count: None }), &garbage).unwrap_err();
        assert!(e.to_string().contains("SLURM_ARRAY_TASK_ID=\"two\""), "{e}");
        let outside = env(&[
            ("SLURM_ARRAY_TASK_ID", "9"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ]);
        let e = resolve(Some(ShardArg::Auto { count: Some(4) }), &outside).unwrap_err();
        assert!(e.to_string().contains("out of the array's range"), "{e}");
    }

    #[test]
    fn auto_reads_kubernetes_indexed_jobs_with_a_given_count() {
        let k8s = env(&[("JOB_COMPLETION_INDEX", "3")]);
        assert_eq!(
            resolve(Some(ShardArg::Auto { count: Some(4) }), &k8s),
            Ok(Shard { index: 4, count: 4 })
        );
        let e = resolve(Some(ShardArg::Auto { count: None }), &k8s).unwrap_err();
        assert!(e.to_string().contains("--shard auto/N"), "{e}");
        let e = resolve(Some(ShardArg::Auto { count: Some(3) }), &k8s).unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
    }

    #[test]
    fn auto_without_a_scheduler_and_conflicts_are_errors() {
        let none = env(&[]);
        assert_eq!(
            resolve(Some(ShardArg::Auto { count: None }), &none),
            Err(ShardError::NoScheduler)
        );
        assert_eq!(resolve(None, &none), Ok(Shard::ALL));
        let explicit = |index, count| Some(ShardArg::Explicit(Shard { index, count }));
        assert_eq!(
            resolve(explicit(2, 4), &none),
            Ok(Shard { index: 2, count: 4 })
        );
        // Inside an array task, an explicit shard must be the task's own.
        assert_eq!(
            resolve(explicit(2, 4), &slurm_task(1, 0, 3)),
            Ok(Shard { index: 2, count: 4 })
        );
        let e = resolve(explicit(1, 4), &slurm_task(1, 0, 3)).unwrap_err();
        assert!(
            matches!(
                e,
                ShardError::Conflict {
                    scheduler: Shard { index: 2, count: 4 },
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("--shard 1/4 disagrees"), "{e}");
        assert!(in_slurm_array(&slurm_task(1, 0, 3)) && !in_slurm_array(&none));
        assert_eq!(
            unsharded_array_warning(None, &slurm_task(1, 0, 3), "every pair").as_deref(),
            Some(
                "this is a Slurm array task but no --shard was given: it does every pair (give --shard auto to split them)"
            )
        );
        assert_eq!(
            unsharded_array_warning(
                Some(ShardArg::Auto { count: None }),
                &slurm_task(1, 0, 3),
                "x"
            ),
            None
        );
        assert_eq!(unsharded_array_warning(None, &none, "x"), None);
    }
}
