"""ctypes bridge to the compiled integrator (``csrc/kernel.c``, built at install).

The C kernel integrates blocks of realizations: one lane at a time for small batches (its
modes four to a vector), eight lanes in SIMD registers (AVX-512, AVX2 or SSE2, as the build
found the CPU) for larger ones. Each lane performs the same IEEE operations whatever the block,
so results are bit-identical for any batch size or lane width (``tests/test_kernel.py``).
"""

from __future__ import annotations

import ctypes

import numpy as np

from .errors import StickslipError

_INTS = ("m", "n_real", "n_steps", "n_out", "n_factor", "has_extra")
_SCALARS = ("top_speed", "dt", "out_dt", "factor_dt", "speed_limit", "top_bit", "gamma", "delta")
_DOUBLES = ("omega", "damping_ratio", "phi", "top_row", "a0", "a1", "a2", "a3", "g1", "g2",
            "factor", "visc", "static_ratio", "tau", "extra_damping", "extra_force", "extra_scale")
_OUTPUTS = ("out_speed", "out_torque", "out_acc", "out_top")


class KernelArgs(ctypes.Structure):  # the pointers as addresses: set from ndarray.ctypes.data
    _fields_ = ([(name, ctypes.c_int64) for name in _INTS]  # 64-bit counts: nothing wraps
                + [(name, ctypes.c_double) for name in _SCALARS]
                + [(name, ctypes.c_void_p) for name in _DOUBLES + _OUTPUTS + ("status",)])


def _load():
    try:
        from . import _kernel
    except ImportError as exc:  # pragma: no cover - only on a broken install
        raise StickslipError("the compiled kernel stickslip._kernel is missing: reinstall with "
                             f"`pip install -e .` (a C compiler is needed) ({exc})") from None
    lib = ctypes.CDLL(_kernel.__file__)
    lib.stickslip_integrate.argtypes = [ctypes.POINTER(KernelArgs), ctypes.c_int]
    lib.stickslip_integrate.restype = ctypes.c_int
    if lib.stickslip_kernel_abi() != ctypes.sizeof(KernelArgs):
        raise StickslipError("stickslip._kernel was built from other sources: reinstall "
                             "with `pip install -e .`")
    return lib


_LIB = _load()
LANES_FROM = 4  # batches of at least this many realizations use the SIMD lanes
BLOCK_LANES = 16  # the widest block (8, 16, 24 or 32 lanes): see experiments/bench_solver.py


def run(lanes: int | None = None, **arrays) -> None:
    """Call the kernel. ``arrays`` holds the scalars and arrays named in :class:`KernelArgs`
    (float64 C-contiguous; outputs written in place)."""
    fields = {name: arrays[name] for name in _INTS + _SCALARS}
    for name in _DOUBLES + _OUTPUTS:  # the arrays stay alive in ``arrays`` during the call
        a = arrays[name]
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
            raise TypeError(f"kernel argument {name} must be a C-contiguous float64 array")
        fields[name] = a.ctypes.data
    status = arrays["status"]
    if not (status.dtype == np.int8 and status.flags.c_contiguous):
        raise TypeError("kernel argument status must be a C-contiguous int8 array")
    fields["status"] = status.ctypes.data
    args = KernelArgs(**fields)
    n_real = arrays["n_real"]
    if lanes is None:
        lanes = BLOCK_LANES if n_real >= LANES_FROM else 1
    _LIB.stickslip_integrate(ctypes.byref(args), int(lanes))
