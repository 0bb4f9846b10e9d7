# Error compensator (15) from error-dynamics poles (nnaug.design): s^r D_dc + N_dc = prod (s - p_i), D_dc monic of
# degree (number of poles) - r, and N_ad T proportional to P'(s), so that G T is SPR. Use with spr=designed.
_target_: nnaug.design.designed_compensator
poles: [-30.0, [-6.3, 3.04]]  # a number is a real pole, [re, im] the pair re +- im j; these are eq. (58)'s (r = 2)
r: ${checks.r}       # relative degree of the model
k: 40.0              # high-frequency gain of y_ad / ytilde (leading coefficient of N_ad; 40 in eq. 58)
model: null          # null: error dynamics s^r D_dc + N_dc (eq. 16); ${model}: D_m D_dc + N_dc with the model's dynamics
