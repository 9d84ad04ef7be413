"""The integrator's two kernels and the choice between them.

- ``"c"``: the compiled kernel (``csrc/``, built at install when a C compiler is there), called
  through ctypes. It integrates blocks of realizations: one lane at a time for small batches
  (its modes four to a vector), and eight SIMD lanes a vector for larger ones, with up to four
  such vectors in flight (:data:`BLOCK_LANES`). Each lane performs the same IEEE operations
  whatever the block, so results are bit-identical for any batch size or block width
  (``tests/test_kernel.py``).
- ``"numpy"``: the same scheme in NumPy (:mod:`stickslip.solver.kernel_numpy`), vectorised over
  realizations; used when the compiled kernel is absent (one notice on stderr a process) or
  asked for. Its bits differ from the C kernel's (same equations, other rounding), and are
  likewise independent of the batch.

``STICKSLIP_KERNEL=c|numpy`` selects one explicitly (unset: ``c`` when it is built).
"""

from __future__ import annotations

import ctypes
import os
import sys

import numpy as np

from stickslip.errors import StickslipError

KERNELS = ("c", "numpy")
_INTS = ("m", "n_real", "n_steps", "n_out", "n_factor", "has_extra", "modal_per_real", "drive",
         "n_drive")
_SCALARS = ("top_speed", "dt", "out_dt", "factor_dt", "speed_limit", "top_bit", "gamma", "delta",
            "drive_dt")
_DOUBLES = ("omega", "damping_ratio", "phi", "top_row", "a0", "a1", "a2", "a3", "g1", "g2",
            "lag_relax", "factor", "visc", "static_ratio", "tau", "extra_damping", "extra_force", "extra_scale",
            "top_bits", "drive_phi", "drive_kp", "drive_ki", "drive_speed")
_OUTPUTS = ("out_speed", "out_torque", "out_acc", "out_top", "out_top_speed")
# what the NumPy kernel costs, measured by experiments/bench_solver.py on the project's 2-core
# machine (field case, 60 s realizations): the notice quotes it
NUMPY_COST = "about 8-10x slower than the C kernel in batches of 1000 and 150-200x for one realization"


class KernelArgs(ctypes.Structure):  # the pointers as addresses: set from ndarray.ctypes.data
    _fields_ = ([(name, ctypes.c_int64) for name in _INTS]  # 64-bit counts: nothing wraps
                + [(name, ctypes.c_double) for name in _SCALARS]
                + [(name, ctypes.c_void_p) for name in _DOUBLES + _OUTPUTS + ("status",)])


def _load():
    """The compiled kernel, or None and why not. ``STICKSLIP_KERNEL_LIB`` names another build
    of it (a test of another compiler's build)."""
    path = os.environ.get("STICKSLIP_KERNEL_LIB")
    if not path:
        try:
            from stickslip.solver import _kernel
        except ImportError:
            return None, "no compiled kernel in this install (no C compiler at `pip install`?)"
        path = _kernel.__file__
    try:
        lib = ctypes.CDLL(path)
        lib.stickslip_integrate.argtypes = [ctypes.POINTER(KernelArgs), ctypes.c_int]
        abi = lib.stickslip_kernel_abi()
    except (OSError, AttributeError) as exc:  # not loadable here, or its entry points not exported
        return None, f"the compiled kernel {path} cannot be used ({exc})"
    lib.stickslip_integrate.restype = ctypes.c_int
    if abi != ctypes.sizeof(KernelArgs):
        return None, "the compiled kernel was built from other sources (reinstall with `pip install -e .`)"
    lib.stickslip_kernel_build.restype = ctypes.c_char_p
    return lib, None


_LIB, _MISSING = _load()
LANES_FROM = 4  # batches of at least this many realizations use the SIMD lanes
BUILD = _LIB.stickslip_kernel_build().decode() if _LIB is not None else None
# the widest block (8, 16, 24 or 32 lanes), two vectors in flight as measured by
# experiments/bench_solver.py: 16 lanes with AVX-512 (8 a vector), 8 with AVX2 (4 a vector;
# 16 there is 0.87x as fast on an AMD EPYC)
BLOCK_LANES = 16 if "AVX-512" in (BUILD or "") else 8
MAX_LANES = int(_LIB.stickslip_kernel_max_lanes()) if _LIB is not None else 1
_noticed = False


def available() -> tuple[str, ...]:
    """The kernels this install has: ``("c", "numpy")`` or ``("numpy",)``."""
    return KERNELS if _LIB is not None else ("numpy",)


def resolve(kernel: str | None = None) -> str:
    """The kernel a run uses: ``kernel`` if given, else ``STICKSLIP_KERNEL``, else ``"c"``
    when it is built and ``"numpy"`` otherwise."""
    asked = kernel if kernel is not None else os.environ.get("STICKSLIP_KERNEL", "").strip().lower()
    if asked in ("", None):
        return "c" if _LIB is not None else "numpy"
    if asked not in KERNELS:
        source = "kernel" if kernel is not None else "STICKSLIP_KERNEL"
        raise StickslipError(f"{source} must be one of c, numpy, got {asked!r}")
    if asked == "c" and _LIB is None:
        raise StickslipError(f"kernel 'c' is not available: {_MISSING}; reinstall with a C "
                             "compiler (`pip install -e .`) or use STICKSLIP_KERNEL=numpy")
    return asked


def rows_per_call(n: int, n_jobs: int = 1, kernel: str | None = None, samples: int = 0) -> int:
    """How many of ``n`` realizations a caller should hand the kernel in one call when it
    spreads them over ``n_jobs`` workers and keeps ``samples`` output values a realization: 64
    for the C kernel (flat in the batch size from 8 on: small calls balance the workers and show
    progress); for the NumPy kernel as many as the workers allow (at least 8), up to 1024, and
    beyond 64 no more than 64 MB an output array holds, since its cost a step is mostly a fixed
    one (the calibration's runs here: 210 ms a 60 s realization at 64 a call, 57 at 384).
    A realization's bits do not depend on its call in either kernel: this is only time."""
    if resolve(kernel) == "c":
        return 64
    by_memory = max(64, (64 << 20) // (8 * max(1, int(samples))))
    share = max(8, -(-int(n) // max(1, int(n_jobs))))  # (not below 8: a worker's start costs more)
    return max(1, min(int(n), 1024, by_memory, share))


def smallest_split(kernel: str | None = None) -> int:
    """The fewest realizations a split call should hold (a campaign's last batch is split
    between idle cores): 8 for the C kernel (a vector block's lanes full), 512 for the NumPy
    kernel, whose call costs about as much with half the realizations below that (a fixed
    cost a step: 64 a call 13.4 s, 384 a call 21.9 s of 60 s realizations)."""
    return 8 if resolve(kernel) == "c" else 512


def _notice(kernel: str) -> None:
    """One line on stderr, once a process, when the NumPy kernel stands in for a missing C one."""
    global _noticed
    if _noticed or kernel != "numpy" or _LIB is not None:
        return
    _noticed = True
    print(f"stickslip: {_MISSING}; using the NumPy kernel, {NUMPY_COST} "
          "(STICKSLIP_KERNEL=numpy silences this)", file=sys.stderr)


def run(lanes: int | None = None, kernel: str | None = None, **arrays) -> str:
    """Integrate with the chosen kernel (see :func:`resolve`). ``arrays`` holds the scalars and
    arrays named in :class:`KernelArgs` (float64 C-contiguous; outputs written in place);
    ``lanes`` caps the C kernel's block width (1, 8, 16, 24 or 32; default from the batch
    size), the bits being the same. Returns the kernel's name."""
    name = resolve(kernel)
    # per-realization modal data (omega, damping_ratio, phi, top_row of shape (n_real, m) and
    # top_bits (n_real,)) with modal_per_real=1; without it one modal model for all
    arrays.setdefault("modal_per_real", 0)
    # the relaxation of the hysteresis's lagged acceleration (1: none, the plain lag)
    arrays.setdefault("lag_relax", np.ones(int(arrays["n_real"])))
    # the top drive (0 stiff, 1 PI, 2 measured speed); stiff needs none of its arrays
    if not arrays.get("drive", 0):
        for key, value in (("drive", 0), ("n_drive", 1), ("drive_dt", 1.0)):
            arrays.setdefault(key, value)
        for key in ("drive_phi", "drive_kp", "drive_ki", "drive_speed", "out_top_speed"):
            arrays.setdefault(key, np.zeros(1))
    if "top_bits" not in arrays:
        arrays["top_bits"] = np.full(1, float(arrays["top_bit"]))
    if arrays["modal_per_real"]:
        n_real, m = int(arrays["n_real"]), int(arrays["m"])
        for key, size in (("omega", n_real * m), ("damping_ratio", n_real * m), ("phi", n_real * m),
                          ("top_row", n_real * m), ("top_bits", n_real)) + (
                             (("drive_phi", n_real * m),) if arrays.get("drive") else ()):
            if np.size(arrays[key]) != size:
                raise ValueError(f"kernel argument {key} must hold {size} values with "
                                 f"per-realization modes, got {np.size(arrays[key])}")
    for key in _DOUBLES + _OUTPUTS:  # the arrays stay alive in ``arrays`` during the call
        a = arrays[key]
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous):
            raise TypeError(f"kernel argument {key} must be a C-contiguous float64 array")
    status = arrays["status"]
    if not (status.dtype == np.int8 and status.flags.c_contiguous):
        raise TypeError("kernel argument status must be a C-contiguous int8 array")
    if name == "numpy":
        if os.environ.get("STICKSLIP_KERNEL", "").strip().lower() != "numpy":
            _notice(name)
        from stickslip.solver import kernel_numpy

        kernel_numpy.run(**arrays)
        return name
    fields = {key: arrays[key] for key in _INTS + _SCALARS}
    for key in _DOUBLES + _OUTPUTS:
        fields[key] = arrays[key].ctypes.data
    fields["status"] = status.ctypes.data
    args = KernelArgs(**fields)
    if lanes is None:
        lanes = BLOCK_LANES if arrays["n_real"] >= LANES_FROM else 1
    _LIB.stickslip_integrate(ctypes.byref(args), int(lanes))
    return name
