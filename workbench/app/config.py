"""The served app's folders, limits and intervals.

Environment: ``WORKBENCH_MAX_UPLOAD_MB`` (default 20) limits uploads; a
larger file is refused with a message. A case file may only name files
inside :data:`ALLOWED_DIRS` (``WORKBENCH_ALLOWED_DIRS`` adds folders).
Panel's own websocket limit (``panel serve --websocket-max-message-size``,
20 MB by default) caps uploads too.
"""

import os
from pathlib import Path

from workbench.io.samples import DATA_DIR, sample_cases

#: The bundled data (``data/`` of a checkout, package data of an installed wheel).
DATA = DATA_DIR
DEFAULT_CASE = "aist-like"
MAX_UPLOAD_MB = float(os.environ.get("WORKBENCH_MAX_UPLOAD_MB", "20"))
#: The only folders a case file may make this server read: the bundled cases
#: and real data of ``data/``, and any listed in
#: WORKBENCH_ALLOWED_DIRS (os.pathsep-separated). An uploaded case naming
#: /etc/passwd as its telemetry is refused before anything is read.
ALLOWED_DIRS = [DATA] + [Path(d) for d in os.environ.get("WORKBENCH_ALLOWED_DIRS", "").split(os.pathsep) if d]
#: The live model-vs-measured plot is recomputed at most this often (s).
MODEL_INTERVAL_S = 1.0
#: The page is updated at most this often during a run (s): often enough to
#: look live, rarely enough that a slow browser keeps up (and sees Stop).
FLUSH_INTERVAL_S = 0.5
STRATEGIES = ("robust", "published")
#: The fit settings the free tumbler takes (from ``[tumbler]``, per DE run of
#: each continuation stage); it has none of the others.
TUMBLER_DE_KEYS = ("population", "max_generations", "patience", "restarts", "seed")


def bundled_cases(data_dir=DATA):
    """Name -> path of every ``data/*/case.toml`` (the app takes every registered method:
    S, G, S+G and the free tumbler, ``frame = "inertial-sun"``)."""
    return dict(sample_cases(data_dir))
