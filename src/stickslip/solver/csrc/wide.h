/* One wide block (groups.h: G vectors of VEC_LANES lanes in flight) in a translation unit of
 * its own, WIDE_SLOT 0-3 from the widest down: 32, 24, 16 and 8 lanes (AVX-512: G = 4, 3, 2;
 * AVX2 and the rest: G = 8, 6, 4, 2). setup.py compiles the units side by side. */
#include "common.h"
#if defined(STICKSLIP_VECTOR_EXT)
#if VEC_LANES == 8
#if WIDE_SLOT == 0
#define G 4
#elif WIDE_SLOT == 1
#define G 3
#elif WIDE_SLOT == 2
#define G 2
#endif
#else
#if WIDE_SLOT == 0
#define G 8
#elif WIDE_SLOT == 1
#define G 6
#elif WIDE_SLOT == 2
#define G 4
#elif WIDE_SLOT == 3
#define G 2
#endif
#endif
#endif

#if defined(G)
#define W VEC_LANES
#include "width.h"
#include "lanes.h"
#include "steps.h"
#include "groups.h"
#include "unwidth.h"
#else
typedef int stickslip_no_wide_block;  /* (this build has no block of this slot) */
#endif
