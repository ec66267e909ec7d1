#!/usr/bin/env bash
# Create or update .venv with the pinned environment and the four packages (editable).
# Idempotent: it does nothing when the inputs have not changed since the last install.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
python=${HILC_PYTHON:-python3}

inputs=(requirements/requirements.in requirements/lock.txt
        src/hilc_core/setup.py src/joint_sim/setup.py src/hilc_ros/setup.py src/hilc_experiment/setup.py
        src/hilc_core/setup.cfg src/joint_sim/setup.cfg src/hilc_ros/setup.cfg src/hilc_experiment/setup.cfg
        scripts/ensure_venv.sh)
stamp=$(cd "$root" && cat "${inputs[@]}" | sha256sum | cut -d' ' -f1)

if [ -f "$venv/.hilc-stamp" ] && [ "$(cat "$venv/.hilc-stamp")" = "$stamp" ] && [ -x "$venv/bin/python" ]; then
  exit 0
fi

case "$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')" in
  3.11|3.12) ;;
  *) echo "ensure_venv: need Python 3.11 or 3.12 (the ROS 2 Jazzy wheels exist for cp311/cp312); got $("$python" --version). Set HILC_PYTHON." >&2; exit 1 ;;
esac

echo "ensure_venv: installing the pinned environment into $venv" >&2
# This machine's pip configuration lists local index folders that may not exist; pip warns
# once per package about each. Keep real errors, drop that noise.
quiet() { "$@" 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2); }
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
quiet "$venv/bin/python" -m pip install -q --upgrade "pip==25.3" "setuptools==79.0.1"
quiet "$venv/bin/python" -m pip install -q -r "$root/requirements/requirements.in" -c "$root/requirements/lock.txt"
# --no-build-isolation: build with the pinned setuptools above, offline and reproducibly.
# compat mode: the packages' setup.cfg send scripts to lib/<pkg>/ (the ament layout);
# .venv/bin gets its console scripts from the editable install regardless.
quiet "$venv/bin/python" -m pip install -q --no-deps --no-build-isolation \
  -e "$root/src/hilc_core" -e "$root/src/hilc_ros" -e "$root/src/joint_sim" \
  -e "$root/src/hilc_experiment"
echo "$stamp" > "$venv/.hilc-stamp"
