"""The workbench in the browser (:mod:`workbench.app`): load telemetry, tweak the fit, watch it converge.

Start it with::

    workbench serve

or ``panel serve apps/recon.py --address 127.0.0.1 --port 5006
--allow-websocket-origin=127.0.0.1:5006``, and open
http://127.0.0.1:5006/recon. The bundled sample case (``data/aist-like``) is
preloaded.
"""

import panel as pn

from workbench.app import serve_page

if pn.state.served:
    serve_page()
