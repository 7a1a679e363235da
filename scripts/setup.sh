#!/usr/bin/env bash
# Install what the console needs on a Debian machine (idempotent; quick when already done).
#   bash scripts/setup.sh          runtime: the Python package and its dependencies
#   bash scripts/setup.sh --test   also the test tools, Debian's Chromium and the reference arm
set -euo pipefail
cd "$(dirname "$0")/.."

want_test=0
[ "${1:-}" = "--test" ] && want_test=1

. scripts/python.sh
if ! "$PY" -m pip --version >/dev/null 2>&1; then
  echo "setup: installing pip" >&2
  apt-get update -qq && apt-get install -y -qq python3-pip python3-venv
fi

if [ "$want_test" = 1 ]; then
  "$PY" -m pip install -q -e ".[test]"
  # The reference Jaco-2 MJCF used to cross-check our model ships in robosuite; its own
  # dependencies are not needed (the file is found without importing the package).
  "$PY" -m pip install -q --no-deps "robosuite>=1.5"
  if ! command -v chromium >/dev/null 2>&1; then
    echo "setup: installing Debian's chromium for the browser tests" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium
  fi
  if ! command -v ip >/dev/null 2>&1; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 || true
  fi
  if ! command -v openssl >/dev/null 2>&1; then
    # test certificates (Zenoh over TLS, the pages over HTTPS)
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq openssl
  fi
else
  "$PY" -m pip install -q -e .
fi
# pylsl's Linux wheel ships liblsl (the Lab Streaming Layer); check that it loads.
"$PY" -c "import pylsl; pylsl.library_info()" >/dev/null \
  || echo "setup: warning: pylsl cannot load its liblsl (phri server --lsl-out/--lsl-record)" >&2
