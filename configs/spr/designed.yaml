# SPR filter T^-1(s) paired with a designed compensator (nnaug.design): T(s) of degree r - 1, T(0) = 1, from the
# r - 1 slowest roots of P'(s), P = s^r D_dc + N_dc the compensator's error dynamics.
_target_: nnaug.design.designed_spr_filter
compensator: ${compensator}
r: ${checks.r}
model: ${oc.select:compensator.model,null}  # the error base of the compensator (null: s^r)
