#!/usr/bin/env python3
"""Tables of `f2m optimize-poses` runs, recomputed independently from their records.

For each run record (the `FILE.json` beside a refined trajectory), the relative pose
errors of consecutive keyframes are recomputed with numpy from the poses the record
holds (initial, tracked and final) against the dataset's own `poses.txt` (a simple-layout
sequence; rotations re-orthonormalised), and compared with the errors `f2m` wrote: any
difference above 1e-6 deg or 1e-6 cm fails the script.

    python3 pose_refinement_table.py --poses ../shared/data/NAME/poses.txt \
        'label=run.json' ['label=run2.json' ...] [--pairs]

Prints a Markdown table (mean / median rotation in degrees and translation in cm, before
and after, and wall time) and, with --pairs, each run's per-pair errors at its start,
after tracking and after mapping, and how far refinement moved each relative pose from
its start (where the start and the refinement agree with each other far better than
either agrees with the reference, the reference's own error is what is measured).
"""

import argparse
import json
import sys

import numpy as np


def reference_poses(path, indices):
    table = {}
    for line in open(path):
        parts = line.split()
        if len(parts) == 17:
            table[int(parts[0])] = np.array(parts[1:], float).reshape(4, 4)
    out = []
    for i in indices:
        m = table[i].copy()
        u, _, vt = np.linalg.svd(m[:3, :3])
        m[:3, :3] = u @ vt
        out.append(m)
    return out


def rotation_deg(r):
    # atan2 form: exact at zero, as the toolkit's.
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.degrees(np.arctan2(np.linalg.norm(w), np.trace(r) - 1.0))


def pair_error(est_a, est_b, gt_a, gt_b):
    e = np.linalg.inv(est_a) @ est_b
    g = np.linalg.inv(gt_a) @ gt_b
    return rotation_deg(g[:3, :3].T @ e[:3, :3]), 100.0 * np.linalg.norm(e[:3, 3] - g[:3, 3])


def mean_median(v):
    v = np.asarray(v, float)
    return v.mean(), np.median(v)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--poses", required=True, help="the sequence's poses.txt")
    ap.add_argument("--pairs", action="store_true", help="per-pair errors of each run")
    ap.add_argument("--between", action="append", default=[], metavar="A,B",
                    help="per pair, how far run A's refined relative poses are from run B's "
                         "(B may be B:start for B's initial poses)")
    ap.add_argument("runs", nargs="+", help="label=record.json")
    args = ap.parse_args()
    rows = []
    poses_of = {}
    for spec in args.runs:
        label, path = spec.split("=", 1)
        rec = json.load(open(path))
        idx = rec["keyframe_indices"]
        gt = reference_poses(args.poses, idx)
        arr = lambda p: np.array(p, float)
        init = [arr(p) for p in rec["initial_world_from_camera"]]
        final = [arr(p) for p in rec["refinement"]["world_from_camera"]]
        before = [pair_error(init[i - 1], init[i], gt[i - 1], gt[i]) for i in range(1, len(idx))]
        after = [pair_error(final[i - 1], final[i], gt[i - 1], gt[i]) for i in range(1, len(idx))]
        # The tracked pose of keyframe i was tracked from the previous keyframe's pose at
        # that time: untracked_i = prev_then * (init_{i-1}^-1 init_i).
        tracked = []
        for d in rec["refinement"]["keyframes"]:
            i = d["index"]
            rel = np.linalg.inv(init[i - 1]) @ init[i]
            prev_then = arr(d["untracked"]) @ np.linalg.inv(rel)
            tracked.append(pair_error(prev_then, arr(d["tracked"]), gt[i - 1], gt[i]))
        for name, ours in (("initial", before), ("refined", after)):
            theirs = rec["errors"][name]
            for k, (r, t) in enumerate(ours):
                if abs(r - theirs["rre_deg"][k]) > 1e-6 or abs(t - 100 * theirs["rte_m"][k]) > 1e-6:
                    sys.exit(f"{path}: pair {k} {name}: numpy {r:.6f} deg / {t:.6f} cm, "
                             f"f2m {theirs['rre_deg'][k]:.6f} / {100 * theirs['rte_m'][k]:.6f}")
        poses_of[label] = (idx, final)
        poses_of[label + ":start"] = (idx, init)
        skipped = sum(1 for d in rec["refinement"]["keyframes"] if d.get("skipped"))
        rows.append((label, before, after, rec["wall_s"], skipped))
        if args.pairs:
            print(f"\n{label} ({path}): per pair, rotation (deg) / translation (cm)\n")
            print("| pair | start | tracked | refined | refined vs start | tracked from | depth agreement | note |")
            print("|---|---|---|---|---|---|---|---|")
            for k, d in enumerate(rec["refinement"]["keyframes"]):
                note = d.get("skipped") or "; ".join(d.get("notes", []))
                note = note.split(":")[0] if note else ""
                # How far refinement moved the relative pose from where it started.
                moved = pair_error(final[k], final[k + 1], init[k], init[k + 1])
                print(f"| {idx[k]}-{idx[k + 1]} | {before[k][0]:.2f} / {before[k][1]:.2f} "
                      f"| {tracked[k][0]:.2f} / {tracked[k][1]:.2f} "
                      f"| {after[k][0]:.2f} / {after[k][1]:.2f} | {moved[0]:.2f} / {moved[1]:.2f} "
                      f"| {d.get('tracking_start', '')} "
                      f"| {d.get('tracking_depth_agreement', float('nan')):.2f} | {note} |")
    for spec in args.between:
        a, b = spec.split(",")
        (ia, pa), (ib, pb) = poses_of[a], poses_of[b]
        assert ia == ib, f"{a} and {b} have different keyframes"
        print(f"\n{a} against {b}: per pair, rotation (deg) / translation (cm)\n")
        print("| pair | " + " | ".join(f"{ia[k]}-{ia[k + 1]}" for k in range(len(ia) - 1)) + " |")
        print("|---|" + "---|" * (len(ia) - 1))
        cells = [pair_error(pa[k], pa[k + 1], pb[k], pb[k + 1]) for k in range(len(ia) - 1)]
        print(f"| {a} vs {b} | " + " | ".join(f"{r:.2f} / {t:.2f}" for r, t in cells) + " |")
    print("\n| run | start: rotation (deg) | start: translation (cm) | refined: rotation (deg) "
          "| refined: translation (cm) | keyframes kept untracked | wall (min) |")
    print("|---|---|---|---|---|---|---|")
    for label, before, after, wall, skipped in rows:
        rb = mean_median([e[0] for e in before])
        tb = mean_median([e[1] for e in before])
        ra = mean_median([e[0] for e in after])
        ta = mean_median([e[1] for e in after])
        print(f"| {label} | {rb[0]:.2f} / {rb[1]:.2f} | {tb[0]:.2f} / {tb[1]:.2f} "
              f"| {ra[0]:.2f} / {ra[1]:.2f} | {ta[0]:.2f} / {ta[1]:.2f} | {skipped} | {wall / 60:.1f} |")


if __name__ == "__main__":
    main()
