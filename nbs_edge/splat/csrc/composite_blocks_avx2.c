/* composite_blocks.c for arch=x86-64-v3 (see there). */
#define BLOCKS_ISA avx2
#include "nbs_common.h"
#if NBS_CLONES
#pragma GCC target("arch=x86-64-v3")
#pragma GCC optimize("fp-contract=fast") /* FMA: results differ from the portable build at float rounding */
#include "composite_blocks.c"
#endif
