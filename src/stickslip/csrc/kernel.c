/* The compiled integrator of stickslip (see solver.py for the scheme). Called through ctypes;
 * the module init only makes the file importable so that Python can find it. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "kernel_args.h"

#define ALWAYS static inline __attribute__((always_inline))

/* ---- one lane: plain doubles ---- */
typedef double VD1;
typedef long long VL1;
#define VD VD1
#define VL VL1
#define W 1
#define LANE(x, l) (x)
#define SUFFIX(name) name##_w1
#define LT(a, b) (-(VL)((a) < (b)))
#define LE(a, b) (-(VL)((a) <= (b)))
#define GT(a, b) (-(VL)((a) > (b)))
#define EQ(a, b) (-(VL)((a) == (b)))
#define SEL(mask, a, b) ((mask) ? (a) : (b))
#define ANY(mask) ((mask) != 0)
#define VABS(x) fabs(x)
#define BCAST(x) ((double)(x))
#define BCASTL(x) ((long long)(x))
ALWAYS double as_vd_w1(long long x) { double d; memcpy(&d, &x, 8); return d; }
#define AS_VD(x) as_vd_w1(x)
ALWAYS long long as_vl_w1(double x) { long long i; memcpy(&i, &x, 8); return i; }
#define AS_VL(x) as_vl_w1(x)
#include "lanes.h"
#undef VD
#undef VL
#undef W
#undef LANE
#undef SUFFIX
#undef LT
#undef LE
#undef GT
#undef EQ
#undef SEL
#undef ANY
#undef VABS
#undef BCAST
#undef BCASTL
#undef AS_VD
#undef AS_VL

/* ---- eight lanes: GCC vector extensions (AVX-512 registers where the CPU has them) ---- */
typedef double VD8 __attribute__((vector_size(64)));
typedef long long VL8 __attribute__((vector_size(64)));
ALWAYS VD8 sel_w8(VL8 m, VD8 a, VD8 b) { return (VD8)((m & (VL8)a) | (~m & (VL8)b)); }
ALWAYS int any_w8(VL8 m)  /* any lane set: OR the halves together */
{
    m |= __builtin_shuffle(m, (VL8){4, 5, 6, 7, 0, 1, 2, 3});
    m |= __builtin_shuffle(m, (VL8){2, 3, 0, 1, 6, 7, 4, 5});
    m |= __builtin_shuffle(m, (VL8){1, 0, 3, 2, 5, 4, 7, 6});
    return m[0] != 0;
}
ALWAYS VD8 bcast_w8(double x) { return x - (VD8){}; /* x - 0 == x, -0 included */ }
ALWAYS VL8 bcastl_w8(long long x) { return x + (VL8){}; }
ALWAYS VD8 vabs_w8(VD8 x) { return (VD8)((VL8)x & bcastl_w8(0x7fffffffffffffffLL)); }
#define VD VD8
#define VL VL8
#define W 8
#define LANE(x, l) ((x)[l])
#define SUFFIX(name) name##_w8
#define LT(a, b) ((a) < (b))
#define LE(a, b) ((a) <= (b))
#define GT(a, b) ((a) > (b))
#define EQ(a, b) ((a) == (b))
#define SEL(mask, a, b) sel_w8(mask, a, b)
#define ANY(mask) any_w8(mask)
#define VABS(x) vabs_w8(x)
#define BCAST(x) bcast_w8(x)
#define BCASTL(x) bcastl_w8(x)
#define AS_VD(x) ((VD8)(x))
#define AS_VL(x) ((VL8)(x))
#include "lanes.h"

/* Integrate realizations [0, n_real) of A; lanes = 1 or 8 (same bits either way). */
int stickslip_integrate(const kernel_args *A, int lanes)
{
    if (lanes == 8) {
        for (int r0 = 0; r0 < A->n_real; r0 += 8) block_w8(A, r0);
    } else {
        for (int r0 = 0; r0 < A->n_real; r0++) block_w1(A, r0);
    }
    return 0;
}

int stickslip_kernel_abi(void) { return (int)sizeof(kernel_args); }

static struct PyModuleDef kernel_module = {PyModuleDef_HEAD_INIT, "_kernel", "compiled integrator (ctypes)", -1, NULL};
PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&kernel_module); }
