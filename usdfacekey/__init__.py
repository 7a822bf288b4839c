"""usdfacekey: generate a character's facial key shapes from another character's.

The numerical core (``mesh``, ``gradients``, ``transfer``, ``mappings``,
``weights``, ``method``) works on numpy arrays and never imports pxr; USD is
touched only by the reading and authoring modules.
"""

__version__ = "0.1.0"


def _register_schema_plugin():
    """Register the codeless schema shipped in ``usdfacekey/schema`` with USD.

    Done on import, before any stage is opened, so that ``FaceKeyGeneratedAPI``
    is a known applied API schema. Silently skipped when pxr is not installed
    (the math modules do not need it).
    """
    try:
        from pxr import Plug
    except ImportError:  # pragma: no cover - pxr-free use of the math modules
        return
    import os
    Plug.Registry().RegisterPlugins(os.path.join(os.path.dirname(__file__), "schema"))


_register_schema_plugin()
