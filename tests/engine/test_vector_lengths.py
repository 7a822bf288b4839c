"""mesh.vector_lengths: the same bits as np.linalg.norm(axis=-1), which it replaces in hot paths."""

import numpy as np

from usdfacekey.engine.mesh import vector_lengths


def test_vector_lengths_match_numpy_norm_bit_for_bit():
    rng = np.random.default_rng(7)
    # Mixed magnitudes (tiny, huge, zeros, negative) so that a different summation order would show.
    vectors = rng.standard_normal((5, 4001, 3)) * 10.0 ** rng.integers(-12, 12, (5, 4001, 1))
    vectors[0, :10] = 0.0
    vectors[1, :10, 1:] = 0.0
    strided = np.asfortranarray(vectors)[:, ::2]
    for v in (vectors, strided, vectors[2], vectors[3, 7]):
        assert np.array_equal(vector_lengths(v), np.linalg.norm(v, axis=-1))


def test_vector_lengths_leave_the_input_alone():
    vectors = np.arange(12.0).reshape(4, 3)
    copy = vectors.copy()
    lengths = vector_lengths(vectors)
    assert lengths.shape == (4,)
    assert np.array_equal(vectors, copy)
