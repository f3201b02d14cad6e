"""OpenCV's SIFT + Open3D's correspondence RANSAC as a bench `external` method: the
independent counterpart of bench's `sift` (`registration::classic::sift`), with the
same settings, for side-by-side runs:

    bench ... --external 'opencv-sift=python3 bench/reference/opencv_sift_method.py'

bench appends the pair-list and output paths; with `--external-worker` instead of
`--external` the script starts once per bench thread and answers pair after pair on its
pipes (external_protocol.py), seeded afresh for every pair. Per pair: `cv2.SIFT_create()` with its
defaults on each grey image, brute-force L2 matching with Lowe's ratio test (0.8),
matched pixels back-projected with their depth (fewer than 6 is a failure), then
Open3D's `registration_ransac_based_on_correspondence` (3.75 cm, 100k iterations at
0.999, single-threaded and seeded) and a point-to-point refit on its inliers.
Each output line carries "seconds": the registration time without start-up.
"""
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

import external_protocol  # noqa: E402

RATIO = 0.8
MIN_MATCHES = 6
RANSAC_DISTANCE_M = 0.0375


def features(line, tag):
    grey = cv2.cvtColor(cv2.imread(line[f"{tag}_color"], cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY)
    depth = cv2.imread(line[f"{tag}_depth"], cv2.IMREAD_UNCHANGED).astype(np.float64) / line["depth_scale"]
    kps, desc = cv2.SIFT_create().detectAndCompute(grey, None)
    k = line["intrinsics"]
    points, keep = [], []
    for i, kp in enumerate(kps):
        u, v = int(np.rint(kp.pt[0])), int(np.rint(kp.pt[1]))
        if 0 <= u < depth.shape[1] and 0 <= v < depth.shape[0] and depth[v, u] > 0:
            z = depth[v, u]
            points.append([(u - k["cx"]) * z / k["fx"], (v - k["cy"]) * z / k["fy"], z])
            keep.append(i)
    if not keep:
        return np.zeros((0, 3)), np.zeros((0, 128), np.float32)
    return np.array(points), desc[keep]


def register(line):
    ps, ds = features(line, "src")
    pr, dr = features(line, "ref")
    if len(ps) == 0 or len(pr) < 2:
        raise ValueError(f"{len(ps)} source and {len(pr)} reference depth-backed keypoints")
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(ds, dr, k=2)
    matches = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    if len(matches) < MIN_MATCHES:
        raise ValueError(f"{len(matches)} depth-backed SIFT matches (need {MIN_MATCHES})")
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(ps[[i for i, _ in matches]]))
    ref = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pr[[j for _, j in matches]]))
    corres = o3d.utility.Vector2iVector(np.stack([np.arange(len(matches))] * 2, axis=1).astype(np.int32))
    reg = o3d.pipelines.registration
    result = reg.registration_ransac_based_on_correspondence(
        src, ref, corres, RANSAC_DISTANCE_M, reg.TransformationEstimationPointToPoint(False), 3, [],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    T = np.asarray(result.transformation)
    moved = np.asarray(src.points) @ T[:3, :3].T + T[:3, 3]
    inliers = np.linalg.norm(moved - np.asarray(ref.points), axis=1) <= RANSAC_DISTANCE_M
    if inliers.sum() >= 3:
        T = reg.TransformationEstimationPointToPoint(False).compute_transformation(
            src, ref, o3d.utility.Vector2iVector(np.asarray(corres)[inliers]))
    return T


def main(paths):
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cv2.setNumThreads(1)

    def answer(line):
        try:
            return {"est_ref_from_src": np.asarray(register(line)).tolist()}
        except ValueError as e:
            return {"error": str(e)}

    external_protocol.serve(answer, lambda: o3d.utility.random.seed(77), paths,
                            "usage: opencv_sift_method.py [PAIRS.jsonl OUT.jsonl]")


if __name__ == "__main__":
    main(sys.argv[1:])
