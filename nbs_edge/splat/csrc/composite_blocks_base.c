/* composite_blocks.c for the portable baseline (see there). */
#define BLOCKS_ISA base
#define BLOCKS_SHARED
#include "composite_blocks.c"
