"""USD reading and authoring for usdfacekey: the only package that imports pxr."""
