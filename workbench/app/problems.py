"""The one place of the page where problems are shown: under the Run button.

Two kinds: the form's bad fields (:meth:`ProblemsBox.show_form`, each with
its label, all at once, gone when fixed) and the error of the last action
(a load, a run: :meth:`ProblemsBox.show_error`, gone with the next action
that succeeds or with *dismiss*). Nothing is repeated elsewhere.
"""

import html
import traceback

import panel as pn

from workbench.app.serving import app_logger
from workbench.core.errors import InputError

log = app_logger()


def guarded(fn, show, what="action"):
    """Run the UI action ``fn``; a problem goes to ``show(text)`` instead of raising.

    An :class:`~workbench.core.errors.InputError` is shown as it is; anything
    else is logged with its traceback and shown as an internal error, so the
    session stays alive. Returns True when ``fn`` succeeded.
    """
    try:
        fn()
        return True
    except InputError as e:
        show(str(e))
    except Exception as e:  # noqa: BLE001 - keep the session alive
        log.error("%s failed:\n%s", what, traceback.format_exc())
        show(f"internal error: {type(e).__name__}: {e}")
    return False


class ProblemsBox(pn.viewable.Viewer):
    """The form's problems and the last action's error."""

    def __init__(self, **params):
        super().__init__(**params)
        self.form = pn.pane.Alert("", alert_type="danger", visible=False, sizing_mode="stretch_width",
                                  margin=(4, 10))
        self.warnings = pn.pane.Alert("", alert_type="warning", visible=False, sizing_mode="stretch_width",
                                      margin=(4, 10))
        self.alert = pn.pane.Alert("", alert_type="danger", visible=False, sizing_mode="stretch_width",
                                   margin=(4, 10))
        self.w_dismiss = pn.widgets.Button(label="dismiss", color="light", width=80, visible=False,
                                           description="Hide this message")
        self.w_dismiss.on_click(lambda e: self.clear_error())
        self.errors = []           # the form's errors (FieldProblem), Run is disabled while there are any
        self._layout = pn.Column(self.form, self.warnings, self.alert, self.w_dismiss,
                                 sizing_mode="stretch_width", margin=0)

    def __panel__(self):
        return self._layout

    def show_form(self, problems):
        """The form's problems (:class:`~workbench.app.validation.FieldProblem`), replacing the last ones."""
        self.errors = [p for p in problems if p.level == "error"]
        warnings = [p for p in problems if p.level != "error"]
        self.form.object = self._list(
            f"**Run is disabled: {len(self.errors)} field{'s' if len(self.errors) > 1 else ''} to fix** "
            "(marked in red)", self.errors)
        self.form.visible = bool(self.errors)
        self.warnings.object = self._list("**Physically implausible** (the fit can run):", warnings)
        self.warnings.visible = bool(warnings)

    @staticmethod
    def _list(head, problems):
        items = "".join(f"<li><b>{html.escape(p.label)}</b>: {html.escape(p.message)}</li>" for p in problems)
        return f"{head}<ul style='margin:4px 0 0 0;padding-left:18px'>{items}</ul>" if problems else ""

    def show_error(self, text):
        """The last action's error (one line)."""
        self.alert.object = f"**Problem:** {html.escape(text)}"
        self.alert.visible = True
        self.w_dismiss.visible = True

    def clear_error(self):
        self.alert.visible = False
        self.w_dismiss.visible = False
        self.alert.object = ""
