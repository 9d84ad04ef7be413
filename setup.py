"""Build the compiled integrator (everything else is in pyproject.toml).

The C kernel is optional: without a working C compiler the install goes on with one line
saying so, and stickslip runs its NumPy kernel (same scheme, slower; see README).

With GCC or clang the kernel is compiled for the CPU it is installed on (``-march=native``:
AVX-512 or AVX2 where present), which doubles the speed of the SIMD lanes. Set
``STICKSLIP_PORTABLE=1`` to build baseline code for another machine (a wheel to copy, a
heterogeneous cluster). Other compilers (MSVC) build the plain-C kernel (one lane a block).
"""

import os
import sys
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# no -ffast-math and no FMA contraction: a realization's bits must not depend on the lane
# width or the batch it is computed in; -fno-wrapv undoes Python's CFLAGS' -fwrapv (the kernel
# needs no wrapping integers, and its loops ran 3-4 % slower with it; no effect on the bits)
GNU_FLAGS = ["-O3", "-ffp-contract=off", "-fno-math-errno", "-fno-wrapv", "-Wno-psabi"]
NATIVE = ["-march=native", "-mtune=native"]
MSVC_FLAGS = ["/O2", "/fp:precise"]  # MSVC contracts nothing under /fp:precise


def _missing(reason):
    """The one line a failed C build prints (pip shows it with -v; the import says it too)."""
    reason = " ".join(reason.split())
    reason = reason if len(reason) < 160 else reason[:157] + "..."
    print(f"stickslip: the C kernel was not built ({reason}); stickslip will use its NumPy "
          "kernel (same scheme, 20-300x slower). Install a C compiler (gcc or clang) and "
          "reinstall for the fast kernel.", file=sys.stderr, flush=True)


# the translation units, the longest to compile first (wide_0 and wide_1 hold the 32- and
# 24-lane blocks: with AVX2 some 55 and 45 s of gcc -O3 of about 140 s in all); compiled side by
# side, one a core (build_ext sorts the sources by name: the order is restored in compile)
KERNEL_UNITS = ("wide_0", "wide_1", "wide_2", "kernel", "wide_3")
KERNEL_SOURCES = [f"src/stickslip/solver/csrc/{name}.c" for name in KERNEL_UNITS]


def _cores():
    """The cores this process may use (a container's or a job's affinity, not the host's)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _longest_first(source):
    name = os.path.splitext(os.path.basename(source))[0]
    return KERNEL_UNITS.index(name) if name in KERNEL_UNITS else len(KERNEL_UNITS)


def _compile_side_by_side(compiler):
    """Make a unix compiler compile an extension's sources in parallel threads (each a compiler
    process, the longest first); other compilers (MSVC) and a distutils without these methods
    compile in turn. On a failure the units not started are dropped and the running ones end
    before it is raised (the fallback's build writes the same objects)."""
    if compiler.compiler_type != "unix" or not all(
            hasattr(compiler, name) for name in ("_setup_compile", "_get_cc_args", "_compile")):
        return

    def compile(sources, output_dir=None, macros=None, include_dirs=None, debug=0,  # noqa: A001
                extra_preargs=None, extra_postargs=None, depends=None):
        macros, objects, extra_postargs, pp_opts, build = compiler._setup_compile(
            output_dir, macros, include_dirs, sources, depends, extra_postargs)
        cc_args = compiler._get_cc_args(pp_opts, debug, extra_preargs)

        def one(obj):
            src, ext = build[obj]
            compiler._compile(obj, src, ext, cc_args, extra_postargs, pp_opts)

        todo = sorted((obj for obj in objects if obj in build), key=lambda obj: _longest_first(build[obj][0]))
        with ThreadPoolExecutor(max_workers=max(1, min(len(todo), _cores()))) as pool:
            futures = [pool.submit(one, obj) for obj in todo]
            wait(futures, return_when=FIRST_EXCEPTION)
            for future in futures:
                future.cancel()  # (the units not started; the running ones end with the pool)
            for future in futures:
                if not future.cancelled():
                    future.result()  # the first failure raised
        return objects

    compiler.compile = compile


class OptionalBuildExt(build_ext):
    """Build the kernel if a compiler can; otherwise one line, and the install goes on."""

    failed = False

    def build_extensions(self):
        native = os.environ.get("STICKSLIP_PORTABLE", "") in ("", "0")
        msvc = self.compiler.compiler_type == "msvc"
        _compile_side_by_side(self.compiler)
        attempts = [MSVC_FLAGS] if msvc else ([GNU_FLAGS + NATIVE] if native else []) + [GNU_FLAGS]
        for flags in attempts:
            for ext in self.extensions:
                ext.extra_compile_args = list(flags)
            try:
                super().build_extensions()
                return
            except Exception as exc:  # noqa: BLE001 - any compiler failure: next flags, then give up
                error = exc
        self.failed = True
        _missing(f"{type(error).__name__}: {error}")

    def copy_extensions_to_source(self):  # an editable install copies the built kernel
        if not self.failed:
            super().copy_extensions_to_source()

    def get_outputs(self):
        return [] if self.failed else super().get_outputs()

    def run(self):
        try:
            super().run()
        except Exception as exc:  # noqa: BLE001 - no compiler at all (none found to set up)
            if not self.failed:
                self.failed = True
                _missing(f"{type(exc).__name__}: {exc}")


setup(ext_modules=[Extension(
    "stickslip.solver._kernel",
    sources=KERNEL_SOURCES,
    depends=[f"src/stickslip/solver/csrc/{name}" for name in
             ("common.h", "lanes.h", "steps.h", "groups.h", "modes_w1.h", "wide.h", "kernel_args.h",
              "simd.h", "width.h", "unwidth.h")],
)], cmdclass={"build_ext": OptionalBuildExt})
