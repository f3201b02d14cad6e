#!/usr/bin/env python3
"""The paper's ablation table from a finished scripts/ablation.sh folder.

Reads every bench table (OUT/bench/<dataset>-<spacing>/<protocol>/table_all.csv) and the
pose quality of every trained checkpoint (OUT/checkpoints/*/pose_quality.csv), and writes
OUT/ablation.{md,csv,tex}, OUT/pose_quality.md and OUT/SETUP.md (revision, machine, time,
the command, and per stage its command, wall time and peak memory). Standard library
only. Fails, naming the file, when a table or a method row is missing.
"""

import argparse
import csv
import datetime
import os
import platform
import subprocess
import sys

# Bench method name -> (row label, warm-up, stage).
ROWS = [
    ("icp", "ICP (no training)", "-", "-"),
    ("fpfh", "FPFH + RANSAC + ICP (no training)", "-", "-"),
    ("f2m-warmup-only", "warm-up only", "yes", "-"),
    ("f2m-frame-to-frame-no-warmup", "frame-to-frame", "no", "f2f"),
    ("f2m-frame-to-model-no-warmup", "frame-to-model", "no", "f2m"),
    ("f2m-frame-to-frame", "frame-to-frame", "yes", "f2f"),
    ("f2m-frame-to-model", "frame-to-model", "yes", "f2m"),
]
# (metric in table_all.csv, accuracy column, label).
COLUMNS = [("rre_deg", "acc_1", "rot 5 deg"), ("rte_cm", "acc_1", "trans 5 cm"),
           ("chamfer", "acc_1", "Chamfer 1"), ("rre_deg", "median", "rot median (deg)"),
           ("rte_cm", "median", "trans median (cm)")]


def fail(msg):
    sys.exit(f"ablation_table.py: {msg}")


def bench_table(folder):
    """{(method, metric): row} of the one table_all.csv under folder."""
    found = []
    for root, _, files in os.walk(folder):
        if "table_all.csv" in files:
            found.append(os.path.join(root, "table_all.csv"))
    if len(found) != 1:
        fail(f"{folder}: expected one table_all.csv, found {len(found)}")
    rows = {}
    with open(found[0], newline="") as f:
        for r in csv.DictReader(f):
            if r["split"] == "all":
                rows[(r["method"], r["metric"])] = r
    return found[0], rows


def revision():
    """The checkout's commit, with "-dirty" when tracked files differ from it."""
    def git(*args):
        try:
            return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                                  cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    rev = git("rev-parse", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no"):
        rev += "-dirty"
    return rev


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", required=True)
    ap.add_argument("--spacings", nargs="+", required=True)
    ap.add_argument("--datasets", nargs="+", required=True)
    ap.add_argument("--preset", required=True)
    ap.add_argument("--command", required=True)
    a = ap.parse_args()

    header = ["dataset", "spacing", "method", "warm-up", "stage", "pairs", "failed"] + [c[2] for c in COLUMNS]
    table = []
    sources = []
    for ds in a.datasets:
        for s in a.spacings:
            path, rows = bench_table(os.path.join(a.out, "bench", f"{ds}-{s}"))
            sources.append(path)
            for method, label, warm, stage in ROWS:
                if (method, "rre_deg") not in rows:
                    fail(f"{path}: no row for method {method}")
                first = rows[(method, "rre_deg")]
                vals = []
                for metric, col, _ in COLUMNS:
                    r = rows.get((method, metric))
                    if r is None:
                        fail(f"{path}: no {metric} row for {method}")
                    vals.append(float(r[col]))
                table.append([ds, s, label, warm, stage, int(first["pairs"]), int(first["failures"])] + vals)

    with open(os.path.join(a.out, "ablation.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in table:
            w.writerow(r[:7] + [f"{v:.4f}" for v in r[7:]])

    md = ["# Ablation: warm-up only, frame-to-frame, frame-to-model (with and without warm-up)", "",
          f"Preset `{a.preset}`. Accuracies in % (rotation 5 deg, translation 5 cm, Chamfer 1), "
          "medians in degrees and centimetres, over every pair of each bench table "
          "(failed pairs count as misses). Tables: " + ", ".join(f"`{os.path.relpath(p, a.out)}`" for p in sources) + ".", ""]
    tex = ["\\begin{tabular}{lllll" + "r" * (2 + len(COLUMNS)) + "}", "\\toprule",
           " & ".join(h.replace("_", "\\_") for h in header) + " \\\\", "\\midrule"]
    md.append("| " + " | ".join(header) + " |")
    md.append("|" + "---|" * len(header))
    for r in table:
        cells = [str(x) for x in r[:7]] + [f"{v:.1f}" if i < 3 else f"{v:.2f}" for i, v in enumerate(r[7:])]
        md.append("| " + " | ".join(cells) + " |")
        tex.append(" & ".join(c.replace("_", "\\_") for c in cells) + " \\\\")
    tex += ["\\bottomrule", "\\end{tabular}"]

    for name in ["warmup-only", "frame-to-frame", "frame-to-model", "frame-to-frame-no-warmup",
                 "frame-to-model-no-warmup"]:
        weights = os.path.join(a.out, "checkpoints", name, "last", "model.safetensors")
        if not os.path.isfile(weights):
            fail(f"{weights} missing: the {name} checkpoint has no weights")

    # Pose quality of the poses each trained checkpoint trained on.
    pq = ["# Pose quality of the training poses (against ground truth, never read by training)", "",
          "| checkpoint | poses | pairs | count | rotation (deg) mean / median | translation (cm) mean / median |",
          "|---|---|---|---|---|---|"]
    for name in ["frame-to-frame", "frame-to-model", "frame-to-frame-no-warmup", "frame-to-model-no-warmup"]:
        path = os.path.join(a.out, "checkpoints", name, "pose_quality.csv")
        if not os.path.isfile(path):
            fail(f"{path} missing")
        for r in read_csv(path):
            if r["subsequence"] == "all" and r["poses"] in ("mapped", "chained", "untracked"):
                pair = lambda a, b: "-" if r["count"] == "0" else f"{float(r[a]):.2f} / {float(r[b]):.2f}"
                pq.append(f"| {name} | {r['poses']} | {r['pairs']} | {r['count']} | "
                          f"{pair('rotation_mean_deg', 'rotation_median_deg')} | "
                          f"{pair('translation_mean_cm', 'translation_median_cm')} |")

    rev = revision()
    cpu = "unknown CPU"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    stages = os.path.join(a.out, "stages")
    wall = {}
    if os.path.isfile(os.path.join(stages, "wall_s.tsv")):
        for line in open(os.path.join(stages, "wall_s.tsv")):
            k, v = line.rstrip("\n").split("\t")
            wall[k] = int(v)
    setup = ["# SETUP", "", f"Revision {rev}; {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}; "
             f"{datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M')} UTC.", "",
             "Command:", "", "```sh", a.command, "```", "",
             "| stage | wall (s) | peak RSS (MiB) | command |", "|---|---|---|---|"]
    done = [f[:-5] for f in os.listdir(stages) if f.endswith(".done")]
    order = list(wall) + sorted(n for n in done if n not in wall)
    for name in (n for n in order if n in done):
        cmd = open(os.path.join(stages, f"{name}.cmd")).read().strip() if os.path.isfile(os.path.join(stages, f"{name}.cmd")) else "?"
        rss_path = os.path.join(stages, f"{name}.rss_kib")
        rss = f"{int(open(rss_path).read().split()[0]) / 1024:.0f}" if os.path.isfile(rss_path) else "-"
        setup.append(f"| {name} | {wall.get(name, '-')} | {rss} | `{cmd}` |")

    for fname, lines in [("ablation.md", md), ("ablation.tex", tex), ("pose_quality.md", pq), ("SETUP.md", setup)]:
        tmp = os.path.join(a.out, f".{fname}.tmp")
        with open(tmp, "w") as f:
            f.write("\n".join(lines) + "\n")
        os.replace(tmp, os.path.join(a.out, fname))


if __name__ == "__main__":
    main()
