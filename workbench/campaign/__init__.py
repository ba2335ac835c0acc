"""Monte Carlo campaigns: the published 400-run accuracy studies, on Dask.

Both source papers judge their methods by statistical simulation
(``docs/design.md``, section 1): draw random initial states, simulate the
measurements, fit them and histogram the errors against the truth.

The modules, from the core out:

* :mod:`~workbench.campaign.draws`: one run's truth from ``(seed, run)``
  (:func:`draw_initial_state`) and the method-G axis-measurement errors
  (:func:`perturb_axes`);
* :mod:`~workbench.campaign.studies`: :class:`Study` and :class:`Variant`,
  the registry :data:`STUDIES` (a study per method) and the row columns;
  :mod:`~workbench.campaign.solar_study`,
  :mod:`~workbench.campaign.gnss_study` and
  :mod:`~workbench.campaign.joint_study` register the studies of methods S,
  G and S+G (:func:`run_solar`, :func:`run_gnss`, :func:`run_joint`:
  simulate, reconstruct per model variant, the errors, one table row per
  variant; the S+G study fits each run's data by S alone, G alone and both);
* :mod:`~workbench.campaign.store`: the Parquet file of rows and settings,
  the finished runs appended as part files (:class:`CampaignWriter`) and
  compacted into it at the end; :func:`read_results` reads both;
* :mod:`~workbench.campaign.engine`: :func:`run_campaign` on
  dask.distributed (a ``LocalCluster`` with one single-threaded worker
  process per core by default, or an existing cluster by its scheduler
  address), results written as runs finish, resume, progress bar;
  :func:`run_one` is the unit of work a worker runs;
* :mod:`~workbench.campaign.report`: :func:`summarise` and
  :func:`comparison`, the report's numbers;
  :func:`workbench.viz.figures.campaign_report` writes them with the
  figures.

The names below are importable from the package itself
(``from workbench.campaign import run_campaign``).
"""

from workbench.campaign.draws import axis_noise_rms, draw_initial_state, perturb_axes
from workbench.campaign.engine import CampaignProgress, dask_client, run_campaign, run_one
from workbench.campaign.gnss_study import (
    AXIS_ERROR_3SIGMA_DEG,
    GNSS_PUBLISHED,
    GNSS_VARIANTS,
    gnss_errors,
    run_gnss,
)
from workbench.campaign.joint_study import JOINT_VARIANTS, run_joint
from workbench.campaign.report import bounds, comparison, format_bounds, format_comparison, summarise
from workbench.campaign.solar_study import (
    EXACT_FLOOR_A,
    NOMINAL_NOISE_A,
    PUBLISHED_ESTIMATE,
    SOLAR_VARIANTS,
    run_solar,
    solar_errors,
)
from workbench.campaign.store import META_KEY, CampaignWriter, campaign_meta, read_results, write_results
from workbench.campaign.studies import (
    ANGLE_ERRORS,
    ERROR_COLUMNS,
    RATE_ERRORS,
    STUDIES,
    Study,
    Variant,
    check_variants,
    register_study,
    row_head,
    study_case,
    study_for,
)

__all__ = [
    "ANGLE_ERRORS", "AXIS_ERROR_3SIGMA_DEG", "ERROR_COLUMNS", "EXACT_FLOOR_A", "GNSS_PUBLISHED", "GNSS_VARIANTS",
    "JOINT_VARIANTS", "META_KEY", "NOMINAL_NOISE_A", "PUBLISHED_ESTIMATE", "RATE_ERRORS", "SOLAR_VARIANTS", "STUDIES",
    "CampaignProgress", "CampaignWriter", "Study", "Variant", "axis_noise_rms", "bounds", "campaign_meta",
    "check_variants", "comparison", "dask_client", "draw_initial_state", "format_bounds", "format_comparison",
    "gnss_errors", "perturb_axes", "read_results", "register_study", "row_head", "run_campaign", "run_gnss",
    "run_joint", "run_one", "run_solar", "solar_errors", "study_case", "study_for", "summarise", "write_results",
]
