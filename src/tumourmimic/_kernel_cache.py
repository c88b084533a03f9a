"""The guard against stale compiled kernels in numba's on-disk cache.

numba keys a cached kernel on its own source file only. A kernel that calls or inlines a
kernel of another module, or reads another module's constants (numba freezes globals at
compile time), would keep running the old code from the cache after that other module
changed. Every module that defines cached kernels therefore calls
:func:`guard_kernel_cache` once, after its kernels, naming the modules its kernels use.
When one of them, or one of the modules those depend on in turn, has changed since the
cache was written (modification time and size of the file), the module's cached kernels
are dropped and compile again on first use. A stamp file next to the cache records what
the cache was built against.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from types import ModuleType

from numba.core.dispatcher import Dispatcher

__all__ = ["guard_kernel_cache", "kernel_dependencies"]

_DEPENDENCIES: dict[str, tuple[ModuleType, ...]] = {}


def kernel_dependencies(module_name: str) -> tuple[ModuleType, ...]:
    """Every module the kernels of ``module_name`` depend on, directly or through others."""
    seen: dict[str, ModuleType] = {}
    todo = list(_DEPENDENCIES.get(module_name, ()))
    while todo:
        dep = todo.pop(0)
        if dep.__name__ not in seen:
            seen[dep.__name__] = dep
            todo.extend(_DEPENDENCIES.get(dep.__name__, ()))
    return tuple(seen[name] for name in sorted(seen))


def _stamp(modules: tuple[ModuleType, ...]) -> str:
    parts = []
    for m in modules:
        st = os.stat(m.__file__)  # type: ignore[arg-type]
        parts.append(f"{m.__name__}:{st.st_mtime_ns}:{st.st_size}")
    return ";".join(parts)


def guard_kernel_cache(module_name: str, *dependencies: ModuleType) -> None:
    """Drop the cached kernels of ``module_name`` when a module they use has changed.

    Parameters
    ----------
    module_name : str
        ``__name__`` of the calling kernel module (called at the end of its import).
    *dependencies : module
        The modules whose kernels or constants its kernels use. Their own dependencies
        (declared by their own call) are followed.
    """
    _DEPENDENCIES[module_name] = tuple(dependencies)
    module = sys.modules[module_name]
    caches = []
    for value in vars(module).values():
        if (isinstance(value, Dispatcher)
                and getattr(value.py_func, "__module__", None) == module_name):
            cache = getattr(value, "_cache", None)
            if getattr(cache, "_cache_path", None):
                caches.append(cache)
    if not caches:
        return
    stamp = _stamp(kernel_dependencies(module_name))
    marker = Path(caches[0]._cache_path) / f"{module_name}.kernel-deps"
    try:
        old = marker.read_text(encoding="utf-8")
    except OSError:
        old = None
    if old != stamp:
        for cache in caches:
            cache.flush()
        with contextlib.suppress(OSError):
            marker.write_text(stamp, encoding="utf-8")
