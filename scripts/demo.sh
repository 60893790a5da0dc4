#!/usr/bin/env bash
# The end-to-end demo (`make run`, `make run-quick`, `make reproduce`):
# synthesize egocentric human videos, extract affordance labels, train the
# tiny network, quantize it to int8, then measure its contacts against the
# handles' true regions in the MuJoCo kitchen's rig images, beside the
# committed model's, and end with the committed model's single-shot table
# against random contacts on the robot (held-out scene, N = 100).
#
#   scripts/demo.sh            # the default small data (see README for times)
#   scripts/demo.sh --quick    # the committed trained model only
#   scripts/demo.sh --reproduce  # every paradigm at the paper's counts (hours)
#
# Every step resumes: videos, labels and the quantized model are kept when
# present, training resumes from its checkpoint, collections from their
# last complete episode. OUT (default out/demo) holds everything.
set -euo pipefail
mode=${1:-full}
BIN=${BIN:-./target/release/vrb-host}
OUT=${OUT:-out/demo}
TASKS=light,microwave,kettle
mkdir -p "$OUT"
step() { printf '\n== %s\n' "$*" >&2; }

if [ "$mode" = --quick ]; then
    MODEL=fixtures/models/tiny/model.vrbq
    step "quick: the committed tiny model (fixtures/models/tiny/README.md says how it was trained)"
else
    CLIPS=${CLIPS:-30}
    EPOCHS=${EPOCHS:-40}
    if [ ! -f "$OUT/human-videos/ground_truth.jsonl" ]; then
        step "synthesize $CLIPS egocentric human videos in the other world (no kitchen object; EPIC-KITCHENS layout, 25 fps)"
        rm -rf "$OUT/human-videos.partial"
        "$BIN" fixtures human-videos --out "$OUT/human-videos.partial" --clips "$CLIPS" --seed 7 --fps 25
        mv "$OUT/human-videos.partial" "$OUT/human-videos"
    fi
    if [ ! -d "$OUT/labels" ]; then
        step "extract contact points and trajectories from the videos"
        "$BIN" extract --frames "$OUT/human-videos/EPIC-KITCHENS" --detections "$OUT/human-videos/hand-objects" \
            --annotations "$OUT/human-videos/annotations/EPIC_100_train.csv" --out "$OUT/labels.partial"
        rm -rf "$OUT/labels"
        mv "$OUT/labels.partial" "$OUT/labels"
    fi
    "$BIN" extract score --labels "$OUT/labels" --truth "$OUT/human-videos/ground_truth.jsonl"
    step "the videos share no asset file or task-object body with the evaluation kitchen"
    "$BIN" fixtures check-disjoint --run "$OUT/human-videos"
    step "train the tiny network ($EPOCHS epochs; resumes)"
    "$BIN" train --data "$OUT/labels" --config tiny --out "$OUT/train" --epochs "$EPOCHS" --batch 16 --lr 1e-3 --resume
    step "quantize to int8"
    "$BIN" quantize --run "$OUT/train" --calib "$OUT/labels" --out "$OUT/model.vrbq"
    MODEL=$OUT/model.vrbq
fi

COMMITTED=fixtures/models/tiny/model.vrbq
TRAVEL=fixtures/models/tiny
if [ "$mode" != --reproduce ]; then
    # A table of a few episodes per cell is decided by noise (the priors'
    # intervals overlap far below N = 100): what separates the priors in
    # minutes is the contacts against the handles' true regions in the
    # kitchen's rig images, for the model made here and the committed one.
    if [ "$MODEL" != "$COMMITTED" ]; then
        step "this run's model in the kitchen, no robot: contacts on the handles (30 fresh trials per task)"
        "$BIN" bench affordance --model "$MODEL" --trials 30 --seed 1 --tasks "$TASKS"
    fi
    step "the committed model (trained on 2,000 videos of the other world) in the kitchen, no robot: contacts on the handles"
    "$BIN" bench affordance --model "$COMMITTED" --trials 30 --seed 1 --tasks "$TASKS"
    [ "$mode" = --quick ] && exit 0
    # The committed model's single-shot table where N = 100 separates the
    # priors' intervals (the kettle: README's table, 387 s on the 2-core VM);
    # TABLE_TASKS=light,microwave,kettle gives the README's whole row (about
    # 30 min on one core: its shards took 1,773 core-seconds).
    TABLE_TASKS=${TABLE_TASKS:-kettle}
    step "the committed model on the robot, held-out scene: 100 single shots per task and prior, VRB against random ($TABLE_TASKS)"
    "$BIN" bench sim --paradigm knn --tasks "$TABLE_TASKS" --priors vrb,random --episodes 100 --k 10 \
        --model "$COMMITTED" --travel-from "$TRAVEL" --out "$OUT/bench-committed"
    exit 0
fi
EPISODES=100; K=10; PRIORS=vrb,random,contact-only,trajectory-only
step "paradigm A in the kitchen: $EPISODES episodes per task and prior, k-NN top $K (held-out scene)"
"$BIN" bench sim --paradigm knn --tasks "$TASKS" --priors "$PRIORS" --episodes "$EPISODES" --k "$K" \
    --model "$MODEL" --out "$OUT/bench-sim"

step "paradigm A, behaviour cloning (CVAE on the top 20, 10 samples)"
"$BIN" bench sim --paradigm bc --tasks "$TASKS" --priors "$PRIORS" --episodes "$EPISODES" \
    --model "$MODEL" --out "$OUT/bench-sim"
for p in explore goal; do
    step "paradigm $p: N0 = 50, Ns = 25, J = 2, K = 10, p = 0.35"
    "$BIN" bench sim --paradigm "$p" --tasks "$TASKS" --priors "$PRIORS" --episodes 50 --k 10 \
        --model "$MODEL" --out "$OUT/bench-sim"
done
step "paradigm D: q = 2000 queries, 16 actions, DQN over 100 episodes"
"$BIN" bench sim --paradigm dqn --tasks "$TASKS" --priors "$PRIORS" --episodes 100 --queries 2000 \
    --model "$MODEL" --out "$OUT/bench-sim"
