"""The sample cases bundled with the workbench (``data/`` of the repository).

In a source checkout ``workbench/data`` is a link to the repository's
``data/`` folder; an installed wheel carries the same files as package data
in ``workbench/data``. Either way :data:`DATA_DIR` is where they are, so the
app, the command line and the notebooks find the samples without knowing
how the workbench was installed.
"""

from __future__ import annotations

from pathlib import Path

#: The bundled data: the sample cases, the BIRDS-3 exports, the GNSS and orbit TLEs.
DATA_DIR: Path = (Path(__file__).parent.parent / "data").resolve()


def sample_cases(data_dir: str | Path = DATA_DIR) -> dict[str, Path]:
    """The bundled sample cases by name: ``{folder name: path of its case.toml}``, sorted by name."""
    return {p.parent.name: p for p in sorted(Path(data_dir).glob("*/case.toml"))}


def sample_case(name: str, data_dir: str | Path = DATA_DIR) -> Path:
    """The ``case.toml`` of the bundled sample ``name``.

    Raises
    ------
    KeyError
        When there is no such sample; the message lists the bundled ones.
    """
    cases = sample_cases(data_dir)
    try:
        return cases[name]
    except KeyError:
        raise KeyError(f"no bundled sample {name!r}; the samples are: {', '.join(cases)}") from None
