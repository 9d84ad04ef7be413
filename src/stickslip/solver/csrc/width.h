/* The lane macros of lanes.h for the width W (1, or 8, 16, 32 with vector extensions);
 * unwidth.h undoes them. */
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define SUFFIX(name) CAT(name##_w, W)
#if W == 1
typedef double VD1;
typedef long long VL1;
#define VD VD1
#define VL VL1
#define LANE(x, l) (x)
#define FMA(a, b, c) fma_w1(a, b, c)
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
ALWAYS long long as_vl_w1(double x) { long long i; memcpy(&i, &x, 8); return i; }
#define AS_VD(x) as_vd_w1(x)
#define AS_VL(x) as_vl_w1(x)
#else
#define VD CAT(VD, W)
#define VL CAT(VL, W)
#define LANE(x, l) ((x)[l])
#define FMA(a, b, c) SUFFIX(fma)(a, b, c)
#define LT(a, b) ((a) < (b))
#define LE(a, b) ((a) <= (b))
#define GT(a, b) ((a) > (b))
#define EQ(a, b) ((a) == (b))
#define SEL(mask, a, b) SUFFIX(sel)(mask, a, b)
#define ANY(mask) SUFFIX(any)(mask)
#define VABS(x) SUFFIX(vabs)(x)
#define BCAST(x) SUFFIX(bcast)(x)
#define BCASTL(x) SUFFIX(bcastl)(x)
#define AS_VD(x) ((VD)(x))
#define AS_VL(x) ((VL)(x))
#endif
