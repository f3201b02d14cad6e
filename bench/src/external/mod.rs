//! External methods: any program that reads a pair list and writes estimates, so
//! methods of other repositories are measured on exactly our pairs.
//!
//! For each pair the bench writes a folder with the two 128x128 frames
//! (`ref_color.png`, `ref_depth.png`, `src_color.png`, `src_depth.png`; depth 16-bit
//! with 5000 units per metre, 0 = invalid) and `pairs.jsonl`, one line
//! ([`rgbd::exchange::PairLine`]; answers are [`rgbd::exchange::AnswerLine`]s):
//!
//! ```json
//! {"pair_id": "...", "ref_color": "/abs/ref_color.png", "ref_depth": "...",
//!  "src_color": "...", "src_depth": "...", "depth_scale": 5000.0,
//!  "intrinsics": {"fx": ..., "fy": ..., "cx": ..., "cy": ..., "width": 128, "height": 128}}
//! ```
//!
//! It runs the command through `sh -c` with `{pairs}` and `{out}` replaced by the two
//! paths (appended as two arguments when the command names neither), and with
//! `F2M_PAIRS` and `F2M_OUT` set. The program writes one JSON line per pair to `{out}`:
//! `{"pair_id": "...", "est_ref_from_src": [[4 numbers] x 4]}` (row-major, mapping
//! source-camera points into the reference camera, OpenCV axes, metres), or
//! `{"pair_id": "...", "error": "why"}`, optionally with `"seconds"`: the method's own
//! time without process start-up, recorded in the timings. A non-zero exit, a timeout, a missing or
//! unparseable line, or a non-rigid matrix is a recorded failure of that pair only.
//!
//! **Worker programs** (`--external-worker NAME=COMMAND`, [`Invocation::Worker`]) speak
//! the same lines over pipes instead, so that a program that is slow to start (a Python
//! interpreter importing its libraries) starts once per bench worker thread, not once
//! per pair. The command runs through `sh -c` with `F2M_PROTOCOL=worker` set and no
//! paths appended; bench writes one input line per pair to its standard input and
//! waits for one output line on its standard output (flushed after each line), then
//! writes the next. Standard output carries answers only (blank lines are skipped):
//! the program logs to standard error, whose last lines go into failure messages. End
//! of input means the run is over: the program exits, and is killed after 5 s
//! otherwise. A pair that times out, or gets an answer that does not parse or names
//! another pair, is a recorded failure of that pair, and the program is killed and
//! started afresh for the next one. A program found dead before a pair is sent is
//! replaced first; one that dies on a pair is given the pair once more, fresh (it may
//! have died of an earlier pair), and the pair fails only if the fresh one dies too,
//! so a failure never depends on which pairs a thread ran before. The retry shares the
//! pair's timeout. The first pair's time includes the program's start-up.
//!
//! Every program runs in a process group of its own, and a kill (timeout, a worker that
//! misbehaves) reaches the whole group ([`child`]).

mod child;
mod worker;

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use rgbd::exchange::{AnswerLine, PairLine};
use rgbd::{Estimate, FramePair, MethodError, Pose, RegistrationMethod};

use worker::{Failure, WorkerProcess};

/// Depth scale of the frames handed to external programs (0.2 mm steps).
pub const EXTERNAL_DEPTH_SCALE: f64 = 5000.0;

/// How bench starts an external program.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Invocation {
    /// One process per pair, reading `pairs.jsonl` and writing `out.jsonl`.
    PerPair,
    /// One long-lived process per bench worker thread, a line in and a line out per
    /// pair over its standard input and output.
    Worker,
}

/// An external program as a [`RegistrationMethod`].
pub struct ExternalMethod {
    name: String,
    command: String,
    invocation: Invocation,
    timeout: Duration,
    work_dir: PathBuf,
    worker: Option<WorkerProcess>,
}

impl ExternalMethod {
    /// A method running `command` as `invocation` says, with a per-pair `timeout`,
    /// staging files under `work_dir`.
    pub fn new(
        name: &str,
        command: &str,
        invocation: Invocation,
        timeout: Duration,
        work_dir: PathBuf,
    ) -> Self {
        ExternalMethod {
            name: name.into(),
            command: command.into(),
            invocation,
            timeout,
            work_dir,
            worker: None,
        }
    }
}

/// A folder name for a pair id.
pub fn sanitize(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

impl ExternalMethod {
    /// Writes the pair's frames into a fresh folder: the folder and the input line.
    fn stage(&self, pair: &FramePair, pair_id: &str) -> Result<(PathBuf, String), MethodError> {
        static STAGED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = STAGED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = self
            .work_dir
            .join(format!("{}-{n}-{}", std::process::id(), sanitize(pair_id)));
        let line = PairLine::write(&dir, pair_id, pair, EXTERNAL_DEPTH_SCALE).map_err(staging)?;
        Ok((dir, line.to_json()))
    }

    /// One process for this pair: its output line and the wall time.
    fn run_per_pair(
        &self,
        dir: &Path,
        pair_id: &str,
        line: &str,
    ) -> Result<(AnswerLine, Duration), MethodError> {
        let pairs = dir.join("pairs.jsonl");
        rgbd::io::atomic_write_bytes(&pairs, format!("{line}\n").as_bytes()).map_err(staging)?;
        let out = dir.join("out.jsonl");
        let _ = std::fs::remove_file(&out);
        let (p, o) = (pairs.display().to_string(), out.display().to_string());
        let command = if self.command.contains("{pairs}") || self.command.contains("{out}") {
            self.command.replace("{pairs}", &p).replace("{out}", &o)
        } else {
            format!("{} '{p}' '{o}'", self.command)
        };
        let started = Instant::now();
        let (mut process, log) = child::spawn(
            &command,
            &[("F2M_PAIRS", &p), ("F2M_OUT", &o)],
            Stdio::null(),
            Stdio::null(),
        )?;
        let Some(status) = child::wait_for_exit(&mut process, self.timeout)
            .map_err(|e| MethodError::External(e.to_string()))?
        else {
            child::kill(&mut process);
            log::warn!(
                "{}: pair {pair_id} passed the {:.0} s timeout; the program's last log lines: {}",
                self.name,
                self.timeout.as_secs_f64(),
                log.now()
            );
            return Err(MethodError::Timeout(self.timeout));
        };
        if !status.success() {
            return Err(MethodError::External(format!(
                "exit status {status}: {}",
                log.at_end()
            )));
        }
        let text = std::fs::read_to_string(&out)
            .map_err(|e| MethodError::External(format!("no output file {o}: {e}")))?;
        let answer = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .filter_map(|l| serde_json::from_str::<AnswerLine>(l).ok())
            .find(|x| x.pair_id == pair_id)
            .ok_or_else(|| {
                MethodError::External(format!("no parseable output line for pair {pair_id}"))
            })?;
        Ok((answer, started.elapsed()))
    }

    /// The pair through this thread's worker program: its output line and the time of
    /// the exchange. A program found dead is replaced before the pair is sent; one that
    /// dies on the pair gets it once more, fresh, within the same timeout. On any
    /// failure the program is killed, so that the next pair starts a fresh one.
    fn run_worker(
        &mut self,
        pair_id: &str,
        line: &str,
    ) -> Result<(AnswerLine, Duration), MethodError> {
        let started = Instant::now();
        let deadline = started + self.timeout;
        if let Some(w) = &mut self.worker
            && let Some(status) = w.exit_status()
        {
            log::warn!(
                "{}: the worker program exited after its last answer ({status}): {}; starting it again",
                self.name,
                w.log_at_end()
            );
            self.worker = None;
        }
        loop {
            let fresh = self.worker.is_none();
            if fresh {
                self.worker = Some(WorkerProcess::start(&self.command)?);
            }
            let w = self.worker.as_mut().expect("started above");
            let failure = match w.exchange(line, deadline, self.timeout) {
                Ok(answer) => match serde_json::from_str::<AnswerLine>(&answer) {
                    Ok(x) if x.pair_id == pair_id => return Ok((x, started.elapsed())),
                    Ok(x) => MethodError::External(format!(
                        "the worker answered for pair {} when asked for {pair_id}",
                        x.pair_id
                    )),
                    Err(e) => MethodError::External(format!(
                        "no parseable output line for pair {pair_id}: {e}; it answered {}; its last log lines: {}",
                        worker::quoted(&answer),
                        w.log_now()
                    )),
                },
                Err(Failure::Exited(e)) if !fresh => {
                    log::warn!(
                        "{}: the worker program ended on pair {pair_id} ({e}); giving the pair to a fresh one",
                        self.name
                    );
                    self.worker.take().expect("present").kill();
                    continue;
                }
                Err(Failure::Exited(e)) => e,
                Err(Failure::Other(e)) => {
                    if matches!(e, MethodError::Timeout(_)) {
                        log::warn!(
                            "{}: pair {pair_id} passed the {:.0} s timeout; the program's last log lines: {}",
                            self.name,
                            self.timeout.as_secs_f64(),
                            w.log_now()
                        );
                    }
                    e
                }
            };
            self.worker.take().expect("present").kill();
            return Err(failure);
        }
    }
}

fn staging(e: rgbd::Error) -> MethodError {
    MethodError::Other(format!("staging pair files: {e}"))
}

impl RegistrationMethod for ExternalMethod {
    fn name(&self) -> &str {
        &self.name
    }

    fn register(&mut self, pair: &FramePair) -> Result<Estimate, MethodError> {
        let pair_id = format!("{}:{}", pair.ref_frame.id, pair.src_frame.id);
        let (dir, line) = self.stage(pair, &pair_id)?;
        let (answer, elapsed) = match self.invocation {
            Invocation::PerPair => self.run_per_pair(&dir, &pair_id, &line)?,
            Invocation::Worker => self.run_worker(&pair_id, &line)?,
        };
        if let Some(e) = answer.error {
            return Err(MethodError::External(format!("method reported: {e}")));
        }
        let m = answer
            .est_ref_from_src
            .ok_or_else(|| MethodError::External("neither est_ref_from_src nor error".into()))?;
        let pose = Pose::try_from(m)
            .map_err(|e| MethodError::External(format!("est_ref_from_src: {e}")))?;
        // The staged frames are only kept for failed pairs, to inspect.
        let _ = std::fs::remove_dir_all(&dir);
        let mut est = Estimate::new(pose);
        let wall = match self.invocation {
            Invocation::PerPair => "process",
            Invocation::Worker => "exchange",
        };
        est.timings = vec![(wall.into(), elapsed)];
        if let Some(s) = answer.seconds.filter(|s| s.is_finite() && *s >= 0.0) {
            est.timings
                .push(("method".into(), Duration::from_secs_f64(s)));
        }
        Ok(est)
    }
}

/// Writes every pair of `list` into `dir` in the external methods' input format
/// (`dir/<pair>/...` and `dir/pairs.jsonl`), so other programs can run on exactly
/// these pairs in one batch. Returns the pair-list path.
pub fn export_pairs(
    list: &crate::pairs::PairList,
    source: &crate::pairs::PairSource,
    dir: &Path,
    on_pair: &(dyn Fn() + Sync),
) -> rgbd::Result<PathBuf> {
    use rayon::prelude::*;
    let lines = list
        .pairs
        .par_iter()
        .map(|record| {
            let pair = source.load(record)?;
            let mut line = PairLine::write(
                &dir.join(sanitize(&record.pair_id)),
                &record.pair_id,
                &pair,
                EXTERNAL_DEPTH_SCALE,
            )?;
            line.gt_ref_from_src = Some(record.gt_ref_from_src);
            on_pair();
            Ok(line.to_json())
        })
        .collect::<rgbd::Result<Vec<String>>>()?;
    let path = dir.join("pairs.jsonl");
    rgbd::io::atomic_write_bytes(&path, (lines.join("\n") + "\n").as_bytes())?;
    Ok(path)
}
