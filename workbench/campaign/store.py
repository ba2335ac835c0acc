"""Campaign files: the rows of a campaign and its settings in one Parquet file, rewritten atomically.

pyarrow is imported where a file is read or written: the rest of the
campaign package (and the workers' runs) need none of it.
"""

from __future__ import annotations

import json
from pathlib import Path

from workbench.campaign.studies import study_for
from workbench.core.errors import InputError
from workbench.io.atomic import replace_atomic
from workbench.io.case import case_to_dict

META_KEY = b"workbench.campaign"


def write_results(rows, path, meta):
    """Write the rows to ``path`` (Parquet) atomically, with the campaign metadata.

    Parquet files cannot be appended in place: the whole table goes to a
    temporary file in the same folder, then ``os.replace`` swaps it in, so a
    reader (or a killed campaign) never sees a half-written file.
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq  # heavy: only reading or writing a campaign file needs it
    path = Path(path)
    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(rows)
    if len(df):
        df = df.sort_values(["run", "variant"], kind="stable").reset_index(drop=True)
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           META_KEY: json.dumps(meta).encode()})
    replace_atomic(path, lambda tmp: pq.write_table(table, tmp))


def read_results(path):
    """Rows and metadata of a campaign file.

    Returns
    -------
    df : pandas.DataFrame
    meta : dict
    """
    import pyarrow.parquet as pq  # heavy: only reading or writing a campaign file needs it
    path = Path(path)
    try:
        # one open file: pq.read_table(path) opens the path twice (footer, then
        # pages), and a campaign's os.replace in between mixes two files
        # (measured: "Page was smaller than expected" while a writer ran)
        with open(path, "rb") as f:
            table = pq.read_table(f)
    except FileNotFoundError:
        raise InputError("no such file", str(path)) from None
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable Parquet file ({e})", str(path)) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise InputError("not a workbench campaign file (no campaign metadata)", str(path))
    df = table.to_pandas()
    if not len(df.columns):          # written at the start, before the first run finished
        import pandas as pd
        df = pd.DataFrame({"run": pd.Series(dtype="int64"), "variant": pd.Series(dtype="object")})
    missing = {"run", "variant"} - set(df.columns)
    if missing:
        raise InputError(f"no column {sorted(missing)[0]!r}", str(path))
    return df, json.loads(raw)


def campaign_meta(case, seed, noise_sigma, variants):
    try:
        case_doc = case_to_dict(case)
    except Exception:  # noqa: BLE001 - a case the writer cannot express: keep the essentials
        case_doc = None
    return {"method": case.method, "case_name": case.name, "seed": int(seed),
            "noise_sigma_a": float(noise_sigma), "variants": list(variants),
            "max_rate_deg_s": study_for(case).max_rate_deg_s,
            "duration_s": case.duration_s, "case": case_doc}

