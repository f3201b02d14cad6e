#!/usr/bin/env python3
"""The pose-quality table of an `f2m train --stage f2m|f2f` checkpoint, recomputed
independently from its records.

For every trained subsequence (CKPT/subsequences/NNNN.json), every pair of keyframes
a < b is compared with the dataset's own poses (a simple-layout `poses.txt`: one line
per frame in order, id then 16 numbers of camera-to-world; rotations re-orthonormalised):
the rotation error (degrees) and the translation error (cm) of a_from_b, for all pairs
and for those whose ground-truth rotation exceeds 20 deg, for each recorded pose set
(untracked, tracked, mapped; frame-to-frame: chained). The pooled mean / median are
compared with CKPT/pose_quality.csv: a count that differs, or a value further apart
than the CSV's rounding (4 decimals), fails the script. With --poses, the
checkpoint's subsequences must all come from the sequence whose poses are given; with
--root, each record's sequence (a folder under the dataset's root) has its own
`poses.txt`.

    python3 pose_quality.py CKPT_DIR --poses ../shared/data/NAME/poses.txt
    python3 pose_quality.py CKPT_DIR --root DATASET_ROOT
"""

import argparse
import csv
import glob
import json
import os
import sys

import numpy as np


def reference_poses(path):
    # The n-th pose line is frame n (the simple layout lists its frames in order).
    table = {}
    for line in open(path):
        parts = line.split()
        if len(parts) != 17 or line.lstrip().startswith("#"):
            continue
        m = np.array(parts[1:], float).reshape(4, 4)
        u, _, vt = np.linalg.svd(m[:3, :3])
        m[:3, :3] = u @ vt
        table[len(table)] = m
    return table


def rotation_deg(r):
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.degrees(np.arctan2(np.linalg.norm(w), np.trace(r) - 1.0))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--poses", help="the sequence's poses.txt (line n = frame n)")
    which.add_argument("--root", help="the dataset's root: ROOT/SEQUENCE/poses.txt per record")
    args = ap.parse_args()
    tables = {}

    def poses_of(sequence):
        if sequence not in tables:
            path = args.poses or os.path.join(args.root, sequence, "poses.txt")
            tables[sequence] = reference_poses(path)
        return tables[sequence]

    pooled = {}
    sequences = set()
    for path in sorted(glob.glob(os.path.join(args.checkpoint, "subsequences", "*.json"))):
        rec = json.load(open(path))
        if rec["skipped"] is not None:
            continue
        sequences.add(rec["sequence"])
        if args.poses and len(sequences) > 1:
            sys.exit(f"pose_quality.py: {args.checkpoint} trained on several sequences {sorted(sequences)}; use --root")
        kinds = ["untracked", "tracked", "mapped"] if rec["stage"] == "f2m" else ["chained"]
        frames = rec["keyframes"]
        gt = poses_of(rec["sequence"])
        for kind in kinds:
            poses = [np.array(p, float) for p in rec["mapped" if kind == "chained" else kind]]
            for a in range(len(frames)):
                for b in range(a + 1, len(frames)):
                    if frames[a] not in gt or frames[b] not in gt:
                        continue
                    g = np.linalg.inv(gt[frames[a]]) @ gt[frames[b]]
                    e = np.linalg.inv(poses[a]) @ poses[b]
                    err = (rotation_deg(e[:3, :3] @ g[:3, :3].T),
                           100.0 * np.linalg.norm(e[:3, 3] - g[:3, 3]))
                    pooled.setdefault((kind, "all"), []).append(err)
                    if rotation_deg(g[:3, :3]) > 20.0:
                        pooled.setdefault((kind, "rotated>20deg"), []).append(err)
    written = {}
    with open(os.path.join(args.checkpoint, "pose_quality.csv"), newline="") as f:
        for r in csv.DictReader(f):
            if r["subsequence"] == "all":
                written[(r["poses"], r["pairs"])] = r
    bad = []
    print("| poses | pairs | count | rotation (deg) mean / median | translation (cm) mean / median |")
    print("|---|---|---|---|---|")
    for key in sorted(set(pooled) | set(written)):
        errs = np.array(pooled.get(key, []), float).reshape(-1, 2)
        w = written.get(key)
        if w is None or int(w["count"]) != len(errs):
            bad.append(f"{key}: {len(errs)} pairs here, {w and w['count']} in pose_quality.csv")
            continue
        if len(errs) == 0:
            continue
        ours = [errs[:, 0].mean(), np.median(errs[:, 0]), errs[:, 1].mean(), np.median(errs[:, 1])]
        theirs = [float(w[c]) for c in ("rotation_mean_deg", "rotation_median_deg",
                                        "translation_mean_cm", "translation_median_cm")]
        # pose_quality.csv holds 4 decimals.
        if any(abs(o - t) > 5e-5 + 1e-6 for o, t in zip(ours, theirs)):
            bad.append(f"{key}: {ours} here, {theirs} in pose_quality.csv")
        print(f"| {key[0]} | {key[1]} | {len(errs)} | {ours[0]:.2f} / {ours[1]:.2f} | {ours[2]:.2f} / {ours[3]:.2f} |")
    if bad:
        sys.exit("pose_quality.py: differs from the checkpoint's pose_quality.csv:\n  " + "\n  ".join(bad))
    print(f"\nAgrees with {os.path.join(args.checkpoint, 'pose_quality.csv')} (to its 4 decimals).")


if __name__ == "__main__":
    main()
