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

import collections
import functools
import hashlib
import heapq
import importlib.util
import inspect
import logging
import os
import platform
import re
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

import filelock
import llvmlite
import llvmlite.binding as ll
import numpy as np
from llvmlite import ir as llvm_ir
from numba.core import config as numba_config
from numba.core import types
from numba.core.codegen import get_host_cpu_features
from numba.extending import intrinsic

from vadapt.models.validation import Array

log = logging.getLogger("vadapt")
LONG_SOURCE = 1500  # generated lines above which compiling is announced on stderr (several seconds)


class Packed:
    """Matrices packed into one float vector; :meth:`ref` names an entry in generated source.

    With ``literals``, the source names every entry by its value instead of as ``par[k]``
    (``repr`` of the float, which reads back as the same double): the kernel is then specialised
    to the values, and a new value compiles again. Without (the default), one compiled kernel
    serves every value with the same pattern.
    """

    def __init__(self, name: str = "par", literals: bool = False) -> None:
        self.name, self.literals = name, bool(literals)
        self._chunks: list[Array] = []
        self._size = 0
        self._where: dict[str, tuple[int, tuple[int, ...], Array]] = {}
        self._chunk_of: dict[str, int] = {}

    def add(self, key: str, value: Array) -> None:
        """Append ``value`` (any shape) under ``key``."""
        a = np.ascontiguousarray(value, dtype=float)
        self._where[key] = (self._size, a.shape, a != 0.0)
        self._chunk_of[key] = len(self._chunks)
        self._chunks.append(a.ravel())
        self._size += a.size

    def ref(self, key: str, *index: int) -> str | None:
        """``par[k]`` (or its value, see ``literals``) for entry ``index`` of ``key``, or None when
        the entry is structurally zero."""
        nonzero = self._where[key][2]
        if not nonzero[index]:
            return None
        return self.get(key, *index)

    def get(self, key: str, *index: int) -> str:
        """``par[k]`` (or its value, see ``literals``) for entry ``index`` of ``key``, whether zero or not."""
        off, shape, _ = self._where[key]
        k = off + int(np.ravel_multi_index(index, shape))
        if self.literals:
            return literal(self._chunks[self._chunk_of[key]][k - off])
        return f"{self.name}[{k}]"

    @property
    def values(self) -> Array:
        """The packed vector."""
        return np.concatenate(self._chunks) if self._chunks else np.zeros(0)


def literal(value: float) -> str:
    """``value`` as source that reads back as the same double: ``repr`` (shortest round trip),
    in parentheses when negative; infinities as ``np.inf`` (the module must import numpy as np)."""
    v = float(value)
    if np.isnan(v):
        raise ValueError("literal: a gain is NaN")
    text = ("np.inf" if v > 0 else "-np.inf") if np.isinf(v) else repr(v)
    return f"({text})" if text.startswith("-") else text


def dot(terms: list[tuple[str | None, str]]) -> str:
    """``a1*b1 + a2*b2 + ...`` of the pairs whose coefficient is not structurally zero (a factor
    ``1.0`` left out: ``x*1.0`` is ``x``)."""
    kept = [a if b == "1.0" else f"{a}*{b}" for a, b in terms if a is not None]
    return " + ".join(kept) if kept else "0.0"


def plus(*parts: str | None) -> str:
    """``a + b + ...`` of the parts that are not structurally zero (None or ``"0.0"``).

    Compiled code keeps an explicit ``x + 0.0`` (it turns ``-0.0`` into ``0.0``, so LLVM may not
    drop it without fast-math flags): the generated source leaves such terms out."""
    kept = [t for t in parts if t is not None and t != "0.0"]
    return " + ".join(kept) if kept else "0.0"


def pairwise_sum(terms: list[str]) -> str:
    """``terms`` summed as a balanced tree: a chain of log2(len) additions, not len."""
    while len(terms) > 1:
        terms = [f"({a} + {b})" for a, b in zip(terms[::2], terms[1::2], strict=False)] + terms[len(terms) // 2 * 2 :]
    return terms[0] if terms else "0.0"


_TOKEN = re.compile(r"\b[A-Za-z_]\w*\[\d+(?: \+ b)?\]|\b[A-Za-z_]\w*\b")


def schedule(lines: list[str], memory: str = "buf") -> list[str]:
    """Straight-line statements ``name = expression`` reordered so that LLVM spills fewer values.

    LLVM emits the instructions of a long block close to the order of its source (x86 schedules
    the selection DAG in source order; the machine scheduler then moves instructions only
    locally), and a value live across many statements is spilled to the stack and read back. This
    is a greedy list schedule: of the statements whose operands are computed, it takes the one
    that ends the most values (it is their last reader) less the one it starts, the earliest in
    ``lines`` among equals; so stores and sums follow soon after the values they take. (It is a
    heuristic, measured on the compiled step: docs/performance.md.) A name assigned more than
    once gets a new name for each later assignment, which its later readers read. Loads and
    stores of a cell ``memory[k + b]`` or ``memory[k]`` keep their order; ``par[k]`` and names
    not assigned in ``lines`` are inputs. Every statement computes what it computed before, from
    the same values, so the results are bitwise the same.
    """
    n = len(lines)
    names: dict[str, str] = {}  # source name -> current (renamed) name
    defined_at: dict[str, int] = {}
    stored_at: dict[str, int] = {}  # memory cell -> statement that last stored it
    loads_since: dict[str, list[int]] = {}  # memory cell -> statements that read it since
    deps: list[set[int]] = [set() for _ in range(n)]
    uses: list[list[str]] = []
    text: list[tuple[str, str]] = []
    cell = f"{memory}["
    for i, line in enumerate(lines):
        lhs, rhs = line.split(" = ", 1)
        used = []
        dep = deps[i]
        tokens = _TOKEN.findall(rhs)
        for t in tokens:
            if t.startswith(cell):
                if t in stored_at:
                    dep.add(stored_at[t])
                loads_since.setdefault(t, []).append(i)
            elif t in names:
                used.append(names[t])
                dep.add(defined_at[names[t]])
        if any(t in names and names[t] != t for t in tokens):  # reads a renamed value
            rhs = _TOKEN.sub(lambda mt: names.get(mt[0], mt[0]), rhs)
        if lhs.startswith(cell):
            dep.update(j for j in loads_since.pop(lhs, []) if j != i)
            if lhs in stored_at:
                dep.add(stored_at[lhs])
            stored_at[lhs] = i
        else:
            new = lhs if lhs not in names else f"{lhs}_{i}"
            names[lhs] = new
            defined_at[new] = i
            lhs = new
        uses.append(used)
        text.append((lhs, rhs))
    counts = [collections.Counter(used) for used in uses]
    users: collections.Counter[str] = collections.Counter()  # statements not yet placed that read a value
    readers: dict[str, list[int]] = {}
    most: dict[str, int] = {}  # the most times one statement reads a value
    for i, c in enumerate(counts):
        users.update(c)
        for u, k in c.items():
            readers.setdefault(u, []).append(i)
            most[u] = max(most.get(u, 0), k)
    succ: list[list[int]] = [[] for _ in range(n)]
    waiting = [len(d) for d in deps]
    for i, d in enumerate(deps):
        for j in d:
            succ[j].append(i)
    starts = [1 if users[lhs] else 0 for lhs, _ in text]  # 1: the statement starts a value read later

    def score(i: int) -> int:  # values it ends less the one it starts
        return sum(1 for u, c in counts[i].items() if users[u] == c) - starts[i]

    current = [score(i) for i in range(n)]
    heap = [(-current[i], i) for i in range(n) if not waiting[i]]
    heapq.heapify(heap)
    placed = [False] * n
    order = []
    while heap:
        neg, i = heapq.heappop(heap)
        if placed[i] or -neg != current[i]:
            continue
        placed[i] = True
        order.append(i)
        for u, c in counts[i].items():
            users[u] -= c
            if 0 < users[u] <= most[u]:  # a reader may now be the last one
                for j in readers[u]:
                    if not placed[j] and not waiting[j] and counts[j][u] == users[u]:
                        current[j] = score(j)
                        heapq.heappush(heap, (-current[j], j))
        for j in succ[i]:
            waiting[j] -= 1
            if not waiting[j]:
                current[j] = score(j)
                heapq.heappush(heap, (-current[j], j))
    assert len(order) == n, "schedule: a cycle among the statements"
    return [f"{text[i][0]} = {text[i][1]}" for i in order]


def needed(lines: list[str], memory: str = "buf") -> list[str]:
    """The statements of straight-line ``lines`` (``name = expression``) that the stores to
    ``memory[...]`` among them read, directly or through other statements, in their order."""
    wanted: set[str] = set()
    kept = []
    for line in reversed(lines):
        lhs, rhs = line.split(" = ", 1)
        if lhs.startswith(f"{memory}[") or lhs in wanted:
            wanted.discard(lhs)
            wanted.update(t for t in _TOKEN.findall(rhs) if "[" not in t)
            kept.append(line)
    return kept[::-1]


# x86 CPU names (LLVM's) with AVX-512; a NUMBA_CPU_NAME not among them is given the host's
# features less AVX-512 (numba otherwise keeps every host feature, whatever the name says)
_AVX512_CPUS = ("skylake-avx512", "cascadelake", "cooperlake", "cannonlake", "icelake", "tigerlake",
                "rocketlake", "sapphirerapids", "emeraldrapids", "graniterapids", "diamondrapids", "knl", "knm",
                "znver4", "znver5", "x86-64-v4")  # fmt: skip


def _named_cpu_features() -> None:
    """Make ``NUMBA_CPU_NAME=haswell`` (say) compile for that CPU's vector units on a newer host.

    numba takes the CPU name from ``NUMBA_CPU_NAME`` but, unless ``NUMBA_CPU_FEATURES`` is set
    too, the host's features: on an AVX-512 machine ``haswell`` would still get 512-bit vectors.
    Where the name is an x86 CPU without AVX-512, set ``NUMBA_CPU_FEATURES`` to the host's features
    with the AVX-512 ones turned off (in the environment, so numba's config reloads and worker
    processes see it). Runs once, when this module is imported, before anything is compiled.
    """
    name = os.environ.get("NUMBA_CPU_NAME", "").strip().lower()
    if not name or name == "generic" or "NUMBA_CPU_FEATURES" in os.environ:
        return
    if platform.machine().lower() not in ("x86_64", "amd64") or name.startswith(_AVX512_CPUS):
        return
    features = host_features()
    if "avx512f" not in features:
        return
    kept = [f"-{f}" if "avx512" in f or f.startswith("avx10") else f"+{f}" for f in sorted(features)]
    os.environ["NUMBA_CPU_FEATURES"] = ",".join(kept)
    numba_config.CPU_FEATURES = os.environ["NUMBA_CPU_FEATURES"]
    log.info("NUMBA_CPU_NAME=%s: compiling without AVX-512 (NUMBA_CPU_FEATURES set from the host's)", name)


def host_features() -> frozenset[str]:
    """The host CPU's features as LLVM names them (``avx2``, ``avx512f``, ``neon``, ...)."""
    try:
        flat = get_host_cpu_features()
    except Exception:  # pragma: no cover - LLVM without host detection
        return frozenset()
    return frozenset(f[1:] for f in flat.split(",") if f.startswith("+"))


@dataclass(frozen=True)
class VectorTarget:
    """The vector unit the kernels are compiled for: instruction set, register width, lanes.

    ``lanes`` is the number of scenarios one generated step integrates together (one SIMD lane
    each): one 512-bit vector of doubles on AVX-512; on 256-bit AVX2 and on 128-bit NEON/SSE,
    two vectors (measured for AVX2: see docs/performance.md).
    """

    cpu: str
    isa: str
    width: int
    lanes: int
    #: whether arithmetic takes a scalar from memory broadcast to every lane (AVX-512's embedded
    #: broadcast): the generated step then reads each gain where it is used
    broadcast_operands: bool = False

    def describe(self) -> str:
        """One line: CPU, instruction set, vector width, lanes."""
        return f"{self.cpu}, {self.isa} ({self.width}-bit vectors), {self.lanes} scenarios per kernel step"


# (instruction set, vector width in bits, lanes, broadcast memory operands)
_TARGETS = {"avx512": ("AVX-512", 512, 8, True), "avx2": ("AVX2", 256, 8, False), "neon": ("NEON", 128, 4, False),
            "sse": ("SSE2", 128, 4, False)}  # fmt: skip


@functools.cache
def vector_target() -> VectorTarget:
    """The :class:`VectorTarget` of the CPU numba compiles for (``NUMBA_CPU_NAME`` and
    ``NUMBA_CPU_FEATURES`` if set, else the host)."""
    cpu = numba_config.CPU_NAME or ll.get_host_cpu_name()
    if numba_config.CPU_FEATURES is not None:
        features = frozenset(f[1:] for f in numba_config.CPU_FEATURES.split(",") if f.startswith("+"))
    else:
        features = host_features()
    arch = platform.machine().lower()
    if "avx512f" in features:
        key = "avx512"
    elif "avx2" in features or "avx" in features:
        key = "avx2"
    elif arch in ("arm64", "aarch64") or "neon" in features:
        key = "neon"
    else:
        key = "sse"
    return VectorTarget(cpu, *_TARGETS[key])


@functools.cache
def _width_attribute_works() -> bool:
    """Whether llvmlite still writes the ``prefer-vector-width`` string attribute into the IR.

    llvmlite's ``AttributeSet.add`` accepts only the attribute names it knows, so
    :func:`wide_kernel` adds this one to the set directly (checked with llvmlite 0.50). Probed
    once on a throw-away function, through the same path and LLVM's parser: if a later llvmlite
    refuses it, kernels are compiled without it (slower on AVX-512, never wrong) and one line
    says so.
    """
    try:
        from llvmlite import ir

        mod = ir.Module()
        fn = ir.Function(mod, ir.FunctionType(ir.VoidType(), []), "probe")
        ir.IRBuilder(fn.append_basic_block()).ret_void()
        set.add(fn.attributes, _width_attribute(512))
        return _width_attribute(512) in str(ll.parse_assembly(str(mod)))
    except Exception as exc:  # any failure of the internals: the slower kernel, not an error
        log.warning("vadapt: this llvmlite (%s) refuses the vector-width attribute (%s: %s); kernels are "
                    "compiled with LLVM's default width, slower on AVX-512", llvmlite.__version__,
                    type(exc).__name__, exc)  # fmt: skip
        return False


def _width_attribute(width: int) -> str:
    return f'"prefer-vector-width"="{width}"'


# the data pointer of an array argument in numba's lowering: member 4 of its array model (internals)
_ARRAY_DATA = re.compile(r"arg\.\w+\.4")


@functools.cache
def array_noalias_works() -> bool:
    """Whether :func:`wide_kernel` marks the data of a kernel's array arguments ``noalias``.

    It finds them by numba's names for the members of an array argument (internals, checked with
    numba 0.68). The AVX-512 step reads each gain where it uses it
    (:attr:`VectorTarget.broadcast_operands`), which LLVM vectorises only with ``noalias``: without
    it that step is about 4x slower. Probed once per numba and llvmlite version on a throw-away
    function (the answer is kept in :func:`cache_dir`); if a later numba names the members
    otherwise, the step reads each gain once instead (the earlier, slower AVX-512 step, the same
    results) and one line says so, never an error.
    """
    import numba

    refused = (f"this numba ({numba.__version__}) does not let vadapt mark the kernel's arrays noalias; the "
               "AVX-512 step reads each gain once instead (slower, the same results)")  # fmt: skip
    return probed("noalias", _noalias_probe, refused)


def _noalias_probe() -> bool:
    import numba

    @numba.njit
    def probe(a, b):
        wide_kernel(128)
        b[0] = a[0]

    probe(np.zeros(1), np.zeros(1))
    ir = next(iter(probe.inspect_llvm().values()))
    return all(re.search(rf'noalias[^%]*%"?arg\.{name}\.4\b', ir) for name in ("a", "b"))


def probed(name: str, probe: Callable[[], bool], refused: str) -> bool:
    """``probe()``, a check of numba or llvmlite internals, answered once per numba and llvmlite
    version: the answer is kept in :func:`cache_dir` (a file ``.<name>-numba-<v>-llvmlite-<v>``).
    Where it is no, one warning line says ``refused`` (what vadapt does instead); a probe that
    raises is a no in this process only (not kept: it may have been a passing failure, a
    MemoryError, and the next process probes again).

    The file is written whole (a temporary file, renamed) and read back only as ``0`` or ``1``
    (anything else: probed again). Written in place, a process reading it while another wrote it
    could take the empty file for "no", choose the other kernel source (another generated module)
    and compile it, where processes sharing a cache folder should compile one kernel between them.
    """
    import numba

    marker = cache_dir() / f".{name}-numba-{numba.__version__}-llvmlite-{llvmlite.__version__}"
    try:
        text = marker.read_text()
        if text in ("0", "1"):
            return text == "1"
    except OSError:
        pass
    try:
        ok = bool(probe())
    except Exception as exc:  # any failure of the internals: the slower way, never an error
        log.warning("vadapt: %s (%s: %s)", refused, type(exc).__name__, exc)
        return False
    if not ok:
        log.warning("vadapt: %s", refused)
    tmp = marker.with_name(f"{marker.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text("1" if ok else "0")
        os.replace(tmp, marker)
    except OSError:
        pass
    return ok


@intrinsic(prefer_literal=True)
def wide_kernel(typingctx, width):
    """``wide_kernel(W)``, called first in a generated kernel: sets LLVM attributes of it.

    ``prefer-vector-width=W`` (a literal int, :attr:`VectorTarget.width`): LLVM's default for x86
    server cores is 256-bit vectors even where AVX-512 is present; the step, wide and free of
    dependencies across lanes, runs about 1.25x faster with 512-bit ones (8 lanes per
    instruction). Guarded by :func:`_width_attribute_works`.
    ``alignstack(64)``: a step holds more values than there are vector registers, so LLVM spills
    vectors to the stack; on a stack aligned only to 16 bytes (the ABI) some of those slots
    straddle cache lines, and which depends on where the thread's stack starts: the same kernel
    ran at two speeds, 1.3x apart, from one process to the next. Aligned, the spills are aligned
    moves.
    ``noalias`` on the data of every array argument: the kernel's arrays never overlap (the
    caller's contract). LLVM then vectorises the lane loop with the loads of ``par`` inside it,
    without run-time alias checks, so the step may read a gain where it uses it (see
    :func:`vadapt.sim.kernel.step_source`).
    ``noinline``: a caller (the batch driver, the JSBSim flight step) calls the kernel compiled on
    its own, the one every process loads first (:data:`vadapt.sim.kernel.STEP_SIGNATURE`), never
    a copy inlined into the caller and optimised again with it, with other fused multiply-adds.
    """
    if not isinstance(width, types.IntegerLiteral):
        return None
    bits = int(width.literal_value)

    def lower(context, builder, sig, args):
        attrs = builder.function.attributes
        attrs.alignstack = 64
        # llvmlite writes alignstack only when the set holds something else; numba's functions
        # report errors by return code, never by unwinding
        attrs.add("nounwind")
        attrs.add("noinline")
        if _width_attribute_works():
            set.add(attrs, _width_attribute(bits))
        for arg in builder.function.args:  # an array's data: member 4 of numba's array model
            if _ARRAY_DATA.fullmatch(arg.name) and isinstance(arg.type, llvm_ir.PointerType):
                arg.add_attribute("noalias")
        return context.get_dummy_value()

    return types.none(width), lower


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


def fingerprint(*parts: object) -> str:
    """SHA-256 of ``parts``, walking dataclasses (every field), tuples, lists, dicts and arrays
    (dtype, shape and bytes): a memo key that holds everything a generator could read of them."""
    h = hashlib.sha256()

    def feed(x: object) -> None:
        if is_dataclass(x) and not isinstance(x, type):
            h.update(f"<{type(x).__qualname__}".encode())
            for f in fields(x):
                h.update(f.name.encode())
                feed(getattr(x, f.name))
            h.update(b">")
        elif isinstance(x, np.ndarray):
            h.update(f"<a{x.dtype.str}{x.shape}".encode())
            h.update(np.ascontiguousarray(x).tobytes())
        elif isinstance(x, list | tuple):
            h.update(b"(")
            for v in x:
                feed(v)
            h.update(b")")
        elif isinstance(x, dict):
            h.update(b"{")
            for k in sorted(x, key=repr):
                feed(k)
                feed(x[k])
            h.update(b"}")
        elif x is None or isinstance(x, bool | int | float | complex | str | bytes | np.generic):
            h.update(f"<{type(x).__name__}:{x!r}>".encode())
        else:
            raise TypeError(f"fingerprint: cannot key on a {type(x).__name__}")

    for part in parts:
        feed(part)
    return h.hexdigest()


_LOADED: dict[tuple[str, str, str], Entry] = {}  # per process, by generated source and entry


def _python(fn: object) -> object:
    """The Python function behind a numba dispatcher or intrinsic (``_defn``: numba's name; where
    a numba upgrade renames it, the source of the module that defines ``fn``)."""
    inner = getattr(fn, "py_func", None) or getattr(fn, "_defn", None)
    return inner if inner is not None else sys.modules[fn.__module__]


def count(k: int, noun: str) -> str:
    """``"1 lane"``, ``"8 lanes"``: for the first-compile line."""
    return f"{k} {noun}{'' if k == 1 else 's'}"


class Entry:
    """The entry point of a generated module (a numba dispatcher, as :attr:`dispatcher`), called as it.

    Its first call compiles the machine code for the arguments' types, or loads it from numba's
    cache, while holding the module's lock (the file ``lock``, see :func:`compile_source`), then
    runs without the lock: processes that share the cache folder (Dask workers, test workers,
    several ``vadapt`` runs) and need the same kernel compile it once, the others wait for it and
    load it from the cache. A pickled copy compiles without the lock (its process may not see
    this cache folder).
    """

    __slots__ = ("dispatcher", "lock")

    def __init__(self, dispatcher, lock: str | None) -> None:
        self.dispatcher, self.lock = dispatcher, lock

    def __call__(self, *args):
        if self.lock is not None:
            disp = self.dispatcher
            with module_lock(self.lock):
                disp.compile(tuple(disp.typeof_pyval(a) for a in args))
            self.lock = None
        return self.dispatcher(*args)

    def __reduce__(self):
        return Entry, (self.dispatcher, None)


@contextmanager
def module_lock(lock: str) -> Iterator[None]:
    """Hold the inter-process lock file ``lock`` of a generated module (:func:`compile_source`).

    Where another process holds it, one line says that this one waits for it (a compile may take
    minutes). The lock only spares a second compile: the files themselves are written whole
    (temporary file, then rename), so where it cannot be taken (a lock file of another user in a
    shared cache folder, a file system without locks) the work goes on without it.
    """
    fl = filelock.FileLock(lock, mode=0o666)  # any user of a shared cache folder may take it
    try:
        try:
            fl.acquire(timeout=0)
        except filelock.Timeout:
            from vadapt.progress import message

            message(
                f"waiting for another process compiling the kernel {Path(lock).stem} (it is then loaded from the cache)"
            )
            fl.acquire()
        held = True
    except (OSError, NotImplementedError):
        held = False
    try:
        yield
    finally:
        if held:
            fl.release()


def compile_source(prefix: str, source: str, depends: tuple = (), what: str = "", *, entry: str,
                   cost: str = "a few seconds") -> Entry:  # fmt: skip
    """The function ``entry`` of generated ``source`` imported as a module (written once to the cache
    folder, by content hash), as an :class:`Entry`.

    ``depends`` are the compiled functions the source calls: their source goes into the hash (as a
    comment in the module), since numba's cache does not notice when a callee changes. ``what``
    names the structure compiled in the first-compile line (its dimensions, lanes, saturation),
    so two kernels of one run print two different lines, and ``cost`` what that compile costs.

    Writing the file, importing it (which compiles, or loads from numba's cache, any function the
    source declares with an explicit signature) and the entry's first compile happen under an
    inter-process lock per module (a file ``<module>.lock`` next to it): of several processes
    starting from an empty cache, one compiles and the others load what it cached, and none
    reads a file another is writing (the source is written to a temporary file, then renamed;
    numba writes its cache files the same way).
    """
    if (prefix, source, entry) in _LOADED:
        return _LOADED[prefix, source, entry]
    stamp = hashlib.sha256("".join(inspect.getsource(_python(f)) for f in depends).encode()).hexdigest()
    text = f"{source}\n# depends on {stamp}\n"
    name = f"_vadapt_{prefix}_{hashlib.sha256(text.encode()).hexdigest()[:20]}"
    path = cache_dir() / f"{name}.py"
    lock = str(path.with_suffix(".lock"))
    with module_lock(lock):
        if not path.exists() or path.read_text() != text:
            lines = text.count("\n")
            of = f" ({what})" if what else ""
            if lines > LONG_SOURCE:  # compiling takes seconds to minutes: say so, once per structure
                print(f"vadapt: compiling a {prefix} kernel of {lines} generated lines for this model structure{of} "
                      f"(once; cached in {cache_dir()})", file=sys.stderr, flush=True)  # fmt: skip
            else:
                from vadapt.progress import message

                message(f"compiling the {prefix} kernel{of} with numba (first use, {cost}; cached in {path.parent} "
                        "for later runs)")  # fmt: skip
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(text)
            os.replace(tmp, path)  # atomic: a process never sees half a file
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    _LOADED[prefix, source, entry] = out = Entry(getattr(module, entry), lock)
    return out


_named_cpu_features()
