"""The math of usdfacekey, arrays in and arrays out; nothing here imports pxr (METHOD.md)."""
