//! Fuzzing of every reader of files other people make, on stable Rust.
//!
//! Each target feeds its reader bytes that are either random or, mostly, a valid file
//! mutated: bits flipped, bytes set to separators and signs, ranges deleted, doubled or
//! spliced from another seed, the file truncated, and numbers replaced by `nan`, `-1`,
//! `1e400` or an overflowing integer. A reader may refuse an input (that is what it is
//! for); it must never panic. A panicking input is written to
//! `target/fuzz-crashes/<target>/` and the test fails naming it; a copy placed in
//! `tests/fuzz-regressions/<target>/` is replayed first on every run.
//!
//! `F2M_FUZZ_TRACE=1` keeps the input being read in `current.bin` there, for a
//! process killed from outside (out of memory, out of time).
//!
//! Budget: by default each target runs 10,000 inputs or 60 s, whichever comes first
//! (CI). `F2M_FUZZ_SECONDS=600` runs each target for 600 s instead. Each target prints
//! `fuzz <target>: N inputs in T s (K refused, 0 panics)`:
//!
//! ```sh
//! F2M_FUZZ_SECONDS=600 cargo test --release --test fuzz -- --nocapture --test-threads 2
//! ```

//!
//! The engine (mutations, budget, saved crashes) is `engine`; this file holds the
//! targets, one per reader.

mod engine;

use std::path::{Path, PathBuf};

use engine::*;

#[test]
fn fuzz_obj_and_mtl() {
    use simgen::objects::obj::{ObjOptions, load};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    image::RgbaImage::from_pixel(2, 2, image::Rgba([9, 99, 199, 255]))
        .save(d.join("t.png"))
        .unwrap();
    let obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 2 0\nv 0 2 0\nvt 0 0\nvt 1 0\nvt 1 1\nvn 0 0 1\n\
               usemtl a\nf 1/1/1 2/2/1 3/3/1\nusemtl b\nf 1 3 4\ng part\nf -1 -2 -3\n";
    let mtl = "newmtl a\nKd 0.9 0.1 0.1\nKs 0.5 0.5 0.5\nNs 98\nd 0.5\nnewmtl b\nKd 1 1 1\nmap_Kd t.png\nmap_d t.png\n";
    let seeds = vec![format!("{obj}\0{mtl}").into_bytes()];
    fuzz("obj_mtl", seeds, |b| {
        let split = b.iter().position(|&c| c == 0).unwrap_or(b.len());
        write(&d.join("m.obj"), &b[..split]);
        write(&d.join("m.mtl"), b.get(split + 1..).unwrap_or(&[]));
        match load(
            &d.join("m.obj"),
            "x",
            ObjOptions {
                inverted_alpha: true,
            },
            d,
        ) {
            Ok(mut o) => o.normalize().is_ok(),
            Err(_) => false,
        }
    });
}

/// A textured quad as glTF JSON over `quad.bin` and `quad.png`.
const GLTF: &str = r#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
 "nodes": [{"mesh": 0, "translation": [0, 2, 0], "children": [1]}, {"mesh": 0, "scale": [2, 2, 2]}],
 "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
 "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 0.9},
   "alphaMode": "MASK", "alphaCutoff": 0.3}],
 "textures": [{"source": 0}], "images": [{"uri": "quad.png"}],
 "buffers": [{"uri": "quad.bin", "byteLength": 92}],
 "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48}, {"buffer": 0, "byteOffset": 48, "byteLength": 32},
   {"buffer": 0, "byteOffset": 80, "byteLength": 12}],
 "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
   {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
   {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}]}"#;

fn quad_bin() -> Vec<u8> {
    let mut bin = Vec::new();
    for c in [0.0f32, 0., 0., 1., 0., 0., 1., 1., 0., 0., 1., 0.] {
        bin.extend_from_slice(&c.to_le_bytes());
    }
    for c in [0.0f32, 1., 1., 1., 1., 0., 0., 0.] {
        bin.extend_from_slice(&c.to_le_bytes());
    }
    for i in [0u16, 1, 2, 0, 2, 3] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    bin
}

#[test]
fn fuzz_gltf_and_glb() {
    use simgen::objects::gltf_files::load;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bin = quad_bin();
    std::fs::write(d.join("quad.bin"), &bin).unwrap();
    image::RgbaImage::from_pixel(2, 2, image::Rgba([200, 10, 10, 20]))
        .save(d.join("quad.png"))
        .unwrap();
    // The same quad as one GLB: JSON chunk (buffer without a URI) and BIN chunk.
    let json = GLTF.replace(
        r#"{"uri": "quad.bin", "byteLength": 92}"#,
        r#"{"byteLength": 92}"#,
    );
    let mut json = json.into_bytes();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let mut glb = Vec::new();
    let total = 12 + 8 + json.len() + 8 + bin.len();
    glb.extend_from_slice(b"glTF");
    glb.extend_from_slice(&2u32.to_le_bytes());
    glb.extend_from_slice(&(total as u32).to_le_bytes());
    glb.extend_from_slice(&(json.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(&json);
    glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    glb.extend_from_slice(b"BIN\0");
    glb.extend_from_slice(&bin);
    fuzz("gltf", selector_seeds(&[GLTF.as_bytes(), &glb]), |b| {
        let (which, body) = select(b, 2);
        let p = d.join(if which == 0 { "m.gltf" } else { "m.glb" });
        write(&p, body);
        match load(&p, "x", d) {
            Ok(mut o) => o.normalize().is_ok(),
            Err(_) => false,
        }
    });
}

#[test]
fn fuzz_shapenet_taxonomy() {
    use simgen::objects::shapenet::find_models;
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    write(
        &root.join("03001627/aaa/models/model_normalized.obj"),
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    );
    let taxonomy =
        br#"[{"synsetId": "03001627", "name": "chair", "children": [], "numInstances": 1},
 {"synsetId": "04379243", "name": "table,tabletop", "children": ["04379244"], "numInstances": 0}]"#;
    fuzz("shapenet_taxonomy", vec![taxonomy.to_vec()], |b| {
        write(&root.join("taxonomy.json"), b);
        let all = find_models(root, &[]).is_ok();
        let _ = find_models(root, &["chair".into(), "04379243".into()]);
        all
    });
}

#[test]
fn fuzz_dataset_registry() {
    let checkout = include_bytes!("../../datasets.toml").to_vec();
    let small = br#"[datasets.mine]
format = "tum"
root = "${DATA}/rgbd_dataset_freiburg1_desk"
depth_scale = 5000.0
max_depth_m = 4.0
intrinsics = { fx = 517.3, fy = 516.5, cx = 318.6, cy = 255.3, width = 640, height = 480 }
splits = { train = ["a", "b"], val = ["c"] }
"#
    .to_vec();
    let env = |v: &str| (v == "DATA").then(|| "/data".to_string());
    fuzz("registry", vec![checkout, small], |b| {
        let text = String::from_utf8_lossy(b);
        match rgbd::Registry::parse(Path::new("datasets.toml"), &text, &env) {
            Ok(r) => {
                for e in r.datasets.values() {
                    let _ = e.split_names();
                }
                let _ = r.get("mine");
                true
            }
            Err(_) => false,
        }
    });
}

#[test]
fn fuzz_simple_layout() {
    use rgbd::image::{write_color, write_depth_png};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let fs = frames();
    let mut poses = String::new();
    for (i, f) in fs.iter().enumerate() {
        write_color(&root.join(format!("color/{i:06}.png")), &f.color).unwrap();
        write_depth_png(&root.join(format!("depth/{i:06}.png")), &f.depth, 1000.0).unwrap();
        let m = f.world_from_camera.unwrap().matrix();
        let row: Vec<String> = m.transpose().iter().map(|x| format!("{x:.9}")).collect();
        poses.push_str(&format!("{i} {}\n", row.join(" ")));
    }
    let k = fs[0].intrinsics;
    let intrinsics = format!("{} {} {} {} 8 6 1000\n", k.fx, k.fy, k.cx, k.cy);
    let pairs = "# pairs\n000000 000001\n1 0\n";
    let names = ["intrinsics.txt", "poses.txt", "pairs.txt"];
    let seeds = selector_seeds(&[intrinsics.as_bytes(), poses.as_bytes(), pairs.as_bytes()]);
    let originals = [intrinsics.clone(), poses.clone(), pairs.to_string()];
    fuzz("simple_layout", seeds, |b| {
        let (which, body) = select(b, 3);
        for (k, n) in names.iter().enumerate() {
            let content = if k == which {
                body
            } else {
                originals[k].as_bytes()
            };
            write(&root.join(n), content);
        }
        exercise(rgbd::formats::simple::open(
            "s",
            root,
            &rgbd::formats::ReadOptions::default(),
        ))
    });
}

#[test]
fn fuzz_tum_lists_and_trajectory() {
    use rgbd::image::{write_color, write_depth_png};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (mut rgb, mut depth, mut poses) =
        (String::from("# color images\n"), String::new(), Vec::new());
    for (i, f) in frames().iter().enumerate() {
        let t = 100.0 + i as f64 * 0.1;
        write_color(&root.join(format!("rgb/{t:.6}.png")), &f.color).unwrap();
        write_depth_png(&root.join(format!("depth/{t:.6}.png")), &f.depth, 5000.0).unwrap();
        rgb.push_str(&format!("{t:.6} rgb/{t:.6}.png\n"));
        depth.push_str(&format!("{t:.6} depth/{t:.6}.png\n"));
        poses.push((t, f.world_from_camera.unwrap()));
    }
    let gt_path = root.join("groundtruth.txt");
    rgbd::formats::tum::write_trajectory(&gt_path, &poses).unwrap();
    let gt = std::fs::read_to_string(&gt_path).unwrap();
    let options = rgbd::formats::ReadOptions {
        intrinsics: Some(frames()[0].intrinsics),
        ..Default::default()
    };
    let names = ["rgb.txt", "depth.txt", "groundtruth.txt"];
    let originals = [rgb, depth, gt];
    let seeds = selector_seeds(&[
        originals[0].as_bytes(),
        originals[1].as_bytes(),
        originals[2].as_bytes(),
    ]);
    fuzz("tum", seeds, |b| {
        let (which, body) = select(b, 3);
        for (k, n) in names.iter().enumerate() {
            let content = if k == which {
                body
            } else {
                originals[k].as_bytes()
            };
            write(&root.join(n), content);
        }
        let _ = rgbd::formats::tum::read_trajectory(&root.join("groundtruth.txt"));
        exercise(rgbd::formats::tum::open("t", root, &options))
    });
}

#[test]
fn fuzz_redwood_and_3dmatch_logs() {
    use rgbd::formats::log::*;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let m = pose_rows(&frames()[1].world_from_camera.unwrap());
    let log = format!("0 0 2\n{m}\n1 1 2\n{m}\n");
    let info_rows: Vec<String> = (0..6)
        .map(|r| {
            (0..6)
                .map(|c| {
                    if r == c {
                        "12.5".to_string()
                    } else {
                        "0.25".to_string()
                    }
                })
                .collect::<Vec<_>>()
                .join("\t")
        })
        .collect();
    let info = format!("0\t1\t2\n{}\n", info_rows.join("\n"));
    let seeds = selector_seeds(&[log.as_bytes(), log.as_bytes(), info.as_bytes()]);
    fuzz("logs", seeds, |b| {
        let (which, body) = select(b, 3);
        let p = d.join("f.log");
        write(&p, body);
        match which {
            0 => read_log(&p).is_ok(),
            1 => read_gt_log(&p).is_ok(),
            _ => read_gt_info(&p).is_ok(),
        }
    });
}

#[test]
fn fuzz_scannet_scene() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("scene0000_00");
    rgbd::formats::scannet::write_scene(&root, frames().iter()).unwrap();
    let pose = std::fs::read(root.join("pose/0.txt")).unwrap();
    let depth_k = std::fs::read(root.join("intrinsic/intrinsic_depth.txt")).unwrap();
    let color_k = std::fs::read(root.join("intrinsic/intrinsic_color.txt")).unwrap();
    let names = [
        "pose/0.txt",
        "intrinsic/intrinsic_depth.txt",
        "intrinsic/intrinsic_color.txt",
    ];
    let originals = [pose.clone(), depth_k.clone(), color_k.clone()];
    fuzz(
        "scannet",
        selector_seeds(&[&pose, &depth_k, &color_k]),
        |b| {
            let (which, body) = select(b, 3);
            for (k, n) in names.iter().enumerate() {
                write(&root.join(n), if k == which { body } else { &originals[k] });
            }
            exercise(rgbd::formats::scannet::open(
                "s",
                &root,
                &rgbd::formats::ReadOptions::default(),
            ))
        },
    );
}

#[test]
fn fuzz_scannetpp_json() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("0a5c013435");
    rgbd::formats::scannetpp::write_scene(&root, &frames()).unwrap();
    let json = std::fs::read_to_string(root.join("iphone/pose_intrinsic_imu.json")).unwrap();
    let path = root.join("iphone/pose_intrinsic_imu.json");
    fuzz("scannetpp", vec![json.into_bytes()], |b| {
        write(&path, b);
        exercise(rgbd::formats::scannetpp::open(
            "s",
            &root,
            &rgbd::formats::ReadOptions::default(),
        ))
    });
}

#[test]
fn fuzz_seven_scenes_and_3dmatch_rgbd() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("chess/seq-01");
    let fs = frames();
    rgbd::formats::seven_scenes::write_sequence(&seq, &fs).unwrap();
    let pose0 = std::fs::read(seq.join("frame-000000.pose.txt")).unwrap();
    let k = fs[0].intrinsics;
    let intrinsics = format!("{} 0 {}\n0 {} {}\n0 0 1\n", k.fx, k.cx, k.fy, k.cy).into_bytes();
    let names = [
        seq.join("frame-000000.pose.txt"),
        dir.path().join("chess/camera-intrinsics.txt"),
    ];
    let originals = [pose0.clone(), intrinsics.clone()];
    fuzz(
        "seven_scenes",
        selector_seeds(&[&pose0, &intrinsics]),
        |b| {
            let (which, body) = select(b, 2);
            for (k, p) in names.iter().enumerate() {
                write(p, if k == which { body } else { &originals[k] });
            }
            exercise_poses(rgbd::formats::seven_scenes::open(
                "s",
                &seq,
                &rgbd::formats::ReadOptions {
                    intrinsics: None,
                    ..Default::default()
                },
            ))
        },
    );
}

#[test]
fn fuzz_images_depth_and_colour() {
    use rgbd::image::{read_color, read_depth, write_color, write_depth_png};
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let f = &frames()[0];
    write_depth_png(&d.join("d.png"), &f.depth, 1000.0).unwrap();
    write_color(&d.join("c.png"), &f.color).unwrap();
    write_color(&d.join("c.jpg"), &f.color).unwrap();
    render::output::write_depth_exr(&d.join("d.exr"), &f.depth).unwrap();
    let files = ["d.png", "c.png", "c.jpg", "d.exr"].map(|n| std::fs::read(d.join(n)).unwrap());
    let encoding = rgbd::DepthEncoding::millimetres();
    fuzz(
        "images",
        selector_seeds(&[&files[0], &files[1], &files[2], &files[3]]),
        |b| {
            let (which, body) = select(b, 5);
            let p = d.join(["x.png", "x.png", "x.jpg", "x.exr", "x.png"][which]);
            write(&p, body);
            match which {
                0 => read_depth(&p, &encoding).is_ok(),
                1 | 2 => read_color(&p).is_ok(),
                3 => render::output::read_depth_exr(&p).is_ok(),
                _ => render::texture::Texture::load(&p).is_ok(),
            }
        },
    );
}

#[test]
fn fuzz_checkpoint_metadata() {
    use registration::train::{checkpoint, unsupervised};
    let reports = Path::new(env!("CARGO_MANIFEST_DIR")).join("reports/ablation-cpu/checkpoints");
    let config = std::fs::read(reports.join("warmup-only/config.json")).unwrap();
    let record = std::fs::read(reports.join("frame-to-model/subsequences/0000.json")).unwrap();
    let state =
        br#"{"epochs_completed": 1, "steps": 12, "finished": false, "subsequences_completed": 3}"#;
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    fuzz(
        "checkpoint",
        selector_seeds(&[&config, &record, state]),
        |b| {
            let (which, body) = select(b, 3);
            match which {
                0 => {
                    write(&d.join("config.json"), body);
                    checkpoint::read_config(d).is_ok()
                }
                1 => {
                    let _ = std::fs::remove_dir_all(d.join("subsequences"));
                    write(&d.join("subsequences/0000.json"), body);
                    unsupervised::read_records(d).is_ok()
                }
                _ => {
                    write(&d.join("last/state.json"), body);
                    let _ = state;
                    checkpoint::read_state(d).is_ok()
                }
            }
        },
    );
}

/// A one-scene Sim-RGBD sequence dataset of 3 frames at 16x12, made once.
fn tiny_simgen_dataset(out: &Path) {
    use simgen::config::{GenerateConfig, Mode};
    use simgen::dataset::{claim_output, write_manifest};
    use simgen::generate::{RunStats, generate_scene};
    let mut config = GenerateConfig {
        scenes: 1,
        split: [1, 0],
        width: 16,
        height: 12,
        spp: 1,
        max_depth: 2,
        mode: Mode::Sequence,
        backend: simgen::config::CasterBackend::Obvhs,
        ..GenerateConfig::default()
    };
    config.sequence.frames = 3;
    config.recipe.objects = 5;
    let library = simgen::objects::procedural::ProceduralLibrary::new();
    claim_output(out, &config).unwrap();
    let mut stats = RunStats::default();
    generate_scene(
        &config,
        &library,
        out,
        0,
        &mut stats,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap();
    assert!(write_manifest(out, &config).unwrap());
}

#[test]
fn fuzz_simgen_manifest_and_scene_record() {
    use simgen::export::layouts::{ExportOptions, Layout, export};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_simgen_dataset(&data);
    let manifest_path = data.join("manifest.json");
    let scene_path = data
        .join("scenes")
        .join(simgen::manifest::scene_name(0))
        .join("scene.json");
    let originals = [
        std::fs::read(&manifest_path).unwrap(),
        std::fs::read(&scene_path).unwrap(),
    ];
    let paths = [manifest_path, scene_path];
    let mut case = 0u64;
    fuzz(
        "simgen_dataset",
        selector_seeds(&[&originals[0], &originals[1]]),
        |b| {
            let (which, body) = select(b, 2);
            for (k, p) in paths.iter().enumerate() {
                write(p, if k == which { body } else { &originals[k] });
            }
            case += 1;
            let out: PathBuf = dir.path().join(format!("out{}", case % 2));
            let _ = std::fs::remove_dir_all(&out);
            export(&data, &out, &ExportOptions::new(Layout::ThreedmatchRgbd)).is_ok()
        },
    );
}
