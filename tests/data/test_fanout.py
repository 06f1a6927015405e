"""The one fan-out (``engine=local``): inline and in processes, each item's result or its error
yielded once; bad engines refused. On Ray: tests/study/test_ray_fanout.py."""

from __future__ import annotations

import os

import pytest

from optistate_env.data.fanout import check_engine, fan_out


def _square_or_raise(x: int) -> tuple[int, int]:
    if x == 3:
        raise KeyError("three")
    return x * x, os.getpid()


@pytest.mark.parametrize("workers", [1, 2])
def test_every_item_once_with_its_result_or_its_error(workers):
    got = list(fan_out(_square_or_raise, range(5), workers=workers, progress=False))
    assert sorted(item for item, _ in got) == [0, 1, 2, 3, 4]
    by_item = dict(got)
    assert isinstance(by_item[3], KeyError) and "three" in str(by_item[3])
    assert {k: v[0] for k, v in by_item.items() if k != 3} == {0: 0, 1: 1, 2: 4, 4: 16}
    pids = {v[1] for k, v in by_item.items() if k != 3}
    if workers == 1:
        assert pids == {os.getpid()}  # inline, in this process
    else:
        assert os.getpid() not in pids  # in spawned worker processes


def test_inline_runs_in_order_and_lazily():
    seen = []

    def fn(x):
        seen.append(x)
        return x

    it = fan_out(fn, [1, 2, 3], progress=False)
    assert seen == []
    assert next(it) == (1, 1) and seen == [1]
    it.close()
    assert seen == [1]


def test_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match=r"engine: expected one of \['local', 'ray'\], got 'dask'"):
        check_engine("dask")
    with pytest.raises(ValueError, match="engine: expected one of"):
        next(fan_out(abs, [1], engine="dask", progress=False))
