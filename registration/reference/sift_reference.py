"""Checks registration::classic::sift against OpenCV's SIFT on the same images.

    target/debug/examples/sift_features OUT_DIR IMAGE...
    python3 registration/reference/sift_reference.py OUT_DIR

For each image the example decoded (OUT_DIR/NNNN.png, beside our NNNN.json), OpenCV's
`cv2.SIFT_create()` (its defaults, which ours copies) runs on
`cvtColor(imread(NNNN.png), COLOR_BGR2GRAY)`, and its keypoints are paired with ours: a pair
is the nearest of ours within POSITION_PX of an OpenCV keypoint whose size is within
SIZE_REL and angle within ANGLE_DEG. Fails unless, over all images,
  - recall (OpenCV keypoints paired) and precision (ours paired) are at least MIN_PAIRED,
  - the paired descriptors' L2 distance is below DESCRIPTOR_REL of their norm (512) for
    at least MIN_PAIRED of the pairs.
Prints the figures per image and in all.
"""
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

POSITION_PX = 0.05
SIZE_REL = 0.01
ANGLE_DEG = 1.0
DESCRIPTOR_REL = 0.02
MIN_PAIRED = 0.99


def opencv_features(path):
    grey = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
    kps, desc = cv2.SIFT_create().detectAndCompute(grey, None)
    table = np.array([[k.pt[0], k.pt[1], k.size, k.angle] for k in kps], dtype=np.float64).reshape(-1, 4)
    return table, (desc if desc is not None else np.zeros((0, 128), np.float32))


def pair_up(theirs, ours):
    """Index into `ours` for each of `theirs`, or -1."""
    out = np.full(len(theirs), -1)
    if len(ours) == 0 or len(theirs) == 0:
        return out
    tree = cKDTree(ours[:, :2])
    for i, t in enumerate(theirs):
        for j in tree.query_ball_point(t[:2], POSITION_PX):
            o = ours[j]
            da = abs((o[3] - t[3] + 180.0) % 360.0 - 180.0)
            if abs(o[2] / t[2] - 1.0) <= SIZE_REL and da <= ANGLE_DEG:
                out[i] = j
                break
    return out


def main(out_dir):
    images = sorted(Path(out_dir).glob("[0-9][0-9][0-9][0-9].png"))
    if not images:
        sys.exit(f"no NNNN.png in {out_dir}: run the sift_features example first")
    totals = np.zeros(4)  # theirs, ours, paired, descriptors close
    rel_all = []
    for image in images:
        doc = json.loads(image.with_suffix(".json").read_text())
        ours = np.array(doc["keypoints"], dtype=np.float64).reshape(-1, 6)
        ours_desc = np.array(doc["descriptors"], dtype=np.float32).reshape(-1, 128)
        theirs, theirs_desc = opencv_features(image)
        idx = pair_up(theirs, ours)
        paired = idx >= 0
        rel = np.linalg.norm(theirs_desc[paired] - ours_desc[idx[paired]], axis=1) / 512.0
        rel_all.append(rel)
        close = int((rel < DESCRIPTOR_REL).sum())
        totals += [len(theirs), len(ours), paired.sum(), close]
        print(f"{doc['source']}: OpenCV {len(theirs)}, ours {len(ours)}, paired {paired.sum()}, "
              f"descriptor distance / 512 median {np.median(rel) if len(rel) else float('nan'):.4f}, "
              f"max {rel.max() if len(rel) else float('nan'):.4f}")
    theirs, ours, paired, close = totals
    rel = np.concatenate(rel_all)
    recall, precision = paired / max(theirs, 1), paired / max(ours, 1)
    close_share = close / max(paired, 1)
    print(f"all {len(images)} images: OpenCV {cv2.__version__}, recall {recall:.4f}, precision {precision:.4f}, "
          f"descriptors within {DESCRIPTOR_REL} of 512: {close_share:.4f} "
          f"(median {np.median(rel):.4f}, 99th percentile {np.percentile(rel, 99):.4f})")
    bad = [f"{name} {v:.4f} < {MIN_PAIRED}" for name, v in
           (("recall", recall), ("precision", precision), ("descriptor agreement", close_share)) if v < MIN_PAIRED]
    if theirs == 0:
        bad.append("OpenCV found no keypoints: the images are not a test")
    if bad:
        sys.exit("sift differs from OpenCV: " + "; ".join(bad))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
