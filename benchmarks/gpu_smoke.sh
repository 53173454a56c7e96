#!/usr/bin/env bash
# Every stage at a small scale on CUDA, with its rate and the same stage's rate on the CPU beside it:
# collect (CPU only: PyBullet), pretrain (Lightning on gpu), finetune in online-crl and slow modes (--device cuda),
# evaluate the trained policies. Prints the rates (pretrain steps/s, SAC updates/s) on CPU and GPU side by side.
#
#   bash benchmarks/gpu_smoke.sh [OUT]         (OUT defaults to a fresh temporary folder)
#
# Exits 1 with one line when there is no CUDA device. Takes a few minutes on one GPU.
set -euo pipefail
OUT="${1:-$(mktemp -d /tmp/crl-gpu-smoke.XXXXXX)}"
mkdir -p "$OUT"
PY="${PYTHON:-python}"

"$PY" - <<'EOF' || { echo "gpu_smoke: no CUDA device here (torch.cuda.is_available() is False)"; exit 1; }
import sys, torch
sys.exit(0 if torch.cuda.is_available() else 1)
EOF
"$PY" -c "import torch; print('device:', torch.cuda.get_device_name(0), '| torch', torch.__version__)"

seconds() { local start=$SECONDS; "$@" > "$OUT/last.log" 2>&1 || { tail -20 "$OUT/last.log" >&2; exit 1; }; echo $((SECONDS - start)); }
mean_column() {  # mean of a column of a finetune metrics.csv over the rows where it is > 0
  "$PY" - "$1" "$2" <<'EOF'
import csv, sys
values = [float(r[sys.argv[2]]) for r in csv.DictReader(open(sys.argv[1])) if r[sys.argv[2]] and float(r[sys.argv[2]]) > 0]
print(f"{sum(values) / len(values):.1f}" if values else "nan")
EOF
}

SCALE=(--preset cpu)
echo "== collect (CPU; PyBullet renders on the CPU)"
t=$(seconds crl collect "${SCALE[@]}" --episodes 16 --set episodes_per_shard=4 --workers 2 --out "$OUT/data")
echo "collect: 16 episodes in ${t} s"

STEPS=60
for accelerator in cpu gpu; do
  t=$(seconds crl pretrain "$OUT/data" "${SCALE[@]}" --objective crl --max-steps $STEPS --max-epochs 50 --batch-size 128 \
      --set accelerator=$accelerator --out "$OUT/pretrain-$accelerator")
  echo "pretrain crl on $accelerator: $STEPS steps of batch 128 in ${t} s ($("$PY" -c "print(f'{$STEPS / max($t, 1):.2f}')") steps/s incl. start-up)"
done

for mode in online-crl slow; do
  for device in cpu cuda; do
    crl finetune "${SCALE[@]}" --encoder "$OUT/pretrain-gpu/encoder.pt" --encoder-mode $mode --episodes 3 \
      --set warmup_episodes=1 --set updates_per_episode=20 --set batch_size=128 --set eval_episodes=1 --device $device \
      --set torch_threads=0 --no-progress --out "$OUT/finetune-$mode-$device" > "$OUT/last.log" 2>&1 || { tail -20 "$OUT/last.log"; exit 1; }
    echo "finetune $mode on $device: $(mean_column "$OUT/finetune-$mode-$device/metrics.csv" updates_per_s) SAC updates/s (batch 128)"
  done
done

t=$(seconds crl evaluate "${SCALE[@]}" --suite generalisation --episodes 2 --seeds 1 --set plots=false \
    --policy "online=$OUT/finetune-online-crl-cuda:best" --policy "slow=$OUT/finetune-slow-cuda:last" --out "$OUT/eval")
echo "evaluate: 2 policies x 3 scenes x 2 episodes in ${t} s (policies act on the CPU)"
echo "gpu_smoke: all stages ran; outputs in $OUT"
