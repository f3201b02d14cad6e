//! A worker program ([`super::Invocation::Worker`]): one long-lived process per bench
//! thread, one input line in and one answer line out per pair.

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rgbd::MethodError;

use super::child::{self, StderrTail};

/// How long a worker program may take to exit once its input has ended.
pub(super) const EXIT_GRACE: Duration = Duration::from_secs(5);

/// Longest stretch of an unparseable answer quoted in its failure message.
const QUOTED_CHARS: usize = 120;

/// Why an exchange failed.
pub(super) enum Failure {
    /// The program ended (before reading the pair, or before answering it).
    Exited(MethodError),
    /// A timeout or an unreadable output; the program is still running.
    Other(MethodError),
}

/// A running worker program: its input pipe, its output lines (read by a thread, so
/// that a wait can time out) and the last lines of its standard error.
pub(super) struct WorkerProcess {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<std::io::Result<String>>,
    stderr: StderrTail,
}

impl WorkerProcess {
    /// Starts `command` with `F2M_PROTOCOL=worker`.
    pub(super) fn start(command: &str) -> Result<WorkerProcess, MethodError> {
        let (mut child, stderr) = child::spawn(
            command,
            &[("F2M_PROTOCOL", "worker")],
            Stdio::piped(),
            Stdio::piped(),
        )?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let end = line.is_err();
                if tx.send(line).is_err() || end {
                    break;
                }
            }
        });
        Ok(WorkerProcess {
            stdin: child.stdin.take(),
            child,
            lines,
            stderr,
        })
    }

    /// Its exit status, if it has exited.
    pub(super) fn exit_status(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Its last log lines once it has exited.
    pub(super) fn log_at_end(&self) -> String {
        self.stderr.at_end()
    }

    /// Sends `line` and waits until `deadline` for the next non-empty output line; a
    /// timeout is recorded as one of the pair's `budget`.
    pub(super) fn exchange(
        &mut self,
        line: &str,
        deadline: Instant,
        budget: Duration,
    ) -> Result<String, Failure> {
        let stdin = self
            .stdin
            .as_mut()
            .expect("open until the worker is dropped");
        if stdin
            .write_all(format!("{line}\n").as_bytes())
            .and_then(|_| stdin.flush())
            .is_err()
        {
            return Err(Failure::Exited(self.exited("before reading the pair")));
        }
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(Ok(answer)) if answer.trim().is_empty() => continue,
                Ok(Ok(answer)) => return Ok(answer),
                Ok(Err(e)) => {
                    return Err(Failure::Other(MethodError::External(format!(
                        "reading the worker's output: {e}; its last log lines: {}",
                        self.stderr.now()
                    ))));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    return Err(Failure::Other(MethodError::Timeout(budget)));
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    return Err(Failure::Exited(self.exited("before answering")));
                }
            }
        }
    }

    /// The last log lines so far (for a failure of a running program).
    pub(super) fn log_now(&self) -> String {
        self.stderr.now()
    }

    /// The error of a program that ended `when`: its exit status and last log lines.
    fn exited(&mut self, when: &str) -> MethodError {
        // It closed its pipes; one that lingers after that is killed.
        let status = match child::wait_for_exit(&mut self.child, Duration::from_secs(1)) {
            Ok(Some(s)) => s.to_string(),
            Ok(None) => {
                child::kill(&mut self.child);
                "killed: it had closed its pipes but not exited".to_string()
            }
            Err(e) => e.to_string(),
        };
        MethodError::External(format!(
            "the worker exited {when} (exit status {status}): {}",
            self.stderr.at_end()
        ))
    }

    /// Ends the program and its process group now.
    pub(super) fn kill(mut self) {
        self.stdin = None;
        child::kill(&mut self.child);
    }
}

/// `answer` cut to [`QUOTED_CHARS`] characters, for a failure message.
pub(super) fn quoted(answer: &str) -> String {
    let cut: String = answer.chars().take(QUOTED_CHARS).collect();
    if cut.len() < answer.len() {
        format!("{cut:?}...")
    } else {
        format!("{cut:?}")
    }
}

impl Drop for WorkerProcess {
    /// Closes the input (the run is over) and gives the program [`EXIT_GRACE`] to exit
    /// before killing its process group.
    fn drop(&mut self) {
        if self.stdin.take().is_none() {
            return;
        }
        if matches!(child::wait_for_exit(&mut self.child, EXIT_GRACE), Ok(None)) {
            child::kill(&mut self.child);
        }
    }
}
