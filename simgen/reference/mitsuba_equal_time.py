"""Equal-time error of simgen against Mitsuba 3 on an exported scene: the RMSE of each
renderer's image against a high-sample reference, when both get the same wall time.

The mitsuba_color example renders simgen_0.npy at the exported spp and prints its time
per render (speed_report.py passes the median over its rounds of the best of three).
Mitsuba (llvm_ad_rgb when available, else scalar_rgb) renders the reference at 16x the
spp (seed 7), then as many spp as fit in simgen's time.

    python3 simgen/reference/mitsuba_equal_time.py OUT_DIR SIMGEN_SECONDS
"""
import json
import sys
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))


def main(out, simgen_seconds):
    out = Path(out)
    spec = json.loads((out / "scene.json").read_text())
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(variant)
            break
        except Exception:  # noqa: BLE001
            continue
    import mitsuba_color

    scene = mitsuba_color.load_scene(out, spec)
    spp = spec["spp"]
    reference = np.array(mi.render(scene, seed=7, spp=16 * spp), dtype=np.float64)
    def timed(n, seed):
        """Best of two renders at n spp after a warm-up (llvm compiles per configuration)."""
        mi.render(scene, seed=100 + seed, spp=n)
        best, img = float("inf"), None
        for k in range(2):
            t0 = time.perf_counter()
            img = np.array(mi.render(scene, seed=seed + k, spp=n), dtype=np.float64)
            best = min(best, time.perf_counter() - t0)
        return img, best

    _, t = timed(spp, 1)
    mitsuba_spp = max(1, int(round(spp * simgen_seconds / t)))
    for _ in range(2):  # refine the sample count so the times match
        theirs, their_s = timed(mitsuba_spp, 3)
        mitsuba_spp = max(1, int(round(mitsuba_spp * simgen_seconds / their_s)))
    theirs, their_s = timed(mitsuba_spp, 3)
    ours = np.load(out / "simgen_0.npy").astype(np.float64)
    rmse = lambda x: float(np.sqrt(np.mean((x - reference) ** 2)))  # noqa: E731
    print(f"{variant}: reference {16 * spp} spp; in simgen's {simgen_seconds:.2f} s Mitsuba renders "
          f"{mitsuba_spp} spp ({their_s:.2f} s) against simgen's {spp}")
    print(f"equal-time RMSE vs reference: simgen {rmse(ours):.5f}, Mitsuba {rmse(theirs):.5f} "
          f"(ratio simgen / Mitsuba {rmse(ours) / rmse(theirs):.3f})")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
