//! External methods: any program that reads a pair list and writes estimates, so
//! methods of other repositories are measured on exactly our pairs.
//!
//! For each pair the bench writes a folder with the two 128x128 frames
//! (`ref_color.png`, `ref_depth.png`, `src_color.png`, `src_depth.png`; depth 16-bit
//! with 5000 units per metre, 0 = invalid) and `pairs.jsonl`, one line:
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
//! writes the next. End of input means the run is over: the program exits (it is
//! killed after 5 s otherwise). Standard error is the program's log; its last lines go
//! into failure messages. A pair that times out, makes the program exit, or gets an
//! answer that does not parse or names another pair is a recorded failure of that pair,
//! and the program is killed and started afresh for the next one. The first pair's time
//! includes the program's start-up.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use rgbd::{Estimate, FramePair, MethodError, Pose, RegistrationMethod};
use serde::Deserialize;

/// Depth scale of the frames handed to external programs (0.2 mm steps).
pub const EXTERNAL_DEPTH_SCALE: f64 = 5000.0;

/// How long a worker program may take to exit once its input has ended.
const WORKER_EXIT_GRACE: Duration = Duration::from_secs(5);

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

#[derive(Deserialize)]
struct OutputLine {
    pair_id: String,
    #[serde(default)]
    est_ref_from_src: Option<[[f64; 4]; 4]>,
    #[serde(default)]
    error: Option<String>,
    #[serde(default)]
    seconds: Option<f64>,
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

/// Writes the two frames of `pair` into `dir` and returns the pair's input line
/// (the JSON object described in the module doc).
pub fn stage_pair(dir: &Path, pair_id: &str, pair: &FramePair) -> rgbd::Result<serde_json::Value> {
    let mut line = serde_json::json!({
        "pair_id": pair_id,
        "depth_scale": EXTERNAL_DEPTH_SCALE,
        "intrinsics": pair.src_frame.intrinsics,
    });
    for (tag, frame) in [("ref", &pair.ref_frame), ("src", &pair.src_frame)] {
        let color = dir.join(format!("{tag}_color.png"));
        let depth = dir.join(format!("{tag}_depth.png"));
        rgbd::image::write_color(&color, &frame.color)?;
        rgbd::image::write_depth_png(&depth, &frame.depth, EXTERNAL_DEPTH_SCALE)?;
        line[format!("{tag}_color")] = color.display().to_string().into();
        line[format!("{tag}_depth")] = depth.display().to_string().into();
    }
    Ok(line)
}

impl ExternalMethod {
    /// Writes the pair's frames into a fresh folder: the folder and the input line.
    fn stage(&self, pair: &FramePair, pair_id: &str) -> Result<(PathBuf, String), MethodError> {
        static STAGED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = STAGED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = self
            .work_dir
            .join(format!("{}-{n}-{}", std::process::id(), sanitize(pair_id)));
        let line = stage_pair(&dir, pair_id, pair).map_err(staging)?;
        Ok((dir, line.to_string()))
    }

    /// One process for this pair: its output line and the wall time.
    fn run_per_pair(
        &self,
        dir: &Path,
        pair_id: &str,
        line: &str,
    ) -> Result<(String, Duration), MethodError> {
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
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(format!("exec {command}"))
            .env("F2M_PAIRS", &p)
            .env("F2M_OUT", &o)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| MethodError::External(format!("cannot start `{command}`: {e}")))?;
        let status = loop {
            if let Some(status) = child
                .try_wait()
                .map_err(|e| MethodError::External(e.to_string()))?
            {
                break status;
            }
            if started.elapsed() > self.timeout {
                let _ = child.kill();
                let _ = child.wait();
                return Err(MethodError::Timeout(self.timeout));
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        if !status.success() {
            let mut stderr = String::new();
            if let Some(mut e) = child.stderr.take() {
                let _ = e.read_to_string(&mut stderr);
            }
            let tail: String = stderr.lines().rev().take(3).collect::<Vec<_>>().join(" | ");
            return Err(MethodError::External(format!(
                "exit status {status}: {tail}"
            )));
        }
        let text = std::fs::read_to_string(&out)
            .map_err(|e| MethodError::External(format!("no output file {o}: {e}")))?;
        let answer = text
            .lines()
            .filter(|l| !l.trim().is_empty())
            .find(|l| serde_json::from_str::<OutputLine>(l).is_ok_and(|x| x.pair_id == pair_id))
            .ok_or_else(|| {
                MethodError::External(format!("no parseable output line for pair {pair_id}"))
            })?;
        Ok((answer.to_string(), started.elapsed()))
    }

    /// The pair through this thread's worker program (started when there is none): its
    /// output line and the time of the exchange. On any failure the program is killed,
    /// so that the next pair starts a fresh one.
    fn run_worker(&mut self, pair_id: &str, line: &str) -> Result<(String, Duration), MethodError> {
        let started = Instant::now();
        if self.worker.is_none() {
            self.worker = Some(WorkerProcess::start(&self.command)?);
        }
        let worker = self.worker.as_mut().expect("started above");
        let answer = worker.exchange(line, self.timeout).and_then(|answer| {
            match serde_json::from_str::<OutputLine>(&answer) {
                Ok(x) if x.pair_id == pair_id => Ok(answer),
                Ok(x) => Err(MethodError::External(format!(
                    "the worker answered for pair {} when asked for {pair_id}",
                    x.pair_id
                ))),
                Err(e) => Err(MethodError::External(format!(
                    "no parseable output line for pair {pair_id}: {e}"
                ))),
            }
        });
        if answer.is_err()
            && let Some(w) = self.worker.take()
        {
            w.kill();
        }
        Ok((answer?, started.elapsed()))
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
        let answer: OutputLine = serde_json::from_str(&answer).expect("parsed above");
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

/// A running worker program: its input pipe, its output lines (read by a thread, so
/// that a wait can time out) and the last lines of its standard error.
struct WorkerProcess {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<std::io::Result<String>>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
}

impl WorkerProcess {
    fn start(command: &str) -> Result<WorkerProcess, MethodError> {
        let mut child = Command::new("sh")
            .arg("-c")
            .arg(format!("exec {command}"))
            .env("F2M_PROTOCOL", "worker")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| MethodError::External(format!("cannot start `{command}`: {e}")))?;
        let stdout = child.stdout.take().expect("piped");
        let stderr = child.stderr.take().expect("piped");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let end = line.is_err();
                if tx.send(line).is_err() || end {
                    break;
                }
            }
        });
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr_tail);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let mut t = tail.lock().expect("stderr tail");
                if t.len() == 3 {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        Ok(WorkerProcess {
            stdin: child.stdin.take(),
            child,
            lines,
            stderr_tail,
        })
    }

    /// Sends `line` and waits up to `timeout` for the next non-empty output line.
    fn exchange(&mut self, line: &str, timeout: Duration) -> Result<String, MethodError> {
        let stdin = self.stdin.as_mut().expect("open until drop");
        if stdin
            .write_all(format!("{line}\n").as_bytes())
            .and_then(|_| stdin.flush())
            .is_err()
        {
            return Err(self.exited("before reading the pair"));
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(Ok(answer)) if answer.trim().is_empty() => continue,
                Ok(Ok(answer)) => return Ok(answer),
                Ok(Err(e)) => {
                    return Err(MethodError::External(format!(
                        "reading the worker's output: {e}"
                    )));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => return Err(MethodError::Timeout(timeout)),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(self.exited("before answering"));
                }
            }
        }
    }

    /// The error of a program that ended `when`: its exit status and last log lines.
    fn exited(&mut self, when: &str) -> MethodError {
        // It closed its pipes; one that lingers after that is killed.
        let since = Instant::now();
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break s.to_string(),
                Ok(None) if since.elapsed() < Duration::from_secs(1) => {
                    std::thread::sleep(Duration::from_millis(5));
                }
                Ok(None) => {
                    let _ = self.child.kill();
                    break "killed: it had closed its pipes but not exited".to_string();
                }
                Err(e) => break e.to_string(),
            }
        };
        // The log reader may still be draining the last lines.
        std::thread::sleep(Duration::from_millis(20));
        let tail: Vec<String> = self
            .stderr_tail
            .lock()
            .expect("stderr tail")
            .iter()
            .rev()
            .cloned()
            .collect();
        MethodError::External(format!(
            "the worker exited {when} (exit status {status}): {}",
            tail.join(" | ")
        ))
    }

    /// Ends the program now.
    fn kill(mut self) {
        self.stdin = None;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for WorkerProcess {
    /// Closes the input (the run is over) and gives the program
    /// [`WORKER_EXIT_GRACE`] to exit before killing it.
    fn drop(&mut self) {
        if self.stdin.take().is_none() {
            return;
        }
        let since = Instant::now();
        while since.elapsed() < WORKER_EXIT_GRACE {
            if !matches!(self.child.try_wait(), Ok(None)) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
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
            let mut line =
                stage_pair(&dir.join(sanitize(&record.pair_id)), &record.pair_id, &pair)?;
            line["gt_ref_from_src"] = serde_json::to_value(record.gt_ref_from_src).expect("pose");
            on_pair();
            Ok(line.to_string())
        })
        .collect::<rgbd::Result<Vec<String>>>()?;
    let path = dir.join("pairs.jsonl");
    rgbd::io::atomic_write_bytes(&path, (lines.join("\n") + "\n").as_bytes())?;
    Ok(path)
}
