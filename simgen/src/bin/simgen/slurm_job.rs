//! `simgen slurm`: a generation as a Slurm job array (its scripts, sized by a dry run).

use super::*;

/// Writes the job's scripts into `script_dir` (executable), with its `logs/` folder.
fn write_scripts(script_dir: &Path, scripts: &simgen::slurm::Scripts) -> Result<()> {
    std::fs::create_dir_all(script_dir.join("logs"))
        .with_context(|| format!("creating {}", script_dir.display()))?;
    for (file, text) in [
        ("generate.sbatch", &scripts.generate),
        ("finish.sbatch", &scripts.finish),
        ("submit.sh", &scripts.submit),
    ] {
        let path = script_dir.join(file);
        rgbd::io::atomic_write_bytes(&path, text.as_bytes())?;
        use std::os::unix::fs::PermissionsExt as _;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
            .with_context(|| format!("making {} executable", path.display()))?;
    }
    Ok(())
}

/// `simgen slurm`: the job array's scripts for a generation.
pub(crate) fn run_slurm(a: SlurmArgs) -> Result<()> {
    let cli = Cli::try_parse_from(std::iter::once("simgen".to_string()).chain(a.generate.clone()))
        .context("the generation arguments after --")?;
    if cli.command.is_some() {
        bail!("after --, give the generation's arguments, not a subcommand");
    }
    let g = cli.generate;
    if g.shard.is_some() || g.dry_run || g.finish {
        bail!(
            "after --, give a plain run's arguments: the scripts add --shard and --finish themselves"
        );
    }
    let out = g
        .out
        .clone()
        .context("the generation arguments need --out DIR (where the dataset goes)")?;
    let config = configuration(&g)?;
    config.validate()?;
    let tasks = a.tasks.unwrap_or(config.scenes);
    if tasks == 0 || tasks > config.scenes {
        bail!(
            "--tasks {tasks}: need 1 ..= {} (one scene at least per task)",
            config.scenes
        );
    }
    let lib = config.objects_from.open()?;
    let m = measure(&config, lib.as_ref())?;
    let largest = config.scenes.div_ceil(tasks);
    let [render_s, filter_s, build_s] = m.seconds(&config, largest, a.cpus_per_task as usize);
    let task_s = render_s + filter_s + build_s;
    let time = match &a.time {
        Some(t) => t.clone(),
        None => simgen::slurm::slurm_time(3.0 * task_s + 600.0),
    };
    let peak = m.peak_mib.unwrap_or(2048.0);
    // Output images and the frame buffers come on top of the scene.
    let frame_mib = f64::from(config.width * config.height) * 64.0 / (1024.0 * 1024.0);
    let mem_mib = a
        .mem_mib
        .unwrap_or_else(|| ((1.5 * peak + 4.0 * frame_mib + 512.0) / 256.0).ceil() as u64 * 256);
    let here = std::env::current_dir()?;
    let absolute = |p: &Path| {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            here.join(p)
        }
    };
    let script_dir = absolute(&a.script_dir);
    let simgen = match &a.simgen {
        Some(p) => absolute(p),
        None => std::env::current_exe()?,
    };
    // Job names are single words in squeue's columns and in #SBATCH lines.
    let name = format!(
        "simgen-{}",
        out.file_name()
            .map_or("sim".into(), |n| n.to_string_lossy().into_owned())
            .replace(
                |c: char| !(c.is_ascii_alphanumeric() || "._-".contains(c)),
                "_"
            )
    );
    let job = simgen::slurm::SlurmJob {
        name,
        tasks,
        max_running: a.max_running,
        cpus_per_task: a.cpus_per_task,
        mem_mib,
        time: time.clone(),
        partition: a.partition.clone(),
        account: a.account.clone(),
        chdir: here,
        log_dir: script_dir.join("logs"),
    };
    let made_by = format!(
        "Written by {} at revision {} on {}, {} UTC.",
        rgbd::provenance::shell_words(&std::env::args().collect::<Vec<_>>()),
        rgbd::provenance::git_revision().unwrap_or_else(|| "unknown".into()),
        rgbd::provenance::machine(),
        rgbd::provenance::utc_now()
    );
    let scripts = simgen::slurm::scripts(&job, &simgen, &a.generate, &made_by);
    write_scripts(&script_dir, &scripts)?;
    println!(
        "{} tasks of at most {largest} scenes, {} CPUs and {mem_mib} MiB each, time limit {time}{}",
        tasks,
        a.cpus_per_task,
        if a.time.is_none() {
            format!(
                " (3x the {} estimated per task from {:.2} Msamples/s on {} threads here, plus 10 min)",
                if task_s < 7200.0 {
                    format!("{:.0} min", task_s / 60.0)
                } else {
                    format!("{:.1} h", task_s / 3600.0)
                },
                m.samples_per_s / 1e6,
                m.cores
            )
        } else {
            String::new()
        }
    );
    println!(
        "wrote {}/{{generate.sbatch,finish.sbatch,submit.sh}}; submit with: {}",
        script_dir.display(),
        rgbd::provenance::shell_words(&[script_dir.join("submit.sh").display().to_string()])
    );
    Ok(())
}
