"""cage_ros.engine.cache: the one bounded, thread-safe cache helper, and its safe keys."""

from __future__ import annotations

import gc
import threading

from cage_ros.engine.cache import Cache, identity
import numpy as np


def test_least_recently_used_goes_first_when_over_the_count():
    c = Cache(max_items=2)
    c.put('a', 1)
    c.put('b', 2)
    assert c.get('a') == 1  # a is now the most recent
    c.put('c', 3)
    assert (c.get('a'), c.get('b'), c.get('c')) == (1, None, 3)
    assert len(c) == 2


def test_bounded_in_bytes_with_growth_in_place():
    c = Cache(max_bytes=100)
    c.put('a', 'A', 40)
    c.put('b', 'B', 40)
    c.put('huge', 'H', 101)  # larger than the whole bound: not kept
    assert c.get('huge') is None and c.nbytes == 80
    c.resize('a', 70)  # a grew: the least recent (a itself is older than b) goes
    assert c.get('a') is None and c.get('b') == 'B' and c.nbytes == 40
    c.put('b', 'B2', 10)  # replacing an entry replaces its size
    assert c.nbytes == 10 and c.get('b') == 'B2'
    c.clear()
    assert len(c) == 0 and c.nbytes == 0


def test_identity_keys_match_only_the_same_objects_and_keep_them_alive():
    a, b = np.zeros(3), np.zeros(3)  # equal values, different objects; not hashable by value
    c = Cache()
    c.put((identity(a), 1), 'for a')
    assert c.get((identity(a), 1)) == 'for a'
    assert c.get((identity(b), 1)) is None
    # the key holds the object: its id cannot be handed to a new object while it is cached
    key_id = id(a)
    del a
    gc.collect()
    fresh = [np.zeros(3) for _ in range(1000)]
    assert all(id(f) != key_id for f in fresh)
    assert all(c.get((identity(f), 1)) is None for f in fresh)


def test_thread_safe_under_concurrent_use():
    c = Cache(max_items=50, max_bytes=10_000)
    errors = []

    def work(seed):
        rng = np.random.default_rng(seed)
        try:
            for _ in range(2000):
                k = int(rng.integers(200))
                if rng.random() < 0.5:
                    c.put(k, k, int(rng.integers(1, 300)))
                elif rng.random() < 0.5:
                    v = c.get(k)
                    assert v is None or v == k
                else:
                    c.resize(k, int(rng.integers(1, 300)))
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(c) <= 50 and 0 <= c.nbytes <= 10_000
    assert c.nbytes == sum(n for _v, n in c._items.values())  # the running total is exact
