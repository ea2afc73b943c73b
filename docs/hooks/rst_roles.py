"""MkDocs hook: Sphinx cross-reference roles in docstrings, shown as plain code.

The project's docstrings (numpydoc) write ``:class:`Master``` and
``:func:`simulate```; mkdocstrings renders the role name as text before the
code span. On the API page the role says nothing a reader needs, so it is
dropped and the name stays code.
"""
from __future__ import annotations

import re

#: ``:class:`` (or ``:py:meth:``, ...) right before a code element of the rendered page.
ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const|ref):(?=<code)")


def on_page_content(html: str, page, config, files) -> str:
    """Drop the role names before code spans (MkDocs event)."""
    return ROLE.sub("", html)
