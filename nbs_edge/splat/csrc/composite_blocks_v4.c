/* composite_blocks.c for arch=x86-64-v4 (see there). */
#define BLOCKS_ISA v4
#include "nbs_common.h"
#if NBS_CLONES
#pragma GCC target("arch=x86-64-v4")
#pragma GCC optimize("fp-contract=fast") /* FMA: results differ from the portable build at float rounding */
#include "composite_blocks.c"
#endif
