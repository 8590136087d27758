# Shared by tools/*: create or reuse the checkout's .venv and install the pinned dependencies.
# Idempotent: a stamp file records the hash of pyproject.toml + constraints.txt.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMP="$VENV/.hilbridge-installed"
want="$(cat "$ROOT/pyproject.toml" "$ROOT/constraints.txt" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ]; then
    echo "[hilbridge] creating virtual environment in $VENV" >&2
    python3 -m venv "$VENV"
fi
if [ "$(cat "$STAMP" 2>/dev/null || true)" != "$want" ]; then
    echo "[hilbridge] installing pinned dependencies (constraints.txt) into .venv (log: .venv/install.log) ..." >&2
    if ! "$VENV/bin/python" -m pip install --disable-pip-version-check -c "$ROOT/constraints.txt" \
            -e "$ROOT[test]" > "$VENV/install.log" 2>&1; then
        tail -n 30 "$VENV/install.log" >&2
        echo "[hilbridge] pip install failed; full log in .venv/install.log" >&2
        exit 1
    fi
    echo "$want" > "$STAMP"
    echo "[hilbridge] dependencies installed" >&2
else
    echo "[hilbridge] .venv up to date" >&2
fi
export PATH="$VENV/bin:$PATH"
