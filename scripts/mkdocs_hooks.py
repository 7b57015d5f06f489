"""mkdocs hook: render the docstrings' Sphinx roles (:func:`x`, :class:`~a.B`) as plain code.

mkdocstrings reads the docstrings as Markdown, where a role is literal text before a code span;
this drops the role (and the ``~`` that Sphinx uses to shorten a path) from the rendered page.
"""

from __future__ import annotations

import re

ROLE = re.compile(r":(?:func|class|mod|data|meth|attr|obj|exc):<code>~?")


def on_page_content(html: str, **kwargs) -> str:
    return ROLE.sub("<code>", html)
