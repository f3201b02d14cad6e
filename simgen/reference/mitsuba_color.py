"""Mitsuba 3 cross-check of simgen's path tracer on its test scenes: the Cornell box
diffuse, glossy (GGX rough conductors), textured (rough plastic, image textures,
smooth-shaded instances, a sphere light) and an open scene under an image environment.

Renders the exported scene with Mitsuba's `path` integrator (same max_depth and
rr_depth, twosided diffuse, one-sided area light, box filter, same spp) twice with
different seeds, and compares with simgen's two renders:
- the image means of linear radiance agree to 2 % per channel;
- the per-pixel difference between simgen and Mitsuba is no larger than the noise:
  mean |simgen - mitsuba| is at most 1.3 x sqrt((a^2 + b^2) / 2), where a and b are
  the seed-to-seed differences mean |x_seed0 - x_seed1| of Mitsuba and of simgen
  (for unbiased renderers with independent noise the three agree in expectation).

    python3 simgen/reference/mitsuba_color.py OUT_DIR   (after the mitsuba_color example)
"""
import json
import sys
import time
from pathlib import Path

import mitsuba as mi
import numpy as np


def load_scene(out, spec):
    """The Mitsuba scene of an exported simgen scene (in the current variant)."""
    cam = spec["cameras"][0]
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": spec["max_depth"], "rr_depth": spec["rr_depth"]}}
    def color(c):
        if "bitmap" in c:
            return {"type": "bitmap", "filename": str(out / c["bitmap"]), "raw": True,
                    "filter_type": "bilinear", "wrap_mode": "repeat"}
        return {"type": "rgb", "value": c["rgb"]}

    for i, m in enumerate(spec["meshes"]):
        b = m["bsdf"]
        if b["type"] == "diffuse":
            inner = {"type": "diffuse", "reflectance": color(b["color"])}
        elif b["type"] == "roughconductor":
            inner = {"type": "roughconductor", "material": "none", "distribution": "ggx", "alpha": b["alpha"],
                     "specular_reflectance": color(b["color"])}
        else:
            inner = {"type": "roughplastic", "distribution": "ggx", "alpha": b["alpha"], "int_ior": b["ior"],
                     "ext_ior": 1.0, "nonlinear": False, "diffuse_reflectance": color(b["color"])}
        shape = {
            "type": "ply", "filename": str(out / m["file"]),
            "bsdf": {"type": "twosided", "bsdf": inner},
        }
        if any(e > 0 for e in m["emission"]):
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": m["emission"]}}
        d[f"mesh_{i}"] = shape
    env = spec["environment"]
    if "bitmap" in env:
        d["env"] = {"type": "envmap", "filename": str(out / env["bitmap"]),
                    "to_world": mi.ScalarTransform4f(np.array(env["to_world"]))}
    elif any(e > 0 for e in env["constant"]):
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": env["constant"]}}
    d["sensor"] = {
        "type": "perspective", "fov": cam["fov_x_deg"], "fov_axis": "x", "near_clip": 1e-4,
        "to_world": mi.ScalarTransform4f(np.array(cam["to_world"])),
        "sampler": {"type": "independent", "sample_count": spec["spp"]},
        "film": {"type": "hdrfilm", "width": cam["width"], "height": cam["height"], "rfilter": {"type": "box"}, "pixel_format": "rgb"},
    }
    return mi.load_dict(d)


def main(out):
    out = Path(out)
    mi.set_variant("scalar_rgb")
    spec = json.loads((out / "scene.json").read_text())
    cam = spec["cameras"][0]
    scene = load_scene(out, spec)
    renders = []
    t0 = time.perf_counter()
    for seed in (0, 1):
        renders.append(np.array(mi.render(scene, seed=seed, spp=spec["spp"]), dtype=np.float64))
    secs = (time.perf_counter() - t0) / 2
    ours = [np.load(out / f"simgen_{s}.npy").astype(np.float64) for s in (0, 1)]
    samples = cam["width"] * cam["height"] * spec["spp"]
    print(f"Mitsuba scalar_rgb: {secs:.2f} s per render ({samples / secs / 1e6:.2f} Msamples/s)")
    failures = []
    mean_ours = (ours[0] + ours[1]).mean(axis=(0, 1)) / 2
    mean_mi = (renders[0] + renders[1]).mean(axis=(0, 1)) / 2
    rel = np.abs(mean_ours - mean_mi) / mean_mi
    print(f"image mean: simgen {mean_ours.round(4)}, Mitsuba {mean_mi.round(4)}, relative difference {rel.round(4)}")
    if np.any(rel > 0.02):
        failures.append("image means differ by more than 2 %")
    noise_mi = np.mean(np.abs(renders[0] - renders[1]))
    noise_ours = np.mean(np.abs(ours[0] - ours[1]))
    expected = np.sqrt((noise_mi ** 2 + noise_ours ** 2) / 2)
    cross = np.mean(np.abs(ours[0] - renders[1]))
    print(f"mean |simgen - Mitsuba| {cross:.4f}; seed-to-seed noise: Mitsuba {noise_mi:.4f}, simgen {noise_ours:.4f}; "
          f"ratio to the expected {expected:.4f}: {cross / expected:.3f}")
    if cross > 1.3 * expected:
        failures.append("per-pixel differences exceed the renders' noise")
    if failures:
        sys.exit("; ".join(failures))
    print("simgen radiance matches Mitsuba")


if __name__ == "__main__":
    main(sys.argv[1])
