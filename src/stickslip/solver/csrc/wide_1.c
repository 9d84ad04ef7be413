/* a wide block of the kernel: see wide.h */
#define WIDE_SLOT 1
#include "wide.h"
