"""Fixtures for the bag importer: known demonstrations, and a factory of bag folders.

The helpers themselves are in :mod:`bagcase` and :mod:`bagkit`, which need the optional rosbags
library; without it every test module here skips itself, and this file must still import.
"""

from __future__ import annotations

import pytest

from dkmp.data.synthetic import toy_dataset


@pytest.fixture(scope="session")
def demos():
    """Two toy ex-vivo demonstrations (a left and a middle one) on a 25 Hz grid."""
    from bagcase import on_grid

    ds = toy_dataset("ex-vivo", 12, seed=0)
    return [on_grid(ds.demos[0]), on_grid(ds.demos[1])]


@pytest.fixture
def setup_factory(tmp_path, demos):
    from bagcase import make_setup

    counter = iter(range(1000))

    def factory(**kw):
        return make_setup(tmp_path / f"case{next(counter)}", kw.pop("demos", demos), **kw)

    return factory
