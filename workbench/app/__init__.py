"""The workbench in the browser: load telemetry, tweak the fit, watch it converge.

``apps/recon.py`` (``panel serve apps/recon.py``) and the packaged
``workbench/app/recon.py`` (what ``workbench serve`` runs, also from an
installed wheel) serve :func:`build_page` through :func:`serve_page`. The page is built from components, one concept per
module:

* :mod:`~workbench.app.fit_session` (:class:`FitSession`) and
  :mod:`~workbench.app.campaign_session` (:class:`CampaignSession`): a
  session's state and its background jobs, no widgets; both jobs are a
  :class:`~workbench.app.jobs.BackgroundJob`;
* :mod:`~workbench.app.run_history` and :mod:`~workbench.app.session_file`:
  the session's runs, their comparison, and the session file;
* :mod:`~workbench.app.settings`: the sidebar's settings as
  ``param.Parameterized`` objects; :mod:`~workbench.app.validation`: their
  checks, every field at once; :mod:`~workbench.app.problems`: where the
  problems are shown;
* one Panel ``Viewer`` per sidebar card (:mod:`~workbench.app.case_card`,
  :mod:`~workbench.app.settings_cards`) and per tab
  (:mod:`~workbench.app.data_tab`, :mod:`~workbench.app.fit_tab`,
  :mod:`~workbench.app.result_tab`, :mod:`~workbench.app.view3d_tab`,
  :mod:`~workbench.app.campaign_tab`, :mod:`~workbench.app.runs_tab`,
  :mod:`~workbench.app.help_tab`), the header's :mod:`~workbench.app.theme`
  switch and :mod:`~workbench.app.accessibility`;
* :mod:`~workbench.app.page` (:class:`ReconApp`, :func:`build_page`): wires
  them through their public methods;
* :mod:`~workbench.app.serving`: what a served app keeps across sessions.
"""

import importlib

#: The package's names and their modules, loaded on first use: importing
#: :mod:`workbench.app.serving` (as ``workbench serve`` does before it starts
#: panel) must not load panel, bokeh and the methods.
_LAZY = {"CampaignSession": "campaign_session", "quick_campaign_case": "campaign_session",
         "ALLOWED_DIRS": "config", "DATA": "config", "DEFAULT_CASE": "config", "bundled_cases": "config",
         "FitSession": "fit_session", "Snapshot": "fit_session",
         "ReconApp": "page", "build_page": "page", "serve_page": "page"}


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(f"workbench.app.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'workbench.app' has no attribute {name!r}")


__all__ = ["ALLOWED_DIRS", "DATA", "DEFAULT_CASE", "CampaignSession", "FitSession", "ReconApp", "Snapshot",
           "build_page", "bundled_cases", "quick_campaign_case", "serve_page"]
