"""CasADi functions compiled to C once, cached on disk, evaluated on batches.

:func:`build_function` makes a symbolic CasADi ``Function`` (dense outputs). A
:class:`BatchedFunction` compiles a function (:func:`compile_function`: CasADi's C code generator,
then the machine's C compiler) and calls it with numpy arrays whose leading axis is the batch,
``(B, n)``, returning outputs shaped ``(B, *shape)``; one input ``(n,)`` gives outputs without the
batch axis. A batch is one ``Function.map(B)`` call, never a Python loop over its elements; a function made
with ``threaded=True`` splits its batches over threads (a call's ``threads``, default :func:`thread_count`).

The compiled library is kept in the cache folder (``kinematics.cache``) under a name made from a
hash of its C source, the compiler flags, the CasADi version and the machine type: a second run
loads it instead of compiling, and a changed expression gets a new library. A library that does
not load is built again; an unwritable cache folder falls back to a private temporary one.
Without a C compiler, functions run in CasADi's virtual machine (slower; a warning says so).
"""

from __future__ import annotations

import hashlib
import os
import platform
import re
import shutil
import subprocess
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from kinematics.cache import cache_directory

COMPILER_FLAGS = ("-O2", "-shared", "-fPIC")


@lru_cache(maxsize=1)
def compiler() -> str | None:
    """The C compiler used for CasADi's generated code ($CC, else cc or gcc), or None."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


def thread_count() -> int:
    """The CPUs this process may use: what a threaded batch is split over unless told otherwise."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def function_name(text: str) -> str:
    """``text`` as a CasADi function name: every character but letters, digits and ``_`` becomes ``_``
    (a name made from a number such as an arc parameter 6.2 or 4e-300 would be refused)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", text)


def build_function(
    name: str, inputs: list[ca.SX], outputs: list[ca.SX], input_names: list[str], output_names: list[str]
) -> ca.Function:
    """A symbolic CasADi ``Function`` with dense outputs (compiled when wrapped in :class:`BatchedFunction`)."""
    return ca.Function(function_name(name), inputs, [ca.densify(output) for output in outputs], input_names, output_names)


def _library_name(function: ca.Function) -> tuple[str, str]:
    """The cache file name of ``function`` and its C source."""
    generator = ca.CodeGenerator(f"{function.name()}.c")
    generator.add(function)
    source = generator.dump()
    version = str(getattr(ca, "__version__", ""))
    key = hashlib.sha256("\n".join([source, *COMPILER_FLAGS, version, platform.machine()]).encode()).hexdigest()[:24]
    return f"{function.name()}-{key}.so", source


def _fallback_directory() -> Path:
    """A private temporary folder, for when the cache folder cannot be written."""
    return Path(tempfile.gettempdir()) / f"ctxreward-cache-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


def _compile(source: str, library: Path, cc: str) -> None:
    """Compile C ``source`` with ``cc`` into the shared ``library``; the file appears complete or not at all."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=library.parent, prefix=".build-") as build:
        c_file, output = Path(build) / "function.c", Path(build) / library.name
        c_file.write_text(source)
        result = subprocess.run([cc, *COMPILER_FLAGS, str(c_file), "-o", str(output), "-lm"],
                                capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"compiling {library.stem} failed: {result.stderr.strip()[:500]}")
        os.replace(output, library)  # atomic: concurrent processes never load half a file


def compile_function(function: ca.Function) -> ca.Function:
    """``function`` compiled to C and loaded back (from the disk cache when it was compiled before)."""
    cc = compiler()
    if cc is None:
        warnings.warn("no C compiler found (set CC): kinematics run in CasADi's virtual machine (slower)")
        return function
    name, source = _library_name(function)
    library = cache_directory() / name
    if library.exists():
        try:
            return ca.external(function.name(), str(library))
        except RuntimeError:  # damaged, or built elsewhere: build it again below
            pass
    try:
        try:
            _compile(source, library, cc)
        except OSError:  # the cache folder cannot be written: compile into a private temporary one
            library = _fallback_directory() / name
            _compile(source, library, cc)
    except (OSError, RuntimeError) as error:
        warnings.warn(f"{error}; {function.name()} runs in CasADi's virtual machine (slower)")
        return function
    return ca.external(function.name(), str(library))


class BatchedFunction:
    """Evaluate a CasADi function, compiled, on one input ``(n,)`` or a batch ``(B, n)`` of inputs.

    Inputs after the first may be given once (broadcast to the batch) or per element. Arguments
    and results are passed to CasADi as raw numpy buffers (``Function.buffer``): no DM is built.
    """

    def __init__(self, function: ca.Function, compile: bool = True, threaded: bool = False):
        self.function = compile_function(function) if compile else function
        # Split a batch over threads only where an element is heavy (a whole rollout): for one
        # configuration's kinematics the threads' overhead outweighs the work.
        self.threaded = threaded
        self._evaluators: dict[tuple[int, int], tuple] = {}
        self.input_sizes = [function.nnz_in(i) for i in range(function.n_in())]
        self.output_shapes = [
            (function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())
        ]

    def _evaluator(self, batch: int, threads: int | None) -> tuple:
        threads = min(threads or thread_count(), batch) if self.threaded else 1
        if (batch, threads) not in self._evaluators:
            if batch == 1:
                mapped = self.function
            elif threads > 1:
                mapped = self.function.map(batch, "thread", threads)
            else:
                mapped = self.function.map(batch)
            self._evaluators[batch, threads] = (mapped, *mapped.buffer())
        return self._evaluators[batch, threads]

    def __call__(self, *inputs: np.ndarray | float, threads: int | None = None) -> list[np.ndarray]:
        """Outputs for the inputs; a threaded function splits the batch over ``threads`` (default: every CPU)."""
        first = np.asarray(inputs[0], dtype=float)
        single = first.ndim == 1
        batch = 1 if single else first.shape[0]
        _, buffer, evaluate = self._evaluator(batch, threads)
        # A (n, B) column-major CasADi matrix is a C-ordered numpy (B, n) array.
        arguments = [
            np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float).reshape(-1, size), (batch, size)))
            if size else np.zeros((batch, 0))  # an empty input (no obstacles, say)
            for value, size in zip(inputs, self.input_sizes)
        ]
        results = [np.empty((batch, cols, rows)) for rows, cols in self.output_shapes]
        for i, argument in enumerate(arguments):
            buffer.set_arg(i, memoryview(argument))  # type: ignore[arg-type]  # numpy arrays are buffers
        for i, result in enumerate(results):
            buffer.set_res(i, memoryview(result))  # type: ignore[arg-type]
        evaluate()
        outputs = []
        for (rows, cols), result in zip(self.output_shapes, results):
            array = result[:, 0, :] if cols == 1 else result.transpose(0, 2, 1)
            outputs.append(array[0] if single else array)
        return outputs
