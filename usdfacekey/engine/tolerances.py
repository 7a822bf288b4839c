"""Numerical tolerances, in one place.

All are relative (dimensionless) unless stated otherwise, so that the same
values hold for meshes in centimetres, decimetres or metres.
"""

#: A triangle is degenerate when its area is below this fraction of the
#: squared mean edge length of the mesh (or it repeats a vertex).
DEGENERATE_AREA = 1e-12

#: A deformation gradient whose determinant is below this is treated as
#: singular/inverted and is not inverted (its mapping is replaced by the
#: identity; see ``mappings``).
SINGULAR_DET = 1e-8

#: A target gradient within this Frobenius distance of the identity counts
#: as "at rest" when the translation of a solved shape is fixed.
REST_GRADIENT = 1e-9
