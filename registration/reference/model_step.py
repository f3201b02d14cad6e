"""The registration model's network step in PyTorch, the reference for
`cargo bench -p registration --bench train_step -- network` (run both in the same
session, on the input that command writes).

The model is load_checkpoint.py's plain PyTorch module (the toolkit's architecture and
parameter names) with PyTorch's default initialisation; the step is forward on the
batch, the loss sum(d * w) for a fixed random w, backward and Adam (lr 1e-4, weight
decay 1e-6), as the Rust benchmark times it.

    python registration/reference/model_step.py INPUT.safetensors [paper|compact] [ITERS]

Prints the median step time of iterations 2..ITERS+1 (the first in brackets).
"""
import os
import sys
import time

import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from load_checkpoint import RegistrationModel  # noqa: E402

CONFIGS = {
    "paper": {"image_channels": 64, "point_channels": 128, "feature_dim": 32, "norm_groups": 32, "voxel_m": 0.025},
    "compact": {"image_channels": 16, "point_channels": 32, "feature_dim": 32, "norm_groups": 8, "voxel_m": 0.05},
}


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    tensors = load_file(sys.argv[1])
    config = CONFIGS[sys.argv[2] if len(sys.argv) > 2 else "paper"]
    iters = int(sys.argv[3]) if len(sys.argv) > 3 else 4
    torch.manual_seed(0)
    model = RegistrationModel(config)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-6)
    views, _, side, _ = tensors["image"].shape
    w = torch.randn(views * side * side, config["feature_dim"])
    times = []
    for _ in range(iters + 1):
        t0 = time.perf_counter()
        opt.zero_grad()
        loss = (model(tensors) * w).sum()
        loss.backward()
        opt.step()
        loss.item()
        times.append(time.perf_counter() - t0)
    rest = sorted(times[1:])
    params = sum(p.numel() for p in model.parameters())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {params} parameters, "
          f"{views} views of {side}x{side}, {tensors['conv.0.index'].shape[0]} points at layer 0")
    print(f"network step median {rest[len(rest) // 2]:.3f} s (first {times[0]:.3f} s)")


if __name__ == "__main__":
    main()
