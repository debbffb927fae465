"""The switch for the optional compiled kernels.

With numba installed (``pip install "lmswarm[fast]"``) the hot loops that
``docs/performance.md`` lists run compiled. ``LMSWARM_KERNELS=numpy`` forces the pure-numpy
path, which is always there and tested; ``LMSWARM_KERNELS=numba`` insists on the compiled one.

A kernel is written once, as a plain Python function over numpy arrays and scalars, and
decorated with :func:`njit`; numba is imported and the kernel compiled (and cached on disk) at
its first call, so importing lmswarm stays as fast as without it. A caller chooses per call::

    from lmswarm import _jit

    if _jit.enabled():
        out = _kernel(X, W)  # compiled
    else:
        out = numpy_path(X, W)

and a test can compare both paths in one process by monkeypatching :data:`MODE`.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["MODE", "available", "enabled", "njit"]

F = TypeVar("F", bound=Callable[..., Any])

_MODES = ("auto", "numba", "numpy")
MODE: str = os.environ.get("LMSWARM_KERNELS", "auto").strip().lower() or "auto"
"""``auto`` (compiled where numba is installed), ``numba`` or ``numpy``: ``LMSWARM_KERNELS``."""


@functools.cache
def available() -> bool:
    """True when numba can be imported (the ``fast`` extra is installed)."""
    return importlib.util.find_spec("numba") is not None


def enabled() -> bool:
    """True when the compiled kernels are to be used.

    Raises ``RuntimeError`` (with the fix in one line) when ``LMSWARM_KERNELS`` is not one of
    auto, numba, numpy, or asks for numba where it is not installed.
    """
    if MODE not in _MODES:
        raise RuntimeError(f"LMSWARM_KERNELS={MODE!r}: expected one of {', '.join(_MODES)}")
    if MODE == "numpy":
        return False
    if MODE == "numba" and not available():
        raise RuntimeError(
            'LMSWARM_KERNELS=numba but numba is missing: pip install "lmswarm[fast]"'
        )
    return available()


def njit(f: F) -> F:
    """``numba.njit(cache=True)`` applied at the first call, not at import.

    The returned function calls the compiled kernel; ``.py_func`` is the plain function (what
    the numpy-path tests may call) and ``.dispatcher()`` the numba dispatcher, for a kernel that
    calls another kernel inside compiled code.
    """
    compiled: list[Any] = []

    def dispatcher() -> Any:
        if not compiled:
            import numba

            compiled.append(numba.njit(cache=True, nogil=True)(f))
        return compiled[0]

    @functools.wraps(f)
    def call(*args: Any) -> Any:
        return (compiled[0] if compiled else dispatcher())(*args)

    call.py_func = f  # type: ignore[attr-defined]
    call.dispatcher = dispatcher  # type: ignore[attr-defined]
    return call  # type: ignore[return-value]
