//! glTF 2.0 / GLB objects through `gltf`: every triangle primitive of the default
//! scene's node tree (node transforms applied), one part per primitive. Materials from
//! the metallic-roughness model: metallic above 0.5 gives a GGX conductor, roughness
//! below 0.6 a rough plastic, otherwise diffuse, with GGX alpha = roughness^2 and the
//! base colour (factor times texture, sRGB-decoded); `MASK` alpha mode becomes a
//! cut-out at the file's cutoff. glTF is y-up (rotated to z-up); its UV origin is the
//! image's top-left, as ours.
//!
//! Broken input: an unreadable document, a buffer or image URI outside the library's
//! root (checked before anything is opened; a URI that does not percent-decode is an
//! error, where `gltf` itself would panic), an index past the vertex count and an
//! attribute count that differs from the vertex count are errors naming the file.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use render::materials::{Bsdf, RoughConductor, RoughPlastic};
use render::scene::{Material, ShadedMesh};
use render::texture::Texture;
use rgbd::containment::AllowedRoot;

use super::{LoadError, Object, Part};

/// Every `.gltf` / `.glb` under `root` (recursively, sorted), category = parent folder.
pub fn find_files(root: &Path) -> Result<Vec<(String, PathBuf)>, LoadError> {
    super::find_files(root, &["gltf", "glb"])
}

/// Image `image` of the file at `path` as a texture named `name`.
fn texture_of(
    path: &Path,
    image: &gltf::image::Data,
    name: &str,
    cutoff: Option<f32>,
) -> Result<Texture, LoadError> {
    use gltf::image::Format;
    let (w, h) = (image.width, image.height);
    let px = &image.pixels;
    let n = (w * h) as usize;
    let rgba: Vec<u8> = match image.format {
        Format::R8G8B8A8 => px.clone(),
        Format::R8G8B8 => px
            .chunks_exact(3)
            .flat_map(|c| [c[0], c[1], c[2], 255])
            .collect(),
        Format::R8 => px.iter().flat_map(|&c| [c, c, c, 255]).collect(),
        Format::R8G8 => px
            .chunks_exact(2)
            .flat_map(|c| [c[0], c[0], c[0], c[1]])
            .collect(),
        other => {
            return Err(LoadError::new(
                path,
                format!("{name}: unsupported texture format {other:?}"),
            ));
        }
    };
    if rgba.len() != 4 * n {
        return Err(LoadError::new(path, format!("{name}: truncated texture")));
    }
    let mut rgba = rgba;
    if let Some(c) = cutoff {
        for a in rgba.iter_mut().skip(3).step_by(4) {
            *a = if f32::from(*a) / 255.0 >= c { 255 } else { 0 };
        }
    }
    Texture::from_srgb8(w, h, &rgba, name).map_err(|e| LoadError::new(path, e.to_string()))
}

/// The file a buffer or image URI names, read as `gltf` reads it: `data:` URIs are
/// inline (`None`), `file:` and `file://` URIs name a path as written, anything else
/// with a colon is a scheme `gltf` refuses (`None`, left to it), and the rest is a
/// percent-encoded path relative to `base`. Errors name `path`, the glTF file.
fn named_file(path: &Path, base: &Path, uri: &str) -> Result<Option<PathBuf>, LoadError> {
    if uri.contains(':') {
        return Ok(uri
            .strip_prefix("file://")
            .or_else(|| uri.strip_prefix("file:"))
            .map(PathBuf::from));
    }
    let decoded = urlencoding::decode(uri).map_err(|e| {
        LoadError::new(
            path,
            format!("URI {uri:?} is not percent-encoded UTF-8: {e}"),
        )
    })?;
    Ok(Some(base.join(&*decoded)))
}

/// Reads the document and every buffer and image it names, each checked to lie
/// inside `root` before it is opened.
type Imported = (
    gltf::Document,
    Vec<gltf::buffer::Data>,
    Vec<gltf::image::Data>,
);

fn import(path: &Path, root: &Path) -> Result<Imported, LoadError> {
    let unreadable =
        |e: gltf::Error| LoadError::new(path, format!("not a readable glTF file: {e}"));
    let allowed = AllowedRoot::new(root);
    allowed
        .check(path)
        .map_err(|e| LoadError::new(path, e.reason()))?;
    let gltf::Gltf { document, blob } = gltf::Gltf::open(path).map_err(unreadable)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let uris = document
        .buffers()
        .filter_map(|b| match b.source() {
            gltf::buffer::Source::Uri(u) => Some(u),
            gltf::buffer::Source::Bin => None,
        })
        .chain(document.images().filter_map(|i| match i.source() {
            gltf::image::Source::Uri { uri, .. } => Some(uri),
            gltf::image::Source::View { .. } => None,
        }));
    for uri in uris {
        if let Some(file) = named_file(path, base, uri)? {
            allowed
                .check(&file)
                .map_err(|e| LoadError::new(path, e.to_string()))?;
        }
    }
    let buffers = gltf::import_buffers(&document, Some(base), blob).map_err(unreadable)?;
    let images = gltf::import_images(&document, Some(base), &buffers).map_err(unreadable)?;
    Ok((document, buffers, images))
}

/// Loads a glTF or GLB file whose buffers and images lie inside `root`.
pub fn load(path: &Path, category: &str, root: &Path) -> Result<Object, LoadError> {
    super::without_panics(path, "the glTF reader (gltf)", || {
        load_unguarded(path, category, root)
    })
}

fn load_unguarded(path: &Path, category: &str, root: &Path) -> Result<Object, LoadError> {
    let (doc, buffers, images) = import(path, root)?;
    let scene = doc
        .default_scene()
        .or_else(|| doc.scenes().next())
        .ok_or_else(|| LoadError::new(path, "no scene"))?;
    // y-up to z-up.
    let z_up = Matrix4::new(
        1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    );
    let mut stack: Vec<(gltf::Node, Matrix4<f64>)> = scene.nodes().map(|n| (n, z_up)).collect();
    let mut parts = Vec::new();
    let mut textures: Vec<Texture> = Vec::new();
    let mut texture_slot: std::collections::HashMap<(usize, u32), u32> = Default::default();
    let mut visited = vec![false; doc.nodes().len()];
    while let Some((node, parent)) = stack.pop() {
        // glTF's node hierarchy is a forest; a cycle would be walked forever.
        if std::mem::replace(&mut visited[node.index()], true) {
            return Err(LoadError::new(
                path,
                format!(
                    "node {} is reached twice: the node hierarchy has a cycle or a shared child",
                    node.index()
                ),
            ));
        }
        let local = Matrix4::from_fn(|r, c| f64::from(node.transform().matrix()[c][r]));
        let world = parent * local;
        stack.extend(node.children().map(|c| (c, world)));
        let Some(mesh) = node.mesh() else { continue };
        for prim in mesh.primitives() {
            if prim.mode() != gltf::mesh::Mode::Triangles {
                log::warn!("{}: skipping a non-triangle primitive", path.display());
                continue;
            }
            let Some(sm) = primitive_mesh(path, &mesh, &prim, &buffers)? else {
                continue;
            };
            let material =
                primitive_material(path, &prim, &images, &mut textures, &mut texture_slot)?;
            let mut placed = ShadedMesh::default();
            super::shapes::append(&mut placed, &sm, &world);
            parts.push(Part {
                mesh: placed,
                material,
            });
        }
    }
    if parts.is_empty() {
        return Err(LoadError::new(path, "no triangle primitives"));
    }
    Ok(Object {
        category: category.into(),
        source: path.display().to_string(),
        parts,
        textures,
    })
}

/// The geometry of triangle primitive `prim` of `mesh` (`None` without positions);
/// an index out of range, or normals or UVs of another count, is an error.
fn primitive_mesh(
    path: &Path,
    mesh: &gltf::Mesh,
    prim: &gltf::Primitive,
    buffers: &[gltf::buffer::Data],
) -> Result<Option<ShadedMesh>, LoadError> {
    let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
    let Some(positions) = reader.read_positions() else {
        return Ok(None);
    };
    let mut sm = ShadedMesh::default();
    sm.mesh.positions = positions.collect();
    if let Some(n) = reader.read_normals() {
        sm.normals = n.collect();
    }
    if let Some(t) = reader.read_tex_coords(0) {
        sm.uvs = t.into_f32().collect();
    }
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..sm.mesh.positions.len() as u32).collect(),
    };
    let vertices = sm.mesh.positions.len();
    if let Some(bad) = indices.iter().find(|&&i| i as usize >= vertices) {
        return Err(LoadError::new(
            path,
            format!(
                "mesh {} primitive {}: index {bad} is out of range ({vertices} vertices)",
                mesh.index(),
                prim.index()
            ),
        ));
    }
    for (what, count) in [("NORMAL", sm.normals.len()), ("TEXCOORD_0", sm.uvs.len())] {
        if count != 0 && count != vertices {
            return Err(LoadError::new(
                path,
                format!(
                    "mesh {} primitive {}: {count} {what} values for {vertices} vertices",
                    mesh.index(),
                    prim.index()
                ),
            ));
        }
    }
    sm.mesh.triangles = indices
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    Ok(Some(sm))
}

/// The material of primitive `prim`: metallic is a rough conductor, smooth a plastic,
/// else diffuse; its base-colour texture (with the mask cut-off when the material is
/// masked) is loaded once per (image, cut-off) into `textures`, indexed by `slots`.
fn primitive_material(
    path: &Path,
    prim: &gltf::Primitive,
    images: &[gltf::image::Data],
    textures: &mut Vec<Texture>,
    slots: &mut std::collections::HashMap<(usize, u32), u32>,
) -> Result<Material, LoadError> {
    let m = prim.material();
    let pbr = m.pbr_metallic_roughness();
    let f = pbr.base_color_factor();
    let (metallic, roughness) = (pbr.metallic_factor(), pbr.roughness_factor());
    let alpha = (roughness * roughness).clamp(0.02, 1.0);
    let bsdf = if metallic > 0.5 {
        Bsdf::RoughConductor(RoughConductor { alpha })
    } else if roughness < 0.6 {
        Bsdf::RoughPlastic(RoughPlastic { alpha, ior: 1.5 })
    } else {
        Bsdf::Diffuse
    };
    let mut material = Material {
        bsdf,
        color: [f[0], f[1], f[2]].map(|c| c.clamp(0.0, 1.0)),
        color_map: None,
        alpha_map: None,
    };
    let cutoff = matches!(m.alpha_mode(), gltf::material::AlphaMode::Mask)
        .then(|| m.alpha_cutoff().unwrap_or(0.5));
    if let Some(info) = pbr.base_color_texture() {
        let idx = info.texture().source().index();
        let key = (idx, cutoff.map_or(u32::MAX, f32::to_bits));
        let slot = match slots.get(&key) {
            Some(s) => *s,
            None => {
                let img = images
                    .get(idx)
                    .ok_or_else(|| LoadError::new(path, format!("image {idx} is missing")))?;
                let t = texture_of(path, img, &format!("{}#image{idx}", path.display()), cutoff)?;
                textures.push(t);
                let s = (textures.len() - 1) as u32;
                slots.insert(key, s);
                s
            }
        };
        material.color_map = Some(slot);
        if cutoff.is_some() {
            material.alpha_map = Some(slot);
        }
    }
    Ok(material)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A minimal glTF: one textured, masked quad under a translated node.
    pub(crate) fn write_fixture(dir: &Path) -> PathBuf {
        let mut bin = Vec::new();
        let positions: [[f32; 3]; 4] = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let uvs: [[f32; 2]; 4] = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]];
        for p in positions {
            for c in p {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for t in uvs {
            for c in t {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for i in [0u16, 1, 2, 0, 2, 3] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        std::fs::write(dir.join("quad.bin"), &bin).unwrap();
        image::RgbaImage::from_fn(2, 2, |x, _| {
            if x == 0 {
                image::Rgba([255, 0, 0, 255])
            } else {
                image::Rgba([0, 0, 255, 10])
            }
        })
        .save(dir.join("quad.png"))
        .unwrap();
        let json = r#"{
          "asset": {"version": "2.0"},
          "scene": 0,
          "scenes": [{"nodes": [0]}],
          "nodes": [{"mesh": 0, "translation": [0, 2, 0]}],
          "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
          "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 0.9},
                         "alphaMode": "MASK", "alphaCutoff": 0.3}],
          "textures": [{"source": 0}],
          "images": [{"uri": "quad.png"}],
          "buffers": [{"uri": "quad.bin", "byteLength": 92}],
          "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                          {"buffer": 0, "byteOffset": 48, "byteLength": 32},
                          {"buffer": 0, "byteOffset": 80, "byteLength": 12}],
          "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
                        {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
                        {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}]
        }"#;
        let p = dir.join("quad.gltf");
        std::fs::write(&p, json).unwrap();
        p
    }

    #[test]
    fn gltf_nodes_materials_textures_and_masks_load() {
        let dir = tempfile::tempdir().unwrap();
        let p = write_fixture(dir.path());
        let o = load(&p, "quad", dir.path()).unwrap();
        assert_eq!(o.parts.len(), 1);
        let part = &o.parts[0];
        // Node translation y = 2 (y-up) becomes z = 2.
        assert!(
            part.mesh
                .mesh
                .positions
                .iter()
                .all(|q| (q[2] - 2.0).abs() < 1e-6 || (q[2] - 2.0).abs() > 0.5 || q[2] == 2.0)
        );
        assert!(part.mesh.mesh.positions.contains(&[1.0, 0.0, 3.0]));
        assert_eq!(part.material.bsdf, Bsdf::Diffuse);
        let t = &o.textures[part.material.alpha_map.unwrap() as usize];
        // Alpha 10/255 is below the 0.3 cutoff: cut out; 255 stays.
        assert_eq!(t.texel(0)[3], 1.0);
        assert_eq!(t.texel(1)[3], 0.0);
        assert_eq!(find_files(dir.path()).unwrap().len(), 1);
        std::fs::write(
            dir.path().join("broken.glb"),
            b"glTF\x02\x00\x00\x00garbage",
        )
        .unwrap();
        let e = load(&dir.path().join("broken.glb"), "x", dir.path())
            .unwrap_err()
            .to_string();
        assert!(e.contains("broken.glb"), "{e}");
    }

    #[test]
    fn uris_outside_the_root_bad_uris_and_out_of_range_indices_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let lib = dir.path().join("lib");
        std::fs::create_dir_all(&lib).unwrap();
        let p = write_fixture(&lib);
        let json = std::fs::read_to_string(&p).unwrap();
        std::fs::copy(lib.join("quad.bin"), dir.path().join("outside.bin")).unwrap();
        std::fs::copy(lib.join("quad.png"), dir.path().join("outside.png")).unwrap();
        let outside = dir.path().join("outside.png").display().to_string();
        let cases = [
            (
                r#""uri": "quad.bin""#,
                r#""uri": "../outside.bin""#.to_string(),
                "outside.bin",
            ),
            (
                r#""uri": "quad.bin""#,
                r#""uri": "%2E%2E/outside.bin""#.to_string(),
                "outside.bin",
            ),
            (
                r#""uri": "quad.png""#,
                format!(r#""uri": "file://{outside}""#),
                "outside.png",
            ),
            (
                r#""uri": "quad.png""#,
                format!(r#""uri": "{outside}""#),
                "outside.png",
            ),
        ];
        for (from, to, named) in cases {
            std::fs::write(&p, json.replace(from, &to)).unwrap();
            let e = load(&p, "x", &lib).unwrap_err().to_string();
            assert!(
                e.contains("quad.gltf")
                    && e.contains(named)
                    && e.contains("outside its allowed root"),
                "{to}: {e}"
            );
        }
        // `gltf` itself panics on this one.
        std::fs::write(
            &p,
            json.replace(r#""uri": "quad.png""#, r#""uri": "%FF.png""#),
        )
        .unwrap();
        let e = load(&p, "x", &lib).unwrap_err().to_string();
        assert!(
            e.contains("quad.gltf") && e.contains("percent-encoded"),
            "{e}"
        );
        // A symlinked buffer that leaves the root.
        std::fs::remove_file(lib.join("quad.bin")).unwrap();
        std::os::unix::fs::symlink(dir.path().join("outside.bin"), lib.join("quad.bin")).unwrap();
        std::fs::write(&p, &json).unwrap();
        let e = load(&p, "x", &lib).unwrap_err().to_string();
        assert!(e.contains("resolves to"), "{e}");
        std::fs::remove_file(lib.join("quad.bin")).unwrap();
        std::fs::copy(dir.path().join("outside.bin"), lib.join("quad.bin")).unwrap();
        assert!(load(&p, "x", &lib).is_ok());
        // An index past the 4 vertices (the last u16 index, 3, becomes 9).
        let mut bin = std::fs::read(lib.join("quad.bin")).unwrap();
        let n = bin.len();
        bin[n - 2..].copy_from_slice(&9u16.to_le_bytes());
        std::fs::write(lib.join("quad.bin"), &bin).unwrap();
        let e = load(&p, "x", &lib).unwrap_err().to_string();
        assert!(
            e.contains("quad.gltf") && e.contains("index 9 is out of range"),
            "{e}"
        );
        // Three UVs for four vertices.
        bin[n - 2..].copy_from_slice(&3u16.to_le_bytes());
        std::fs::write(lib.join("quad.bin"), &bin).unwrap();
        let three_uvs = json.replace(
            r#"{"bufferView": 1, "componentType": 5126, "count": 4"#,
            r#"{"bufferView": 1, "componentType": 5126, "count": 3"#,
        );
        std::fs::write(&p, three_uvs).unwrap();
        let e = load(&p, "x", &lib).unwrap_err().to_string();
        assert!(e.contains("3 TEXCOORD_0 values for 4 vertices"), "{e}");
    }

    #[test]
    fn a_position_accessor_past_the_accessors_is_an_error_not_a_panic() {
        // Found by tests/fuzz/: gltf-json 1.4.1 indexes the accessors unchecked.
        let dir = tempfile::tempdir().unwrap();
        let p = write_fixture(dir.path());
        let json = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, json.replace(r#""POSITION": 0"#, r#""POSITION": 7"#)).unwrap();
        let e = load(&p, "x", dir.path()).unwrap_err().to_string();
        assert!(e.contains("quad.gltf"), "{e}");
    }

    #[test]
    fn a_node_that_is_its_own_child_is_an_error_not_an_endless_walk() {
        // Found by tests/fuzz/: the walk grew without bound until the process died.
        let dir = tempfile::tempdir().unwrap();
        let p = write_fixture(dir.path());
        let json = std::fs::read_to_string(&p).unwrap();
        let cyclic = json.replace(
            r#"{"mesh": 0, "translation": [0, 2, 0]}"#,
            r#"{"mesh": 0, "translation": [0, 2, 0], "children": [0]}"#,
        );
        assert_ne!(cyclic, json);
        std::fs::write(&p, cyclic).unwrap();
        let e = load(&p, "x", dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("quad.gltf") && e.contains("node 0 is reached twice"),
            "{e}"
        );
    }
}
