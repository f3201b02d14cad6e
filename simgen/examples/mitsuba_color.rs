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
//! The scenes are `simgen::speed_scenes`' (`simrgbd` is scene 0 of the default `simgen`
//! configuration at the dataset's 640x480: the workload the dataset renders).

use std::path::PathBuf;

use render::accel::{Backend, build};
use render::camera::PinholeCamera;
use render::integrator::{RenderSettings, render};
use render::mitsuba::export_scene;
use render::output::{
    write_color_exr, write_color_npy, write_color_png, write_depth_exr, write_instance_png,
    write_normals_exr,
};
use simgen::speed_scenes::speed_scene;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(args.first().ok_or("usage: mitsuba_color OUT_DIR [SPP]")?);
    let spp: u32 = args.get(1).map_or(Ok(256), |s| s.parse())?;
    let (scene, camera) = speed_scene(args.get(2).map_or("diffuse", String::as_str))?;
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
