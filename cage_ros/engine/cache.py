"""
One small cache for the engine's in-process caches: bounded, thread-safe, keyed safely.

:class:`Cache` is a least-recently-used map bounded by a number of entries and/or by the
bytes its entries declare; every method takes a lock, so the executor's threads, the
monitor worker and the engine's own threads may share one.  Keys are values (hashable);
an object that is compared by identity — a hand's geometry, an object shape, an
orientation grid, none of them hashable by value — enters a key through
:func:`identity`, which holds the objects themselves: while the entry lives its objects
do too, so their ``id()`` cannot be reused by another object (a bare ``id()`` key can:
CPython gives a freed object's address to the next one).
"""

from __future__ import annotations

from collections import OrderedDict
import threading


class identity:  # noqa: N801 - used like a function: identity(hand, obj)
    """
    A key part equal to another only for the very same objects (``is``).

    It keeps them alive, so an ``id()`` in its hash always belongs to them.
    """

    __slots__ = ('objects', '_hash')

    def __init__(self, *objects):
        self.objects = objects
        self._hash = hash(tuple(id(o) for o in objects))

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:
        return (isinstance(other, identity) and len(other.objects) == len(self.objects)
                and all(a is b for a, b in zip(self.objects, other.objects)))

    def __repr__(self) -> str:
        return f"identity({', '.join(type(o).__name__ for o in self.objects)})"


class Cache:
    """
    A bounded, thread-safe least-recently-used map.

    A least-recently-used map with at most ``max_items`` entries and at most ``max_bytes``
    declared bytes (``None``: no such bound); thread-safe.

    :meth:`put` declares an entry's size; an entry larger than ``max_bytes`` alone is not
    kept.  :meth:`resize` records that a value grew in place.
    """

    def __init__(self, max_items: int | None = None, max_bytes: int | None = None):
        self.max_items = max_items
        self.max_bytes = max_bytes
        self._items: OrderedDict = OrderedDict()  # key -> (value, nbytes), most recent last
        self._bytes = 0
        self._lock = threading.Lock()

    def get(self, key, default=None):
        """Return the value under ``key`` (now the most recent), or ``default``."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return default
            self._items.move_to_end(key)
            return item[0]

    def put(self, key, value, nbytes: int = 0) -> None:
        """Keep ``value`` under ``key`` (``nbytes``: its size), evicting the least recent."""
        with self._lock:
            self._drop(key)
            if self.max_bytes is not None and nbytes > self.max_bytes:
                return
            self._items[key] = (value, nbytes)
            self._bytes += nbytes
            self._evict()

    def resize(self, key, nbytes: int) -> None:
        """Record that the value under ``key`` now holds ``nbytes`` (it grew in place)."""
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return
            self._bytes += nbytes - item[1]
            self._items[key] = (item[0], nbytes)
            if self.max_bytes is not None and nbytes > self.max_bytes:
                self._drop(key)
            self._evict()

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    @property
    def nbytes(self) -> int:
        """Return the declared bytes of the entries kept."""
        with self._lock:
            return self._bytes

    def _drop(self, key) -> None:
        item = self._items.pop(key, None)
        if item is not None:
            self._bytes -= item[1]

    def _evict(self) -> None:
        while self._items and ((self.max_items is not None and len(self._items) > self.max_items)
                               or (self.max_bytes is not None and self._bytes > self.max_bytes)):
            _key, (_value, nbytes) = self._items.popitem(last=False)
            self._bytes -= nbytes
