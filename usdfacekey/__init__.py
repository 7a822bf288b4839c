"""usdfacekey: generate a character's facial key shapes from another character's.

Layers, from USD in to USD out: ``usdio`` (every pxr import: read, validate,
write, diff), ``jobs`` (prepare, generate, evaluate, regions), ``engine``
(the pxr-free math), ``regions`` (pxr-free segmenters), ``cli`` (the
command), ``pipeline`` (the Python facade for hooks).
"""

__version__ = "0.1.0"


def _register_schema_plugin():
    """Register the codeless schema on import, before any stage is opened; silently
    skipped when pxr is not installed (the engine does not need it)."""
    try:
        from .usdio.schema import register_schema_plugin  # deferred: pxr is optional for the engine
    except ImportError:  # pragma: no cover - pxr-free use of the engine
        return
    register_schema_plugin()


_register_schema_plugin()
