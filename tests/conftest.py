"""Shared fixtures: a real app server (``workbench serve``) for the browser tests."""

import os

import pytest
from helpers import served_app


@pytest.fixture(scope="session")
def panel_server(tmp_path_factory):
    """``apps/recon.py`` served by ``workbench serve`` on a free 127.0.0.1 port:
    ``{"url", "proc", "port", "log"}``.

    The upload limit is set to 1 MB (``WORKBENCH_MAX_UPLOAD_MB``) so the
    refusal of a larger file can be tested.
    """
    log = tmp_path_factory.mktemp("panel") / "serve.log"
    env = dict(os.environ, WORKBENCH_MAX_UPLOAD_MB="1", BOKEH_LOG_LEVEL="info")
    with served_app(log, env) as server:
        yield server
