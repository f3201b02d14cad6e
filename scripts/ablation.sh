#!/usr/bin/env bash
# The paper's ablation from a fresh clone, one stage after another (issue 22):
#
#   1. simgen: a Sim-RGBD pairs set (warm-up) and a sequence set (train / val sequences);
#   2. f2m train --stage warmup on the pairs;
#   3. f2m train --stage f2f and --stage f2m on the training sequences, each from the
#      warm-up checkpoint and from the seeded model (no warm-up); their ground truth is
#      never read by training;
#   4. bench: every checkpoint next to ICP and FPFH on the held-out (val) sequences at
#      two frame spacings, and on any --extra-bench datasets;
#   5. ablation.md / .csv / .tex (warm-up only, frame-to-frame, frame-to-model, with and
#      without warm-up) and SETUP.md, plus the pose quality of every trained checkpoint.
#
# Resumable stage by stage: a finished stage leaves OUT/stages/NAME.done and is not
# redone; an unfinished one is rerun, and every tool under it resumes its own work.
set -euo pipefail

usage() {
  cat <<'EOF'
Usage: scripts/ablation.sh --preset tiny|cpu|paper --out DIR [options]

Presets:
  tiny   CI-sized (minutes on 2 cores): 2 tiny scenes of each kind, 12-frame sequences,
         a few field and model iterations, frame spacings 2 and 4.
  cpu    About two hours on 2 cores (--dry-run prints the estimate): the README's
         warm-up set (16 scenes, 192x144), 6 sequences of 200 frames (3 train, 3 val),
         the compact model, the paper's field settings, fine-tuning on the three
         training subsequences with 4 Adam steps of F per batch, frame spacings 20 and
         50 with every 10th start frame (the strided protocol gives only 3 pairs a
         sequence at 50).
  paper  The paper's sizes (90 scenes, 640x480, 16 spp, the paper model, 20 warm-up
         epochs); use --dry-run for its cost on this machine.

Options:
  --out DIR            Output folder (created; rerun the same command to resume).
  --bin DIR            Folder of the simgen, f2m and bench binaries
                       (default: target/release, built with cargo build --release).
  --sequences NAME     Fine-tune on this registry dataset's sequences instead of
                       generating them (e.g. ScanNet); --datasets names the registry.
  --train-split NAME   Its training split (default: train); --val-split (default: val).
  --val-split NAME
  --datasets FILE      Registry for --sequences and --extra-bench (default: the
                       checkout's datasets.toml).
  --extra-bench NAME   Also bench every checkpoint on this registry dataset (repeatable),
                       e.g. iclnuim_livingroom1_clean_211.
  --device DEVICE      Where f2m train and bench run the model and the field: auto
                       (the default: CUDA when libtorch finds a GPU), cpu, cuda, cuda:N.
  --dry-run            Print the stages, their commands and the estimated time.
  -h, --help           This text.
EOF
}

argv=("$0" "$@")
preset="" out="" bin="target/release" sequences="" train_split="train" val_split="val"
registry="$(cd "$(dirname "$0")/.." && pwd)/datasets.toml" dry_run=0
extra=() device=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --preset) preset="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --bin) bin="$2"; shift 2 ;;
    --sequences) sequences="$2"; shift 2 ;;
    --train-split) train_split="$2"; shift 2 ;;
    --val-split) val_split="$2"; shift 2 ;;
    --datasets) registry="$2"; shift 2 ;;
    --extra-bench) extra+=("$2"); shift 2 ;;
    --device) device=(--device "$2"); shift 2 ;;
    --dry-run) dry_run=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "error: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done
[[ -n "$preset" && -n "$out" ]] || { usage >&2; exit 2; }

bench_pairs=()  # the bench's own default: UR&R's strided protocol
case "$preset" in
  tiny)
    sim_pairs=(--scenes 2 --pairs-per-scene 4 --split 1,1 --objects 40 --width 96 --height 72
               --spp 1 --max-depth 2 --seed 1)
    sim_seqs=(--mode sequence --scenes 2 --split 1,1 --objects 40 --sequence-frames 12
              --width 128 --height 96 --spp 1 --max-depth 2 --seed 2)
    model=compact
    warmup=(--epochs 1 --lr 1e-3 --val-pairs 2)
    unsup=(--subsequence-frames 8 --keyframe-every 2 --batch-keyframes 3 --rays 128
           --tracking-iters 3 --mapping-iters 4 --first-mapping-iters 30 --log2-table 12
           --lr 1e-3)
    spacings=(2 4) ;;
  cpu)
    sim_pairs=(--scenes 16 --pairs-per-scene 24 --split 12,4 --width 192 --height 144
               --spp 4 --max-depth 4 --seed 1)
    sim_seqs=(--mode sequence --scenes 6 --split 3,3 --sequence-frames 200 --width 192
              --height 144 --spp 4 --max-depth 4 --seed 2)
    model=compact
    warmup=(--epochs 4 --lr 1e-3 --lr-decay 0.5)
    # The field costs about a minute per keyframe here, so the stages fine-tune on three
    # subsequences (one per training sequence, 10 keyframes and three batches each), with
    # four Adam steps on each batch (the paper: one, over thousands of subsequences).
    unsup=(--lr 1e-4 --steps-per-batch 4 --subsequences 3)
    bench_pairs=(--protocol all --every 10)
    spacings=(20 50) ;;
  paper)
    sim_pairs=(--scenes 90 --seed 1)
    sim_seqs=(--mode sequence --scenes 90 --seed 2)
    model=paper
    warmup=(--epochs 20)
    unsup=()
    spacings=(20 50) ;;
  *) echo "error: --preset must be tiny, cpu or paper, not '$preset'" >&2; exit 2 ;;
esac

simgen="$bin/simgen" f2m="$bin/f2m" bench="$bin/bench"
reg="$out/datasets.toml"
if [[ -z "$sequences" ]]; then
  seq_reg="$reg" seq_name=simseq
else
  seq_reg="$registry" seq_name="$sequences"
fi
ckpt="$out/checkpoints"
# Checkpoint folder -> (stage, init) ; bench names them f2m-<folder>.
runs=(frame-to-frame frame-to-model frame-to-frame-no-warmup frame-to-model-no-warmup)

# Words quoted for a POSIX shell, so that they paste back: safe words bare, others in
# single quotes (as rgbd::provenance::shell_words does).
quote() {
  local a q="'\\''" words=()
  for a in "$@"; do
    if [[ "$a" =~ ^[A-Za-z0-9_./=:,+@%-]+$ ]]; then words+=("$a"); else words+=("'${a//\'/$q}'"); fi
  done
  echo "${words[*]}"
}

# stage NAME CMD...: runs CMD unless NAME is done, logging to OUT/logs/NAME.log.
stage() {
  local name="$1"; shift
  if [[ $dry_run -eq 1 ]]; then echo "  [$name] $(quote "$@")"; return; fi
  if [[ -f "$out/stages/$name.done" ]]; then echo "== $name: done before"; return; fi
  echo "== $name ($(date -u +%H:%M:%S) UTC): $(quote "$@")"
  local t0=$SECONDS timer=() rc=0
  # Peak resident memory (KiB) of the stage, where GNU time is installed.
  if [[ -x /usr/bin/time ]]; then timer=(/usr/bin/time -o "$out/stages/$name.rss_kib" -f '%M'); fi
  ${timer[@]+"${timer[@]}"} "$@" 2>&1 | tee "$out/logs/$name.log" || rc=${PIPESTATUS[0]}
  if [[ $rc -ne 0 ]]; then echo "error: stage $name failed (exit $rc); see $out/logs/$name.log" >&2; exit "$rc"; fi
  echo "$(quote "$@")" > "$out/stages/$name.cmd"
  printf '%s\t%d\n' "$name" "$((SECONDS - t0))" >> "$out/stages/wall_s.tsv"
  touch "$out/stages/$name.done"
}

if [[ $dry_run -eq 1 ]]; then
  echo "scripts/ablation.sh --preset $preset: stages and commands"
else
  for b in "$simgen" "$f2m" "$bench"; do
    [[ -x "$b" ]] || { echo "error: $b not found; build with: cargo build --release -p simgen -p registration -p bench (or pass --bin)" >&2; exit 2; }
  done
  mkdir -p "$out/stages" "$out/logs" "$ckpt"
fi

stage simgen-pairs "$simgen" "${sim_pairs[@]}" --out "$out/simtrain" --register --datasets "$reg" --name simtrain
if [[ -z "$sequences" ]]; then
  stage simgen-sequences "$simgen" "${sim_seqs[@]}" --out "$out/simseq" --register --datasets "$reg" --name simseq
fi
stage warmup "$f2m" --datasets "$reg" train --stage warmup --dataset simtrain --model "$model" \
  "${warmup[@]}" ${device[@]+"${device[@]}"} --out "$ckpt/warmup-only"
for run in "${runs[@]}"; do
  case "$run" in frame-to-frame*) s=f2f ;; *) s=f2m ;; esac
  init=(--init-checkpoint "$ckpt/warmup-only")
  [[ "$run" == *no-warmup ]] && init=(--model "$model")
  stage "$run" "$f2m" --datasets "$seq_reg" train --stage "$s" --dataset "$seq_name" \
    --split "$train_split" "${init[@]}" ${unsup[@]+"${unsup[@]}"} ${device[@]+"${device[@]}"} \
    --out "$ckpt/$run"
done
methods="icp,fpfh,f2m:$ckpt/warmup-only"
for run in "${runs[@]}"; do methods+=",f2m:$ckpt/$run"; done
for s in "${spacings[@]}"; do
  stage "bench-$seq_name-$s" "$bench" --datasets "$seq_reg" --dataset "$seq_name" \
    --dataset-split "$val_split" --setting "$s" ${bench_pairs[@]+"${bench_pairs[@]}"} \
    --methods "$methods" ${device[@]+"${device[@]}"} --out "$out/bench/$seq_name-$s"
  for e in ${extra[@]+"${extra[@]}"}; do
    stage "bench-$e-$s" "$bench" --datasets "$registry" --dataset "$e" --setting "$s" \
      ${bench_pairs[@]+"${bench_pairs[@]}"} --methods "$methods" ${device[@]+"${device[@]}"} \
      --out "$out/bench/$e-$s"
  done
done

if [[ $dry_run -eq 1 ]]; then
  echo
  echo "Estimated time on this machine (simgen's own estimate; training from the per-unit"
  echo "times measured on a 2-core AMD EPYC, scaled by this machine's core count):"
  "$simgen" "${sim_pairs[@]}" --out "$out/simtrain" --dry-run 2>&1 | grep -i "estimat" | sed 's/^/  simgen pairs: /' || true
  if [[ -z "$sequences" ]]; then
    "$simgen" "${sim_seqs[@]}" --out "$out/simseq" --dry-run 2>&1 | grep -i "estimat" | sed 's/^/  simgen sequences: /' || true
  fi
  cores=$(nproc)
  awk -v c="$cores" -v p="$preset" 'BEGIN {
    # Per preset: warm-up steps, training subsequences, keyframes per subsequence, Adam
    # steps per batch (about three batches a subsequence), seconds per warm-up step, per
    # keyframe of the field, per F inference, and bench pairs.
    if (p == "tiny")  { steps = 1;      subs = 1;  kf = 4;  k = 1; step = 5;    field = 6;  inf = 1;   pairs = 20 }
    if (p == "cpu")   { steps = 288;    subs = 3;  kf = 10; k = 4; step = 2.7;  field = 63; inf = 0.5; pairs = 140 }
    if (p == "paper") { steps = 120000; subs = 60; kf = 10; k = 1; step = 9;    field = 63; inf = 1.3; pairs = 6000 }
    s = 2 / c
    warm = steps * step * s
    f2m = subs * kf * (field + inf) * s + subs * 3 * k * step * s
    f2f = subs * kf * inf * s + subs * 3 * k * step * s
    bench = pairs * 6 * inf * s
    printf "  warm-up: %d steps x %.1f s = %.1f h\n", steps, step * s, warm / 3600
    printf "  frame-to-model, twice (with and without warm-up): %d subsequences x %d keyframes, %.1f h each\n", subs, kf, f2m / 3600
    printf "  frame-to-frame, twice: %.1f h each\n", f2f / 3600
    printf "  bench (about %d pair x method runs of the learned models): %.1f h\n", pairs * 6, bench / 3600
    printf "  training and bench in all: %.1f h\n", (warm + 2 * f2m + 2 * f2f + bench) / 3600
  }'
  echo "  (per-unit times, the model on libtorch: warm-up step 2.7 s compact (288 steps in 783 s,"
  echo "   reports/warmup-simtrain-libtorch) / 9 s paper model at batch 4 (reports/learning);"
  echo "   F inference 0.5 s compact (train_step compact 3 3) / 1.3 s paper (reports/learning);"
  echo "   field 63 s per keyframe at the paper's sizes, measured on burn (reports/pose-refinement;"
  echo "   libtorch's iterations take 0.81-0.90x of burn's there).)"
  exit 0
fi

python3 "$(dirname "$0")/ablation_table.py" --out "$out" --spacings "${spacings[@]}" \
  --datasets "$seq_name" ${extra[@]+"${extra[@]}"} --preset "$preset" \
  --command "$(quote "${argv[@]}")"
python3 "$(dirname "$0")/paired_table.py" "$out"
echo "== wrote $out/ablation.md, $out/ablation.csv, $out/ablation.tex, $out/pose_quality.md, $out/paired.md and $out/SETUP.md"
