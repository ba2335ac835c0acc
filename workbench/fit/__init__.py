"""What every fit shares: the differential-evolution solver and its stop
rule (:mod:`~workbench.fit.de`, :mod:`~workbench.fit.stop`), the restart
search and final estimate of methods S and G (:mod:`~workbench.fit.search`),
the local polish (:mod:`~workbench.fit.polish`) and the attitude angles
among the parameters (:mod:`~workbench.fit.attitude`), the result base and
its JSON (:mod:`~workbench.fit.results`), the noise-floor threshold, Jacobian
and covariance (:mod:`~workbench.fit.statistics`), progress reports, and a
step-by-step differential evolution for teaching (:mod:`~workbench.fit.evolution`)."""
