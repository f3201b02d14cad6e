//! `f2m serve`: a checkpoint as a worker program of bench's external-method protocol
//! (`rgbd::exchange`): pair lines in on standard input, one answer line out per pair on
//! standard output, flushed, until the input ends. Logs go to standard error. Frames
//! are registered as given (bench hands over its preprocessed 128x128 pairs), exactly
//! as `bench --methods f2m:CKPT` registers them in process.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use rgbd::exchange::{AnswerLine, PairLine};

#[derive(Args, Debug)]
pub(crate) struct ServeArgs {
    /// Checkpoint directory written by `f2m train`.
    #[arg(long, value_name = "CKPT_DIR")]
    pub(crate) checkpoint: PathBuf,
    /// Device of the model: auto (CUDA when present, else the CPU), cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto", value_name = "DEVICE")]
    pub(crate) device: field::device::DeviceChoice,
}

pub(crate) fn run_serve(args: &ServeArgs) -> Result<()> {
    let method = registration::learned::load("f2m", &args.checkpoint, args.device.resolve()?)?;
    log::info!(
        "f2m serve: {} ready; one pair line per line on stdin",
        args.checkpoint.display()
    );
    let mut out = std::io::stdout().lock();
    for (n, text) in std::io::stdin().lock().lines().enumerate() {
        let text = text.context("reading standard input")?;
        if text.trim().is_empty() {
            continue;
        }
        let line: PairLine = match serde_json::from_str(&text) {
            Ok(line) => line,
            Err(e) => {
                // Without its pair id no answer can be given: the caller records the exit.
                bail!("input line {}: not a pair line: {e}", n + 1);
            }
        };
        let t0 = Instant::now();
        let answer = match line.load() {
            Ok(pair) => match method.run(&pair) {
                Ok(est) => AnswerLine::estimate(
                    &line.pair_id,
                    &est.est_ref_from_src,
                    t0.elapsed().as_secs_f64(),
                ),
                Err(e) => {
                    AnswerLine::failure(&line.pair_id, e.to_string(), t0.elapsed().as_secs_f64())
                }
            },
            Err(e) => AnswerLine::failure(&line.pair_id, e.to_string(), t0.elapsed().as_secs_f64()),
        };
        writeln!(out, "{}", answer.to_json())
            .and_then(|_| out.flush())
            .context("writing to standard output")?;
    }
    Ok(())
}
