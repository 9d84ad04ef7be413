/* a wide block of the kernel: see wide.h */
#define WIDE_SLOT 0
#include "wide.h"
