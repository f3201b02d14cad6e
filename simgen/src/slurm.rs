//! A generation as a Slurm job array (`simgen slurm`): the scripts, from the same
//! arguments as a plain run.
//!
//! - `generate.sbatch`: a job array `0-(N-1)` (with `%LIMIT` if given); task `i` runs
//!   the generation with `--shard auto/N`, that is shard `i + 1` of N (scene `k` is task
//!   `k mod N`). The count is written into the command, so a resubmission of some
//!   tasks (`sbatch --array=3,7 generate.sbatch`) does the same shards. Tasks requeue on
//!   node failure; a failed or killed task is simply resubmitted: finished scenes are
//!   kept and a half-written scene is redone (one writer per scene, by a lock that dies
//!   with its holder).
//! - `finish.sbatch`: runs after every task has ended (`afterany`) and runs the
//!   generation with `--finish`: it rebuilds `manifest.json` from the finished scenes,
//!   prints the registry entry, and fails naming the missing scenes if any is missing.
//! - `submit.sh`: submits both, the second dependent on the first.
//!
//! Every path in the scripts is absolute or relative to `--chdir`, the folder the
//! scripts were written from (cluster file systems are shared).

use std::path::{Path, PathBuf};

/// One task's resources and the array's shape.
#[derive(Clone, Debug, PartialEq)]
pub struct SlurmJob {
    /// Job name (`--job-name`, the finishing job adds `-finish`).
    pub name: String,
    /// Array tasks, one shard each.
    pub tasks: u32,
    /// At most this many tasks at once (`%LIMIT`).
    pub max_running: Option<u32>,
    /// `--cpus-per-task`.
    pub cpus_per_task: u32,
    /// `--mem` per task, MiB.
    pub mem_mib: u64,
    /// `--time` per task (Slurm's `D-HH:MM:SS`).
    pub time: String,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--account`.
    pub account: Option<String>,
    /// The working directory of every job (`--chdir`).
    pub chdir: PathBuf,
    /// Where the tasks' logs go.
    pub log_dir: PathBuf,
}

/// The three scripts.
#[derive(Clone, Debug, PartialEq)]
pub struct Scripts {
    /// The generation array.
    pub generate: String,
    /// The finishing job.
    pub finish: String,
    /// Submits both.
    pub submit: String,
}

/// Slurm's `D-HH:MM:SS` for `seconds` (rounded up to a whole minute).
pub fn slurm_time(seconds: f64) -> String {
    let minutes = (seconds.max(60.0) / 60.0).ceil() as u64;
    let (d, h, m) = (minutes / 1440, (minutes / 60) % 24, minutes % 60);
    format!("{d}-{h:02}:{m:02}:00")
}

fn header(job: &SlurmJob, name: &str, out_pattern: &str) -> String {
    let mut s = String::from("#!/bin/bash\n");
    let mut opt = |o: String| {
        s.push_str("#SBATCH ");
        s.push_str(&o);
        s.push('\n');
    };
    opt(format!("--job-name={name}"));
    opt(format!("--chdir={}", quote(&job.chdir)));
    opt(format!(
        "--output={}",
        quote(&job.log_dir.join(out_pattern))
    ));
    if let Some(p) = &job.partition {
        opt(format!("--partition={p}"));
    }
    if let Some(a) = &job.account {
        opt(format!("--account={a}"));
    }
    s
}

fn quote(p: &Path) -> String {
    rgbd::provenance::shell_words(&[p.display().to_string()])
}

/// The scripts that run `simgen` (the binary at `simgen`) with the generation
/// arguments `args` (a plain run's, without `--shard`) as `job` says.
pub fn scripts(job: &SlurmJob, simgen: &Path, args: &[String], made_by: &str) -> Scripts {
    let n = job.tasks;
    let command = |extra: &str| {
        let mut argv = vec![simgen.display().to_string()];
        argv.extend(args.iter().cloned());
        format!("{} {extra}", rgbd::provenance::shell_words(&argv))
    };
    let mut generate = header(job, &job.name, "generate-%A_%a.out");
    let limit = job.max_running.map_or(String::new(), |k| format!("%{k}"));
    generate.push_str(&format!(
        "#SBATCH --array=0-{}{limit}\n#SBATCH --cpus-per-task={}\n#SBATCH --mem={}M\n#SBATCH --time={}\n#SBATCH --requeue\n",
        n - 1,
        job.cpus_per_task,
        job.mem_mib,
        job.time
    ));
    generate.push_str(&format!(
        "# {made_by}\n\
         # Task i generates shard i+1 of {n} (scene k belongs to task k mod {n}). A task that\n\
         # failed or was killed is resubmitted as it is, e.g. sbatch --array=3,7 generate.sbatch:\n\
         # finished scenes are kept, a half-written one is redone.\n\
         set -euo pipefail\n\
         export RAYON_NUM_THREADS=\"${{SLURM_CPUS_PER_TASK:-{}}}\"\n\
         exec {}\n",
        job.cpus_per_task,
        command(&format!("--shard auto/{n}"))
    ));
    let mut finish = header(job, &format!("{}-finish", job.name), "finish-%j.out");
    finish.push_str(&format!(
        "#SBATCH --cpus-per-task=1\n#SBATCH --mem=1024M\n#SBATCH --time=0-00:30:00\n\
         # {made_by}\n\
         # Runs after every task of the array has ended: rebuilds manifest.json from the\n\
         # finished scenes, prints the registry entry, fails naming any missing scene.\n\
         set -euo pipefail\n\
         exec {}\n",
        command("--finish")
    ));
    let submit = format!(
        "#!/bin/bash\n\
         # {made_by}\n\
         # Submits the generation array, then the finishing job after it.\n\
         set -euo pipefail\n\
         here=\"$(cd \"$(dirname \"$0\")\" && pwd)\"\n\
         mkdir -p {logs}\n\
         array=$(sbatch --parsable \"$here/generate.sbatch\")\n\
         array=${{array%%;*}}\n\
         finish=$(sbatch --parsable --dependency=afterany:\"$array\" \"$here/finish.sbatch\")\n\
         echo \"generation array $array ({n} tasks), finishing job ${{finish%%;*}}\"\n",
        logs = quote(&job.log_dir),
    );
    Scripts {
        generate,
        finish,
        submit,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job() -> SlurmJob {
        SlurmJob {
            name: "simgen-sim".into(),
            tasks: 4,
            max_running: Some(2),
            cpus_per_task: 8,
            mem_mib: 3072,
            time: slurm_time(3.0 * 3600.0 + 1.0),
            partition: Some("cpu".into()),
            account: None,
            chdir: "/home/me/work dir".into(),
            log_dir: "/home/me/jobs/logs".into(),
        }
    }

    #[test]
    fn times_are_slurm_durations_rounded_up() {
        assert_eq!(slurm_time(1.0), "0-00:01:00");
        assert_eq!(slurm_time(3601.0), "0-01:01:00");
        assert_eq!(slurm_time(86400.0 * 2.0 + 90.0), "2-00:02:00");
    }

    #[test]
    fn the_array_runs_every_shard_with_its_count_and_the_finish_checks() {
        let args: Vec<String> = ["--scenes", "8", "--out", "data/sim rgbd"]
            .map(String::from)
            .to_vec();
        let s = scripts(
            &job(),
            Path::new("/opt/f2m/simgen"),
            &args,
            "made by a test",
        );
        let g = &s.generate;
        for line in [
            "#SBATCH --array=0-3%2\n",
            "#SBATCH --cpus-per-task=8\n",
            "#SBATCH --mem=3072M\n",
            "#SBATCH --time=0-03:01:00\n",
            "#SBATCH --requeue\n",
            "#SBATCH --partition=cpu\n",
            "#SBATCH --chdir='/home/me/work dir'\n",
            "#SBATCH --output=/home/me/jobs/logs/generate-%A_%a.out\n",
            "exec /opt/f2m/simgen --scenes 8 --out 'data/sim rgbd' --shard auto/4\n",
        ] {
            assert!(g.contains(line), "{line} not in\n{g}");
        }
        assert!(!g.contains("--account"));
        assert!(
            s.finish
                .contains("exec /opt/f2m/simgen --scenes 8 --out 'data/sim rgbd' --finish\n")
        );
        assert!(s.finish.contains("#SBATCH --job-name=simgen-sim-finish\n"));
        assert!(
            s.submit
                .contains("--dependency=afterany:\"$array\" \"$here/finish.sbatch\"")
        );
        // No limit: a plain range.
        let s = scripts(
            &SlurmJob {
                max_running: None,
                ..job()
            },
            Path::new("simgen"),
            &args,
            "",
        );
        assert!(s.generate.contains("#SBATCH --array=0-3\n"));
    }
}
