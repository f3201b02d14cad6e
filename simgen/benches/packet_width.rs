//! Path-tracing speed with Embree's incoherent fast batches (`Traversal::Fast`, every
//! round but the camera rays') in 8-wide against 16-wide packets
//! (`render::accel::embree::PacketWidth`; camera rays always go in 16-wide ones), in
//! one process: both casters over the same mesh, renders alternating width by width
//! (the order swapped every round), so that the machine's drift hits both alike.
//! Prints each round's Msamples/s and the median ratio 8 / 16 with its range, per
//! scene of `simgen::speed_scenes`, and whether the two widths gave the same image.
//!
//!     cargo bench -p simgen --bench packet_width [-- SCENE ...]
//!
//! Default scenes: diffuse, glossy and textured (80x60, 256 spp, 9 rounds) and
//! simrgbd (640x480, 16 spp, 5 rounds).

use std::time::Instant;

use render::accel::embree::{EmbreeCaster, PacketWidth};
use render::integrator::{RenderSettings, render};
use simgen::speed_scenes::speed_scene;

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let named: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let scenes = if named.is_empty() {
        ["diffuse", "glossy", "textured", "simrgbd"]
            .map(String::from)
            .to_vec()
    } else {
        named
    };
    println!(
        "native packet width here: {} lanes",
        PacketWidth::native().lanes()
    );
    println!(
        "| scene | spp | 8 lanes Msamples/s | 16 lanes Msamples/s | 8 / 16 (range) | same image |"
    );
    println!("|---|---:|---:|---:|---:|---|");
    for name in &scenes {
        let (scene, camera) = speed_scene(name)?;
        let (spp, rounds) = if name == "simrgbd" { (16, 5) } else { (256, 9) };
        let settings = RenderSettings {
            spp,
            ..RenderSettings::default()
        };
        let widths = [PacketWidth::Eight, PacketWidth::Sixteen];
        let casters = widths
            .map(|w| EmbreeCaster::with_packet_width(&scene.mesh, w))
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        // Warm-up: the fast scenes and the per-material tables.
        let images = casters
            .iter()
            .map(|c| render(&scene, c, &camera, &settings))
            .collect::<Vec<_>>();
        let same = images[0].color == images[1].color;
        let samples = f64::from(camera.intrinsics.width * camera.intrinsics.height * spp);
        let (mut speed, mut ratio) = ([Vec::new(), Vec::new()], Vec::new());
        for round in 0..rounds {
            let mut seconds = [0.0; 2];
            let order = if round % 2 == 0 { [0, 1] } else { [1, 0] };
            for k in order {
                let t0 = Instant::now();
                render(&scene, &casters[k], &camera, &settings);
                seconds[k] = t0.elapsed().as_secs_f64();
                speed[k].push(samples / seconds[k] / 1e6);
            }
            ratio.push(seconds[1] / seconds[0]);
            eprintln!(
                "{name} round {}: 8 lanes {:.3}, 16 lanes {:.3} Msamples/s",
                round + 1,
                speed[0][round],
                speed[1][round]
            );
        }
        let (lo, hi) = ratio.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), r| {
            (lo.min(*r), hi.max(*r))
        });
        println!(
            "| {name} | {spp} | {:.3} | {:.3} | {:.3} ({lo:.3}-{hi:.3}) | {} |",
            median(speed[0].clone()),
            median(speed[1].clone()),
            median(ratio),
            if same { "yes" } else { "no" }
        );
    }
    Ok(())
}
