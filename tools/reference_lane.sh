#!/usr/bin/env bash
# One lane of the reference board's runs: each "METHOD[:TWIN,TWIN]@SEED" in turn, at one frozen
# revision checked out in WORKTREE, one torch thread, the datasets of the sequence's manifest; each
# finished run's result.json and figures are copied into this checkout's leaderboards/results/ (the
# cw10 lite board's; any other sequence and protocol into leaderboards/results/<sequence>-<protocol>/,
# the cross-domain draws' mixed-8-s0-lite-xd/) and committed at once (a machine can be replaced
# between sessions: nothing that matters stays only on disk). A run cut off resumes from its
# checkpoint when the lane is started again with the same OUT on the same machine. A failed run is
# reported and the lane goes on with the next cell.
#
#   tools/reference_lane.sh WORKTREE OUT "llit:llit-descriptor,llit-descriptor-own@0" "l2m-infer:l2m@1" ...
#
# Environment: LLIT_BENCH_NUMERICS (portable for the board, see BENCHMARKS.md), PROTOCOL (lite),
# SEQUENCE (cw10), ROOT (Minari root; default ~/.minari/datasets); SET, one `--set KEY=VALUE` for
# every cell (init=scratch for the board's scratch rows), with TAG, the suffix its committed files
# get (-scratch: results/finetune-scratch-seed0.json), and an OUT of its own (a run's folder is
# named by method and seed only).
# Edit it by writing a new file and renaming it over this one: bash reads a running lane's script as it goes.
set -euo pipefail
worktree=$(realpath "$1"); out=$(realpath -m "$2"); shift 2
repo=$(cd "$(dirname "$0")/.." && pwd)
protocol=${PROTOCOL:-lite}; sequence=${SEQUENCE:-cw10}; root=${ROOT:-$HOME/.minari/datasets}
set_args=(); [[ -n ${SET:-} ]] && set_args=(--set "$SET")
tag=${TAG:-}
results=leaderboards/results; [[ $sequence == cw10 && $protocol == lite ]] || results+="/$sequence-$protocol"
[[ -n ${SET:-} && -z $tag ]] && { echo "lane: SET needs a TAG for its files (e.g. TAG=-scratch)"; exit 2; }
revision=$(git -C "$worktree" rev-parse HEAD)
for cell in "$@"; do
  spec=${cell%@*}; seed=${cell##*@}; method=${spec%%:*}; twins=""
  [[ $spec == *:* ]] && twins=${spec#*:}
  echo "$(date -u +%FT%TZ) lane: $method${twins:+ (twins $twins)}${SET:+ --set $SET} seed $seed at ${revision:0:7}"
  if ! (cd "$worktree" && PYTHONPATH="$worktree" OMP_NUM_THREADS=1 python -m llit_bench.cli run --method "$method" \
     ${twins:+--twins "$twins"} --seed "$seed" --sequence "$sequence" --protocol "$protocol" --out "$out" \
     --root "$root" --no-progress "${set_args[@]}"); then
    echo "$(date -u +%FT%TZ) lane: $method seed $seed FAILED; going on with the next cell"
    continue
  fi
  files=()
  for name in $method ${twins//,/ }; do
    dir="$out/$sequence/$protocol/$name/seed$seed"
    dest="$repo/$results"
    mkdir -p "$dest"
    cp "$dir/result.json" "$dest/$name$tag-seed$seed.json"; files+=("$results/$name$tag-seed$seed.json")
    for png in "$dir"/*.png; do
      [[ -e $png ]] || continue
      base=$(basename "$png" .png); suffix=${base#success}; suffix=${suffix#_}
      target="$name$tag-seed$seed${suffix:+-$suffix}.png"
      cp "$png" "$dest/$target"; files+=("$results/$target")
    done
  done
  for attempt in 1 2 3 4 5; do  # the index may be locked by a commit made by hand meanwhile
    if (cd "$repo" && git add -- "${files[@]}" && git commit -q -m "reference board: $method$tag${twins:+ (+ $twins)} seed $seed, $sequence $protocol, at ${revision:0:7}" -- "${files[@]}"); then break; fi
    sleep 20
  done
  echo "$(date -u +%FT%TZ) lane: committed ${files[*]}"
done
