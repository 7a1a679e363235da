#!/usr/bin/env bash
# The main command: the controller with the simulated arm and the console, on this machine.
#   bash scripts/demo.sh [phri demo options...]   then open http://127.0.0.1:8080 (experimenter)
#                                                  and http://127.0.0.1:8081 (subject)
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. scripts/python.sh
exec "$PY" -m phri demo "$@"
