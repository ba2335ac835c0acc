"""Input and output: case files (:mod:`~workbench.io.case`, its key table
:mod:`~workbench.io.case_keys`), the telemetry CSV
(:mod:`~workbench.io.telemetry_csv`), GNSS logs (:mod:`~workbench.io.gnss_log`),
BIRDS exports (:mod:`~workbench.io.birds`), the smoothing of method S
(:mod:`~workbench.io.smoothing`), the CSV reading they share
(:mod:`~workbench.io.csv_table`), the bundled samples (:mod:`~workbench.io.samples`)
and atomic writes (:mod:`~workbench.io.atomic`);
:mod:`~workbench.io.telemetry` names the telemetry API in one place.
Depends on the core only."""
