"""usdfacekey: generate a character's facial key shapes from another character's.

The numerical core (``mesh``, ``gradients``, ``transfer``, ``mappings``,
``weights``, ``method``) works on numpy arrays and never imports pxr; USD is
touched only by the reading and authoring modules.
"""

__version__ = "0.1.0"
