# Sourced by tools/demo and tools/test: make .venv with the project and its extras, once.
# Re-installs when pyproject.toml is newer than the venv's stamp.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "bootstrap: creating $VENV" >&2
    "$PY" -m venv "$VENV"
fi
if [ ! -f "$VENV/.installed" ] || [ "$ROOT/pyproject.toml" -nt "$VENV/.installed" ]; then
    echo "bootstrap: installing dedc-hil with its test, live, plot and sweep extras" >&2
    "$VENV/bin/python" -m pip install -q --upgrade pip >&2
    "$VENV/bin/python" -m pip install -q -e "$ROOT[test,live,plot,sweep]" >&2
    touch "$VENV/.installed"
fi
export PATH="$VENV/bin:$PATH"
