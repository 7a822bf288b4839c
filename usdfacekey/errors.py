"""Errors and warnings of the USD side of usdfacekey (no pxr import here).

Every problem with an input asset is a :class:`UsdFaceKeyError` that says
which file, which prim and what is wrong, so that the command line can print
one clear line and a validator (``usdfacekey check``) can collect them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

#: Exit codes of the command line (and of every job that reports one).
EXIT_OK, EXIT_DIFFERENT, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

#: The one vocabulary of problem codes: ``topic`` or ``topic.detail`` (e.g.
#: ``file.missing``, ``blendshape.names_targets_length``), shared by errors,
#: warnings and the validator's findings. A test keeps every code in the
#: package on one of these topics.
CODE_TOPICS = ("file", "stage", "mesh", "blendshape", "offsets", "inbetween", "regions", "markers",
               "weights", "names", "units", "pair", "training", "correspondence", "output", "usage", "numerics",
               "dependency", "internal")


def code_topic(code: str) -> str:
    """``"file.missing"`` -> ``"file"``."""
    return code.split(".", 1)[0]


def _located(file, prim_path, message):
    """``file: <prim>: message`` with the parts that are known."""
    parts = [str(x) for x in (file, prim_path and f"<{prim_path}>") if x]
    return ": ".join(parts + [message])


class UsdFaceKeyError(Exception):
    """An input or output problem, located.

    Attributes
    ----------
    message : str
        What is wrong, in one sentence.
    file : str or None
        The file concerned (as given by the user).
    prim_path : str or None
        The prim concerned, e.g. ``/Head/Geom/Face/jawOpen``.
    code : str
        A stable machine-readable kind from ``CODE_TOPICS``, e.g. ``"blendshape.names_targets_length"``.
    details : dict
        Extra data (e.g. the offending face indices), JSON-serialisable.
    """

    def __init__(self, message, file=None, prim_path=None, code="internal", details=None):
        super().__init__(message)
        self.message = message
        self.file = None if file is None else str(file)
        self.prim_path = None if prim_path is None else str(prim_path)
        self.code = code
        self.details = dict(details or {})

    def __str__(self):
        return _located(self.file, self.prim_path, self.message)

    def to_dict(self):
        return {"code": self.code, "file": self.file, "prim": self.prim_path,
                "message": self.message, "details": self.details}


@dataclass
class Finding:
    """A located, non-fatal finding (collected, printed, counted)."""

    message: str
    file: str | None = None
    prim_path: str | None = None
    code: str = "internal"

    def __str__(self):
        return _located(self.file, self.prim_path, self.message)

    def to_dict(self):
        return {"code": self.code, "file": self.file, "prim": self.prim_path,
                "message": self.message}


@dataclass
class Diagnostics:
    """Warnings collected while reading/writing; ``warn`` may also echo them.

    One job keeps one ``Diagnostics``: a warning of the same code about the same
    file and prim (e.g. the validator's and the reader's "no metersPerUnit") is
    kept, counted and printed once, so a summary's count is what was printed.
    """

    warnings: list = field(default_factory=list)
    echo: object = None  # callable(str) or None

    @staticmethod
    def _key(code, file, prim_path):
        return code, os.path.realpath(str(file)) if file else None, str(prim_path) if prim_path else None

    def warn(self, message, file=None, prim_path=None, code="internal"):
        key = self._key(code, file, prim_path)
        if code != "internal":
            for old in self.warnings:
                if self._key(old.code, old.file, old.prim_path) == key:
                    return old
        w = Finding(message, file, prim_path, code)
        self.warnings.append(w)
        if self.echo is not None:
            self.echo(f"warning: {w}")
        return w
