"""Putting names that came from outside (file names, model names) into text that people or programs read.

A file name may hold anything but ``/`` and NUL: newlines, terminal escape codes, HTML, Markdown. Each
text output escapes it for its own syntax here, so a name can neither inject lines or markup nor drive
the terminal:

- :func:`printable`: control and format characters (C0, C1, DEL, bidirectional overrides, line and
  paragraph separators) become visible escapes such as ``\\x1b`` or ``\\n``; everything else is kept.
  For terminal lines and code comments (``//`` in OpenSCAD, ``#`` in Python), where only a line break
  could end the comment.
- :func:`markdown`: :func:`printable`, then HTML's ``& < >`` as entities and Markdown's punctuation
  backslash-escaped, so the name shows literally in any renderer.
"""

from __future__ import annotations

import unicodedata

__all__ = ["markdown", "printable"]

_MARKDOWN_SPECIAL = set("\\`*_{}[]()#+-.!|~")


def _escape(char: str) -> str:
    code = ord(char)
    if char == "\n":
        return "\\n"
    if char == "\r":
        return "\\r"
    if char == "\t":
        return "\\t"
    if code < 0x100:
        return f"\\x{code:02x}"
    return f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def printable(text: object) -> str:
    """``text`` with every control or format character replaced by a visible escape (``\\x1b``, ``\\n``).

    Parameters
    ----------
    text : object
        Converted with ``str``.

    Returns
    -------
    str
        One line that a terminal shows as it is.
    """
    text = str(text)
    if text.isprintable():
        return text
    return "".join(c if c == " " or unicodedata.category(c)[0] not in "CZ" or unicodedata.category(c) == "Zs"
                   else _escape(c) for c in text)


def markdown(text: object) -> str:
    """``text`` as literal Markdown inline text: no HTML, no markup, no line breaks.

    Parameters
    ----------
    text : object
        Converted with ``str``.

    Returns
    -------
    str
    """
    out = []
    for c in printable(text):
        if c == "&":
            out.append("&amp;")
        elif c == "<":
            out.append("&lt;")
        elif c == ">":
            out.append("&gt;")
        elif c in _MARKDOWN_SPECIAL:
            out.append("\\" + c)
        else:
            out.append(c)
    return "".join(out)
