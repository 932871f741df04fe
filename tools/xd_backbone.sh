#!/usr/bin/env bash
# Build one cross-domain draw's backbone (issue 42) in portable numerics, so any x86 machine can
# rebuild it bit for bit. Each draw has its own pre-training set, mt40 and the classic control and
# MuJoCo tasks the draw does not hold (`tasks.PRETRAINING_SETS`: mixed-8-s0 → mt40-xd-s0,
# mixed-8-s2 → mt40-xd-s2). Collect its 43 expert datasets natively (they must reproduce the
# reference hashes of its manifest) and portably (their Haswell-kernel bytes recorded as variants,
# in mt40.json too, whose entries the set's manifest copies), then pre-train STEPS steps under the
# draw's lite-xd run context (mt40's length, docs/llit.md "Backbone").
# Not yet run end to end (written 2026-12-25 while the reference lanes held the CPU).
# Afterwards, to ship it: add the set to SHIPPED and its sha256 to PINNED_SHA256 in
# llit_bench/methods/backbones.py, in the same commit as llit_bench/backbones/<set>.{pt,json}.
#
#   tools/xd_backbone.sh DRAW [STEPS]   # about 10 min of collection (mt40 once), then pre-training on one torch thread
# (one thread: beside a reference lane, two threads would spin-wait against it and run 4x slower)
set -euo pipefail
draw=${1:?give the draw, mixed-8-s0 or mixed-8-s2}; steps=${2:-15000}
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
portable=${PORTABLE_ROOT:-$HOME/.minari/portable}
pre=$(python -c "import sys; from llit_bench.tasks import PRETRAINING_SETS as P; print(P.get(sys.argv[1], ''))" "$draw")
[[ -n $pre ]] || { echo "xd_backbone: $draw has no declared pre-training set (tasks.PRETRAINING_SETS)"; exit 2; }
for seq in "$pre" "$draw"; do  # the backbone is built under the draw's run context, which loads its datasets
  llit-bench collect --sequence "$seq" --workers 2 --no-progress
  llit-bench datasets verify "datasets/$seq.json" --strict
  LLIT_BENCH_NUMERICS=portable llit-bench collect --sequence "$seq" --workers 2 --root "$portable" --no-progress
done
llit-bench datasets add-variant "datasets/$pre.json" --root "$portable"
llit-bench datasets add-variant datasets/mt40.json --root "$portable"
LLIT_BENCH_NUMERICS=portable llit-bench datasets verify "datasets/$pre.json" --root "$portable" --strict
LLIT_BENCH_NUMERICS=portable OMP_NUM_THREADS=1 llit-bench backbone build "$pre" --steps "$steps" --root "$portable" --out llit_bench/backbones
