"""``python -m usdfacekey.cli``: the same as the ``usdfacekey`` console script."""

from .entry import console

console()
