/* a wide block of the kernel: see wide.h */
#define WIDE_SLOT 3
#include "wide.h"
