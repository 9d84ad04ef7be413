/* a wide block of the kernel: see wide.h */
#define WIDE_SLOT 2
#include "wide.h"
