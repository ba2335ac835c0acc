"""The campaign store (workbench.campaign.store): rows appended as Parquet parts, compacted into one file.

The truths: pandas' own Parquet reader on the file written at once (the
store before parts) against the parts compacted; the drawn states of a
stand-in study (a known function of ``(seed, run)``) for a campaign killed
between parts and resumed; the rows written before a part for a reader
that reads while that part is half-written on disk.
"""

import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from workbench import campaign
from workbench.campaign import (
    ERROR_COLUMNS,
    Study,
    Variant,
    draw_initial_state,
    read_results,
    register_study,
    run_campaign,
    write_results,
)
from workbench.campaign import store as store_mod
from workbench.campaign.store import CampaignWriter, parts_folder
from workbench.cli import main
from workbench.core.errors import InputError
from workbench.io.case import load_case

ROOT = Path(__file__).resolve().parent.parent
STUDY_CASE = ROOT / "data" / "aist-like" / "montecarlo.toml"
META = {"method": "solar", "seed": 1}


def _rows(runs, seed=3):
    """Rows of the shape of a method-S campaign's: two variants per run, a column only one
    variant has (as ``A_est`` is missing when A is not fitted), NaN, bools, ints and text."""
    rng = np.random.default_rng(seed)
    out = []
    for k in runs:
        for v in ("albedo", "no-albedo"):
            row = {"run": int(k), "variant": v, "method": "solar", "seed": 1, "worker": f"host:{k % 3}",
                   "att_t0_deg": float(rng.normal()), "J": float("nan") if k % 5 == 0 else float(rng.random()),
                   "floor_reached": bool(k % 2), "generations": int(rng.integers(10, 400))}
            if v == "albedo":
                row["A_est"] = float(rng.random())
            out.append(row)
    return out


def _campaign(tmp_path, *runs):
    """A new campaign ``c.parquet`` and its writer, each of ``runs`` appended as its own part."""
    out = tmp_path / "c.parquet"
    write_results([], out, META)
    w = CampaignWriter(out, META)
    for k in runs:
        w.append(_rows([k]))
    return out, w


def test_rows_in_parts_then_compacted_equal_the_rows_written_at_once(tmp_path):
    rows = _rows([7, 2, 9, 0, 5, 1, 8, 3, 6, 4])       # finished out of order, as runs do
    ref = tmp_path / "once.parquet"
    write_results(rows, ref, META)
    truth = pd.read_parquet(ref)                     # pandas' own reader of the file written at once
    out = tmp_path / "parts.parquet"
    write_results([], out, META)
    w = CampaignWriter(out, META)
    # batches of 1, 3 and 6 runs (2 rows each); the last batch lacks the albedo-only column
    no_a = [r for r in rows[8:] if r["variant"] == "no-albedo"]
    for batch in (rows[:2], rows[2:8], no_a, [r for r in rows[8:] if r["variant"] == "albedo"]):
        w.append(batch)
    assert len(os.listdir(parts_folder(out))) == 4
    in_parts, meta = read_results(out)                # a campaign in progress (or killed)
    pd.testing.assert_frame_equal(in_parts, read_results(ref)[0])
    assert meta == META
    w.compact()
    assert sorted(os.listdir(tmp_path)) == ["once.parquet", "parts.parquet"]     # the parts folder gone
    pd.testing.assert_frame_equal(pd.read_parquet(out), truth)
    pd.testing.assert_frame_equal(read_results(out)[0], read_results(ref)[0])


def test_a_pair_held_is_refused_and_a_duplicate_part_is_an_error(tmp_path):
    out = tmp_path / "c.parquet"
    write_results(_rows([0]), out, META)
    w = CampaignWriter(out, META)
    with pytest.raises(ValueError, match="run 0 variant 'albedo'"):
        w.append(_rows([1, 0]))
    assert not parts_folder(out).exists()             # nothing written
    part = w.append(_rows([1]))
    # a part copied by hand under the next number: nothing is dropped silently
    (parts_folder(out) / "part-00000002.parquet").write_bytes(part.read_bytes())
    with pytest.raises(InputError, match="run 1 variant 'albedo' is there twice") as e:
        read_results(out)
    assert str(out) in str(e.value) and len(str(e.value).splitlines()) == 1


def test_a_foreign_file_in_the_parts_folder_is_one_line_naming_it(tmp_path, capsys):
    out, _ = _campaign(tmp_path, 0)
    (parts_folder(out) / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="foreign file") as e:
        read_results(out)
    assert str(parts_folder(out) / "notes.txt") in str(e.value)
    assert main(["report", str(out), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "notes.txt" in err and "foreign file" in err


def test_a_reader_during_writing_never_sees_a_half_written_part(tmp_path, monkeypatch):
    # each write stops half-way (half the file on disk, in the parts folder
    # or beside the campaign file) and reads the campaign there: the read is
    # exactly the rows written before that write
    import pyarrow.parquet as pq
    out, w = _campaign(tmp_path)
    real = pq.write_table
    seen = []

    def half_then_read(table, where, **kw):
        real(table, where, **kw)
        with open(where, "r+b") as f:
            f.truncate(os.path.getsize(where) // 2)
        seen.append(read_results(out)[0])
        real(table, where, **kw)

    monkeypatch.setattr(pq, "write_table", half_then_read)
    written = []
    for k in range(3):
        w.append(_rows([k]))
        written.append(read_results(out)[0])
    w.compact()
    monkeypatch.undo()
    assert len(seen) == 4
    assert len(seen[0]) == 0
    for before, during in zip(written, seen[1:], strict=True):
        pd.testing.assert_frame_equal(during, before)     # the last: read during the compaction
    pd.testing.assert_frame_equal(read_results(out)[0], written[-1])


def test_a_compaction_killed_after_its_swap_leaves_parts_read_once(tmp_path, monkeypatch):
    out, w = _campaign(tmp_path, 0, 1)

    def killed(path, through):
        raise KeyboardInterrupt          # after os.replace, before the parts are removed
    monkeypatch.setattr(store_mod, "_remove_parts", killed)
    with pytest.raises(KeyboardInterrupt):
        w.compact()
    monkeypatch.undo()
    assert len(os.listdir(parts_folder(out))) == 2     # left behind, and held by the file
    df, _ = read_results(out)
    assert sorted(zip(df.run, df.variant, strict=True)) == sorted(
        (k, v) for k in (0, 1) for v in ("albedo", "no-albedo"))
    # the next writer numbers on from both, and its compaction removes them
    w = CampaignWriter(out, META)
    assert w.append(_rows([2])).name == "part-00000003.parquet"
    w.compact()
    assert len(read_results(out)[0]) == 6 and not parts_folder(out).exists()


# --------------------------------------------------------------------------
# a campaign killed between parts, resumed (a stand-in study on an in-process cluster)


def _quick_run(case, state, variants, *, run, seed, noise_sigma):
    # the "errors" are a known function of the drawn state
    return [dict(run=run, variant=v.name, method=case.method, seed=seed,
                 **{c: state["wx"] * (i + 1) for i, (c, _, _) in enumerate(ERROR_COLUMNS)})
            for v in variants]


@pytest.fixture()
def quick_study():
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    register_study(Study(method="store-test", run=_quick_run, default_variants=("a", "b"),
                         variants={"a": Variant("a", "test", lambda c: c), "b": Variant("b", "test", lambda c: c)},
                         max_rate_deg_s=1.0, duration_s=600.0))
    from distributed import Client
    client = Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0")
    yield client
    client.close()
    campaign.STUDIES.pop("store-test", None)
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


class _Killed(BaseException):
    """The campaign process dying (not an Exception: the engine does not catch it)."""


def test_a_campaign_killed_between_parts_resumes_without_loss_or_duplicate(quick_study, tmp_path):
    case = load_case(STUDY_CASE).replace(method="store-test")
    out = tmp_path / "k.parquet"
    # killed after its 3rd run: never compacted, each run its own part (flush_s=0)
    def die(p):
        if p.done == 3:
            raise _Killed
    with pytest.raises(_Killed):
        run_campaign(case, 8, out, client=quick_study, progress=False, on_progress=die, flush_s=0)
    parts = sorted(os.listdir(parts_folder(out)))
    assert parts == ["part-00000001.parquet", "part-00000002.parquet", "part-00000003.parquet"]
    # and a part being written when it died: its temporary is ignored
    (parts_folder(out) / ".part-00000004.parquet.x1y2.tmp").write_bytes(b"PAR1 half")
    before, _ = read_results(out)
    assert len(before) == 6 and before.run.nunique() == 3
    seen = []
    run_campaign(case, 8, out, client=quick_study, progress=False, on_progress=seen.append)
    assert len(seen) == 5                       # only the runs the parts did not hold
    final, _ = read_results(out)
    assert not parts_folder(out).exists()       # compacted at the end
    assert sorted(zip(final.run, final.variant, strict=True)) == [(k, v) for k in range(8) for v in "ab"]
    want = [draw_initial_state(case.de.seed, k)["wx"] for k in range(8)]
    assert final[final.variant == "a"].psi_err_deg.tolist() == want
    pd.testing.assert_frame_equal(final[final.run.isin(before.run)].reset_index(drop=True), before)


def test_a_read_overtaken_by_a_compaction_reads_again_and_loses_nothing(tmp_path, monkeypatch):
    # the compaction runs after the reader read the file, before it reads the
    # parts it listed: those are gone, so it must read again (the new file)
    out, w = _campaign(tmp_path, 0, 1)
    real = store_mod._read_parquet
    compacted = []

    def compaction_first(path):
        if parts_folder(out) in Path(path).parents and not compacted:
            compacted.append(1)
            w.compact()                 # (its own reads come through here too: compacted is set)
        return real(path)
    monkeypatch.setattr(store_mod, "_read_parquet", compaction_first)
    df, _ = read_results(out)
    assert compacted and not parts_folder(out).exists()
    # every row once: read again from the new file, not cut short by the parts gone
    assert sorted(zip(df.run, df.variant, strict=True)) == [(k, v) for k in (0, 1) for v in ("albedo", "no-albedo")]
