#!/usr/bin/env python3
"""An independent check of a sequence's reference poses: Open3D's dense RGB-D odometry,
frame to frame over every frame, chained between keyframes, compared per keyframe pair
with the reference and with `f2m optimize-poses` records (Open3D and numpy only; none of
the toolkit's code).

Consecutive frames of a 30 Hz sequence move by millimetres and a fraction of a degree,
where dense odometry is at its most accurate, so the chain over the 20 frames between two
keyframes is an estimate made by another method (photometric, or photometric plus
geometric, Steinbrücker et al. and Park et al. as Open3D implements them), from other
data (all 20 frames instead of two) and with no field and no two-keyframe ICP. Where
this chain agrees with the refined poses and not with the reference, the reference's
error is what the comparison with it measures.

    python3 independent_odometry.py ../shared/data/sevenscenes_redkitchen_0_199 \
        --color-camera 528.51,528.51,319.31,239.31,-0.0194 --invalid 0,65535 \
        icp=reports/pose-refinement/sevenscenes_icp.json \
        gtnoise=reports/pose-refinement/sevenscenes_gtnoise.json

Simple layout only (color/ depth/ poses.txt intrinsics.txt). Prints Markdown: per pair,
rotation (deg) / translation (cm) of each estimate against the reference and against
the direct hybrid alignment of the two keyframes (from the chain's estimate).
"""

import argparse
import glob
import json
import os

import cv2
import numpy as np
import open3d as o3d


def rotation_deg(r):
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return np.degrees(np.arctan2(np.linalg.norm(w), np.trace(r) - 1.0))


def relative_error(a_from_b, ref_a_from_b):
    return (rotation_deg(ref_a_from_b[:3, :3].T @ a_from_b[:3, :3]),
            100.0 * np.linalg.norm(a_from_b[:3, 3] - ref_a_from_b[:3, 3]))


def orthonormal(m):
    m = m.copy()
    u, _, vt = np.linalg.svd(m[:3, :3])
    m[:3, :3] = u @ vt
    return m


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root")
    ap.add_argument("--color-camera", help="fx,fy,cx,cy,tx (colour from depth, metres)")
    ap.add_argument("--invalid", default="0", help="raw depth values that mean no depth")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--every", type=int, default=20)
    ap.add_argument("runs", nargs="*", help="label=record.json of f2m optimize-poses")
    args = ap.parse_intermixed_args()
    fx, fy, cx, cy, w, h, scale = [float(v) for v in open(f"{args.root}/intrinsics.txt").read().split()]
    w, h = int(w), int(h)
    invalid = [int(v) for v in args.invalid.split(",")]
    reference = {}
    for line in open(f"{args.root}/poses.txt"):
        p = line.split()
        if len(p) == 17:
            reference[int(p[0])] = orthonormal(np.array(p[1:], float).reshape(4, 4))
    camera = [float(x) for x in args.color_camera.split(",")] if args.color_camera else None
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    intrinsic = o3d.camera.PinholeCameraIntrinsic(w, h, fx, fy, cx, cy)

    def load(i):
        raw = cv2.imread(f"{args.root}/depth/{i:06d}.png", cv2.IMREAD_UNCHANGED)
        d = raw.astype(np.float32) / scale
        d[np.isin(raw, invalid)] = 0
        c = cv2.imread(glob.glob(f"{args.root}/color/{i:06d}.*")[0])[:, :, ::-1].astype(np.float32) / 255
        if camera is not None:
            fxc, fyc, cxc, cyc, tx = camera
            z = np.where(d > 0, d, np.median(d[d > 0]))
            x = (u - cx) * z / fx + tx
            y = (v - cy) * z / fy
            c = cv2.remap(c, (fxc * x / z + cxc).astype(np.float32), (fyc * y / z + cyc).astype(np.float32),
                          cv2.INTER_LINEAR)
        grey = np.ascontiguousarray(c.mean(axis=2), dtype=np.float32)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(grey), o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=4.0,
            convert_rgb_to_intensity=False)

    option = o3d.pipelines.odometry.OdometryOption(
        iteration_number_per_pyramid_level=o3d.utility.IntVector([20, 10, 5]),
        depth_diff_max=0.07, depth_min=0.3, depth_max=4.0)
    terms = {
        "hybrid": o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
        "colour": o3d.pipelines.odometry.RGBDOdometryJacobianFromColorTerm(),
    }
    frames = [load(i) for i in range(args.frames)]
    # world_from_camera of every frame, world = frame 0, per odometry term.
    chains = {}
    failures = {}
    for name, term in terms.items():
        poses = [np.eye(4)]
        velocity = np.eye(4)
        failures[name] = []
        for i in range(1, args.frames):
            # target = frame i-1, source = frame i: the result maps i's points into i-1's.
            ok, prev_from_cur, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
                frames[i], frames[i - 1], intrinsic, velocity, term, option)
            if not ok:
                failures[name].append(i)
                prev_from_cur = velocity
            velocity = prev_from_cur
            poses.append(poses[-1] @ prev_from_cur)
        chains[name] = poses
    keys = list(range(0, args.frames, args.every))
    pairs = list(zip(keys[:-1], keys[1:]))

    estimates = {}
    for name, poses in chains.items():
        estimates[f"Open3D {name} chain"] = [np.linalg.inv(poses[a]) @ poses[b] for a, b in pairs]
    # The same odometry run directly between the two keyframes, from the hybrid chain's
    # estimate: two frames, as ICP, but Open3D's objective and no drift of the chain.
    direct = []
    for (a, b), guess in zip(pairs, estimates["Open3D hybrid chain"]):
        ok, a_from_b, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
            frames[b], frames[a], intrinsic, guess, terms["hybrid"], option)
        direct.append(a_from_b if ok else guess)
        if not ok:
            failures["hybrid"].append(f"{a}-{b} direct")
    estimates["Open3D hybrid direct"] = direct
    for spec in args.runs:
        label, path = spec.split("=", 1)
        rec = json.load(open(path))
        idx = rec["keyframe_indices"]
        assert [(idx[k], idx[k + 1]) for k in range(len(idx) - 1)] == pairs, f"{path}: other keyframes"
        for tag, poses in (("start", rec["initial_world_from_camera"]),
                           ("refined", rec["refinement"]["world_from_camera"])):
            p = [np.array(m, float) for m in poses]
            estimates[f"{label} {tag}"] = [np.linalg.inv(p[k]) @ p[k + 1] for k in range(len(pairs))]
    ref = [np.linalg.inv(reference[a]) @ reference[b] for a, b in pairs]
    # The second reference: the direct two-keyframe alignment (the chain drifts by about
    # a degree over 20 steps even where ICP and the reference agree).
    second = "Open3D hybrid direct"
    hybrid = estimates[second]

    print(f"# {os.path.basename(os.path.normpath(args.root))}: Open3D {o3d.__version__} odometry over "
          f"frames 0-{args.frames - 1}, keyframes every {args.every}\n")
    for name, f in failures.items():
        print(f"- {name} odometry: {len(f)} of {args.frames - 1} frame steps reported failure"
              + (f" (frames {f}; the previous step's motion was kept)" if f else ""))
    header = "| estimate | " + " | ".join(f"{a}-{b}" for a, b in pairs) + " | mean | median |"
    rule = "|---|" + "---|" * (len(pairs) + 2)
    for title, against in (("against the reference", ref), (f"against the {second} alignment", hybrid)):
        print(f"\nPer pair, rotation (deg) / translation (cm), {title}:\n")
        print(header)
        print(rule)
        for name, rel in estimates.items():
            if against is hybrid and name == second:
                rel = ref
                name = "reference"
            e = np.array([relative_error(r, g) for r, g in zip(rel, against)])
            cells = " | ".join(f"{r:.2f} / {t:.2f}" for r, t in e)
            print(f"| {name} | {cells} | {e[:, 0].mean():.2f} / {e[:, 1].mean():.2f} "
                  f"| {np.median(e[:, 0]):.2f} / {np.median(e[:, 1]):.2f} |")


if __name__ == "__main__":
    main()
