"""Looking at what was generated: the self-contained WebGL2 review page, the shaded review
pictures and the offscreen plots of evaluate (matplotlib, optional).

Nothing here imports pxr: :mod:`usdfacekey.usdio.review` reads the layers into
:class:`~usdfacekey.review.viewer.ReviewData` (numpy arrays, millimetres), and
:func:`~usdfacekey.review.viewer.build_html` / :mod:`~usdfacekey.review.shaded`
turn it into a page or PNG contact sheets; :mod:`~usdfacekey.review.pictures`
draws evaluate's plots.
"""
