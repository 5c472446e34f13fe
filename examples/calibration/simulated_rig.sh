#!/usr/bin/env bash
# The six-sensor rig end to end: simulate a board session, detect the board in every sensor,
# solve with every method, score against the simulator's truth, check the result on the images.
# Run from the repository root:  examples/calibration/simulated_rig.sh [LOCATIONS] [SEED]
set -euo pipefail
N=${1:-30}
SEED=${2:-0}
FR=.venv/bin/fusion-replay
OUT=out/calib_sim
mkdir -p "$OUT"
$FR simulate rig --locations "$N" --seed "$SEED" --overwrite --out "$OUT/rig.mcap"
$FR calibrate detect "$OUT/rig.mcap" --config examples/calibration/rig.toml \
    --out "$OUT/detections.parquet" --rrd "$OUT/detections.rrd"
# pse-known: the detectors' accuracy after averaging a still period (see docs/calibration.md)
KNOWN="--sigma lidar1=0.002 --sigma depth1=0.002"
for c in camera1 camera2 camera3 camera4; do KNOWN="$KNOWN --sigma $c=0.05"; done
for m in mcpe fcpe pse-known pse; do
  extra=""; [ "$m" = pse-known ] && extra=$KNOWN
  # shellcheck disable=SC2086
  $FR calibrate solve "$OUT/detections.parquet" --method "$m" $extra --out "$OUT/$m"
done
$FR metrics calibration "$OUT/rig.mcap" "$OUT"/{mcpe,fcpe,pse-known,pse} --out "$OUT/methods.md"
$FR calibrate check "$OUT/rig.mcap" "$OUT/pse" --config examples/calibration/rig.toml \
    --rrd "$OUT/check.rrd"
