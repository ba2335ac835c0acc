"""Campaign files: the rows of a campaign and its settings, appended as Parquet parts, compacted into one file.

A campaign written to ``out.parquet`` is, while it runs, that file plus the
folder ``out.parquet.parts/`` beside it: each batch of finished runs is one
part file ``part-NNNNNNNN.parquet`` (numbered in the order written), each
made atomically (:func:`workbench.io.atomic.replace_atomic`), so appending a
batch costs the same whether the campaign holds a hundred rows or a hundred
thousand. :meth:`CampaignWriter.compact` (at the end of a campaign and on a
clean stop) rewrites the file with every row and removes the parts; the file
records the number of the last part it holds, so a part left behind by a
compaction killed before its clean-up is known to be in the file already.
:func:`read_results` reads the file and the parts it does not hold: a
campaign in progress, or one killed before its compaction.

pyarrow is imported where a file is read or written: the rest of the
campaign package (and the workers' runs) need none of it.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from pathlib import Path

from workbench.campaign.studies import study_for
from workbench.core.errors import InputError
from workbench.io.atomic import replace_atomic
from workbench.io.case import case_to_dict

META_KEY = b"workbench.campaign"
#: Schema metadata of the compacted file: the number of the last part it holds.
THROUGH_KEY = b"workbench.campaign.parts_through"

_PART = re.compile(r"part-(\d{8})\.parquet")
#: How often :func:`read_results` starts again when a compaction removed a part it listed.
_READ_ATTEMPTS = 20


def parts_folder(path):
    """The folder of the part files of the campaign file ``path`` (``out.parquet.parts``)."""
    path = Path(path)
    return path.with_name(path.name + ".parts")


def _part_name(number):
    return f"part-{number:08d}.parquet"


def _with_meta(table, meta, through=None):
    """``table`` carrying the campaign metadata (and, for the compacted file, the last part it holds)."""
    extra = {META_KEY: json.dumps(meta).encode()}
    if through is not None:
        extra[THROUGH_KEY] = str(int(through)).encode()
    return table.replace_schema_metadata({**(table.schema.metadata or {}), **extra})


def _batch_table(rows):
    """A batch of rows (dicts) straight to an Arrow table (a DataFrame first costs more than the write).

    Every key of any row, in the order met, None where a row lacks it; NaN
    is null, as ``from_pandas`` makes it.
    """
    import pyarrow as pa  # heavy: only reading or writing a campaign file needs it
    names = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({k: pa.array([r.get(k) for r in rows], from_pandas=True) for k in names})


def _sorted(table):
    """``table`` sorted by run, then variant (a stable sort), as the compacted file is."""
    if table.num_rows and {"run", "variant"} <= set(table.column_names):
        return table.sort_by([("run", "ascending"), ("variant", "ascending")])
    return table


def _write(table, path):
    import pyarrow.parquet as pq  # heavy: only reading or writing a campaign file needs it
    replace_atomic(path, lambda tmp: pq.write_table(table, tmp))


def _read_parquet(path):
    """One Parquet file as a table, through one open file (``FileNotFoundError`` passes through)."""
    import pyarrow.parquet as pq  # heavy: only reading or writing a campaign file needs it
    # one open file: pq.read_table(path) opens the path twice (footer, then
    # pages), and an os.replace in between mixes two files (measured: "Page
    # was smaller than expected" while a writer ran)
    with open(path, "rb") as f:
        try:
            return pq.ParquetFile(f).read()
        except (OSError, ValueError) as e:
            raise InputError(f"not a readable Parquet file ({e})", str(path)) from None


def _list_parts(path):
    """The parts of the campaign file ``path``: ``[(number, part path)]`` in the order written.

    The temporary files of a part being written (``.part-....tmp``) are
    skipped; any other file in the folder is an InputError naming it.
    """
    folder = parts_folder(path)
    try:
        names = os.listdir(folder)
    except FileNotFoundError:
        return []
    except NotADirectoryError:
        raise InputError("is not a folder of campaign parts", str(folder)) from None
    parts = []
    for name in names:
        if name.startswith(".") and name.endswith(".tmp"):
            continue        # a part being written (replace_atomic's temporary)
        m = _PART.fullmatch(name)
        if m is None:
            raise InputError("a foreign file in the campaign's parts folder (only part-NNNNNNNN.parquet "
                             "belong there)", str(folder / name))
        parts.append((int(m.group(1)), folder / name))
    return sorted(parts)


def _read_file(path):
    """The compacted file's table, its metadata and the number of the last part it holds."""
    try:
        table = _read_parquet(path)
    except FileNotFoundError:
        if parts_folder(path).is_dir():
            raise InputError(f"no such file, but its parts folder {parts_folder(path).name} is there "
                             "(the file was removed?)", str(path)) from None
        raise InputError("no such file", str(path)) from None
    md = table.schema.metadata or {}
    raw = md.get(META_KEY)
    if raw is None:
        raise InputError("not a workbench campaign file (no campaign metadata)", str(path))
    return table, json.loads(raw), int(md.get(THROUGH_KEY, b"0"))


def _through(path):
    """The number of the last part the compacted file ``path`` holds (0: none; its footer only is read)."""
    import pyarrow.parquet as pq  # heavy: only reading or writing a campaign file needs it
    try:
        with open(path, "rb") as f:
            md = pq.read_schema(f).metadata or {}
    except FileNotFoundError:
        raise InputError("no such file", str(path)) from None
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable Parquet file ({e})", str(path)) from None
    return int(md.get(THROUGH_KEY, b"0"))


def _read_table(path):
    """Every row of the campaign ``path`` as one Arrow table: (table, meta, last part number).

    The rows are sorted by run, then variant, and a (run, variant) pair
    twice is an InputError (:func:`_check_unique`).

    The parts are listed before the file is read: a part the file does not
    hold is either listed or was written after the listing (the parts are
    numbered in the order written); a listed part that a compaction removed
    meanwhile is in the new file, so the read starts again.
    """
    import pyarrow as pa  # heavy: only reading or writing a campaign file needs it
    for _ in range(_READ_ATTEMPTS):
        parts = _list_parts(path)
        table, meta, through = _read_file(path)
        tables = [table]
        last = through
        try:
            for number, part in parts:
                if number > through:
                    t = _read_parquet(part)
                    if META_KEY not in (t.schema.metadata or {}):
                        raise InputError("not a workbench campaign part (no campaign metadata)", str(part))
                    tables.append(t)
                    last = number
                    # the latest settings (a resume may add variants before its compaction)
                    meta = json.loads(t.schema.metadata[META_KEY])
        except FileNotFoundError:
            continue
        try:
            whole = pa.concat_tables(tables, promote_options="permissive")
        except (pa.ArrowInvalid, pa.ArrowTypeError) as e:
            raise InputError(f"its parts do not agree on the columns' types ({e})", str(path)) from None
        whole = _sorted(whole)
        _check_unique(whole, path)
        return whole, meta, last
    raise InputError(f"changed under the reader {_READ_ATTEMPTS} times in a row (parts compacted "
                     "while being read)", str(path))


def _check_unique(table, path):
    """A (run, variant) pair twice is an error: the writers never write one twice, so none is dropped."""
    if not {"run", "variant"} <= set(table.column_names):
        return
    df = table.select(["run", "variant"]).to_pandas()
    dup = df.duplicated(["run", "variant"])
    if dup.any():
        row = df[dup].iloc[0]
        raise InputError(f"run {row['run']} variant {row['variant']!r} is there twice", str(path))


def write_results(rows, path, meta):
    """Write the rows as the whole campaign ``path`` (Parquet) at once, atomically, with the metadata.

    The table goes to a temporary file in the same folder, then
    ``os.replace`` swaps it in, so a reader (or a killed campaign) never sees
    a half-written file. Parts of an earlier campaign at ``path`` are
    superseded (the file records the last of them) and removed.
    """
    path = Path(path)
    parts = _list_parts(path)
    through = max((n for n, _ in parts), default=0)
    if path.exists():
        try:
            through = max(through, _through(path))
        except InputError:
            pass            # not a campaign file: replaced all the same
    import pandas as pd
    import pyarrow as pa  # heavy: only reading or writing a campaign file needs it
    # through pandas, as the rows of a whole campaign always were
    df = rows if isinstance(rows, pd.DataFrame) else pd.DataFrame(rows)
    _write(_sorted(_with_meta(pa.Table.from_pandas(df, preserve_index=False), meta, through)), path)
    _remove_parts(path, through)


def _remove_parts(path, through):
    """Remove the parts numbered up to ``through`` (held by the file now), temporaries, and the empty folder."""
    folder = parts_folder(path)
    if not folder.is_dir():
        return
    for name in os.listdir(folder):
        m = _PART.fullmatch(name)
        if (m is not None and int(m.group(1)) <= through) or (name.startswith(".") and name.endswith(".tmp")):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(folder / name)
    # not empty: a part written since (not by this campaign's writer, which is the one compacting)
    with contextlib.suppress(OSError):
        folder.rmdir()


def read_results(path):
    """Rows and metadata of a campaign: the file and the parts it does not hold yet.

    Reads a finished campaign, one in progress and one killed before its
    compaction alike; the rows are sorted by run, then variant.

    Returns
    -------
    df : pandas.DataFrame
    meta : dict

    Raises
    ------
    InputError
        Naming the file: missing, not Parquet, no campaign metadata, a
        (run, variant) pair twice, or a foreign file in the parts folder
        (named itself).
    """
    import pandas as pd
    path = Path(path)
    table, meta, _ = _read_table(path)
    df = table.to_pandas()
    if not len(df.columns):          # written at the start, before the first run finished
        df = pd.DataFrame({"run": pd.Series(dtype="int64"), "variant": pd.Series(dtype="object")})
    missing = {"run", "variant"} - set(df.columns)
    if missing:
        raise InputError(f"no column {sorted(missing)[0]!r}", str(path))
    return df, meta


class CampaignWriter:
    """Appends batches of rows to the campaign ``path`` as part files, then compacts them into the file.

    Parameters
    ----------
    path : str or Path
        The campaign file; it must exist (:func:`write_results` makes a new
        one), its parts are continued.
    meta : dict
        The campaign metadata written with each part and the compacted file.
    pairs : iterable of (int, str), optional
        The (run, variant) pairs the campaign holds already (default: read
        from ``path``). :meth:`append` refuses a pair held, so the campaign
        never holds one twice.
    """

    def __init__(self, path, meta, pairs=None):
        self.path = Path(path)
        self.meta = meta
        self.folder = parts_folder(self.path)
        parts = _list_parts(self.path)
        through = _through(self.path)
        self._next = max([through, *(n for n, _ in parts)]) + 1
        if pairs is None:
            df, _ = read_results(self.path)
            pairs = zip(df["run"], df["variant"], strict=True)
        self._pairs = {(int(r), str(v)) for r, v in pairs}

    def append(self, rows):
        """Write ``rows`` (list of dict, each with ``run`` and ``variant``) as the next part; its path.

        Raises
        ------
        ValueError
            A (run, variant) pair the campaign holds already (nothing is written).
        """
        if not rows:
            return None
        new = [(int(r["run"]), str(r["variant"])) for r in rows]
        held = set(new) & self._pairs
        if held or len(set(new)) < len(new):
            pair = min(held) if held else next(p for p in new if new.count(p) > 1)
            raise ValueError(f"run {pair[0]} variant {pair[1]!r} is in the campaign {self.path} already")
        self.folder.mkdir(exist_ok=True)
        part = self.folder / _part_name(self._next)
        _write(_with_meta(_batch_table(rows), self.meta), part)
        self._next += 1
        self._pairs.update(new)
        return part

    def compact(self):
        """Rewrite the file with every row (the file's and the parts'), then remove the parts.

        Atomic like every write: a compaction killed half-way leaves the
        file and the parts as they were; killed after the swap, the parts
        left behind are numbered at most the file's last part and ignored.
        """
        table, _, last = _read_table(self.path)
        _write(_with_meta(table, self.meta, last), self.path)
        _remove_parts(self.path, last)


#: What decides a row's noise-floor verdict (method S: the chi-square and, since it
#: was added, the whiteness of the residuals; docs/design.md, section 9). A file
#: without it was made with the chi-square alone.
NOISE_FLOOR_TEST = "chi-square and residual whiteness"
UNRECORDED_FLOOR_TEST = "chi-square"


def campaign_meta(case, seed, noise_sigma, variants):
    try:
        case_doc = case_to_dict(case)
    except Exception:  # noqa: BLE001 - a case the writer cannot express: keep the essentials
        case_doc = None
    return {"method": case.method, "case_name": case.name, "seed": int(seed),
            "noise_sigma_a": float(noise_sigma), "variants": list(variants),
            "max_rate_deg_s": study_for(case).max_rate_deg_s,
            "duration_s": case.duration_s, "case": case_doc, "noise_floor_test": NOISE_FLOOR_TEST}
