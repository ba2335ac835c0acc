"""Roles and labels for keyboard and screen-reader users, added in the browser.

Bokeh's tab headers are focusable but carry no ``role`` and ignore the
keyboard; Panel's card collapse buttons have no label. Both render in
shadow DOM, out of reach of the page's own markup, so a small script
(:class:`Accessibility`, an invisible ``JSComponent``) walks the open
shadow roots once a second and adds what is missing: ``role="tablist"`` /
``"tab"`` with ``aria-selected``, Enter and Space to pick a tab, and an
``aria-label`` and ``aria-expanded`` on each card's collapse button.
"""

from panel.custom import JSComponent

_ESM = """
function* walk(root) {
  for (const el of root.querySelectorAll('*')) {
    yield el;
    if (el.shadowRoot) yield* walk(el.shadowRoot);
  }
}

function label(root) {
  for (const el of walk(root)) {
    if (el.classList.contains('bk-headers-wrapper') && el.getAttribute('role') !== 'tablist')
      el.setAttribute('role', 'tablist');
    if (el.classList.contains('bk-tab')) {
      if (el.getAttribute('role') !== 'tab') {
        el.setAttribute('role', 'tab');
        el.addEventListener('keydown', (e) => {
          if (e.key === 'Enter' || e.key === ' ') { e.preventDefault(); el.click(); }
        });
      }
      const on = el.classList.contains('bk-active') ? 'true' : 'false';
      if (el.getAttribute('aria-selected') !== on) el.setAttribute('aria-selected', on);
    }
    if (el.classList.contains('card-button') && el.parentElement) {
      // the card header is one <button>: the chevron div and the title (in the title's own shadow root)
      const btn = el.parentElement;
      const title = textOf(btn).trim() || 'section';
      const open = !el.innerHTML.includes('chevron-right');
      const text = (open ? 'Collapse ' : 'Expand ') + title;
      if (btn.getAttribute('aria-label') !== text) btn.setAttribute('aria-label', text);
      if (btn.getAttribute('aria-expanded') !== String(open)) btn.setAttribute('aria-expanded', String(open));
    }
  }
}

function textOf(node) {
  let text = '';
  for (const child of node.childNodes) {
    if (child.nodeType === 3) text += child.textContent;
    else if (child.nodeType === 1 && child.tagName !== 'STYLE' && child.tagName !== 'svg') {
      text += child.shadowRoot ? textOf(child.shadowRoot) : textOf(child);
    }
  }
  return text;
}

export function render({ model, el }) {
  el.setAttribute('data-wb-accessibility', 'on');
  const tick = () => label(document);
  tick();
  const timer = setInterval(tick, 1000);
  model.on('remove', () => clearInterval(timer));
}
"""


class Accessibility(JSComponent):
    """An invisible component that labels the page's tabs and card buttons."""

    _esm = _ESM

    def __init__(self, **params):
        params.setdefault("width", 0)
        params.setdefault("height", 0)
        params.setdefault("margin", 0)
        super().__init__(**params)
