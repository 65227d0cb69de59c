#!/usr/bin/env bash
# Creates bench/peers/.venv with the pinned peers (requirements.txt), once: a second
# run with the same requirements.txt and the same Python does nothing. About 2.7 GB to
# download (torch's CUDA libraries, see requirements.txt), about 4.5 GB on disk.
#
# The Python must be >= 3.12 (jax 0.12 requires it). The first that runs and is new
# enough of: $PYTHON (if set, and then only it), python3.12, python3.13 on PATH,
# pyenv's versions 3.12.* and 3.13.* ($PYENV_ROOT, default ~/.pyenv). A venv made
# with another Python (3.11, say) is removed and made again.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
stamp="$venv/.requirements.sha256"

new_enough() { "$1" -c 'import sys; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; }

find_python() {
    if [[ -n "${PYTHON:-}" ]]; then
        new_enough "$PYTHON" && { echo "$PYTHON"; return; }
        echo "setup.sh: PYTHON=$PYTHON is not a runnable Python >= 3.12 (jax 0.12 needs one)" >&2
        return 1
    fi
    local candidate
    # pyenv's shims are on PATH even for versions that are not selected, and then
    # fail when run: new_enough runs each candidate.
    for candidate in python3.12 python3.13; do
        if command -v "$candidate" >/dev/null && new_enough "$candidate"; then
            command -v "$candidate"
            return
        fi
    done
    local root="${PYENV_ROOT:-$HOME/.pyenv}"
    for candidate in "$root"/versions/3.12*/bin/python3.12 "$root"/versions/3.13*/bin/python3.13; do
        if [[ -x "$candidate" ]] && new_enough "$candidate"; then
            echo "$candidate"
            return
        fi
    done
    echo "setup.sh: no Python >= 3.12 found (jax 0.12 needs one). Looked for: \$PYTHON (unset)," \
        "python3.12 and python3.13 on PATH, $root/versions/3.12*/bin/python3.12 and" \
        "$root/versions/3.13*/bin/python3.13. Install one, or set PYTHON=/path/to/python3.12." >&2
    return 1
}

python="$(find_python)"
version="$("$python" -c 'import platform; print(platform.python_version())')"
want="$(sha256sum "$here/requirements.txt" | cut -d' ' -f1) python $version"

if [[ -f "$stamp" && "$(cat "$stamp")" == "$want" ]] &&
    "$venv/bin/python" -c "import torch, pytorch_mppi, jax" 2>/dev/null; then
    echo "bench/peers/.venv is up to date (Python $version)"
    exit 0
fi

if [[ -e "$venv" ]]; then
    have="$("$venv/bin/python" -c 'import platform; print(platform.python_version())' 2>/dev/null || echo none)"
    if [[ "$have" != "$version" ]]; then
        echo "bench/peers/.venv has Python $have, not $python ($version): making it again"
        rm -rf "$venv"
    fi
fi
echo "bench/peers/.venv: Python $version ($python)"
[[ -x "$venv/bin/python" ]] || "$python" -m venv "$venv"
# --no-deps: requirements.txt lists every package, pinned; torch's declared CUDA extras
# that CPU work does not need are left out on purpose.
"$venv/bin/pip" install --no-deps --progress-bar off --disable-pip-version-check -r "$here/requirements.txt"
"$venv/bin/python" - <<'PY'
import numpy, torch, pytorch_mppi, jax, jax.numpy as jnp
x = torch.ones(4, 3)
assert float((x @ x.T).sum()) == 48.0
y = jnp.ones((4, 3), dtype=jnp.float32)
assert float(jax.jit(lambda a: (a @ a.T).sum())(y)) == 48.0
print(f"ok: torch {torch.__version__}, jax {jax.__version__} ({jax.default_backend()}), "
      f"numpy {numpy.__version__}, pytorch_mppi imported")
PY
echo "$want" > "$stamp"
