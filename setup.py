"""Build the compiled integrator (everything else is in pyproject.toml).

The kernel is compiled for the CPU it is installed on (``-march=native``: AVX-512 or AVX2
where present), which doubles the speed of the SIMD lanes. Set ``STICKSLIP_PORTABLE=1`` to
build baseline code for another machine (a wheel to copy, a heterogeneous cluster)."""

import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

# no -ffast-math and no FMA contraction: a realization's bits must not depend on the lane
# width or the batch it is computed in
FLAGS = ["-O3", "-ffp-contract=off", "-fno-math-errno", "-Wno-psabi"]


class NativeBuildExt(build_ext):
    def build_extensions(self):
        native = os.environ.get("STICKSLIP_PORTABLE", "") in ("", "0")
        for ext in self.extensions:
            ext.extra_compile_args = FLAGS + (["-march=native", "-mtune=native"] if native else [])
        try:
            super().build_extensions()
        except Exception as exc:  # a compiler without -march=native: build portable code
            if not native:
                raise
            print(f"stickslip: native build failed ({exc}); building portable code")
            for ext in self.extensions:
                ext.extra_compile_args = list(FLAGS)
            super().build_extensions()


setup(ext_modules=[Extension(
    "stickslip._kernel",
    sources=["src/stickslip/csrc/kernel.c"],
    depends=["src/stickslip/csrc/lanes.h", "src/stickslip/csrc/modes_w1.h", "src/stickslip/csrc/groups.h",
             "src/stickslip/csrc/simd.h", "src/stickslip/csrc/width.h", "src/stickslip/csrc/unwidth.h",
             "src/stickslip/csrc/kernel_args.h"],
)], cmdclass={"build_ext": NativeBuildExt})
