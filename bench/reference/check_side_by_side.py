"""Fails unless each of our baselines is within a few points of (or better than) its
independent counterpart (Open3D, OpenCV) on the same pairs, from a bench summary.json.

    python3 bench/reference/check_side_by_side.py REPORT/all-20-every-10 icp:open3d-icp fpfh:open3d-fpfh sift:opencv-sift:3

Each argument is OURS:THEIRS[:SLACK_POINTS], SLACK_POINTS 5 unless given.
"""
import json
import sys
from pathlib import Path

SLACK_POINTS = 5.0


def main(proto_dir, *pairs):
    summary = json.loads((Path(proto_dir) / "summary.json").read_text())
    methods = dict((name, s) for name, s in summary["splits"]["all"][0]["methods"])
    bad = []
    for pair in pairs:
        ours, theirs, *rest = pair.split(":")
        slack = float(rest[0]) if rest else SLACK_POINTS
        for metric, mine, other in zip(
            ("rotation", "translation", "chamfer"), methods[ours]["metrics"], methods[theirs]["metrics"]
        ):
            a, b = mine[1]["accuracy_pct"][0], other[1]["accuracy_pct"][0]
            print(f"{ours} vs {theirs}: {metric} accuracy at the first threshold {a:.1f} % vs {b:.1f} %")
            if a < b - slack:
                bad.append(f"{ours} {metric}: {a:.1f} % < {theirs} {b:.1f} % - {slack}")
    if bad:
        sys.exit("\n".join(bad))


if __name__ == "__main__":
    main(*sys.argv[1:])
