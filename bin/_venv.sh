# Sourced by bin/clarke and bin/test: create ./.venv and install the project on first use,
# and again whenever pyproject.toml changes. Set CLARKE_VENV to use another location.
#
# It installs `.[test]`, which holds every extra (figures: matplotlib for `clarke simulate`,
# `demo` and `plot`; viewer: foxglove-sdk for `clarke run viewer`) and the test tools.
# Silent when the venv is up to date. Otherwise every phase prints one line and pip's own
# output (packages, download progress) goes to stderr as it happens, so stdout stays the
# command's; pip's verbose log is kept in $VENV/install.log for a failure.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${CLARKE_VENV:-$ROOT/.venv}"
STAMP="$VENV/.installed-$(sha1sum "$ROOT/pyproject.toml" | cut -c1-12)"
if [ ! -f "$STAMP" ]; then
    PY="${PYTHON:-python3}"
    "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
        echo "clarke-framework needs Python >= 3.11; $PY is $("$PY" --version 2>&1)" >&2; exit 1; }
    _venv_t0=$SECONDS
    if [ -x "$VENV/bin/python" ]; then
        echo "[venv] pyproject.toml changed (or no complete install yet): updating $VENV" >&2
    else
        echo "[venv] 1/3 creating the virtual environment $VENV" >&2
        "$PY" -m venv "$VENV"
    fi
    LOG="$VENV/install.log"
    rm -f "$LOG"
    _venv_pip() {  # pip's normal output to stderr (a terminal gets the progress bars), verbose log to $LOG
        "$VENV/bin/python" -m pip --disable-pip-version-check --log "$LOG" "$@" --progress-bar on 1>&2
    }
    echo "[venv] 2/3 upgrading pip" >&2
    if ! _venv_pip install --upgrade pip ||
       ! { echo "[venv] 3/3 installing clarke-framework[test] (all extras and the test tools) and its" \
                "dependencies, about 400 MB on first use" >&2
           _venv_pip install -e "$ROOT[test]"; }; then
        echo "[venv] installation failed (pip's error is above); pip's verbose log: $LOG" >&2
        exit 1
    fi
    rm -f "$VENV"/.installed-*
    touch "$STAMP"
    echo "[venv] ready in $((SECONDS - _venv_t0)) s: $VENV" >&2
    unset -f _venv_pip
    unset _venv_t0
fi
