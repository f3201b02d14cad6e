//! Writes a clutter scene, its cameras and simgen's depth of every camera (every
//! backend) for `reference/mitsuba_depth.py`, which renders the same views with
//! Mitsuba 3 and compares.
//!
//!     cargo run --release -p simgen --example mitsuba_depth -- OUT_DIR [OBJECTS] [WIDTH HEIGHT]

use std::path::PathBuf;

use render::accel::{Backend, build};
use render::depth::render_depth;
use render::fixtures::clutter::{cameras, clutter_scene};
use render::mitsuba;
use render::output::write_depth_npy;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let out = PathBuf::from(
        args.first()
            .ok_or("usage: mitsuba_depth OUT_DIR [OBJECTS] [WIDTH HEIGHT]")?,
    );
    let objects: usize = args.get(1).map_or(Ok(100), |s| s.parse())?;
    let (w, h): (u32, u32) = match (args.get(2), args.get(3)) {
        (Some(w), Some(h)) => (w.parse()?, h.parse()?),
        _ => (320, 240),
    };
    let mesh = clutter_scene(objects, 11);
    let cams = cameras(3, rgbd::Intrinsics::PRIMESENSE_640X480.resized(w, h), 12);
    mitsuba::export(&out, &mesh, &cams)?;
    let mut backends = vec![Backend::Obvhs];
    if cfg!(feature = "embree") {
        backends.push(Backend::Embree);
    }
    for b in backends {
        let caster = build(b, &mesh)?;
        for (i, cam) in cams.iter().enumerate() {
            write_depth_npy(
                &out.join(format!("depth_{b}_{i}.npy")),
                &render_depth(caster.as_ref(), cam),
            )?;
        }
    }
    println!(
        "{}: {} triangles, {} cameras at {w}x{h}",
        out.display(),
        mesh.triangles.len(),
        cams.len()
    );
    Ok(())
}
