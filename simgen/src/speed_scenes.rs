//! The scenes the renderer's speed is timed on, by name, each with its camera: the
//! Cornell test scenes at 80x60 (what `reference/speed_report.py` compares with
//! Mitsuba) and scene 0 of the default Sim-RGBD configuration at the dataset's
//! 640x480 (the workload the dataset renders).

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use render::camera::PinholeCamera;
use render::camera::look_at;
use render::fixtures::scenes::{cornell, cornell_eye, cornell_glossy, cornell_textured, open_sky};
use render::scene::Scene;

use crate::config::GenerateConfig;
use crate::objects::procedural::ProceduralLibrary;
use crate::poses::sample_pair;
use crate::recipe::{build_scene, with_lights};

/// The names [`speed_scene`] knows.
pub const SPEED_SCENES: [&str; 5] = ["diffuse", "glossy", "textured", "sky", "simrgbd"];

/// Why [`speed_scene`] gives no scene.
#[derive(Debug, thiserror::Error)]
pub enum SpeedSceneError {
    /// Not one of [`SPEED_SCENES`].
    #[error("unknown scene {0:?} (one of {names})", names = SPEED_SCENES.join(", "))]
    Unknown(String),
    /// The Sim-RGBD scene's objects did not load.
    #[error(transparent)]
    Load(#[from] crate::objects::LoadError),
}

/// Scene `name` of [`SPEED_SCENES`] and its camera:
/// - `diffuse`, `glossy`, `textured`, `sky`: [`cornell`], [`cornell_glossy`],
///   [`cornell_textured`] and [`open_sky`] from [`cornell_eye`] at 80x60;
/// - `simrgbd`: scene 0 of [`GenerateConfig::default`] (400 procedural objects between
///   the nested boxes, 253k triangles, 3 ceiling lights) from the first camera of its
///   first sampled pair, at the configuration's 640x480.
pub fn speed_scene(name: &str) -> Result<(Scene, PinholeCamera), SpeedSceneError> {
    let camera = PinholeCamera {
        intrinsics: rgbd::Intrinsics::PRIMESENSE_640X480.resized(80, 60),
        world_from_camera: look_at(cornell_eye(), Vector3::new(0.0, 0.0, -0.3)),
    };
    let scene = match name {
        "diffuse" => cornell(),
        "glossy" => cornell_glossy(),
        "textured" => cornell_textured(),
        "sky" => open_sky(),
        "simrgbd" => {
            let config = GenerateConfig::default();
            let setup = build_scene(&config.recipe, &ProceduralLibrary::new(), config.seed, 0)?;
            let (world_from_camera, _) =
                sample_pair(&config.pairs, &mut ChaCha8Rng::seed_from_u64(1));
            let camera = PinholeCamera {
                intrinsics: config.intrinsics(),
                world_from_camera,
            };
            return Ok((with_lights(&setup.scene, &setup.lights), camera));
        }
        other => return Err(SpeedSceneError::Unknown(other.to_string())),
    };
    Ok((scene, camera))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_named_scene_has_geometry_and_unknown_names_are_errors() {
        for name in ["diffuse", "glossy", "textured", "sky"] {
            let (scene, camera) = speed_scene(name).unwrap();
            assert!(!scene.mesh.triangles.is_empty(), "{name}");
            assert_eq!(camera.intrinsics.width, 80, "{name}");
        }
        let msg = speed_scene("cornel").err().unwrap().to_string();
        assert!(
            msg.contains("\"cornel\"") && msg.contains("simrgbd"),
            "{msg}"
        );
    }
}
