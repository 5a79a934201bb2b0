"""Plain Co-Simulation plants stepped together: one compiled call per step for all of them.

A ``PlantBatch`` holds plants in the plain case of ``CoSimulationPlant`` (FMI 2.0, every input
a continuous Float64 in identity units, every disturbance mapped, every output a Float64 scalar in
identity units: ``CoSimulationPlant.batch_parts``). Its ``step`` hands one numba kernel the inputs
of every plant as one (plants, inputs) array; the kernel makes, plant after plant, the same C calls
as the plant's own step, through the library's function pointers: setReal (only when the plant's
inputs changed), doStep, getReal, and leaves the outputs (+0.0, so -0.0 reads as 0.0, as the plant's
own read) in one (plants, outputs) array. So the FMUs see the same calls in the same order, with the
same values: the same bits. A call returning more than Warning, or a non-finite output, stops the
kernel at that plant; the plant then raises the error its own step raises (which plant, which call,
the status, the time). The plants after it are not stepped, as in a loop over the plants' steps.

Compilation: the C calls are LLVM intrinsics on integer addresses (the function pointers, the
component, the value-reference and value arrays), so the compiled kernel depends on no process's
addresses: ``kernel()`` gives it ahead of time from a plain extension module that loads without
numba (agents/aot.py, built once by ``numba.pycc`` with the intrinsics compiled in), else (no C
compiler, ``AUV_COSIM_COMPILED=jit``) as ``@njit(cache=True)`` from numba's on-disk cache, like the
agents' kernels (agents/kernels.py).
"""

from __future__ import annotations

import ctypes
import functools
import logging
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents import aot
from agents.jit import load_numba

log = logging.getLogger(__name__)

# columns of the kernel's address table, one row per plant
_SET, _DO_STEP, _GET, _COMP, _IN_VR, _OUT_VR, _FLAG = range(7)
# what the kernel's result says about the first plant that failed (0: every plant stepped)
CALL_SET, CALL_DO_STEP, CALL_GET, NON_FINITE = 1, 2, 3, 4
# the C calls of the kernel: numba intrinsics, defined by _compiled() (numba imported only then)
_call_io: Any = None
_call_do_step: Any = None


def _step_all(table, n_in, n_out, inputs, last, outputs, t, h):  # pragma: no cover - compiled
    """Plant after plant: setReal when its inputs differ from the last ones set, doStep(t, h),
    getReal, outputs + 0.0 and checked finite. Returns 0, or ``(plant + 1) << 8 | call << 4 | status``
    for the first plant whose call returned > Warning (status) or whose outputs are not finite."""
    for p in range(table.shape[0]):
        row = table[p]
        n = n_in[p]
        changed = False
        for j in range(n):
            if inputs[p, j] != last[p, j]:
                changed = True
                break
        if changed:
            for j in range(n):
                last[p, j] = inputs[p, j]
            status = _call_io(row[_SET], row[_COMP], row[_IN_VR], n, last[p].ctypes.data)
            if status > 1:
                return (p + 1) << 8 | CALL_SET << 4 | status
        status = _call_do_step(row[_DO_STEP], row[_COMP], t, h, row[_FLAG])
        if status > 1:
            return (p + 1) << 8 | CALL_DO_STEP << 4 | status
        m = n_out[p]
        status = _call_io(row[_GET], row[_COMP], row[_OUT_VR], m, outputs[p].ctypes.data)
        if status > 1:
            return (p + 1) << 8 | CALL_GET << 4 | status
        for j in range(m):
            v = outputs[p, j] + 0.0
            if v - v != 0.0:
                return (p + 1) << 8 | NON_FINITE << 4
            outputs[p, j] = v
    return 0


@functools.cache
def _define_calls() -> None:
    """numba imported and the C calls defined as intrinsics (the globals ``_step_all`` calls)."""
    load_numba()
    from llvmlite import ir  # heavy (numba's): only once a batch is built
    from numba import types  # heavy (0.3 s of import): only once a batch is built
    from numba.extending import intrinsic  # heavy (numba's): only once a batch is built

    def _pointer_call(arg_types: list, builder: Any, args: Sequence[Any]) -> Any:
        """Call the C function at the address args[0] with args[1:] as ``arg_types``; an int status."""
        fnty = ir.FunctionType(ir.IntType(32), arg_types)
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(fn, list(args[1:]))

    ptr = ir.IntType(8).as_pointer()

    @intrinsic
    def call_io(typingctx, fn, comp, vr, n, values):
        """status = fn(comp, vr, n, values): fmiXSetReal / fmiXGetReal (void*, unsigned*, size_t, double*)."""
        sig = types.int32(types.int64, types.int64, types.int64, types.int64, types.int64)

        def codegen(context, builder, signature, args):
            f, c, v, k, x = args
            arg_types = [ptr, ir.IntType(32).as_pointer(), ir.IntType(64), ir.DoubleType().as_pointer()]
            cast = [
                builder.inttoptr(c, arg_types[0]),
                builder.inttoptr(v, arg_types[1]),
                k,
                builder.inttoptr(x, arg_types[3]),
            ]
            return _pointer_call(arg_types, builder, [f, *cast])

        return sig, codegen

    @intrinsic
    def call_do_step(typingctx, fn, comp, t, h, flag):
        """status = fn(comp, t, h, flag): fmi2DoStep (void*, double, double, int)."""
        sig = types.int32(types.int64, types.int64, types.float64, types.float64, types.int64)

        def codegen(context, builder, signature, args):
            f, c, t_arg, h_arg, flag_arg = args
            arg_types = [ptr, ir.DoubleType(), ir.DoubleType(), ir.IntType(32)]
            cast = [builder.inttoptr(c, ptr), t_arg, h_arg, builder.trunc(flag_arg, ir.IntType(32))]
            return _pointer_call(arg_types, builder, [f, *cast])

        return sig, codegen

    globals().update(_call_io=call_io, _call_do_step=call_do_step)


@functools.cache
def _compiled() -> Any:
    """numba imported, the C calls defined and the kernel compiled (or loaded from the on-disk
    cache; in memory where numba finds no writable cache location) on the first call."""
    _define_calls()
    from numba import njit  # heavy (0.3 s of import): only once a batch is built on the JIT path

    try:
        kernel = njit(cache=True)(_step_all)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        log.warning("orchestrator.fmi.batch: no writable numba cache (%s); compiling in memory", exc)
        kernel = njit(_step_all)
    # compiled (or loaded from the cache) now, at set-up, by a call on no plants
    none, rows = np.zeros(0, dtype=np.int64), np.zeros((0, 1))
    kernel(np.zeros((0, 7), dtype=np.int64), none, none, rows, rows, rows, 0.0, 0.0)
    return kernel


STEP_ALL_SIGNATURE = "i8(i8[:, ::1], i8[::1], i8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8, f8)"
"""``_step_all``'s numba signature: PlantBatch's arrays (int64 / float64, C-contiguous), t and h."""


def _aot_exports() -> dict:
    _define_calls()
    return {"_step_all": (_step_all, STEP_ALL_SIGNATURE)}


AOT_MODULE = aot.AotModule(
    "auv_cosim_plant_batch",
    sources=(Path(__file__), Path(aot.__file__)),
    key=str,  # nothing but the sources: "" (the kernel calls no other module's functions)
    exports=_aot_exports,
)


def loads_without_numba() -> bool:
    """Whether the batch's kernel is the ahead-of-time one (built or loaded now if need be): a
    process that runs no compiled agent kernel then steps its plants in a batch without numba's
    start (the orchestrator of agent processes)."""
    return aot.ahead_of_time(AOT_MODULE) is not None


def kernel() -> Any:
    """The compiled ``_step_all``: the ahead-of-time function where $AUV_COSIM_COMPILED allows it
    and its module builds and loads (agents/aot.py), else numba's JIT dispatcher."""
    module = aot.ahead_of_time(AOT_MODULE)
    return module._step_all if module is not None else _compiled()


def _address(obj: Any) -> int:
    """The address of a ctypes function pointer, instance or array."""
    if isinstance(obj, ctypes._CFuncPtr):
        return ctypes.cast(obj, ctypes.c_void_p).value or 0
    if isinstance(obj, ctypes.c_void_p):
        return obj.value or 0
    return ctypes.addressof(obj)


class PlantBatch:
    """Plain Co-Simulation plants (``CoSimulationPlant.batch_parts`` not None) stepped by one
    compiled call. The batch is the only stepper of its plants while it is used: it keeps their
    last inputs set, and leaves each plant's time and measurement as the plant's own step does."""

    def __init__(self, plants: Sequence[Any]) -> None:
        self.plants = list(plants)
        parts = [p.batch_parts() for p in self.plants]
        if not self.plants or any(x is None for x in parts):
            raise ValueError("PlantBatch: every plant must be a plain Co-Simulation plant")
        sizes = {(x["n_in"], x["n_out"]) for x in parts}
        if len(sizes) > 1:
            raise ValueError(f"PlantBatch: the plants' (inputs, outputs) differ: {sorted(sizes)}; valid: one")
        self.kernel = kernel()
        size = len(self.plants)
        self.n_in = np.array([x["n_in"] for x in parts], dtype=np.int64)
        self.n_out = np.array([x["n_out"] for x in parts], dtype=np.int64)
        self.inputs = np.zeros((size, int(self.n_in.max())))
        self.last = np.full_like(self.inputs, np.nan)  # NaN differs from everything: the first set
        self.outputs = np.zeros((size, int(self.n_out.max())))
        self._inputs_bytes = memoryview(self.inputs).cast("B")
        self._pack = struct.Struct(f"={self.inputs.size}d").pack_into
        for i, x in enumerate(parts):
            if x["last"] is not None:
                self.last[i, : len(x["last"])] = x["last"]
        self.table = np.array(
            [
                [
                    _address(x["set"]),
                    _address(x["do_step"]),
                    _address(x["get"]),
                    _address(x["component"]),
                    _address(x["in_vr"]),
                    _address(x["out_vr"]),
                    x["flag"],
                ]
                for x in parts
            ],
            dtype=np.int64,
        )
        self._keep = parts  # the ctypes objects the addresses point into

    def step(self, t: float, h: float, values: Sequence[float]) -> None:
        """Step every plant from t to t + h with ``values``: plant after plant its inputs (the
        command, then the five disturbances), packed into ``self.inputs`` as doubles in one call.
        Raises the plant's own error for a failed call."""
        self._pack(self._inputs_bytes, 0, *values)
        result = self.kernel(self.table, self.n_in, self.n_out, self.inputs, self.last, self.outputs, t, h)
        plants = self.plants
        stepped = len(plants) if result == 0 else (result >> 8) - 1
        end = t + h
        rows = self.outputs.tolist()
        for i in range(stepped):
            p = plants[i]
            p.time = end
            p.set_measurement(rows[i])
        if result:
            plants[stepped].batch_failed(t, h, (result >> 4) & 0xF, result & 0xF)
