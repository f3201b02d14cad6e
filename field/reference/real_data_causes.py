#!/usr/bin/env python3
"""What a real RGB-D sequence does to photometric and geometric losses, measured under
its reference poses, independently of the toolkit (numpy + OpenCV only).

For consecutive keyframes a -> b (every `--every` frames) the depth pixels of b are
back-projected, moved into a by the reference poses and projected; where a's depth
agrees within 3 cm (the same surface) the script compares:

- colour: grey-level RMS difference of corresponding pixels, with the colour as stored
  and, with --color-camera, reprojected from the colour camera onto the depth grid (the
  registry's `color_camera`): misregistration shows as a large drop;
- exposure: mean brightness ratio b / a and the affine fit grey_b = gain grey_a + bias
  (RMS difference before and after the fit): auto-exposure shows as ratios away from 1
  that an affine correction removes;
- depth: |z_b->a - z_a| by depth band, away from and near depth edges (jumps and holes
  dilated by 3 px): Kinect noise grows with depth; edges carry the outliers.

    python3 real_data_causes.py ../shared/data/sevenscenes_redkitchen_0_199 \
        --color-camera 528.51,528.51,319.31,239.31,-0.0194

Simple layout only (color/ depth/ poses.txt intrinsics.txt). Prints Markdown.
"""

import argparse
import glob
import os

import cv2
import numpy as np
from scipy import ndimage


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("--color-camera", help="fx,fy,cx,cy,tx (colour from depth, metres)")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--every", type=int, default=20)
    args = ap.parse_args()
    fx, fy, cx, cy, w, h, scale = [float(v) for v in open(f"{args.root}/intrinsics.txt").read().split()]
    w, h = int(w), int(h)
    poses = {}
    for line in open(f"{args.root}/poses.txt"):
        p = line.split()
        if len(p) == 17:
            poses[int(p[0])] = np.array(p[1:], float).reshape(4, 4)
    u, v = np.meshgrid(np.arange(w), np.arange(h))

    def color_path(i):
        return glob.glob(f"{args.root}/color/{i:06d}.*")[0]

    def load(i, camera):
        d = cv2.imread(f"{args.root}/depth/{i:06d}.png", cv2.IMREAD_UNCHANGED).astype(np.float64)
        d[d >= 65535] = 0
        d /= scale
        c = cv2.imread(color_path(i))[:, :, ::-1].astype(np.float32) / 255
        if camera is not None:
            fxc, fyc, cxc, cyc, tx = camera
            z = np.where(d > 0, d, np.median(d[d > 0]))
            x = (u - cx) * z / fx + tx
            y = (v - cy) * z / fy
            mu = (fxc * x / z + cxc).astype(np.float32)
            mv = (fyc * y / z + cyc).astype(np.float32)
            c = cv2.remap(c, mu, mv, cv2.INTER_LINEAR)
        return c.mean(axis=2), d

    def edges(d):
        jump = np.zeros(d.shape, bool)
        for ax in (0, 1):
            a = np.take(d, range(d.shape[ax] - 1), axis=ax)
            b = np.take(d, range(1, d.shape[ax]), axis=ax)
            m = (np.abs(a - b) > np.maximum(0.05, 0.03 * np.minimum(a, b))) | (a == 0) | (b == 0)
            if ax == 0:
                jump[:-1] |= m
                jump[1:] |= m
            else:
                jump[:, :-1] |= m
                jump[:, 1:] |= m
        return ndimage.binary_dilation(jump, iterations=3)

    camera = [float(x) for x in args.color_camera.split(",")] if args.color_camera else None
    keys = list(range(0, args.frames, args.every))
    print(f"# {os.path.basename(os.path.normpath(args.root))}\n")
    print("| pair | pixels | grey RMS as stored | grey RMS registered | brightness ratio | affine gain / bias | RMS after affine |")
    print("|---|---|---|---|---|---|---|")
    residuals = []
    for a, b in zip(keys[:-1], keys[1:]):
        stored = [load(i, None) for i in (a, b)]
        reg = [load(i, camera) for i in (a, b)] if camera else stored
        (_, da), (_, db) = stored
        m = db > 0
        z = db[m]
        pts = np.stack([(u[m] - cx) * z / fx, (v[m] - cy) * z / fy, z, np.ones_like(z)])
        q = np.linalg.inv(poses[a]) @ poses[b] @ pts
        ua = np.round(fx * q[0] / q[2] + cx).astype(int)
        va = np.round(fy * q[1] / q[2] + cy).astype(int)
        ok = (q[2] > 0.1) & (ua >= 20) & (ua < w - 20) & (va >= 20) & (va < h - 20)
        ua, va, zq = ua[ok], va[ok], q[2][ok]
        za = da[va, ua]
        same = (za > 0) & (np.abs(za - zq) < 0.03)
        has = za > 0
        residuals.append((zq[has] - za[has], za[has], edges(db)[m][ok][has]))

        def greys(pair):
            (ga, _), (gb, _) = pair
            return ga[va[same], ua[same]], gb[m][ok][same]

        sa, sb = greys(stored)
        ra, rb = greys(reg)
        rms = lambda x, y: np.sqrt(np.mean((x - y) ** 2))
        design = np.stack([ra, np.ones_like(ra)], 1)
        (gain, bias), *_ = np.linalg.lstsq(design, rb, rcond=None)
        print(
            f"| {a}-{b} | {same.sum()} | {rms(sa, sb):.3f} | {rms(ra, rb):.3f} | {rb.mean() / ra.mean():.3f} "
            f"| {gain:.3f} / {bias:+.3f} | {rms(design @ [gain, bias], rb):.3f} |"
        )
    r = np.concatenate([x[0] for x in residuals])
    dep = np.concatenate([x[1] for x in residuals])
    edge = np.concatenate([x[2] for x in residuals])
    near = np.abs(r) < 0.3
    print("\n| depth band (m) | where | points | median |dz| (cm) | p90 |dz| (cm) | beyond 5 cm |")
    print("|---|---|---|---|---|---|")
    for lo in np.arange(0.5, 4.0, 0.5):
        band = (dep >= lo) & (dep < lo + 0.5) & near
        for name, mask in (("interior", band & ~edge), ("edges", band & edge)):
            if mask.sum() < 100:
                continue
            x = np.abs(r[mask])
            print(
                f"| {lo:.1f}-{lo + 0.5:.1f} | {name} | {mask.sum()} | {np.median(x) * 100:.2f} "
                f"| {np.percentile(x, 90) * 100:.2f} | {(x > 0.05).mean() * 100:.1f} % |"
            )


if __name__ == "__main__":
    main()
