#!/usr/bin/env bash
# Set up and run the whole test suite (what CI runs: .ci/run calls this).
# Plain `pytest` runs only the fast tier; --full adds the browser, notebook and slow tests.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# Browser tests drive Debian's chromium; install it when missing (never a browser download).
if [ ! -x /usr/bin/chromium ]; then
  if command -v apt-get >/dev/null; then
    SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "chromium is missing and apt-get is not available: browser tests will fail" >&2
  fi
fi
# the slowest tests in the log, to keep the whole run within its budget
exec .venv/bin/python -m pytest --full --durations=30 "$@"
