"""usdfacekey: generate a character's facial key shapes from another character's.

Layers, from USD in to USD out: ``usdio`` (every pxr import: read, validate,
write, diff), ``jobs`` (prepare, generate, evaluate, regions), ``engine``
(the pxr-free math), ``regions`` (pxr-free segmenters), ``cli`` (the
command), ``pipeline`` (the Python facade for hooks).

Importing ``usdfacekey`` itself loads nothing heavy (the command line starts
fast). The FaceKey schemas are registered with USD by ``usdfacekey.usdio``,
which every part that reads or writes USD imports (``pipeline``, ``jobs``,
the subcommands' work); other USD tools find them through
``PXR_PLUGINPATH_NAME`` (``usdfacekey plugin-path`` prints the folder).
"""

__version__ = "0.1.0"
