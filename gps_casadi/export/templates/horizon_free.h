#define @P@_FREE_TF 1 /* free final time: t_f = clip(time head(x0), T_F_MIN, T_F_MAX), per x0 */
#define @P@_T_F_MIN @T_F_MIN@
#define @P@_T_F_MAX @T_F_MAX@
#define @P@_T_F_GUESS @T_F_GUESS@ /* the problem's guess (not used by the export) */
#define @P@_DTAU @DTAU_EXACT@ /* 1 / (K - 1): node k at tau_k = k DTAU, t_k = tau_k t_f */
