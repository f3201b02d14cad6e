//! The per-pair watchdog: a method registers each pair on a worker thread of its own,
//! and a pair that passes the timeout, or makes the method panic, is recorded as a
//! failure with its reason while the run goes on.
//!
//! A Rust thread cannot be killed. A method stuck past the timeout is abandoned (its
//! thread ends when the method returns, or with the process, and keeps a core busy
//! until then) and a fresh instance, built by the same factory, takes the next pair.
//! Bounded solvers are the fix for a stall (`rgbd::geometry::kabsch`); this is the
//! backstop that keeps one pair from stalling a whole run. External programs have
//! their own timeout, which kills the process ([`crate::external`]); the watchdog
//! gives them a grace period on top so that their own answer comes first.

use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::Duration;

use rgbd::{Estimate, FramePair, MethodError, RegistrationMethod};

/// Builds a fresh instance of a method (on the worker thread that will use it).
pub type Factory = Arc<dyn Fn() -> Box<dyn RegistrationMethod> + Send + Sync>;

type Answer = Result<Estimate, MethodError>;

/// A method behind the watchdog.
pub struct Watched {
    name: String,
    factory: Factory,
    timeout: Duration,
    worker: Option<Worker>,
}

struct Worker {
    pairs: mpsc::Sender<FramePair>,
    answers: mpsc::Receiver<Answer>,
    /// Disconnects when the thread has ended, its method dropped.
    ended: mpsc::Receiver<()>,
}

/// How long the end of a run waits for a method's thread to drop its method (an
/// external worker program gets 5 s to exit on end of input).
const END_WAIT: Duration = Duration::from_secs(10);

impl Worker {
    fn spawn(name: &str, factory: &Factory) -> Worker {
        let (pair_tx, pair_rx) = mpsc::channel::<FramePair>();
        let (answer_tx, answer_rx) = mpsc::channel::<Answer>();
        let (ended_tx, ended) = mpsc::channel::<()>();
        let factory = Arc::clone(factory);
        std::thread::Builder::new()
            .name(format!("bench-{name}"))
            .spawn(move || {
                // Declared first, dropped last: after the method.
                let _ended = ended_tx;
                let mut method = factory();
                // Ends when the watchdog drops its sender (a timeout, or the run's end).
                for pair in pair_rx {
                    let answer = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        method.register(&pair)
                    }));
                    let answer = answer.unwrap_or_else(|panic| {
                        // The instance may be left inconsistent: the next pair gets a new one.
                        method = factory();
                        Err(MethodError::Other(format!(
                            "the method panicked: {}",
                            panic_message(&*panic)
                        )))
                    });
                    if answer_tx.send(answer).is_err() {
                        break;
                    }
                }
            })
            .expect("spawning a bench worker thread");
        Worker {
            pairs: pair_tx,
            answers: answer_rx,
            ended,
        }
    }
}

impl Drop for Watched {
    /// Ends the method's thread and waits (at most [`END_WAIT`]) until it has dropped
    /// the method, so that what the method holds (an external worker program) is shut
    /// down before the run goes on. An abandoned thread is not waited for.
    fn drop(&mut self) {
        if let Some(worker) = self.worker.take() {
            drop(worker.pairs);
            let _ = worker.ended.recv_timeout(END_WAIT);
        }
    }
}

fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".into()
    }
}

impl Watched {
    /// `name` (for thread names and the log) built by `factory`, `timeout` per pair.
    pub fn new(name: &str, factory: Factory, timeout: Duration) -> Self {
        Watched {
            name: name.to_string(),
            factory,
            timeout,
            worker: None,
        }
    }

    /// The per-pair timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Registers `pair` on the worker thread; a timeout gives [`MethodError::Timeout`]
    /// and a panic [`MethodError::Other`] with its message, and the next pair runs on a
    /// fresh instance.
    pub fn register(&mut self, pair: FramePair) -> Answer {
        let (name, factory) = (&self.name, &self.factory);
        let worker = self
            .worker
            .get_or_insert_with(|| Worker::spawn(name, factory));
        if worker.pairs.send(pair).is_err() {
            self.worker = None;
            return Err(MethodError::Other(
                "the method's worker thread ended".into(),
            ));
        }
        match worker.answers.recv_timeout(self.timeout) {
            Ok(answer) => answer,
            Err(RecvTimeoutError::Timeout) => {
                log::warn!(
                    "{}: a pair passed the {:.0} s timeout and is recorded as failed; its \
                     thread is abandoned (it keeps a core until it returns) and a new \
                     instance takes the next pair",
                    self.name,
                    self.timeout.as_secs_f64()
                );
                self.worker = None;
                Err(MethodError::Timeout(self.timeout))
            }
            Err(RecvTimeoutError::Disconnected) => {
                self.worker = None;
                Err(MethodError::Other(
                    "the method's worker thread ended".into(),
                ))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::Intrinsics;
    use rgbd::synthetic::room_frame;
    use std::time::Instant;

    /// Hangs on a source frame named "hang", panics on "panic", answers the identity
    /// otherwise.
    struct Moody;

    impl RegistrationMethod for Moody {
        fn name(&self) -> &str {
            "moody"
        }
        fn register(&mut self, pair: &FramePair) -> Answer {
            match pair.src_frame.id.as_str() {
                "hang" => loop {
                    std::thread::sleep(Duration::from_millis(50));
                },
                "panic" => panic!("pair {} is bad", pair.src_frame.id),
                _ => Ok(Estimate::new(rgbd::Pose::identity())),
            }
        }
    }

    fn pair(id: &str) -> FramePair {
        let k = Intrinsics::PRIMESENSE_640X480.resized(32, 24);
        let mut src = room_frame(1, &k, 2.0);
        src.id = id.into();
        FramePair::new(room_frame(0, &k, 2.0), src)
    }

    #[test]
    fn a_hang_and_a_panic_are_recorded_and_the_next_pairs_still_run() {
        let built = Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let counter = Arc::clone(&built);
        let factory: Factory = Arc::new(move || {
            counter.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            Box::new(Moody)
        });
        // Long enough for a panic's backtrace (RUST_BACKTRACE=1) on a loaded machine:
        // at 300 ms the panicking pair itself timed out under a parallel training run.
        let mut m = Watched::new("moody", factory, Duration::from_secs(2));
        assert!(m.register(pair("a")).is_ok());
        let t0 = Instant::now();
        assert_eq!(
            m.register(pair("hang")).unwrap_err(),
            MethodError::Timeout(Duration::from_secs(2))
        );
        let waited = t0.elapsed();
        assert!(waited < Duration::from_secs(5), "waited {waited:?}");
        assert!(
            m.register(pair("b")).is_ok(),
            "a fresh instance after the hang"
        );
        match m.register(pair("panic")) {
            Err(MethodError::Other(why)) => assert!(why.contains("pair panic is bad"), "{why}"),
            other => panic!("expected a recorded panic, got {other:?}"),
        }
        assert!(
            m.register(pair("c")).is_ok(),
            "a fresh instance after the panic"
        );
        // The first, the one after the hang, and the one after the panic.
        assert_eq!(built.load(std::sync::atomic::Ordering::SeqCst), 3);
    }
}
