"""MkDocs hook: the docstrings' Sphinx roles (:mod:`x`, :func:`~x.y`, ...) as links.

mkdocstrings renders a role as the text ``:func:`` followed by the code span; this turns each
into an optional cross-reference (mkdocs-autorefs resolves it to the API page that documents the
object, or leaves plain code where none does), with Sphinx's ``~`` (show the last name only)
honoured.  Not a docs page: excluded from the site in mkdocs.yml.
"""

import re

_ROLE = re.compile(r":(?:mod|func|class|meth|data|attr|obj|exc|const):<code>(~?)([A-Za-z_][\w.]*)</code>")


def _link(m: re.Match) -> str:
    tilde, target = m.group(1), m.group(2)
    shown = target.rsplit(".", 1)[-1] if tilde else target
    if not target.startswith("gridvision"):
        return f"<code>{shown}</code>"
    return f'<autoref optional identifier="{target}"><code>{shown}</code></autoref>'


def on_page_content(html, page, config, files):
    return _ROLE.sub(_link, html)
