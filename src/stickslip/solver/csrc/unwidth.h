/* Undoes width.h. */
#undef W
#undef VD
#undef VL
#undef LANE
#undef SUFFIX
#undef FMA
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
