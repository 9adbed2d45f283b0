"""The one counter-based generator: the same value for the same identifiers, one by one or in arrays."""

import numpy as np
import pytest

from geomav import draws

pytestmark = pytest.mark.fast


def test_a_draw_is_the_same_alone_or_in_an_array():
    alone = [[draws.uniform(7, draws.LINKS, s, r, 3) for r in range(4)] for s in range(5)]
    together = draws.uniform(7, draws.LINKS, draws.words(range(5))[:, None], draws.words(range(4))[None, :], 3)
    assert together.dtype == np.float64 and together.tolist() == alone


def test_draws_depend_on_every_identifier_and_the_stream():
    base = draws.uniform(1, draws.SENSE, 2, 3, 4)
    assert base == draws.uniform(1, draws.SENSE, 2, 3, 4)
    others = {draws.uniform(2, draws.SENSE, 2, 3, 4), draws.uniform(1, draws.LINKS, 2, 3, 4),
              draws.uniform(1, draws.SENSE, 3, 3, 4), draws.uniform(1, draws.SENSE, 2, 3, 5),
              draws.uniform(1, draws.SENSE, 2, 4, 3)}
    assert base not in others and len(others) == 5


def test_the_hash_is_splitmix64():
    # with seed and stream 0, counter c gives SplitMix64's output c + 1 from state 0, as published
    # with its reference code (Vigna, splitmix64.c): integer arithmetic, the same bits on every machine
    expected = [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]
    assert [draws.hash64(0, 0, c) for c in range(3)] == expected
    assert draws.hash64(0, 0, draws.words(range(3))).tolist() == expected


def test_uniforms_are_uniform_and_inside_the_unit_interval():
    u = draws.uniform(3, draws.RANSAC, draws.words(range(100_000)))
    assert 0.0 <= u.min() and u.max() < 1.0
    counts = np.histogram(u, bins=10, range=(0, 1))[0]
    assert abs(counts - 10_000).max() < 500  # about 5 standard deviations
    assert abs(np.corrcoef(u[:-1], u[1:])[0, 1]) < 0.02


def test_negative_seeds_are_taken_modulo_two_to_the_64():
    assert draws.uniform(-1, draws.LINKS, 0) == draws.uniform(draws.MASK, draws.LINKS, 0)


def test_a_hash_extends_over_more_counters():
    prefix = draws.hash64(9, draws.LINKS, 2, 5)
    assert draws.extend(prefix, 17, 3) == draws.hash64(9, draws.LINKS, 2, 5, 17, 3)
    assert draws.to_unit(draws.extend(prefix, 17, 3)) == draws.uniform(9, draws.LINKS, 2, 5, 17, 3)
