"""USD reading and authoring for usdfacekey (the only place, with the CLI, that imports pxr)."""
