"""PyTorch reference for one hash-grid optimisation step (LEARNING.md, step (c)).

1024 x 53 = 54,272 points go through a learnable 6-dof pose (Rodrigues rotation plus
translation), a 16-level x 2-feature hash grid with 2^19 entries per level (every level
hashed with tiny-cuda-nn's primes, trilinear weights, index_select on one table), an MLP
32 -> 32 -> 1 with ReLU, an MSE loss, backward and an Adam step on the table, the MLP and
the pose. Prints the median seconds per step over steps 2-6 and the first step's time.

    python3 field/reference/hash_step.py [--steps 6] [--threads N]

`cargo bench -p field --bench iteration` runs the same step with this toolkit's field
(which also has the one-blob encoding and Co-SLAM's two decoders): compare the two on the
same machine in the same session.
"""

import argparse
import statistics
import time

import torch

PRIMES = (1, 2654435761, 805459861)


def rodrigues(w):
    theta = torch.sqrt((w * w).sum() + 1e-12)
    k = w / theta
    kx, ky, kz = k[0], k[1], k[2]
    zero = torch.zeros((), dtype=w.dtype)
    K = torch.stack([
        torch.stack([zero, -kz, ky]),
        torch.stack([kz, zero, -kx]),
        torch.stack([-ky, kx, zero]),
    ])
    eye = torch.eye(3, dtype=w.dtype)
    return eye + torch.sin(theta) * K + (1 - torch.cos(theta)) * (K @ K)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    n = 1024 * 53
    levels, feats, log2_t = 16, 2, 19
    t_size = 1 << log2_t
    scales = [16.0 * (2048.0 / 16.0) ** (l / (levels - 1)) - 1.0 for l in range(levels)]
    table = torch.nn.Parameter(torch.empty(levels * t_size, feats).uniform_(-1e-4, 1e-4))
    mlp = torch.nn.Sequential(torch.nn.Linear(levels * feats, 32), torch.nn.ReLU(), torch.nn.Linear(32, 1))
    w = torch.nn.Parameter(torch.tensor([1e-3, -2e-3, 1.5e-3]))
    t = torch.nn.Parameter(torch.zeros(3))
    opt = torch.optim.Adam([table, w, t, *mlp.parameters()], lr=1e-3)
    pts = torch.rand(n, 3) * 0.8 + 0.1
    target = torch.rand(n, 1)
    corners = torch.tensor([[(c >> d) & 1 for d in range(3)] for c in range(8)])
    times = []
    for _ in range(args.steps):
        start = time.perf_counter()
        x = pts @ rodrigues(w).T + t
        out = []
        for l in range(levels):
            pos = x * scales[l] + 0.5
            cell = torch.floor(pos)
            frac = pos - cell
            cell = cell.long()
            v = cell[:, None, :] + corners[None]  # [n, 8, 3]
            h = (v[..., 0] * PRIMES[0]) ^ (v[..., 1] * PRIMES[1]) ^ (v[..., 2] * PRIMES[2])
            idx = (h & (t_size - 1)) + l * t_size
            f = table.index_select(0, idx.reshape(-1)).reshape(n, 8, feats)
            wts = torch.where(corners[None].bool(), frac[:, None, :], 1 - frac[:, None, :]).prod(-1)
            out.append((f * wts[..., None]).sum(1))
        y = mlp(torch.cat(out, 1))
        loss = ((y - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - start)
    rest = times[1:] or times
    print(f"pytorch {torch.__version__} hash step: {statistics.median(rest):.3f} s per step "
          f"(first {times[0]:.3f}; {torch.get_num_threads()} threads)")


if __name__ == "__main__":
    main()
