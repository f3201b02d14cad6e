"""Loads an f2m checkpoint into a plain PyTorch module of the same architecture and checks
that it gives the toolkit's descriptors on one pair.

The checkpoint's weights (CKPT_DIR/last/model.safetensors) carry PyTorch's state_dict
names and layouts (registration/src/model/params.rs), so `load_state_dict(strict=True)`
takes them as they are; CKPT_DIR/config.json gives the widths. PAIR holds the model input
the toolkit built for one pair and its descriptors, as `f2m register --tensors PAIR`
writes it (registration/src/model/export.rs names the tensors).

    python registration/reference/load_checkpoint.py CKPT_DIR PAIR.safetensors

Prints the largest descriptor difference; exits 1 when it exceeds 1e-4.
"""
import json
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import load_file

LEVELS = 3
KERNEL_POINTS = 15
LEAKY_SLOPE = 0.1


def point_norm(x):
    """KPFCN's batch norm: per channel over all points, no affine terms."""
    centred = x - x.mean(0, keepdim=True)
    return centred / torch.sqrt((centred * centred).mean(0, keepdim=True) + 1e-5)


def gather_rows(x, index):
    """Rows `index` of x; index len(x) (the shadow) gives a zero row."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])], 0)[index.reshape(-1)]


def pixel_rows(x):
    v, c, h, w = x.shape
    return x.permute(0, 2, 3, 1).reshape(v * h * w, c)


class Unary(nn.Module):
    def __init__(self, i, o, activated):
        super().__init__()
        self.linear = nn.Linear(i, o, bias=False)
        self.activated = activated

    def forward(self, x):
        y = point_norm(self.linear(x))
        return F.leaky_relu(y, LEAKY_SLOPE) if self.activated else y


class KPConv(nn.Module):
    """Rigid KPConv with linear influence, normalised by the real neighbour count."""

    def __init__(self, i, o, extent):
        super().__init__()
        self.weights = nn.Parameter(torch.zeros(KERNEL_POINTS, i, o))
        self.register_buffer("kernel_points", torch.zeros(KERNEL_POINTS, 3))
        self.extent = extent

    def forward(self, x, hood):
        index, relative, count = hood
        q, k = index.shape
        neighbours = gather_rows(x, index).reshape(q, k, -1)
        distance = torch.linalg.norm(relative[:, None, :, :] - self.kernel_points[None, :, None, :], dim=-1)
        influence = torch.clamp(1.0 - distance / self.extent, min=0.0)
        weighted = (influence @ neighbours).reshape(q, -1)
        out = weighted @ self.weights.reshape(-1, self.weights.shape[2])
        return out / count.clamp(min=1)[:, None].to(out.dtype)


class SimpleBlock(nn.Module):
    def __init__(self, i, o, extent):
        super().__init__()
        self.conv = KPConv(i, o, extent)

    def forward(self, x, hood):
        return F.leaky_relu(point_norm(self.conv(x, hood)), LEAKY_SLOPE)


class ResnetBlock(nn.Module):
    def __init__(self, i, o, extent, strided):
        super().__init__()
        mid = max(o // 4, 1)
        self.reduce = Unary(i, mid, True)
        self.conv = KPConv(mid, mid, extent)
        self.expand = Unary(mid, o, False)
        self.shortcut = Unary(i, o, False) if i != o else None
        self.strided = strided

    def forward(self, x, hood):
        y = self.reduce(x)
        y = F.leaky_relu(point_norm(self.conv(y, hood)), LEAKY_SLOPE)
        y = self.expand(y)
        s = x
        if self.strided:
            index = hood[0]
            s = gather_rows(x, index).reshape(index.shape[0], index.shape[1], -1).max(1)[0]
        if self.shortcut is not None:
            s = self.shortcut(s)
        return F.leaky_relu(y + s, LEAKY_SLOPE)


def group_norm(groups, channels):
    return nn.GroupNorm(min(groups, channels), channels)


class ConvNormRelu(nn.Module):
    def __init__(self, i, o, k, groups):
        super().__init__()
        self.conv = nn.Conv2d(i, o, k, 1, k // 2, bias=False)
        self.norm = group_norm(groups, o)

    def forward(self, x):
        return F.relu(self.norm(self.conv(x)))


class BasicBlock(nn.Module):
    def __init__(self, i, o, stride, groups):
        super().__init__()
        self.conv1 = nn.Conv2d(i, o, 3, stride, 1, bias=False)
        self.norm1 = group_norm(groups, o)
        self.conv2 = nn.Conv2d(o, o, 3, 1, 1, bias=False)
        self.norm2 = group_norm(groups, o)
        self.shortcut = None
        if stride != 1 or i != o:
            self.shortcut = nn.Sequential(nn.Conv2d(i, o, 1, stride, 0, bias=False), group_norm(groups, o))

    def forward(self, x):
        y = F.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.relu(y + (x if self.shortcut is None else self.shortcut(x)))


class Fusion(nn.Module):
    """PointMBF's bidirectional fusion at one scale (p2i and i2p)."""

    def __init__(self, image, point, groups):
        super().__init__()
        self.p2i_project = Unary(point, image, True)
        self.p2i_conv = nn.Conv2d(2 * image, image, 1, 1, 0, bias=False)
        self.p2i_norm = group_norm(groups, image)
        self.i2p_project = Unary(image, point, True)
        self.i2p_merge = Unary(2 * point, point, True)

    def forward(self, image, points, p2i, i2p):
        v, c, h, w = image.shape
        gathered = self.p2i_project(gather_rows(points, p2i))
        gathered = gathered.reshape(v, h, w, c).permute(0, 3, 1, 2)
        to_image = F.relu(self.p2i_norm(self.p2i_conv(torch.cat([image, gathered], 1))))
        pooled = gather_rows(pixel_rows(image), i2p).reshape(i2p.shape[0], i2p.shape[1], c).max(1)[0]
        to_points = self.i2p_merge(torch.cat([points, self.i2p_project(pooled)], 1))
        return image + to_image, points + to_points


class RegistrationModel(nn.Module):
    def __init__(self, config):
        super().__init__()
        c0, p0, f, g = config["image_channels"], config["point_channels"], config["feature_dim"], config["norm_groups"]
        extent = [0.8 * config["voxel_m"] * 2.5 * 2**l for l in range(LEVELS)]
        self.stem = ConvNormRelu(3, c0, 3, g)
        self.image_stages = nn.ModuleList()
        for l in range(LEVELS):
            i, o = (c0, c0) if l == 0 else (c0 << (l - 1), c0 << l)
            self.image_stages.append(nn.ModuleList([BasicBlock(i, o, 1 if l == 0 else 2, g), BasicBlock(o, o, 1, g)]))
        self.point_simple = SimpleBlock(1, p0 // 2, extent[0])
        self.point_stages = nn.ModuleList([nn.ModuleList([ResnetBlock(p0 // 2, p0, extent[0], False)])])
        for l in range(1, LEVELS):
            i, o = p0 << (l - 1), p0 << l
            self.point_stages.append(nn.ModuleList([
                ResnetBlock(i, i, extent[l - 1], True),
                ResnetBlock(i, o, extent[l], False),
                ResnetBlock(o, o, extent[l], False),
            ]))
        self.fusions = nn.ModuleList([Fusion(c0 << l, p0 << l, g) for l in range(LEVELS)])
        self.up = nn.ModuleList([ConvNormRelu(6 * c0, 2 * c0, 3, g), ConvNormRelu(3 * c0, c0, 3, g)])
        self.out_conv = nn.Conv2d(c0, f, 1, 1, 0, bias=False)
        self.out_norm = group_norm(g, f)
        self.point_up = Unary(6 * p0, 2 * p0, True)
        self.point_last = nn.Linear(3 * p0, f, bias=False)
        self.decoder_fusion = Fusion(2 * c0, 2 * p0, g)
        self.head = nn.Linear(2 * f, f, bias=True)

    def forward(self, t):
        hood = lambda name: (t[f"{name}.index"], t[f"{name}.relative"], t[f"{name}.count"])
        up2 = lambda x: F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        x = self.stem(t["image"])
        p = self.point_simple(torch.ones(t["conv.0.index"].shape[0], 1), hood("conv.0"))
        image_skips, point_skips = [], []
        for l in range(LEVELS):
            for block in self.image_stages[l]:
                x = block(x)
            for b, block in enumerate(self.point_stages[l]):
                p = block(p, hood(f"pool.{l - 1}") if l > 0 and b == 0 else hood(f"conv.{l}"))
            x, p = self.fusions[l](x, p, t[f"p2i.{l}"], t[f"i2p.{l}.index"])
            image_skips.append(x)
            point_skips.append(p)
        y = self.up[0](torch.cat([up2(x), image_skips[1]], 1))
        q = self.point_up(torch.cat([gather_rows(p, t["upsample.1"]), point_skips[1]], 1))
        y, q = self.decoder_fusion(y, q, t["p2i.1"], t["i2p.1.index"])
        y = self.up[1](torch.cat([up2(y), image_skips[0]], 1))
        y = self.out_norm(self.out_conv(y))
        q = self.point_last(torch.cat([gather_rows(q, t["upsample.0"]), point_skips[0]], 1))
        d = self.head(torch.cat([pixel_rows(y), gather_rows(q, t["p2i.0"])], 1))
        return d / torch.linalg.norm(d, dim=1, keepdim=True).clamp(min=1e-12)


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    checkpoint, pair = sys.argv[1], sys.argv[2]
    with open(os.path.join(checkpoint, "config.json")) as f:
        config = json.load(f)["model"]
    model = RegistrationModel(config)
    weights = os.path.join(checkpoint, "last", "model.safetensors")
    model.load_state_dict(load_file(weights), strict=True)
    tensors = load_file(pair)
    with torch.no_grad():
        descriptors = model(tensors)
    expected = tensors["descriptors"]
    if descriptors.shape != expected.shape:
        sys.exit(f"descriptors {tuple(descriptors.shape)}, the toolkit's {tuple(expected.shape)}")
    difference = (descriptors - expected).abs().max().item()
    parameters = sum(p.numel() for p in model.parameters())
    print(f"torch {torch.__version__}: {weights} loaded into a PyTorch module ({parameters} parameters); "
          f"{expected.shape[0]} descriptors of {expected.shape[1]}, largest difference {difference:.2e}")
    if not difference <= 1e-4:
        sys.exit(1)


if __name__ == "__main__":
    main()
