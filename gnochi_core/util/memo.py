"""Call-once values."""

from __future__ import annotations


def once(fn):
    """fn, called at most once: later calls return the first result."""
    box = []

    def call():
        if not box:
            box.append(fn())
        return box[0]

    return call
