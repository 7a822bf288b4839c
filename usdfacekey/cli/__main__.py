"""``python -m usdfacekey.cli``: the same as the ``usdfacekey`` console script."""

from .main import console

console()
