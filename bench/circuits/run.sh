#!/usr/bin/env bash
# The racing models on every real circuit, and a model trained on circuits evaluated on
# circuits it never saw: the commands behind docs/results.md's circuit tables.
#
#   bench/circuits/run.sh DATABASE REPRODUCTION OUT
#
# DATABASE: a checkout of TUMFTM/racetrack-database (not committed here).
# REPRODUCTION: a folder of `tmppi reproduce --task racing --profile quick`, whose
#   racing/model and racing/model-teacher were trained on the built-in track.
# OUT: where the track files, evaluations, the circuit dataset and model go. Every
#   step resumes: a finished evaluation is verified and reported done.
#
# Each circuit is raced at its fitted scale on a map fitted to it; each evaluation runs
# every method at K = 5000 without moving obstacles on 10 held-out maps. A circuit
# that cannot be raced is named with tmppi's reason in OUT/undrivable.txt.
#
# The circuits held out from the circuit-trained model were chosen before training:
# every third of the drivable circuits in alphabetical order, from the third on.
set -euo pipefail
if [ $# -ne 3 ]; then
    sed -n '2,/^set/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
DATABASE=$1 REPRO=$2 OUT=$3
TMPPI=${TMPPI:-target/release/tmppi}
EVAL=(--task racing --samples 5000 --moving 0 --episodes 10)
HELD_OUT=(Budapest IMS Montreal Norisring Sakhir Shanghai Spa YasMarina)

python3 bench/circuits/prepare.py "$DATABASE" "$OUT/tracks"
: > "$OUT/undrivable.txt"
drivable=()
for track in "$OUT"/tracks/*.csv; do
    name=$(basename "$track" .csv)
    if reason=$("$TMPPI" run --task racing --track "$track" --samples 8 --horizon 2 \
        --out "$OUT/probe/$name" 2>&1 >/dev/null); then
        drivable+=("$name")
    else
        echo "$name: $(grep '^error' <<<"$reason")" | tee -a "$OUT/undrivable.txt"
    fi
done

# 1. The reproduction's models (trained on the built-in track) on every circuit.
for name in "${drivable[@]}"; do
    "$TMPPI" eval "${EVAL[@]}" --track "$OUT/tracks/$name.csv" \
        --model "$REPRO/racing/model" --teacher-model "$REPRO/racing/model-teacher" \
        --out "$OUT/eval-builtin/$name"
done

# 2. The teacher's model trained on the other circuits, on the held-out ones.
training=()
for name in "${drivable[@]}"; do
    if [[ ! " ${HELD_OUT[*]} " =~ " $name " ]]; then
        training+=(--track "$OUT/tracks/$name.csv")
    fi
done
"$TMPPI" collect --task racing --teacher --maps 96 "${training[@]}" --out "$OUT/data-circuits"
"$TMPPI" train --data "$OUT/data-circuits" --out "$OUT/model-circuits"
for name in "${HELD_OUT[@]}"; do
    "$TMPPI" eval "${EVAL[@]}" --track "$OUT/tracks/$name.csv" \
        --model "$REPRO/racing/model" --teacher-model "$OUT/model-circuits" \
        --out "$OUT/eval-circuits/$name"
done

python3 bench/circuits/table.py "$OUT" > "$OUT/tables.md"
echo "tables in $OUT/tables.md"
