"""Open3D's ICP and FPFH + RANSAC as bench `external` methods, with the same settings
as bench's own baselines (registration::classic::ClassicConfig), for side-by-side runs:

    bench ... --external 'open3d-icp=python3 bench/reference/open3d_method.py icp' \
              --external 'open3d-fpfh=python3 bench/reference/open3d_method.py fpfh'

bench appends the pair-list and output paths; with `--external-worker` instead of
`--external` the script starts once per bench thread and answers pair after pair on
its pipes (external_protocol.py). Open3D runs single-threaded, seeded afresh for every
pair (its multi-threaded RANSAC is not reproducible; METHOD-SOURCES.md §11). Each output
line carries "seconds": the registration time without start-up.
"""
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

import external_protocol  # noqa: E402

VOXEL_M = 0.025
NORMAL_RADIUS_M = 0.05
FPFH_RADIUS_M = 0.125
RANSAC_DISTANCE_M = 0.0375
ICP_STAGES = [(0.10, 30), (0.05, 30)]


def cloud(line, tag):
    k = line["intrinsics"]
    intr = o3d.camera.PinholeCameraIntrinsic(k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])
    depth = o3d.io.read_image(line[f"{tag}_depth"])
    pcd = o3d.geometry.PointCloud.create_from_depth_image(depth, intr, depth_scale=line["depth_scale"], depth_trunc=1e9)
    pcd = pcd.voxel_down_sample(VOXEL_M)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=30))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    return pcd


def icp(src, ref, init):
    T = init
    for dist, iters in ICP_STAGES:
        T = o3d.pipelines.registration.registration_icp(
            src, ref, dist, T,
            o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iters),
        ).transformation
    return T


def fpfh(src, ref):
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=FPFH_RADIUS_M, max_nn=100)
    fs = o3d.pipelines.registration.compute_fpfh_feature(src, param)
    fr = o3d.pipelines.registration.compute_fpfh_feature(ref, param)
    reg = o3d.pipelines.registration
    result = reg.registration_ransac_based_on_feature_matching(
        src, ref, fs, fr, False, RANSAC_DISTANCE_M,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(RANSAC_DISTANCE_M)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    return icp(src, ref, result.transformation)


def main(method, paths):
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

    def register(line):
        src, ref = cloud(line, "src"), cloud(line, "ref")
        T = icp(src, ref, np.eye(4)) if method == "icp" else fpfh(src, ref)
        return {"est_ref_from_src": np.asarray(T).tolist()}

    external_protocol.serve(register, lambda: o3d.utility.random.seed(77), paths,
                            "usage: open3d_method.py icp|fpfh [PAIRS.jsonl OUT.jsonl]")


if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in ("icp", "fpfh"):
        sys.exit("usage: open3d_method.py icp|fpfh [PAIRS.jsonl OUT.jsonl]")
    main(sys.argv[1], sys.argv[2:])
