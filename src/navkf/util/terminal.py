"""Strings from the wire or a file, made safe to print on a terminal.

A vehicle name, a key expression, a status or event text comes from whoever
can publish: an ``ESC [`` sequence in it would move the cursor, recolour or
retitle the user's terminal, and a bidi override (U+202E) would reorder what
they read. :func:`printable` shows every character that is not printable
(``str.isprintable``: C0/C1 controls, format characters, separators other
than the space) as a Python escape (``\\x1b``, ``\\u202e``) and a backslash
as ``\\\\``, so that the escaped text is unambiguous.
"""

from __future__ import annotations

__all__ = ["printable"]


def printable(text: str) -> str:
    """``text`` with every non-printable character (and ``\\``) escaped; printable text as is."""
    if text.isprintable() and "\\" not in text:
        return text
    out: list[str] = []
    for ch in text:
        if ch == "\\":
            out.append("\\\\")
        elif ch.isprintable():
            out.append(ch)
        else:
            code = ord(ch)
            out.append(
                f"\\x{code:02x}"
                if code < 0x100
                else f"\\u{code:04x}"
                if code < 0x10000
                else f"\\U{code:08x}"
            )
    return "".join(out)
