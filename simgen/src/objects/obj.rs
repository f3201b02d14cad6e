//! Wavefront OBJ + MTL objects through `tobj` (triangulated, single index): one part
//! per material. MTL mapping: `Kd` is the diffuse colour (0.8 when absent); `map_Kd`
//! replaces it by a texture; a specular `Ks` above 0.1 makes a rough plastic whose GGX
//! roughness is `sqrt(2 / (Ns + 2))` (the Phong-to-microfacet rule); `map_d` is an
//! alpha cut-out (inverted for ShapeNet). OBJ is y-up, so vertices are rotated to z-up;
//! its `vt` has v upwards, so v is flipped (texture.rs conventions).
//!
//! Broken input: an unreadable OBJ, a missing or unreadable MTL, a texture file that
//! exists but does not decode, and an MTL or texture named outside the model's root
//! (`../../x`, an absolute path, a symlink out) are errors naming the file; a texture the MTL names but
//! that is absent is a warning (ShapeNet ships many such models) and the part keeps its
//! `Kd` colour.

use std::path::{Path, PathBuf};

use render::scene::{Material, ShadedMesh};
use render::texture::Texture;
use rgbd::containment::{AllowedRoot, Escape};

use super::{LoadError, Object, Part};

/// How to read an OBJ file.
#[derive(Clone, Copy, Debug, Default)]
pub struct ObjOptions {
    /// ShapeNet's convention: `map_d` alpha maps are inverted.
    pub inverted_alpha: bool,
}

/// Every `.obj` file under `root` (recursively, sorted), with its parent folder name as
/// the category.
pub fn find_obj_files(root: &Path) -> Result<Vec<(String, PathBuf)>, LoadError> {
    super::find_files(root, &["obj"])
}

/// Loads an OBJ with its MTL. Every file it names (the MTL, its textures) must lie
/// inside `root` (the model's own folder tree; [`rgbd::containment`]).
pub fn load(
    path: &Path,
    category: &str,
    options: ObjOptions,
    root: &Path,
) -> Result<Object, LoadError> {
    super::without_panics(path, "the OBJ/MTL reader (tobj)", || {
        load_unguarded(path, category, options, root)
    })
}

fn load_unguarded(
    path: &Path,
    category: &str,
    options: ObjOptions,
    root: &Path,
) -> Result<Object, LoadError> {
    let allowed = AllowedRoot::new(root);
    allowed
        .check(path)
        .map_err(|e| LoadError::new(path, e.to_string()))?;
    let (models, materials) = read_obj(path, &allowed)?;
    let (materials, textures) = convert_materials(path, &materials, &allowed, options)?;
    let parts: Vec<Part> = models
        .iter()
        .filter_map(|model| part_of(&model.mesh, &materials))
        .collect();
    if parts.is_empty() {
        return Err(LoadError::new(path, "no triangles"));
    }
    Ok(Object {
        category: category.into(),
        source: path.display().to_string(),
        parts,
        textures,
    })
}

/// The models and MTL materials of the OBJ file `path`, every file it names kept
/// inside `allowed`.
fn read_obj(
    path: &Path,
    allowed: &AllowedRoot,
) -> Result<(Vec<tobj::Model>, Vec<tobj::Material>), LoadError> {
    let escaped = |e: Escape| LoadError::new(path, e.to_string());
    let text = std::fs::read_to_string(path).map_err(|e| LoadError::new(path, e.to_string()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mtl_escape = std::cell::RefCell::new(None);
    let (models, materials) = tobj::load_obj_buf(
        &mut text.as_bytes(),
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
        |mtl| match allowed.join(dir, &mtl.to_string_lossy()) {
            Ok(p) => tobj::load_mtl(p),
            Err(e) => {
                *mtl_escape.borrow_mut() = Some(e);
                Err(tobj::LoadError::OpenFileFailed)
            }
        },
    )
    .map_err(|e| LoadError::new(path, format!("not a readable OBJ file: {e}")))?;
    if let Some(e) = mtl_escape.into_inner() {
        return Err(escaped(e));
    }
    let names_mtl = text.lines().any(|l| l.trim_start().starts_with("mtllib"));
    let materials = match materials {
        Ok(m) => m,
        Err(e) if names_mtl => {
            return Err(LoadError::new(
                path,
                format!("its MTL file cannot be read: {e}"),
            ));
        }
        Err(_) => Vec::new(),
    };
    Ok((models, materials))
}

/// The OBJ file `path`'s MTL materials as ours (Kd diffuse, or a plastic when Ks is
/// bright, its roughness from Ns), with the textures they load. A texture that is
/// missing is a warning; one outside `allowed` an error.
fn convert_materials(
    path: &Path,
    materials: &[tobj::Material],
    allowed: &AllowedRoot,
    options: ObjOptions,
) -> Result<(Vec<Material>, Vec<Texture>), LoadError> {
    let escaped = |e: Escape| LoadError::new(path, e.to_string());
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut textures: Vec<Texture> = Vec::new();
    let mut warnings = Vec::new();
    let mut converted: Vec<Material> = Vec::new();
    for m in materials {
        let kd = m.diffuse.unwrap_or([0.8; 3]).map(|c| c.clamp(0.0, 1.0));
        let ks = m.specular.unwrap_or([0.0; 3]);
        let mut material = if ks.iter().fold(0.0f32, |a, b| a.max(*b)) > 0.1 {
            let ns = m.shininess.unwrap_or(10.0).max(0.0);
            Material::plastic(kd, (2.0 / (ns + 2.0)).sqrt().clamp(0.02, 1.0))
        } else {
            Material::diffuse(kd)
        };
        if let Some(t) = &m.diffuse_texture {
            let p = allowed.join(dir, t).map_err(escaped)?;
            if p.exists() {
                let tex = Texture::load(&p).map_err(|e| LoadError::new(&p, e.to_string()))?;
                textures.push(tex);
                material.color = [1.0; 3];
                material.color_map = Some((textures.len() - 1) as u32);
            } else {
                warnings.push(format!(
                    "{}: texture {} is missing; using Kd",
                    path.display(),
                    p.display()
                ));
            }
        }
        if let Some(t) = &m.dissolve_texture {
            let p = allowed.join(dir, t).map_err(escaped)?;
            if p.exists() {
                let tex = Texture::load_scalar(&p, options.inverted_alpha)
                    .map_err(|e| LoadError::new(&p, e.to_string()))?;
                textures.push(tex);
                material.alpha_map = Some((textures.len() - 1) as u32);
            } else {
                warnings.push(format!(
                    "{}: alpha map {} is missing",
                    path.display(),
                    p.display()
                ));
            }
        }
        converted.push(material);
    }
    for w in &warnings {
        log::warn!("{w}");
    }
    Ok((converted, textures))
}

/// One OBJ model's mesh as a part: y-up to z-up, flipped v, its material (or grey);
/// `None` when it has no triangles.
fn part_of(mesh: &tobj::Mesh, materials: &[Material]) -> Option<Part> {
    let n = mesh.positions.len() / 3;
    let mut sm = ShadedMesh::default();
    // y-up to z-up: (x, y, z) -> (x, -z, y).
    sm.mesh.positions = (0..n)
        .map(|i| {
            let p = &mesh.positions[3 * i..3 * i + 3];
            [p[0], -p[2], p[1]]
        })
        .collect();
    if mesh.normals.len() == 3 * n {
        sm.normals = (0..n)
            .map(|i| {
                let q = &mesh.normals[3 * i..3 * i + 3];
                [q[0], -q[2], q[1]]
            })
            .collect();
    }
    if mesh.texcoords.len() == 2 * n {
        sm.uvs = (0..n)
            .map(|i| [mesh.texcoords[2 * i], 1.0 - mesh.texcoords[2 * i + 1]])
            .collect();
    }
    sm.mesh.triangles = mesh
        .indices
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    if sm.mesh.triangles.is_empty() {
        return None;
    }
    let material = mesh
        .material_id
        .and_then(|i| materials.get(i).copied())
        .unwrap_or_else(|| Material::diffuse([0.8; 3]));
    Some(Part { mesh: sm, material })
}

/// [`load`] with plain OBJ conventions, its files kept inside the library's `root`
/// (for [`super::FileLibrary`]).
pub fn load_plain(path: &Path, category: &str, root: &Path) -> Result<Object, LoadError> {
    load(path, category, ObjOptions::default(), root)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn write_png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 4]) {
        let img = image::RgbaImage::from_fn(w, h, |x, y| image::Rgba(f(x, y)));
        img.save(path).unwrap();
    }

    #[test]
    fn obj_with_mtl_texture_and_alpha_loads_as_z_up_parts() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("m.obj"),
            "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 2 0\nv 0 2 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n\
             usemtl red\nf 1/1/1 2/2/1 3/3/1\nusemtl tex\nf 1/1/1 3/3/1 4/4/1\n",
        )
        .unwrap();
        std::fs::write(
            d.join("m.mtl"),
            "newmtl red\nKd 0.9 0.1 0.1\nKs 0.5 0.5 0.5\nNs 98\nnewmtl tex\nKd 1 1 1\nmap_Kd images/t.png\nmap_d images\\a.png\n",
        )
        .unwrap();
        std::fs::create_dir(d.join("images")).unwrap();
        write_png(&d.join("images/t.png"), 2, 2, |x, _| {
            if x == 0 {
                [255, 0, 0, 255]
            } else {
                [0, 0, 255, 255]
            }
        });
        write_png(&d.join("images/a.png"), 2, 2, |_, y| {
            if y == 0 {
                [0, 0, 0, 255]
            } else {
                [255, 255, 255, 255]
            }
        });
        let o = load(
            &d.join("m.obj"),
            "thing",
            ObjOptions {
                inverted_alpha: true,
            },
            d,
        )
        .unwrap();
        assert_eq!(o.parts.len(), 2);
        // y-up (0, 2, 0) becomes z-up (0, 0, 2).
        assert!(
            o.parts
                .iter()
                .any(|p| p.mesh.mesh.positions.contains(&[0.0, 0.0, 2.0]))
        );
        assert_eq!(o.parts[0].mesh.normals[0], [0.0, -1.0, 0.0]);
        let red = o
            .parts
            .iter()
            .find(|p| p.material.color_map.is_none())
            .unwrap();
        assert!(
            matches!(red.material.bsdf, render::materials::Bsdf::RoughPlastic(p) if (p.alpha - 0.1414).abs() < 1e-3)
        );
        let tex = o
            .parts
            .iter()
            .find(|p| p.material.color_map.is_some())
            .unwrap();
        let t = &o.textures[tex.material.color_map.unwrap() as usize];
        assert_eq!(t.texel(0)[0], 1.0, "sRGB red decodes to linear 1");
        // Inverted alpha: the black top row is opaque.
        let a = &o.textures[tex.material.alpha_map.unwrap() as usize];
        assert_eq!(a.texel(0)[3], 1.0);
        assert_eq!(a.texel(2)[3], 0.0);
        // OBJ v = 1 (top of the image) maps to our v = 0.
        assert!(tex.mesh.uvs.contains(&[1.0, 0.0]));
    }

    #[test]
    fn broken_objects_are_errors_naming_the_file_and_missing_textures_are_tolerated() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("nomtl.obj"),
            "mtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        )
        .unwrap();
        let e = load_plain(&d.join("nomtl.obj"), "x", d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nomtl.obj") && e.contains("MTL"), "{e}");
        std::fs::write(d.join("bad.obj"), "v 0 0\nf 1 2 3 4 5\n").unwrap();
        assert!(
            load_plain(&d.join("bad.obj"), "x", d)
                .unwrap_err()
                .to_string()
                .contains("bad.obj")
        );
        std::fs::write(
            d.join("t.obj"),
            "mtllib t.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n",
        )
        .unwrap();
        std::fs::write(
            d.join("t.mtl"),
            "newmtl a\nKd 0.2 0.3 0.4\nmap_Kd missing.jpg\n",
        )
        .unwrap();
        let o = load_plain(&d.join("t.obj"), "x", d).unwrap();
        assert_eq!(o.parts[0].material.color, [0.2, 0.3, 0.4]);
        std::fs::write(d.join("corrupt.png"), b"garbage").unwrap();
        std::fs::write(d.join("t.mtl"), "newmtl a\nmap_Kd corrupt.png\n").unwrap();
        let e = load_plain(&d.join("t.obj"), "x", d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("corrupt.png"), "{e}");
    }

    #[test]
    fn an_mtl_or_texture_named_outside_the_model_root_is_an_error_naming_both() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("model");
        let models = root.join("models");
        std::fs::create_dir_all(&models).unwrap();
        std::fs::create_dir_all(root.join("images")).unwrap();
        write_png(&dir.path().join("secret.png"), 1, 1, |_, _| [1, 2, 3, 255]);
        write_png(&root.join("images/t.png"), 1, 1, |_, _| [1, 2, 3, 255]);
        std::fs::write(dir.path().join("outside.mtl"), "newmtl a\nKd 1 0 0\n").unwrap();
        let obj = models.join("m.obj");
        let body = "v 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n";
        let load_with = |mtl_line: &str, mtl: &str| {
            std::fs::write(models.join("m.mtl"), mtl).unwrap();
            std::fs::write(&obj, format!("{mtl_line}\n{body}")).unwrap();
            load_plain(&obj, "x", &root)
        };
        // ShapeNet's `../images/` stays inside the model root and loads.
        let ok = load_with("mtllib m.mtl", "newmtl a\nmap_Kd ../images/t.png\n").unwrap();
        assert_eq!(ok.textures.len(), 1);
        for (mtl_line, mtl, named) in [
            ("mtllib ../../outside.mtl", "", "outside.mtl"),
            (
                "mtllib m.mtl",
                "newmtl a\nmap_Kd ../../secret.png\n",
                "secret.png",
            ),
            (
                "mtllib m.mtl",
                "newmtl a\nmap_d ../../gone.png\n",
                "gone.png",
            ),
            (
                "mtllib m.mtl",
                "newmtl a\nmap_Kd /etc/hostname\n",
                "hostname",
            ),
        ] {
            let e = load_with(mtl_line, mtl).unwrap_err().to_string();
            assert!(
                e.contains("m.obj") && e.contains(named) && e.contains("outside its allowed root"),
                "{e}"
            );
        }
        std::os::unix::fs::symlink(dir.path().join("secret.png"), root.join("images/l.png"))
            .unwrap();
        let e = load_with("mtllib m.mtl", "newmtl a\nmap_Kd ../images/l.png\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("resolves to") && e.contains("secret.png"), "{e}");
    }

    #[test]
    fn the_library_walk_refuses_a_symlink_out_and_survives_a_loop() {
        let dir = tempfile::tempdir().unwrap();
        let lib = dir.path().join("lib");
        std::fs::create_dir_all(lib.join("chair")).unwrap();
        std::fs::write(
            lib.join("chair/a.obj"),
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
        )
        .unwrap();
        std::os::unix::fs::symlink(&lib, lib.join("chair/loop")).unwrap();
        let found = find_obj_files(&lib).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
        std::fs::create_dir_all(dir.path().join("elsewhere")).unwrap();
        std::os::unix::fs::symlink(dir.path().join("elsewhere"), lib.join("out")).unwrap();
        let e = find_obj_files(&lib).unwrap_err().to_string();
        assert!(
            e.contains("out") && e.contains("outside its allowed root"),
            "{e}"
        );
    }

    #[test]
    fn an_mtl_colour_with_two_numbers_is_an_error_not_a_panic() {
        // Found by tests/fuzz/: tobj 4.0.5 unwraps a two-number `Kd`.
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("m.obj"),
            "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n",
        )
        .unwrap();
        std::fs::write(d.join("m.mtl"), "newmtl a\nKd 0.1 0.1\n").unwrap();
        let e = load_plain(&d.join("m.obj"), "x", d)
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.obj") && e.contains("panicked"), "{e}");
    }
}
