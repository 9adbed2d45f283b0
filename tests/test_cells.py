"""A study's cells kept on disk (studies.cells): each finished cell stored once, read back by a
study run again, and named by its settings, so that a changed setting runs only its own cells."""

import msgspec
import pytest

from geomav.studies.cells import Store, results


class Setup(msgspec.Struct, frozen=True):
    scale: int
    sizes: tuple[int, ...]  # which cells there are: not part of a cell's name


def cells_of(setup: Setup) -> list[tuple[int]]:
    return [(n,) for n in setup.sizes]


def study(setup: Setup, store: Store, flown: list[int], fails: frozenset[int] = frozenset()) -> list[int]:
    def fly(s: Setup, n: int) -> int:
        flown.append(n)
        return s.scale * n

    return results(fly, setup, cells_of(setup), msgspec.structs.replace(setup, sizes=()), int, store=store,
                   finish=lambda index, result: (result, setup.sizes[index] not in fails))


@pytest.mark.fast
def test_a_study_run_again_runs_only_the_cells_it_lacks(tmp_path):
    store, flown = Store(tmp_path / "cells"), []
    assert study(Setup(10, (1, 2, 3)), store, flown) == [10, 20, 30] and flown == [1, 2, 3] and store.reused == 0
    assert study(Setup(10, (3, 1, 2, 4)), store, flown) == [30, 10, 20, 40]  # in the cells' order, whatever ran
    assert flown == [1, 2, 3, 4] and store.reused == 3
    assert study(Setup(7, (1, 2)), store, flown) == [7, 14] and flown[-2:] == [1, 2]  # another setting: its own
    assert store.reused == 0 and len(list((tmp_path / "cells").glob("*.json"))) == 6


@pytest.mark.fast
def test_a_cell_not_finished_for_good_runs_again_and_an_unreadable_one_too(tmp_path):
    store, flown = Store(tmp_path / "cells"), []
    study(Setup(1, (1, 2)), store, flown, fails=frozenset({2}))
    assert study(Setup(1, (1, 2)), store, flown) == [1, 2] and flown == [1, 2, 2] and store.reused == 1
    for path in (tmp_path / "cells").glob("*.json"):
        path.write_bytes(b"\x00 not a cell")
    assert study(Setup(1, (1, 2)), store, flown) == [1, 2] and store.reused == 0 and flown[-2:] == [1, 2]


@pytest.mark.fast
def test_a_cell_is_named_by_the_geomav_version_too(tmp_path, monkeypatch):
    store = Store(tmp_path)
    before = store.key((Setup(1, ()), (1,)))
    monkeypatch.setattr("geomav.studies.cells.__version__", "0.0.1")
    assert store.key((Setup(1, ()), (1,))) != before
