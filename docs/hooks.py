"""Build-time checks and helpers of the documentation site (mkdocs.yml: ``hooks`` and the mkdocstrings
``extensions``). Not part of the site itself (``exclude_docs``).

The repository must explain itself: a page may not send its reader to a document that is not in it. Some
docstrings in the code name the project's internal brief by section ("SPEC 7") or a tracker number; the API
pages leave those docstrings out (``DropOutsideRefs``) and every page is checked for such a reference
(``on_page_content``), which fails the ``--strict`` build.
"""

from __future__ import annotations

import logging
import re
from typing import Any

import griffe

# a reference to a document that is not in the repository: the internal brief and design notes, tracker numbers
OUTSIDE_REF = re.compile(r"\bSPEC\b(?!\.toml|/)|facts\.md|\bDESIGN\b|\b[Ii]ssues? \d+|reference/model-aided")

log = logging.getLogger("mkdocs.plugins.hrc_auv_docs")


class DropOutsideRefs(griffe.Extension):
    """mkdocstrings (griffe) extension: a docstring that names an outside document is not rendered (the
    object is still listed, with its signature). What those docstrings explain is on the site's own pages."""

    def on_object(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        if obj.docstring is not None and OUTSIDE_REF.search(obj.docstring.value):
            obj.docstring = None


def on_page_content(html: str, page: Any, **kwargs: Any) -> str:
    """Fail the strict build on a page that names a document outside the repository."""
    text = re.sub(r"<[^>]+>", " ", html)
    for m in OUTSIDE_REF.finditer(text):
        around = text[max(0, m.start() - 40): m.end() + 40].replace("\n", " ")
        log.warning("%s: a reference to a document outside the repository: ...%s...", page.file.src_path, around)
    return html
