"""The project's HTML pages from Jinja2 templates: one environment per templates folder
(autoescaped, an undefined name an error, block whitespace trimmed), made once."""

from __future__ import annotations

import functools
from pathlib import Path

__all__ = ["render"]


@functools.cache
def _environment(folder: str):
    import jinja2

    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(folder), autoescape=True,
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def render(folder, template: str, /, **ctx) -> str:
    """The template ``template`` of ``folder`` (a package's ``templates/``) rendered with
    ``ctx``."""
    return _environment(str(Path(folder).resolve())).get_template(template).render(**ctx)
