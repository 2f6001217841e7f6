"""CasADi functions built once, compiled with the machine's C compiler, evaluated on batches.

A :class:`BatchedFunction` wraps a CasADi ``Function`` whose inputs are column vectors. It is
called with numpy arrays whose leading axis is the batch, ``(B, n)``, and returns outputs shaped
``(B, *shape)``; one configuration ``(n,)`` gives outputs without the batch axis. The batch is
evaluated in one ``Function.map(B)`` call, never a Python loop over its elements.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from functools import lru_cache

import casadi as ca
import numpy as np

_JIT_DIRECTORY: str | None = None


def _jit_directory() -> str:
    """Scratch folder for CasADi's generated C files (CasADi removes each file itself)."""
    global _JIT_DIRECTORY
    if _JIT_DIRECTORY is None:
        _JIT_DIRECTORY = os.path.join(tempfile.gettempdir(), f"ctxreward-jit-{os.getuid()}")
        os.makedirs(_JIT_DIRECTORY, exist_ok=True)
    return _JIT_DIRECTORY


@lru_cache(maxsize=1)
def jit_available() -> bool:
    """True when CasADi can compile a function with the system C compiler (gcc)."""
    x = ca.SX.sym("x")
    try:
        f = ca.Function("probe", [x], [2 * x], _jit_options())
        return float(f(1.0)) == 2.0
    except RuntimeError:
        return False


def _jit_options() -> dict:
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"flags": ["-O2"], "directory": _jit_directory(), "verbose": False},
    }


def build_function(
    name: str, inputs: list[ca.SX], outputs: list[ca.SX], input_names: list[str], output_names: list[str]
) -> ca.Function:
    """A CasADi ``Function`` with dense outputs, just-in-time compiled to C when a compiler is present."""
    outputs = [ca.densify(output) for output in outputs]
    options = _jit_options() if jit_available() else {}
    if not options:
        warnings.warn("no C compiler found by CasADi: kinematics run in CasADi's virtual machine (slower)")
    return ca.Function(name, inputs, outputs, input_names, output_names, options)


class BatchedFunction:
    """Evaluate a CasADi function on one input ``(n,)`` or a batch ``(B, n)`` of inputs.

    Inputs after the first may be given once (broadcast to the batch) or per element. Arguments
    and results are passed to CasADi as raw numpy buffers (``Function.buffer``): no DM is built.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self._evaluators: dict[int, tuple] = {}
        self.input_sizes = [function.nnz_in(i) for i in range(function.n_in())]
        self.output_shapes = [
            (function.size1_out(i), function.size2_out(i)) for i in range(function.n_out())
        ]

    def _evaluator(self, batch: int) -> tuple:
        if batch not in self._evaluators:
            mapped = self.function if batch == 1 else self.function.map(batch)
            self._evaluators[batch] = (mapped, *mapped.buffer())
        return self._evaluators[batch]

    def __call__(self, *inputs: np.ndarray | float) -> list[np.ndarray]:
        first = np.asarray(inputs[0], dtype=float)
        single = first.ndim == 1
        batch = 1 if single else first.shape[0]
        _, buffer, evaluate = self._evaluator(batch)
        # A (n, B) column-major CasADi matrix is a C-ordered numpy (B, n) array.
        arguments = [
            np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float).reshape(-1, size), (batch, size)))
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
