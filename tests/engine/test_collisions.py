"""engine.collisions: depth inside a surface, new collisions against the neutral, the push-out guard."""

import numpy as np

from usdfacekey.engine import collisions as col


def box(half=1.0, n=6):
    """A closed cube surface (quads as triangle pairs), outward winding, n x n quads per side."""
    pts, tris = [], []
    s = np.linspace(-half, half, n + 1)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            base = len(pts)
            for a in s:
                for b in s:
                    p = np.zeros(3)
                    p[axis] = sign * half
                    p[(axis + 1) % 3], p[(axis + 2) % 3] = a, b
                    pts.append(p)
            for i in range(n):
                for j in range(n):
                    q = [base + i * (n + 1) + j, base + (i + 1) * (n + 1) + j,
                         base + (i + 1) * (n + 1) + j + 1, base + i * (n + 1) + j + 1]
                    t = [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]
                    tris += t if sign > 0 else [x[::-1] for x in t]
    return np.array(pts), np.array(tris)


def test_vertex_normals_point_out():
    pts, tris = box()
    n = col.vertex_normals(pts, tris)
    assert ((n * pts).sum(axis=1) > 0).all()


def test_depth_counts_points_over_the_surface_only():
    pts, tris = box()
    q = np.array([[0.0, 0.0, 0.8], [0.0, 0.0, 1.3], [0.0, 0.0, 0.0]])
    d = col.surface_depth(q, pts, tris, band=0.5)
    assert d[0] > 0.1 and d[1] == 0.0 and d[2] == 0.0     # 0.2 deep; outside; deeper than the band


def test_new_collisions_and_the_guard():
    pts, tris = box()
    rest = np.array([[0.1, 0.1, 1.2], [0.0, 0.0, 0.85], [2.0, 0.0, 0.0]])
    moved = rest + [[0.0, 0.0, -0.4], [0.0, 0.0, 0.0], [-0.2, 0.0, 0.0]]
    # The first goes 0.2 into the box; the second was inside at rest; the third stays out.
    assert col.new_surface_collisions(rest, moved, pts, pts, tris, tol=0.05, band=0.5) == 1
    fixed, pushed = col.push_out_of_surface(rest, moved, pts, pts, tris, tol=0.05, band=0.5)
    assert pushed.tolist() == [True, False, False]
    assert col.new_surface_collisions(rest, fixed, pts, pts, tris, tol=0.05, band=0.5) == 0
    assert np.allclose(fixed[1:], moved[1:])
    spared, pushed = col.push_out_of_surface(rest, moved, pts, pts, tris, 0.05, 0.5, exempt=np.array([1, 0, 0], bool))
    assert not pushed.any() and np.allclose(spared, moved)


def test_sphere_collisions_and_guard():
    c = np.zeros(3)
    rest = np.array([[0.0, 0.0, 1.2], [0.0, 0.0, 0.5]])
    moved = np.array([[0.0, 0.0, 0.9], [0.0, 0.0, 0.5]])
    assert col.new_sphere_collisions(rest, moved, c, c, 1.0, 0.01) == 1
    fixed, pushed = col.push_out_of_sphere(rest, moved, c, c, 1.0, 0.01)
    assert pushed.tolist() == [True, False]
    assert col.new_sphere_collisions(rest, fixed, c, c, 1.0, 0.01) == 0
