//! A scene for Mitsuba 3: the mesh as binary PLY and the cameras as JSON that
//! `simgen/reference/mitsuba_depth.py` turns into Mitsuba sensors.
//!
//! Camera conversion (RENDERER.md §1.1): Mitsuba's camera frame is OpenCV's rotated
//! 180 degrees about z (x left, y up, z forward), so `to_world = world_from_camera *
//! diag(-1, -1, 1)`; its field of view is along x with the principal point at the image
//! centre, so only cameras with `fx == fy` and `(cx, cy) = (W/2 - 0.5, H/2 - 0.5)` can be
//! exported; others are an error rather than a silently different image.

use std::io::Write;
use std::path::Path;

use std::collections::BTreeMap;

use crate::accel::TriangleMesh;
use crate::camera::PinholeCamera;
use crate::integrator::RenderSettings;
use crate::output::write_color_exr;
use crate::scene::Scene;
use crate::texture::Texture;

/// Writes `mesh` as little-endian binary PLY (float x y z; uchar-int faces).
pub fn write_ply(path: &Path, mesh: &TriangleMesh) -> rgbd::Result<()> {
    rgbd::io::atomic_write(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
            mesh.positions.len(),
            mesh.triangles.len()
        )?;
        for p in &mesh.positions {
            for c in p {
                w.write_all(&c.to_le_bytes())?;
            }
        }
        for t in &mesh.triangles {
            w.write_all(&[3u8])?;
            for i in t {
                w.write_all(&(*i as i32).to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// A camera that Mitsuba's perspective sensor cannot represent ([`sensor`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SensorError {
    /// Different focal lengths along x and y.
    #[error("Mitsuba's perspective sensor needs fx == fy, got {fx} and {fy}")]
    Anisotropic {
        /// Along x, pixels.
        fx: f64,
        /// Along y, pixels.
        fy: f64,
    },
    /// A principal point off the image centre.
    #[error(
        "Mitsuba's perspective sensor has its principal point at the centre; got ({}, {}) for {}x{}",
        .0.cx, .0.cy, .0.width, .0.height
    )]
    OffCentre(rgbd::Intrinsics),
}

/// The Mitsuba sensor of a camera: `{width, height, fov_x_deg, to_world (row-major
/// 4x4)}`, or why it cannot be represented.
pub fn sensor(camera: &PinholeCamera) -> Result<serde_json::Value, SensorError> {
    let k = &camera.intrinsics;
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    if (k.fx - k.fy).abs() > 1e-9 * k.fx {
        return Err(SensorError::Anisotropic { fx: k.fx, fy: k.fy });
    }
    if (k.cx - (w / 2.0 - 0.5)).abs() > 1e-9 || (k.cy - (h / 2.0 - 0.5)).abs() > 1e-9 {
        return Err(SensorError::OffCentre(*k));
    }
    let fov_x_deg = 2.0 * (w / 2.0 / k.fx).atan().to_degrees();
    let mut m = camera.world_from_camera.matrix();
    for r in 0..3 {
        m[(r, 0)] = -m[(r, 0)];
        m[(r, 1)] = -m[(r, 1)];
    }
    let to_world: Vec<Vec<f64>> = (0..4)
        .map(|r| (0..4).map(|c| m[(r, c)]).collect())
        .collect();
    Ok(serde_json::json!({
        "width": k.width,
        "height": k.height,
        "fov_x_deg": fov_x_deg,
        "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
        "to_world": to_world,
    }))
}

/// Writes `scene.ply` and `cameras.json` into `dir`.
pub fn export(dir: &Path, mesh: &TriangleMesh, cameras: &[PinholeCamera]) -> rgbd::Result<()> {
    write_ply(&dir.join("scene.ply"), mesh)?;
    let sensors = cameras
        .iter()
        .map(sensor)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| rgbd::Error::invalid(dir, e.to_string()))?;
    let json = serde_json::to_string_pretty(
        &serde_json::json!({ "mesh": "scene.ply", "cameras": sensors }),
    )
    .expect("serialisable");
    rgbd::io::atomic_write_bytes(&dir.join("cameras.json"), json.as_bytes())
}

/// Writes one triangle group of `scene` as binary PLY with per-corner normals (when
/// the scene has them) and UVs, each triangle with its own three vertices.
fn write_group_ply(path: &Path, scene: &Scene, triangles: &[usize]) -> rgbd::Result<()> {
    let smooth = triangles.iter().any(|&t| {
        scene.mesh.triangles[t]
            .iter()
            .all(|&k| scene.normals[k as usize] != [0.0; 3])
    });
    rgbd::io::atomic_write(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
            triangles.len() * 3
        )?;
        if smooth {
            write!(
                w,
                "property float nx\nproperty float ny\nproperty float nz\n"
            )?;
        }
        write!(
            w,
            "property float u\nproperty float v\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
            triangles.len()
        )?;
        for &t in triangles {
            let tri = scene.mesh.triangles[t];
            let [a, b, c] = scene.mesh.corners(t);
            let ng = {
                let e1 = [0, 1, 2].map(|k| f64::from(b[k] - a[k]));
                let e2 = [0, 1, 2].map(|k| f64::from(c[k] - a[k]));
                let n = [
                    e1[1] * e2[2] - e1[2] * e2[1],
                    e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0],
                ];
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-30);
                n.map(|x| (x / len) as f32)
            };
            for k in tri {
                for c in scene.mesh.positions[k as usize] {
                    w.write_all(&c.to_le_bytes())?;
                }
                if smooth {
                    let n = scene.normals[k as usize];
                    let n = if n == [0.0; 3] { ng } else { n };
                    for c in n {
                        w.write_all(&c.to_le_bytes())?;
                    }
                }
                for c in scene.uvs[k as usize] {
                    w.write_all(&c.to_le_bytes())?;
                }
            }
        }
        for i in 0..triangles.len() as i32 {
            w.write_all(&[3u8])?;
            for k in 0..3 {
                w.write_all(&(3 * i + k).to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// Writes a texture as a linear float EXR (Mitsuba reads it with `raw = true`), each
/// texel multiplied by `tint`.
fn write_texture_exr(path: &Path, texture: &Texture, tint: [f32; 3]) -> rgbd::Result<()> {
    let rgb: Vec<[f32; 3]> = texture
        .texels()
        .map(|t| [0, 1, 2].map(|k| t[k] * tint[k]))
        .collect();
    write_color_exr(path, texture.width, texture.height, &rgb)
}

/// Writes a full [`Scene`] for Mitsuba: one PLY per (material, emission) group (with
/// shading normals and UVs) and `scene.json` with each group's BSDF (exported
/// `twosided`, as our BSDFs are; textured colours as linear EXR bitmaps with the
/// constant colour multiplied in) and area-emitter radiance (one-sided along the face
/// normal, as here), the constant or image environment, the cameras and the
/// integrator settings (Mitsuba's `path` integrator with the same `max_depth` and
/// `rr_depth`). Alpha cut-outs are refused: Mitsuba's `mask` is stochastic where
/// our cut-outs are a deterministic threshold (they are tested analytically).
pub fn export_scene(
    dir: &Path,
    scene: &Scene,
    cameras: &[PinholeCamera],
    settings: &RenderSettings,
) -> rgbd::Result<()> {
    scene
        .validate()
        .map_err(|e| rgbd::Error::invalid(dir, e.to_string()))?;
    if scene.has_cutouts() {
        return Err(rgbd::Error::invalid(
            dir,
            "alpha cut-outs cannot be exported to Mitsuba (its mask BSDF is stochastic)",
        ));
    }
    let mut groups: BTreeMap<(u32, [u32; 3]), Vec<usize>> = BTreeMap::new();
    for t in 0..scene.mesh.triangles.len() {
        let e = scene.emission_of[t].map(f32::to_bits);
        groups.entry((scene.material_of[t], e)).or_default().push(t);
    }
    let mut meshes = Vec::new();
    for (k, ((material, emission), tris)) in groups.into_iter().enumerate() {
        let file = format!("mesh_{k}.ply");
        write_group_ply(&dir.join(&file), scene, &tris)?;
        let m = &scene.materials[material as usize];
        let color = match m.color_map {
            None => serde_json::json!({ "rgb": m.color }),
            Some(t) => {
                let tex = format!("texture_{k}.exr");
                write_texture_exr(&dir.join(&tex), &scene.textures[t as usize], m.color)?;
                serde_json::json!({ "bitmap": tex })
            }
        };
        let bsdf = m.bsdf.model().mitsuba(color);
        meshes.push(serde_json::json!({
            "file": file,
            "bsdf": bsdf,
            "emission": emission.map(f32::from_bits),
        }));
    }
    let environment = match &scene.environment_map {
        None => serde_json::json!({ "constant": scene.environment }),
        Some(env) => {
            write_texture_exr(
                &dir.join("environment.exr"),
                &scene.textures[env.texture as usize],
                scene.environment,
            )?;
            // Mitsuba's to_world maps the environment frame to the world.
            let w = env.env_from_world.transpose();
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|r| {
                    (0..4)
                        .map(|c| match (r, c) {
                            (3, 3) => 1.0,
                            (3, _) | (_, 3) => 0.0,
                            _ => w[(r, c)],
                        })
                        .collect()
                })
                .collect();
            serde_json::json!({ "bitmap": "environment.exr", "to_world": rows })
        }
    };
    let sensors = cameras
        .iter()
        .map(sensor)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| rgbd::Error::invalid(dir, e.to_string()))?;
    let json = serde_json::json!({
        "meshes": meshes,
        "environment": environment,
        "cameras": sensors,
        "max_depth": settings.max_depth,
        "rr_depth": settings.rr_depth,
        "spp": settings.spp,
    });
    let text = serde_json::to_string_pretty(&json).expect("serialisable");
    rgbd::io::atomic_write_bytes(&dir.join("scene.json"), text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rgbd::{Intrinsics, Pose};

    #[test]
    fn off_centre_cameras_are_refused_and_axes_flip() {
        let mut camera = PinholeCamera {
            intrinsics: Intrinsics::PRIMESENSE_640X480,
            world_from_camera: Pose::identity(),
        };
        let s = sensor(&camera).unwrap();
        assert_eq!(s["to_world"][0][0], -1.0);
        assert_eq!(s["to_world"][1][1], -1.0);
        assert_eq!(s["to_world"][2][2], 1.0);
        assert!(
            (s["fov_x_deg"].as_f64().unwrap() - 2.0 * (320.0f64 / 525.0).atan().to_degrees()).abs()
                < 1e-12
        );
        camera.intrinsics.cx = 318.6;
        assert_eq!(
            sensor(&camera).unwrap_err(),
            SensorError::OffCentre(camera.intrinsics)
        );
        camera.intrinsics.cx = 319.5;
        camera.intrinsics.fy = 500.0;
        assert_eq!(
            sensor(&camera).unwrap_err().to_string(),
            "Mitsuba's perspective sensor needs fx == fy, got 525 and 500"
        );
    }
}
