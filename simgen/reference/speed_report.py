"""Path-tracing speed of simgen against Mitsuba 3 in one run, on the same exported
scenes at the same resolution, samples per pixel and max_depth (6).

For each scene: simgen (the mitsuba_color example: mean of two renders after a warm-up),
then Mitsuba llvm_ad_rgb and scalar_rgb (mitsuba_speed.py: best of three after a
warm-up), then simgen again; simgen's figure is the better of its two runs, so both
renderers are timed on the same machine within a minute of each other. Optionally the
equal-time error (mitsuba_equal_time.py) on the Cornell scenes. Prints a Markdown table.

    python3 simgen/reference/speed_report.py OUT_DIR [--equal-time] [--scenes diffuse:256,simrgbd:16]

Run from the repository root after `cargo build --release -p simgen --example mitsuba_color`.
"""
import argparse
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
EXAMPLE = Path("target/release/examples/mitsuba_color")
DEFAULT = "diffuse:256,glossy:256,textured:256,simrgbd:16"


def simgen(out, scene, spp):
    """(seconds per render, Msamples/s) printed by the example."""
    text = subprocess.run([str(EXAMPLE), str(out), str(spp), scene], check=True,
                          capture_output=True, text=True).stdout
    m = re.search(r"in ([0-9.]+) s per render \(([0-9.]+) Msamples/s\)", text)
    if not m:
        sys.exit(f"unexpected output of {EXAMPLE}: {text!r}")
    return float(m.group(1)), float(m.group(2))


def mitsuba(out):
    """{variant: Msamples/s} printed by mitsuba_speed.py."""
    text = subprocess.run([sys.executable, str(HERE / "mitsuba_speed.py"), str(out)], check=True,
                          capture_output=True, text=True).stdout
    # Unanchored: Mitsuba may prefix a line with a colour escape after a warning.
    return {v: float(x) for v, x in re.findall(r"(llvm_ad_rgb|scalar_rgb): [0-9.]+ s per render, ([0-9.]+) Msamples/s", text)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--scenes", default=DEFAULT, help=f"scene:spp list (default {DEFAULT})")
    ap.add_argument("--equal-time", action="store_true", help="also the equal-time RMSE on the Cornell scenes")
    args = ap.parse_args()
    if not EXAMPLE.exists():
        sys.exit(f"{EXAMPLE} is missing: cargo build --release -p simgen --example mitsuba_color")
    rows = []
    for job in args.scenes.split(","):
        scene, spp = job.split(":")
        out = Path(args.out) / scene
        first = simgen(out, scene, spp)
        theirs = mitsuba(out)
        second = simgen(out, scene, spp)
        secs, ours = min(first, second)
        llvm, scalar = theirs.get("llvm_ad_rgb"), theirs.get("scalar_rgb")
        ratio = lambda x: f"{ours / x:.2f}" if x else "n/a"  # noqa: E731
        rows.append(f"| {scene} | {spp} | {ours:.2f} ({first[1]:.2f}, {second[1]:.2f}) | "
                    f"{llvm or 'n/a'} | {scalar or 'n/a'} | {ratio(llvm)} | {ratio(scalar)} |")
        print(rows[-1], flush=True)
        if args.equal_time and scene != "simrgbd":
            subprocess.run([sys.executable, str(HERE / "mitsuba_equal_time.py"), str(out), f"{secs}"], check=True)
    print("\n| scene | spp | simgen Msamples/s (runs) | Mitsuba llvm | Mitsuba scalar | simgen / llvm | simgen / scalar |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
