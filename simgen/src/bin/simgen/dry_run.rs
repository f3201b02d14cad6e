//! `--dry-run` and `simgen slurm`'s sizing: scene 0 built and a small image rendered on
//! this machine, and the time and memory a run would take.

use std::time::Instant;

use simgen::objects::ObjectLibrary;

use super::*;

/// What the dry run measures here on scene 0.
pub(crate) struct Measured {
    /// Seconds to build one scene (objects, BVHs, material tables).
    build_s: f64,
    /// Path samples per second on this machine's cores.
    pub(crate) samples_per_s: f64,
    /// Cores used for that.
    pub(crate) cores: usize,
    /// Peak resident memory of the process after building and rendering scene 0, MiB.
    pub(crate) peak_mib: Option<f64>,
    triangles: usize,
    objects: usize,
    lights: usize,
}

impl Measured {
    /// Seconds of rendering and filtering for `scenes` scenes on `cores` cores like
    /// these (rendering scales with cores; scene builds are counted single-threaded).
    pub(crate) fn seconds(&self, config: &GenerateConfig, scenes: u32, cores: usize) -> [f64; 3] {
        let speed = self.samples_per_s * cores as f64 / self.cores.max(1) as f64;
        let frames = f64::from(scenes) * f64::from(config.frames_per_scene());
        let pixels = f64::from(config.width * config.height);
        let render_s = frames * pixels * f64::from(config.spp) / speed;
        // The overlap filter casts two depth images per candidate; about 1.5 candidates
        // per kept pair.
        let filter_s = if config.mode == Mode::Pairs {
            frames * 1.5 * pixels / 5e6 * self.cores.max(1) as f64 / cores as f64
        } else {
            0.0
        };
        [render_s, filter_s, self.build_s * f64::from(scenes)]
    }
}

/// The process's peak resident memory (VmHWM), MiB.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kib: f64 = status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

pub(crate) fn measure(config: &GenerateConfig, lib: &dyn ObjectLibrary) -> Result<Measured> {
    let t0 = Instant::now();
    let setup = simgen::recipe::build_scene(&config.recipe, lib, config.seed, 0)?;
    let scene = simgen::recipe::with_lights(&setup.scene, &setup.lights);
    let caster = render::accel::build(config.backend.backend(), &scene.mesh)?;
    let (world_from_src, _) = simgen::poses::sample_pair(
        &config.pairs,
        &mut <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1),
    );
    let camera = render::camera::PinholeCamera {
        intrinsics: config.intrinsics().resized(48, 36),
        world_from_camera: world_from_src,
    };
    let settings = render::integrator::RenderSettings {
        spp: config.spp,
        max_depth: config.max_depth,
        rr_depth: 5,
        seed: 0,
    };
    // A first render prepares the per-material tables and the path tracer's BVH
    // (once per scene in a real run).
    let warm = render::camera::PinholeCamera {
        intrinsics: config.intrinsics().resized(8, 6),
        ..camera
    };
    render::integrator::render(&scene, caster.as_ref(), &warm, &settings);
    // Per-scene setup: objects, the BVHs (Embree builds its fast path-tracing scene on
    // the first render) and the material tables.
    let build_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    render::integrator::render(&scene, caster.as_ref(), &camera, &settings);
    let samples_per_s = f64::from(48 * 36 * config.spp) / t1.elapsed().as_secs_f64();
    Ok(Measured {
        build_s,
        samples_per_s,
        cores: rayon::current_num_threads(),
        peak_mib: peak_rss_mib(),
        triangles: scene.mesh.triangles.len(),
        objects: setup.objects.len(),
        lights: setup.lights.len(),
    })
}

pub(crate) fn estimate(
    config: &GenerateConfig,
    lib: &dyn ObjectLibrary,
    scenes: u32,
) -> Result<()> {
    let m = measure(config, lib)?;
    let [render_s, filter_s, build_s] = m.seconds(config, scenes, m.cores);
    let total = render_s + filter_s + build_s;
    let frames = f64::from(scenes) * f64::from(config.frames_per_scene());
    println!(
        "scene 0: {} triangles, {} objects, {} lights; built in {:.2} s",
        m.triangles, m.objects, m.lights, m.build_s
    );
    println!(
        "measured {:.2} Msamples/s here ({} threads){}",
        m.samples_per_s / 1e6,
        m.cores,
        m.peak_mib
            .map_or(String::new(), |p| format!(", peak memory {p:.0} MiB"))
    );
    println!(
        "estimate: {:.1} h in all ({:.1} h colour, {:.1} h depth filter, {:.2} h scene builds); {:.2} s per frame",
        total / 3600.0,
        render_s / 3600.0,
        filter_s / 3600.0,
        build_s / 3600.0,
        total / frames.max(1.0)
    );
    println!(
        "cost: {:.1} core-hours ({:.0} core-seconds per frame, rendering scaling with cores)",
        (render_s + filter_s) * m.cores as f64 / 3600.0 + build_s / 3600.0,
        (render_s + filter_s) * m.cores as f64 / frames.max(1.0)
    );
    Ok(())
}
