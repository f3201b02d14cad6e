"""simgen's path-tracing speed, one build against another, on the same scene and machine.

Whole-process timings on a shared 2-core machine move by 10-20 % from one minute to the
next, more than most single optimisations gain. This script alternates two builds of the
mitsuba_color example process by process (A, B, A, B, ...), each timing the best of two
renders after a warm-up (the fewest the example does), so drift hits both alike; it prints each build's median Msamples/s and the
median B / A ratio of neighbouring runs with its range.

    python3 simgen/reference/ab_speed.py BIN_A BIN_B [--scene diffuse] [--spp 256] [--rounds 8]

BIN_A and BIN_B are two mitsuba_color executables, e.g. a baseline built from a
worktree of the previous commit into its own target directory:

    git worktree add /tmp/base HEAD~1
    (cd /tmp/base && CARGO_TARGET_DIR=$PWD/../base-target cargo build --release -p simgen --example mitsuba_color)
"""
import argparse
import sys
import tempfile

from speed_report import median, simgen


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", help="baseline mitsuba_color executable")
    p.add_argument("b", help="candidate mitsuba_color executable")
    p.add_argument("--scene", default="diffuse",
                   help="diffuse, glossy, textured, sky or simrgbd (default diffuse)")
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--rounds", type=int, default=8, help="A/B pairs (default 8)")
    args = p.parse_args()
    a, b = [], []
    with tempfile.TemporaryDirectory() as out:
        for r in range(args.rounds):
            a.append(simgen(out, args.scene, args.spp, renders=2, binary=args.a)[1])
            b.append(simgen(out, args.scene, args.spp, renders=2, binary=args.b)[1])
            print(f"round {r + 1}: A {a[-1]:.3f}  B {b[-1]:.3f}  Msamples/s", file=sys.stderr)
    ratios = [y / x for x, y in zip(a, b)]
    print(f"{args.scene} {args.spp} spp, {args.rounds} rounds: A {median(a):.3f}, "
          f"B {median(b):.3f} Msamples/s (medians); B / A {median(ratios):.3f} "
          f"({min(ratios):.3f}-{max(ratios):.3f})")


if __name__ == "__main__":
    main()
