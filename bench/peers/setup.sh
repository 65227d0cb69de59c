#!/usr/bin/env bash
# Creates bench/peers/.venv with the pinned peers (requirements.txt), once: a second
# run with the same requirements.txt does nothing. About 2.7 GB to download (torch's
# CUDA libraries, see requirements.txt), about 4 GB on disk.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$here/requirements.txt" | cut -d' ' -f1)"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]] && "$venv/bin/python" -c "import torch, pytorch_mppi" 2>/dev/null; then
    echo "bench/peers/.venv is up to date"
    exit 0
fi

python="${PYTHON:-python3}"
"$python" -c 'import sys; assert sys.version_info >= (3, 10), sys.version' 
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
# --no-deps: requirements.txt lists every package, pinned; torch's declared CUDA extras
# that CPU work does not need are left out on purpose.
"$venv/bin/pip" install --no-deps --progress-bar off -r "$here/requirements.txt"
"$venv/bin/python" - <<'PY'
import numpy, torch, pytorch_mppi
x = torch.ones(4, 3)
assert float((x @ x.T).sum()) == 48.0
print(f"ok: torch {torch.__version__}, numpy {numpy.__version__}, pytorch_mppi imported")
PY
echo "$want" > "$stamp"
