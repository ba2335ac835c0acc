"""workbench.serving: the served app's per-process session registry."""

import logging
import math
import tracemalloc

from workbench import serving


class _App:
    pass


def test_registry_counts_live_apps_and_forgets_released_ones():
    # weakly held: an app no session refers to any more drops out after a GC pass
    n0 = serving.live_sessions()
    a, b = _App(), _App()
    assert serving.register_session(a) == n0 + 1
    assert serving.register_session(b) == n0 + 2
    assert serving.register_session(a) == n0 + 2      # registering twice counts once
    del a
    assert serving.live_sessions() == n0 + 1
    del b
    assert serving.live_sessions() == n0


def test_app_logger_adds_its_handler_once_per_process(monkeypatch):
    # the app script runs once per session: a handler per run would repeat each line
    monkeypatch.setenv("WORKBENCH_LOG_LEVEL", "info")
    name = "workbench.test-app-logger"
    for _ in range(3):
        log = serving.app_logger(name)
    assert len(log.handlers) == 1
    assert log.level == logging.INFO
    monkeypatch.setenv("WORKBENCH_LOG_LEVEL", "no-such-level")   # ignored, not raised
    assert serving.app_logger("workbench.test-app-logger-2").level == logging.NOTSET


def test_memory_figures_trace_what_is_held_not_what_is_mapped():
    import numpy as np
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start(1)
    try:
        before = serving.memory_figures()
        a = np.ones(2**20)               # 8 MiB, traced by numpy's allocator hooks
        held = serving.memory_figures()
        del a
        after = serving.memory_figures()
    finally:
        if started:
            tracemalloc.stop()
    assert held["traced_mb"] - before["traced_mb"] > 7.9
    if not math.isnan(held["malloc_used_mb"]):          # glibc: numpy's buffer is malloc'd
        assert held["malloc_used_mb"] - before["malloc_used_mb"] > 7.9
        assert after["malloc_used_mb"] - before["malloc_used_mb"] < 0.5
    assert abs(after["traced_mb"] - before["traced_mb"]) < 0.1
    assert held["rss_mb"] > 0
    if started:                          # not tracing: no traced figure
        assert math.isnan(serving.memory_figures()["traced_mb"])
