//! The camera path of a scene. In pairs mode, each pair's candidates are drawn from
//! (seed, scene, pair, attempt) until one's overlap, decided on depth before any colour
//! sample is spent, exceeds the threshold; its second frame gets the pair's lighting
//! change. In sequence mode, one smooth trajectory.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use render::accel::{self, Backend, Layered, RayCaster};
use render::camera::PinholeCamera;
use render::depth::render_depth;
use render::sampler::hash64;
use render::scene::Scene;
use render::trace::SceneCaster;
use rgbd::Pose;
use rgbd::progress::Progress;

use crate::config::{GenerateConfig, GenerateError};
use crate::manifest::{LightChange, PairRecord};
use crate::poses::{sample_pair, sequence};
use crate::recipe::{CeilingLight, SceneSetup, light_mesh, with_lights};

/// A frame to render: its camera and the lights it sees.
pub(crate) struct Frame {
    /// The camera pose.
    pub(crate) world_from_camera: Pose,
    /// The ceiling lights of this frame.
    pub(crate) lights: Vec<CeilingLight>,
}

/// A caster over `base` (built once per scene) plus this frame's lights.
pub(crate) fn lit<'a>(
    setup: &SceneSetup,
    base: &'a dyn RayCaster,
    lights: &[CeilingLight],
) -> (Scene, Layered<'a>) {
    let scene = with_lights(&setup.scene, lights);
    let (mesh, _) = light_mesh(lights);
    let overlay = accel::build(Backend::BruteForce, &mesh).expect("light quads are valid");
    (
        scene,
        Layered {
            base,
            overlay,
            overlay_offset: setup.scene.mesh.triangles.len() as u32,
        },
    )
}

fn jitter_lights(
    base: &[CeilingLight],
    strength: f64,
    half: [f64; 3],
    rng: &mut impl Rng,
) -> (Vec<CeilingLight>, Vec<LightChange>) {
    let mut out = Vec::new();
    let mut changes = Vec::new();
    for l in base {
        let mut s = |r: f64| 1.0 + strength * r * rng.random_range(-1.0..1.0);
        let change = LightChange {
            intensity_scale: s(1.0),
            color_scale: [s(0.3), s(0.3), s(0.3)],
            offset_m: [0, 1].map(|_| strength * rng.random_range(-1.0..1.0)),
        };
        let mut m = *l;
        for k in 0..3 {
            m.radiance[k] =
                (f64::from(l.radiance[k]) * change.intensity_scale * change.color_scale[k]) as f32;
        }
        for (k, h) in half.iter().take(2).enumerate() {
            let limit = h - l.size_m[k] / 2.0;
            m.centre_m[k] = (l.centre_m[k] + change.offset_m[k]).clamp(-limit, limit);
        }
        out.push(m);
        changes.push(change);
    }
    (out, changes)
}

/// The candidate search of a pairs-mode scene: for each pair, candidates are drawn
/// from (seed, scene, pair, attempt) until one's overlap exceeds the threshold.
/// `rejected_pairs` counts the candidates turned down (the run's count, shown in
/// `progress`).
pub(crate) fn search_pairs(
    config: &GenerateConfig,
    index: u32,
    setup: &SceneSetup,
    base: &dyn RayCaster,
    rejected_pairs: &mut u32,
    progress: &dyn Progress,
) -> Result<(Vec<Frame>, Vec<PairRecord>), GenerateError> {
    let k = config.intrinsics();
    let (ref_scene, ref_caster) = lit(setup, base, &setup.lights);
    let caster = SceneCaster::new(&ref_scene, &ref_caster);
    let params = rgbd::geometry::overlap::OverlapParams::default();
    let cloud = |pose: &Pose| {
        let depth = render_depth(
            &caster,
            &PinholeCamera {
                intrinsics: k,
                world_from_camera: *pose,
            },
        );
        rgbd::geometry::backproject::backproject(&depth, &k, None)
    };
    let mut frames = Vec::new();
    let mut pairs = Vec::new();
    for p in 0..config.pairs_per_scene {
        let mut best = 0.0f64;
        let mut found = None;
        for attempt in 0..config.max_tries_per_pair {
            let mut rng = ChaCha8Rng::seed_from_u64(hash64(&[
                config.seed,
                0x70616972,
                u64::from(index),
                u64::from(p),
                u64::from(attempt),
            ]));
            let (world_from_src, src_from_ref) = sample_pair(&config.pairs, &mut rng);
            let world_from_ref = world_from_src * src_from_ref;
            let gt_ref_from_src = src_from_ref.inverse();
            let overlap = rgbd::geometry::overlap::overlap_ratio(
                &cloud(&world_from_ref),
                &cloud(&world_from_src),
                &gt_ref_from_src,
                &params,
            );
            best = best.max(overlap);
            if overlap > config.min_overlap {
                let (lights, changes) = if config.lighting_change > 0.0 {
                    jitter_lights(
                        &setup.lights,
                        config.lighting_change,
                        config.recipe.outer_half_m,
                        &mut rng,
                    )
                } else {
                    (setup.lights.clone(), Vec::new())
                };
                found = Some((
                    world_from_ref,
                    world_from_src,
                    gt_ref_from_src,
                    overlap,
                    attempt,
                    lights,
                    changes,
                ));
                break;
            }
            *rejected_pairs += 1;
        }
        let Some((w_ref, w_src, gt, overlap, rejected, lights, changes)) = found else {
            return Err(GenerateError::NoPair {
                scene: index,
                pair: p,
                min_overlap: config.min_overlap,
                tries: config.max_tries_per_pair,
                best,
            });
        };
        frames.push(Frame {
            world_from_camera: w_ref,
            lights: setup.lights.clone(),
        });
        frames.push(Frame {
            world_from_camera: w_src,
            lights,
        });
        pairs.push(PairRecord {
            reference: 2 * p,
            source: 2 * p + 1,
            gt_ref_from_src: gt.row_major(),
            overlap,
            rejected,
            lighting_change: changes,
        });
        progress.status(&format!(
            "scene {index}: pairs {}/{} found, {} rejected",
            p + 1,
            config.pairs_per_scene,
            rejected_pairs
        ));
    }
    Ok((frames, pairs))
}

/// The frames of a sequence-mode scene: its trajectory, under the scene's lights.
pub(crate) fn sequence_frames(
    config: &GenerateConfig,
    index: u32,
    setup: &SceneSetup,
) -> Vec<Frame> {
    let mut rng = ChaCha8Rng::seed_from_u64(hash64(&[config.seed, 0x73657175, u64::from(index)]));
    sequence(&config.sequence, &mut rng)
        .into_iter()
        .map(|world_from_camera| Frame {
            world_from_camera,
            lights: setup.lights.clone(),
        })
        .collect()
}
