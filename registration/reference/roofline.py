"""How fast the registration model's network step (forward + backward) can be on this
machine: its floating-point work, counted independently of the Rust code, over the
throughput the machine reaches on such work in libtorch's own kernels (MKL GEMM,
oneDNN convolution).

The count is PyTorch's FlopCounterMode over load_checkpoint.py's plain module (the
toolkit's architecture) on the input that `cargo bench -p registration --bench
train_step -- network paper 1 4 INPUT` writes: the matrix products and convolutions of
the forward pass and of forward + backward. Everything else the step does (norms,
activations, gathers, max pooling, Adam) is left out.

The rates are the best of ITERS timed runs of one convolution at the U-Net's stage-0
shape (forward and both gradients, 3x3, 64 -> 64 channels at 128x128 over the batch's
views), of one matrix product at the point branch's typical shape (the rows of layer 0
by 256 by 128, forward and both gradients) and of a 2048-square product (the machine's
GEMM peak). Two figures follow:
- an estimate: the convolutions at the first rate, the products at the second (other
  shapes of the model may run faster or slower than these two);
- a lower bound: all the counted work at the best of the three rates.

    python registration/reference/roofline.py INPUT.safetensors [ITERS]
"""
import os
import sys
import time

import torch
import torch.nn.functional as F
from safetensors.torch import load_file
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from load_checkpoint import RegistrationModel  # noqa: E402

PAPER = {"image_channels": 64, "point_channels": 128, "feature_dim": 32, "norm_groups": 32, "voxel_m": 0.025}


def best_seconds(run, iters):
    run()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    tensors = load_file(sys.argv[1])
    iters = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    torch.manual_seed(0)
    model = RegistrationModel(PAPER)
    views, _, side, _ = tensors["image"].shape
    points = tensors["conv.0.index"].shape[0]
    w = torch.randn(views * side * side, PAPER["feature_dim"])

    counts = {}
    for what in ("forward", "step"):
        counter = FlopCounterMode(display=False)
        with counter:
            loss = (model(tensors) * w).sum()
            if what == "step":
                loss.backward()
        counts[what] = {str(op).split(".")[-1]: n for op, n in counter.get_flop_counts()["Global"].items()}
        model.zero_grad(set_to_none=True)

    def conv_flops(c):
        return sum(n for op, n in c.items() if op.startswith("convolution"))

    def product_flops(c):
        return sum(n for op, n in c.items() if op in ("mm", "bmm", "addmm"))

    # Gradients by torch.autograd.grad of a random output gradient: nothing accumulates
    # into .grad and no expanded (stride-0) gradient reaches the kernels.
    x = torch.randn(views, 64, side, side, requires_grad=True)
    kernel = torch.randn(64, 64, 3, 3, requires_grad=True)
    g_conv = torch.randn(views, 64, side, side)

    def conv_step():
        torch.autograd.grad(F.conv2d(x, kernel, padding=1), (x, kernel), g_conv)

    conv_rate = 3 * 2 * views * side * side * 64 * 64 * 9 / best_seconds(conv_step, iters)
    a = torch.randn(points, 256, requires_grad=True)
    b = torch.randn(256, 128, requires_grad=True)
    g_mm = torch.randn(points, 128)

    def mm_step():
        torch.autograd.grad(a @ b, (a, b), g_mm)

    mm_rate = 3 * 2 * points * 256 * 128 / best_seconds(mm_step, iters)
    square = torch.randn(2048, 2048)
    peak_rate = 2 * 2048**3 / best_seconds(lambda: square @ square, iters)
    best_rate = max(conv_rate, mm_rate, peak_rate)

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {views} views of {side}x{side}, "
          f"{points} points at layer 0; best of {iters} runs")
    print(f"convolution 3x3 64->64 at {side}x{side}, forward + backward: {conv_rate / 1e9:.1f} GFLOP/s")
    print(f"matrix product {points}x256 by 256x128, forward + backward: {mm_rate / 1e9:.1f} GFLOP/s")
    print(f"matrix product 2048x2048 by 2048x2048 (the machine's GEMM peak): {peak_rate / 1e9:.1f} GFLOP/s")
    for what, c in counts.items():
        conv, prod = conv_flops(c), product_flops(c)
        estimate = conv / conv_rate + prod / mm_rate
        bound = (conv + prod) / best_rate
        detail = ", ".join(f"{op} {n / 1e9:.1f}" for op, n in sorted(c.items()))
        print(f"{what}: convolutions {conv / 1e9:.1f} + products {prod / 1e9:.1f} GFLOP ({detail}); "
              f"about {estimate:.2f} s at the two shapes' rates, at least {bound:.2f} s at the best rate")


if __name__ == "__main__":
    main()
