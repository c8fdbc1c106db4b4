"""Straight-line kernels generated for one structure of equations, compiled by numba, cached on disk.

The simulator's inner loop runs over lanes (scenarios) with every state of a lane held in a scalar,
so that LLVM vectorises the loop across scenarios with all intermediate values in registers. Such
code is specialised to the dimensions and the sparsity pattern of the gain matrices, so it is
generated: :class:`Packed` gathers the matrices into one parameter vector (values are passed at run
time, only the pattern of nonzero entries is baked into the source) and :func:`compile_source`
writes the source to a cache folder and imports it, where numba's ``cache=True`` keeps the machine
code between processes. The folder is ``$VADAPT_KERNEL_CACHE`` or ``~/.cache/vadapt/kernels``.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np
from numba.core import types
from numba.extending import intrinsic

from vadapt.models.validation import Array


class Packed:
    """Matrices packed into one float vector; :meth:`ref` names an entry in generated source."""

    def __init__(self, name: str = "par") -> None:
        self.name = name
        self._chunks: list[Array] = []
        self._size = 0
        self._where: dict[str, tuple[int, tuple[int, ...], Array]] = {}

    def add(self, key: str, value: Array) -> None:
        """Append ``value`` (any shape) under ``key``."""
        a = np.ascontiguousarray(value, dtype=float)
        self._where[key] = (self._size, a.shape, a != 0.0)
        self._chunks.append(a.ravel())
        self._size += a.size

    def ref(self, key: str, *index: int) -> str | None:
        """``par[k]`` for entry ``index`` of ``key``, or None when the entry is structurally zero."""
        off, shape, nonzero = self._where[key]
        if not nonzero[index]:
            return None
        return f"{self.name}[{off + int(np.ravel_multi_index(index, shape))}]"

    def get(self, key: str, *index: int) -> str:
        """``par[k]`` for entry ``index`` of ``key``, whether zero or not."""
        off, shape, _ = self._where[key]
        return f"{self.name}[{off + int(np.ravel_multi_index(index, shape))}]"

    @property
    def values(self) -> Array:
        """The packed vector."""
        return np.concatenate(self._chunks) if self._chunks else np.zeros(0)


def dot(terms: list[tuple[str | None, str]]) -> str:
    """``a1*b1 + a2*b2 + ...`` of the pairs whose coefficient is not structurally zero."""
    kept = [f"{a}*{b}" for a, b in terms if a is not None]
    return " + ".join(kept) if kept else "0.0"


def pairwise_sum(terms: list[str]) -> str:
    """``terms`` summed as a balanced tree: a chain of log2(len) additions, not len."""
    while len(terms) > 1:
        terms = [f"({a} + {b})" for a, b in zip(terms[::2], terms[1::2], strict=False)] + terms[len(terms) // 2 * 2 :]
    return terms[0] if terms else "0.0"


@intrinsic
def wide_kernel(typingctx):
    """Called first in a generated kernel: sets two LLVM attributes of the function it is in.

    ``prefer-vector-width=512``: LLVM's default for x86 server cores is 256-bit vectors even where
    AVX-512 is present; the step, wide and free of dependencies across lanes, runs about 1.25x
    faster with 512-bit ones (8 lanes per instruction). Without AVX-512 the attribute does nothing.
    ``alignstack(64)``: a step holds more values than there are vector registers, so LLVM spills
    vectors to the stack; on a stack aligned only to 16 bytes (the ABI) some of those slots
    straddle cache lines, and which depends on where the thread's stack starts: the same kernel
    ran at two speeds, 1.3x apart, from one process to the next. Aligned, the spills are aligned
    moves.
    """

    def lower(context, builder, sig, args):
        attrs = builder.function.attributes
        attrs.alignstack = 64
        # llvmlite's AttributeSet.add accepts only the attribute names it knows, and this string
        # attribute is not one; the set is written out verbatim (checked with llvmlite 0.50)
        set.add(attrs, '"prefer-vector-width"="512"')
        return context.get_dummy_value()

    return types.none(), lower


def cache_dir() -> Path:
    """The folder generated kernels (and numba's cache of them) live in."""
    env = os.environ.get("VADAPT_KERNEL_CACHE")
    base = Path(env) if env else Path.home() / ".cache" / "vadapt" / "kernels"
    try:
        base.mkdir(parents=True, exist_ok=True)
        probe = base / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError:  # read-only home: compile in a private temporary folder instead
        base = Path(tempfile.gettempdir()) / f"vadapt-kernels-{os.getuid()}"
        base.mkdir(parents=True, exist_ok=True)
    return base


_LOADED: dict[tuple[str, str], ModuleType] = {}  # per process, by generated source


def _python(fn: object) -> object:
    """The Python function behind a numba dispatcher or intrinsic (``_defn``: numba's name)."""
    return getattr(fn, "py_func", None) or fn._defn


def compile_source(prefix: str, source: str, depends: tuple = ()) -> ModuleType:
    """Import generated ``source`` as a module (written once to the cache folder, by content hash).

    ``depends`` are the compiled functions the source calls: their source goes into the hash (as a
    comment in the module), since numba's cache does not notice when a callee changes.
    """
    if (prefix, source) in _LOADED:
        return _LOADED[prefix, source]
    stamp = hashlib.sha256("".join(inspect.getsource(_python(f)) for f in depends).encode()).hexdigest()
    text = f"{source}\n# depends on {stamp}\n"
    name = f"_vadapt_{prefix}_{hashlib.sha256(text.encode()).hexdigest()[:20]}"
    path = cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)  # atomic: concurrent processes never see half a file
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[prefix, source] = module
    return module
