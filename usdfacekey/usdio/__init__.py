"""USD reading and authoring for usdfacekey: the only package that imports pxr.

Importing it registers the FaceKey schemas (``usdio.schema``) before any
stage is opened: whatever in usdfacekey reads or writes USD goes through here.
"""

from .schema import register_schema_plugin

register_schema_plugin()
