"""The workbench in the browser: load telemetry, tweak the fit, watch it converge.

``apps/recon.py`` (``panel serve apps/recon.py``) and the packaged
``workbench/app/recon.py`` (what ``workbench serve`` runs, also from an
installed wheel) serve :func:`build_page` through :func:`serve_page`. The page is built from components, one concept per
module:

* :mod:`~workbench.app.fit_session` (:class:`FitSession`) and
  :mod:`~workbench.app.campaign_session` (:class:`CampaignSession`): a
  session's state and its background jobs, no widgets; both jobs are a
  :class:`~workbench.app.jobs.BackgroundJob`;
* :mod:`~workbench.app.settings`: the sidebar's settings as
  ``param.Parameterized`` objects;
* one Panel ``Viewer`` per sidebar card (:mod:`~workbench.app.case_card`,
  :mod:`~workbench.app.settings_cards`) and per tab
  (:mod:`~workbench.app.data_tab`, :mod:`~workbench.app.fit_tab`,
  :mod:`~workbench.app.result_tab`, :mod:`~workbench.app.view3d_tab`,
  :mod:`~workbench.app.campaign_tab`);
* :mod:`~workbench.app.page` (:class:`ReconApp`, :func:`build_page`): wires
  them through their public methods;
* :mod:`~workbench.app.serving`: what a served app keeps across sessions.
"""

from workbench.app.campaign_session import CampaignSession, quick_campaign_case
from workbench.app.config import ALLOWED_DIRS, DATA, DEFAULT_CASE, bundled_cases
from workbench.app.fit_session import FitSession, Snapshot
from workbench.app.page import ReconApp, build_page, serve_page

__all__ = ["ALLOWED_DIRS", "DATA", "DEFAULT_CASE", "CampaignSession", "FitSession", "ReconApp", "Snapshot",
           "build_page", "bundled_cases", "quick_campaign_case", "serve_page"]
