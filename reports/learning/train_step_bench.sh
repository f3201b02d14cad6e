#!/usr/bin/env bash
# The registration model on libtorch against the burn model it replaced, and both against
# PyTorch, in one run on one machine (issue 23's must-reach table). Alternates the
# programs for ROUNDS rounds (0: none, only the bound), then prints what the network
# step's products and convolutions cost on this machine at least (roofline.py); prints
# everything to stdout. The bound reads the input that a round's `network` run writes.
#
# The burn side is `cargo bench -p registration --bench train_step` built at 5eb0af9 (the
# last revision with the model on burn), e.g. in a worktree sharing this target folder:
#   git worktree add ../burn-base 5eb0af9
#   (cd ../burn-base && LIBTORCH=$PWD/../main/target/libtorch CARGO_TARGET_DIR=$PWD/../main/target \
#      cargo bench -p registration --bench train_step --no-run)
# and the executable it prints copied to BURN_BIN.
#
#   reports/learning/train_step_bench.sh BURN_BIN [ROUNDS] > reports/learning/train_step_bench_DATE.txt
set -euo pipefail
cd "$(dirname "$0")/../.."
burn="$1"
rounds="${2:-2}"
cargo bench -p registration --bench train_step --no-run 2> target/train_step_build.log
tch=$(grep -o 'target/release/deps/train_step-[0-9a-f]*' target/train_step_build.log | tail -1)
python=target/torch-venv/bin/python
input=target/train_step_paper_input.safetensors
echo "revision: $(git rev-parse HEAD)$(git diff --quiet HEAD -- . ':!reports' || echo ' (dirty)')"
echo "time: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores, $(uname -sr)"
echo "burn binary: $burn (built at 5eb0af9); libtorch binary: $tch"
echo "command: $(printf '%q ' "$0" "$@")"
run() {
  echo
  echo "\$ $*"
  /usr/bin/time -f '[peak RSS %M KB, %e s wall]' "$@" 2>&1 | grep -v -e '^step ' -e 'Warning' -e 'NumPy' -e 'cpu = _conversion'
}
for r in $(seq 1 "$rounds"); do
  echo
  echo "## round $r"
  run "$burn" unet 6
  run "$tch" unet 6
  run "$python" registration/reference/unet_step.py 6
  run "$burn" paper 4 4
  run "$tch" paper 4 4
  run "$tch" network paper 4 4 "$input"
  run "$python" registration/reference/model_step.py "$input" paper 4
done
# What the machine allows at all: the network step's matrix products and convolutions,
# counted in PyTorch, over the rates this machine reaches on them (roofline.py).
run "$python" registration/reference/roofline.py "$input" 5
