"""Pure functions compiled by numba when it is importable, and run by plain Python otherwise.

A :class:`Kernel` wraps one function body written in the subset of Python that numba compiles
(loops over arrays, scalars, no objects). :meth:`Kernel.get` returns the compiled function for
``"numba"`` (``ImportError`` without numba, or when it cannot compile), the Python function for
``"python"``, and the compiled one whenever possible for ``"auto"`` (falling back to Python,
once warned, when numba is installed but cannot compile). The two run the same body, so they
give the same answers up to the order of floating-point sums.

Compilation happens on the first ``get`` in a process, never at import; numba's on-disk cache
(``cache=True``) makes later processes load the machine code instead of compiling it (when no
cache directory is writable the function is compiled without a cache). :meth:`Kernel.stats`
says how long that took and whether the cache served it.

A Kernel holds compiled code only -- nothing of any problem, run or solve -- so module-level
instances are code caches, not state (``tests/test_sessions.py`` lists them as such).
"""

from __future__ import annotations

import hashlib
import inspect
import threading
import time
import warnings
from types import MappingProxyType

__all__ = ["Kernel", "numba", "JIT", "JIT_NO_ALLOC", "drop_stale_caches"]

#: numba options: IEEE division (inf/nan, as numpy, instead of Python's ZeroDivisionError check
#: on every division)
JIT = MappingProxyType({"error_model": "numpy"})
#: ... and no reference counting, for functions that only index arrays and allocate nothing:
#: numba otherwise increments and decrements the count of every array argument of every call,
#: two atomic operations per array, which cost more than the work itself at small n (measured
#: on Lemke's pivot, Murty n = 10: 250 -> 140 ns per pivot). An allocation there fails to
#: compile; it cannot run wrongly.
JIT_NO_ALLOC = MappingProxyType({"error_model": "numpy", "_nrt": False})

_IMPORT_LOCK = threading.Lock()
_MODULE: list = []      # [numba module or None], filled on first use (a code cache)


def numba():
    """The numba module, or None when it does not import (imported on the first call)."""
    with _IMPORT_LOCK:
        if not _MODULE:
            try:
                import numba as nb
            except Exception:  # noqa: BLE001 - numba missing or broken: the Python path is used
                nb = None
            _MODULE.append(nb)
        return _MODULE[0]


class Kernel:
    """One pure function, compiled on first use.

    Parameters
    ----------
    name : str
        What the function computes, for messages (``"the Lemke pivoting kernel"``).
    function : callable
        The Python body (run as is on the Python path).
    signature : str
        The numba signature it is compiled for (eagerly, so that one compile serves every call).
    warmup : callable
        ``warmup(fn)`` calls the compiled function once on a tiny input (so that
        :meth:`stats` includes the first call, and a broken compile fails here, not in a solve).
    prepare : callable, optional
        ``prepare(numba)`` run once before compiling (e.g. registering ``overload`` loop forms
        of the primitives the body calls).
    options : mapping
        numba ``njit`` options (default :data:`JIT`).
    owner : str
        Who uses the kernel, for the warning when it cannot compile (``"lemke"``).
    build : callable, optional
        Instead of ``signature``/``warmup``/``prepare``: ``build(numba) -> (compiled, stats)``
        makes the compiled object (e.g. a namespace of several functions, as the moving grid's
        kernels) and the :meth:`stats` to report. ``function`` may then be ``None`` (the
        caller's own numpy path stands for the Python one).
    fallback : str
        What the warning says runs when the kernel cannot compile.
    """

    def __init__(self, name, function, signature=None, warmup=None, prepare=None, options=JIT,
                 owner="lcp_basal", build=None, fallback="it runs in Python"):
        self.name, self.function, self.signature = name, function, signature
        self._warmup, self._prepare, self._options = warmup, prepare, dict(options)
        self.owner, self._build, self._fallback = owner, build, fallback
        self._lock = threading.Lock()
        self._compiled = None
        self._stats: dict = {}
        self._broken: str | None = None

    @property
    def python(self):
        """The Python body."""
        return self.function

    def get(self, kind: str = "auto"):
        """``(function, "numba" | "python")`` for ``kind`` in ``"auto"``, ``"numba"``,
        ``"python"`` (see the module docstring)."""
        if self._compiled is not None and kind != "python":
            return self._compiled, "numba"
        if kind == "python" or (kind == "auto" and (numba() is None or self._broken)):
            return self.function, "python"
        if numba() is None:
            raise ImportError("numba is not importable")
        if self._broken:
            raise ImportError(f"numba cannot compile {self.name} here: {self._broken}")
        try:
            return self._compile(), "numba"
        except Exception as exc:  # noqa: BLE001 - a numba that cannot compile: Python, once said
            self._broken = f"{type(exc).__name__}: {exc}"
            if kind == "numba":
                raise ImportError(f"numba cannot compile {self.name} here: "
                                  f"{self._broken}") from exc
            warnings.warn(f"{self.owner}: numba {numba().__version__} cannot compile "
                          f"{self.name} ({self._broken}); {self._fallback}", RuntimeWarning,
                          stacklevel=3)
            return self.function, "python"

    def _compile(self):
        with self._lock:
            if self._compiled is not None:
                return self._compiled
            t0 = time.perf_counter()
            nb = numba()
            if self._build is not None:
                fn, self._stats = self._build(nb)
                self._compiled = fn
                return fn
            if self._prepare is not None:
                self._prepare(nb)
            try:
                fn = nb.njit(self.signature, cache=True, **self._options)(self.function)
                cached = True
            except Exception:  # noqa: BLE001 - no writable cache directory (or an unusable
                # cache file): compile without a cache
                fn = nb.njit(self.signature, cache=False, **self._options)(self.function)
                cached = False
            self._warmup(fn)
            hits = fn.stats.cache_hits if cached else {}
            self._stats = dict(numba=nb.__version__, seconds=time.perf_counter() - t0,
                               cache=cached, cache_hit=bool(sum(hits.values())),
                               cache_path=fn.stats.cache_path if cached else None)
            self._compiled = fn
            return fn

    def stats(self) -> dict:
        """How the compiled function was obtained in this process: ``seconds`` (compiling or
        loading from the cache, plus the first call), ``cache`` (caching enabled),
        ``cache_hit`` (loaded from numba's on-disk cache), ``cache_path``, ``numba``
        (version); empty before the first compiled call."""
        return dict(self._stats)


def drop_stale_caches(dispatchers, inlined=()) -> bool:
    """Drop numba's on-disk cache of ``dispatchers`` when it was made from other sources;
    returns whether a stamp could be kept.

    numba invalidates a cached function when its own file changes, not when a function it
    inlines from another file does (``register_jitable`` bodies of the kernel modules): a
    function compiled from an old kernel would then load and run silently. A hash of the
    sources the functions compile (their own module's and those of ``inlined``) is kept beside
    the cache (``<module>.sources`` in the dispatchers' cache directory); where it differs,
    each dispatcher's index is flushed before its first call loads it, and the new stamp
    written (the flush comes first, so a stamp never vouches for a stale cache). Call before
    the dispatchers' first call.

    Parameters
    ----------
    dispatchers : sequence of numba dispatchers
        Made with ``cache=True`` from functions of one module.
    inlined : sequence of modules
        The other modules whose functions they compile inline.
    """
    import sys
    from pathlib import Path
    own = sys.modules[dispatchers[0].py_func.__module__]
    h = hashlib.blake2b(digest_size=16)
    for mod in (own, *inlined):
        h.update(inspect.getsource(mod).encode())
    stamp = h.hexdigest()
    try:
        name = own.__name__.rpartition(".")[2]
        marker = Path(dispatchers[0].stats.cache_path) / f"{name}.sources"
        if marker.exists() and marker.read_text() == stamp:
            return True
        for d in dispatchers:
            d._cache.flush()
        marker.write_text(stamp)
        return True
    except (OSError, AttributeError):  # pragma: no cover - no writable cache directory
        return False
