#!/usr/bin/env bash
# Train the bundled default model and its D = 1 (plain VQ) twin on the BEAT2 clip 2_scott_0_1_1
# (DATA: a folder holding its .npz, .wav and .TextGrid), then evaluate both. These are the exact
# commands the model card quotes.
# Sizes are reduced from the paper's where 54 s of training motion cannot feed them (see
# models/pretrained/default/MODEL_CARD.md). A stage whose checkpoint already reached its epoch count
# is skipped, so the script can be re-run after an interruption (add --resume by hand to continue one).
# Epoch counts: the RQ-VAE ran 307 epochs (a 500-epoch run stopped for time; with no learning-rate
# schedule, the weights at epoch 307 are those of a 307-epoch run). The prior stops at epoch 57 (for
# the earlier, larger prior, epoch 57 gave lower validation FGD and more diverse takes than epochs 33,
# 82 and 200; see the model card). The prior's training seed is 5: of the recipe's seeds 0, 2, 4 and 5 it
# listened best on held-out speech and passed a confirmation on real speech no choice had seen (model card).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${DATA:?set DATA to a folder holding the BEAT2 take 2_scott_0_1_1 (.npz, .wav, .TextGrid)}
RUNS=${RUNS:-runs}
SG=".venv/bin/speech-gestures"
# One thread: the bundled weights were trained so, and a thread count changes the float sums.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
VAE_EPOCHS=307
PRIOR_EPOCHS=57
VAE_SIZES="--set hidden=64,96,128"
# A small, strongly regularised prior (issue 18): one minute cannot feed a larger one without it
# remembering the clip, and only this size learns to follow the speech by itself (model card).
PRIOR_SIZES="--set width=96 --set heads=4 --set temporal_layers=2 --set depth_layers=1 --set tcn_blocks=2 --set tcn_channels=64 --set dropout=0.3"
# Listening: prosody tracks beside the waveform encoder, condition dropout for guidance (issue 6);
# tempo augmentation, words hidden as <unk>, the energy objective against a 5-slot loudness, and the
# mismatch objective (motion likelier under its own speech than another window's) (issue 18).
PRIOR_LISTENING="--set prosody=rms,onset --set cond_dropout=0.1 --set tempo_augment=1.25 --set word_dropout=0.5 --set energy_coupling=2.0 --set energy_smoothing=5 --set mismatch_weight=1.0 --set mismatch_margin=0.3 --set heard_level_db=-17"
PRIOR_SEED=5

done_epochs() { python3 -c "import json,sys; print(json.load(open(sys.argv[1])).get('epoch', 0))" "$1" 2>/dev/null || echo 0; }

for D in 4 1; do
  OUT="$RUNS/beat2_d$D"
  if [ "$(done_epochs "$OUT/rqvae.json")" != "$VAE_EPOCHS" ]; then
    /usr/bin/time -f "train-vae D=$D: %e s" $SG train-vae --data "$DATA" --out "$OUT" --epochs $VAE_EPOCHS --seed 0 $VAE_SIZES --set depth=$D --quiet
  fi
  if [ "$(done_epochs "$OUT/prior.json")" != "$PRIOR_EPOCHS" ]; then
    /usr/bin/time -f "train-prior D=$D: %e s" $SG train-prior --data "$DATA" --model "$OUT" --epochs $PRIOR_EPOCHS --seed $PRIOR_SEED $PRIOR_SIZES $PRIOR_LISTENING --quiet
  fi
done
# The finger model (core/generation/finger_model.py) on the clip's finger mocap.
$SG train-hands --model "$RUNS/beat2_d4" --motion "$DATA/2_scott_0_1_1.npz"
[ -f "$RUNS/fgd/fgd.json" ] || /usr/bin/time -f "train-fgd: %e s" $SG train-fgd --data "$DATA" --out "$RUNS/fgd" --seed 0
for D in 4 1; do
  $SG evaluate --model "$RUNS/beat2_d$D" --data "$DATA" --fgd "$RUNS/fgd" --candidates 5 --top-k 10 --seed 0 | tee "$RUNS/beat2_d$D/evaluate.txt"
done
