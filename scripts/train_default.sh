#!/usr/bin/env bash
# Train the bundled default model and its D = 1 (plain VQ) twin on the BEAT2 clip in
# ../shared/data/beat2, then evaluate both. These are the exact commands the model card quotes.
# Sizes are reduced from the paper's where 54 s of training motion cannot feed them (see
# models/pretrained/default/MODEL_CARD.md). A stage whose checkpoint already reached its epoch count
# is skipped, so the script can be re-run after an interruption (add --resume by hand to continue one).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:-../shared/data/beat2}
RUNS=${RUNS:-runs}
SG=".venv/bin/speech-gestures"
VAE_EPOCHS=307
PRIOR_EPOCHS=200
VAE_SIZES="--set hidden=64,96,128"
PRIOR_SIZES="--set width=192 --set heads=4 --set temporal_layers=4 --set depth_layers=2 --set tcn_blocks=4 --set tcn_channels=128"

done_epochs() { python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('epoch', 0))" "$1" 2>/dev/null || echo 0; }

for D in 4 1; do
  OUT="$RUNS/beat2_d$D"
  if [ "$(done_epochs "$OUT/rqvae.json")" != "$VAE_EPOCHS" ]; then
    /usr/bin/time -f "train-vae D=$D: %e s" $SG train-vae --data "$DATA" --out "$OUT" --epochs $VAE_EPOCHS --seed 0 $VAE_SIZES --set depth=$D --quiet
  fi
  if [ "$(done_epochs "$OUT/prior.json")" != "$PRIOR_EPOCHS" ]; then
    /usr/bin/time -f "train-prior D=$D: %e s" $SG train-prior --data "$DATA" --model "$OUT" --epochs $PRIOR_EPOCHS --seed 0 $PRIOR_SIZES --quiet
  fi
done
[ -f "$RUNS/fgd/fgd.json" ] || /usr/bin/time -f "train-fgd: %e s" $SG train-fgd --data "$DATA" --out "$RUNS/fgd" --seed 0
for D in 4 1; do
  $SG evaluate --model "$RUNS/beat2_d$D" --data "$DATA" --fgd "$RUNS/fgd" --candidates 5 --top-k 10 --seed 0 | tee "$RUNS/beat2_d$D/evaluate.txt"
done
