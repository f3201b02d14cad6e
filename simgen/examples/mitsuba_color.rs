//! Renders the Cornell test scene with simgen and writes it for
//! `reference/mitsuba_color.py`, which renders it with Mitsuba 3 and compares.
//!
//!     cargo run --release -p simgen --example mitsuba_color -- OUT_DIR [SPP] [diffuse|glossy|textured|sky|simrgbd] [RENDERS]
//!
//! It times RENDERS renders (at least and by default 2, seeds 0, 1, ...) after a
//! warm-up and prints their mean and best speed; `reference/speed_report.py` takes the
//! best of three, as `reference/mitsuba_speed.py` does for Mitsuba, and
//! `reference/ab_speed.py` the best of two. The first two renders are written.
//!
//! `simrgbd` is scene 0 of the default `simgen` configuration (400 procedural objects
//! between the nested boxes, 253k triangles, 3 ceiling lights) seen from the first
//! camera of a sampled pair at the dataset's 640x480: the workload the dataset renders, for
//! `reference/speed_report.py`.

use std::path::PathBuf;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use simgen::accel::{Backend, build};
use simgen::camera::PinholeCamera;
use simgen::clutter::look_at;
use simgen::export::mitsuba::export_scene;
use simgen::generate::GenerateConfig;
use simgen::integrator::{RenderSettings, render};
use simgen::objects::procedural::ProceduralLibrary;
use simgen::output::{
    write_color_exr, write_color_npy, write_color_png, write_depth_exr, write_instance_png,
    write_normals_exr,
};
use simgen::poses::sample_pair;
use simgen::recipe::{build_scene, with_lights};
use simgen::testscenes::{cornell, cornell_eye, cornell_glossy, cornell_textured, open_sky};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().ok_or("usage: mitsuba_color OUT_DIR [SPP]")?);
    let spp: u32 = args.get(1).map_or(Ok(256), |s| s.parse())?;
    let mut camera = PinholeCamera {
        intrinsics: rgbd::Intrinsics::PRIMESENSE_640X480.resized(80, 60),
        world_from_camera: look_at(cornell_eye(), Vector3::new(0.0, 0.0, -0.3)),
    };
    let scene = match args.get(2).map(String::as_str) {
        None | Some("diffuse") => cornell(),
        Some("glossy") => cornell_glossy(),
        Some("textured") => cornell_textured(),
        Some("sky") => open_sky(),
        Some("simrgbd") => {
            let config = GenerateConfig::default();
            let setup = build_scene(&config.recipe, &ProceduralLibrary::new(), config.seed, 0)?;
            let (world_from_camera, _) =
                sample_pair(&config.pairs, &mut ChaCha8Rng::seed_from_u64(1));
            camera = PinholeCamera {
                intrinsics: config.intrinsics(),
                world_from_camera,
            };
            with_lights(&setup.scene, &setup.lights)
        }
        Some(other) => {
            return Err(format!(
                "unknown scene {other:?} (diffuse, glossy, textured, sky or simrgbd)"
            )
            .into());
        }
    };
    let settings = RenderSettings {
        spp,
        max_depth: 6,
        rr_depth: 5,
        seed: 0,
    };
    export_scene(&out, &scene, &[camera], &settings)?;
    let caster = build(
        if cfg!(feature = "embree") {
            Backend::Embree
        } else {
            Backend::Obvhs
        },
        &scene.mesh,
    )?;
    // A first tiny render prepares the per-material tables (memoised for the process,
    // as Mitsuba's timing excludes its warm-up).
    let warm = PinholeCamera {
        intrinsics: camera.intrinsics.resized(8, 6),
        ..camera
    };
    render(&scene, caster.as_ref(), &warm, &settings);
    // Only the renders are timed (Mitsuba's figure excludes writing files too).
    let renders: u64 = args.get(3).map_or(Ok(2), |s| s.parse())?;
    let mut times = Vec::new();
    let mut images: Vec<_> = (0..renders.max(2))
        .map(|seed| {
            let t0 = std::time::Instant::now();
            let img = render(
                &scene,
                caster.as_ref(),
                &camera,
                &RenderSettings { seed, ..settings },
            );
            times.push(t0.elapsed().as_secs_f64());
            img
        })
        .collect();
    images.truncate(2);
    for (seed, img) in images.iter().enumerate() {
        write_color_npy(
            &out.join(format!("simgen_{seed}.npy")),
            img.width,
            img.height,
            &img.color,
        )?;
        if seed == 0 {
            let (w, h) = (img.width, img.height);
            write_color_exr(&out.join("simgen.exr"), w, h, &img.color)?;
            write_color_png(&out.join("simgen.png"), w, h, &img.color)?;
            write_color_exr(&out.join("simgen_albedo.exr"), w, h, &img.albedo)?;
            write_normals_exr(&out.join("simgen_normals.exr"), w, h, &img.normal)?;
            write_instance_png(&out.join("simgen_instance.png"), w, h, &img.instance)?;
            let depth = rgbd::DepthImage {
                width: w,
                height: h,
                data: img.depth.clone(),
            };
            write_depth_exr(&out.join("simgen_depth.exr"), &depth)?;
        }
    }
    let samples = f64::from(camera.intrinsics.width * camera.intrinsics.height * spp);
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let best = times.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{}: {} spp in {mean:.3} s per render ({:.3} Msamples/s); best of {}: {best:.3} s ({:.3} Msamples/s)",
        out.display(),
        spp,
        samples / mean / 1e6,
        times.len(),
        samples / best / 1e6
    );
    Ok(())
}
