"""LEARNING.md's U-Net step (b) in PyTorch, the reference for
`cargo bench -p registration --bench train_step` (run both in the same session).

ResNet-18 basic blocks on 4 x 3 x 128 x 128 (float32): stem conv 7x7 stride 2 -> 64 + GN(32)
+ ReLU; 2 blocks at 64 (64^2), 2 at 128 stride 2 (32^2), 2 at 256 stride 2 (16^2); decoder
bilinear x2 (align_corners = False) + skip + conv 3x3 + GN + ReLU twice (384 -> 128,
192 -> 64); 1x1 conv to 32, L2-normalised; loss -mean(f . t); backward; Adam.

    python registration/reference/unet_step.py [ITERS]
Prints the median step time of iterations 2..ITERS (the first in brackets).
"""
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Block(nn.Module):
    def __init__(self, i, o, stride):
        super().__init__()
        self.c1 = nn.Conv2d(i, o, 3, stride, 1, bias=False)
        self.n1 = nn.GroupNorm(32, o)
        self.c2 = nn.Conv2d(o, o, 3, 1, 1, bias=False)
        self.n2 = nn.GroupNorm(32, o)
        self.sc = None
        if stride != 1 or i != o:
            self.sc = nn.Sequential(nn.Conv2d(i, o, 1, stride, bias=False), nn.GroupNorm(32, o))

    def forward(self, x):
        y = F.relu(self.n1(self.c1(x)))
        y = self.n2(self.c2(y))
        return F.relu(y + (x if self.sc is None else self.sc(x)))


class UNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, 64, 7, 2, 3, bias=False), nn.GroupNorm(32, 64), nn.ReLU())
        self.l1 = nn.Sequential(Block(64, 64, 1), Block(64, 64, 1))
        self.l2 = nn.Sequential(Block(64, 128, 2), Block(128, 128, 1))
        self.l3 = nn.Sequential(Block(128, 256, 2), Block(256, 256, 1))
        self.u1 = nn.Sequential(nn.Conv2d(384, 128, 3, 1, 1, bias=False), nn.GroupNorm(32, 128), nn.ReLU())
        self.u2 = nn.Sequential(nn.Conv2d(192, 64, 3, 1, 1, bias=False), nn.GroupNorm(32, 64), nn.ReLU())
        self.head = nn.Conv2d(64, 32, 1)

    def forward(self, x):
        a = self.l1(self.stem(x))
        b = self.l2(a)
        c = self.l3(b)
        up = lambda t: F.interpolate(t, scale_factor=2, mode="bilinear", align_corners=False)
        y = self.u1(torch.cat([up(c), b], 1))
        y = self.u2(torch.cat([up(y), a], 1))
        return F.normalize(self.head(y), dim=1)


def main():
    iters = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    torch.manual_seed(0)
    model = UNet()
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    x = torch.randn(4, 3, 128, 128)
    t = F.normalize(torch.randn(4, 32, 64, 64), dim=1)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        opt.zero_grad()
        loss = -(model(x) * t).sum(1).mean()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    rest = sorted(times[1:])
    params = sum(p.numel() for p in model.parameters())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {params / 1e6:.2f} M parameters")
    print(f"U-Net step median {rest[len(rest) // 2]:.3f} s (first {times[0]:.3f} s)")


if __name__ == "__main__":
    main()
