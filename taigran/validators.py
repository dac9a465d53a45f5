"""The field checks of the scene's sections, shared by :mod:`taigran.config` and every protocol's section.

Each refuses a bad value with one line (an :class:`InputError`) naming the field as ``section.name``: the
section is the class's ``SECTION`` (``"protocol"`` for a protocol's section). docs/gen_pages.py reads these
calls to write each field's valid range into the scenes page.
"""

from __future__ import annotations

from .errors import InputError


def section_of(obj) -> str:
    return getattr(type(obj), "SECTION", "protocol")


def choice(obj, name: str, options, src: str) -> None:
    value = getattr(obj, name)
    if value not in options:
        raise InputError(f"{section_of(obj)}.{name}", value, "one of " + ", ".join(repr(o) for o in options), src)


def at_most(obj, name: str, high, src: str) -> None:
    value = getattr(obj, name)
    if value > high:
        raise InputError(f"{section_of(obj)}.{name}", value, f"a number <= {high:,}", src)


def positive(obj, name: str, src: str) -> None:
    value = getattr(obj, name)
    if not value > 0:
        raise InputError(f"{section_of(obj)}.{name}", value, "a number > 0", src)


def at_least(obj, name: str, low, src: str) -> None:
    value = getattr(obj, name)
    if value < low:
        raise InputError(f"{section_of(obj)}.{name}", value, f"a number >= {low}", src)
