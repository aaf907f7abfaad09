#define @P@_FREE_TF 0 /* fixed final time */
#define @P@_T_F @T_F_EXACT@
#define @P@_DT @DT_EXACT@ /* node k at t_k = k DT */
