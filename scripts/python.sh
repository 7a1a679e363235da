# Sourced by the scripts: PY is the Python to install into and run with. A Python whose
# distribution forbids pip installs (PEP 668, e.g. Debian's own python3) gets a .venv here.
PY=${PYTHON:-python3}
if "$PY" -c 'import sys, sysconfig, pathlib; sys.exit(0 if (pathlib.Path(sysconfig.get_path("stdlib")) / "EXTERNALLY-MANAGED").exists() and sys.prefix == sys.base_prefix else 1)'; then
  if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv 2>/dev/null || { apt-get update -qq && apt-get install -y -qq python3-venv && "$PY" -m venv .venv; }
  fi
  PY=.venv/bin/python
fi
