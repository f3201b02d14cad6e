"""Path-tracing speed of Mitsuba 3 on an exported simgen scene, for the ratio against
simgen's own figure (printed by the mitsuba_color example) at the same resolution,
samples per pixel and max_depth. llvm_ad_rgb needs Debian's libllvm19.

    python3 simgen/reference/mitsuba_speed.py OUT_DIR [REPEATS]

Each variant: a warm-up render, then the best of REPEATS (default 3) timed renders.
"""
import json
import sys
import time
from pathlib import Path

import mitsuba as mi

sys.path.insert(0, str(Path(__file__).parent))


def main(out, repeats=3):
    out = Path(out)
    spec = json.loads((out / "scene.json").read_text())
    cam = spec["cameras"][0]
    samples = cam["width"] * cam["height"] * spec["spp"]
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(variant)
        except Exception as e:  # noqa: BLE001
            print(f"{variant}: unavailable ({e})")
            continue
        import mitsuba_color

        scene = mitsuba_color.load_scene(out, spec)
        mi.render(scene, spp=spec["spp"])  # warm-up (JIT, caches)
        best = float("inf")
        for seed in range(repeats):
            t0 = time.perf_counter()
            img = mi.render(scene, seed=seed + 1, spp=spec["spp"])
            _ = img.numpy() if hasattr(img, "numpy") else img
            best = min(best, time.perf_counter() - t0)
        print(f"{variant}: {best:.3f} s per render, {samples / best / 1e6:.3f} Msamples/s")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 3)
