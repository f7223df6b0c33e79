"""MkDocs hooks of the site (mkdocs.yml, ``hooks:``).

The docstrings cross-reference in Sphinx's roles (``:class:`dzarm.envs.DeadZoneArmEnv```),
which mkdocstrings renders as the role's name before the code. The hook turns each role into
an optional cross-reference of mkdocs-autorefs: a link where the name is a documented object
(a full dotted path), plain code where it is not, and never a warning.
"""

from __future__ import annotations

import re
from typing import Any

ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|exc|obj):<code>(~?)([\w.]+)</code>")


def _autoref(match: re.Match[str]) -> str:
    """The role as an optional cross-reference; ``~`` shows the last name only, as in Sphinx."""
    tilde, target = match[1], match[2]
    title = target.rsplit(".", 1)[-1] if tilde else target
    return f'<autoref identifier="{target}" optional><code>{title}</code></autoref>'


def on_page_content(html: str, **kwargs: Any) -> str:
    return ROLE.sub(_autoref, html)
