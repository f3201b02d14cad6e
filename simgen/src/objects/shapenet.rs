//! ShapeNetCore.v2: `taxonomy.json` names the synsets; models live at
//! `<synset>/<model>/models/model_normalized.obj` with their `.mtl` and textures in
//! `<synset>/<model>/images/` (RENDERER.md §4). Alpha maps are inverted (as
//! BlenderProc handles them); missing textures are tolerated with a warning.

use std::path::{Path, PathBuf};

use super::obj::{ObjOptions, load};
use super::{FileLibrary, LoadError, Object};

/// One taxonomy entry.
#[derive(Clone, Debug, serde::Deserialize)]
struct Synset {
    #[serde(rename = "synsetId")]
    synset_id: String,
    name: String,
}

/// The models of a ShapeNetCore.v2 root, restricted to `synsets` (ids such as
/// `03001627` or names such as `chair`; empty means all), sorted.
pub fn find_models(root: &Path, synsets: &[String]) -> Result<Vec<(String, PathBuf)>, LoadError> {
    let tax_path = root.join("taxonomy.json");
    let text = std::fs::read_to_string(&tax_path).map_err(|e| {
        LoadError::new(&tax_path, format!("cannot read the ShapeNet taxonomy: {e}"))
    })?;
    let taxonomy: Vec<Synset> = serde_json::from_str(&text)
        .map_err(|e| LoadError::new(&tax_path, format!("line {}: {e}", e.line())))?;
    let short = |s: &Synset| s.name.split(',').next().unwrap_or("").trim().to_string();
    for want in synsets {
        if !taxonomy
            .iter()
            .any(|s| &s.synset_id == want || &short(s) == want)
        {
            return Err(LoadError::new(
                &tax_path,
                format!("no synset {want:?} in the taxonomy"),
            ));
        }
    }
    let mut out = Vec::new();
    for s in &taxonomy {
        if !synsets.is_empty() && !synsets.iter().any(|w| w == &s.synset_id || *w == short(s)) {
            continue;
        }
        let dir = root.join(&s.synset_id);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue; // Taxonomy entries without a folder (child synsets, partial downloads).
        };
        let mut models: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .map(|p| p.join("models/model_normalized.obj"))
            .filter(|p| p.is_file())
            .collect();
        models.sort();
        out.extend(models.into_iter().map(|p| (short(s), p)));
    }
    if out.is_empty() {
        return Err(LoadError::new(
            root,
            "no ShapeNet models (<synset>/<model>/models/model_normalized.obj) found",
        ));
    }
    Ok(out)
}

/// Loads one ShapeNet model (`<synset>/<model>/models/model_normalized.obj`). The
/// files it names must stay inside its own `<synset>/<model>/` folder, which its
/// `../images/` textures do; `_library_root` is the ShapeNet root around it.
pub fn load_model(path: &Path, category: &str, _library_root: &Path) -> Result<Object, LoadError> {
    let model_root = path
        .parent()
        .and_then(Path::parent)
        .unwrap_or(Path::new("."));
    load(
        path,
        category,
        ObjOptions {
            inverted_alpha: true,
        },
        model_root,
    )
}

/// The ShapeNet library.
pub fn library(root: &Path, synsets: &[String]) -> Result<FileLibrary, LoadError> {
    let files = find_models(root, synsets)?;
    FileLibrary::new(
        &format!("shapenet {}", root.display()),
        root,
        files,
        load_model,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectLibrary;

    /// A two-synset ShapeNetCore.v2 tree: a textured chair with an (inverted) alpha map, a
    /// chair whose texture is missing, and a table.
    fn fixture(root: &Path) {
        std::fs::write(
            root.join("taxonomy.json"),
            r#"[{"synsetId": "03001627", "name": "chair", "children": [], "numInstances": 2},
                {"synsetId": "04379243", "name": "table,tabletop", "children": [], "numInstances": 1},
                {"synsetId": "02691156", "name": "airplane,aeroplane,plane", "children": [], "numInstances": 0}]"#,
        )
        .unwrap();
        let model = |syn: &str, id: &str, mtl: &str| {
            let d = root.join(syn).join(id).join("models");
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(
                d.join("model_normalized.obj"),
                "mtllib model_normalized.mtl\nv -0.5 0 -0.5\nv 0.5 0 -0.5\nv 0.5 0.8 0.5\nv -0.5 0.8 0.5\n\
                 vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n",
            )
            .unwrap();
            std::fs::write(d.join("model_normalized.mtl"), mtl).unwrap();
        };
        model(
            "03001627",
            "aaa",
            "newmtl m\nKd 1 1 1\nmap_Kd ../images/texture0.png\nmap_d ../images/alpha.png\n",
        );
        let images = root.join("03001627/aaa/images");
        std::fs::create_dir_all(&images).unwrap();
        let png = |p: &Path, v: u8| {
            image::RgbaImage::from_pixel(2, 2, image::Rgba([v, v, v, 255]))
                .save(p)
                .unwrap()
        };
        png(&images.join("texture0.png"), 200);
        png(&images.join("alpha.png"), 0); // inverted: black = opaque
        model(
            "03001627",
            "bbb",
            "newmtl m\nKd 0.3 0.3 0.3\nmap_Kd ../images/gone.jpg\n",
        );
        model("04379243", "ccc", "newmtl m\nKd 0.5 0.4 0.3\n");
    }

    #[test]
    fn shapenet_layout_taxonomy_filters_textures_and_inverted_alpha() {
        let dir = tempfile::tempdir().unwrap();
        fixture(dir.path());
        let all = find_models(dir.path(), &[]).unwrap();
        assert_eq!(all.len(), 3);
        let chairs = find_models(dir.path(), &["chair".into()]).unwrap();
        assert_eq!(chairs.len(), 2);
        assert_eq!(
            find_models(dir.path(), &["04379243".into()]).unwrap()[0].0,
            "table"
        );
        assert!(
            find_models(dir.path(), &["sofa".into()])
                .unwrap_err()
                .to_string()
                .contains("sofa")
        );
        let o = load_model(&chairs[0].1, "chair", dir.path()).unwrap();
        let m = o.parts[0].material;
        assert!(m.color_map.is_some());
        let alpha = &o.textures[m.alpha_map.unwrap() as usize];
        assert!(
            alpha.texels().all(|t| t[3] == 1.0),
            "inverted alpha: black is opaque"
        );
        // The model with a missing texture loads with its Kd.
        let o2 = load_model(&chairs[1].1, "chair", dir.path()).unwrap();
        assert_eq!(o2.parts[0].material.color, [0.3; 3]);
        // Through the library: normalised, y-up turned z-up (the 0.8 m y extent is now z).
        let lib = library(dir.path(), &["table".into()]).unwrap();
        let o3 = lib.object(1, 0, 0).unwrap();
        let (lo, hi) = o3.bounds().unwrap();
        assert!((hi[2] - lo[2] - 0.8).abs() < 1e-5, "{lo:?} {hi:?}");
        std::fs::remove_file(dir.path().join("taxonomy.json")).unwrap();
        assert!(
            find_models(dir.path(), &[])
                .unwrap_err()
                .to_string()
                .contains("taxonomy.json")
        );
    }
}
