#!/usr/bin/env bash
# Set up and start the app on the bundled sample case: http://127.0.0.1:${PORT:-5006}/recon
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
PORT=${PORT:-5006}
echo "open http://127.0.0.1:${PORT}/recon"
# `workbench serve`: panel serve apps/recon.py on 127.0.0.1 with the allocator
# settings under which the memory of closed sessions goes back to the OS
exec .venv/bin/workbench serve --port "$PORT"
