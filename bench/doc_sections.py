"""Reading and replacing one '## ' section of a Markdown document (the bench scripts that write their figures
into docs/reliability.md share these)."""

from __future__ import annotations


def section(doc: str, heading: str) -> str:
    """The section of ``doc`` that starts at ``heading`` (up to the next '## '), or ''."""
    start = doc.find(heading)
    if start < 0:
        return ""
    nxt = doc.find("\n## ", start + len(heading))
    return doc[start:] if nxt < 0 else doc[start:nxt + 1].rstrip("\n")


def replace_section(doc: str, heading: str, body: str) -> str:
    """``doc`` with the section that starts at ``heading`` (up to the next '## ') replaced by ``body``."""
    start = doc.find(heading)
    if start < 0:
        return doc.rstrip("\n") + "\n\n" + body.rstrip("\n") + "\n"
    nxt = doc.find("\n## ", start + len(heading))
    end = len(doc) if nxt < 0 else nxt + 1
    return doc[:start] + body.rstrip("\n") + "\n" + ("\n" + doc[end:] if nxt >= 0 else "")
