"""Path-tracing speed of simgen against Mitsuba 3 in one run, on the same exported
scenes at the same resolution, samples per pixel and max_depth (6).

For each scene, ROUNDS alternations (default 3) of: simgen (the mitsuba_color example),
then Mitsuba llvm_ad_rgb and scalar_rgb (mitsuba_speed.py), each timed the same way: the
best of three renders after a warm-up. Each round gives one ratio per
variant from renders timed within a minute of each other; the table shows the median
figures and the median ratio with the range over the rounds, so the machine's drift
shows as spread instead of hiding in a single pair. Optionally the equal-time error
(mitsuba_equal_time.py, at simgen's median time) on the Cornell scenes. Prints Markdown.

    python3 simgen/reference/speed_report.py OUT_DIR [--equal-time] [--rounds 3] [--scenes diffuse:256,simrgbd:16]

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


def simgen(out, scene, spp, renders=3, binary=EXAMPLE):
    """(seconds, Msamples/s) of the best of `renders` renders (at least two) after a
    warm-up, printed by the example; three is the statistic mitsuba_speed.py takes of
    Mitsuba."""
    text = subprocess.run([str(binary), str(out), str(spp), scene, str(renders)], check=True,
                          capture_output=True, text=True).stdout
    m = re.search(rf"best of {renders}: ([0-9.]+) s \(([0-9.]+) Msamples/s\)", text)
    if not m:
        sys.exit(f"unexpected output of {binary}: {text!r}")
    return float(m.group(1)), float(m.group(2))


def mitsuba(out):
    """{variant: Msamples/s} printed by mitsuba_speed.py (best of three after a warm-up:
    a single render after the warm-up runs at about half of Mitsuba llvm's steady speed)."""
    text = subprocess.run([sys.executable, str(HERE / "mitsuba_speed.py"), str(out)], check=True,
                          capture_output=True, text=True).stdout
    # Unanchored: Mitsuba may prefix a line with a colour escape after a warning.
    return {v: float(x) for v, x in re.findall(r"(llvm_ad_rgb|scalar_rgb): [0-9.]+ s per render, ([0-9.]+) Msamples/s", text)}


def median(xs):
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def ratio_cell(ours, theirs):
    """'median (min-max)' of the per-round ratios, or n/a without the variant."""
    if not theirs or len(theirs) != len(ours):
        return "n/a"
    r = [a / b for a, b in zip(ours, theirs)]
    return f"{median(r):.2f} ({min(r):.2f}-{max(r):.2f})"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out")
    ap.add_argument("--scenes", default=DEFAULT, help=f"scene:spp list (default {DEFAULT})")
    ap.add_argument("--rounds", type=int, default=3, help="simgen/Mitsuba alternations per scene (default 3)")
    ap.add_argument("--equal-time", action="store_true", help="also the equal-time RMSE on the Cornell scenes")
    args = ap.parse_args()
    if not EXAMPLE.exists():
        sys.exit(f"{EXAMPLE} is missing: cargo build --release -p simgen --example mitsuba_color")
    rows = []
    for job in args.scenes.split(","):
        scene, spp = job.split(":")
        out = Path(args.out) / scene
        secs, ours, llvm, scalar = [], [], [], []
        for _ in range(args.rounds):
            s, o = simgen(out, scene, spp)
            secs.append(s)
            ours.append(o)
            theirs = mitsuba(out)
            if "llvm_ad_rgb" in theirs:
                llvm.append(theirs["llvm_ad_rgb"])
            if "scalar_rgb" in theirs:
                scalar.append(theirs["scalar_rgb"])
            print(f"{scene}: simgen {o:.2f}, Mitsuba {theirs}", flush=True)
        fig = lambda xs: f"{median(xs):.2f}" if xs else "n/a"  # noqa: E731
        runs = ", ".join(f"{x:.2f}" for x in ours)
        rows.append(f"| {scene} | {spp} | {fig(ours)} ({runs}) | {fig(llvm)} | {fig(scalar)} | "
                    f"{ratio_cell(ours, llvm)} | {ratio_cell(ours, scalar)} |")
        print(rows[-1], flush=True)
        if args.equal_time and scene != "simrgbd":
            subprocess.run([sys.executable, str(HERE / "mitsuba_equal_time.py"), str(out), f"{median(secs)}"],
                           check=True)
    print("\n| scene | spp | simgen Msamples/s (rounds) | Mitsuba llvm | Mitsuba scalar "
          "| simgen / llvm (range) | simgen / scalar (range) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
