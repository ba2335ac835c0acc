"""The served script of ``workbench serve`` (``panel serve`` runs it once per browser session).

It ships in the package so an installed workbench serves the app without a
source checkout; the page is the same as ``apps/recon.py``'s.
"""

import panel as pn

from workbench.app.page import serve_page

if pn.state.served:
    serve_page()
