//! An external program's process: started through `sh -c` in a process group of its own,
//! so that a kill reaches whatever it started (a shell script's Python, a method's own
//! worker processes), with its standard error drained by a thread that keeps the last
//! lines for failure messages (a program that logs a lot never blocks on a full pipe).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt;
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use rgbd::MethodError;

/// Lines of standard error kept for a failure message.
const TAIL_LINES: usize = 3;

/// How long the log reader may take to see the end of a finished program's log.
const LOG_END_WAIT: Duration = Duration::from_secs(2);

/// Starts `exec COMMAND` under `sh -c` in a new process group with `env` set, standard
/// input and output as given and standard error drained into the returned tail.
pub(super) fn spawn(
    command: &str,
    env: &[(&str, &str)],
    stdin: Stdio,
    stdout: Stdio,
) -> Result<(Child, StderrTail), MethodError> {
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(format!("exec {command}"))
        .envs(env.iter().copied())
        .stdin(stdin)
        .stdout(stdout)
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .map_err(|e| MethodError::External(format!("cannot start `{command}`: {e}")))?;
    let tail = StderrTail::drain(child.stderr.take().expect("piped"));
    Ok((child, tail))
}

/// Waits at most `within` for the program to exit: its status, or `None` while it runs.
pub(super) fn wait_for_exit(
    child: &mut Child,
    within: Duration,
) -> std::io::Result<Option<ExitStatus>> {
    let since = Instant::now();
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(Some(status));
        }
        if since.elapsed() >= within {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Kills the program and everything in its process group, and reaps it.
pub(super) fn kill(child: &mut Child) {
    // The group exists while any member lives; the leader is not reaped yet, so its id
    // cannot have been reused.
    let group = rustix::process::Pid::from_child(child);
    let _ = rustix::process::kill_process_group(group, rustix::process::Signal::KILL);
    let _ = child.kill();
    let _ = child.wait();
}

/// The last lines a program wrote to standard error.
pub(super) struct StderrTail {
    lines: Arc<Mutex<VecDeque<String>>>,
    ended: mpsc::Receiver<()>,
}

impl StderrTail {
    fn drain(stderr: ChildStderr) -> StderrTail {
        let lines = Arc::new(Mutex::new(VecDeque::new()));
        let (ended_tx, ended) = mpsc::channel::<()>();
        let kept = Arc::clone(&lines);
        std::thread::spawn(move || {
            // Dropped at the end of the log: `ended` then reports it.
            let _ended = ended_tx;
            let mut reader = BufReader::new(stderr);
            let mut buf = Vec::new();
            while matches!(reader.read_until(b'\n', &mut buf), Ok(n) if n > 0) {
                let line = String::from_utf8_lossy(&buf).trim_end().to_string();
                buf.clear();
                let mut kept = kept.lock().expect("log tail");
                if kept.len() == TAIL_LINES {
                    kept.pop_front();
                }
                kept.push_back(line);
            }
        });
        StderrTail { lines, ended }
    }

    /// The lines kept so far, newest first, joined by ` | `.
    pub(super) fn now(&self) -> String {
        let lines = self.lines.lock().expect("log tail");
        lines.iter().rev().cloned().collect::<Vec<_>>().join(" | ")
    }

    /// The last lines of a program that has exited, once its log has ended (waiting at
    /// most [`LOG_END_WAIT`] for a log still held open by something it started).
    pub(super) fn at_end(&self) -> String {
        let _ = self.ended.recv_timeout(LOG_END_WAIT);
        self.now()
    }
}
