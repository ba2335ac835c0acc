"""GNSS geometry along an arc: lines of sight to the constellation in the
orbital frame, and which of them the Earth blocks (``docs/design.md``, section 6)."""

from __future__ import annotations

from workbench.core.arc import prepare_arc
from workbench.core.constellations import load_constellations, propagate_constellation
from workbench.core.sensors import lines_of_sight


def gnss_geometry(case, epoch, t_s, arc=None):
    """Lines of sight (orbital frame) and Earth blocking on ``epoch + t_s``.

    Returns
    -------
    ids : list of str
    g_O : ndarray (m, n_sat, 3)
    blocked : ndarray of bool (m, n_sat)
    """
    arc = arc if arc is not None else prepare_arc(case, epoch=epoch, t=t_s, albedo_model="none")
    const = load_constellations(case.constellations, epoch)
    r_g = propagate_constellation(const, epoch, arc.t)
    g_O, blocked = lines_of_sight(arc.r_eci, r_g, arc.A_OI, case.grazing_altitude_m)
    return const.ids, g_O, blocked
