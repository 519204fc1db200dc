#!/usr/bin/env bash
# Retrain everything the shipped weights and docs/results.md come from, with one command:
#   1. the `default` dataset (gnochi dataset build --preset default),
#   2. the pose prior, the cVAE variants a, b, c, e and CapFix on b (variant d) and on e
#      (variant e) with the `default` training preset (budgets: prior 14 min, each cVAE
#      28 min, each CapFix 14 min),
#   3. `gnochi eval` of all five variants -> docs/results_table.md.
#
#   bash scripts/train_default.sh [DATA_DIR] [WEIGHTS_DIR]      (defaults: data/default runs/default)
#
# Resumable: rerun the same command after an interruption. The dataset build resumes its
# shards; each training stage resumes from its checkpoint, and a stage whose budget is spent
# only re-exports its weights. On two cores, two single-threaded stages run at a time:
#   core 1: prior -> cVAE e -> CapFix e -> cVAE a      core 2: cVAE b -> CapFix -> cVAE c
# (the shipped set, prior + e + CapFix e, after 56 min; b + CapFix (d) after 42 min; a and c
# after 84 and 70 min; then the evaluation). Set GNOCHI_SKIP_BUILD=1 to train on a
# dataset that is already built, GNOCHI_SKIP_EVAL=1 to stop after training, and
# GNOCHI_PRESET=tiny (+ GNOCHI_EVAL_ARGS, e.g. "--id-poses 5 --ood-poses 5") for a smoke run.
# GNOCHI_MINUTES_PRIOR / _CVAE / _CAPFIX give a stage a smaller budget than the preset's (a
# resumed stage may later be given a larger one).
# To ship the result: cp WEIGHTS_DIR/{prior,cvae,capfix,cvae_e,capfix_e}.npz gnochi_core/assets/weights/
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data/default}
W=${2:-runs/default}
PRESET=${GNOCHI_PRESET:-default}
mkdir -p "$W"
if [ -x .venv/bin/gnochi ]; then GNOCHI=.venv/bin/gnochi; else GNOCHI=gnochi; fi
"$GNOCHI" --help >/dev/null 2>&1 || { echo "gnochi is not installed: run 'bash scripts/test.sh' once (it sets up .venv with the [dev] extra)" >&2; exit 2; }

if [ "${GNOCHI_SKIP_BUILD:-0}" != "1" ]; then
    "$GNOCHI" dataset build --preset "$PRESET" --out "$DATA" --workers 2 --quiet
fi

# train STAGE NAME [ARGS...]: one single-threaded stage, resumed when its checkpoint exists
train() {
    local stage=$1 name=$2
    shift 2
    local resume=() budget=()
    [ -f "$W/$name.ckpt.pt" ] && resume=(--resume)
    local var="GNOCHI_MINUTES_${stage^^}"
    [ -n "${!var:-}" ] && budget=(--max-minutes "${!var}")
    "$GNOCHI" train "$stage" --data "$DATA" --out "$W" --preset "$PRESET" --threads 1 \
        "${resume[@]}" "${budget[@]}" "$@" > "$W/$name.log" 2>&1
    echo "trained $name: $(tail -n 1 "$W/$name.log")"
}

# CapFix samples its conditioning poses from the prior: core 2 waits for core 1's prior
marker="$W/.prior_ready"
rm -f "$marker"
wait_prior() {
    while [ ! -f "$marker" ]; do
        kill -0 "$core1" 2>/dev/null || { echo "the prior failed: see $W/prior.log" >&2; return 1; }
        sleep 5
    done
}

(train prior prior && touch "$marker" && train cvae cvae_e --variant e &&
    train capfix capfix_e --variant e && train cvae cvae_a --variant a) &
core1=$!
(train cvae cvae --variant b && wait_prior && train capfix capfix && train cvae cvae_c --variant c) &
core2=$!
status=0
wait "$core1" || status=1
wait "$core2" || status=1
[ "$status" = 0 ] || { echo "a training stage failed: see the logs in $W" >&2; exit 1; }

if [ "${GNOCHI_SKIP_EVAL:-0}" != "1" ]; then
    table=${GNOCHI_TABLE:-docs/results_table.md}
    # shellcheck disable=SC2086
    "$GNOCHI" eval --weights "$W" --data "$DATA" --workers 2 --markdown "$table" --overwrite \
        ${GNOCHI_EVAL_ARGS:-} --json > "$W/eval.json"
    echo "wrote $table and $W/eval.json"
fi
